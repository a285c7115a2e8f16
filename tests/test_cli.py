"""The command line: teacher-eval JSON, collect (with resume and a kill), export, render."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from robotime.cli import main
from robotime.data.episodes import EpisodeStore


def test_teacher_eval_writes_the_documented_json(tmp_path, capsys):
    out = tmp_path / "t.json"
    assert main(["teacher-eval", "--teacher", "mastery", "--triplet", "4", "--episodes", "4", "--json", str(out),
                 "--quiet"]) == 0
    data = json.loads(out.read_text())
    assert data["task"] == "ministack" and data["teacher"] == "mastery" and data["episodes"] == 4
    entry = data["per_triplet"]["4"]
    assert 0.0 <= entry["ci95"][0] <= entry["success"] <= entry["ci95"][1] <= 1.0
    assert "triplet 4: success" in capsys.readouterr().out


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
    from robotime.run.loop import dataset_dir, train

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
