"""The run defaults that depend on the environment's reward, dense or sparse.

A setting whose default is None here (``n_step``) is decided where a run is built
(``fit_defaults``), from the kind of the environment's reward (``reward_kind``):

- **dense** where the environment declares ``reward_range = (low, high)`` with ``low < 0`` (a
  cost at every step), or else where its reward at one check step is not 0: a reset with seed 0,
  then one step with the arm still and the gripper open, as the environment contract checks it
  (robotime/run/contract.py);
- **sparse** otherwise (robotime's tasks: ``reward_range`` (0, 1), and 0 until the task is solved).

The reward is the environment's own (``info["sparse_reward"]``, else the step's reward), the one
``reward_range`` bounds and every method's critic but MPO's learns; MPO's shaped reward does not
decide. ``DEFAULTS`` holds the values measured best for each kind (benchmarks/validation.py,
docs/results.md "Checked against a peer"): five-step TD targets, the paper's, for a reward only
at success; one-step targets for a dense reward, where four of five rewards of an uncorrected
5-step return come from the older, noisier policies that filled the replay (MPO on Reacher-v5:
−6.5 with one step against −9.9 with five, d3rlpy's SAC −6.1; on Pendulum-v1 −114.5 against
−109.9, both above SAC's −168.8).

A value given explicitly is kept, and a run that resumes keeps the one its ``config.json``
recorded. The run prints its choice in one line and records it in ``config.json`` (the value)
and in ``metrics.jsonl``'s start event (the value, the kind and why).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np

from robotime.config import RunConfig
from robotime.spaces import action_layout, declared

DEFAULTS: dict[str, dict[str, Any]] = {"dense": {"n_step": 1}, "sparse": {"n_step": 5}}
FITTED = tuple(DEFAULTS["dense"])  # the settings decided here, where a run leaves them None


def reward_kind(env: gym.Env) -> tuple[str, str]:
    """``"dense"`` or ``"sparse"`` for ``env``'s reward (module docstring), and why in words."""
    reward_range = declared(env, "reward_range")
    try:
        low = float(reward_range[0])
    except (TypeError, ValueError, IndexError):
        low = None
    if low is not None and low < 0:
        return "dense", f"it declares reward_range {tuple(reward_range)}, a cost at every step"
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.zeros(action_layout(env).action_dims, np.float32))
    reward = float(info.get("sparse_reward", reward))
    kind = "sparse" if reward == 0 else "dense"
    return kind, f"its reward is {reward:.3g} at the check step (reset with seed 0, the arm still)"


def fit_defaults(config: RunConfig, env: gym.Env, stored: RunConfig | None) -> tuple[RunConfig, dict[str, Any]]:
    """``config`` with the settings of ``FITTED`` it leaves None set for ``env``'s reward, and
    what was decided (empty where nothing was): the values, the reward's kind and why. A
    method without a critic uses none of them; ``stored``, the config of the run being resumed,
    gives its own values back."""
    left = [name for name in FITTED if getattr(config, name) is None]
    if not left or not config.method_row().needs_critic:
        return config, {}
    if stored is not None:
        values = {name: getattr(stored, name) for name in left}
        kind, why = "as stored", "the run's config.json recorded them when it started"
    else:
        kind, why = reward_kind(env)
        values = {name: DEFAULTS[kind][name] for name in left}
    return dataclasses.replace(config, **values), {"settings": values, "reward": kind, "why": why}


def fitted_line(fitted: dict[str, Any]) -> str:
    """The line a run prints of what ``fit_defaults`` decided."""
    settings = ", ".join(f"{name}={value}" for name, value in fitted["settings"].items())
    flags = " or ".join(f"--{name.replace('_', '-')}" for name in fitted["settings"])
    if fitted["reward"] == "as stored":
        return f"{settings}, as the run chose it from the environment's reward when it started"
    return (f"{settings} for a {fitted['reward']} reward: {fitted['why']} (robotime/run/env_defaults.py); "
            f"{flags} chooses otherwise")
