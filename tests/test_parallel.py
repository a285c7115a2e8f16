"""Student episodes from Ray actors while the learner trains, against the serial loop."""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import psutil
import pytest

from robotime.config import ConfigError, RunConfig
from robotime.data.episodes import EpisodeStore
from robotime.run import parallel
from robotime.run.loop import _online_seed, train
from robotime.run.parallel import SimulatorActor

TINY = dict(hidden=(32, 32), batch_size=16, num_samples=4, eval_episodes=2, eval_episodes_during=1,
            offline_eval_every=5, checkpoint_every=1, method="r-crr", offline_fraction=0.5, updates_per_step=0.2,
            publish_every=10)


@pytest.fixture(scope="module")
def local_ray():
    import ray

    from robotime.ray_engine import ray_session

    with ray_session(None, 2):  # robotime's loopback-only local Ray; the runs use it, and do not stop it
        yield ray


def config(tmp_path, **kw) -> RunConfig:
    return RunConfig(**{**TINY, "dataset_cache": str(tmp_path / "datasets"), **kw})


def stored(out) -> list[tuple[dict, dict]]:
    return EpisodeStore(out / "online").load_all()


def test_actors_spend_the_budget_of_the_serial_loop_and_store_the_distribution_each_step_was_sampled_from(
        tmp_path, local_ray):
    serial = train(config(tmp_path, budget=12), tmp_path / "serial", show_progress=False)
    parallel = train(config(tmp_path, budget=12, actors=2), tmp_path / "parallel", show_progress=False)
    for key in ("episodes_used", "offline_episodes", "online_episodes", "gradient_steps"):
        assert parallel[key] == serial[key], key
    assert parallel["online_episodes"] == 6 and parallel["gradient_steps"] > 0

    ours, theirs = stored(tmp_path / "parallel"), stored(tmp_path / "serial")
    assert sorted(m["index"] for _, m in ours) == list(range(6))  # each reset seed once
    assert sorted(m["seed"] for _, m in ours) == sorted(m["seed"] for _, m in theirs)
    # Episode 0 starts with the policy after the same gradient steps, the same seed and PRNG key in
    # both loops: an actor acts as the serial student does, and stores what it sampled from.
    first = {m["index"]: e for e, m in ours}[0]
    serial_first = {m["index"]: e for e, m in theirs}[0]
    np.testing.assert_allclose(first["actions"][:5], serial_first["actions"][:5], atol=1e-4)
    for name, value in serial_first["behaviour"].items():
        np.testing.assert_allclose(first["behaviour"][name][:5], value[:5], atol=1e-4)
    assert [m["gradient_steps"] for e, m in ours if m["index"] == 0] == [0]  # R-CRR: no offline phase here


def test_an_actor_killed_mid_run_is_replaced_and_its_episode_is_not_counted(tmp_path, local_ray):
    out = tmp_path / "run"
    cfg = config(tmp_path, budget=24, actors=2)
    outcome = {}
    runner = threading.Thread(target=lambda: outcome.update(train(cfg, out, show_progress=False)))
    runner.start()
    deadline = time.time() + 300
    while len(list((out / "online").glob("*.npz"))) < 2 and time.time() < deadline:  # two episodes stored
        time.sleep(0.1)
    # kill -9 of this run's newest actor process (Ray names it after the class), mid-episode
    pids = subprocess.run(["pgrep", "-n", "-f", "ray::SimulatorActor"], capture_output=True, text=True).stdout.split()
    os.kill(int(pids[0]), signal.SIGKILL)
    runner.join(timeout=600)

    assert outcome["online_episodes"] == 12 and outcome["episodes_used"] == 24
    store = EpisodeStore(out / "online")
    assert len(store) == 12 and not store.partial_episodes()
    events = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    lost = [e["index"] for e in events if e["kind"] == "actor_died"]
    assert len(lost) == 1
    assert lost[0] not in [m["index"] for _, m in stored(out)]  # the cut-off episode is nowhere in the store


def hanging_on(seed: int) -> type:
    """A ``SimulatorActor`` whose episode from reset ``seed`` never comes back: a hung robot.
    Ray sends the actor's class to its worker process; one made inside a function travels by
    value (cloudpickle), so the fault reaches the worker, where a monkeypatch of this process's
    functions would not."""

    class HangingActor(SimulatorActor):
        def episode(self, policy, episode_seed, key):
            if episode_seed == seed:
                time.sleep(3600)
            return SimulatorActor.episode(self, policy, episode_seed, key)

    return HangingActor


@pytest.mark.filterwarnings("ignore:.*paced steps took longer:RuntimeWarning")  # 2000 Hz outpaces the simulator
def test_an_actor_whose_episode_hangs_is_replaced_and_its_episode_neither_stored_nor_counted(
        tmp_path, local_ray, monkeypatch):
    hung_index, hz = 1, 2000.0
    monkeypatch.setattr(parallel, "SimulatorActor", hanging_on(_online_seed(0, hung_index)))
    out = tmp_path / "run"
    # 30 s: several times a healthy episode here (its first includes compiling the policy), also
    # with the learner and the other engineers' work on the same two cores.
    result = train(config(tmp_path, budget=8, actors=2, episode_timeout=30.0, control_hz=hz), out,
                   show_progress=False)

    assert (result["episodes_used"], result["offline_episodes"], result["online_episodes"]) == (8, 4, 4)
    store = EpisodeStore(out / "online")
    assert len(store) == 4 and not store.partial_episodes()
    events = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [e["index"] for e in events if e["kind"] == "actor_hung"] == [hung_index]
    assert not [e for e in events if e["kind"] == "actor_died"]
    indices = [m["index"] for _, m in stored(out)]
    assert hung_index not in indices and sorted(indices) == [0, 2, 3, 4]  # its reset seed not used again
    teacher = EpisodeStore(next((tmp_path / "datasets").glob("ministack-*"))).load_all()[:4]
    steps = sum(len(e["actions"]) for e, _ in teacher + stored(out))
    assert result["robot_seconds"] == pytest.approx(steps / hz)  # the actors' episodes count, the hung one not


def _running(process: psutil.Process) -> bool:
    try:
        return process.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_a_learner_killed_mid_run_resumes_from_its_stored_episodes_with_the_fleet_rebuilt(tmp_path):
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "robotime.cli", "train", "--method", "r-crr", "--budget", "8", "--offline-fraction",
           "0.5", "--actors", "1", "--hidden", "32,32", "--batch-size", "16", "--num-samples", "4",
           "--updates-per-step", "0.2", "--publish-every", "10", "--eval-episodes", "2", "--eval-episodes-during", "1",
           "--checkpoint-every", "1", "--dataset-cache", str(tmp_path / "datasets"), "--out", str(run), "--quiet"]
    learner = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    fleet: dict[int, psutil.Process] = {}  # the learner's local Ray and its actor, as seen while it ran
    names: set[str] = set()
    deadline = time.time() + 480
    while not list((run / "online").glob("episode_*.npz")) and time.time() < deadline and learner.poll() is None:
        try:
            for process in psutil.Process(learner.pid).children(recursive=True):
                fleet[process.pid] = process
                names.add(" ".join(process.cmdline()))
        except psutil.Error:  # a process that ended meanwhile
            pass
        time.sleep(0.1)
    learner.send_signal(signal.SIGKILL)  # the driver, after its first stored student episode
    learner.wait()
    kept = {p.name: p.read_bytes() for p in (run / "online").glob("episode_*.npz")}
    assert kept and not (run / "result.json").exists(), "the learner was not killed mid-run"
    assert any("SimulatorActor" in name for name in names), names
    _, alive = psutil.wait_procs(list(fleet.values()), timeout=60)
    alive = [p for p in alive if _running(p)]  # a zombie whose new parent has not reaped it yet is gone
    assert not alive, f"the killed learner's fleet outlived it: {alive}"

    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-4000:]
    result = json.loads((run / "result.json").read_text())
    assert (result["episodes_used"], result["offline_episodes"], result["online_episodes"]) == (8, 4, 4)
    episodes = stored(run)
    assert len(episodes) == 4 and not EpisodeStore(run / "online").partial_episodes()
    assert len({m["seed"] for _, m in episodes}) == 4 and len({m["index"] for _, m in episodes}) == 4
    assert all((run / "online" / name).read_bytes() == data for name, data in kept.items())  # kept as stored
    starts = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if '"start"' in line]
    assert len(starts) == 2 and starts[1]["online_episodes"] == len(kept)  # resumed from the stored episodes


def test_actors_refuse_a_users_own_environment(tmp_path):
    from robotime.tasks.registry import make_env

    env = make_env("ministack", "1", obs_mode="state", reward="sparse")
    with pytest.raises(ConfigError, match="actors=0"):
        train(config(tmp_path, budget=12, actors=1), tmp_path / "run", env=env, show_progress=False)
