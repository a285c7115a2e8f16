"""Whether a run takes its teacher's proposals where it leaves them unset (robotime/run/proposals.py)."""

from __future__ import annotations

import pytest

from robotime.config import RunConfig
from robotime.presets import preset_settings
from robotime.run.loop import Run
from robotime.run.proposals import fit_teacher_proposals


@pytest.mark.parametrize("settings, chosen, why", [
    (dict(method="r-crr"), True, "chooses between the actor's action and the teacher's"),
    (dict(method="r-mpo"), True, "chooses between the actor's action and the teacher's"),
    (dict(method="crr-mixed"), False, "baseline"),
])
def test_unset_proposals_are_decided_by_the_method_recorded_and_kept_on_resume(tmp_path, settings, chosen, why):
    config = RunConfig(**{"task": "ministack", "teacher": "mastery", "budget": 2, "offline_fraction": 0.5,
                          "dataset_cache": str(tmp_path / "datasets"), **settings})
    assert config.teacher_proposals is None
    run = Run(config, tmp_path / "run", show_progress=False)
    assert run.config.teacher_proposals is chosen and why in run.proposals_line
    assert RunConfig.load(tmp_path / "run" / "config.json").teacher_proposals is chosen
    again = Run(config, tmp_path / "run", show_progress=False)  # a resume keeps what config.json recorded
    assert again.config.teacher_proposals is chosen and again.proposals_line is None


@pytest.mark.parametrize("method", ["bc", "dagger-mixed"])
def test_a_method_without_a_critic_leaves_them_unset(tmp_path, method):
    config = RunConfig(task="ministack", teacher="mastery", method=method, budget=2,
                       offline_fraction=1.0 if method == "bc" else 0.5, dataset_cache=str(tmp_path / "datasets"))
    run = Run(config, tmp_path / "run", show_progress=False)
    assert run.config.teacher_proposals is None and run.proposals_line is None


@pytest.mark.parametrize("given", [True, False])
def test_given_proposals_are_kept(tmp_path, given):
    config = RunConfig(task="ministack", teacher="mastery", method="crr-mixed" if given else "r-crr", budget=2,
                       offline_fraction=0.5, teacher_proposals=given, dataset_cache=str(tmp_path / "datasets"))
    run = Run(config, tmp_path / "run", show_progress=False)
    assert run.config.teacher_proposals is given and run.proposals_line is None


def test_demonstrations_alone_make_no_proposals():
    config = RunConfig(task="ministack", teacher="none", demonstrations="some-dataset", method="crr", budget=2,
                       offline_fraction=1.0)
    fitted, line = fit_teacher_proposals(config, None)
    assert fitted.teacher_proposals is False and "demonstrations alone" in line


def test_a_preset_leaves_out_the_critic_settings_of_a_method_without_a_critic():
    assert preset_settings(["paper"], "r-crr")["teacher_proposals"] is False
    for_bc = preset_settings(["paper"], "bc")
    assert "teacher_proposals" not in for_bc and "ensemble" not in for_bc and for_bc["batch_size"] == 64
