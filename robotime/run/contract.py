"""The environment contract: what a run needs of an environment, checked on one reset and
one step before anything is collected, so that no robot time goes into a run that would fail.

- Episodes end: the environment has an ``episode_steps`` attribute, a ``TimeLimit``
  wrapper or a registered ``max_episode_steps``.
- Observations are a ``Dict`` of arrays; a plain ``Box`` is taken as one key, ``state``.
- Actions are a ``Box`` of shape ``(5,)``: the arm x, y, z, yaw in [-1, 1], then the gripper
  class (0 open, 1 close).
- Every step's ``info`` holds ``success`` (the task is solved at this step),
  ``sparse_reward`` (what the critic learns from) and ``shaped_reward`` (what MPO learns from).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import TimeLimit, TransformObservation

from robotime.config import ConfigError
from robotime.distributions import ACTION_DIMS

STATE_KEY = "state"  # the key a Box observation is given
INFO_KEYS = {
    "success": "whether the task is solved at this step",
    "sparse_reward": "the task reward the critic learns from",
    "shaped_reward": "a denser reward for MPO (the sparse one will do)",
}


def _time_limit(env: gym.Env) -> int | None:
    """The ``max_episode_steps`` of a gymnasium ``TimeLimit`` among ``env``'s wrappers."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, TimeLimit):
            return env._max_episode_steps
        env = env.env
    return None


def episode_limit(env: gym.Env) -> int:
    """The most steps an episode of ``env`` can take: its ``episode_steps`` (robotime's
    tasks), a ``TimeLimit`` wrapper's, or its registered ``max_episode_steps``."""
    limit = (getattr(env.unwrapped, "episode_steps", None) or _time_limit(env)
             or (env.spec.max_episode_steps if env.spec else None))
    if not limit:
        raise ConfigError(f"cannot tell how long episodes of {env.unwrapped} last, so the student replay cannot be sized; "
                          "give the environment an 'episode_steps' attribute (the most steps an episode takes) "
                          "or wrap it in gymnasium.wrappers.TimeLimit(env, max_episode_steps=...)")
    return int(limit)


def dict_observations(env: gym.Env) -> gym.Env:
    """``env`` itself when its observations are a ``Dict``; wrapped into one of key
    ``state`` when they are a ``Box``."""
    space = env.observation_space
    if isinstance(space, gym.spaces.Dict):
        return env
    if isinstance(space, gym.spaces.Box):
        return TransformObservation(env, lambda obs: {STATE_KEY: obs}, gym.spaces.Dict({STATE_KEY: space}))
    raise ConfigError(f"robotime reads observations as a Dict of arrays (or one Box); the environment has {space}: "
                      "wrap it so that it gives a gymnasium.spaces.Dict")


def check_env(env: gym.Env) -> gym.Env:
    """The environment ready for a run (Box observations wrapped into a Dict), after one
    reset and one step with the arm still and the gripper open; each violation of the
    contract (module docstring) is one error naming the fix."""
    env = dict_observations(env)
    episode_limit(env)
    space = env.action_space
    if not isinstance(space, gym.spaces.Box) or space.shape != (ACTION_DIMS,):
        raise ConfigError(f"robotime needs a Box action space of shape ({ACTION_DIMS},) (arm x, y, z, yaw in "
                          f"[-1, 1] and a gripper class 0/1); the environment has {space}")
    obs, _ = env.reset(seed=0)
    expected = set(env.observation_space.spaces)
    if not isinstance(obs, dict) or set(obs) != expected:
        got = sorted(obs) if isinstance(obs, dict) else type(obs).__name__
        raise ConfigError(f"the environment's reset gave observation keys {got}, but its observation space "
                          f"declares {sorted(expected)}: make the two agree")
    _, _, _, _, info = env.step(np.zeros(ACTION_DIMS, np.float32))
    missing = [k for k in INFO_KEYS if k not in info]
    if missing:
        wanted = "; ".join(f"{k!r}: {INFO_KEYS[k]}" for k in missing)
        raise ConfigError(f"the environment's step info lacks {missing} ({wanted}); add them to the info dict "
                          f"it returns (it has {sorted(info)})")
    return env
