"""A finished (or checkpointed) run's directory after the fact: loaded to act (``load_trained``:
the run, its normaliser, its learner and the state of its last checkpoint) and evaluated again
(``add_switch_evaluation``: its result brought to today's format)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym

from robotime.agents.learner import CHECKPOINT_FILE, Learner, LearnerState
from robotime.config import ConfigError, RunConfig
from robotime.data.normalization import ObsNormalizer
from robotime.run.loop import RESULT, Run, write_json
from robotime.run.results import RESULT_FORMAT, redeploy, upgrade_result
from robotime.spaces import action_layout
from robotime.teachers.base import Teacher


def load_trained(out: str | Path, teacher: Teacher | None = None,
                 env: gym.Env | None = None) -> tuple[Run, Learner, LearnerState]:
    """A finished (or checkpointed) run directory, ready to act: the run with its
    normaliser, its learner and the learner state of its last checkpoint. A run trained
    on an environment or from a teacher of one's own (``train(..., env=..., teacher=...)``)
    needs them again."""
    out = Path(out)
    absent = [n for n in ("config.json", CHECKPOINT_FILE, "normalizer.json") if not (out / n).exists()]
    if absent:
        raise ConfigError(f"{out} is not a trained run directory (it lacks {absent}): give a run that "
                          "'robotime train' has checkpointed")
    run = Run(RunConfig.load(out / "config.json"), out, env=env, teacher=teacher, show_progress=False)
    learner = run._learner()
    state = learner.state_from_bytes((out / CHECKPOINT_FILE).read_bytes())
    run.normalizer = ObsNormalizer.load(out / "normalizer.json")
    return run, learner, state


def add_switch_evaluation(out: str | Path, teacher: Teacher | None = None,
                          env: gym.Env | None = None) -> dict[str, Any]:
    """A finished run's ``result.json`` in today's format (run/results.py), with the switch
    controller evaluated where the run has a gripper and was made before the switch rule
    existed (its student and teacher, on the run's evaluation seeds) and then deployed as
    the run's ``deploy`` says; a result that has all this is returned as it is."""
    path = Path(out) / RESULT
    if not path.exists():
        raise ConfigError(f"{out} has no {RESULT}: only a finished run can be evaluated again")
    stored = json.loads(path.read_text())
    if stored.get("result_format", 1) >= RESULT_FORMAT and "final_switch_success" in stored:
        return stored  # nothing to add: no need to build the run
    run, learner, state = load_trained(out, teacher, env)
    gripper = action_layout(run.env).gripper
    result = upgrade_result(stored, gripper)
    if gripper and "final_switch_success" not in result:
        run.show_progress = True
        student = run._evaluate(learner, state, run.config.eval_episodes, "switch gripper", acting="switch")
        teacher_switch = run._teacher_success("switch")
        result = redeploy({**result, "final_switch_success": student.success, "final_switch_ci95": list(student.ci95),
                           "teacher_switch_success": teacher_switch.success,
                           "teacher_switch_ci95": list(teacher_switch.ci95)}, run.deployed)
    if result != stored:
        write_json(path, result)
    return result
