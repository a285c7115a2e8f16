"""Episode stores as Minari datasets and back (minari 0.5.4): ``export_minari`` and
``import_minari``.

What goes where:

- observations: a ``Dict`` space from ``spec["obs"]`` (uint8 keys as Box(0, 255), other
  keys as unbounded Box), T+1 entries per episode;
- actions: ``Box([-1, -1, -1, -1, 0], [1, 1, 1, 1, 1])`` float32 (the last entry is the
  gripper class);
- rewards: the sparse rewards; terminations: steps whose discount is 0; truncations:
  the last step unless it terminated (episodes are fixed-length);
- infos, flat keys (Minari's backends do not all round-trip nested infos):
  ``shaped_rewards``, ``success``, ``discounts``, ``behaviour_mean``, ``behaviour_std``,
  ``behaviour_gripper_logits``, ``teacher_mean``, ``teacher_std``,
  ``teacher_gripper_logits``. Following Gymnasium (and Minari's own collector), infos
  have T+1 entries: entry 0 is the reset info (zeros), entry t+1 belongs to step t;
- episode metadata: ``robotime_meta`` (the episode's meta as JSON) and ``seed`` when
  the meta has an integer seed; dataset metadata: ``robotime_spec`` (the store spec);
- the environment spec of the built-in tasks (``robotime/MiniStack-v0``,
  ``robotime/RGBStacking-v0`` with the store's triplet, observations and sparse reward), or
  of the store's env entry (``entry_env_spec``), so that ``dataset.recover_environment()``
  builds the environment the episodes came from.

``import_minari`` reads such a dataset back into an episode store, exactly: every step's
teacher distribution travels in the infos, so the imported episodes are teacher data D as
if collected here. A dataset that robotime did not write lacks those distributions (and
robotime's action layout) and is refused: a run reads it as demonstrations instead
(robotime/data/demonstrations.py).

Images are stored losslessly (``jpeg_encoding=False``) unless asked otherwise. Minari
needs a storage backend installed: ``h5py`` for "hdf5", the default (``minari[hdf5]``),
or ``pyarrow`` for "arrow"/"parquet" (``minari[arrow]``; not exercised by the tests).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
from pathlib import Path
from typing import Any, Iterator, Mapping

import gymnasium as gym
import minari
import numpy as np
from minari.data_collector import EpisodeBuffer

from robotime.data.episodes import DIST_KEYS, EpisodeStore, StoreError
from robotime.entries import check_env_entry, is_object_name, object_error, portable_entry, split_entry
from robotime.distributions import PARAM_KEYS, ActionLayout

INFO_STEP_KEYS = ("shaped_rewards", "success", "discounts")


def observation_space(obs: Mapping[str, Mapping[str, Any]]) -> gym.spaces.Dict:
    """The Dict observation space of a spec's ``obs`` entry."""
    spaces = {}
    for key, entry in obs.items():
        dtype, shape = np.dtype(entry["dtype"]), tuple(entry["shape"])
        if dtype == np.uint8:
            spaces[key] = gym.spaces.Box(0, 255, shape, dtype)
        else:
            spaces[key] = gym.spaces.Box(-np.inf, np.inf, shape, dtype)
    return gym.spaces.Dict(spaces)


TASK_ENVS = {"ministack": ("robotime/MiniStack-v0", "robotime.tasks.ministack.env:MiniStackEnv"),
             "rgb-stacking": ("robotime/RGBStacking-v0", "robotime.tasks.rgb_stacking.env:RGBStackingEnv")}


def entry_env_spec(entry: str, kwargs: Mapping[str, Any]) -> gym.envs.registration.EnvSpec:
    """The gymnasium spec that builds the environment an env entry names (``robotime.entries``):
    a Gymnasium id's registered spec with the entry's keyword arguments (``max_episode_steps`` its
    time limit), or for ``module:attribute`` one that calls ``robotime.entries.make_entry_env``
    (a file's path made absolute), so that the module is found as robotime finds it."""
    if is_object_name(entry):
        raise object_error(entry, "env")
    kwargs = dict(kwargs)
    if split_entry(entry) is None:
        check_env_entry(entry)
        registered = gym.spec(entry)
        limit = kwargs.pop("max_episode_steps", registered.max_episode_steps)
        return dataclasses.replace(registered, kwargs={**registered.kwargs, **kwargs}, max_episode_steps=limit)
    return gym.envs.registration.EnvSpec(id=split_entry(entry)[1].split(".")[-1],
                                         entry_point="robotime.entries:make_entry_env",
                                         kwargs={"entry": portable_entry(entry), "kwargs": kwargs})


def env_spec(spec: Mapping[str, Any]) -> gym.envs.registration.EnvSpec | None:
    """The gymnasium spec of the environment a store's episodes came from: its env entry's
    (``entry_env_spec``), or a built-in task's with its triplet, the store's observations and
    the sparse reward; None for a store that names neither."""
    if "env" in spec:
        return entry_env_spec(spec["env"], spec.get("env_kwargs") or {})
    if spec.get("task") not in TASK_ENVS:
        return None
    env_id, entry_point = TASK_ENVS[spec["task"]]
    images = [tuple(e["shape"]) for e in spec["obs"].values() if len(e["shape"]) == 3]
    kwargs: dict[str, Any] = {"triplet": str(spec["triplet"]), "obs_mode": "both" if images else "state",
                              "reward": "sparse"}
    if images:
        kwargs["image_size"] = images[0][0]
    return gym.envs.registration.EnvSpec(id=env_id, entry_point=entry_point, kwargs=kwargs)


def action_space(layout: ActionLayout) -> gym.spaces.Box:
    """The continuous dimensions in [-1, 1], then the gripper's class in [0, 1] if there is one."""
    low = np.array([-1.0] * layout.arm_dims + [0.0] * layout.gripper, np.float32)
    return gym.spaces.Box(low, np.ones(layout.action_dims, np.float32), dtype=np.float32)


def step_infos(episode: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Per-step data Minari has no field for, as T+1 infos (entry 0 = reset info, zeros)."""
    flat = {key: episode[key] for key in INFO_STEP_KEYS}
    flat.update({f"{d}_{p}": episode[d][p] for d in DIST_KEYS for p in PARAM_KEYS})
    return {key: np.concatenate([np.zeros_like(v[:1]), v]) for key, v in flat.items()}


def episode_buffer(index: int, episode: Mapping[str, Any], meta: Mapping[str, Any]) -> EpisodeBuffer:
    terminations = episode["discounts"] == 0.0
    truncations = np.zeros_like(terminations)
    truncations[-1] = not terminations[-1]
    seed = meta.get("seed")
    return EpisodeBuffer(
        id=index,
        seed=seed if isinstance(seed, int) else None,
        observations=dict(episode["obs"]),
        actions=episode["actions"],
        rewards=episode["rewards"],
        terminations=terminations,
        truncations=truncations,
        infos=step_infos(episode),
    )


@contextlib.contextmanager
def datasets_path(path: str | os.PathLike[str] | None) -> Iterator[None]:
    """Point Minari at ``path`` (its ``MINARI_DATASETS_PATH``) inside the block; None leaves it."""
    if path is None:
        yield
        return
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(Path(path).resolve())
    try:
        yield
    finally:
        if old is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def export_minari(
    store_dir: str | os.PathLike[str],
    dataset_id: str,
    *,
    env: str | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    minari_root: str | os.PathLike[str] | None = None,
    data_format: str = "hdf5",
    jpeg_encoding: bool = False,
    author: str | None = None,
    author_email: str | None = None,
    code_permalink: str | None = None,
    description: str | None = None,
) -> minari.MinariDataset:
    """Write the episodes of the store at ``store_dir`` as Minari dataset ``dataset_id``.

    ``dataset_id`` follows Minari: ``(namespace/)name-v<version>``. ``minari_root``
    is where Minari keeps datasets (default: ``$MINARI_DATASETS_PATH`` or
    ``~/.minari/datasets``); load the result with ``minari.load_dataset(dataset_id)``
    under the same root. Dataset episode i is the store's i-th completed slot (slots
    still in progress or partial are left out). Episodes are written one at a time, so
    memory stays at one episode. ``env`` (an env entry, with ``env_kwargs``) names the
    environment the dataset recovers in place of the store's own, for a store whose env was an
    object given in Python or whose entry no longer imports.
    """
    store = EpisodeStore(store_dir)
    if len(store) == 0:
        raise ValueError(f"{store_dir}: the store holds no completed episode; nothing to export")
    spec = store.spec
    recovered = entry_env_spec(env, env_kwargs or {}) if env else env_spec(spec)
    metas: list[str] = []

    def buffers() -> Iterator[EpisodeBuffer]:
        for i, (episode, meta) in enumerate(store.episodes()):
            metas.append(json.dumps(meta))
            yield episode_buffer(i, episode, meta)

    with datasets_path(minari_root):
        stream = buffers()
        dataset = minari.create_dataset_from_buffers(
            dataset_id,
            [next(stream)],
            env=recovered,
            observation_space=observation_space(spec["obs"]),
            action_space=action_space(store.layout),
            algorithm_name=f"robotime:{spec.get('teacher', 'unknown')}",
            author=author,
            author_email=author_email,
            code_permalink=code_permalink,
            description=description or f"robotime episodes of {_source_words(spec)}",
            data_format=data_format,
            jpeg_encoding=jpeg_encoding,
        )
        for buffer in stream:
            dataset.update_dataset_from_buffer([buffer])
        dataset.storage.update_episode_metadata(({"robotime_meta": m} for m in metas), range(len(metas)))
        dataset.storage.update_metadata({"robotime_spec": spec})
        return minari.load_dataset(dataset_id)


def _source_words(spec: Mapping[str, Any]) -> str:
    """What a store's episodes were collected on, in words."""
    if "env" in spec:
        return f"env {spec['env']!r}" + (f" with {json.dumps(spec['env_kwargs'])}" if spec.get("env_kwargs") else "")
    return f"task {spec.get('task')!r}, triplet {spec.get('triplet')!r}"


def _load(dataset_id: str) -> tuple[minari.MinariDataset, dict[str, Any]]:
    """A Minari dataset under the current root and its robotime store spec."""
    try:
        dataset = minari.load_dataset(dataset_id)
    except (FileNotFoundError, ValueError, gym.error.Error) as err:
        raise StoreError(f"no Minari dataset {dataset_id!r} under {os.environ.get('MINARI_DATASETS_PATH', '~/.minari')} "
                         f"({err}); give its id and root as export-minari printed them") from None
    spec = dataset.storage.metadata.get("robotime_spec")
    if spec is None:
        raise StoreError(f"Minari dataset {dataset_id!r} was not written by robotime: it lacks the teacher's "
                         "distribution at every step that teacher data needs; train on it as demonstrations instead "
                         f"(robotime train --demonstrations {dataset_id} --teacher none, or --teacher bc:{dataset_id})")
    return dataset, spec


def minari_spec(dataset_id: str, *, minari_root: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """The episode-store spec of a Minari dataset written by ``export_minari``."""
    with datasets_path(minari_root):
        return _load(dataset_id)[1]


def import_minari(dataset_id: str, out: str | os.PathLike[str], *,
                  minari_root: str | os.PathLike[str] | None = None) -> EpisodeStore:
    """Read Minari dataset ``dataset_id`` (written by ``export_minari``) into the episode
    store ``out``, episode for episode; episodes ``out`` already holds count (the import
    resumes), so importing twice adds nothing."""
    with datasets_path(minari_root):
        dataset, spec = _load(dataset_id)
        store = EpisodeStore(out, spec)
        metas = list(dataset.storage.get_episode_metadata(range(dataset.total_episodes)))
        for i, episode in enumerate(dataset.iterate_episodes()):
            if i >= len(store):
                store.append(episode_of(episode), json.loads(metas[i]["robotime_meta"]))
    return store


def episode_of(data: Any) -> dict[str, Any]:
    """A robotime episode of a Minari ``EpisodeData`` written by ``export_minari``."""
    infos = {key: np.asarray(value)[1:] for key, value in data.infos.items()}  # entry 0 is the reset info
    return {"obs": {k: np.asarray(v) for k, v in data.observations.items()},
            "actions": np.asarray(data.actions, np.float32), "rewards": np.asarray(data.rewards, np.float32),
            "shaped_rewards": infos["shaped_rewards"].astype(np.float32),
            "discounts": infos["discounts"].astype(np.float32), "success": infos["success"].astype(bool),
            **{d: {p: infos[f"{d}_{p}"].astype(np.float32) for p in PARAM_KEYS} for d in DIST_KEYS}}
