"""RGB-stacking (Lee et al., CoRL 2021) as a gymnasium environment, built from
dm-robotics-moma and dm-robotics-manipulation (see ``scene.py``).

Actions (float32, 5), the robotime convention: Cartesian velocity of the wrist in x, y,
z and rotation about z, each in [-1, 1] (clipped, then scaled to 0.07 m/s, 0.07 m/s,
0.07 m/s, 1 rad/s; the controller stops motion leaving the workspace box or the wrist
range), then the gripper command as a class: >= 0.5 closes (the min/max effector's
+255), < 0.5 opens (-255).

Observations (dict of float32 vectors unless noted), named after the released
environment's observations with "/" replaced by "_" (``STATE_KEYS``); every vector is
frame-stacked newest first, 3 frames (2 for ``previous_action``), and at reset every
frame repeats the first observation, as the released environment does:

  previous_action         ``action/environment``: the last command the controllers sent,
                          7 arm joint velocities (rad/s) then the gripper command (±255)
  gripper_grasp           MoMa's emulated Robotiq gOBJ flag: 1 no object, 2 holding while
                          closing, 3 holding while opening
  gripper_joints_angle    finger position, 0 (open) .. 255 (closed), rounded
  gripper_joints_velocity change of that position over the last 25 physics steps (12.5 ms)
                          of the control step, as the released environment measures it
  rgb30_{red,green,blue}_abs_pose   world position + quaternion wxyz (w >= 0)
  rgb30_{red,green,blue}_to_pinch   that pose minus ``sawyer_pinch_pose``, entry by entry
  sawyer_joints_angle, sawyer_joints_torque, sawyer_joints_velocity   (7 each per frame)
  sawyer_pinch_pose       the gripper's TCP (pinch site): position + quaternion wxyz
  sawyer_tcp_pose         the arm's wrist site (named "tcp" in the released env)
  sawyer_tcp_velocity     the wrist site's world linear then angular velocity
  wrist_force, wrist_torque   the FTS300 wrist sensor
  proprio                 the released vision agents' proprioception (``PROPRIO_KEYS``)
  basket_front_left, basket_front_right   uint8 (H, W, 3), ``vision``/``both`` modes

``state`` mode holds the 18 released STATE_ONLY keys (292 values, ``state_vector``) plus
``proprio``; ``vision`` holds the two front cameras, ``proprio`` and ``previous_action``
(no object poses: they are privileged); ``both`` holds all of them.

Reward: sparse (``rewards.sparse_reward``; ``floor_check`` picks which geoms count as
the floor, ``"released"`` by default) or the released staged shaped reward
(``reward="shaped"``); both are always in ``info``. An episode lasts 400 steps (20 s)
and ends by truncation; success is the sparse reward at the final step.

Fidelity: ``reset(seed)`` seeds a ``RandomState`` that drives MoMa's own initializers
(TCP pose by inverse kinematics, objects dropped and settled), then takes the released
environment's no-op step; stepping uses MoMa's effectors and sensors. Checked against a
composer/MoMa assembly of the released task: the same seed and actions give identical
observations, bit for bit, over whole episodes, while skipping composer's per-physics-step
Python (the actuator clamps run inside MuJoCo, see ``scene.py``).
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING, Any, Literal

import gymnasium as gym
import numpy as np

from robotime.distributions import STACKING
from robotime.tasks.rgb_stacking import rewards
from robotime.tasks.rgb_stacking.constants import (
    CONTROL_TIMESTEP, EPISODE_STEPS, FRONT_CAMERAS, GRIPPER_CLOSE, GRIPPER_OPEN, MAX_VELOCITY, OBJECT_NAMES,
    PHYSICS_TIMESTEP,
)

if TYPE_CHECKING:
    from robotime.tasks.rgb_stacking.scene import Scene

TRIPLETS = ("1", "2", "3", "4", "5", "train", "heldout")
TEST_TRIPLETS = TRIPLETS[:5]
OBS_MODES = ("state", "vision", "both")
FLOOR_CHECKS = tuple(rewards.FLOOR_PREFIXES)
STACK_DEPTH, ACTION_STACK_DEPTH = 3, 2
# The released gripper velocity is the change of the finger position over the last 25
# physics steps of a control step, not over the whole step: MoMa sets its sampling
# interval when the task is built, before the released code lowers the physics step
# from MuJoCo's default 0.002 s to 0.0005 s (0.05 s / 0.002 s = 25 steps).
GRIPPER_VELOCITY_STEPS = 25

# Released STATE_ONLY observation names (alphabetical: the released policies' input
# order) -> (robotime key, values per frame).
STATE_KEYS: dict[str, tuple[str, int]] = {
    "action/environment": ("previous_action", 8),
    "gripper/grasp": ("gripper_grasp", 1),
    "gripper/joints/angle": ("gripper_joints_angle", 1),
    "gripper/joints/velocity": ("gripper_joints_velocity", 1),
    **{f"rgb30_{c}/{kind}": (f"rgb30_{c}_{kind}", 7)
       for c in ("blue", "green", "red") for kind in ("abs_pose", "to_pinch")},
    "sawyer/joints/angle": ("sawyer_joints_angle", 7),
    "sawyer/joints/torque": ("sawyer_joints_torque", 7),
    "sawyer/joints/velocity": ("sawyer_joints_velocity", 7),
    "sawyer/pinch/pose": ("sawyer_pinch_pose", 7),
    "sawyer/tcp/pose": ("sawyer_tcp_pose", 7),
    "sawyer/tcp/velocity": ("sawyer_tcp_velocity", 6),
    "wrist/force": ("wrist_force", 3),
    "wrist/torque": ("wrist_torque", 3),
}
# The proprioception of the released vision agents (interactive imitation learning set).
PROPRIO_KEYS = ("gripper/joints/angle", "sawyer/joints/angle", "sawyer/pinch/pose", "sawyer/tcp/pose")
ObsMode = Literal["state", "vision", "both"]


def stack_depth(released_name: str) -> int:
    """Frames stacked for a released observation name."""
    return ACTION_STACK_DEPTH if released_name == "action/environment" else STACK_DEPTH


STATE_DIMS = sum(n * stack_depth(k) for k, (_, n) in STATE_KEYS.items())  # 292


def state_vector(obs: dict[str, np.ndarray]) -> np.ndarray:
    """The released policies' input: the 18 stacked state observations, flattened and
    concatenated in alphabetical order of their released names (292 float32)."""
    return np.concatenate([obs[key] for key, _ in STATE_KEYS.values()]).astype(np.float32)


class RGBStackingEnv(gym.Env):
    """Stack red on blue in the RGB-stacking cell (see module docstring)."""

    action_layout = STACKING  # the arm's x, y, z, yaw in [-1, 1], then the gripper's class
    reward_range = (0.0, 1.0)  # sparse and shaped rewards alike (the critic's support: robotime.run.contract)

    metadata = {"render_modes": ["rgb_array"], "render_fps": round(1 / CONTROL_TIMESTEP)}

    def __init__(
        self,
        triplet: str = "1",
        obs_mode: ObsMode = "state",
        image_size: int = 128,
        reward: Literal["sparse", "shaped"] = "sparse",
        floor_check: Literal["released", "basket"] = "released",
        episode_steps: int = EPISODE_STEPS,
    ):
        triplet = str(triplet)
        for name, value, choices in (("triplet", triplet, TRIPLETS), ("obs_mode", obs_mode, OBS_MODES),
                                     ("reward", reward, ("sparse", "shaped")),
                                     ("floor_check", floor_check, FLOOR_CHECKS)):
            if value not in choices:
                raise ValueError(f"unknown rgb-stacking {name} {value!r}; choose one of {choices}")
        if image_size < 16:
            raise ValueError(f"image_size must be at least 16 pixels; got {image_size}")
        self.triplet, self.obs_mode, self.image_size = triplet, obs_mode, image_size
        self.reward_kind, self.floor_check, self.episode_steps = reward, floor_check, episode_steps
        self._substeps = round(CONTROL_TIMESTEP / PHYSICS_TIMESTEP)
        self._scene: Scene | None = None
        self._cameras: dict[str, Any] = {}

        released = list(STATE_KEYS) if obs_mode != "vision" else ["action/environment"]
        self._stacked = sorted(set(released) | set(PROPRIO_KEYS))
        spaces: dict[str, gym.Space] = {"proprio": self._box(sum(STATE_KEYS[k][1] * STACK_DEPTH for k in PROPRIO_KEYS))}
        for name in released:
            spaces[STATE_KEYS[name][0]] = self._box(STATE_KEYS[name][1] * stack_depth(name))
        if obs_mode != "state":
            for cam in FRONT_CAMERAS:
                spaces[cam] = gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        self.observation_space = gym.spaces.Dict(spaces)
        self._released_outputs = released
        self.action_space = gym.spaces.Box(np.array([-1, -1, -1, -1, 0], np.float32), np.ones(5, np.float32),
                                           dtype=np.float32)

    @staticmethod
    def _box(n: int) -> gym.spaces.Box:
        return gym.spaces.Box(-np.inf, np.inf, (n,), np.float32)

    # -- scene -----------------------------------------------------------------------
    def draw_object_ids(self, rng: np.random.Generator) -> tuple[str, str, str]:
        """The red, green, blue RGB-object ids of an episode (drawn for train/heldout)."""
        from dm_robotics.manipulation.props.rgb_objects import rgb_object

        if self.triplet in TEST_TRIPLETS:
            return tuple(rgb_object.PROP_TRIPLETS_TEST[f"rgb_test_triplet{self.triplet}"].ids)
        # As rgb_object's rgb_train_random / rgb_heldout_random: each colour drawn
        # independently from the set (sorted: the package's lists come from sets).
        pool = sorted(rgb_object.RGB_OBJECTS_TRAIN_SET if self.triplet == "train"
                      else rgb_object.RGB_OBJECTS_HELDOUT_SET)
        return tuple(str(x) for x in rng.choice(pool, 3))

    def _load(self, object_ids: tuple[str, str, str]) -> Scene:
        if self._scene is not None and self._scene.object_ids == object_ids:
            return self._scene
        from robotime.tasks.rgb_stacking.scene import build_scene

        self.close()
        self._scene = build_scene(object_ids)
        self._labels = rewards.geom_labels(self._scene.geom_names, self.floor_check)
        if self.obs_mode != "state":
            self._cameras = self._make_cameras()
        return self._scene

    def _make_cameras(self) -> dict[str, Any]:
        """Renderers of the two front basket cameras, as MoMa's camera sensors render
        them: the basket model's camera poses and field of view (35 degrees; the released
        configuration's fovy of 30 only enters the intrinsics it reports), no shadows."""
        from dm_control.mujoco import Camera
        from dm_control.mujoco.wrapper.mjbindings import enums

        cameras = {}
        for name in FRONT_CAMERAS:
            cam = Camera(self.scene.physics, height=self.image_size, width=self.image_size, camera_id=f"base/{name}")
            cam.scene.flags[enums.mjtRndFlag.mjRND_SHADOW] = 0
            cameras[name] = cam
        return cameras

    @property
    def scene(self) -> Scene:
        if self._scene is None:
            raise RuntimeError("call reset() before using the environment")
        return self._scene

    # -- gymnasium API ---------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        scene = self._load(self.draw_object_ids(self.np_random))
        scene.reset(np.random.RandomState(int(self.np_random.integers(2**31))))
        # The released environment's reset ends with one no-op control step.
        self._actuate(np.zeros(4), GRIPPER_OPEN)
        self._t = 0
        return self._observe(first=True)

    def step(self, action: np.ndarray):
        a = np.asarray(action, np.float32).reshape(-1)
        if a.shape != (5,) or not np.all(np.isfinite(a)):
            raise ValueError(f"rgb-stacking actions are 5 finite floats (arm x, y, z, yaw, gripper); got {action!r}")
        self._actuate(np.clip(a[:4], -1.0, 1.0) * MAX_VELOCITY, GRIPPER_CLOSE if a[4] >= 0.5 else GRIPPER_OPEN)
        self._t += 1
        obs, info = self._observe(first=False)
        reward = info["sparse_reward"] if self.reward_kind == "sparse" else info["shaped_reward"]
        return obs, float(reward), False, self._t >= self.episode_steps, info

    def render(self) -> np.ndarray:
        """The two front cameras side by side (needs a MuJoCo GL backend)."""
        if not self._cameras:
            self._cameras = self._make_cameras()
        return np.concatenate([self._cameras[c].render() for c in FRONT_CAMERAS], axis=1)

    def close(self) -> None:
        self._cameras = {}  # their rendering contexts belong to the physics, freed with it
        if self._scene is not None:
            self._scene.physics.free()
            self._scene = None

    def set_state(self, object_poses: np.ndarray, tcp_pose: np.ndarray | None = None,
                  settle_steps: int = 0) -> tuple[dict, dict]:
        """Place the objects (3 x 7: position + quaternion wxyz of red, green, blue) and
        optionally the TCP (x, y, z, yaw; pointing down), then run ``settle_steps``
        physics steps with the arm held still. Returns (observation, info); every frame
        of the stacks repeats the new state."""
        scene = self.scene
        physics = scene.physics
        poses = np.asarray(object_poses, np.float64).reshape(3, 7)
        for prop, joint, pose in zip(scene.props, scene.prop_joints, poses):
            prop.set_pose(physics, pose[:3], pose[3:] / np.linalg.norm(pose[3:]))
            physics.bind(joint).qvel = 0.0
        if tcp_pose is not None:
            x, y, z, yaw = np.asarray(tcp_pose, np.float64)
            scene.place_tcp(np.array([x, y, z]), _down_quat(yaw), np.random.RandomState(0))
        physics.bind(scene.arm.actuators).ctrl = 0.0
        physics.forward()
        if settle_steps:
            physics.step(settle_steps)
            physics.forward()
        self._gripper_angle = scene.readers["robot0_gripper_pos"]()
        return self._observe(first=True)

    # -- control and observation -----------------------------------------------------
    def _actuate(self, arm: np.ndarray, gripper: float) -> None:
        """Send one command through the effectors and simulate one control step.

        Sensors are read after a forward pass, as in the released environment (there
        the actuator hooks mark dm_control's physics dirty after every physics step, so
        the first sensor read recomputes it): force and torque sensors then hold the
        values of the current state, not those of the last integration step.
        """
        physics = self.scene.physics
        self.scene.arm_effector.set_control(physics, arm.astype(np.float32))
        self.scene.gripper_effector.set_control(physics, np.array([gripper], np.float32))
        physics.step(self._substeps - GRIPPER_VELOCITY_STEPS)
        physics.forward()
        self._gripper_angle = self.scene.readers["robot0_gripper_pos"]()
        physics.step(GRIPPER_VELOCITY_STEPS)
        physics.forward()

    def _frame(self) -> dict[str, np.ndarray]:
        """This step's released observations (unstacked), as float32 vectors."""
        scene = self.scene
        read = {k: np.asarray(f(), np.float32).reshape(-1) for k, f in scene.readers.items()}
        angle = read["robot0_gripper_pos"]
        frame = {
            "action/environment": np.concatenate([scene.arm_spy.previous_action,
                                                  scene.gripper_spy.previous_action]).astype(np.float32),
            "gripper/grasp": read["robot0_gripper_grasp"],
            "gripper/joints/angle": angle,
            "gripper/joints/velocity": (angle - np.asarray(self._gripper_angle, np.float32)).reshape(-1),
            "sawyer/joints/angle": read["robot0_arm_joint_pos"],
            "sawyer/joints/torque": read["robot0_arm_joint_torques"],
            "sawyer/joints/velocity": read["robot0_arm_joint_vel"],
            "sawyer/pinch/pose": read["robot0_tcp_pose"],
            "sawyer/tcp/pose": read["robot0_wrist_site_pose"],
            "sawyer/tcp/velocity": read["robot0_wrist_site_vel_world"],
            "wrist/force": read["robot0_wrist_force"],
            "wrist/torque": read["robot0_wrist_torque"],
        }
        for c in OBJECT_NAMES:
            pose = read[f"rgb_object_{c}_pose"]
            frame[f"rgb30_{c}/abs_pose"] = pose
            frame[f"rgb30_{c}/to_pinch"] = pose - frame["sawyer/pinch/pose"]
        return frame

    def _observe(self, first: bool) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        frame = self._frame()
        if first:
            self._stacks = {k: deque([frame[k]] * stack_depth(k), maxlen=stack_depth(k)) for k in self._stacked}
        else:
            for k in self._stacked:
                self._stacks[k].appendleft(frame[k])
        stacked = {k: np.concatenate(self._stacks[k]) for k in self._stacked}
        obs = {"proprio": np.concatenate([stacked[k] for k in PROPRIO_KEYS])}
        obs.update({STATE_KEYS[k][0]: stacked[k] for k in self._released_outputs})
        if self.obs_mode != "state":
            obs.update({name: self._cameras[name].render() for name in FRONT_CAMERAS})
        return {k: obs[k] for k in self.observation_space.spaces}, self._info(frame)

    def contact_pairs(self) -> set[frozenset]:
        """Pairs of reward labels in touch (``rewards.RED``, ``BLUE``, ``ROBOT``, ``FLOOR``)."""
        contact = self.scene.physics.data.ptr.contact
        return rewards.contact_pairs(contact.geom, contact.dist, self._labels)

    def _info(self, frame: dict[str, np.ndarray]) -> dict[str, Any]:
        scene = self.scene
        red, blue = (scene.props[i].get_pose(scene.physics)[0] for i in (0, 2))
        sparse = rewards.sparse_reward(red, blue, self.contact_pairs())
        return {"sparse_reward": sparse, "shaped_reward": rewards.shaped_reward(frame),
                "success": bool(sparse == 1.0), "triplet": self.triplet, "object_ids": scene.object_ids}


def _down_quat(yaw: float) -> np.ndarray:
    """Quaternion wxyz of the TCP pointing down (roll pi) with yaw ``yaw`` (Euler XYZ)."""
    from dm_robotics.transformations import transformations as tr

    return tr.euler_to_quat(np.array([np.pi, 0.0, yaw]), ordering="XYZ")
