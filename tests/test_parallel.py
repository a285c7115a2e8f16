"""Student episodes from Ray actors while the learner trains, against the serial loop."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import psutil
import pytest

from robotime.config import ConfigError, RunConfig
from robotime.data.episodes import EpisodeStore
from robotime.run import parallel
from robotime.run.loop import train
from robotime.run.parallel import ActorPool, SimulatorActor
from robotime.run.seeds import online_seed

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


# Ray titles an actor's process after its class while it waits, and after the method it runs.
WAITING, IN_EPISODE = "ray::SimulatorActor", "ray::SimulatorActor.episode"


def _actor_processes(title: str) -> set[int]:
    """The pids of this test's actor processes titled ``title`` (the local Ray and its workers
    are children of this process, so no one else's Ray is touched)."""
    pids = set()
    for process in psutil.Process().children(recursive=True):
        try:
            name = " ".join(process.cmdline()).strip()
        except psutil.Error:  # ended meanwhile
            continue
        if name == title or (title == IN_EPISODE and name.startswith(IN_EPISODE)):
            pids.add(process.pid)
    return pids


def test_an_actor_killed_mid_episode_is_replaced_and_a_new_episode_takes_the_place_of_the_one_cut_off(
        tmp_path, local_ray, monkeypatch):
    """kill -9 of the actor running episode ``CUT`` while it runs it (the learner has stored two
    episodes by then): the run replaces the actor, does not count the episode, starts the next
    index in its place and stores the whole budget."""
    CUT = 3  # started once two episodes are back
    out = tmp_path / "run"
    cfg = config(tmp_path, budget=8, actors=2)
    start, killed = ActorPool.start, {}

    def start_and_kill_in_the_episode(pool, policy_ref, policy_steps, index, seed, key):
        waiting = _actor_processes(WAITING)
        start(pool, policy_ref, policy_steps, index, seed, key)
        if index != CUT:
            return
        # Only the actor just given episode CUT can go from waiting to running an episode while
        # the learner (this thread) waits here, and Ray retitles an actor waiting before its
        # reply leaves (the title is never stale once the episode is back), so the one seen
        # running is running episode CUT, 100 steps long: the kill lands inside it.
        deadline = time.time() + 120
        while time.time() < deadline:
            running = waiting & _actor_processes(IN_EPISODE)
            if running:
                (pid,) = running
                os.kill(pid, signal.SIGKILL)
                killed[index] = (pid, len(list((out / "online").glob("*.npz"))))  # episodes stored
                return
            time.sleep(0.001)
        raise AssertionError(f"no actor started episode {CUT} within 120 s")

    monkeypatch.setattr(ActorPool, "start", start_and_kill_in_the_episode)
    outcome = train(cfg, out, show_progress=False)

    assert list(killed) == [CUT] and killed[CUT][1] >= 2  # killed in episode CUT, mid-run
    events = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [e["index"] for e in events if e["kind"] == "actor_died"] == [CUT]
    assert outcome["online_episodes"] == 4 and outcome["episodes_used"] == 8  # no episode lost to the budget
    store = EpisodeStore(out / "online")
    assert len(store) == 4 and not store.partial_episodes()
    episodes = stored(out)
    assert sorted(m["index"] for _, m in episodes) == [0, 1, 2, 4]  # CUT's seed is not used again
    assert all(e["actions"].shape == (100, 5) for e, _ in episodes)  # each one whole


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
    monkeypatch.setattr(parallel, "SimulatorActor", hanging_on(online_seed(0, hung_index)))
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
