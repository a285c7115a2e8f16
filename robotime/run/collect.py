"""Filling an episode store with teacher data, resumably: teacher episodes collected, or demonstrations
imported and relabelled.

Teacher episode ``slot`` of a dataset with seed ``seed`` starts from reset seed
``episode_seed(seed, slot)`` and samples its actions with ``numpy.random.default_rng([seed,
slot])`` (``teacher_episode``), so a slot is the same episode whoever collects it, here or on a
fleet's actor (run/fleet.py), and a slot collected again replays the same start."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

import gymnasium as gym

from robotime.data.demonstrations import episode_of as demonstration_episode, open_demonstrations
from robotime.data.episodes import EpisodeStore, StoreError, episode_success, layout_spec, obs_spec
from robotime.progress import progress_bar
from robotime.spaces import action_layout
from robotime.run.actors import rollout, teacher_actor
from robotime.config import RunSpec
from robotime.run.contract import check_env
from robotime.run.sources import source_env, source_teacher, teacher_version_of
from robotime.teachers.base import Teacher, check_teacher, check_teacher_params

OBS_MODE_OF_DATA = {"state": "state", "vision": "both"}  # vision students keep the teacher's privileged state
SOURCE_KEYS = ("task", "triplet", "env", "env_kwargs", "teacher")  # what a store's episodes record of their source


def episode_seed(seed: int, slot: int) -> int:
    """The environment seed of a store slot: a re-collected slot replays the same start."""
    return seed * 1_000_003 + slot


def teacher_episode(env: gym.Env, teacher: Teacher, seed: int, slot: int) -> dict:
    """Teacher episode ``slot`` of a dataset with seed ``seed`` (module docstring)."""
    return rollout(env, teacher_actor(teacher, np.random.default_rng([seed, slot])), teacher,
                   episode_seed(seed, slot), teacher_is_behaviour=True)


def teacher_meta(store: EpisodeStore) -> dict:
    """The metadata every teacher episode of ``store`` carries (besides its seed and success)."""
    return {**{k: store.spec[k] for k in SOURCE_KEYS if k in store.spec}, "policy": "teacher"}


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


def import_demonstrations(store: EpisodeStore, source: str, teacher: Teacher | None, episodes: int,
                          bounds: tuple[np.ndarray, np.ndarray], show_progress: bool = True) -> EpisodeStore:
    """Fill ``store`` with the first ``episodes`` episodes of the demonstrations ``source``
    (robotime.data.demonstrations; ``bounds``: the environment's continuous action bounds, which
    their actions are in), each relabelled as it is stored: its teacher distribution is
    ``teacher``'s at each of its states, and so is its behaviour distribution, the demonstrator's
    being unknown (a teacher trained from the demonstrations, ``bc:DATASET``, is the estimate of
    it); with no teacher both stay unknown (NaN). Episodes already there count, so an import resumes."""
    dataset = open_demonstrations(source)
    if dataset.total_episodes < episodes:
        raise StoreError(f"the demonstrations {source!r} hold {dataset.total_episodes} episodes, and the run's teacher "
                         f"data takes {episodes}: lower the budget or the offline fraction")
    store.discard_partial()
    meta = {**teacher_meta(store), "policy": "demonstrations", "demonstrations": source}
    with progress_bar(show_progress and len(store) < episodes) as bar:
        job = bar.add_task(f"demonstrations -> {store.directory}", total=episodes, completed=min(len(store), episodes))
        while len(store) < episodes:
            slot = store.begin_episode(meta)
            ep = demonstration_episode(dataset[slot], store.spec["obs"], store.layout, bounds)
            if teacher is not None:
                params = {k: np.asarray(v, np.float32)
                          for k, v in teacher({k: v[:-1] for k, v in ep["obs"].items()}).params().items()}
                check_teacher_params(params, f"at step {{step}} of demonstration {slot}")
                ep = {**ep, "teacher": params, "behaviour": params}
            store.append(ep, {**meta, "index": slot, "success": episode_success(ep)}, slot=slot)
            bar.update(job, completed=len(store))
    return store


def dataset_spec(source: dict[str, Any], seed: int, env: gym.Env, version: str) -> dict:
    """The spec of a teacher dataset: what it was collected with (``source``: the run's
    ``RunSpec.source()``, its task and triplet or its env entry, and its teacher; ``version``: the
    teacher's, ``robotime.teachers.registry.teacher_version``) and what it holds."""
    source = {**source, "triplet": str(source["triplet"])} if "triplet" in source else source
    return {**source, "teacher_version": version, "policy": "teacher", "seed": seed,
            "obs": obs_spec(env.observation_space), **layout_spec(action_layout(env))}


def collect_teacher_episodes(spec: RunSpec, episodes: int, out: str | Path,
                             show_progress: bool = True) -> EpisodeStore:
    """Fill the store ``out`` with ``episodes`` episodes of the teacher of a run's ``spec``
    (``RunConfig.run``: its task and triplet or env entry, teacher, observations and seed)."""
    env = source_env(spec, OBS_MODE_OF_DATA[spec.obs_mode])
    if spec.env:  # an env of one's own, read as runs read it (run/contract.py)
        env = check_env(env)
    store = EpisodeStore(out, dataset_spec(spec.source(), spec.seed, env, teacher_version_of(spec)))
    return collect_into_store(store, env, source_teacher(spec), episodes, spec.seed, show_progress)
