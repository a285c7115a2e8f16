"""Collecting teacher episodes into an episode store, resumably."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robotime.data.episodes import EpisodeStore, obs_spec
from robotime.progress import progress_bar
from robotime.run.actors import rollout, teacher_actor
from robotime.tasks.registry import make_env
from robotime.teachers.base import check_teacher
from robotime.teachers.registry import make_teacher

OBS_MODE_OF_DATA = {"state": "state", "vision": "both"}  # vision students keep the teacher's privileged state


def episode_seed(seed: int, slot: int) -> int:
    """The environment seed of a store slot: a re-collected slot replays the same start."""
    return seed * 1_000_003 + slot


def collect_teacher_episodes(task: str, triplet: str, teacher_name: str, episodes: int, out: str | Path,
                             seed: int = 0, obs_mode: str = "state", image_size: int = 64,
                             show_progress: bool = True) -> EpisodeStore:
    """Fill ``out`` with ``episodes`` teacher episodes; completed ones already there count."""
    env = make_env(task, triplet, obs_mode=OBS_MODE_OF_DATA[obs_mode], image_size=image_size)
    teacher = make_teacher(task, teacher_name, triplet)
    spec = {"task": task, "triplet": str(triplet), "teacher": teacher_name, "policy": "teacher", "seed": seed,
            "obs": obs_spec(env.observation_space), "action_dims": 5}
    store = EpisodeStore(out, spec)
    partial = store.discard_partial()
    if partial:
        print(f"collect: {len(partial)} episode(s) in {out} were cut off mid-collection and are collected again")
    rng = np.random.default_rng(seed)
    with progress_bar(show_progress) as bar:
        job = bar.add_task(f"teacher episodes -> {out}", total=episodes, completed=min(len(store), episodes))
        checked = False
        while len(store) < episodes:
            meta = {"task": task, "triplet": str(triplet), "teacher": teacher_name, "policy": "teacher"}
            slot = store.begin_episode(meta)
            if not checked:
                check_teacher(teacher, env, env.reset(seed=0)[0])
                checked = True
            rng = np.random.default_rng([seed, slot])
            ep = rollout(env, teacher_actor(teacher, rng), teacher, episode_seed(seed, slot), teacher_is_behaviour=True)
            store.append(ep, {**meta, "seed": episode_seed(seed, slot), "success": bool(ep["success"][-1])}, slot=slot)
            bar.update(job, completed=len(store))
    return store
