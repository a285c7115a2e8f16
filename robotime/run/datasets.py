"""Where a run's teacher datasets (data D) are cached and under which names: one store per
task, triplet, teacher (and its version), observations and seed, in ``RunConfig.dataset_cache``,
which every run with those settings shares and a larger budget extends."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from robotime.config import ConfigError, RunConfig
from robotime.run.collect import OBS_MODE_OF_DATA
from robotime.teachers.registry import teacher_key


def dataset_name(c: RunConfig) -> str:
    """The cache key of a run's teacher dataset: every run with the same task, triplet,
    teacher (and its version), observations and seed trains on the first ``n_offline``
    episodes of one store, so a larger budget extends a smaller one's episodes (episode
    ``i`` of a seed is the same whoever collects it)."""
    return store_name(c.task, c.triplet, c.teacher, OBS_MODE_OF_DATA[c.obs_mode], c.image_size, c.seed)


def store_name(task: str, triplet: str, teacher: str, data_mode: str, image_size: int, seed: int) -> str:
    """The cache name of a teacher dataset (``dataset_name``), from what it holds."""
    return f"{task}-{triplet}-{teacher_key(task, teacher)}-{data_mode}{image_size}-s{seed}"


def store_name_of_spec(spec: dict[str, Any]) -> str:
    """The cache name under which a run finds the teacher dataset of store spec ``spec``; none for
    a dataset of an env of one's own, whose runs keep their teacher episodes in their own directory."""
    if "task" not in spec:
        raise ConfigError(f"the dataset was collected on the env {spec.get('env')!r}, not a built-in task: a run on "
                          "an env of its own keeps its teacher episodes in its own directory, not in a dataset "
                          "cache; import it into <run>/offline with --out")
    images = [e["shape"] for e in spec["obs"].values() if len(e["shape"]) == 3]
    return store_name(spec["task"], str(spec["triplet"]), spec["teacher"], "both" if images else "state",
                      images[0][0] if images else RunConfig().image_size, spec["seed"])


def dataset_dir(c: RunConfig) -> Path:
    """The store of a run's teacher episodes in its cache. A store named by its size
    (``...-n<episodes>-s<seed>``, as caches were before stores grew) is taken over, the
    largest one, so that no episode it holds is collected again."""
    cache = Path(c.dataset_cache)
    store = cache / dataset_name(c)
    if store.exists() or not cache.is_dir():
        return store
    sized = re.compile(re.escape(store.name[: -len(f"-s{c.seed}")]) + rf"-n(\d+)-s{c.seed}")
    legacy = [(int(m.group(1)), d) for d in cache.iterdir() if (m := sized.fullmatch(d.name))]
    if legacy:
        episodes, largest = max(legacy)
        largest.rename(store)
        print(f"collect: {largest.name} ({episodes} episodes) is now {store.name}, which grows as budgets need")
    return store
