"""ministack: a small, fast stacking task with the interface of RGB-stacking.

Actions (float32, 5): Cartesian velocity of the pinch point in x, y, z and rotation
about z, each in [-1, 1] (scaled to ``MAX_VELOCITY``, integrated into a target that is
clipped to the workspace box), then the gripper command (< 0.5 open, >= 0.5 close).

Observations (dict):
  proprio      float32 (8): pinch position (3), yaw (1), finger gap (1), grasp flag (1),
               sin and cos of twice the yaw (2: the parallel gripper is symmetric under a half turn)
  previous_action float32 (5): the last action as executed (arm clipped, gripper 0/1)
  objects      float32 (36): red, green, blue poses, each position (3) + quaternion wxyz (4),
               then each object's position relative to the pinch point (3 x 3), as in RGB-stacking,
               then each object's yaw relative to the gripper's as sin and cos of twice the
               difference (3 x 2): the angle a grasp must turn through, continuous across the
               half-turn symmetry, which the raw quaternion leaves a network to work out
  object_sizes float32 (9):  half extents of red, green, blue in their resting frames
  camera_left, camera_right  uint8 (H, W, 3), only in the ``vision`` and ``both`` modes

``objects`` and ``object_sizes`` are privileged state: the ``vision`` mode leaves them out.

Reward: sparse 1 in a step where red rests on blue (see ``rewards.py``), else 0; the
staged shaped reward is in ``info["shaped_reward"]`` (or the reward itself with
``reward="shaped"``). Episodes last ``EPISODE_STEPS`` steps and end by truncation.
Episode success, as in RGB-stacking: the sparse reward is 1 at the final step.
"""

from __future__ import annotations

from typing import Any, Literal

import gymnasium as gym
import mujoco
import numpy as np

from robotime.distributions import STACKING
from robotime.tasks.ministack import rewards
from robotime.tasks.ministack.scene import (
    CAMERAS, CONTROL_TIMESTEP, FINGER_MAX, OBJECT_NAMES, PHYSICS_TIMESTEP, WORKSPACE_HIGH,
    WORKSPACE_LOW, build_mjcf,
)
from robotime.tasks.ministack.shapes import TRIPLET_NAMES, Triplet, triplet_for_episode

EPISODE_STEPS = 100
MAX_VELOCITY = np.array([0.15, 0.15, 0.15, 1.5])  # m/s, m/s, m/s, rad/s
OBS_MODES = ("state", "vision", "both")
SPAWN_HALF = 0.09  # objects and gripper start in [-SPAWN_HALF, SPAWN_HALF]^2
PROPRIO_DIMS = 8
OBJECT_DIMS = 36

ObsMode = Literal["state", "vision", "both"]


def yaw_of(quats: np.ndarray) -> np.ndarray:
    """Rotation about z of unit quaternions wxyz ``(..., 4)``: the yaw of objects lying on a face,
    as the observations give their poses (a single quaternion gives a 0-d array)."""
    w, x, y, z = np.moveaxis(quats, -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


class MiniStackEnv(gym.Env):
    """Stack red on blue, with green as a distractor (see module docstring)."""

    action_layout = STACKING  # the arm's x, y, z, yaw in [-1, 1], then the gripper's class
    reward_range = (0.0, 1.0)  # sparse and shaped rewards alike (the critic's support: robotime.run.contract)

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(1 / CONTROL_TIMESTEP)}

    def __init__(
        self,
        triplet: str = "1",
        obs_mode: ObsMode = "state",
        image_size: int = 64,
        reward: Literal["sparse", "shaped"] = "sparse",
        episode_steps: int = EPISODE_STEPS,
    ):
        triplet = str(triplet)
        if triplet not in TRIPLET_NAMES:
            raise ValueError(f"unknown ministack triplet {triplet!r}; choose one of {TRIPLET_NAMES}")
        if obs_mode not in OBS_MODES:
            raise ValueError(f"unknown obs_mode {obs_mode!r}; choose one of {OBS_MODES}")
        if reward not in ("sparse", "shaped"):
            raise ValueError(f"unknown reward {reward!r}; choose 'sparse' or 'shaped'")
        if image_size < 16:
            raise ValueError(f"image_size must be at least 16 pixels; got {image_size}")
        self.triplet_name, self.obs_mode, self.image_size = triplet, obs_mode, image_size
        self.reward_kind, self.episode_steps = reward, episode_steps
        self._substeps = round(CONTROL_TIMESTEP / PHYSICS_TIMESTEP)
        self._renderer: mujoco.Renderer | None = None
        self.triplet: Triplet | None = None
        self.action_space = gym.spaces.Box(
            np.array([-1, -1, -1, -1, 0], np.float32), np.ones(5, np.float32), dtype=np.float32
        )
        spaces: dict[str, gym.Space] = {
            "proprio": gym.spaces.Box(-np.inf, np.inf, (PROPRIO_DIMS,), np.float32),
            "previous_action": gym.spaces.Box(-1.0, 1.0, (5,), np.float32),
        }
        if obs_mode in ("state", "both"):
            spaces["objects"] = gym.spaces.Box(-np.inf, np.inf, (OBJECT_DIMS,), np.float32)
            spaces["object_sizes"] = gym.spaces.Box(0, np.inf, (9,), np.float32)
        if obs_mode in ("vision", "both"):
            for cam in CAMERAS:
                spaces[cam] = gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        self.observation_space = gym.spaces.Dict(spaces)
        self._load(triplet_for_episode(triplet, np.random.default_rng(0)))

    # -- model -----------------------------------------------------------------------
    def _load(self, triplet: Triplet) -> None:
        if triplet == self.triplet:
            return
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(triplet))
        self.data = mujoco.MjData(self.model)
        self.triplet = triplet
        m = self.model
        gid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
        self.geom_ids = {
            "red": gid("red"), "green": gid("green"), "blue": gid("blue"),
            "floor": gid("floor"), "walls": [gid(f"wall_{i}") for i in range(4)],
            "fingers": [gid("finger_left"), gid("finger_right")], "palm": gid("palm"),
        }
        joints = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{n}_joint") for n in OBJECT_NAMES]
        self._obj_qpos = [int(m.jnt_qposadr[j]) for j in joints]
        self._obj_dof = [int(m.jnt_dofadr[j]) for j in joints]
        self._sizes = np.concatenate([s.half_extents for s in triplet.shapes]).astype(np.float32)
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _render_camera(self, name: str) -> np.ndarray:
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.image_size, self.image_size)
        self._renderer.update_scene(self.data, camera=name)
        return self._renderer.render().copy()

    # -- gymnasium API ---------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        self._load(triplet_for_episode(self.triplet_name, rng))
        d = self.data
        mujoco.mj_resetData(self.model, d)
        placed: list[tuple[np.ndarray, float]] = []
        for i, shape in enumerate(self.triplet.shapes):
            r = shape.footprint_radius
            for _ in range(200):
                xy = rng.uniform(-SPAWN_HALF, SPAWN_HALF, 2)
                if all(np.linalg.norm(xy - p) > r + q + 0.01 for p, q in placed):
                    break
            placed.append((xy, r))
            adr = self._obj_qpos[i]
            d.qpos[adr:adr + 3] = [xy[0], xy[1], shape.half_extents[2] + 1e-4]
            d.qpos[adr + 3:adr + 7] = _yaw_quat(rng.uniform(-np.pi, np.pi))
        start = np.array([*rng.uniform(-SPAWN_HALF, SPAWN_HALF, 2), rng.uniform(0.12, 0.2),
                          rng.uniform(-np.pi / 4, np.pi / 4)])
        d.qpos[:4] = start
        d.qpos[4:6] = FINGER_MAX
        self._target = start.copy()
        d.ctrl[:4] = start
        d.ctrl[4:6] = FINGER_MAX
        mujoco.mj_forward(self.model, d)
        for _ in range(5):  # let the objects settle on the floor
            mujoco.mj_step(self.model, d)
        self._prev_action = np.zeros(5, np.float32)
        self._t = 0
        contacts = self.contacts()
        return self._observation(contacts), self._info(contacts)

    def step(self, action: np.ndarray):
        a = np.asarray(action, np.float32).reshape(-1)
        if a.shape != (5,) or not np.all(np.isfinite(a)):
            raise ValueError(f"ministack actions are 5 finite floats (arm x, y, z, yaw, gripper); got {action!r}")
        arm = np.clip(a[:4], -1.0, 1.0)
        d = self.data
        self._target = np.clip(self._target + arm * MAX_VELOCITY * CONTROL_TIMESTEP, WORKSPACE_LOW, WORKSPACE_HIGH)
        # Keep the target within reach of the actual pose so that a blocked gripper does
        # not wind up and then jump.
        self._target = np.clip(self._target, d.qpos[:4] - [0.03, 0.03, 0.03, 0.3], d.qpos[:4] + [0.03, 0.03, 0.03, 0.3])
        d.ctrl[:4] = self._target
        d.ctrl[4:6] = 0.0 if a[4] >= 0.5 else FINGER_MAX
        for _ in range(self._substeps):
            mujoco.mj_step(self.model, d)
        self._prev_action = np.concatenate([arm, [float(a[4] >= 0.5)]]).astype(np.float32)
        self._t += 1
        contacts = self.contacts()
        info = self._info(contacts)
        reward = info["sparse_reward"] if self.reward_kind == "sparse" else info["shaped_reward"]
        truncated = self._t >= self.episode_steps
        return self._observation(contacts), float(reward), False, truncated, info

    def render(self) -> np.ndarray:
        return np.concatenate([self._render_camera(c) for c in CAMERAS], axis=1)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def set_state(self, object_poses: np.ndarray, gripper: np.ndarray | None = None,
                  finger_gap: float | None = None, settle_steps: int = 0) -> tuple[dict, dict]:
        """Place the objects (3 x 7: position + quaternion wxyz, red/green/blue) and
        optionally the gripper (x, y, z, yaw) and finger half gap; then run
        ``settle_steps`` physics steps and return (observation, info)."""
        poses = np.asarray(object_poses, np.float64).reshape(3, 7)
        d = self.data
        for adr, dof, pose in zip(self._obj_qpos, self._obj_dof, poses):
            d.qpos[adr:adr + 7] = pose
            d.qvel[dof:dof + 6] = 0.0
        if gripper is not None:
            d.qpos[:4] = d.ctrl[:4] = self._target = np.asarray(gripper, np.float64)
        if finger_gap is not None:
            d.qpos[4:6] = d.ctrl[4:6] = finger_gap
        mujoco.mj_forward(self.model, d)
        for _ in range(settle_steps):
            mujoco.mj_step(self.model, d)
        contacts = self.contacts()
        return self._observation(contacts), self._info(contacts)

    # -- observation and reward ------------------------------------------------------
    def object_poses(self) -> np.ndarray:
        return np.stack([self.data.qpos[a:a + 7] for a in self._obj_qpos])

    def contacts(self) -> rewards.Contacts:
        return rewards.contacts_from_data(self.data, self.geom_ids)

    def _observation(self, contacts: rewards.Contacts) -> dict[str, np.ndarray]:
        d = self.data
        obs: dict[str, np.ndarray] = {
            "proprio": np.concatenate([d.qpos[:4], [d.qpos[4] + d.qpos[5], float(contacts.grasped is not None),
                                                    np.sin(2 * d.qpos[3]), np.cos(2 * d.qpos[3])]]).astype(np.float32),
            "previous_action": self._prev_action.copy(),
        }
        if self.obs_mode != "vision":
            poses = self.object_poses()
            offsets = poses[:, :3] - d.qpos[None, :3]
            relative_yaw = 2 * (yaw_of(poses[:, 3:]) - d.qpos[3])
            turn = np.stack([np.sin(relative_yaw), np.cos(relative_yaw)], axis=-1)
            obs["objects"] = np.concatenate([poses.reshape(-1), offsets.reshape(-1), turn.reshape(-1)]
                                            ).astype(np.float32)
            obs["object_sizes"] = self._sizes.copy()
        if self.obs_mode != "state":
            for cam in CAMERAS:
                obs[cam] = self._render_camera(cam)
        return obs

    def _info(self, contacts: rewards.Contacts) -> dict[str, Any]:
        poses = self.object_poses()
        sparse = rewards.sparse_reward(poses, contacts)
        shaped = rewards.shaped_reward(self.data.qpos[:3], poses, self._sizes.reshape(3, 3), contacts)
        return {"sparse_reward": sparse, "shaped_reward": shaped, "success": bool(sparse == 1.0),
                "triplet": self.triplet.name}
