"""Teacher names -> teachers. The names ``mastery`` and ``generalization`` mean the same
thing for every task: a strong and a clearly weaker teacher (the paper's table 2)."""

from __future__ import annotations

from robotime.tasks.registry import _check_task
from robotime.teachers.base import Teacher
from robotime.teachers.rgb_stacking_specialists import SpecialistTeacher
from robotime.teachers.scripted import ScriptedTeacher

TEACHER_NAMES = ("mastery", "generalization")
# RGB-stacking's generalization teacher: one released specialist applied to every
# triplet (as the paper's teacher is one policy for all). Triplet 5's stacks 87 % of its
# own episodes and far fewer of triplets 1-3 (benchmarks/rgb_teacher_fidelity.py).
RGB_GENERALIZATION_SPECIALIST = "5"


def teacher_version(task: str, name: str) -> str:
    """What identifies the behaviour of a named teacher: it keys the teacher datasets and
    evaluations that runs cache, so that a changed teacher never reuses old episodes."""
    if name not in TEACHER_NAMES:
        raise ValueError(f"unknown teacher {name!r}; choose one of {TEACHER_NAMES}")
    if task == "rgb-stacking":
        return "released"
    _check_task(task)
    return f"v{ScriptedTeacher.VERSION}"


def make_teacher(task: str, name: str, triplet: str) -> Teacher:
    """The named teacher for a task and triplet: on rgb-stacking the mastery teacher is
    DeepMind's released specialist of the triplet and the generalization teacher the
    specialist of triplet 5 on every triplet; on ministack both are scripted."""
    if name not in TEACHER_NAMES:
        raise ValueError(f"unknown teacher {name!r}; choose one of {TEACHER_NAMES}")
    if task == "rgb-stacking":
        return SpecialistTeacher(RGB_GENERALIZATION_SPECIALIST if name == "generalization" else triplet)
    _check_task(task)
    return ScriptedTeacher(name)
