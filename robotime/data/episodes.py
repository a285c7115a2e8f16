"""The on-disk episode store: one crash-safe compressed ``.npz`` per completed episode.

Layout of a store directory::

    store.json               the spec (task, triplet, teacher, obs keys/shapes/dtypes, ...)
    episode_000000.npz       completed episodes, one per slot, nested keys joined by "/"
    episode_000007.partial   marker of an episode being collected (or of one whose process died)
    .*.tmp                   files being written; renamed into place only once complete

Crash safety. An episode file is written to a temporary file in the same directory,
flushed, fsynced and renamed with ``os.replace``, so a name ``episode_*.npz`` always
holds a complete episode. Before collection starts, ``begin_episode`` claims a slot
by creating its ``.partial`` marker and holding an advisory lock (``flock``) on it
until ``append`` has written the episode; the kernel drops the lock when a process
dies. A marker nobody holds is therefore a *partial episode*: its process died
mid-episode and its steps, never written, are lost. Opening a store warns about them
once; the next claim re-collects such a slot (or ``discard_partial`` removes them).

Several processes may write one store at once (each claims its own slots); readers may
open it at any time. Slots are claimed lowest-free-first, so deleting a corrupt file
makes the store re-collect that slot.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import socket
import time
import uuid
import warnings
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from robotime.distributions import PARAM_KEYS, STACKING, ActionLayout

SPEC_FILE = "store.json"
STEP_KEYS = ("rewards", "shaped_rewards", "discounts")
DIST_KEYS = ("behaviour", "teacher")
EPISODE_KEYS = ("obs", "actions", *STEP_KEYS, "success", *DIST_KEYS)
META_CHECKED_AGAINST_SPEC = ("task", "triplet", "teacher")
_EPISODE_RE = re.compile(r"^episode_(\d+)\.npz$")
_MARKER_RE = re.compile(r"^episode_(\d+)\.partial$")
_SLOT_TMP_RE = re.compile(r"^\.episode_(\d+)\.npz\.[0-9a-f]+\.tmp$")


class StoreError(ValueError):
    """The store on disk cannot be used as asked (wrong spec, corrupt file, ...)."""


class EpisodeFormatError(ValueError):
    """An episode dict does not follow the team's episode format."""


class PartialEpisodeWarning(UserWarning):
    """A store holds episodes whose collection started but never completed."""


@dataclass(frozen=True)
class PartialEpisode:
    """An episode whose process died after ``begin_episode`` and before ``append``."""

    slot: int
    path: Path
    started: float | None  # time.time() at begin_episode; None if the marker is unreadable
    pid: int | None
    host: str | None
    meta: dict[str, Any]


def obs_spec(observation_space: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """The ``spec["obs"]`` entry for per-step observations with ``.shape`` and ``.dtype``.

    Pass a ``gymnasium.spaces.Dict`` (e.g. ``env.observation_space``) or a mapping of
    per-step arrays such as ``{k: v[0] for k, v in episode["obs"].items()}``.
    """
    return {
        key: {"shape": [int(n) for n in value.shape], "dtype": np.dtype(value.dtype).name}
        for key, value in observation_space.items()
    }


def normalise_spec(spec: Mapping[str, Any]) -> dict[str, Any]:
    """The spec as it is stored (a JSON round trip), after checking its ``obs`` entry."""
    try:
        spec = json.loads(json.dumps(spec))
    except (TypeError, ValueError) as e:
        raise StoreError(f"store spec must be JSON-serialisable (str, numbers, lists, dicts): {e}") from e
    if not isinstance(spec, dict):
        raise StoreError(f"store spec must be a dict, got {type(spec).__name__}")
    obs = spec.get("obs")
    if not isinstance(obs, dict) or not obs:
        raise StoreError(
            "store spec needs 'obs': {key: {'shape': [...], 'dtype': '...'}} for every observation key; "
            "build it with robotime.data.episodes.obs_spec(env.observation_space)"
        )
    for key, entry in obs.items():
        if "/" in key:
            raise StoreError(f"observation key {key!r} must not contain '/' (it separates nested npz keys)")
        if not isinstance(entry, dict) or set(entry) != {"shape", "dtype"}:
            raise StoreError(f"spec['obs'][{key!r}] must be {{'shape': [...], 'dtype': '...'}}, got {entry!r}")
        try:
            np.dtype(entry["dtype"])
        except TypeError as e:
            raise StoreError(f"spec['obs'][{key!r}]['dtype'] = {entry['dtype']!r} is not a numpy dtype") from e
    spec_layout(spec)
    return spec


def layout_spec(layout: ActionLayout) -> dict[str, Any]:
    """What a store's spec records of an action layout (``spec_layout`` reads it back)."""
    return {"action_dims": layout.action_dims} | ({} if layout.gripper else {"gripper": False})


def spec_layout(spec: Mapping[str, Any]) -> ActionLayout:
    """The action layout of a store's spec: ``action_dims`` entries per action, the last of them
    the gripper's class unless ``gripper`` is false (a spec without them: the stacking tasks')."""
    dims, gripper = spec.get("action_dims", STACKING.action_dims), spec.get("gripper", True)
    if not isinstance(gripper, bool) or not isinstance(dims, int) or dims < 1 + gripper:
        raise StoreError(f"spec['action_dims'] = {dims!r} with spec['gripper'] = {gripper!r}: an action needs at "
                         "least one continuous entry, and one more for a gripper")
    return ActionLayout(dims - gripper, gripper)


def step_signals(reward: float, info: Mapping[str, Any]) -> tuple[float, float, bool]:
    """What an episode records of a step (the environment contract, robotime/run/contract.py): its
    sparse reward (the info's ``sparse_reward``, else the step's reward), its shaped reward (the
    info's ``shaped_reward``, else the sparse one) and its success (the info's ``success``, else
    Gymnasium-Robotics' ``is_success``, else a positive sparse reward)."""
    sparse = float(info.get("sparse_reward", reward))
    shaped = float(info.get("shaped_reward", sparse))
    return sparse, shaped, bool(info.get("success", info.get("is_success", sparse > 0)))


def _check_array(name: str, value: Any, dtype: Any, shape: tuple[int, ...]) -> None:
    dtype = np.dtype(dtype)
    if not isinstance(value, np.ndarray):
        raise EpisodeFormatError(f"episode{name} must be a numpy array, got {type(value).__name__}")
    if value.dtype != dtype or value.shape != shape:
        hint = f" (cast with .astype(np.{dtype.name}))" if value.dtype != dtype else ""
        raise EpisodeFormatError(
            f"episode{name} must be {dtype.name} of shape {shape}, got {value.dtype.name} of shape {value.shape}{hint}"
        )


def _check_keys(name: str, value: Any, expected: tuple[str, ...]) -> None:
    if not isinstance(value, Mapping):
        raise EpisodeFormatError(f"episode{name} must be a dict with keys {list(expected)}, got {type(value).__name__}")
    missing, unknown = set(expected) - set(value), set(value) - set(expected)
    if missing or unknown:
        raise EpisodeFormatError(
            f"episode{name} must have exactly the keys {sorted(expected)}; missing {sorted(missing)}, unknown {sorted(unknown)}"
        )


def validate_episode(episode: Mapping[str, Any], obs: Mapping[str, Any] | None = None,
                     layout: ActionLayout | None = None) -> int:
    """Check an episode against the team's format and return its length T.

    ``obs`` is a spec's ``obs`` entry; without it observation keys, per-step shapes
    and dtypes are only checked for consistency with T. ``layout``: the actions' layout;
    without it, the one of the episode's behaviour distribution.
    """
    _check_keys("", episode, EPISODE_KEYS)
    if layout is None:
        _check_keys("['behaviour']", episode["behaviour"], PARAM_KEYS)
        try:
            layout = ActionLayout.of(episode["behaviour"])
        except (IndexError, ValueError) as e:
            raise EpisodeFormatError(f"episode['behaviour'] does not give an action layout: {e}") from None
    actions = episode["actions"]
    if not isinstance(actions, np.ndarray) or actions.ndim != 2 or len(actions) == 0:
        raise EpisodeFormatError(
            f"episode['actions'] must be a float32 array of shape (T, {layout.action_dims}) with T >= 1, "
            f"got {getattr(actions, 'shape', type(actions).__name__)}"
        )
    t = len(actions)
    _check_array("['actions']", actions, np.float32, (t, layout.action_dims))
    for key in STEP_KEYS:
        _check_array(f"[{key!r}]", episode[key], np.float32, (t,))
    _check_array("['success']", episode["success"], np.bool_, (t,))
    for dist in DIST_KEYS:
        _check_keys(f"[{dist!r}]", episode[dist], PARAM_KEYS)
        for param, shape in layout.param_shapes().items():
            _check_array(f"[{dist!r}][{param!r}]", episode[dist][param], np.float32, (t, *shape))
    observations = episode["obs"]
    if obs is None:
        if not isinstance(observations, Mapping) or not observations:
            raise EpisodeFormatError("episode['obs'] must be a non-empty dict of arrays of shape (T+1, ...)")
        for key, value in observations.items():
            if not isinstance(value, np.ndarray) or value.ndim == 0 or len(value) != t + 1:
                raise EpisodeFormatError(
                    f"episode['obs'][{key!r}] must be an array of shape (T+1, ...) = ({t + 1}, ...), "
                    f"got {getattr(value, 'shape', type(value).__name__)}"
                )
    else:
        _check_keys("['obs']", observations, tuple(obs))
        for key, entry in obs.items():
            _check_array(f"['obs'][{key!r}]", observations[key], entry["dtype"], (t + 1, *entry["shape"]))
    return t


def _check_meta(meta: Mapping[str, Any], spec: Mapping[str, Any]) -> str:
    """The meta as JSON, after checking it agrees with the spec."""
    if not isinstance(meta, Mapping):
        raise EpisodeFormatError(f"episode meta must be a dict, got {type(meta).__name__}")
    for key in META_CHECKED_AGAINST_SPEC:
        if key in meta and key in spec and meta[key] != spec[key]:
            raise EpisodeFormatError(
                f"episode meta[{key!r}] = {meta[key]!r} but this store holds {key} {spec[key]!r}; "
                "append it to a store created for that data"
            )
    try:
        return json.dumps(dict(meta))
    except (TypeError, ValueError) as e:
        raise EpisodeFormatError(f"episode meta must be JSON-serialisable: {e}") from e


def flatten_episode(episode: Mapping[str, Any], meta_json: str) -> dict[str, np.ndarray]:
    """Npz arrays of an episode: nested dicts joined with "/", meta as a JSON string."""
    flat: dict[str, np.ndarray] = {"meta": np.asarray(meta_json)}
    for key, value in episode.items():
        if isinstance(value, Mapping):
            flat.update({f"{key}/{sub}": v for sub, v in value.items()})
        else:
            flat[key] = value
    return flat


def unflatten_episode(flat: Mapping[str, np.ndarray]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Inverse of ``flatten_episode``: (episode, meta)."""
    flat = dict(flat)
    meta = json.loads(str(flat.pop("meta")[()]))
    episode: dict[str, Any] = {}
    for key, value in flat.items():
        head, _, sub = key.partition("/")
        if sub:
            episode.setdefault(head, {})[sub] = value
        else:
            episode[key] = value
    return episode, meta


def _try_lock(fd: int) -> bool:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return False


def _lock_if_stale(path: Path, flags: int = os.O_RDONLY) -> int | None:
    """An fd locking ``path`` if it exists and no live process holds its lock, else None."""
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        return None
    try:
        if _try_lock(fd) and os.fstat(fd).st_ino == os.stat(path).st_ino:
            return fd
    except FileNotFoundError:  # removed while we locked it
        pass
    os.close(fd)
    return None


def _remove_if_stale(path: Path) -> bool:
    """Remove ``path`` unless a live process holds its lock; True if removed."""
    fd = _lock_if_stale(path)
    if fd is None:
        return False
    path.unlink()  # while locked, so nobody takes it over meanwhile
    os.close(fd)
    return True


def _is_held(path: Path) -> bool:
    """Whether a live process holds the lock on ``path`` (False if it no longer exists)."""
    fd = _lock_if_stale(path)
    if fd is None:
        return path.exists()
    os.close(fd)
    return False


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_atomic(path: Path, write: Any) -> None:
    """Write ``path`` via a locked temporary file, fsync and ``os.replace``."""
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    fd = os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        with os.fdopen(fd, "wb", closefd=False) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    finally:
        os.close(fd)
    _fsync_dir(path.parent)


class EpisodeStore:
    """A directory of completed episodes sharing one spec (see the module docstring)."""

    def __init__(self, directory: str | os.PathLike[str], spec: Mapping[str, Any] | None = None) -> None:
        self.directory = Path(directory)
        self.spec = self._open_spec(spec)
        self.layout = spec_layout(self.spec)
        self._claims: dict[int, int] = {}  # slot -> fd holding the lock on its marker
        self._clean_leftovers()
        partial = self.partial_episodes()
        if partial:
            warnings.warn(
                f"{self.directory}: {len(partial)} episode(s) started but never completed (a process died "
                f"mid-episode), slots {[p.slot for p in partial]}. Their steps are not recoverable: they were "
                "never written to disk. The next begin_episode()/append() re-collects these slots; "
                "store.discard_partial() removes the markers now.",
                PartialEpisodeWarning,
                stacklevel=2,
            )

    def _open_spec(self, spec: Mapping[str, Any] | None) -> dict[str, Any]:
        path = self.directory / SPEC_FILE
        given = None if spec is None else normalise_spec(spec)
        if self.directory.exists() and not self.directory.is_dir():
            raise StoreError(f"{self.directory} is a file; an episode store is a directory: choose another path")
        if not path.exists():
            if given is None:
                raise StoreError(f"{self.directory} holds no episode store (no {SPEC_FILE}): give a directory that "
                                 "robotime collect or a run wrote (from Python, EpisodeStore(path, spec) creates one)")
            self.directory.mkdir(parents=True, exist_ok=True)
            _write_atomic(path, lambda f: f.write(json.dumps(given, indent=2, sort_keys=True).encode()))
            return given
        try:
            stored = normalise_spec(json.loads(path.read_text()))
        except (ValueError, OSError) as e:
            raise StoreError(f"{path} is unreadable ({e}); restore it or use another directory") from e
        if given is not None and given != stored:
            fields = sorted(k for k in stored.keys() | given.keys() if stored.get(k) != given.get(k))
            details = "; ".join(f"{k}: stored {stored.get(k)!r}, given {given.get(k)!r}" for k in fields)
            raise StoreError(
                f"{path} was created with a different spec (mismatching fields: {details}). "
                "Collect this data into another directory (from Python, EpisodeStore(path) reads the store as "
                "it is)."
            )
        return stored

    def _path(self, slot: int) -> Path:
        return self.directory / f"episode_{slot:06d}.npz"

    def _marker(self, slot: int) -> Path:
        return self.directory / f"episode_{slot:06d}.partial"

    def _slots(self, pattern: re.Pattern[str]) -> list[int]:
        return sorted(int(m.group(1)) for name in os.listdir(self.directory) if (m := pattern.match(name)))

    def _clean_leftovers(self) -> None:
        """Remove temporary files and markers of completed episodes that no live process holds."""
        if not os.access(self.directory, os.W_OK):
            return  # a read-only store (e.g. a shared dataset) is read as it is
        complete = set(self.indices())
        for name in os.listdir(self.directory):
            path = self.directory / name
            slot_tmp = _SLOT_TMP_RE.match(name)
            if slot_tmp and _is_held(self._marker(int(slot_tmp.group(1)))):
                continue  # the slot's writer is alive and may be writing this file
            marker = _MARKER_RE.match(name)
            if name.endswith(".tmp") or (marker and int(marker.group(1)) in complete):
                _remove_if_stale(path)  # a marker left by a death between writing and unmarking

    def indices(self) -> list[int]:
        """Slots holding a completed episode, ascending (contiguous unless a slot is being re-collected)."""
        return self._slots(_EPISODE_RE)

    def __len__(self) -> int:
        return len(self.indices())

    def __repr__(self) -> str:
        return f"EpisodeStore({str(self.directory)!r}, {len(self)} episodes)"

    def partial_episodes(self) -> list[PartialEpisode]:
        """Episodes whose process died mid-collection (markers no live process holds)."""
        complete = set(self.indices())
        partial = []
        for slot in self._slots(_MARKER_RE):
            path = self._marker(slot)
            if slot in complete or slot in self._claims or _is_held(path):
                continue
            try:
                info = json.loads(path.read_text())
            except FileNotFoundError:
                continue
            except (ValueError, OSError):
                info = {}
            partial.append(
                PartialEpisode(slot, path, info.get("started"), info.get("pid"), info.get("host"), info.get("meta", {}))
            )
        return partial

    def discard_partial(self) -> list[PartialEpisode]:
        """Remove the markers of partial episodes; returns what was removed."""
        return [p for p in self.partial_episodes() if _remove_if_stale(p.path)]

    def begin_episode(self, meta: Mapping[str, Any] | None = None) -> int:
        """Claim the lowest free slot for an episode about to be collected; returns the slot."""
        marker = json.dumps(
            {
                "started": time.time(),
                "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "pid": os.getpid(),
                "host": socket.gethostname(),
                "meta": json.loads(_check_meta(meta or {}, self.spec)),
            }
        ).encode()
        complete = set(self.indices())
        slot = 0
        while True:
            if slot not in complete and slot not in self._claims:
                fd = self._try_claim(slot, marker)
                if fd is not None:
                    self._claims[slot] = fd
                    return slot
            slot += 1

    def _try_claim(self, slot: int, content: bytes) -> int | None:
        """Lock a new marker for ``slot``, or take over a marker no live process holds."""
        marker = self._marker(slot)
        tmp = self.directory / f".{marker.name}.{uuid.uuid4().hex}.tmp"
        fd = os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o644)
        fcntl.flock(fd, fcntl.LOCK_EX)
        os.write(fd, content)
        os.fsync(fd)
        try:
            os.link(tmp, marker)  # atomic: the marker appears already written and locked
        except FileExistsError:
            os.close(fd)
            fd = self._take_over(slot, content)
        except FileNotFoundError:  # another process cleaned up our temporary file: try the next slot
            os.close(fd)
            return None
        finally:
            tmp.unlink(missing_ok=True)
        if fd is not None and self._path(slot).exists():  # completed by another writer meanwhile
            self._marker(slot).unlink()
            os.close(fd)
            return None
        return fd

    def _take_over(self, slot: int, content: bytes) -> int | None:
        """Lock the marker of a partial episode (no live process holds it) and rewrite it."""
        fd = _lock_if_stale(self._marker(slot), os.O_RDWR)
        if fd is not None:
            os.ftruncate(fd, 0)
            os.pwrite(fd, content, 0)
            os.fsync(fd)
        return fd

    def release(self, slot: int) -> None:
        """Give up slot ``slot``, begun here, without an episode (its collection was lost): its
        marker goes, and the next claim collects the slot again."""
        if slot not in self._claims:
            raise ValueError(f"slot {slot} was not begun by this store")
        self._marker(slot).unlink(missing_ok=True)
        os.close(self._claims.pop(slot))

    def append(self, episode: Mapping[str, Any], meta: Mapping[str, Any], slot: int | None = None) -> int:
        """Validate and write a completed episode; returns its slot.

        Without ``slot``, the episode fills this store's one ``begin_episode`` slot, or
        a newly claimed one if none is open.
        """
        validate_episode(episode, self.spec["obs"], self.layout)
        meta_json = _check_meta(meta, self.spec)
        if slot is None:
            if len(self._claims) > 1:
                raise ValueError(
                    f"episodes in slots {sorted(self._claims)} are in progress; pass slot= (from begin_episode)"
                )
            slot = next(iter(self._claims)) if self._claims else self.begin_episode(meta)
        elif slot not in self._claims:
            raise ValueError(f"slot {slot} was not begun by this store; call begin_episode() and pass its result")
        arrays = flatten_episode(episode, meta_json)
        _write_atomic(self._path(slot), lambda f: np.savez_compressed(f, **arrays))
        self._marker(slot).unlink(missing_ok=True)
        os.close(self._claims.pop(slot))
        return slot

    def load(self, slot: int) -> tuple[dict[str, Any], dict[str, Any]]:
        """(episode, meta) of a completed slot, exactly as appended."""
        path = self._path(slot)
        fix = "Delete this file; the store will re-collect the episode into its slot."
        if not path.exists():
            raise StoreError(f"{path}: no completed episode in slot {slot}; completed slots: {self.indices()}")
        try:
            with np.load(path, allow_pickle=False) as z:
                flat = {key: z[key] for key in z.files}
            episode, meta = unflatten_episode(flat)
            validate_episode(episode, self.spec["obs"], self.layout)
        except (OSError, EOFError, ValueError, KeyError, TypeError, IndexError, zipfile.BadZipFile, zlib.error) as e:
            raise StoreError(f"{path} is corrupt or incomplete ({type(e).__name__}: {e}). {fix}") from e
        return episode, meta

    def episodes(self) -> Iterator[tuple[dict[str, Any], dict[str, Any]]]:
        """(episode, meta) of every completed slot, in slot order, loaded lazily."""
        return (self.load(slot) for slot in self.indices())

    def load_all(self) -> list[tuple[dict[str, Any], dict[str, Any]]]:
        return list(self.episodes())


def episode_success(episode: Mapping[str, Any]) -> bool:
    """Episode success as RGB-stacking defines it: sparse reward 1 at the final step."""
    return bool(episode["rewards"][-1] == 1.0)
