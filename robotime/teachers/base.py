"""What a teacher is: anything that maps a batch of observations to an action distribution."""

from __future__ import annotations

from typing import Protocol

import gymnasium as gym
import numpy as np

from robotime.distributions import ActionDistribution
from robotime.spaces import action_layout, batch_obs


class Teacher(Protocol):
    """Maps batched observations (dict of arrays with a leading batch axis; privileged
    keys allowed) to an ``ActionDistribution`` with the same batch size."""

    def __call__(self, obs: dict[str, np.ndarray]) -> ActionDistribution: ...


def check_teacher(teacher: Teacher, env: gym.Env, obs: dict[str, np.ndarray]) -> None:
    """Fail early, with the fix, when a teacher does not fit an environment."""
    dist = teacher(batch_obs(obs))
    if not isinstance(dist, ActionDistribution):
        raise TypeError(
            f"a teacher must return robotime.distributions.ActionDistribution; {type(teacher).__name__} "
            f"returned {type(dist).__name__}"
        )
    if dist.layout != action_layout(env):
        raise ValueError(f"the teacher acts with {dist.layout}; the environment's actions are {action_layout(env)}")
    if dist.mean.shape[0] != 1:
        raise ValueError(f"the teacher returned a batch of {dist.mean.shape[0]} for a batch of 1 observation")
    if not all(np.all(np.isfinite(p)) for p in dist.params().values()):
        raise ValueError(f"the teacher returned non-finite distribution parameters: {dist.params()}")
