"""A student that starts as its teacher (``TrainingConfig.actor_init``).

Where the teacher is a robotime policy with the student's network and observations (the ministack
generalist, an exported policy, a trained run), the student's actor can begin from the teacher's
weights instead of random ones. It then acts as the teacher from its first student episode, and the
budget goes to improving on the teacher rather than to learning to imitate it first. Those weights
were trained on observations z-scored by the teacher's statistics, so the student reads its
observations through the teacher's normaliser too, and keeps it for the whole run.

``actor_init`` left None is decided where a run is built (``fit_actor_init``): the teacher's
weights where the student can start from them, random ones where it cannot (a scripted teacher,
other layer sizes, other observations), and a resumed run keeps what its ``config.json`` recorded.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import numpy as np

from robotime.agents.learner import Learner
from robotime.agents.networks import dummy_obs
from robotime.config import ConfigError, RunConfig
from robotime.data.demonstrations import NO_TEACHER, bc_dataset
from robotime.data.normalization import ObsNormalizer
from robotime.teachers.base import Teacher

POLICY_PARTS = ("params", "spec", "network", "normalizer", "previous_action")  # what a robotime policy carries
# The network settings that shape the actor's function: equal weights act alike only where these are equal.
ACTOR_SETTINGS = ("hidden", "camera_channels", "camera_features", "min_std", "init_std", "action")


def _mismatch(teacher: Teacher | None, learner: Learner, previous_action: str) -> str | None:
    """Why a student of ``learner`` cannot start from ``teacher``, or None where it can."""
    if teacher is None or not all(hasattr(teacher, part) for part in POLICY_PARTS):
        return f"the teacher ({type(teacher).__name__}) is no robotime policy, so it has no weights to start from"
    if tuple(teacher.spec) != tuple(learner.spec):
        return (f"the teacher reads {[f.key for f in teacher.spec]} ({[f.shape for f in teacher.spec]}), the student "
                f"{[f.key for f in learner.spec]} ({[f.shape for f in learner.spec]})")
    if teacher.previous_action != previous_action:
        return (f"the teacher saw previous_action={teacher.previous_action!r}, the student sees {previous_action!r} "
                "(student_previous_action)")
    differ = [name for name in ACTOR_SETTINGS if getattr(teacher.network, name) != getattr(learner.config.network, name)]
    if differ:
        return "the teacher's network differs from the student's in " + ", ".join(
            f"{name} ({getattr(teacher.network, name)} against {getattr(learner.config.network, name)})" for name in differ)
    shapes = jax.tree.map(np.shape, jax.eval_shape(learner.actor.init, jax.random.PRNGKey(0), dummy_obs(learner.spec)))
    try:
        theirs = jax.tree.map(np.shape, teacher.params)
    except (TypeError, ValueError) as err:
        return f"the teacher's weights cannot be read ({err})"
    if jax.tree.structure(theirs) != jax.tree.structure(shapes) or theirs != shapes:
        return "the teacher's network differs from the student's (its layer sizes, --hidden, or its action layout)"
    return None


def teacher_start(teacher: Teacher | None, learner: Learner, previous_action: str) -> tuple[Any, ObsNormalizer]:
    """The teacher's actor weights and observation normaliser, for a student of ``learner``'s
    network and observations that sees its ``previous_action`` as the teacher did; a
    ``ConfigError`` naming what differs, and the fix, for any other teacher."""
    why = _mismatch(teacher, learner, previous_action)
    if why is not None:
        raise ConfigError(f"actor_init='teacher' starts the student from its teacher's weights, and {why}: give a "
                          "policy file, a trained run or the generalist of the student's network and observations as "
                          "the teacher, or use actor_init='random'")
    return teacher.params, teacher.normalizer


def fit_actor_init(config: RunConfig, stored: RunConfig | None, teacher: Callable[[], Teacher | None],
                   learner: Callable[[], Learner]) -> tuple[RunConfig, str | None]:
    """``config`` with ``actor_init`` decided where it leaves it None (module docstring), and the
    line saying what was decided and why (None where nothing was). ``teacher`` and ``learner``
    build the run's; a teacher of demonstrations ('none', 'bc:DATASET') starts no student unless
    asked, since deciding would train its BC run first."""
    if config.actor_init is not None:
        return config, None
    if stored is not None:
        return dataclasses.replace(config, actor_init=stored.actor_init), None
    if config.teacher == NO_TEACHER or bc_dataset(config.teacher):
        choice, why = "random", "the teacher is made of demonstrations"
    else:
        why = _mismatch(teacher(), learner(), config.student_previous_action)
        choice, why = ("random", why) if why else ("teacher", "the teacher is a robotime policy of the student's "
                                                              "network and observations")
    return dataclasses.replace(config, actor_init=choice), (f"actor_init={choice!r}: {why} (robotime/run/warm_start.py); "
                                                            "--actor-init chooses otherwise")
