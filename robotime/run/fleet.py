"""A run's fleet: the Ray session and the actors (run/parallel.py) that act the budget's
episodes, opened when the run first has an episode to act and closed once it has trained, and
the teacher episodes it collects.

The order the budget allows. The teacher episodes come first, as many at once as there are
actors: the student's observation statistics are those of the teacher data and its warm-up
trains on them, so no student episode can start before the teacher data is whole. Then the
student episodes, while the learner trains (run/loop.py). A resumed run opens a fleet only for
the episodes its stores lack.
"""

from __future__ import annotations

from contextlib import ExitStack
from typing import Any, Callable

from robotime.config import RunConfig
from robotime.data.episodes import EpisodeStore, episode_success
from robotime.progress import progress_bar
from robotime.ray_engine import ray_session
from robotime.run.collect import discard_cut_off, episode_seed, teacher_meta
from robotime.run.parallel import ActorPool, Order


class Fleet:
    """The run's actors on the Ray at ``ray_address`` (else the Ray already initialised, else a
    local one of ``actors`` CPUs holding every ``actor_resources`` named), opened by the first
    ``pool()`` and closed with the block; ``record`` gets the fleet's events."""

    def __init__(self, config: RunConfig, ray_address: str | None, record: Callable[[dict], None]) -> None:
        self._config, self._address, self._record = config, ray_address, record
        self._stack = ExitStack()
        self._pool: ActorPool | None = None

    def pool(self) -> ActorPool:
        if self._pool is None:
            c = self._config
            resources: dict[str, float] = {}
            for name in c.acting.actor_resource_names:
                resources[name] = resources.get(name, 0) + 1
            self._stack.enter_context(ray_session(self._address, c.actors, resources))
            self._pool = ActorPool(c, c.actors, self._record)
            self._stack.callback(self._pool.close)
        return self._pool

    def __enter__(self) -> "Fleet":
        return self

    def __exit__(self, *exc: Any) -> None:
        self._pool = None
        self._stack.close()


def collect_on_fleet(store: EpisodeStore, pool: ActorPool, episodes: int, seed: int, show_progress: bool = True,
                     meanwhile: Callable[[], None] | None = None) -> EpisodeStore:
    """Fill ``store`` with ``episodes`` teacher episodes of the dataset with seed ``seed``, one
    on each idle actor, the way ``run.collect.collect_into_store`` does in one process: completed
    ones already there count, cut-off slots are collected again, and each slot is claimed before
    its episode starts, so a store shared by concurrent runs gets each slot once. A slot lost with
    its actor is given up and collected again, from the same start. ``meanwhile`` is called once
    the first episodes are under way (the run builds its learner while its robots act)."""
    discard_cut_off(store)
    meta = teacher_meta(store)
    with progress_bar(show_progress and len(store) < episodes) as bar:
        job = bar.add_task(f"teacher episodes on {pool.size} actors -> {store.directory}", total=episodes,
                           completed=min(len(store), episodes))
        while len(store) < episodes or pool.in_flight:
            while pool.idle and len(store) + pool.in_flight < episodes:
                pool.start(Order(store.begin_episode(meta)))
            if meanwhile is not None:
                meanwhile()
                meanwhile = None
            for arrival in pool.arrivals(wait=True):
                slot = arrival.order.index
                if arrival.episode is None:
                    store.release(slot)
                    continue
                store.append(arrival.episode, {**meta, "seed": episode_seed(seed, slot),
                                               "success": episode_success(arrival.episode)}, slot=slot)
            bar.update(job, completed=min(len(store), episodes))
    return store
