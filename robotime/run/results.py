"""What a run's ``result.json`` says of its policy: one deployed controller, named.

A run deploys one deterministic controller, the same for its student and its teacher:
``"switch"`` (the mode arm, the gripper by the switch rule of ``robotime.gripper``) for an
action layout with a gripper, ``"mode"`` (the mode action, the paper's evaluation) for one
without, unless ``RunConfig.deploy`` names one. ``final_success`` / ``success_ci95`` and
``teacher_success`` / ``teacher_ci95`` are that controller's, on the same evaluation
episodes; every controller evaluated also has its own fields under its name
(``final_mode_success``, ``teacher_switch_ci95``, ...), and ``final_sampled_success`` is
the same network acting with sampled actions.

Results of an older robotime (``result_format`` 1) held the mode controller's numbers
under ``final_success``; ``upgrade_result`` moves them to the mode fields and makes the
switch evaluation they hold the deployed one.
"""

from __future__ import annotations

from typing import Any, Mapping

from robotime.distributions import ActionLayout
from robotime.run.evaluate import EvalResult

RESULT_FORMAT = 2
CONTROLLERS = {"mode": "argmax", "switch": "switch"}  # deterministic controllers: their gripper rule


def deployed_controller(deploy: str, layout: ActionLayout) -> str:
    """The controller a run deploys: ``deploy`` ("auto": the switch rule where there is a
    gripper, the mode where there is none)."""
    if deploy != "auto":
        return deploy
    return "switch" if layout.gripper else "mode"


def controller_fields(deployed: str, students: Mapping[str, EvalResult],
                      teachers: Mapping[str, EvalResult | None]) -> dict[str, Any]:
    """The result fields of the deterministic controllers' evaluations (module docstring); a
    teacher's are None in a run without one (on demonstrations alone)."""
    def success(result: EvalResult | None) -> float | None:
        return None if result is None else result.success

    def ci95(result: EvalResult | None) -> list[float] | None:
        return None if result is None else list(result.ci95)

    fields: dict[str, Any] = {"result_format": RESULT_FORMAT, "deployed": deployed}
    for name, student in students.items():
        fields |= {f"final_{name}_success": student.success, f"final_{name}_ci95": list(student.ci95),
                   f"teacher_{name}_success": success(teachers[name]), f"teacher_{name}_ci95": ci95(teachers[name])}
    student, teacher = students[deployed], teachers[deployed]
    return {**fields, "final_success": student.success, "success_ci95": list(student.ci95),
            "final_any_step_success": student.any_step_success,
            "teacher_success": success(teacher), "teacher_ci95": ci95(teacher)}


def redeploy(result: dict[str, Any], deployed: str) -> dict[str, Any]:
    """``result`` with ``deployed`` the deployed controller: its success and CIs made the run's."""
    new = {**result, "result_format": RESULT_FORMAT, "deployed": deployed,
           "final_success": result[f"final_{deployed}_success"], "success_ci95": result[f"final_{deployed}_ci95"],
           "teacher_success": result[f"teacher_{deployed}_success"], "teacher_ci95": result[f"teacher_{deployed}_ci95"]}
    if f"final_{deployed}_any_step_success" in result:
        new["final_any_step_success"] = result[f"final_{deployed}_any_step_success"]
    return new


def upgrade_result(result: dict[str, Any], gripper: bool) -> dict[str, Any]:
    """``result`` in today's format: as it is, or an older one (of a run whose actions have a
    ``gripper`` or not) with its mode numbers moved to the mode fields and the controller
    that "auto" deploys made the deployed one where it was evaluated; a run with a gripper
    evaluated before the switch rule existed keeps the mode controller deployed, as it ran
    (``robotime evaluate RUN`` adds the switch evaluation where the checkpoint is kept)."""
    if result.get("result_format", 1) >= RESULT_FORMAT:
        return result
    old = dict(result)
    old.pop("final_any_step_success", None)
    new = {**old, "final_mode_success": result["final_success"], "final_mode_ci95": result["success_ci95"],
           "teacher_mode_success": result["teacher_success"], "teacher_mode_ci95": result["teacher_ci95"]}
    if "final_any_step_success" in result:
        new["final_mode_any_step_success"] = result["final_any_step_success"]
    return redeploy(new, "switch" if gripper and "final_switch_success" in result else "mode")
