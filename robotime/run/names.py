"""A run's names checked against the registries: its task and triplet, or its env entry, and its
teacher."""

from __future__ import annotations

from robotime.config import RunConfig
from robotime.entries import EntryError, check_env_entry
from robotime.settings import ConfigError
from robotime.tasks.registry import TASKS, triplet_names
from robotime.teachers.registry import check_teacher_name


def check_names(config: RunConfig, task: bool = True, teacher: bool = True) -> None:
    """Fail with the choices where ``config`` names a task, a triplet or a teacher that does
    not exist, or an env or teacher entry that does not import (what to pass instead);
    ``task=False`` / ``teacher=False`` for a run given its own env / teacher object."""
    if task and config.env:
        check_env_entry(config.env)
    elif task:
        if config.task not in TASKS:
            raise ConfigError(f"RunConfig.task={config.task!r}: unknown task; choose one of {TASKS}")
        if config.triplet not in triplet_names(config.task):
            raise ConfigError(f"RunConfig.triplet={config.triplet!r}: choose one of {triplet_names(config.task)}")
    if teacher:
        try:
            check_teacher_name(None if config.env else config.task, config.teacher)
        except EntryError:
            raise  # names the entry and what to pass already
        except ValueError as err:
            raise ConfigError(f"RunConfig.teacher={config.teacher!r}: {err}") from None
