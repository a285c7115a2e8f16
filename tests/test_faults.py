"""Faults in a run directory: each damaged file is a clear error naming the file and the fix,
and once the fix is followed the run resumes to its exact budget with its episodes intact."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import pytest

from robotime.config import ConfigError, RunConfig
from robotime.data.episodes import EpisodeStore, StoreError
from robotime.policy import load_policy
from robotime.run.loop import train

TINY = dict(method="r-crr", budget=4, offline_fraction=0.5, hidden=(32, 32), batch_size=16, num_samples=4,
            offline_updates=10, updates_per_step=0.05, eval_episodes=2, eval_episodes_during=1, eval_every=4,
            checkpoint_every=1)


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> tuple[RunConfig, Path]:
    root = tmp_path_factory.mktemp("faults")
    config = RunConfig(**TINY, dataset_cache=str(root / "datasets"))
    train(config, root / "run", show_progress=False)
    return config, root / "run"


def _killed_copy(finished: tuple[RunConfig, Path], tmp_path: Path) -> Path:
    """A copy of the finished run as it was just before its final evaluation: no result.json."""
    run = tmp_path / "run"
    shutil.copytree(finished[1], run)
    (run / "result.json").unlink()
    return run


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _online_bytes(run: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((run / "online").glob("episode_*.npz"))}


@pytest.mark.parametrize("damaged, error, match, delete", [
    ("checkpoint.msgpack", ConfigError, r"cannot resume from .*checkpoint\.msgpack.*delete .*checkpoint\.msgpack "
     r"and .*progress\.json", ["checkpoint.msgpack", "progress.json"]),
    ("progress.json", ConfigError, r"cannot resume from .*checkpoint\.msgpack.*delete", ["checkpoint.msgpack",
                                                                                          "progress.json"]),
    ("config.json", ConfigError, r"config\.json is not valid JSON.*delete it", ["config.json"]),
])
def test_a_damaged_run_file_is_named_and_the_run_resumes_once_it_is_deleted(finished, tmp_path, damaged, error,
                                                                           match, delete):
    config, _ = finished
    run = _killed_copy(finished, tmp_path)
    episodes = _online_bytes(run)
    _truncate(run / damaged)
    with pytest.raises(error, match=match):
        train(config, run, show_progress=False)
    for name in delete:
        (run / name).unlink()
    result = train(config, run, show_progress=False)
    assert result["episodes_used"] == config.budget and _online_bytes(run) == episodes


def test_a_damaged_student_episode_is_named_and_recollected_once_it_is_deleted(finished, tmp_path):
    config, _ = finished
    run = _killed_copy(finished, tmp_path)
    episodes = _online_bytes(run)
    damaged = sorted((run / "online").glob("episode_*.npz"))[-1]
    _truncate(damaged)
    with pytest.raises(StoreError, match=rf"{damaged.name} is corrupt or incomplete.*Delete this file"):
        train(config, run, show_progress=False)
    damaged.unlink()
    result = train(config, run, show_progress=False)
    assert result["episodes_used"] == config.budget and result["online_episodes"] == len(episodes)
    again = _online_bytes(run)
    assert set(again) == set(episodes) and all(again[n] == episodes[n] for n in episodes if n != damaged.name)


def test_a_damaged_normaliser_is_named_when_the_policy_is_loaded(finished, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(finished[1], run)
    (run / "normalizer.json").write_text("{")
    with pytest.raises(ValueError, match=r"normalizer\.json is not a robotime observation normaliser"):
        load_policy(run)


FORMAT_1_FIELDS = {  # what every config.json has held since the run loop first wrote one
    "actor_lr", "batch_size", "beta", "budget", "checkpoint_every", "critic_lr", "dataset_cache", "discount", "eta",
    "eval_episodes", "eval_episodes_during", "eval_every", "hidden", "image_size", "method", "n_step", "num_samples",
    "obs_mode", "offline_batch_fraction", "offline_eval_every", "offline_fraction", "offline_updates", "seed", "task",
    "teacher", "triplet", "updates_per_step"}


def test_every_setting_added_since_the_first_configs_says_what_ran_before_it():
    from robotime.config import BEFORE_FIELD, SETTINGS

    assert set(SETTINGS) - set(BEFORE_FIELD) == FORMAT_1_FIELDS, "a new setting needs its entry in BEFORE_FIELD"
    assert set(BEFORE_FIELD) <= set(SETTINGS)


def test_a_config_from_an_older_robotime_is_refused_until_upgraded_as_it_ran(finished, tmp_path, capsys):
    from robotime.cli import main
    from robotime.config import FORMAT_2_SETTINGS

    config, _ = finished
    run = _killed_copy(finished, tmp_path)
    old = {k: v for k, v in config.settings().items() if k in FORMAT_2_SETTINGS}  # a flat file of format 1
    old["critic_v_min"], old["critic_v_max"] = 0.0, 100.0  # as the run stored its derived support
    for field in ("warmup_updates", "td_next_action"):  # as written before these existed
        del old[field]
    (run / "config.json").write_text(json.dumps({k: list(v) if isinstance(v, tuple) else v for k, v in old.items()}))
    with pytest.raises(ConfigError, match=r"older robotime and lacks the settings \['td_next_action', "
                                          r"'warmup_updates'\].*robotime upgrade-config"):
        train(config, run, show_progress=False)
    assert main(["upgrade-config", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "td_next_action='sampled'" in printed and "warmup_updates=0" in printed
    stored = json.loads((run / "config.json").read_text())
    assert stored["format"] == 3 and "mpo" not in stored["learner"]  # nested parts, none R-CRR has no use for
    upgraded = RunConfig.load(run / "config.json")
    assert upgraded.td_next_samples == 4 and upgraded.warmup_updates == 0
    train(config, run, show_progress=False)  # the upgraded run is the same run: it resumes
    newer = {**stored, "format": 99}
    (run / "config.json").write_text(json.dumps(newer))
    with pytest.raises(ConfigError, match="config format 99; this robotime reads formats up to 3"):
        RunConfig.load(run / "config.json")


def test_every_stored_config_loads_and_one_without_a_bookkeeping_setting_reads_it_as_it_ran():
    from robotime.config import BEFORE_FIELD, BOOKKEEPING

    root = Path(__file__).parents[1]
    stored = sorted(path for tree in ("benchmarks/results", "research/results") for path in (root / tree).rglob(
        "config.json"))
    assert len(stored) > 200 and all(RunConfig.load(path) for path in stored)
    data = RunConfig(log_every=50).to_dict()
    assert data["evaluation"]["log_every"] == 50
    del data["evaluation"]["log_every"]  # written before the setting existed: logging changes no training
    assert BOOKKEEPING == ("log_every",) and RunConfig.from_dict(data).log_every == BEFORE_FIELD["log_every"] == 200


def test_a_setting_for_another_method_is_refused():
    with pytest.raises(ConfigError, match="mpo_epsilon apply to MPO and R-MPO only, and r-crr has no use for them"):
        RunConfig(method="r-crr", mpo_epsilon=0.2)
    assert RunConfig(method="r-mpo", mpo_epsilon=0.2).learner.mpo.mpo_epsilon == 0.2


def test_worker_pools_die_with_their_parent(tmp_path):
    parent = subprocess.Popen([sys.executable, "-c", (
        "import os, time\n"
        "from robotime.processes import worker_pool\n"
        "with worker_pool(1) as pool:\n"
        "    print(pool.submit(os.getpid).result(), flush=True)\n"
        "    pool.submit(time.sleep, 600)\n"
        "    time.sleep(600)\n")], stdout=subprocess.PIPE, text=True)
    worker = int(parent.stdout.readline())
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.time() + 10
    while time.time() < deadline:
        try:  # gone, or a zombie that its new parent has not reaped yet
            if Path(f"/proc/{worker}/stat").read_text().split(")")[-1].split()[0] == "Z":
                return
        except FileNotFoundError:
            return
        time.sleep(0.2)
    os.kill(worker, signal.SIGKILL)
    pytest.fail(f"worker {worker} outlived its killed parent by 10 s")


def _files(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(directory.glob("episode_*.npz"))}


def _train_events(run: Path) -> list[dict]:
    path = run / "metrics.jsonl"
    events = []
    for line in path.read_text().splitlines() if path.exists() else []:
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:  # the last line, half written
            break
    return events


def test_a_run_killed_in_each_phase_in_turn_resumes_to_its_exact_budget_with_its_episodes_intact(tmp_path):
    run, cache = tmp_path / "run", tmp_path / "datasets"
    cmd = [sys.executable, "-m", "robotime.cli", "train", "--method", "r-crr", "--budget", "24", "--offline-fraction",
           "0.5", "--warmup-updates", "1500", "--offline-eval-every", "500", "--updates-per-step", "0.05",
           "--hidden", "32,32", "--batch-size", "16", "--num-samples", "4", "--eval-episodes", "20",
           "--eval-episodes-during", "1", "--eval-every", "100", "--dataset-cache", str(cache), "--out", str(run),
           "--quiet"]

    def teacher_store() -> Path:
        return next(cache.glob("ministack-*"), tmp_path / "none")

    phases = {  # when each kill comes: a point inside the phase, seen from outside the process
        "teacher collection": lambda: len(_files(teacher_store())) >= 3,
        "warm-up updates": lambda: any(e["kind"] == "train" and e["gradient_steps"] >= 700 for e in _train_events(run)),
        "student episodes": lambda: len(_files(run / "online")) >= 3,
        "final evaluation": lambda: any(e["kind"] == "eval" and e["gradient_steps"] > 1500 for e in _train_events(run)),
    }
    kept: dict[str, bytes] = {}
    for phase, reached in phases.items():
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.time() + 180
        while not reached() and time.time() < deadline and proc.poll() is None:
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert reached() and not (run / "result.json").exists(), f"the run was not killed in its {phase}"
        kept |= {f"teacher/{n}": b for n, b in _files(teacher_store()).items()}
        kept |= {f"student/{n}": b for n, b in _files(run / "online").items()}
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    result = json.loads((run / "result.json").read_text())
    assert (result["episodes_used"], result["offline_episodes"], result["online_episodes"]) == (24, 12, 12)
    after = {f"teacher/{n}": b for n, b in _files(teacher_store()).items()}
    after |= {f"student/{n}": b for n, b in _files(run / "online").items()}
    assert all(after[n] == data for n, data in kept.items())  # every episode stored before a kill, as it was
    seeds = [meta["seed"] for _, meta in EpisodeStore(run / "online").episodes()]
    assert len(set(seeds)) == 12  # none collected twice


def _pool_worker(parent: int) -> int:
    """The pid of the spawned pool worker among ``parent``'s children (not its resource tracker)."""
    for child in Path(f"/proc/{parent}/task/{parent}/children").read_text().split():
        if b"spawn_main" in Path(f"/proc/{child}/cmdline").read_bytes():
            return int(child)
    raise AssertionError(f"process {parent} has no pool worker")


def test_a_study_whose_worker_is_killed_says_so_and_resumes_to_the_exact_budget(tmp_path):
    out = tmp_path / "study"
    cmd = [sys.executable, "-m", "robotime.cli", "study", "--sweep", "budget", "--values", "12", "--methods", "r-crr",
           "--seeds", "0", "--task", "ministack", "--triplet", "1", "--offline-fraction", "0.5", "--hidden", "32,32",
           "--batch-size", "16", "--num-samples", "4", "--eval-episodes", "2", "--eval-episodes-during", "1",
           "--offline-updates", "2", "--updates-per-step", "0.05", "--out", str(out),
           "--dataset-cache", str(tmp_path / "datasets")]
    online = out / "r-crr" / "budget=12" / "s0" / "online"
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 180
    while len(_files(online)) < 2 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    os.kill(_pool_worker(proc.pid), signal.SIGKILL)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "a study worker died" in stderr and "run the same command again" in stderr
    kept = _files(online)
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    result = json.loads((out / "r-crr" / "budget=12" / "s0" / "result.json").read_text())
    assert (result["episodes_used"], result["online_episodes"]) == (12, 6)
    after = _files(online)
    assert len(after) == 6 and all(after[n] == data for n, data in kept.items())


def _disk_full_on(monkeypatch, target: Callable[[str], bool], after: int) -> None:
    """From the ``after``-th write on to a file that ``target`` picks, the disk fills up
    halfway through the write."""

    from robotime.data import episodes

    calls = {"n": 0}

    def full(path: str) -> Callable:
        def write(f) -> None:
            f.write(b"half an episode")
            raise OSError(errno.ENOSPC, "No space left on device", path)
        return write

    real_atomic, real_bytes = episodes._write_atomic, Path.write_bytes

    def write_atomic(path, write):
        if target(str(path)):
            calls["n"] += 1
            if calls["n"] >= after:
                return real_atomic(path, full(str(path)))
        return real_atomic(path, write)

    def write_bytes(self, data):
        if target(str(self)):
            calls["n"] += 1
            if calls["n"] >= after:
                real_bytes(self, data[: len(data) // 2])
                raise OSError(errno.ENOSPC, "No space left on device", str(self))
        return real_bytes(self, data)

    monkeypatch.setattr(episodes, "_write_atomic", write_atomic)
    monkeypatch.setattr(Path, "write_bytes", write_bytes)


@pytest.mark.parametrize("while_writing", ["a student episode", "a checkpoint"])
def test_a_full_disk_stops_the_run_and_it_resumes_once_there_is_space(tmp_path, monkeypatch, while_writing):
    from robotime.run.trained import load_trained

    config = RunConfig(**{**TINY, "budget": 8}, dataset_cache=str(tmp_path / "datasets"))
    run = tmp_path / "run"
    if while_writing == "a student episode":
        _disk_full_on(monkeypatch, lambda name: name.startswith(f"{run}/online/episode_"), after=3)
    else:
        _disk_full_on(monkeypatch, lambda name: name.endswith("checkpoint.msgpack.tmp"), after=3)
    with pytest.raises(OSError, match="No space left on device"):
        train(config, run, show_progress=False)
    monkeypatch.undo()  # space is freed
    kept = _online_bytes(run)
    # the episodes before the fault, whole (a checkpoint follows its episode); no half-written file
    assert len(kept) == (2 if while_writing == "a student episode" else 3)
    assert not list((run / "online").glob(".*.tmp"))
    if while_writing == "a checkpoint":  # the last complete checkpoint is intact and agrees with progress.json
        _, _, state = load_trained(run)
        assert int(state.step) == json.loads((run / "progress.json").read_text())["gradient_steps"]
    result = train(config, run, show_progress=False)
    assert result["episodes_used"] == 8
    assert all(_online_bytes(run)[n] == data for n, data in kept.items())


def test_a_full_disk_is_one_line_from_the_command_line(tmp_path, monkeypatch, capsys):
    from robotime.cli import main

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", "runs/x/online/episode_000003.npz")

    monkeypatch.setattr("robotime.run.loop.train", full)
    assert main(["train", "--out", str(tmp_path / "x")]) == 2
    assert capsys.readouterr().err.strip() == (
        "robotime train: error: no space left on the device while writing runs/x/online/episode_000003.npz; free "
        "some and run the same command again: every complete episode is kept, and a run resumes from its last "
        "complete checkpoint")
