"""The action distribution every policy in robotime speaks: teachers, students, stores.

An action is a float vector of ``ARM_DIMS + 1`` entries: the arm command (Cartesian
velocity in x, y, z and rotation about z, each scaled to [-1, 1]) followed by the
gripper command as a class index (0 = open, 1 = close).

The distribution is a diagonal Gaussian over the arm dimensions times a categorical
over the gripper classes. Its parameters are plain arrays (``mean``, ``std``,
``gripper_logits``) so that they can be stored with every step (DESIGN.md: relabel at
insertion) and evaluated again later by the learner with jax.numpy: the functions
below take the array module ``xp`` (numpy or jax.numpy) as an argument.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

ARM_DIMS = 4
GRIPPER_CLASSES = 2
ACTION_DIMS = ARM_DIMS + 1
PARAM_KEYS = ("mean", "std", "gripper_logits")
LOG_2PI = float(np.log(2.0 * np.pi))


def param_shapes() -> dict[str, tuple[int, ...]]:
    """Per-step shapes of the parameter arrays."""
    return {"mean": (ARM_DIMS,), "std": (ARM_DIMS,), "gripper_logits": (GRIPPER_CLASSES,)}


def log_prob(params: Mapping[str, Any], actions: Any, xp: Any = np) -> Any:
    """log π(a|s) of actions ``(..., ACTION_DIMS)`` under parameters ``(..., ·)``."""
    arm, grip = actions[..., :ARM_DIMS], actions[..., ARM_DIMS]
    mean, std = params["mean"], params["std"]
    z = (arm - mean) / std
    arm_lp = -0.5 * xp.sum(z * z + 2.0 * xp.log(std) + LOG_2PI, axis=-1)
    logits = params["gripper_logits"]
    log_norm = logits - xp.max(logits, axis=-1, keepdims=True)
    log_norm = log_norm - xp.log(xp.sum(xp.exp(log_norm), axis=-1, keepdims=True))
    grip_idx = grip.astype(xp.int32)
    grip_lp = xp.take_along_axis(log_norm, grip_idx[..., None], axis=-1)[..., 0]
    return arm_lp + grip_lp


def mode(params: Mapping[str, Any], xp: Any = np) -> Any:
    """The most likely action, with the arm clipped to the action bounds [-1, 1]."""
    arm = xp.clip(params["mean"], -1.0, 1.0)
    grip = xp.argmax(params["gripper_logits"], axis=-1).astype(arm.dtype)
    return xp.concatenate([arm, grip[..., None]], axis=-1)


def gripper_probs(params: Mapping[str, Any], xp: Any = np) -> Any:
    logits = params["gripper_logits"]
    e = xp.exp(logits - xp.max(logits, axis=-1, keepdims=True))
    return e / xp.sum(e, axis=-1, keepdims=True)


@dataclass(frozen=True)
class ActionDistribution:
    """A batch of action distributions held as numpy arrays (leading batch axis)."""

    mean: np.ndarray
    std: np.ndarray
    gripper_logits: np.ndarray

    def __post_init__(self) -> None:
        b = self.mean.shape[:-1]
        if self.mean.shape[-1:] != (ARM_DIMS,) or self.std.shape != self.mean.shape:
            raise ValueError(
                f"arm mean/std must have shape (..., {ARM_DIMS}); got {self.mean.shape} and {self.std.shape}"
            )
        if self.gripper_logits.shape != b + (GRIPPER_CLASSES,):
            raise ValueError(
                f"gripper_logits must have shape {b + (GRIPPER_CLASSES,)}; got {self.gripper_logits.shape}"
            )
        if not np.all(self.std > 0):
            raise ValueError("arm std must be strictly positive")

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> "ActionDistribution":
        missing = [k for k in PARAM_KEYS if k not in params]
        if missing:
            raise ValueError(f"action distribution parameters lack {missing}; expected keys {PARAM_KEYS}")
        return cls(*(np.asarray(params[k], np.float32) for k in PARAM_KEYS))

    def params(self) -> dict[str, np.ndarray]:
        return {"mean": self.mean, "std": self.std, "gripper_logits": self.gripper_logits}

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """Draw actions; the arm part is clipped to [-1, 1] (the env clips as well)."""
        arm = np.clip(self.mean + self.std * rng.standard_normal(self.mean.shape), -1.0, 1.0)
        p_close = gripper_probs(self.params())[..., 1]
        grip = (rng.random(p_close.shape) < p_close).astype(np.float32)
        return np.concatenate([arm, grip[..., None]], axis=-1).astype(np.float32)

    def log_prob(self, actions: np.ndarray) -> np.ndarray:
        return log_prob(self.params(), np.asarray(actions, np.float32))

    def mode(self) -> np.ndarray:
        return mode(self.params()).astype(np.float32)

    def __getitem__(self, idx: Any) -> "ActionDistribution":
        return ActionDistribution(self.mean[idx], self.std[idx], self.gripper_logits[idx])
