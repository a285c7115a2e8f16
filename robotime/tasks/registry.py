"""Task names -> environments, so the CLI and the run loop build every task one way."""

from __future__ import annotations

import gymnasium as gym

from robotime.tasks.ministack.env import MiniStackEnv
from robotime.tasks.ministack.shapes import TEST_TRIPLETS, TRIPLET_NAMES
from robotime.tasks.rgb_stacking.env import TEST_TRIPLETS as RGB_TEST_TRIPLETS
from robotime.tasks.rgb_stacking.env import TRIPLETS as RGB_TRIPLETS
from robotime.tasks.rgb_stacking.env import RGBStackingEnv  # imports dm_robotics only when built

TASKS = ("ministack", "rgb-stacking")


def check_task(task: str) -> None:
    """Fail with the choices where ``task`` is not a task name."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; choose one of {TASKS}")


def make_env(task: str, triplet: str, obs_mode: str = "state", image_size: int = 64,
             reward: str = "sparse") -> gym.Env:
    """A task's environment for one triplet and observation mode (the paper's
    RGB-stacking cameras are 128 x 128: pass ``image_size=128`` for them)."""
    check_task(task)
    if task == "rgb-stacking":
        return RGBStackingEnv(triplet=str(triplet), obs_mode=obs_mode, image_size=image_size, reward=reward)
    return MiniStackEnv(triplet=str(triplet), obs_mode=obs_mode, image_size=image_size, reward=reward)


def test_triplets(task: str) -> tuple[str, ...]:
    check_task(task)
    return RGB_TEST_TRIPLETS if task == "rgb-stacking" else tuple(TEST_TRIPLETS)


def triplet_names(task: str) -> tuple[str, ...]:
    check_task(task)
    return RGB_TRIPLETS if task == "rgb-stacking" else TRIPLET_NAMES
