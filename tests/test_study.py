"""Studies: a grid of runs through ``robotime study``, resumable, reported from stored results."""

import json

import numpy as np
import pytest

from robotime.cli import main
from robotime.config import ConfigError, RunConfig
from robotime.study.grid import gaps_to_best, load_study, make_grid, summarise, sweep_table

TINY_ARGS = ["--task", "ministack", "--triplet", "2", "--budget", "2", "--offline-fraction", "0.5",
             "--hidden", "16,16", "--batch-size", "8", "--num-samples", "2", "--eval-episodes", "1",
             "--eval-episodes-during", "1", "--offline-updates", "2", "--updates-per-step", "0.01"]


def test_a_beta_study_runs_every_point_once_and_reports_from_disk(tmp_path, capsys):
    out = tmp_path / "beta"
    args = ["study", "--sweep", "beta", "--values", "0", "1", "--methods", "r-crr", "--seeds", "0",
            "--out", str(out), "--dataset-cache", str(tmp_path / "datasets"), *TINY_ARGS]
    assert main(args) == 0
    first = capsys.readouterr().out
    assert first.count("[") >= 2 and "beta=0.0" in first and "beta=1.0" in first
    configs = sorted(out.glob("r-crr/beta=*/s0/config.json"))
    assert [RunConfig.load(p).beta for p in configs] == [0.0, 1.0]
    stamps = {p: p.with_name("result.json").stat().st_mtime_ns for p in configs}

    assert main(args) == 0  # finished points are loaded, not re-run
    assert "new]" not in capsys.readouterr().out.split("method")[0]
    assert all(p.with_name("result.json").stat().st_mtime_ns == t for p, t in stamps.items())

    (out / "table.txt").unlink()
    assert main(["report", str(out)]) == 0
    table = (out / "table.txt").read_text()
    assert "beta=0.0" in table and "beta=1.0" in table and "r-crr" in table and "(seed 0)" in table
    sampled = table.split("with sampled actions")[1].splitlines()[1].split()
    expected = [json.loads(p.with_name("result.json").read_text())["final_sampled_success"] for p in configs]
    assert sampled == ["r-crr"] + [f"{100 * x:.1f}%" for x in expected]
    assert (out / "success_vs_beta.png").stat().st_size > 0
    study, results = load_study(out)
    assert sorted(r["value"] for r in results) == [0.0, 1.0]

    # The point beta=1 as a Ray task, on a local Ray: the same result file, the same numbers.
    on_ray = tmp_path / "on-ray"
    ray_args = [*args[: args.index("--out") + 1], str(on_ray), *args[args.index("--out") + 2:], "--ray"]
    ray_args[ray_args.index("--values") + 1: ray_args.index("--values") + 3] = ["1"]
    assert main(ray_args) == 0
    by_pool = json.loads(configs[1].with_name("result.json").read_text())
    by_ray = json.loads((on_ray / configs[1].relative_to(out)).with_name("result.json").read_text())
    assert by_pool.pop("wall_seconds") > 0 and by_ray.pop("wall_seconds") > 0
    assert by_ray == by_pool


def test_the_summary_averages_each_rate_over_seeds_and_leaves_missing_ones_out():
    def result(seed, success, any_step, online, wall):
        return {"method": "r-crr", "seed": seed, "deployed": "switch", "final_success": success,
                "final_mode_success": success / 2, "final_sampled_success": 0.5,
                "final_any_step_success": any_step, "online_student_success": online, "teacher_success": 0.3,
                "offline_fraction": 0.5, "gradient_steps": 10, "wall_seconds": wall}

    summary = summarise([result(0, 0.1, 0.4, 0.2, 30.0), result(1, 0.3, 0.6, 0.4, 10.0)], lambda r: r["method"])
    s = summary["r-crr"]
    assert s["success_mean"] == pytest.approx(0.2) and s["any_step_mean"] == pytest.approx(0.5)
    assert s["mode_mean"] == pytest.approx(0.1) and s["deployed"] == ["switch"]
    assert s["online_student_success_mean"] == pytest.approx(0.3) and s["wall_seconds_range"] == [10.0, 30.0]
    offline = summarise([result(0, 0.1, 0.4, None, 5.0)], lambda r: r["method"])["r-crr"]
    assert offline["online_student_success_mean"] is None  # an offline-only run has no student episodes


def test_a_study_of_named_choices_reports_and_plots_them(tmp_path):
    out = tmp_path / "seen"
    assert main(["study", "--sweep", "student_previous_action", "--values", "none", "gripper", "--methods", "bc",
                 "--seeds", "0", "--out", str(out), "--dataset-cache", str(tmp_path / "datasets"), *TINY_ARGS,
                 "--offline-fraction", "1.0"]) == 0
    table = (out / "table.txt").read_text()
    assert "student_previous_action=none" in table and "student_previous_action=gripper" in table
    assert (out / "success_vs_student_previous_action.png").stat().st_size > 0


def test_unfinished_points_show_as_missing(tmp_path):
    points = make_grid({"budget": 2, "dataset_cache": str(tmp_path / "d")}, ["r-crr", "r-mpo"], "beta",
                       [0.1], [0, 1], tmp_path / "s")
    assert len(points) == 4 and len({p.out for p in points}) == 4
    study, results = load_study(tmp_path / "s")
    assert results == []
    assert sweep_table(study, results).splitlines()[1].split()[1] == "-"


@pytest.mark.parametrize("base, param, error", [
    ({}, "hidden", "sweeps one of"),
    ({"beta": 0.5}, "beta", "must not fix"),
    ({"method": "bc"}, "beta", "must not fix"),
])
def test_bad_grids_are_refused(tmp_path, base, param, error):
    with pytest.raises(ConfigError, match=error):
        make_grid(base, ["r-crr"], param, [0.1], [0], tmp_path)


def test_values_of_the_wrong_type_name_the_setting(tmp_path, capsys):
    assert main(["study", "--sweep", "batch_size", "--values", "0.5", "--methods", "bc", "--out", str(tmp_path)]) == 2
    assert "batch_size takes int values" in capsys.readouterr().err
    # a setting whose default is 0 is still an integer
    assert main(["study", "--sweep", "warmup_updates", "--values", "0.5", "--methods", "r-crr",
                 "--out", str(tmp_path)]) == 2
    assert "warmup_updates takes int values" in capsys.readouterr().err


def test_report_of_a_directory_that_is_no_study_says_so(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "not a study directory" in capsys.readouterr().err


def test_a_study_grows_with_more_seeds_and_refuses_other_settings(tmp_path):
    base = {"budget": 2, "dataset_cache": str(tmp_path / "d")}
    make_grid(base, ["r-crr", "r-mpo"], "beta", [0.0, 0.1], [0], tmp_path / "s")
    make_grid(base, ["r-crr"], "beta", [0.1], [1, 2], tmp_path / "s")  # more seeds for one point
    study = json.loads((tmp_path / "s" / "study.json").read_text())
    assert (study["methods"], study["values"], study["seeds"]) == (["r-crr", "r-mpo"], [0.0, 0.1], [0, 1, 2])
    with pytest.raises(ConfigError, match="other shared settings"):
        make_grid({**base, "budget": 3}, ["r-crr"], "beta", [0.1], [0], tmp_path / "s")


def test_a_grown_studys_values_are_in_order_and_long_names_keep_apart(tmp_path):
    base = {"budget": 2, "dataset_cache": str(tmp_path / "d")}
    make_grid(base, ["r-mpo"], "mpo_epsilon_mean", [0.01, 0.05], [0], tmp_path / "s")
    make_grid(base, ["r-mpo"], "mpo_epsilon_mean", [0.0025], [0], tmp_path / "s")
    study, results = load_study(tmp_path / "s")
    assert study["values"] == [0.0025, 0.01, 0.05]
    assert sweep_table(study, results).splitlines()[0].split()[1:] == [
        "mpo_epsilon_mean=0.0025", "mpo_epsilon_mean=0.01", "mpo_epsilon_mean=0.05"]


def test_a_killed_study_leaves_no_run_writing(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "s"
    cmd = [sys.executable, "-m", "robotime.cli", "study", "--sweep", "budget", "--values", "400", "--methods",
           "dagger-mixed", "--seeds", "0", "--out", str(out), "--dataset-cache", str(tmp_path / "d"),
           *TINY_ARGS[:4], "--offline-fraction", "0.01", *TINY_ARGS[8:]]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    online = out / "dagger-mixed" / "budget=400" / "s0" / "online"
    deadline = time.time() + 120
    while len(list(online.glob("episode_*.npz"))) < 2 and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    time.sleep(3.0)  # the worker notices within half a second
    count = len(list(online.glob("episode_*.npz")))
    assert count >= 2
    time.sleep(3.0)
    assert len(list(online.glob("episode_*.npz"))) == count  # nobody is collecting any more


def test_without_an_offline_fraction_each_method_gets_its_own(tmp_path):
    points = make_grid({"task": "ministack"}, ["bc", "r-crr", "dagger"], "budget", [10], [0], tmp_path)
    assert [p.config.offline_fraction for p in points] == [1.0, 0.5, 0.0]
    given = make_grid({"offline_fraction": 0.3}, ["r-crr"], "budget", [10], [0], tmp_path / "given")
    assert given[0].config.offline_fraction == 0.3


def test_a_row_with_presets_is_its_method_with_their_settings_over_the_shared_ones(tmp_path):
    points = make_grid({"batch_size": 256, "updates_per_step": 1.0}, ["r-crr", "r-crr+paper", "r-crr+paper+ibrl"],
                       "budget", [10], [0], tmp_path)
    plain, paper, both = (p.config for p in points)
    assert {p.config.method for p in points} == {"r-crr"}
    assert (plain.batch_size, plain.updates_per_step, plain.teacher_proposals) == (256, 1.0, None)  # decided at build
    assert (paper.batch_size, paper.updates_per_step, paper.teacher_proposals) == (64, 0.2, False)
    assert (both.batch_size, both.teacher_proposals) == (64, True)
    assert [p.out.relative_to(tmp_path).parts[0] for p in points] == ["r-crr", "r-crr+paper", "r-crr+paper+ibrl"]
    with pytest.raises(ConfigError, match="unknown preset 'papr'"):
        make_grid({}, ["r-crr+papr"], "budget", [10], [0], tmp_path / "typo")
    with pytest.raises(ConfigError, match="sweeps 'batch_size'"):
        make_grid({}, ["r-crr+paper"], "batch_size", [32], [0], tmp_path / "swept")


def test_a_study_reports_its_rows_by_their_names_and_train_starts_from_a_preset(tmp_path, capsys):
    # dagger-mixed learns from both sources with no critic to compile; the paper's preset gives
    # it batches of 64 and one update per 5 student steps (20 on its one episode of 100 steps)
    at = TINY_ARGS.index("--budget")
    unswept = TINY_ARGS[:at] + TINY_ARGS[at + 2:]  # the study sweeps the budget
    assert main(["study", "--sweep", "budget", "--values", "2", "--methods", "dagger-mixed", "dagger-mixed+paper",
                 "--seeds", "0", "--out", str(tmp_path / "s"), *unswept]) == 0
    assert "dagger-mixed+paper budget=2 seed 0" in capsys.readouterr().out
    _, results = load_study(tmp_path / "s")
    assert sorted((r["method"], r["gradient_steps"]) for r in results) == [("dagger-mixed", 1),
                                                                           ("dagger-mixed+paper", 20)]
    assert "dagger-mixed+paper" in (tmp_path / "s" / "table.txt").read_text()
    assert RunConfig.load(tmp_path / "s" / "dagger-mixed+paper" / "budget=2" / "s0" / "config.json").batch_size == 64
    assert main(["train", "--preset", "paper", "--method", "dagger-mixed", "--out", str(tmp_path / "t"), *TINY_ARGS,
                 "--dataset-cache", str(tmp_path / "s" / "datasets")]) == 0
    stored = RunConfig.load(tmp_path / "t" / "config.json")
    assert (stored.batch_size, stored.updates_per_step) == (8, 0.01)  # the flags given, over the preset's
    assert stored.offline_updates == 2 and stored.offline_batch_fraction == 0.5


def test_gaps_to_the_best_method_are_paired_over_the_seeds_both_finished():
    def result(method, seed, success):
        return {"method": method, "value": 300, "seed": seed, "deployed": "switch", "final_success": success,
                "final_mode_success": success, "teacher_success": 0.1, "teacher_mode_success": 0.1,
                "offline_fraction": 0.5, "gradient_steps": 10, "wall_seconds": 1.0}

    study = {"param": "budget", "values": [300], "methods": ["crr", "r-crr"], "seeds": [0, 1, 2]}
    results = [result("crr", 0, 0.5), result("crr", 1, 0.7), result("crr", 2, 0.6),
               result("r-crr", 0, 0.4), result("r-crr", 1, 0.4)]  # r-crr's seed 2 has not finished
    gaps = gaps_to_best(study, results)
    assert gaps["crr budget=300"]["gap_mean"] == 0.0 and gaps["crr budget=300"]["best"] == "crr"
    rcrr = gaps["r-crr budget=300"]
    assert rcrr["seeds"] == [0, 1] and rcrr["gap_mean"] == pytest.approx(-0.2)
    assert rcrr["gap_se"] == pytest.approx(np.std([-0.1, -0.3], ddof=1) / np.sqrt(2))
    assert "-20.0 ± 10.0" in sweep_table(study, results)
    one_seed = [result("crr", 0, 0.5), result("r-crr", 0, 0.4)]  # a paired gap from one seed has no spread
    assert gaps_to_best(study, one_seed)["r-crr budget=300"]["gap_se"] is None
    assert "-10.0 (1 seed)" in sweep_table(study, one_seed)


def test_the_mode_block_ranks_the_methods_on_its_own_success():
    def result(method, seed, success, mode):
        return {"method": method, "value": 300, "seed": seed, "deployed": "switch", "final_success": success,
                "teacher_success": 0.6, "final_mode_success": mode, "teacher_mode_success": 0.1,
                "offline_fraction": 0.5, "gradient_steps": 10, "wall_seconds": 1.0}

    study = {"param": "budget", "values": [300], "methods": ["crr", "r-crr"], "seeds": [0, 1]}
    results = [result("crr", 0, 0.7, 0.7), result("crr", 1, 0.7, 0.7),
               result("r-crr", 0, 0.9, 0.5), result("r-crr", 1, 0.8, 0.5)]
    assert gaps_to_best(study, results)["r-crr budget=300"]["best"] == "r-crr"
    mode = gaps_to_best(study, results, "final_mode_success")
    assert mode["crr budget=300"]["best"] == "crr" and mode["r-crr budget=300"]["gap_mean"] == pytest.approx(-0.2)
    table = sweep_table(study, results)
    deployed, block = table.split("the mode controller")
    assert "deployed controller (switch)" in deployed and "85.0 ±" in deployed and "-15.0 ± 5.0" in deployed
    assert "-20.0 ± 0.0" in block and "teacher (switch)  60.0% (seed 0)" in block
    assert "teacher (mode)  10.0% (seed 0)" in block and "gradient steps of each point" in block


def test_a_new_studys_teacher_data_goes_under_it_and_an_older_study_keeps_its_cache(tmp_path):
    points = make_grid({"budget": 10}, ["r-crr"], "beta", [0.5], [0], tmp_path / "new")
    assert points[0].config.dataset_cache == str(tmp_path / "new" / "datasets")
    assert make_grid({"budget": 10}, ["r-crr"], "beta", [0.5], [1], tmp_path / "new")  # grows as before
    older = tmp_path / "older"
    make_grid({"budget": 10}, ["r-crr"], "beta", [0.5], [0], older)
    study = json.loads((older / "study.json").read_text())
    del study["base"]["dataset_cache"]  # as studies were written before their data went under them
    (older / "study.json").write_text(json.dumps(study))
    grown = make_grid({"budget": 10}, ["r-crr"], "beta", [0.5], [1], older)
    assert grown[0].config.dataset_cache == RunConfig().dataset_cache



def test_a_rows_new_points_are_built_as_its_stored_points_were(tmp_path):
    base = {"budget": 2, "task": "ministack", "teacher": "generalist", "dataset_cache": str(tmp_path / "d")}
    point, = make_grid(base, ["r-crr"], "beta", [0.1], [0], tmp_path / "s")
    # a new row's points: decided where each run is built
    assert (point.config.actor_init, point.config.teacher_proposals) == (None, None)
    training, critic = point.config.to_dict()["training"], point.config.to_dict()["learner"]["critic"]
    stored = RunConfig.from_dict({**point.config.to_dict(), "training": {**training, "actor_init": "random"},
                                  "learner": {**point.config.to_dict()["learner"],
                                              "critic": {**critic, "teacher_proposals": False}}})
    point.out.mkdir(parents=True)
    (point.out / "config.json").write_text(json.dumps(stored.to_dict()))
    points = make_grid(base, ["r-crr", "r-crr+from-teacher+ibrl"], "beta", [0.1], [0, 1], tmp_path / "s")
    assert [(p.config.actor_init, p.config.teacher_proposals) for p in points] == [
        ("random", False), ("random", False), ("teacher", True), ("teacher", True)]
    for name, value in (("actor_init", "teacher"), ("teacher_proposals", True)):
        other = points[1].out
        other.mkdir(parents=True, exist_ok=True)
        changed = stored.to_dict()
        part = changed["training"] if name == "actor_init" else changed["learner"]["critic"]
        part[name] = value
        (other / "config.json").write_text(json.dumps(changed))
        with pytest.raises(ConfigError, match=f"differ in {name}"):
            make_grid(base, ["r-crr"], "beta", [0.1], [2], tmp_path / "s")


def test_a_study_that_sweeps_a_setting_decided_at_build_grows_with_both_values(tmp_path):
    base = {"budget": 2, "task": "ministack", "teacher": "generalist", "dataset_cache": str(tmp_path / "d")}
    for point in make_grid(base, ["r-crr"], "teacher_proposals", [True, False], [0], tmp_path / "s"):
        point.out.mkdir(parents=True)
        (point.out / "config.json").write_text(json.dumps(point.config.to_dict()))
    grown = make_grid(base, ["r-crr"], "teacher_proposals", [True, False], [1], tmp_path / "s")
    assert [p.config.teacher_proposals for p in grown] == [True, False]
