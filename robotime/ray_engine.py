"""The Ray that robotime runs on: one the caller has initialised, the cluster at an address,
or a local Ray that robotime starts by itself (and stops). Study points (``study/ray_points``)
and a run's actors (``run/parallel``) both go through ``ray_session``."""

from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Iterator


@contextmanager
def ray_session(address: str | None, cpus: int) -> Iterator[None]:
    """Ray within the block: the one already initialised, else the cluster at ``address``,
    else a local Ray of ``cpus`` CPUs on the loopback address; what this starts, it stops."""
    import ray

    started = not ray.is_initialized()
    if started:
        local = {"num_cpus": max(1, cpus)} if address is None else {}
        if address is None:  # Ray nices its workers by default; robotime's work runs at the user's priority
            os.environ.setdefault("RAY_worker_niceness", "0")
        ray.init(address=address, include_dashboard=False, log_to_driver=False, **local)
    try:
        yield
    finally:
        if started:
            ray.shutdown()
