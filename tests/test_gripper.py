"""The deterministic gripper rules: the switch rule by hand, the controller, its reset."""

import json

import numpy as np
import pytest

from robotime.distributions import ActionDistribution
from robotime.gripper import DeterministicController, switch_step
from robotime.policy import load_policy
from robotime.run.evaluate import evaluate
from robotime.run.trained import add_switch_evaluation
from robotime.study.report import load_result
from robotime.tasks.registry import make_env
from tiny_runs import tiny_run


def constant(p_close: float, mean: float = 0.3):
    """A policy whose distribution is the same at every state."""
    logits = np.log([[1.0 - p_close, p_close]]).astype(np.float32)

    def distribution(obs):
        return ActionDistribution(np.full((1, 4), mean, np.float32), np.ones((1, 4), np.float32), logits)

    return distribution


def commands(rule: str, p_close: float, steps: int) -> list[float]:
    controller = DeterministicController(constant(p_close), rule)
    return [float(controller({"x": np.zeros(1)})[4]) for _ in range(steps)]


def test_the_switch_rule_closes_when_the_summed_close_probability_reaches_one():
    command, summed = 0.0, 0.0
    history = []
    for _ in range(4):
        command, summed = switch_step(0.3, command, summed)
        history.append((command, round(summed, 6)))
    assert history == [(0.0, 0.3), (0.0, 0.6), (0.0, 0.9), (1.0, 0.0)]  # after ceil(1 / 0.3) steps
    assert switch_step(0.6, 0.0, 0.0) == (1.0, 0.0)  # more likely than not: at once, as the argmax
    assert switch_step(0.95, 1.0, 0.0) == pytest.approx((1.0, 0.05))  # closed, it opens at p(open) summed to 1


def test_the_argmax_controller_is_the_mode_and_the_switch_controller_cannot_wait_for_ever():
    assert commands("argmax", 0.3, 12) == [0.0] * 12  # stands open for good
    switch = commands("switch", 0.3, 12)
    assert switch[:4] == [0.0, 0.0, 0.0, 1.0] and 0.0 in switch[4:]  # closes, then opens after 1 / 0.7 steps
    action = DeterministicController(constant(0.3, mean=1.7), "switch")({"x": np.zeros(1)})
    np.testing.assert_allclose(action[:4], 1.0)  # the arm at its mode, clipped to the bounds


def test_an_unknown_rule_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="argmax"):
        DeterministicController(constant(0.3), "threshold")


def test_evaluation_resets_the_controller_at_every_episode():
    env = make_env("ministack", "1", obs_mode="state")
    controller = DeterministicController(constant(0.3), "switch")
    resets = []
    original = controller.reset
    controller.reset = lambda: (resets.append(1), original())
    evaluate(env, controller, 2, seed=0, show_progress=False)
    assert len(resets) == 2


def test_a_run_deploys_the_switch_controller_and_upgrades_an_older_result(tmp_path):
    run = tiny_run(tmp_path / "crr", method="crr", budget=2, offline_fraction=1.0, offline_updates=10)
    result = json.loads((run / "result.json").read_text())
    assert result["deployed"] == "switch" and result["final_success"] == result["final_switch_success"]
    assert result["teacher_success"] == result["teacher_switch_success"]
    assert 0.0 <= result["final_mode_success"] <= 1.0 and 0.0 <= result["teacher_mode_success"] <= 1.0
    older = {k: v for k, v in result.items() if "switch" not in k and not k.startswith(("final_mode", "teacher_mode"))
             and k not in ("deployed", "result_format")}  # made before the switch rule: success was the mode's
    older |= {"final_success": result["final_mode_success"], "success_ci95": result["final_mode_ci95"],
              "teacher_success": result["teacher_mode_success"], "teacher_ci95": result["teacher_mode_ci95"],
              "final_any_step_success": result["final_any_step_success"]}
    (run / "result.json").write_text(json.dumps(older))
    with pytest.raises(ValueError, match="older robotime, whose success is the mode controller's"):
        load_result(run)
    upgraded = add_switch_evaluation(run)  # the same seeds, the same deterministic controllers
    assert {k: v for k, v in upgraded.items() if "any_step" not in k} == {
        k: v for k, v in result.items() if "any_step" not in k}
    assert load_result(run) == upgraded
    controller = load_policy(run).controller()  # what a user deploys by default: what the run measured
    again = evaluate(make_env("ministack", "1", obs_mode="state"), controller, 2, seed=0, show_progress=False)
    assert again.success == result["final_success"]