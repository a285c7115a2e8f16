"""A fleet of Ray actors acting a run's teacher and student episodes while the learner trains,
against the serial loop."""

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
from robotime.run.collect import episode_seed
from robotime.run.parallel import ActorPool, SimulatorActor
from robotime.run.seeds import online_seed

ROBOTS = {"robot-a": 1, "robot-b": 1}  # the local Ray's custom resources, one per robot, as a cluster's nodes hold them
TINY = dict(hidden=(32, 32), batch_size=16, num_samples=4, eval_episodes=2, eval_episodes_during=1,
            offline_eval_every=5, checkpoint_every=1, method="r-crr", offline_fraction=0.5, updates_per_step=0.2,
            publish_every=10)


@pytest.fixture(scope="module")
def local_ray():
    import ray

    from robotime.ray_engine import ray_session

    # robotime's loopback-only local Ray, holding the robots' resources; the runs use it, and do not stop it
    with ray_session(None, 2, ROBOTS):
        yield ray


def config(tmp_path, **kw) -> RunConfig:
    return RunConfig(**{**TINY, "dataset_cache": str(tmp_path / "datasets"), **kw})


def stored(out) -> list[tuple[dict, dict]]:
    return EpisodeStore(out / "online").load_all()


def teacher_store(cache) -> EpisodeStore:
    (store,) = cache.glob("ministack-*")
    return EpisodeStore(store)


def events(out) -> list[dict]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def test_actors_spend_the_budget_of_the_serial_loop_and_store_the_distribution_each_step_was_sampled_from(
        tmp_path, local_ray):
    serial = train(config(tmp_path, budget=12), tmp_path / "serial", show_progress=False)
    # The fleet collects its own teacher episodes (a cache of its own), each robot on the node of its resource.
    parallel = train(config(tmp_path, budget=12, actors=2, actor_resources="robot-a,robot-b",
                            dataset_cache=str(tmp_path / "fleet-datasets")), tmp_path / "parallel", show_progress=False)
    for key in ("episodes_used", "offline_episodes", "online_episodes", "gradient_steps"):
        assert parallel[key] == serial[key], key
    assert parallel["online_episodes"] == 6 and parallel["gradient_steps"] > 0

    # Teacher slot i is the same episode whoever collects it: the serial loop, or either robot.
    ours, theirs = (teacher_store(tmp_path / cache).load_all() for cache in ("fleet-datasets", "datasets"))
    assert [m["seed"] for _, m in ours] == [m["seed"] for _, m in theirs] == [episode_seed(0, i) for i in range(6)]
    for (mine, _), (serial_episode, _) in zip(ours, theirs):
        np.testing.assert_array_equal(mine["actions"], serial_episode["actions"])
    ready = [e for e in events(tmp_path / "parallel") if e["kind"] == "actor_ready"]
    assert sorted(e["resource"] for e in ready) == ["robot-a", "robot-b"]
    assert all(e["resources"].get(e["resource"]) == 1 for e in ready), ready  # where Ray placed each one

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
WAITING, IN_EPISODE = "ray::SimulatorActor", {"student": "ray::SimulatorActor.episode",
                                              "teacher": "ray::SimulatorActor.teacher_episode"}


def _actor_processes(title: str) -> set[int]:
    """The pids of this test's actor processes titled ``title`` (or, for an episode's method, a
    title starting so; the local Ray and its workers are children of this process, so no one
    else's Ray is touched)."""
    pids = set()
    for process in psutil.Process().children(recursive=True):
        try:
            name = " ".join(process.cmdline()).strip()
        except psutil.Error:  # ended meanwhile
            continue
        if name == title or (title in IN_EPISODE.values() and name.startswith(title)):
            pids.add(process.pid)
    return pids


def test_an_actor_killed_mid_episode_is_replaced_and_a_new_episode_takes_the_place_of_the_one_cut_off(
        tmp_path, local_ray, monkeypatch):
    """kill -9 of the actor running teacher episode ``CUT["teacher"]`` and of the one running
    student episode ``CUT["student"]``, each while it runs it (an episode of its kind is stored
    by then): the run replaces the actors, collects the teacher slot again from the same start,
    does not count the student episode, starts the next index in its place and stores the
    whole budget."""
    CUT = {"teacher": 3, "student": 3}  # each started once two episodes of its kind are back
    out, cache = tmp_path / "run", tmp_path / "datasets"
    cfg = config(tmp_path, budget=8, actors=2)
    start, killed = ActorPool.start, {}

    def stored_of(kind: str) -> int:
        return len(list((out / "online").glob("*.npz"))) if kind == "student" else len(list(cache.glob("*/*.npz")))

    def start_and_kill_in_the_episode(pool, order):
        waiting = _actor_processes(WAITING)
        start(pool, order)
        if CUT[order.kind] != order.index or order.kind in killed:
            return
        # Only the actor just given this episode can go from waiting to running one while the
        # learner (this thread) waits here, and Ray retitles an actor waiting before its reply
        # leaves (the title is never stale once the episode is back), so the one seen running is
        # running this episode, 100 steps long: the kill lands inside it.
        deadline = time.time() + 120
        while time.time() < deadline:
            running = waiting & _actor_processes(IN_EPISODE[order.kind])
            if running:
                (pid,) = running
                os.kill(pid, signal.SIGKILL)
                killed[order.kind] = (pid, stored_of(order.kind))
                return
            time.sleep(0.001)
        raise AssertionError(f"no actor started {order} within 120 s")

    monkeypatch.setattr(ActorPool, "start", start_and_kill_in_the_episode)
    outcome = train(cfg, out, show_progress=False)

    assert sorted(killed) == ["student", "teacher"] and all(n >= 2 for _, n in killed.values())  # mid-run
    lost = [(e["episode"], e["index"]) for e in events(out) if e["kind"] == "actor_died"]
    assert lost == [("teacher", CUT["teacher"]), ("student", CUT["student"])]
    assert outcome["online_episodes"] == 4 and outcome["episodes_used"] == 8  # no episode lost to the budget
    teacher = teacher_store(cache)
    assert teacher.indices() == [0, 1, 2, 3] and not teacher.partial_episodes()
    assert [m["seed"] for _, m in teacher.load_all()] == [episode_seed(0, i) for i in range(4)]  # slot 3 again
    store = EpisodeStore(out / "online")
    assert len(store) == 4 and not store.partial_episodes()
    episodes = stored(out)
    assert sorted(m["index"] for _, m in episodes) == [0, 1, 2, 4]  # the cut student's seed is not used again
    assert all(e["actions"].shape == (100, 5) for e, _ in episodes + teacher.load_all())  # each one whole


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
    fleet = events(out)
    assert [(e["episode"], e["index"]) for e in fleet if e["kind"] == "actor_hung"] == [("student", hung_index)]
    assert not [e for e in fleet if e["kind"] == "actor_died"]
    indices = [m["index"] for _, m in stored(out)]
    assert hung_index not in indices and sorted(indices) == [0, 2, 3, 4]  # its reset seed not used again
    teacher = teacher_store(tmp_path / "datasets").load_all()[:4]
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
