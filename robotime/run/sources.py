"""What a run acts on: its environment and its teacher, built from its config (a built-in task
and its named teachers, or entries, ``robotime.entries``), and the config that records the
objects given in Python by their entries.

``RunConfig.env`` names an environment of one's own, ``RunConfig.teacher`` a teacher (a name, a
policy path or an entry). A run given objects instead (``train(config, out, env=..., teacher=...)``)
records them as ``recorded`` says, so that no file it writes names a built-in task or teacher
that did not run.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import gymnasium as gym

from robotime.config import RunConfig, RunSpec
from robotime.entries import env_entry_of, make_entry_env, object_name, teacher_entry_of
from robotime.tasks.registry import make_env
from robotime.teachers.base import Teacher
from robotime.teachers.registry import make_teacher, teacher_kind, teacher_version

OWN_TEACHERS = ("entry", "object")  # the teacher kinds (teachers.registry.teacher_kind) of one's own


def source_env(spec: RunSpec, obs_mode: str, reward: str = "sparse") -> gym.Env:
    """The environment of a run's ``spec`` (``RunConfig.run``): its env entry built with its keyword
    arguments, or its built-in task's for ``obs_mode`` (the task's cameras) and ``reward``."""
    if spec.env:
        return make_entry_env(spec.env, spec.env_keywords)
    return make_env(spec.task, spec.triplet, obs_mode=obs_mode, image_size=spec.image_size, reward=reward)


def source_teacher(spec: RunSpec) -> Teacher:
    """The teacher of a run's ``spec``: a built-in task's named one, a policy, or the entry's."""
    return make_teacher(None if spec.env else spec.task, spec.teacher, None if spec.env else spec.triplet)


def teacher_version_of(spec: RunSpec) -> str:
    """The version the teacher data of a run's ``spec`` is stored under
    (``teachers.registry.teacher_version``): "custom" for a teacher of one's own."""
    if own_teacher(spec):
        return "custom"
    return teacher_version(None if spec.env else spec.task, spec.teacher)


def own_teacher(spec: RunSpec) -> bool:
    """Whether the teacher of a run's ``spec`` is of one's own (an entry, or an object given in Python)."""
    return teacher_kind(spec.teacher) in OWN_TEACHERS


def recorded(config: RunConfig, env: gym.Env | None = None, teacher: Teacher | None = None,
             task_name: str | None = None) -> RunConfig:
    """``config`` as a run given these objects records it: an env object under the config's env
    entry where it names one (the caller's word that the object is that entry's), else under the
    entry that rebuilds it, else under its name (``task_name``, else its class) in angle brackets,
    without the task and triplet, which did not run; a teacher object likewise under the config's
    entry or policy path, else its own entry, else its name."""
    changes: dict[str, Any] = {}
    if env is not None and not config.env:
        found = env_entry_of(env)
        entry, kwargs = found if found else (object_name(task_name or type(env.unwrapped).__name__), {})
        default = RunConfig()  # the task and triplet first: a RunSpec with an env refuses others
        changes.update(task=default.task, triplet=default.triplet, env=entry, env_kwargs=json.dumps(kwargs))
    kind = teacher_kind(config.teacher)
    if teacher is not None and not (kind == "entry" or (kind == "policy" and Path(config.teacher).exists())):
        changes["teacher"] = teacher_entry_of(teacher) or object_name(
            getattr(teacher, "__name__", type(teacher).__name__))
    return dataclasses.replace(config, **changes) if changes else config
