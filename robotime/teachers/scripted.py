"""Scripted ministack teachers: a Markovian pick-and-place controller with knobs.

The controller reads only the current observation (privileged object poses and sizes,
proprioception including the previous gripper command) and decides its phase afresh
every step: approach red, descend, close, lift, carry over blue, descend, release,
retreat. Its arm command is a continuous function of the state (phases blend over a
few millimetres instead of switching), as a neural teacher's would be, so that a
student that imitates it meets no boundaries where opposite labels cancel to a
standstill. A missed grasp or a dropped object sends it back to the approach, so it
can be queried at any state a student visits.

Over red, the approach rises to re-align its grasp yaw only when the yaw is 0.15-0.6 rad
off, and descends while it turns the last part of the way: a narrower ramp commands
"descend" and "rise" at states a student cannot tell apart (it must infer the grasp yaw
from the objects' poses), and a student imitating it stands still there
(``research/diagnostics/standstill.py``).

Its imperfections are knobs (``TeacherKnobs``), all of the kind that reward can fix:
  yaw_bias         a constant error (rad) of the grasp yaw (hurts elongated objects)
  yaw_error        amplitude (rad) of a state-dependent error in the grasp yaw
  placement_error  size (m) of a constant offset of the place target (world frame)
  placement_turn   amplitude (rad) of a state-dependent turn of that offset's direction
                   (0, the named teachers: always the same world-frame direction)
  release_gap      height (m) above blue's top at which red is let go
  release_error    amplitude (m) of a state-dependent extra release height (0 to this)
  slowness         state-dependent slow-down of all motion (0: none; 0.5: up to half speed),
                   which can run the episode out of time
Two knobs change how it behaves, for studies of what students can imitate
(``research/diagnostics/teacher_variant.py``):
  yaw_hold         over red, a grasp yaw still to turn stops the descent where the pinch
                   is instead of sending it up to the hover height (False, the named
                   teachers: it rises, and students, which must infer the yaw error from
                   the objects' poses, meet "rise" beside "descend" labels there)
  grip_lead        distance (m) by which the gripper switches before the arm reaches its
                   target: it closes from this much higher over red, and the release
                   descent aims this much below the height at which it lets go (0, the
                   named teachers: both switches happen where the arm comes to rest, so a
                   student's gripper must be past one half exactly there); it also makes
                   the teacher itself better
The state-dependent errors are smooth functions of the distractor's position: fixed
within an episode, different across episodes, a function of the observation, and
smooth enough that a student imitating the teacher inherits them (as a student of a
real suboptimal policy would) instead of averaging them away.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robotime.distributions import ActionDistribution
from robotime.tasks.ministack.env import MAX_VELOCITY, yaw_of
from robotime.tasks.ministack.scene import CONTROL_TIMESTEP, FINGER_MAX

GRIPPER_LOGIT = 6.0
STEP_SCALE = MAX_VELOCITY * CONTROL_TIMESTEP  # displacement of a full-scale action


@dataclass(frozen=True)
class TeacherKnobs:
    yaw_bias: float
    yaw_error: float
    placement_error: float
    release_gap: float
    release_error: float
    slowness: float
    arm_std: float
    placement_turn: float = 0.0
    yaw_hold: bool = False
    grip_lead: float = 0.0


TEACHERS = {
    "mastery": TeacherKnobs(yaw_bias=0.62, yaw_error=0.4, placement_error=0.011,
                            release_gap=0.006, release_error=0.03, slowness=0.85,
                            arm_std=0.2),
    "generalization": TeacherKnobs(yaw_bias=0.94, yaw_error=0.3, placement_error=0.02,
                                   release_gap=0.036, release_error=0.0, slowness=0.0,
                                   arm_std=0.25),
}


def _wrap_half_pi(angle: np.ndarray | float) -> float:
    """Wrap to [-pi/2, pi/2): a parallel gripper is symmetric under a half turn."""
    return float((angle + np.pi / 2) % np.pi - np.pi / 2)


def _ramp(x: float, zero_at: float, one_at: float) -> float:
    """0 at ``zero_at``, 1 at ``one_at``, linear between: blends phases without jumps."""
    return float(np.clip((x - zero_at) / (one_at - zero_at), 0.0, 1.0))


def _reachable_yaw(target: float, yaw: float) -> float:
    """Of the grasp-equivalent yaws target + k·pi inside the wrist's range [-pi/2, pi/2],
    the one nearest the current yaw: the wrist never turns into its joint limit."""
    candidates = [t for t in (target - np.pi, target, target + np.pi) if abs(t) <= np.pi / 2]
    return min(candidates, key=lambda t: abs(t - yaw))


def _turn_needed(target: float, yaw: float) -> float:
    """How far (rad, unsigned) the wrist at ``yaw`` must turn to reach ``target`` within its range."""
    return abs(_reachable_yaw(target, yaw) - yaw)


def _object_poses(obs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """A batch's object poses ``(B, 3, 7)`` and half sizes ``(B, 3, 3)`` (red, blue, green)."""
    poses = np.atleast_2d(obs["objects"])[:, :21].reshape(-1, 3, 7)
    return poses, np.atleast_2d(obs["object_sizes"]).reshape(-1, 3, 3)


DONE_HEIGHT = 0.23  # far above any approach, so a student cannot mistake waiting for approaching
PLACEMENT_ANGLE = 0.6
PLACEMENT_DIRECTION = np.array([np.cos(PLACEMENT_ANGLE), np.sin(PLACEMENT_ANGLE)])


def _field(pose: np.ndarray, phase: float) -> np.ndarray:
    """A smooth 2-vector in [-1, 1]^2 of a position (the distractor's), varying over the tray."""
    x, y = pose[0], pose[1]
    return np.array([np.sin(17.0 * x + 11.0 * y + phase), np.cos(13.0 * x - 16.0 * y + 2 * phase)])


class ScriptedTeacher:
    """A ministack teacher: observations (batched dict) -> ``ActionDistribution``."""

    VERSION = 2  # raise when the behaviour changes: it keys the teacher datasets (teacher_version)
    needs_keys = ("proprio", "previous_action", "objects", "object_sizes")

    def __init__(self, name: str, knobs: TeacherKnobs | None = None):
        """The named teacher, or with ``knobs`` a variant of it (for studies of the teacher)."""
        if name not in TEACHERS:
            raise ValueError(f"unknown ministack teacher {name!r}; choose one of {sorted(TEACHERS)}")
        self.name, self.knobs = name, knobs or TEACHERS[name]

    def __call__(self, obs: dict[str, np.ndarray]) -> ActionDistribution:
        missing = [k for k in self.needs_keys if k not in obs]
        if missing:
            raise ValueError(
                f"the scripted teacher needs the privileged observations {missing}; "
                "make the environment with obs_mode='state' or 'both'"
            )
        proprio = np.concatenate([np.atleast_2d(obs["proprio"])[:, :6], np.atleast_2d(obs["previous_action"])], axis=-1)
        rows = [self._act(p, poses, half) for p, poses, half in zip(proprio, *_object_poses(obs))]
        mean = np.stack([r[0] for r in rows]).astype(np.float32)
        close = np.array([r[1] for r in rows])
        logits = np.where(close[:, None], [-GRIPPER_LOGIT, GRIPPER_LOGIT], [GRIPPER_LOGIT, -GRIPPER_LOGIT])
        std = np.full_like(mean, self.knobs.arm_std)
        return ActionDistribution(mean, std, logits.astype(np.float32))

    def _act(self, proprio: np.ndarray, poses: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, bool]:
        """One state: (arm command in [-1, 1]^4, close gripper?)."""
        k = self.knobs
        pinch, yaw, gap, grasp_flag, prev_close = proprio[:3], proprio[3], proprio[4], proprio[5], proprio[10]
        red, green, blue = poses
        red_h, blue_h = half[0, 2], half[2, 2]
        blue_top = blue[2] + blue_h
        red_bottom = red[2] - red_h
        holding = grasp_flag > 0.5 and np.linalg.norm(pinch[:2] - red[:2]) < 0.03
        rested = (np.linalg.norm(red[:2] - blue[:2]) < 0.03 and red_bottom > blue_top - 0.01
                  and red_bottom < blue_top + 0.01)

        speed = 1.0 - k.slowness * (0.5 + 0.5 * _field(green, 4.1)[1])

        def move(target_xyz: np.ndarray, target_yaw: float = yaw) -> np.ndarray:
            delta = np.append(target_xyz - pinch, _reachable_yaw(target_yaw, yaw) - yaw)
            return np.clip(0.8 * delta / STEP_SCALE, -speed, speed)

        if rested and not holding:  # done: back off to the top of the workspace and wait there
            return move(np.array([pinch[0], pinch[1], DONE_HEIGHT])), False

        if holding:  # carry red over blue, descend while aligned, let go at the release height
            direction = PLACEMENT_DIRECTION
            if k.placement_turn:
                turn = PLACEMENT_ANGLE + k.placement_turn * float(_field(green, 5.3)[0])
                direction = np.array([np.cos(turn), np.sin(turn)])
            xy_err = blue[:2] + k.placement_error * direction - red[:2]
            err = np.linalg.norm(xy_err)
            release_gap = k.release_gap + k.release_error * (0.5 + 0.5 * _field(green, 2.9)[0])
            carry = blue_top + 0.03 + (pinch[2] - red_bottom)  # pinch height with red 3 cm above blue
            release = blue_top + release_gap - k.grip_lead + (pinch[2] - red_bottom)
            descend = _ramp(err, 0.012, 0.006)
            low_and_far = _ramp(red_bottom, blue_top + 0.015, blue_top + 0.005) * _ramp(err, 0.01, 0.03)
            target = np.append(pinch[:2] + (1.0 - low_and_far) * xy_err, carry + descend * (release - carry))
            let_go = descend > 0.5 and red_bottom <= blue_top + release_gap + 0.003
            return move(target), not let_go

        # Not holding red: approach and grasp it.
        if prev_close > 0.5 and gap < 0.008:  # closed on nothing: open and back off
            return move(pinch + [0.0, 0.0, 0.05]), False
        grasp_yaw = self._grasp_yaw(red, half[0], green)
        red_top = red[2] + red_h
        grasp_z = max(red_bottom, 0.0) + 0.006
        xy_dist = np.linalg.norm(pinch[:2] - red[:2])
        yaw_err = _turn_needed(grasp_yaw, yaw)
        off_xy, off_yaw = _ramp(xy_dist, 0.006, 0.014), _ramp(yaw_err, 0.15, 0.6)
        misaligned = max(off_xy, off_yaw)
        hover = red_top + 0.03
        if k.yaw_hold:  # off in x-y: rise to the hover height; off in yaw: turn where it is (not above hover)
            target_z = max(grasp_z + off_xy * (hover - grasp_z), grasp_z + off_yaw * (min(pinch[2], hover) - grasp_z))
        else:
            target_z = grasp_z + misaligned * (hover - grasp_z)
        low_and_far = _ramp(pinch[2], red_top + 0.015, red_top + 0.005) * _ramp(xy_dist, 0.015, 0.03)
        target = np.append(pinch[:2] + (1.0 - low_and_far) * (red[:2] - pinch[:2]), target_z)
        at_depth = pinch[2] < grasp_z + 0.006 + k.grip_lead and misaligned < 0.5
        close = at_depth and (gap > 1.8 * FINGER_MAX or prev_close > 0.5)
        return move(target, grasp_yaw), close

    def grasp_yaw_error(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Per state of a batch: how far (rad, unsigned) the wrist must still turn to this
        teacher's grasp yaw over red, the error its approach ramps on (rise when 0.15-0.6 off)."""
        yaws = np.atleast_2d(obs["proprio"])[:, 3]
        return np.array([_turn_needed(self._grasp_yaw(poses[0], half[0], poses[1]), float(yaw))
                         for yaw, poses, half in zip(yaws, *_object_poses(obs))])

    def _grasp_yaw(self, red: np.ndarray, red_half: np.ndarray, green: np.ndarray) -> float:
        """Gripper yaw that closes the fingers across red's narrower horizontal side."""
        k = self.knobs
        red_yaw = float(yaw_of(red[3:7]))
        across_x = red_half[0] < red_half[1]  # narrow along the object's x axis
        ideal = red_yaw + (np.pi / 2 if across_x else 0.0)
        return _wrap_half_pi(ideal + k.yaw_bias + k.yaw_error * _field(green, 1.7)[0])
