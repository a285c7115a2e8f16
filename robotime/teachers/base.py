"""What a teacher is: anything that maps a batch of observations to an action distribution.

A teacher speaks in the policy's units: each continuous action dimension in [-1, 1], which
stands for the environment's bounds [low, high] (a run rescales an environment's own,
``robotime.run.contract``), then the gripper's class where the layout has one. A teacher
whose mean leaves [-1, 1] (beyond ``MEAN_TOLERANCE``), or whose std is not positive, is
refused before an episode is stored, naming the dimension."""

from __future__ import annotations

from typing import Protocol

import gymnasium as gym
import numpy as np

from robotime.distributions import ActionDistribution
from robotime.spaces import action_layout, batch_obs

MEAN_TOLERANCE = 1e-3  # float rounding around the bounds; the mode is clipped to [-1, 1] anyway


class Teacher(Protocol):
    """Maps batched observations (dict of arrays with a leading batch axis; privileged
    keys allowed) to an ``ActionDistribution`` with the same batch size."""

    def __call__(self, obs: dict[str, np.ndarray]) -> ActionDistribution: ...


def check_teacher_params(params: dict[str, np.ndarray], where: str = "at step {step} of an episode") -> None:
    """Refuse a teacher's distribution parameters ``(T, .)`` that are not finite, whose arm
    mean leaves [-1, 1] or whose std is not positive, naming the first dimension that does
    and where (``where``, formatted with the ``step`` of the leading axis)."""
    def first(wrong: np.ndarray) -> tuple[int, int, str]:
        step, dim = (int(i) for i in np.argwhere(wrong)[0])
        return step, dim, " " + where.format(step=step)

    for name, value in params.items():
        if not np.all(np.isfinite(value)):
            _, dim, at = first(~np.isfinite(value))
            raise ValueError(f"the teacher returned a non-finite {name} (NaN or inf) in dimension {dim}{at}")
    mean, std = params["mean"], params["std"]
    if np.any(np.abs(mean) > 1.0 + MEAN_TOLERANCE):
        step, dim, at = first(np.abs(mean) > 1.0 + MEAN_TOLERANCE)
        raise ValueError(f"the teacher's mean action is {mean[step, dim]:g} in dimension {dim}{at}, outside [-1, 1]: "
                         "a teacher speaks in the policy's units, each continuous dimension's [-1, 1] standing for "
                         "the environment's bounds [low, high]; give its mean as 2 * (a - low) / (high - low) - 1 "
                         "(README, 'The environment contract')")
    if not np.all(std > 0):
        step, dim, at = first(~(std > 0))
        raise ValueError(f"the teacher's std is {std[step, dim]:g} in dimension {dim}{at}: it must be positive in "
                         "every dimension; give each a positive floor, e.g. np.maximum(std, 1e-3)")


def check_teacher(teacher: Teacher, env: gym.Env, obs: dict[str, np.ndarray]) -> None:
    """Fail early, with the fix, when a teacher does not fit an environment."""
    dist = teacher(batch_obs(obs))
    if not isinstance(dist, ActionDistribution):
        raise TypeError(
            f"a teacher must return robotime.distributions.ActionDistribution; {type(teacher).__name__} "
            f"returned {type(dist).__name__}"
        )
    if dist.bounds is not None:
        raise ValueError("the teacher returned a distribution in an environment's units (its bounds set); a teacher "
                         "speaks in the policy's [-1, 1]: give the policy itself as the teacher, or "
                         "policy.distribution(obs, units='normalised')")
    if dist.layout != action_layout(env):
        raise ValueError(f"the teacher acts with {dist.layout}; the environment's actions are {action_layout(env)}")
    if dist.mean.shape[0] != 1:
        raise ValueError(f"the teacher returned a batch of {dist.mean.shape[0]} for a batch of 1 observation")
    check_teacher_params(dist.params(), "at the first observation")
