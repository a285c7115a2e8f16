"""Collecting teacher episodes into an episode store, resumably.

Teacher episode ``slot`` of a dataset with seed ``seed`` starts from reset seed
``episode_seed(seed, slot)`` and samples its actions with ``numpy.random.default_rng([seed,
slot])`` (``teacher_episode``), so a slot is the same episode whoever collects it, here or on a
fleet's actor (run/fleet.py), and a slot collected again replays the same start."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import gymnasium as gym

from robotime.data.episodes import EpisodeStore, episode_success, layout_spec, obs_spec
from robotime.progress import progress_bar
from robotime.spaces import action_layout
from robotime.run.actors import rollout, teacher_actor
from robotime.tasks.registry import make_env
from robotime.teachers.base import Teacher, check_teacher
from robotime.teachers.registry import make_teacher, teacher_version

OBS_MODE_OF_DATA = {"state": "state", "vision": "both"}  # vision students keep the teacher's privileged state


def episode_seed(seed: int, slot: int) -> int:
    """The environment seed of a store slot: a re-collected slot replays the same start."""
    return seed * 1_000_003 + slot


def teacher_episode(env: gym.Env, teacher: Teacher, seed: int, slot: int) -> dict:
    """Teacher episode ``slot`` of a dataset with seed ``seed`` (module docstring)."""
    return rollout(env, teacher_actor(teacher, np.random.default_rng([seed, slot])), teacher,
                   episode_seed(seed, slot), teacher_is_behaviour=True)


def teacher_meta(store: EpisodeStore) -> dict:
    """The metadata every teacher episode of ``store`` carries (besides its seed and success)."""
    spec = store.spec
    return {"task": spec.get("task"), "triplet": spec.get("triplet"), "teacher": spec.get("teacher"), "policy": "teacher"}


def discard_cut_off(store: EpisodeStore) -> None:
    """Remove the markers of the episodes whose collection was cut off, saying so: their slots
    are collected again."""
    partial = store.discard_partial()
    if partial:
        print(f"collect: {len(partial)} episode(s) in {store.directory} were cut off mid-collection; collecting them again")


def collect_into_store(store: EpisodeStore, env: gym.Env, teacher: Teacher, episodes: int, seed: int,
                       show_progress: bool = True) -> EpisodeStore:
    """Fill ``store`` with ``episodes`` episodes of ``teacher``; completed ones already
    there count, and slots whose process died are collected again."""
    discard_cut_off(store)
    meta = teacher_meta(store)
    with progress_bar(show_progress and len(store) < episodes) as bar:
        job = bar.add_task(f"teacher episodes -> {store.directory}", total=episodes, completed=min(len(store), episodes))
        checked = False
        while len(store) < episodes:
            slot = store.begin_episode(meta)
            if not checked:
                check_teacher(teacher, env, env.reset(seed=episode_seed(seed, slot))[0])
                checked = True
            ep = teacher_episode(env, teacher, seed, slot)
            store.append(ep, {**meta, "seed": episode_seed(seed, slot), "success": episode_success(ep)}, slot=slot)
            bar.update(job, completed=len(store))
    return store


def dataset_spec(task: str, triplet: str, teacher: str, seed: int, env: gym.Env, version: str) -> dict:
    """The spec of a teacher dataset: what it was collected with (``version``: the
    teacher's, ``robotime.teachers.registry.teacher_version``) and what it holds."""
    return {"task": task, "triplet": str(triplet), "teacher": teacher, "teacher_version": version,
            "policy": "teacher", "seed": seed,
            "obs": obs_spec(env.observation_space), **layout_spec(action_layout(env))}


def collect_teacher_episodes(task: str, triplet: str, teacher_name: str, episodes: int, out: str | Path,
                             seed: int = 0, obs_mode: str = "state", image_size: int = 64,
                             show_progress: bool = True) -> EpisodeStore:
    """Fill the store ``out`` with ``episodes`` episodes of a named teacher on a task."""
    env = make_env(task, triplet, obs_mode=OBS_MODE_OF_DATA[obs_mode], image_size=image_size)
    store = EpisodeStore(out, dataset_spec(task, triplet, teacher_name, seed, env,
                                           teacher_version(task, teacher_name)))
    return collect_into_store(store, env, make_teacher(task, teacher_name, triplet), episodes, seed, show_progress)
