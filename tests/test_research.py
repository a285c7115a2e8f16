"""The research diagnostics (research/diagnostics/) run: each one's main path on a tiny input,
so that a change in robotime breaks a test here rather than a diagnosis months later.

One tiny run is trained, by ``teacher_variant.py`` (which diagnoses it with ``standstill.py``'s
``diagnose``); the diagnostics that read a trained run read that one. ``placement_confound.py``
and ``placement_feature.py`` are given a copy of it as their ``--out``, where they find the run
finished and go on to what is theirs (the critic probe, the wrapped environment's contract
check, the summary). Episodes and fits are as few as each diagnostic allows.
"""

from __future__ import annotations

import importlib
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

DIAGNOSTICS = Path(__file__).resolve().parents[1] / "research" / "diagnostics"
# The training settings of teacher_variant.py, shrunk: a budget of 2 episodes and a few gradient steps.
TINY = dict(hidden=(32, 32), batch_size=16, num_samples=4, offline_updates=2, updates_per_step=0.02,
            eval_episodes=1, eval_episodes_during=1, offline_eval_every=5, checkpoint_every=1)


@pytest.fixture(scope="module", autouse=True)
def quick_compiles():
    """XLA's optimisations off while this file runs: most of its time is compiling networks that
    act for a few hundred steps. Its compiled programs are dropped after it, so that no later
    test in the process runs one."""
    import jax

    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", True)
    yield
    jax.config.update("jax_disable_most_optimizations", before)
    jax.clear_caches()


@pytest.fixture(scope="module")
def diagnostics():
    """The diagnostics as modules; they import each other as scripts side by side, so their folder
    goes on the path."""
    sys.path.insert(0, str(DIAGNOSTICS))
    yield lambda name: importlib.import_module(name)
    sys.path.remove(str(DIAGNOSTICS))


def run_main(module, argv: list) -> None:
    """A diagnostic's ``main()`` on the command line ``argv``."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(sys, "argv", [module.__file__, *map(str, argv)])
        module.main()


@pytest.fixture(scope="module")
def tiny_settings(diagnostics, tmp_path_factory):
    """teacher_variant.py's SETTINGS at a tiny size, its teacher data in a temporary cache."""
    variant = diagnostics("teacher_variant")
    cache = tmp_path_factory.mktemp("datasets")
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(variant, "SETTINGS", {**variant.SETTINGS, **TINY, "dataset_cache": str(cache)})
        yield


@pytest.fixture(scope="module")
def variant_run(diagnostics, tiny_settings, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("variant") / "r-crr-s0"
    run_main(diagnostics("teacher_variant"), ["--knob", "yaw_hold=true", "--method", "r-crr", "--budget", 2,
                                              "--episodes", 1, "--out", out])
    return out


def test_teacher_variant_trains_from_the_variant_and_diagnoses_the_run(variant_run):
    summary = json.loads((variant_run / "teacher_variant.json").read_text())
    assert summary["knobs"] == {"yaw_hold": True} and summary["budget"] == 2
    assert summary["diagnosis"]["episodes"] == 1 and sum(summary["diagnosis"]["failure_ends"].values()) <= 1
    assert (variant_run / "offline").is_dir()  # a variant's teacher data stays in the run


def test_standstill(diagnostics, variant_run, capsys):
    run_main(diagnostics("standstill"), [variant_run, "--episodes", 1])
    result = json.loads((variant_run / "standstill.json").read_text())
    assert result["episodes"] == 1 and set(result["failure_ends"]) == set(diagnostics("standstill").END_CLASSES)
    assert "evaluation episodes failed" in capsys.readouterr().out


def test_gripper_critic(diagnostics, variant_run, tmp_path):
    run_main(diagnostics("gripper_critic"), [variant_run, "--episodes", 1, "--eta-g", 0, 0.5, "--out",
                                             tmp_path / "gripper_critic.json"])
    result = json.loads((tmp_path / "gripper_critic.json").read_text())
    assert set(result["critic_gripper_success"]) == {"0.0", "0.5"} and "waiting" in result["ends"]


def test_mode_vs_sampled_evaluates_then_reads_its_saved_file(diagnostics, variant_run, tmp_path, capsys):
    module = diagnostics("mode_vs_sampled")
    run_main(module, [variant_run, variant_run, "--episodes", 1, "--out", tmp_path / "summary.json"])
    assert f"read {variant_run / 'mode_vs_sampled.json'}" in capsys.readouterr().out  # the second time
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["mean"]) == set(module.VARIANTS)


def test_teacher_gap(diagnostics, variant_run, tmp_path):
    run_main(diagnostics("teacher_gap"), [variant_run / "offline", variant_run, "--episodes", 1,
                                          "--out", tmp_path / "gap.json"])
    (row,) = json.loads((tmp_path / "gap.json").read_text())["runs"]
    assert len(row["mean_error"]) == 4 and 0.0 <= row["gripper_agreement"] <= 1.0


def test_placement_credit_with_the_runs_critic(diagnostics, variant_run, tmp_path):
    run_main(diagnostics("placement_credit"), ["--triplet", 2, "--episodes", 1, "--run", variant_run,
                                               "--out", tmp_path / "credit.json"])
    result = json.loads((tmp_path / "credit.json").read_text())
    assert set(result["knobs"]) == {"as it is", "no yaw error", "no placement error", "no high release",
                                    "no slowness"}
    assert set(result["shift"]) == {"0.25", "0.5", "1.0"} and result["critic"]["run"] == str(variant_run)


def test_placement_confound_probes_a_finished_run(diagnostics, variant_run, tiny_settings, tmp_path):
    out = tmp_path / "crr-s0"
    shutil.copytree(variant_run, out)
    run_main(diagnostics("placement_confound"), ["--method", "r-crr", "--budget", 2, "--episodes", 1, "--out", out])
    summary = json.loads((out / "placement_confound.json").read_text())
    assert summary["turn"] == pytest.approx(np.pi) and summary["critic"]["run"] == str(out)


def test_placement_feature_adds_red_in_blues_frame(diagnostics, variant_run, tiny_settings, tmp_path):
    module = diagnostics("placement_feature")
    from robotime.tasks.registry import make_env

    env = module.WithRedInBlueFrame(make_env("ministack", "2", obs_mode="state"))
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs) and obs[module.BLUE_FRAME_KEY].shape == (2,)
    out = tmp_path / "r-crr-s0"  # a run of its own: the wrapped env is recorded in its config
    run_main(module, ["--method", "r-crr", "--budget", 2, "--out", out])  # the run's env passes the contract
    assert json.loads((out / "placement_feature.json").read_text())["feature"] == module.BLUE_FRAME_KEY


def test_placement_fit(diagnostics, tmp_path):
    from robotime.agents.networks import NetworkConfig

    module = diagnostics("placement_fit")
    with pytest.MonkeyPatch.context() as patch:  # a short fit of a small network
        patch.setattr(module, "NETWORK_STEPS", (2,))
        patch.setattr(module, "NetworkConfig", lambda: NetworkConfig(hidden=TINY["hidden"]))
        run_main(module, ["--episodes", 5, "--blue-frame", "--out", tmp_path / "fit.json"])
    result = json.loads((tmp_path / "fit.json").read_text())
    assert set(result["network"]) == {"2"} and result["blue_frame"]
    assert "log_loss" in result["distance_only"]


def test_teacher_sampled(diagnostics, tmp_path):
    run_main(diagnostics("teacher_sampled"), ["--seeds", 0, "--episodes", 1, "--out", tmp_path / "sampled.json"])
    assert set(json.loads((tmp_path / "sampled.json").read_text())["mean"]) == {"mode", "sampled"}


def test_teacher_variant_table(diagnostics, tmp_path):
    run_main(diagnostics("teacher_variant_table"), ["--knob", "grip_lead=0.009", "--episodes", 1, "--workers", 1,
                                                    "--out", tmp_path / "table.json"])
    table = json.loads((tmp_path / "table.json").read_text())
    assert set(table["per_triplet"]) == {"1", "2", "3", "4", "5"} and table["changed"] == ["grip_lead"]


def test_critic_choice(diagnostics, variant_run, capsys):
    run_main(diagnostics("critic_choice"), [variant_run, "--episodes", 1, "--samples", 2])
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for name in ("choice", "choice+samples"):
        assert 0.0 <= row[name] <= row[name + "_any_step"] <= 1.0 and 0.0 <= row[name + "_teacher_taken"] <= 1.0


def test_stack_loss_sorts_a_teachers_and_a_runs_episodes(diagnostics, variant_run, tmp_path):
    module = diagnostics("stack_loss")
    for source in (["--teacher", "generalist", "--triplet", 2], ["--run", variant_run]):
        run_main(module, [*source, "--episodes", 1, "--out", tmp_path / "loss.json"])
        row = json.loads((tmp_path / "loss.json").read_text())
        ends = row["never_stacked"] + sum(kind["episodes"] for kind in row["lost"].values())
        assert row["episodes"] == 1 and ends + round(row["success"]) == 1


def test_success_filter_trains_on_the_successful_teacher_episodes_alone(diagnostics, tmp_path):
    from robotime.config import RunConfig
    from robotime.data.episodes import EpisodeStore, episode_success
    from robotime.run.collect import collect_teacher_episodes
    from robotime.run.datasets import dataset_name

    module = diagnostics("success_filter")
    source = RunConfig(task="ministack", triplet="1", teacher="generalist", seed=0)
    stored = collect_teacher_episodes(source.run, 3, tmp_path / "source" / dataset_name(source), show_progress=False)
    successes = sum(episode_success(stored.load(slot)[0]) for slot in stored.indices())
    assert 0 < successes < 3  # the three episodes of seed 0: a filter that kept all or none would pass unseen
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(module, "SETTINGS", TINY)
        run_main(module, ["--source-cache", tmp_path / "source", "--triplet", 1, "--episodes", 3,
                          "--eval-episodes", 1, "--out", tmp_path / "run"])
    kept = EpisodeStore(tmp_path / "run-datasets" / dataset_name(source))
    assert len(kept) == successes and all(episode_success(kept.load(slot)[0]) for slot in kept.indices())
    assert json.loads((tmp_path / "run" / "result.json").read_text())["budget"] == successes


def test_every_diagnostic_has_a_smoke_test():
    tested = {name.split('"')[0] for name in Path(__file__).read_text().split('diagnostics("')[1:]}
    assert {p.stem for p in DIAGNOSTICS.glob("*.py")} <= tested
