"""Task names -> environments, so the CLI and the run loop build every task one way."""

from __future__ import annotations

import gymnasium as gym

from robotime.tasks.ministack.env import MiniStackEnv
from robotime.tasks.ministack.shapes import TEST_TRIPLETS, TRIPLET_NAMES

TASKS = ("ministack",)


def _check_task(task: str) -> None:
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; choose one of {TASKS}")


def make_env(task: str, triplet: str, obs_mode: str = "state", image_size: int = 64,
             reward: str = "sparse") -> gym.Env:
    """A task's environment for one triplet and observation mode."""
    _check_task(task)
    return MiniStackEnv(triplet=str(triplet), obs_mode=obs_mode, image_size=image_size, reward=reward)


def test_triplets(task: str) -> tuple[str, ...]:
    _check_task(task)
    return tuple(TEST_TRIPLETS)


def triplet_names(task: str) -> tuple[str, ...]:
    _check_task(task)
    return TRIPLET_NAMES
