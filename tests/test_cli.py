"""The command line: teacher-eval JSON and its controllers, evaluate, demo, collect (with
resume and a kill), export, render."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from robotime.cli import build_parser, main
from robotime.data.episodes import EpisodeStore
from tiny_runs import tiny_run


def test_teacher_eval_writes_the_documented_json(tmp_path, capsys):
    out = tmp_path / "t.json"
    assert main(["teacher-eval", "--teacher", "mastery", "--triplet", "4", "--episodes", "4", "--json", str(out),
                 "--quiet"]) == 0
    data = json.loads(out.read_text())
    assert data["task"] == "ministack" and data["teacher"] == "mastery" and data["episodes"] == 4
    assert data["actions"] == "switch controller (mode arm, switch gripper)"  # the default: the deployed one
    entry = data["per_triplet"]["4"]
    assert 0.0 <= entry["ci95"][0] <= entry["success"] <= entry["ci95"][1] <= 1.0
    assert "triplet 4: success" in capsys.readouterr().out


GENERALIST_EPISODES = 8


def _generalist_on_triplet_1(out: Path, *acting: str) -> dict:
    """``robotime teacher-eval`` of the learned generalist on triplet 1, acting as ``acting`` says."""
    assert main(["teacher-eval", "--teacher", "generalist", "--triplet", "1", "--episodes", str(GENERALIST_EPISODES),
                 "--json", str(out), "--quiet", *acting]) == 0
    data = json.loads(out.read_text())
    assert data["teacher"] == "generalist" and data["episodes"] == GENERALIST_EPISODES
    assert list(data["per_triplet"]) == ["1"]
    entry = data["per_triplet"]["1"]
    assert entry["episodes"] == GENERALIST_EPISODES
    assert 0.0 <= entry["ci95"][0] <= entry["success"] <= entry["ci95"][1] <= 1.0
    assert (entry["success"] * GENERALIST_EPISODES).is_integer() and entry["any_step_success"] >= entry["success"]
    return data


@pytest.fixture(scope="module")
def generalist_argmax(tmp_path_factory) -> dict:
    return _generalist_on_triplet_1(tmp_path_factory.mktemp("teacher") / "argmax.json", "--gripper", "argmax")


def test_teacher_eval_of_the_generalist_on_triplet_1_with_the_switch_gripper_beats_its_argmax(
        tmp_path, generalist_argmax, capsys):
    """The README's generalist table in small: on triplet 1 the argmax gripper holds the
    generalist back and the switch rule lifts it; each JSON names the controller that acted."""
    switch = _generalist_on_triplet_1(tmp_path / "switch.json", "--gripper", "switch")
    assert generalist_argmax["actions"] == "mode controller"
    assert switch["actions"] == "switch controller (mode arm, switch gripper)"
    assert switch["per_triplet"]["1"]["success"] > generalist_argmax["per_triplet"]["1"]["success"]
    assert "triplet 1: success" in capsys.readouterr().out


def test_teacher_eval_with_sampled_actions_names_them_and_beats_the_argmax_on_triplet_1(
        tmp_path, generalist_argmax):
    """The README's sampled row in small: on triplet 1 the generalist's sampled actions do better
    than its mode."""
    sampled = _generalist_on_triplet_1(tmp_path / "sampled.json", "--sampled")
    assert sampled["actions"] == "sampled"
    assert sampled["per_triplet"]["1"]["success"] > generalist_argmax["per_triplet"]["1"]["success"]


def test_evaluate_adds_the_switch_controller_to_an_older_result_and_deploys_it(tmp_path, capsys):
    run = tiny_run(tmp_path / "bc", method="bc", budget=1, offline_fraction=1.0, offline_updates=2, eval_episodes=1)
    current = json.loads((run / "result.json").read_text())
    switch_fields = ("final_switch_success", "final_switch_ci95", "teacher_switch_success", "teacher_switch_ci95")
    older = {k: v for k, v in current.items() if k not in switch_fields + ("deployed", "result_format")}
    older |= {"final_success": current["final_mode_success"], "success_ci95": current["final_mode_ci95"],
              "teacher_success": current["teacher_mode_success"], "teacher_ci95": current["teacher_mode_ci95"]}
    (run / "result.json").write_text(json.dumps(older))  # as robotime wrote it before the switch rule

    assert main(["evaluate", str(run)]) == 0
    result = json.loads((run / "result.json").read_text())
    assert result["result_format"] == 2 and result["deployed"] == "switch"
    for name in switch_fields:
        assert result[name] == current[name], name  # the run's own evaluation seeds, so its own numbers
    assert (result["final_success"], result["success_ci95"]) == (result["final_switch_success"],
                                                                 result["final_switch_ci95"])
    assert (result["teacher_success"], result["teacher_ci95"]) == (result["teacher_switch_success"],
                                                                   result["teacher_switch_ci95"])
    assert result["final_mode_success"] == current["final_mode_success"]  # the older numbers, kept as the mode's
    printed = capsys.readouterr().out
    assert (f"{run}: success {100 * result['final_success']:.1f} % vs teacher {100 * result['teacher_success']:.1f} %, "
            "both by the switch controller") in printed
    assert main(["evaluate", str(run)]) == 0  # a current result is left as it is
    assert json.loads((run / "result.json").read_text()) == result


def test_demo_trains_bc_and_crr_on_teacher_episodes_and_r_crr_on_half_and_tables_them(tmp_path, monkeypatch, capsys):
    """``robotime demo``'s plan and its table and plot, its three runs stubbed: a demo run
    (20,000 gradient steps of BC and of CRR, 100 evaluation episodes) has no small size."""
    from robotime.run.results import RESULT_FORMAT
    from robotime.study import demo

    planned = []

    def stub_train(config, out, show_progress=True):
        planned.append((config, Path(out)))
        n = len(planned)
        result = {"result_format": RESULT_FORMAT, "deployed": "switch", "method": config.method,
                  "budget": config.budget, "offline_fraction": config.offline_fraction,
                  "episodes_used": config.budget, "online_episodes": config.n_online,
                  "final_success": 0.1 * n, "success_ci95": [0.05 * n, 0.2 * n], "final_mode_success": 0.01 * n,
                  "final_sampled_success": 0.02 * n, "gradient_steps": 1000 * n, "wall_seconds": 10.0 * n,
                  "teacher_success": 0.65, "teacher_ci95": [0.553, 0.736], "teacher_mode_success": 0.14}
        Path(out).mkdir(parents=True)
        (Path(out) / "result.json").write_text(json.dumps(result))
        (Path(out) / "metrics.jsonl").write_text(json.dumps({"kind": "eval", "episodes_used": config.budget,
                                                             "success": result["final_success"]}) + "\n")
        return result

    monkeypatch.setattr(demo, "train", stub_train)
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--budget", "6", "--seed", "3", "--quiet"]) == 0
    assert [(c.method, c.offline_fraction, c.n_offline, c.n_online) for c, _ in planned] == [
        ("bc", 1.0, 6, 0), ("crr", 1.0, 6, 0), ("r-crr", 0.5, 3, 3)]
    for config, run_dir in planned:
        assert (config.task, config.triplet, config.teacher, config.budget, config.seed) == (
            "ministack", "1", "generalist", 6, 3)
        assert config.dataset_cache == str(out / "datasets") and run_dir == out / config.method  # one teacher dataset
    table = (out / "table.txt").read_text().splitlines()
    assert [line.split()[0] for line in table] == ["method", "teacher", "bc", "crr", "r-crr"]
    assert table[1].split()[1:4] == ["65.0%", "55.3-", "73.6%"] and table[1].split()[4] == "14.0%"
    assert table[4].split()[1:4] == ["6", "0.50", "30.0%"]
    assert (out / "success_vs_episodes.png").stat().st_size > 5_000
    printed = capsys.readouterr().out
    assert "== r-crr: 3 teacher + 3 student episodes" in printed and "\n".join(table) in printed
    defaults = build_parser().parse_args(["demo"])
    assert (defaults.budget, defaults.out) == (200, "runs/demo")  # the README's demo


def test_teacher_eval_in_parallel_scores_the_same_episodes(tmp_path):
    results = []
    for workers in ("1", "2"):
        out = tmp_path / f"w{workers}.json"
        assert main(["teacher-eval", "--teacher", "generalization", "--triplet", "2", "--episodes", "6",
                     "--workers", workers, "--json", str(out), "--quiet"]) == 0
        results.append(json.loads(out.read_text())["per_triplet"]["2"])
    assert results[0] == results[1]


def test_bad_arguments_are_reported_not_raised(capsys):
    assert main(["teacher-eval", "--teacher", "expert", "--triplet", "1", "--episodes", "1", "--quiet"]) == 2
    assert "unknown teacher 'expert'" in capsys.readouterr().err


def test_a_store_path_that_is_wrong_is_reported_in_the_users_words(tmp_path, capsys):
    a_file = tmp_path / "te.json"
    a_file.write_text("{}")
    assert main(["collect", "--teacher", "mastery", "--episodes", "1", "--out", str(a_file), "--quiet"]) == 2
    assert "is a file; an episode store is a directory" in capsys.readouterr().err
    assert main(["export-minari", str(tmp_path / "nope"), "--out", "robotime/x-v0"]) == 2
    err = capsys.readouterr().err
    assert "holds no episode store" in err and "robotime collect" in err and "spec=..." not in err


def test_collect_resumes_to_the_requested_count_and_exports(tmp_path):
    store_dir = tmp_path / "d"
    args = ["collect", "--triplet", "5", "--teacher", "generalization", "--out", str(store_dir), "--quiet"]
    assert main(args + ["--episodes", "2"]) == 0
    first = EpisodeStore(store_dir).load(0)[0]
    assert main(args + ["--episodes", "3"]) == 0
    store = EpisodeStore(store_dir)
    assert len(store) == 3
    np.testing.assert_array_equal(store.load(0)[0]["actions"], first["actions"])  # kept, not recollected
    with np.testing.assert_raises(SystemExit):
        main(["collect"])
    assert main(["collect", "--triplet", "4", "--teacher", "generalization", "--out", str(store_dir),
                 "--episodes", "4", "--quiet"]) == 2  # another triplet in the same store is refused
    assert main(["export-minari", str(store_dir), "--out", "robotime/test-v0", "--root", str(tmp_path / "m")]) == 0
    import minari
    os.environ["MINARI_DATASETS_PATH"] = str(tmp_path / "m")
    try:
        dataset = minari.load_dataset("robotime/test-v0")
        assert dataset.total_episodes == 3
        env = dataset.recover_environment()  # the environment the episodes came from
        assert env.unwrapped.triplet.name == "5" and set(env.reset(seed=0)[0]) == set(first["obs"])
    finally:
        del os.environ["MINARI_DATASETS_PATH"]


def test_a_minari_dataset_imports_back_as_the_teacher_data_a_run_trains_on(tmp_path, capsys):
    from robotime.config import RunConfig
    from robotime.run.datasets import dataset_dir
    from robotime.run.loop import train

    store_dir = tmp_path / "d"
    assert main(["collect", "--triplet", "5", "--teacher", "generalization", "--out", str(store_dir),
                 "--episodes", "2", "--quiet"]) == 0
    root = str(tmp_path / "m")
    assert main(["export-minari", str(store_dir), "--out", "robotime/rt-v0", "--root", root]) == 0
    cache = tmp_path / "cache"
    assert main(["import-minari", "robotime/rt-v0", "--root", root, "--dataset-cache", str(cache)]) == 0
    config = RunConfig(triplet="5", teacher="generalization", method="bc", budget=2, offline_fraction=1.0,
                       offline_updates=2, hidden=(32, 32), batch_size=16, eval_episodes=1, dataset_cache=str(cache))
    imported = EpisodeStore(dataset_dir(config))
    for (ours, meta), (theirs, their_meta) in zip(EpisodeStore(store_dir).episodes(), imported.episodes()):
        assert meta == their_meta
        np.testing.assert_array_equal(ours["actions"], theirs["actions"])
        np.testing.assert_array_equal(ours["teacher"]["mean"], theirs["teacher"]["mean"])
        np.testing.assert_array_equal(ours["obs"]["objects"], theirs["obs"]["objects"])
        assert ours["success"].tolist() == theirs["success"].tolist()
    result = train(config, tmp_path / "run", show_progress=False)
    assert result["offline_episodes"] == 2 and len(imported) == 2  # trained on them, nothing collected
    assert main(["import-minari", "robotime/rt-v0", "--root", root, "--out", str(tmp_path / "again")]) == 0
    assert main(["import-minari", "robotime/none-v0", "--root", root, "--out", str(tmp_path / "x")]) == 2
    assert "no Minari dataset 'robotime/none-v0'" in capsys.readouterr().err


def test_a_killed_collection_loses_no_completed_episode(tmp_path):
    store_dir = tmp_path / "d"
    cmd = [sys.executable, "-m", "robotime.cli", "collect", "--triplet", "1", "--teacher", "mastery",
           "--episodes", "500", "--out", str(store_dir), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while len(list(store_dir.glob("episode_*.npz"))) < 4 and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    files = sorted(store_dir.glob("episode_*.npz"))
    store = EpisodeStore(store_dir)
    assert len(store) == len(files) >= 4
    for ep, meta in store.episodes():
        assert ep["actions"].shape == (100, 5) and meta["policy"] == "teacher"
    target = len(store) + 2
    assert main(["collect", "--triplet", "1", "--teacher", "mastery", "--episodes", str(target),
                 "--out", str(store_dir), "--quiet"]) == 0
    assert len(EpisodeStore(store_dir)) == target


def test_render_saves_both_cameras(tmp_path):
    out = tmp_path / "frames.png"
    assert main(["render", "--triplet", "1", "--size", "64", "--out", str(out)]) == 0
    assert out.stat().st_size > 5_000


def test_render_works_headless_without_mujoco_gl_and_exits_cleanly(tmp_path):
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    out = tmp_path / "frames.png"
    done = subprocess.run([sys.executable, "-m", "robotime.cli", "render", "--size", "32", "--out", str(out)],
                          env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert out.stat().st_size > 0 and "Exception ignored" not in done.stderr


def test_train_help_shows_every_run_setting_once_in_its_group_with_its_documentation(capsys):
    from robotime.config import SETTINGS, setting_doc, setting_groups

    groups = setting_groups()
    assert sorted(n for group in groups.values() for n in group) == sorted(SETTINGS)  # each setting once
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = capsys.readouterr().out
    sections = [text.index(f"\n{title}:\n") for title in groups]
    assert sections == sorted(sections)
    flat = " ".join(text.split())
    for (title, group), start, end in zip(groups.items(), sections, sections[1:] + [len(text)]):
        for name in group:
            assert text.count(f"  --{name.replace('_', '-')} ") == 1 and f"  --{name.replace('_', '-')} " in \
                text[start:end], (title, name)
            if name != "teacher":
                assert " ".join(setting_doc(name).split()[:6]) in flat, name


def test_every_option_of_train_and_study_is_explained_and_a_settings_by_its_own_documentation():
    from robotime.cli import TEACHER_HELP, build_parser
    from robotime.config import SETTINGS, setting_doc

    commands = build_parser()._subparsers._group_actions[0].choices
    for command in ("train", "study"):
        options = {a.dest: a for a in commands[command]._actions if a.option_strings and a.dest != "help"}
        assert all(a.help for a in options.values()), [d for d, a in options.items() if not a.help]
        settings = [name for name in SETTINGS if name in options]
        assert len(settings) == len(SETTINGS) - (2 if command == "study" else 0)  # study sweeps method and seed
        for name in settings:
            assert options[name].help.startswith(TEACHER_HELP if name == "teacher" else setting_doc(name)), name
