"""What the benchmarks of a run's wall time measure of it (benchmarks/parallel_run.py,
robot_fleet.py): its training's wall time, from its ``metrics.jsonl``, and its learner's time
alone, gradient steps on its own episodes timed with nothing else running."""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import numpy as np

from robotime.config import RunConfig
from robotime.data.episodes import EpisodeStore
from robotime.data.replay import MixedSampler, Replay
from robotime.run.student import student_view
from robotime.run.trained import load_trained


def run_events(run: Path) -> list[dict]:
    """The events of the run's ``metrics.jsonl``, in order."""
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def trained_seconds(run: Path) -> float:
    """The run's wall time up to the end of training, from its ``metrics.jsonl``."""
    events = run_events(run)
    ends = [e["wall_seconds"] for e in events if e["kind"] == "trained"]
    if len(ends) != 1 or sum(e["kind"] == "start" for e in events) != 1:
        raise SystemExit(f"{run} was resumed or is unfinished: delete it and run again for a timing")
    return ends[0]


def learner_seconds(run: Path, config: RunConfig, updates: int) -> float:
    """Seconds per gradient step (sampling included) on ``run``'s teacher and student episodes."""
    trained, learner, state = load_trained(run)
    teacher_store = EpisodeStore(trained.teacher_data_dir())
    offline = Replay.from_episodes([teacher_store.load(i)[0] for i in teacher_store.indices()[: config.n_offline]],
                                   offline=True)
    online = Replay.from_episodes([e for e, _ in EpisodeStore(run / "online").load_all()], offline=False)
    schedule_steps = learner.config.schedule_steps  # the share of D in a batch, as the run draws it
    sampler = MixedSampler(offline, online, lambda step: trained.method.offline_fraction(step / schedule_steps))

    def update(state, i: int):
        batch = sampler.sample(np.random.default_rng(i), config.batch_size, trained.config.n_step, config.discount,
                               reward_key=config.method_row().reward_key, step=i)
        batch = {**batch, **{k: student_view(batch[k], trained.keys, trained.normalizer,
                                             trained.config.student_previous_action) for k in ("obs", "next_obs")}}
        return learner.update(state, batch, jax.random.PRNGKey(i))[0]

    state = jax.block_until_ready(update(state, 0))  # compiles
    start = time.perf_counter()
    for i in range(updates):
        state = update(state, i)
    jax.block_until_ready(state)
    return (time.perf_counter() - start) / updates
