"""Study points as Ray tasks: the points, directories and result files of the process pool
(``grid.run_points``), on a local Ray that robotime starts itself or on a Ray cluster.

Each point is one task of one CPU that trains (or resumes) the point's run in its directory.
Tasks run in the driver's working directory, so relative ``--out`` and ``dataset_cache`` paths
mean the same on every node; on a cluster those directories must be on a filesystem that every
node mounts at the same path, and every node needs robotime installed. A task whose worker
dies is run again by Ray (up to ``RETRIES`` times): the point resumes from its directory,
with every episode it stored, and an episode cut off mid-way is collected again.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Mapping

from robotime.config import RunConfig
from robotime.processes import WorkerDied
from robotime.ray_engine import ray_session
from robotime.run.loop import train

RETRIES = 3  # Ray's own default for tasks whose worker died


def _train_in(cwd: str, config: RunConfig, out: str) -> dict:
    """Train one point in the driver's working directory ``cwd``, quietly."""
    os.chdir(cwd)
    return train(config, out, show_progress=False)


def run_on_ray(points: Mapping[int, tuple[RunConfig, Path]], workers: int, address: str | None,
               on_result: Callable[[int, dict], None] | None = None) -> dict[int, dict]:
    """The result of each point ``i: (config, out)``, as Ray tasks: on a local Ray of
    ``workers`` CPUs that this call starts (and stops), or on the cluster at ``address``;
    ``on_result(i, result)`` as each lands."""
    import ray  # only a study on Ray pays for importing it

    with ray_session(address, workers):
        task = ray.remote(num_cpus=1, max_retries=RETRIES)(_train_in)
        index = {task.remote(os.getcwd(), config, str(out)): i for i, (config, out) in points.items()}
        results, pending = {}, list(index)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            i = index[done[0]]
            try:
                results[i] = ray.get(done[0])
            except ray.exceptions.RayTaskError as err:  # the training raised: the user sees its own error
                raise err.cause from None
            except ray.exceptions.WorkerCrashedError:
                raise WorkerDied(f"the Ray worker training {points[i][1]} died {RETRIES + 1} times (killed, or out "
                                 "of memory); run the same command again: finished points are kept, and "
                                 "interrupted ones resume with every episode they stored") from None
            if on_result is not None:
                on_result(i, results[i])
        return results
