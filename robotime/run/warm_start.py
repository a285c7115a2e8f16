"""A student that starts as its teacher (``TrainingConfig.actor_init = 'teacher'``).

Where the teacher is a robotime policy with the student's network and observations (the ministack
generalist, an exported policy, a trained run), the student's actor can begin from the teacher's
weights instead of random ones. It then acts as the teacher from its first student episode, and the
budget goes to improving on the teacher rather than to learning to imitate it first. Those weights
were trained on observations z-scored by the teacher's statistics, so the student reads its
observations through the teacher's normaliser too, and keeps it for the whole run.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from robotime.agents.learner import Learner
from robotime.agents.networks import dummy_obs
from robotime.config import ConfigError
from robotime.data.normalization import ObsNormalizer
from robotime.teachers.base import Teacher

POLICY_PARTS = ("params", "spec", "normalizer", "previous_action")  # what a robotime policy carries


def teacher_start(teacher: Teacher | None, learner: Learner, previous_action: str) -> tuple[Any, ObsNormalizer]:
    """The teacher's actor weights and observation normaliser, for a student of ``learner``'s
    network and observations that sees its ``previous_action`` as the teacher did; a
    ``ConfigError`` naming what differs (and the fix) for any other teacher."""
    fix = "or use actor_init='random'"
    if teacher is None or not all(hasattr(teacher, part) for part in POLICY_PARTS):
        raise ConfigError(f"actor_init='teacher' starts the student from its teacher's weights, and the teacher "
                          f"({type(teacher).__name__}) is no robotime policy: give a policy file, a trained run or "
                          f"the generalist as the teacher, {fix}")
    if tuple(teacher.spec) != tuple(learner.spec):
        raise ConfigError(f"actor_init='teacher': the teacher reads {[f.key for f in teacher.spec]} "
                          f"({[f.shape for f in teacher.spec]}), the student {[f.key for f in learner.spec]} "
                          f"({[f.shape for f in learner.spec]}); give the student the teacher's observations, {fix}")
    if teacher.previous_action != previous_action:
        raise ConfigError(f"actor_init='teacher': the teacher saw previous_action={teacher.previous_action!r}, the "
                          f"student sees {previous_action!r}; set student_previous_action to the teacher's, {fix}")
    shapes = jax.tree.map(np.shape, jax.eval_shape(learner.actor.init, jax.random.PRNGKey(0), dummy_obs(learner.spec)))
    try:
        theirs = jax.tree.map(np.shape, teacher.params)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"actor_init='teacher': the teacher's weights cannot be read ({err}), {fix}") from err
    if jax.tree.structure(theirs) != jax.tree.structure(shapes) or theirs != shapes:
        raise ConfigError("actor_init='teacher': the teacher's network differs from the student's (its layer sizes "
                          "or action layout); give the student the teacher's --hidden and actions, " + fix)
    return teacher.params, teacher.normalizer
