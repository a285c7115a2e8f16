"""The scripts in examples/: robotime's Python API on tasks it does not ship, each with its own
teacher, end to end at a tiny budget."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from robotime.data.episodes import EpisodeStore

EXAMPLES = Path(__file__).parents[1] / "examples"
TASKS = {"gymnasium_reacher": "Reacher-v5", "fetch_reach": "FetchReach-v4"}


def _example(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", sorted(TASKS))
def test_an_example_runs_end_to_end_and_records_its_own_task_and_teacher(name, tmp_path, recwarn):
    # DAgger: the teacher labels the student's own episode, with no critic to compile (R-CRR
    # and MPO on gripper-less actions: tests/test_action_layout.py)
    result = _example(name).run(tmp_path / "run", method="dagger", budget=1, offline_fraction=0.0,
                                updates_per_step=0.05, eval_episodes=1, eval_episodes_during=1, eval_every=1,
                                dataset_cache=str(tmp_path / "datasets"))
    assert (result["task"], result["episodes_used"], result["online_episodes"]) == (TASKS[name], 1, 1)
    assert "final_switch_success" not in result  # no gripper class: the mode is the only deterministic policy
    assert len(EpisodeStore(tmp_path / "run" / "online").load_all()) == 1
    # Gymnasium's MuJoCo tasks give float64 observations; the networks take them as float32, unwarned.
    assert not [str(w.message) for w in recwarn if "float64" in str(w.message)]


@pytest.mark.parametrize("name", sorted(TASKS))
def test_an_examples_teacher_solves_its_task(name):
    """The teacher each example hands robotime is worth learning from: its mean action
    reaches the goal in most of 6 episodes."""
    import gymnasium as gym

    example = _example(name)
    env = example.ReacherTask(gym.make("Reacher-v5")) if name == "gymnasium_reacher" else gym.make("FetchReach-v4")
    teacher = example.jacobian_teacher if name == "gymnasium_reacher" else example.toward_the_goal
    successes = []
    for seed in range(6):
        obs, done = env.reset(seed=seed)[0], False
        while not done:
            batch = {k: v[None] for k, v in obs.items()} if isinstance(obs, dict) else {"state": obs[None]}
            obs, _, terminated, truncated, info = env.step(teacher(batch).mean[0])
            done = terminated or truncated
        successes.append(bool(info.get("success", info.get("is_success"))))
    assert np.mean(successes) >= 4 / 6
