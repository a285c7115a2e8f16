"""A run's names checked against the registries: its task, triplet and teacher."""

from __future__ import annotations

from robotime.config import RunConfig
from robotime.data.demonstrations import NO_TEACHER, bc_dataset
from robotime.settings import ConfigError
from robotime.tasks.registry import TASKS, triplet_names
from robotime.teachers.registry import check_teacher_name


def check_names(config: RunConfig, task: bool = True, teacher: bool = True) -> None:
    """Fail with the choices where ``config`` names a task, a triplet or a teacher that does
    not exist; ``task=False`` / ``teacher=False`` for a run given its own env / teacher. The
    teachers of demonstrations (``none``, ``bc:DATASET``) are the run's own: their dataset is
    opened where the run reads it."""
    if task:
        if config.task not in TASKS:
            raise ConfigError(f"RunConfig.task={config.task!r}: unknown task; choose one of {TASKS}")
        if config.triplet not in triplet_names(config.task):
            raise ConfigError(f"RunConfig.triplet={config.triplet!r}: choose one of {triplet_names(config.task)}")
    if teacher and config.teacher != NO_TEACHER and bc_dataset(config.teacher) is None:
        try:
            check_teacher_name(config.task, config.teacher)
        except ValueError as err:
            raise ConfigError(f"RunConfig.teacher={config.teacher!r}: {err}") from None
