"""A robot's pace (robotime/run/pace.py): each step takes its control period, and a slow one is
not slowed further."""

from __future__ import annotations

import time
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

from robotime.run import pace
from robotime.run.pace import Paced


class Instant(gym.Env):
    """An environment whose step takes ``busy`` seconds of computing (0: next to none)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, busy: float = 0.0) -> None:
        self.busy = busy

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        end = time.monotonic() + self.busy
        while time.monotonic() < end:  # busy, not asleep: a simulator computing
            pass
        return np.zeros(1, np.float32), 0.0, False, False, {}


def test_each_step_of_a_fast_env_takes_its_period():
    hz, k = 200.0, 20
    env = Paced(Instant(), hz)
    env.reset(seed=0)
    start = time.monotonic()
    for _ in range(k):
        before = time.monotonic()
        env.step(np.zeros(1, np.float32))
        assert time.monotonic() - before >= 1 / hz
    assert time.monotonic() - start >= k / hz
    assert env.steps == k and env.robot_seconds == pytest.approx(k / hz)


def test_a_step_slower_than_its_period_is_not_slowed_further_and_is_counted(monkeypatch):
    slept = []
    monkeypatch.setattr(pace, "time", SimpleNamespace(monotonic=time.monotonic, sleep=slept.append))
    env = Paced(Instant(busy=0.01), 1000.0)  # 10 ms of simulation against a period of 1 ms
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.zeros(1, np.float32))
    assert slept == [] and env.overruns == 5
    assert env.robot_seconds == pytest.approx(5 / 1000.0)  # the period's, not the simulator's time


def test_a_control_rate_is_positive():
    with pytest.raises(ValueError, match="positive"):
        Paced(Instant(), 0)
