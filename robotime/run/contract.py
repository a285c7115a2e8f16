"""The environment contract: what a run needs of an environment, checked on one reset and
one step before anything is collected, so that no robot time goes into a run that would fail.

- Episodes end: the environment has an ``episode_steps`` attribute, a ``TimeLimit``
  wrapper or a registered ``max_episode_steps``.
- The attributes an environment declares (``episode_steps``, ``action_layout``,
  ``reward_range``) may be declared by a wrapper around it instead: the outermost
  declaration wins (``robotime.spaces.declared``).
- Observations are a ``Dict`` of arrays; a plain ``Box`` is taken as one key, ``state``.
- Actions are a ``Box`` of shape ``(n,)``. Without more, all n dimensions are continuous;
  bounds other than [-1, 1] are rescaled to it (the policy and the teacher act in [-1, 1];
  the run records the environment's bounds in ``action_bounds.json``, and a trained policy
  acts in them: ``robotime.policy``). An environment
  whose last action entry is a gripper's class (0 open, 1 close) says so with an
  ``action_layout`` attribute, ``ActionLayout(arm_dims=n - 1, gripper=True)``, and keeps its
  continuous dimensions in [-1, 1] (robotime's stacking tasks do).
- Rewards and success come from each step's ``info`` where it has them: ``sparse_reward``
  (what the critic learns from; else the step's reward), ``shaped_reward`` (what MPO learns
  from; else the sparse one) and ``success`` (the task is solved at this step; else
  Gymnasium-Robotics' ``is_success``, else a positive sparse reward).
- The critic's support is derived from a ``reward_range = (r_min, r_max)`` attribute, the bounds of those rewards per step (robotime's
  tasks: (0, 1)), unless the run sets ``critic_v_min`` and ``critic_v_max``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import RescaleAction, TimeLimit, TransformObservation

from robotime.agents.critic import return_support
from robotime.config import ConfigError, RunConfig
from robotime.data.episodes import step_signals
from robotime.spaces import STATE_KEY, action_layout, continuous_bounds, declared

INFO_KEYS = ("success", "sparse_reward", "shaped_reward")  # what robotime reads of a step's info
ACTION_BOUNDS = "action_bounds.json"  # in a run directory: the environment's continuous action bounds


class StepInfo(gym.Wrapper):
    """Gives every step's ``info`` the keys robotime reads, from the step itself where the
    environment does not (the module docstring says which)."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        sparse, shaped, success = step_signals(reward, info)
        info = {**info, "sparse_reward": sparse, "shaped_reward": shaped, "success": success}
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
    tasks; a wrapper's declaration wins), a ``TimeLimit`` wrapper's, or its registered
    ``max_episode_steps``."""
    limit = (declared(env, "episode_steps") or _time_limit(env)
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


def critic_support(config: RunConfig, env: gym.Env) -> RunConfig:
    """``config`` with the critic's support complete: the ends it leaves None derived from
    ``env``'s ``reward_range`` and the discount (``agents.critic.return_support``)."""
    if None not in (config.critic_v_min, config.critic_v_max):
        return config
    reward_range = declared(env, "reward_range")  # a wrapper's, else the environment's own
    try:
        low, high = (float(r) for r in reward_range)
        valid = bool(np.isfinite([low, high]).all() and low <= high)
    except (TypeError, ValueError):
        valid = False
    if not valid:
        got = "declares no reward_range" if reward_range is None else f"has reward_range {reward_range!r}"
        raise ConfigError(f"the critic's support cannot be derived: the environment {got}. Give it "
                          "'reward_range = (r_min, r_max)', finite bounds of its reward per step, or set "
                          "RunConfig.critic_v_min and critic_v_max (the bounds of its discounted returns)")
    v_min, v_max = return_support(low, high, config.discount)
    v_min = v_min if config.critic_v_min is None else config.critic_v_min
    v_max = v_max if config.critic_v_max is None else config.critic_v_max
    if not v_max > v_min:
        raise ConfigError(f"the critic's support [{v_min:g}, {v_max:g}] (given ends, and ends derived from "
                          f"reward_range {reward_range!r}) is not an interval: set both critic_v_min and critic_v_max")
    return dataclasses.replace(config, critic_v_min=float(v_min), critic_v_max=float(v_max))


def action_bounds(env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
    """The bounds [low, high] of ``env``'s continuous action dimensions, as the environment has
    them (before ``check_env`` rescales them to [-1, 1])."""
    n = action_layout(env).arm_dims
    return continuous_bounds(env) or (-np.ones(n, np.float32), np.ones(n, np.float32))


def write_action_bounds(run_dir: str | Path, bounds: tuple[np.ndarray, np.ndarray]) -> None:
    """Record a run's action bounds in its directory (``ACTION_BOUNDS``), where a policy loaded
    from it finds them."""
    path = Path(run_dir) / ACTION_BOUNDS
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({"low": np.asarray(bounds[0]).tolist(), "high": np.asarray(bounds[1]).tolist()}))
    tmp.replace(path)


def read_action_bounds(run_dir: str | Path) -> tuple[list[float], list[float]] | None:
    """The action bounds a run recorded, or None for a run written before runs recorded them."""
    path = Path(run_dir) / ACTION_BOUNDS
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
        return data["low"], data["high"]
    except (ValueError, KeyError, TypeError) as err:
        raise ConfigError(f"{path} is not a run's action bounds ({err!r}); write them again as "
                          '{"low": [...], "high": [...]}, the bounds of the environment\'s continuous action '
                          "dimensions") from None


def _unit_actions(env: gym.Env) -> gym.Env:
    """``env`` with its continuous action dimensions in [-1, 1]: as it is, or rescaled."""
    bounds, space = continuous_bounds(env), env.action_space
    if bounds is not None and action_layout(env).gripper:
        raise ConfigError(f"an environment with a gripper keeps its continuous action dimensions in [-1, 1]; this "
                          f"one's bounds are {bounds[0]} to {bounds[1]}: scale them in the environment")
    if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
        raise ConfigError(f"the environment's action bounds {space.low} to {space.high} are not finite; robotime's "
                          "policies act in a bounded box: give the Box finite low and high")
    return env if bounds is None else RescaleAction(env, np.float32(-1.0), np.float32(1.0))


def check_env(env: gym.Env) -> gym.Env:
    """The environment ready for a run (Box observations wrapped into a Dict, the step's
    info completed), after one reset and one step with the arm still and the gripper open;
    each violation of the contract (module docstring) is one error naming the fix."""
    env = _unit_actions(dict_observations(env))
    episode_limit(env)
    obs, _ = env.reset(seed=0)
    expected = set(env.observation_space.spaces)
    if not isinstance(obs, dict) or set(obs) != expected:
        got = sorted(obs) if isinstance(obs, dict) else type(obs).__name__
        raise ConfigError(f"the environment's reset gave observation keys {got}, but its observation space "
                          f"declares {sorted(expected)}: make the two agree")
    _, reward, _, _, info = env.step(np.zeros(action_layout(env).action_dims, np.float32))
    if not all(k in info for k in INFO_KEYS):
        if np.ndim(reward) != 0 or not np.issubdtype(np.asarray(reward).dtype, np.number):
            raise ConfigError(f"the environment's step gave the reward {reward!r}; robotime reads one number per "
                              "step, or 'sparse_reward' in the step's info")
        env = StepInfo(env)
    return env
