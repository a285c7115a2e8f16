"""The on-disk episode store (robotime.data.episodes) and its Minari export."""

from __future__ import annotations

import importlib.util
import json
import os
import pickle
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import minari
import numpy as np
import pytest
from minari.dataset import _storages
from minari.dataset.minari_storage import MinariStorage
from synthetic import synthetic_episode, synthetic_meta, synthetic_spec

from robotime.data.episodes import (
    EpisodeFormatError,
    EpisodeStore,
    PartialEpisodeWarning,
    StoreError,
    episode_success,
    flatten_episode,
    obs_spec,
)
from robotime.data.minari_io import export_minari

REPO = Path(__file__).resolve().parents[1]
IMAGE = 16


def assert_episode_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], dict):
            assert_episode_equal(a[key], b[key])
        else:
            assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture
def store(tmp_path: Path) -> EpisodeStore:
    return EpisodeStore(tmp_path / "store", synthetic_spec(IMAGE))


def test_round_trip_is_exact(store: EpisodeStore, rng: np.random.Generator) -> None:
    episodes = [synthetic_episode(rng, length, IMAGE, success=length == 7) for length in (5, 7, 1)]
    for i, episode in enumerate(episodes):
        assert store.append(episode, synthetic_meta(seed=i)) == i
    reopened = EpisodeStore(store.directory)
    assert len(reopened) == 3 and reopened.indices() == [0, 1, 2]
    assert reopened.spec == synthetic_spec(IMAGE)
    for i, (episode, meta) in enumerate(reopened.load_all()):
        assert_episode_equal(episode, episodes[i])
        assert meta == synthetic_meta(seed=i)
    assert [episode_success(ep) for ep, _ in reopened.episodes()] == [False, True, False]
    assert sorted(os.listdir(store.directory)) == ["episode_000000.npz", "episode_000001.npz", "episode_000002.npz", "store.json"]


def test_obs_spec_from_arrays_matches_spec(rng: np.random.Generator) -> None:
    episode = synthetic_episode(rng, 3, IMAGE)
    assert obs_spec({k: v[0] for k, v in episode["obs"].items()}) == synthetic_spec(IMAGE)["obs"]


def test_spec_mismatch_names_file_and_fields(store: EpisodeStore) -> None:
    with pytest.raises(StoreError) as err:
        EpisodeStore(store.directory, synthetic_spec(IMAGE, triplet="triplet_2"))
    message = str(err.value)
    assert str(store.directory / "store.json") in message
    assert "triplet" in message and "'none'" in message and "'triplet_2'" in message
    assert "another directory" in message
    assert EpisodeStore(store.directory, synthetic_spec(IMAGE)).spec == store.spec  # same spec opens


def test_open_without_spec_needs_a_store(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="no store.json"):
        EpisodeStore(tmp_path / "missing")


def test_spec_needs_obs(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="obs_spec"):
        EpisodeStore(tmp_path / "s", {"task": "x"})


@pytest.mark.parametrize(
    ("corrupt", "match"),
    [
        (lambda ep: ep.update(rewards=ep["rewards"].astype(np.float64)), r"\['rewards'\].*float64.*astype"),
        (lambda ep: ep["obs"].update(proprio=ep["obs"]["proprio"][:, :5]), r"\['obs'\]\['proprio'\].*\(6, 11\)"),
        (lambda ep: ep.pop("teacher"), r"missing \['teacher'\]"),
        (lambda ep: ep.update(discounts=ep["discounts"][:-1]), r"\['discounts'\].*\(5,\)"),
        (lambda ep: ep["behaviour"].pop("std"), r"\['behaviour'\].*missing \['std'\]"),
        (lambda ep: ep["obs"].update(extra=ep["obs"]["proprio"]), r"unknown \['extra'\]"),
    ],
)
def test_append_validates(store: EpisodeStore, rng: np.random.Generator, corrupt, match: str) -> None:
    episode = synthetic_episode(rng, 5, IMAGE)
    corrupt(episode)
    with pytest.raises(EpisodeFormatError, match=match):
        store.append(episode, synthetic_meta())
    assert len(store) == 0 and os.listdir(store.directory) == ["store.json"]


def test_append_rejects_meta_of_another_task(store: EpisodeStore, rng: np.random.Generator) -> None:
    with pytest.raises(EpisodeFormatError, match="task"):
        store.append(synthetic_episode(rng, 2, IMAGE), synthetic_meta(task="other"))


def _write_npz(path: Path, arrays: dict) -> None:
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)


@pytest.mark.parametrize("damage", ["truncated", "garbage", "missing_key", "wrong_shape"])
def test_corrupt_file_names_the_file(store: EpisodeStore, rng: np.random.Generator, damage: str) -> None:
    episode = synthetic_episode(rng, 4, IMAGE)
    store.append(episode, synthetic_meta())
    path = store.directory / "episode_000000.npz"
    arrays = flatten_episode(episode, json.dumps(synthetic_meta()))
    if damage == "truncated":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        path.write_bytes(os.urandom(1000))
    elif damage == "missing_key":
        del arrays["actions"]
        _write_npz(path, arrays)
    else:
        arrays["obs/objects"] = arrays["obs/objects"][:, :3]
        _write_npz(path, arrays)
    with pytest.raises(StoreError) as err:
        EpisodeStore(store.directory).load(0)
    assert str(path) in str(err.value) and "Delete this file" in str(err.value)
    path.unlink()  # the fix the message gives: the slot is then re-collected
    assert store.append(synthetic_episode(rng, 4, IMAGE), synthetic_meta()) == 0


def test_concurrent_writers_and_readers_share_a_store(store: EpisodeStore, rng: np.random.Generator) -> None:
    other = EpisodeStore(store.directory)
    first, second = store.begin_episode(synthetic_meta()), other.begin_episode(synthetic_meta())
    assert (first, second) == (0, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # in-progress episodes of live writers are not partial
        reader = EpisodeStore(store.directory)
    assert reader.partial_episodes() == [] and len(reader) == 0
    other.append(synthetic_episode(rng, 3, IMAGE), synthetic_meta(seed=1))
    store.append(synthetic_episode(rng, 3, IMAGE), synthetic_meta(seed=0))
    assert [meta["seed"] for _, meta in reader.episodes()] == [0, 1]
    store.begin_episode()
    store.begin_episode()
    with pytest.raises(ValueError, match="pass slot="):
        store.append(synthetic_episode(rng, 3, IMAGE), synthetic_meta())


CHILD = """
import sys, time
import numpy as np
from synthetic import synthetic_episode, synthetic_meta, synthetic_spec
from robotime.data.episodes import EpisodeStore

directory, hang_at, image = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
store = EpisodeStore(directory, synthetic_spec(image))
rng = np.random.default_rng(int(time.time_ns() % 2**32))
print("ready", flush=True)
while True:
    slot = store.begin_episode(synthetic_meta(seed=len(store)))
    print("begun", slot, flush=True)
    episode = synthetic_episode(rng, 30, image)
    if slot == hang_at:
        time.sleep(60)  # collecting, until killed
    store.append(episode, synthetic_meta(seed=slot))
    print("done", slot, flush=True)
"""


def _spawn(directory: Path, hang_at: int, image: int) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "tests")])}
    return subprocess.Popen(
        [sys.executable, "-c", CHILD, str(directory), str(hang_at), str(image)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )


def _wait_for(child: subprocess.Popen, line: str) -> None:
    for got in child.stdout:
        if got.strip() == line:
            return
    raise AssertionError(f"child exited before printing {line!r}")


def _kill(child: subprocess.Popen) -> None:
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    child.stdout.close()


def test_crash_mid_episode_keeps_completed_and_reports_partial(tmp_path: Path) -> None:
    directory = tmp_path / "store"
    child = _spawn(directory, hang_at=3, image=IMAGE)
    _wait_for(child, "begun 3")
    _kill(child)
    with pytest.warns(PartialEpisodeWarning, match=r"slots \[3\].*not recoverable.*never written"):
        store = EpisodeStore(directory)
    assert store.indices() == [0, 1, 2]
    assert [meta["seed"] for _, meta in store.episodes()] == [0, 1, 2]
    (partial,) = store.partial_episodes()
    assert partial.slot == 3 and partial.meta["seed"] == 3 and partial.pid == child.pid
    assert time.time() - 120 < partial.started <= time.time()
    assert store.discard_partial() == [partial]
    assert store.partial_episodes() == [] and not partial.path.exists()


def test_crash_partial_slot_is_recollected(tmp_path: Path, rng: np.random.Generator) -> None:
    directory = tmp_path / "store"
    child = _spawn(directory, hang_at=1, image=IMAGE)
    _wait_for(child, "begun 1")
    _kill(child)
    with pytest.warns(PartialEpisodeWarning):
        store = EpisodeStore(directory)
    assert store.append(synthetic_episode(rng, 3, IMAGE), synthetic_meta()) == 1
    assert store.partial_episodes() == [] and store.indices() == [0, 1]


def test_kill_at_random_moments_never_loses_a_completed_episode(tmp_path: Path) -> None:
    directory = tmp_path / "store"
    kill_rng = np.random.default_rng(1)
    completed: set[int] = set()
    for _ in range(4):
        child = _spawn(directory, hang_at=-1, image=48)
        _wait_for(child, "ready")
        time.sleep(kill_rng.uniform(0.05, 0.4))
        _kill(child)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PartialEpisodeWarning)
            store = EpisodeStore(directory)
        indices = store.indices()
        assert completed <= set(indices) and indices == list(range(len(indices)))
        completed = set(indices)
        for episode, meta in store.episodes():  # every completed file loads
            assert len(episode["actions"]) == 30
        assert len(store.partial_episodes()) <= 1
        assert not [name for name in os.listdir(directory) if name.endswith(".tmp")]
    assert completed, "the child never completed an episode; lengthen the kill delays"


# --- Minari export ----------------------------------------------------------------------------


class PickleStorage(MinariStorage):
    """A test-only Minari backend for machines without h5py/pyarrow (pickle per episode)."""

    FORMAT = "robotime-test-pickle"

    @classmethod
    def _create(cls, data_path, observation_space, action_space, jpeg_encoding=True):
        return cls(data_path, observation_space, action_space, jpeg_encoding)

    def _meta_path(self, i: int) -> Path:
        return self.data_path / f"episode_{i}.json"

    def update_episodes(self, episodes):
        total, steps = self.total_episodes, self.total_steps
        for ep in episodes:
            i = total if ep.id is None else ep.id
            data = {k: getattr(ep, k) for k in ("observations", "actions", "rewards", "terminations", "truncations", "infos")}
            (self.data_path / f"episode_{i}.pkl").write_bytes(pickle.dumps({"id": i, **data}))
            self._meta_path(i).write_text(json.dumps({"id": i, "total_steps": len(ep.rewards), "seed": ep.seed}))
            total, steps = max(total, i + 1), steps + len(ep.rewards)
        self.update_metadata({"total_episodes": total, "total_steps": steps})

    def get_episodes(self, episode_indices):
        for i in episode_indices:
            yield pickle.loads((self.data_path / f"episode_{i}.pkl").read_bytes())

    def update_episode_metadata(self, metadatas, episode_indices=None):
        for meta, i in zip(metadatas, episode_indices, strict=True):
            self._meta_path(i).write_text(json.dumps({**json.loads(self._meta_path(i).read_text()), **meta}))

    def get_episode_metadata(self, episode_indices):
        for i in episode_indices:
            yield json.loads(self._meta_path(i).read_text())


FORMATS = [
    pytest.param("hdf5", marks=pytest.mark.skipif(not importlib.util.find_spec("h5py"), reason="needs h5py")),
    PickleStorage.FORMAT,
]


@pytest.mark.parametrize("data_format", FORMATS)
@pytest.mark.filterwarnings("ignore:`(author|author_email|code_permalink|eval_env|env_spec)")
@pytest.mark.filterwarnings("ignore:env_spec is None")
def test_minari_export_loads_back_equal(
    tmp_path: Path, rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch, data_format: str
) -> None:
    monkeypatch.setitem(_storages._registry, PickleStorage.FORMAT, lambda: PickleStorage)
    store = EpisodeStore(tmp_path / "store", synthetic_spec(40))
    episodes = [synthetic_episode(rng, length, 40, success=True) for length in (6, 3)]
    episodes[1]["discounts"][-1] = 0.0  # a true terminal at the last step
    for i, episode in enumerate(episodes):
        store.append(episode, synthetic_meta(seed=i))
    root = tmp_path / "minari"
    export_minari(store.directory, "robotime/synthetic-v0", minari_root=root, data_format=data_format)
    assert "MINARI_DATASETS_PATH" not in os.environ or os.environ["MINARI_DATASETS_PATH"] != str(root)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    dataset = minari.load_dataset("robotime/synthetic-v0")
    assert len(dataset) == 2 and dataset.total_steps == 9
    assert dataset.storage.metadata["robotime_spec"] == store.spec
    metas = list(dataset.storage.get_episode_metadata(range(2)))
    for i, (loaded, episode) in enumerate(zip(dataset.iterate_episodes(), episodes)):
        assert json.loads(metas[i]["robotime_meta"]) == synthetic_meta(seed=i)
        for key, value in episode["obs"].items():
            np.testing.assert_array_equal(loaded.observations[key], value)
            assert loaded.observations[key].dtype == value.dtype
        np.testing.assert_array_equal(loaded.actions, episode["actions"])
        np.testing.assert_array_equal(loaded.rewards, episode["rewards"])
        np.testing.assert_array_equal(loaded.terminations, episode["discounts"] == 0)
        np.testing.assert_array_equal(loaded.truncations[-1], i == 0)
        assert not loaded.truncations[:-1].any()
        infos = loaded.infos
        for key in ("shaped_rewards", "success", "discounts"):
            np.testing.assert_array_equal(infos[key][1:], episode[key])
            assert not infos[key][0].any()
        for dist in ("behaviour", "teacher"):
            for param, value in episode[dist].items():
                np.testing.assert_array_equal(infos[f"{dist}_{param}"][1:], value)
    assert dataset.action_space.contains(episodes[0]["actions"][0])
    assert dataset.observation_space.contains({k: v[0] for k, v in episodes[0]["obs"].items()})
