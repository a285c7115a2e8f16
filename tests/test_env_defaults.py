"""The defaults fitted to the environment's reward (robotime/run/env_defaults.py): n_step 1 for a
dense reward, 5 for a sparse one, an explicit value kept, a resumed run's stored value kept."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from robotime.config import RunConfig
from robotime.run.contract import check_env
from robotime.run.env_defaults import fit_defaults, fitted_line, reward_kind
from robotime.tasks.ministack.env import MiniStackEnv


class Costly(gym.Env):
    """An environment whose reward is 0 at the check step, but which declares a cost at every step."""

    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)
    reward_range = (-1.0, 0.0)
    steps = 0

    def reset(self, *, seed=None, options=None):
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.steps += 1
        return np.zeros(2, np.float32), 0.0, False, False, {}


@pytest.mark.parametrize("env, kind, why", [
    (gym.make("Pendulum-v1"), "dense", "reward is -"),  # declares no reward_range: its first reward decides
    (MiniStackEnv(triplet="1"), "sparse", "reward is 0 at the check step"),
])
def test_the_reward_is_dense_where_it_is_not_0_at_the_check_step(env, kind, why):
    found, reason = reward_kind(env)
    assert found == kind and why in reason


def test_a_declared_cost_at_every_step_is_a_dense_reward_without_a_step():
    costly = Costly()
    env = check_env(gym.wrappers.TimeLimit(costly, 5))
    before = costly.steps
    assert reward_kind(env) == ("dense", "it declares reward_range (-1.0, 0.0), a cost at every step")
    assert costly.steps == before


def test_n_step_follows_the_reward_unless_given_or_stored():
    pendulum = check_env(gym.make("Pendulum-v1"))
    dense = RunConfig(method="mpo", offline_fraction=0.0, critic_v_min=-1650.0, critic_v_max=0.0)
    fitted, decided = fit_defaults(dense, pendulum, stored=None)
    assert fitted.n_step == 1 and decided["reward"] == "dense"
    assert fitted_line(decided).startswith("n_step=1 for a dense reward: its reward is")
    assert fit_defaults(RunConfig(**{**dense.settings(), "n_step": 3}), pendulum, None) == (
        RunConfig(**{**dense.settings(), "n_step": 3}), {})  # an explicit value wins
    stored = RunConfig(**{**dense.settings(), "n_step": 5})  # a run started when 5 was everyone's default
    resumed, decided = fit_defaults(dense, pendulum, stored)
    assert resumed.n_step == 5 and decided["reward"] == "as stored"
    sparse, _ = fit_defaults(RunConfig(method="r-crr"), MiniStackEnv(triplet="1"), None)
    assert sparse.n_step == 5  # the paper's, for a reward only at success
    bc = RunConfig(method="bc", offline_fraction=1.0)
    assert fit_defaults(bc, pendulum, None) == (bc, {})  # no critic, no n-step returns
