"""Teacher names -> teachers. The names ``mastery`` and ``generalization`` mean the same
thing for every task: a strong and a clearly weaker teacher (the paper's table 2)."""

from __future__ import annotations

from robotime.tasks.registry import _check_task
from robotime.teachers.base import Teacher
from robotime.teachers.scripted import TEACHERS, ScriptedTeacher

TEACHER_NAMES = ("mastery", "generalization")


def make_teacher(task: str, name: str, triplet: str) -> Teacher:
    """The named teacher for a task and triplet (scripted on ministack)."""
    _check_task(task)
    if name not in TEACHERS:
        raise ValueError(f"unknown teacher {name!r}; choose one of {TEACHER_NAMES}")
    return ScriptedTeacher(name)
