"""Whether a run takes its teacher's proposals (``CriticConfig.teacher_proposals``, IBRL).

With the proposals on, the teacher proposes an action beside the actor's and the critic takes
the higher-valued one, in the TD target and when the student acts online
(``agents.critic``, ``run.student.student_actor``); the student it trains is deployed alone.

``teacher_proposals`` left None is decided where a run is built (``fit_teacher_proposals``): on
for the methods that learn with the teacher in the loop through a critic (the paper's R-CRR,
R-CRR-target and R-MPO: a critic, and a prior that mixes in the teacher); off for the other
methods with a critic, so that the paper's baselines stay as the paper ran them, and off without
a teacher to query (teacher 'none'). A value given explicitly is kept, and a run that resumes
keeps the one its ``config.json`` recorded.
"""

from __future__ import annotations

import dataclasses

from robotime.agents.methods import Method, get_method
from robotime.config import RunConfig
from robotime.data.demonstrations import NO_TEACHER


def _choice(config: RunConfig, method: Method) -> tuple[bool, str]:
    """The proposals' setting for ``config``'s ``method`` and teacher, and why in words."""
    if config.teacher == NO_TEACHER:
        return False, "teacher 'none' (demonstrations alone) has no proposals to make"
    if not method.mixes_teacher:
        return False, f"{config.method} is a baseline whose prior has no teacher in it"
    return True, f"{config.method}'s critic chooses between the actor's action and the teacher's"


def fit_teacher_proposals(config: RunConfig, stored: RunConfig | None) -> tuple[RunConfig, str | None]:
    """``config`` with ``teacher_proposals`` decided where it leaves it None (module docstring),
    and the line saying what was decided and why (None where nothing was). A method without a
    critic has no proposals to choose between and leaves the setting unset."""
    method = get_method(config.method)  # the method's own prior, whatever beta a run gives it
    if config.teacher_proposals is not None or not method.needs_critic:
        return config, None
    if stored is not None:
        return dataclasses.replace(config, teacher_proposals=stored.teacher_proposals), None
    choice, why = _choice(config, method)
    return dataclasses.replace(config, teacher_proposals=choice), (
        f"teacher_proposals={choice}: {why} (robotime/run/proposals.py); --teacher-proposals chooses otherwise")
