"""The action distribution every policy in robotime speaks: teachers, students, stores.

An action is a float vector: ``arm_dims`` continuous entries in [-1, 1], then, for a layout
with a gripper, the gripper command as a class index (0 = open, 1 = close). ``ActionLayout``
says which; the stacking tasks' layout (``STACKING``) is the arm's Cartesian velocity in x,
y, z and its rotation about z, then the gripper.

These are the policy's units, the ones every teacher, store and learner speaks; an
environment's own bounds [low, high] are mapped onto them (``robotime.run.contract``). An
``ActionDistribution`` in an environment's units carries those ``bounds`` (made by
``to_bounds``: ``robotime.policy.Policy.distribution``), and its mode and samples are clipped
to them instead.

The distribution is a diagonal Gaussian over the continuous dimensions times, with a gripper,
a categorical over its two classes. Its parameters are plain arrays (``mean``, ``std``,
``gripper_logits``; without a gripper ``gripper_logits`` has no entries) so that they can be
stored with every step (the behaviour's and the teacher's, the teacher's computed when the
step is stored, so that the learner never calls the teacher) and evaluated again later by the
learner with jax.numpy: the functions below take the array module ``xp`` (numpy or
jax.numpy) as an argument, and read the layout from the parameters' shapes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

GRIPPER_CLASSES = 2
PARAM_KEYS = ("mean", "std", "gripper_logits")
LOG_2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True)
class ActionLayout:
    """What an action vector holds: ``arm_dims`` continuous dimensions in [-1, 1] and,
    when ``gripper``, one more entry, the gripper's class (0 open, 1 close)."""

    arm_dims: int = 4
    gripper: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.arm_dims, int) or self.arm_dims < 1:
            raise ValueError(f"an action layout needs at least one continuous dimension; got arm_dims={self.arm_dims!r}")

    @property
    def action_dims(self) -> int:
        """Entries of one action vector."""
        return self.arm_dims + int(self.gripper)

    @property
    def gripper_classes(self) -> int:
        return GRIPPER_CLASSES if self.gripper else 0

    def param_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-step shapes of the distribution's parameter arrays."""
        return {"mean": (self.arm_dims,), "std": (self.arm_dims,), "gripper_logits": (self.gripper_classes,)}

    def to_json(self) -> dict[str, Any]:
        """The layout as policy files and episode stores record it."""
        return {"arm_dims": self.arm_dims, "arm_low": -1.0, "arm_high": 1.0, "gripper_classes": self.gripper_classes}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "ActionLayout":
        """The layout ``to_json`` wrote; a ValueError names a layout robotime cannot act with."""
        if not isinstance(data, Mapping) or (data.get("arm_low"), data.get("arm_high")) != (-1.0, 1.0) \
                or data.get("gripper_classes") not in (0, GRIPPER_CLASSES):
            raise ValueError(f"the action layout {data} is not one robotime acts with: continuous dimensions in "
                             f"[-1, 1] and {GRIPPER_CLASSES} gripper classes or none")
        return cls(int(data["arm_dims"]), data["gripper_classes"] > 0)

    @classmethod
    def of(cls, params: Mapping[str, Any]) -> "ActionLayout":
        """The layout of distribution parameters ``(..., .)``, read from their shapes."""
        return cls(int(np.shape(params["mean"])[-1]), int(np.shape(params["gripper_logits"])[-1]) > 0)


STACKING = ActionLayout(arm_dims=4, gripper=True)  # ministack and RGB-stacking
ARM_DIMS = STACKING.arm_dims  # the stacking tasks' arm: x, y, z, yaw
ACTION_DIMS = STACKING.action_dims


def log_prob(params: Mapping[str, Any], actions: Any, xp: Any = np) -> Any:
    """log π(a|s) of actions ``(..., action_dims)`` under parameters ``(..., ·)``."""
    mean, std = params["mean"], params["std"]
    d = mean.shape[-1]
    z = (actions[..., :d] - mean) / std
    arm_lp = -0.5 * xp.sum(z * z + 2.0 * xp.log(std) + LOG_2PI, axis=-1)
    logits = params["gripper_logits"]
    if logits.shape[-1] == 0:
        return arm_lp
    grip = actions[..., d]
    log_norm = logits - xp.max(logits, axis=-1, keepdims=True)
    log_norm = log_norm - xp.log(xp.sum(xp.exp(log_norm), axis=-1, keepdims=True))
    grip_idx = grip.astype(xp.int32)
    grip_lp = xp.take_along_axis(log_norm, grip_idx[..., None], axis=-1)[..., 0]
    return arm_lp + grip_lp


def mode(params: Mapping[str, Any], xp: Any = np) -> Any:
    """The most likely action, with the arm clipped to the action bounds [-1, 1]."""
    arm = xp.clip(params["mean"], -1.0, 1.0)
    if params["gripper_logits"].shape[-1] == 0:
        return arm
    grip = xp.argmax(params["gripper_logits"], axis=-1).astype(arm.dtype)
    return xp.concatenate([arm, grip[..., None]], axis=-1)


def gripper_probs(params: Mapping[str, Any], xp: Any = np) -> Any:
    logits = params["gripper_logits"]
    e = xp.exp(logits - xp.max(logits, axis=-1, keepdims=True))
    return e / xp.sum(e, axis=-1, keepdims=True)


@dataclass(frozen=True)
class ActionDistribution:
    """A batch of action distributions held as numpy arrays (leading batch axis), in the
    policy's units [-1, 1], or in the units of ``bounds``, (low, high) per continuous dimension."""

    mean: np.ndarray
    std: np.ndarray
    gripper_logits: np.ndarray
    bounds: tuple[np.ndarray, np.ndarray] | None = None

    def __post_init__(self) -> None:
        b = self.mean.shape[:-1]
        if self.mean.ndim < 1 or self.mean.shape[-1] < 1 or self.std.shape != self.mean.shape:
            raise ValueError(f"arm mean and std must have one shape (..., arm_dims), arm_dims >= 1; got "
                             f"{self.mean.shape} and {self.std.shape}")
        if self.gripper_logits.shape not in (b + (GRIPPER_CLASSES,), b + (0,)):
            raise ValueError(f"gripper_logits must have shape {b + (GRIPPER_CLASSES,)} (a gripper) or {b + (0,)} "
                             f"(none); got {self.gripper_logits.shape}")
        if not np.all(self.std > 0):
            wrong = ~(self.std > 0)  # NaN too
            dims = [int(d) for d in np.unique(np.nonzero(wrong)[-1])]
            value = float(self.std[..., dims[0]][wrong[..., dims[0]]].flat[0])
            raise ValueError(f"arm std must be positive in every dimension; dimension {dims[0]} has std {value:g}"
                             + (f" (so do dimensions {dims[1:]})" if dims[1:] else "")
                             + ": give each a positive floor, e.g. np.maximum(std, 1e-3)")

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> "ActionDistribution":
        missing = [k for k in PARAM_KEYS if k not in params]
        if missing:
            raise ValueError(f"action distribution parameters lack {missing}; expected keys {PARAM_KEYS}")
        return cls(*(np.asarray(params[k], np.float32) for k in PARAM_KEYS))

    @property
    def layout(self) -> ActionLayout:
        return ActionLayout.of(self.params())

    def params(self) -> dict[str, np.ndarray]:
        return {"mean": self.mean, "std": self.std, "gripper_logits": self.gripper_logits}

    def _arm_bounds(self) -> tuple[Any, Any]:
        return (-1.0, 1.0) if self.bounds is None else self.bounds

    def to_bounds(self, low: np.ndarray, high: np.ndarray) -> "ActionDistribution":
        """This distribution of the policy's units in the units of bounds [low, high] per
        continuous dimension: -1 is ``low``, 1 is ``high``."""
        if self.bounds is not None:
            raise ValueError("this distribution is in an environment's units already")
        low, high = np.asarray(low, np.float32), np.asarray(high, np.float32)
        half = (high - low) / 2.0
        return ActionDistribution((low + (self.mean + 1.0) * half).astype(np.float32),
                                  (self.std * half).astype(np.float32), self.gripper_logits, (low, high))

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """Draw actions; the arm part is clipped to the bounds, [-1, 1] (the env clips as well)."""
        low, high = self._arm_bounds()
        arm = np.clip(self.mean + self.std * rng.standard_normal(self.mean.shape), low, high).astype(np.float32)
        if self.gripper_logits.shape[-1] == 0:
            return arm
        p_close = gripper_probs(self.params())[..., 1]
        grip = (rng.random(p_close.shape) < p_close).astype(np.float32)
        return np.concatenate([arm, grip[..., None]], axis=-1).astype(np.float32)

    def log_prob(self, actions: np.ndarray) -> np.ndarray:
        return log_prob(self.params(), np.asarray(actions, np.float32))

    def mode(self) -> np.ndarray:
        """The most likely action, the arm clipped to the bounds, [-1, 1]."""
        if self.bounds is None:
            return mode(self.params()).astype(np.float32)
        arm = np.clip(self.mean, *self.bounds).astype(np.float32)
        if self.gripper_logits.shape[-1] == 0:
            return arm
        grip = np.argmax(self.gripper_logits, axis=-1).astype(np.float32)
        return np.concatenate([arm, grip[..., None]], axis=-1)

    def __getitem__(self, idx: Any) -> "ActionDistribution":
        return ActionDistribution(self.mean[idx], self.std[idx], self.gripper_logits[idx], self.bounds)
