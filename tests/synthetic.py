"""Synthetic episodes in the team's format, for tests of anything that consumes episodes."""

from __future__ import annotations

from typing import Any

import numpy as np

from robotime.distributions import ACTION_DIMS, ARM_DIMS, GRIPPER_CLASSES, ActionDistribution

STATE_OBS = {"proprio": (11,), "objects": (21,)}
CAMERAS = ("camera_left", "camera_right")


def synthetic_obs_spec(image_size: int | None = None) -> dict[str, dict[str, Any]]:
    """Spec ``obs`` entry: state keys, plus two RGB cameras when ``image_size`` is given."""
    spec = {k: {"shape": list(shape), "dtype": "float32"} for k, shape in STATE_OBS.items()}
    if image_size is not None:
        spec.update({c: {"shape": [image_size, image_size, 3], "dtype": "uint8"} for c in CAMERAS})
    return spec


def synthetic_spec(image_size: int | None = None, **fields: Any) -> dict[str, Any]:
    """A store spec for synthetic episodes; ``fields`` override or add entries."""
    spec = {
        "task": "synthetic",
        "triplet": "none",
        "teacher": "random",
        "obs": synthetic_obs_spec(image_size),
        "action_dims": ACTION_DIMS,
    }
    spec.update(fields)
    return spec


def _random_params(rng: np.random.Generator, length: int) -> dict[str, np.ndarray]:
    return {
        "mean": rng.uniform(-1, 1, (length, ARM_DIMS)).astype(np.float32),
        "std": rng.uniform(0.05, 0.5, (length, ARM_DIMS)).astype(np.float32),
        "gripper_logits": rng.normal(size=(length, GRIPPER_CLASSES)).astype(np.float32),
    }


def synthetic_episode(
    rng: np.random.Generator, length: int = 20, image_size: int | None = None, success: bool = False
) -> dict[str, Any]:
    """A random episode of ``length`` steps; ``success`` puts sparse reward 1 on the last steps."""
    obs: dict[str, np.ndarray] = {
        k: rng.normal(size=(length + 1, *shape)).astype(np.float32) for k, shape in STATE_OBS.items()
    }
    if image_size is not None:
        for camera in CAMERAS:
            obs[camera] = rng.integers(0, 256, (length + 1, image_size, image_size, 3), dtype=np.uint8)
    behaviour = _random_params(rng, length)
    rewards = np.zeros(length, np.float32)
    if success:
        rewards[-max(1, length // 4) :] = 1.0
    return {
        "obs": obs,
        "actions": ActionDistribution.from_params(behaviour).sample(rng),
        "rewards": rewards,
        "shaped_rewards": rng.uniform(0, 1, length).astype(np.float32),
        "discounts": np.ones(length, np.float32),
        "success": rewards == 1.0,
        "behaviour": behaviour,
        "teacher": _random_params(rng, length),
    }


def synthetic_meta(seed: int = 0, policy: str = "teacher", **fields: Any) -> dict[str, Any]:
    return {"task": "synthetic", "triplet": "none", "teacher": "random", "policy": policy, "seed": seed, **fields}
