"""Student episodes from Ray actors while the learner trains, against the serial loop."""

import json
import os
import signal
import time

import numpy as np
import psutil
import pytest

from robotime.config import ConfigError, RunConfig
from robotime.data.episodes import EpisodeStore
from robotime.run.loop import train
from robotime.run.parallel import ActorPool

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


def test_actors_refuse_a_users_own_environment(tmp_path):
    from robotime.tasks.registry import make_env

    env = make_env("ministack", "1", obs_mode="state", reward="sparse")
    with pytest.raises(ConfigError, match="actors=0"):
        train(config(tmp_path, budget=12, actors=1), tmp_path / "run", env=env, show_progress=False)
