"""Teacher names and policy files -> teachers.

The names ``mastery`` and ``generalization`` mean the same thing for every task: a
strong and a clearly weaker teacher (the paper's table 2). ``generalist`` is
ministack's learned generalization teacher: one robotime policy trained on the
``train`` shapes only and run on the test triplets (``benchmarks/make_generalist.py``),
shipped inside the package. ``module:attribute`` is a teacher of one's own (``robotime.entries``),
and any other teacher string a path to a policy file (``robotime export-policy``) or a trained
run directory; ``teacher_kind`` tells which.

Those are read by ``robotime.policy``, a floor above the teachers: it registers its
``load_policy`` as this package's entry point ``policy`` in the group ``robotime.policy_loaders``
(``pyproject.toml``), and ``policy_loader`` finds it there, in every process, without this
floor importing the one above it.
"""

from __future__ import annotations

from functools import lru_cache
from importlib.metadata import entry_points
from pathlib import Path
from typing import Callable

from robotime.data.demonstrations import NO_TEACHER, bc_dataset
from robotime.entries import is_object_name, load_attribute, object_error, split_entry
from robotime.tasks.registry import check_task
from robotime.teachers.base import Teacher
from robotime.teachers.rgb_stacking_specialists import SpecialistTeacher
from robotime.teachers.scripted import ScriptedTeacher

TEACHER_NAMES = ("mastery", "generalization", "generalist")
GENERALIST_FILE = Path(__file__).with_name("ministack_generalist.policy")
# RGB-stacking's generalization teacher: one released specialist applied to every
# triplet (as the paper's teacher is one policy for all); triplet 5's is strong on its own
# triplet and weak on triplets 1-3 (benchmarks/rgb_teacher_fidelity.py measures it).
RGB_GENERALIZATION_SPECIALIST = "5"


def teacher_kind(teacher: str) -> str:
    """What a teacher string names, the one place one is read: "name", a teacher of robotime's
    tasks (``TEACHER_NAMES``); "demonstrations", ``none`` or ``bc:DATASET``, the teacher a run on
    demonstrations makes of them (``robotime.data.demonstrations``); "object", a teacher object given in Python, recorded by its name
    (``robotime.entries``); "entry", ``module:attribute``, a teacher of one's own; or "policy",
    the path of a policy file or trained run directory."""
    if teacher in TEACHER_NAMES:
        return "name"
    if teacher == NO_TEACHER or bc_dataset(teacher) is not None:
        return "demonstrations"
    if is_object_name(teacher):
        return "object"
    if split_entry(teacher) is not None and not Path(teacher).exists():
        return "entry"
    return "policy"


def check_teacher_name(task: str | None, teacher: str) -> None:
    """Fail with the choices when ``teacher`` is neither a name of ``task``'s, nor an entry that
    imports, nor a policy path; ``task`` None for an env of one's own, which has no named teachers."""
    kind = teacher_kind(teacher)
    if kind == "demonstrations":
        return  # the run's own: its dataset is opened where the run reads it
    if kind == "object":
        raise object_error(teacher, "teacher")
    if kind == "entry":
        load_attribute(teacher, "teacher")
        return
    own = "module:attribute, a teacher of one's own"
    if task is None:
        if kind == "name" or not Path(teacher).exists():
            raise ValueError(f"{teacher!r} is no teacher of an env of one's own (robotime's named teachers are its "
                             f"tasks'): pass --teacher ENTRY, {own}, or the path of a policy file or run trained on "
                             "that env")
        return
    check_task(task)
    if teacher == "generalist" and task != "ministack":
        raise ValueError(f"the generalist teacher is ministack's; on {task} choose mastery or generalization, "
                         "or give a policy file trained on it")
    if teacher not in TEACHER_NAMES and not Path(teacher).exists():
        if "/" in teacher or Path(teacher).suffix:  # meant as a path
            raise ValueError(f"no policy file or run directory at {teacher}: give the path of a file that 'robotime "
                             f"export-policy' wrote or of a trained run directory, or a teacher name {TEACHER_NAMES}")
        raise ValueError(f"unknown teacher {teacher!r}: choose one of {TEACHER_NAMES}, or give the path of a policy "
                         f"file ('robotime export-policy') or of a trained run directory, or {own}")


def policy_loader() -> Callable[[Path], Teacher]:
    """The function that reads a policy file or trained run directory into a teacher: the
    entry point that ``robotime.policy`` registers (module docstring)."""
    found = entry_points(group="robotime.policy_loaders", name="policy")
    if not found:
        raise RuntimeError("robotime's policy loader is not registered: robotime is not installed as a package; "
                           "install it with 'pip install -e .' in its directory (scripts/setup.sh does)")
    return next(iter(found)).load()


def _policy_path(teacher: str) -> Path | None:
    if teacher == "generalist":
        return GENERALIST_FILE
    return Path(teacher) if teacher_kind(teacher) == "policy" else None


@lru_cache(maxsize=8)
def _policy_digest(path: Path, mtime: float) -> str:
    return policy_loader()(path).digest


def teacher_version(task: str | None, name: str) -> str:
    """What identifies the behaviour of a teacher: it keys the teacher datasets and
    evaluations that runs cache, so that a changed teacher never reuses old episodes. A
    learned teacher's is a hash of its weights; a teacher of one's own (an entry) is "custom",
    and its episodes stay in its run's directory."""
    check_teacher_name(task, name)
    if teacher_kind(name) == "entry":
        return "custom"
    path = _policy_path(name)
    if path is not None:
        from robotime.agents.learner import CHECKPOINT_FILE  # here: a scripted teacher's caller needs no jax

        stamp = (path / CHECKPOINT_FILE if path.is_dir() else path).stat().st_mtime
        return f"sha-{_policy_digest(path.resolve(), stamp)}"
    if task == "rgb-stacking":
        return "released"
    return f"v{ScriptedTeacher.VERSION}"


def teacher_key(task: str, name: str) -> str:
    """A teacher's name and version for cache file names (a path teacher is 'policy')."""
    return f"{name if name in TEACHER_NAMES else 'policy'}-{teacher_version(task, name)}"


def make_teacher(task: str | None, name: str, triplet: str | None) -> Teacher:
    """The teacher for a task and triplet: on rgb-stacking the mastery teacher is
    DeepMind's released specialist of the triplet and the generalization teacher the
    specialist of triplet 5 on every triplet; on ministack both are scripted, and the
    generalist (or a policy path) is a learned robotime policy. An entry is the teacher it
    imports, on any task or an env of one's own (``task`` None)."""
    check_teacher_name(task, name)
    if teacher_kind(name) == "entry":
        return load_attribute(name, "teacher")
    path = _policy_path(name)
    if path is not None:
        return policy_loader()(path)
    if task == "rgb-stacking":
        return SpecialistTeacher(RGB_GENERALIZATION_SPECIALIST if name == "generalization" else triplet)
    return ScriptedTeacher(name)
