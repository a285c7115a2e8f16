"""Teacher names -> teachers. The names ``mastery`` and ``generalization`` mean the same
thing for every task: a strong and a clearly weaker teacher (the paper's table 2)."""

from __future__ import annotations

from robotime.tasks.registry import _check_task
from robotime.teachers.base import Teacher
from robotime.teachers.rgb_stacking_specialists import SpecialistTeacher
from robotime.teachers.scripted import ScriptedTeacher

TEACHER_NAMES = ("mastery", "generalization")


def make_teacher(task: str, name: str, triplet: str) -> Teacher:
    """The named teacher for a task and triplet: on rgb-stacking the mastery teacher is
    DeepMind's released specialist of the triplet; on ministack both are scripted."""
    if name not in TEACHER_NAMES:
        raise ValueError(f"unknown teacher {name!r}; choose one of {TEACHER_NAMES}")
    if task == "rgb-stacking":
        if name == "generalization":
            raise ValueError(
                "the generalization teacher for rgb-stacking is not available yet; "
                "use teacher 'mastery' (the released specialist of the triplet)"
            )
        return SpecialistTeacher(triplet)
    _check_task(task)
    return ScriptedTeacher(name)
