"""A robot's pace (robotime/run/pace.py): each step takes its control period, a slow one is
not slowed further, and a paced run states the robot time of its budget."""

from __future__ import annotations

import os
import time
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

from robotime.cli import build_parser, result_line
from robotime.config import ConfigError, RunConfig
from robotime.data.episodes import EpisodeStore
from robotime.run import pace
from robotime.run.datasets import dataset_dir
from robotime.run.loop import Run
from robotime.run.pace import Paced
from robotime.run.parallel import SimulatorActor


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


def test_a_control_rate_and_an_episode_timeout_are_positive_or_none():
    assert RunConfig().control_hz is None and RunConfig().episode_timeout is None
    for name in ("control_hz", "episode_timeout"):
        with pytest.raises(ConfigError, match=f"{name}=0.0: must be a positive number"):
            RunConfig(**{name: 0})
    args = build_parser().parse_args(["train", "--out", "x", "--control-hz", "10", "--episode-timeout", "300"])
    assert (args.control_hz, args.episode_timeout) == (10.0, 300.0)
    with pytest.raises(ValueError, match="positive"):
        Paced(Instant(), 0)


@pytest.mark.filterwarnings("ignore:.*paced steps took longer:RuntimeWarning")  # a loaded machine's simulator
def test_a_paced_run_paces_the_budgets_episodes_not_its_evaluation_and_states_their_robot_time(tmp_path):
    hz = 200.0  # 5 ms a step: 2 s for the budget's 400 steps
    config = RunConfig(method="r-crr", budget=4, offline_fraction=0.5, hidden=(32, 32), batch_size=16,
                       num_samples=4, updates_per_step=0.05, eval_episodes=2, eval_episodes_during=1, eval_every=4,
                       checkpoint_every=1, control_hz=hz, dataset_cache=str(tmp_path / "datasets"))
    run = Run(config, tmp_path / "run", show_progress=False)
    result = run.run()

    teacher = EpisodeStore(dataset_dir(config)).load_all()[: config.n_offline]
    student = EpisodeStore(tmp_path / "run" / "online").load_all()
    steps = sum(len(ep["actions"]) for ep, _ in teacher + student)
    assert result["robot_seconds"] == pytest.approx(steps / hz)
    assert run.collect_env.steps == steps  # every episode of the budget paced, no evaluation episode
    assert result["wall_seconds"] >= result["robot_seconds"]
    assert f"robot time {steps / hz:.1f} s" in result_line(result, "run")
    unpaced = {k: v for k, v in result.items() if k != "robot_seconds"}
    assert "robot time" not in result_line(unpaced, "run")


def test_an_actor_paces_its_simulator(tmp_path):
    actor = SimulatorActor(RunConfig(hidden=(32, 32), control_hz=50.0, dataset_cache=str(tmp_path)), os.getcwd())
    assert isinstance(actor.env, Paced) and actor.env.hz == 50.0
    assert not isinstance(SimulatorActor(RunConfig(hidden=(32, 32)), os.getcwd()).env, Paced)
