"""What robotime reads of an environment's spaces: the keys it names, the layout of its
actions, and a batch of one observation. The floor every other module stands on."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from robotime.distributions import ActionLayout
from robotime.settings import ConfigError

STATE_KEY = "state"  # the key a Box observation is given
PREVIOUS_ACTION = "previous_action"  # the observation of the last action, where an environment gives it


def batch_obs(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Add a leading batch axis to one observation."""
    return {k: np.asarray(v)[None] for k, v in obs.items()}


def declared(env: gym.Env, name: str) -> object:
    """What ``env`` declares as attribute ``name``: the outermost declaration among its
    wrappers (a wrapper's own attribute, then the wrapper inside it, down to the unwrapped
    environment), or None where none declares it. robotime reads ``action_layout``,
    ``reward_range`` and ``episode_steps`` so (``robotime.run.contract``)."""
    try:
        return env.get_wrapper_attr(name)  # gymnasium's walk: a wrapper's attribute, else the one inside
    except AttributeError:
        return None


def action_layout(env: gym.Env) -> ActionLayout:
    """The layout of ``env``'s actions: all n dimensions of its ``Box`` continuous, or the last a
    gripper's class where the environment declares ``action_layout = ActionLayout(n - 1,
    gripper=True)`` (``robotime.run.contract``; a wrapper's declaration wins, ``declared``); an
    action space robotime cannot act in is one error naming the fix."""
    space, layout = env.action_space, declared(env, "action_layout")
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        raise ConfigError(f"robotime needs a Box action space of shape (n,) (continuous dimensions, then an optional "
                          f"gripper class); the environment has {space}")
    if layout is None:
        return ActionLayout(int(space.shape[0]), gripper=False)
    if not isinstance(layout, ActionLayout) or layout.action_dims != space.shape[0]:
        raise ConfigError(f"the environment's action_layout {layout!r} does not fit its action space {space}: give "
                          f"robotime.distributions.ActionLayout(arm_dims={space.shape[0] - 1}, gripper=True), or "
                          "no action_layout for an action space of continuous dimensions only")
    return layout


def continuous_bounds(env: gym.Env) -> tuple[np.ndarray, np.ndarray] | None:
    """The bounds of ``env``'s continuous action dimensions, or None where they are [-1, 1]."""
    layout, space = action_layout(env), env.action_space
    low, high = space.low[: layout.arm_dims], space.high[: layout.arm_dims]
    unit = np.all(low == -1.0) and np.all(high == 1.0)
    return None if unit else (low.astype(np.float32), high.astype(np.float32))
