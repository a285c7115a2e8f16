"""The environment contract: what a run needs of an environment, checked on one reset and
one step before anything is collected, so that no robot time goes into a run that would fail.

- Episodes end: the environment has an ``episode_steps`` attribute, a ``TimeLimit``
  wrapper or a registered ``max_episode_steps``.
- Observations are a ``Dict`` of arrays; a plain ``Box`` is taken as one key, ``state``.
- Actions are a ``Box`` of shape ``(5,)``: the arm x, y, z, yaw in [-1, 1], then the gripper
  class (0 open, 1 close).
- Rewards and success come from each step's ``info`` where it has them: ``sparse_reward``
  (what the critic learns from; else the step's reward), ``shaped_reward`` (what MPO learns
  from; else the sparse one) and ``success`` (the task is solved at this step; else
  Gymnasium-Robotics' ``is_success``, else a positive sparse reward).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import TimeLimit, TransformObservation

from robotime.config import ConfigError
from robotime.distributions import ACTION_DIMS

STATE_KEY = "state"  # the key a Box observation is given
INFO_KEYS = ("success", "sparse_reward", "shaped_reward")  # what robotime reads of a step's info


class StepInfo(gym.Wrapper):
    """Gives every step's ``info`` the keys robotime reads, from the step itself where the
    environment does not (the module docstring says which)."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        sparse = info.setdefault("sparse_reward", float(reward))
        info.setdefault("shaped_reward", sparse)
        info.setdefault("success", bool(info.get("is_success", sparse > 0)))
        return obs, reward, terminated, truncated, info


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
    """The environment ready for a run (Box observations wrapped into a Dict, the step's
    info completed), after one reset and one step with the arm still and the gripper open;
    each violation of the contract (module docstring) is one error naming the fix."""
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
    _, reward, _, _, info = env.step(np.zeros(ACTION_DIMS, np.float32))
    if not all(k in info for k in INFO_KEYS):
        if np.ndim(reward) != 0 or not np.issubdtype(np.asarray(reward).dtype, np.number):
            raise ConfigError(f"the environment's step gave the reward {reward!r}; robotime reads one number per "
                              "step, or 'sparse_reward' in the step's info")
        env = StepInfo(env)
    return env
