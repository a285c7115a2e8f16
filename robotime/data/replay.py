"""In-memory replay for the learner: preallocated step arrays, vectorised n-step sampling.

Layout. ``Replay`` is a ring of ``capacity`` rows. An episode of T steps takes T+1
consecutive rows (modulo the capacity): row t holds observation t and, for t < T, the
action, rewards, discount and action-distribution parameters of step t; row T holds
only the final observation, for bootstrapping. Adding an episode that does not fit
evicts the oldest whole episodes (FIFO). A second ring lists the rows of the stored
steps, so sampling is uniform over steps and costs O(batch) whatever the fill.

n-step targets. For a sampled step t of an episode of length T, with m = min(n, T - t),

    returns            = sum_{k<m} γ^k (prod_{j<k} d_{t+j}) r_{t+k}
    bootstrap_discount = γ^m prod_{j<m} d_{t+j}
    next_obs           = observation t+m
    next_teacher       = the teacher's distribution at observation t+m, where one is stored
                         (``next_teacher_valid``; not at an episode's final observation)

Episodes end by truncation, so windows stop at the episode end and bootstrap from the
final observation; a true terminal (d = 0) zeroes every later reward and the bootstrap.
"""

from __future__ import annotations

import math
import os
from collections import deque
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from robotime.data.episodes import DIST_KEYS, STEP_KEYS, obs_spec, validate_episode
from robotime.distributions import ActionLayout

Batch = dict[str, Any]
Layout = dict[str, tuple[tuple[int, ...], np.dtype]]  # flat key ("obs/proprio") -> (per-step shape, dtype)


def _layout(episode_obs_spec: Mapping[str, Mapping[str, Any]], action: ActionLayout) -> Layout:
    layout: Layout = {f"obs/{k}": (tuple(e["shape"]), np.dtype(e["dtype"])) for k, e in episode_obs_spec.items()}
    layout["actions"] = ((action.action_dims,), np.dtype(np.float32))
    for key in STEP_KEYS:
        layout[key] = ((), np.dtype(np.float32))
    for dist in DIST_KEYS:
        for param, shape in action.param_shapes().items():
            layout[f"{dist}/{param}"] = (shape, np.dtype(np.float32))
    return layout


def _empty_batch(layout: Layout, batch_size: int) -> Batch:
    """Uninitialised batch arrays: obs/next_obs/behaviour/teacher/next_teacher nested, the rest flat."""
    batch: Batch = {"obs": {}, "next_obs": {}, "behaviour": {}, "teacher": {}, "next_teacher": {}}
    for key, (shape, dtype) in layout.items():
        head, _, sub = key.partition("/")
        if head == "obs":
            batch["obs"][sub] = np.empty((batch_size, *shape), dtype)
            batch["next_obs"][sub] = np.empty((batch_size, *shape), dtype)
        elif sub:
            batch[head][sub] = np.empty((batch_size, *shape), dtype)
            if head == "teacher":
                batch["next_teacher"][sub] = np.empty((batch_size, *shape), dtype)
    batch["actions"] = np.empty((batch_size, layout["actions"][0][0]), np.float32)
    batch["returns"] = np.empty((batch_size,), np.float32)
    batch["bootstrap_discount"] = np.empty((batch_size,), np.float32)
    batch["next_teacher_valid"] = np.empty((batch_size,), np.bool_)
    batch["from_offline"] = np.empty((batch_size,), np.bool_)
    return batch


def _check_sample_args(rng: Any, batch_size: int, n_step: int, discount: float, reward_key: str) -> None:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy Generator (np.random.default_rng(seed)), got {type(rng).__name__}")
    if batch_size < 1 or n_step < 1:
        raise ValueError(f"batch_size and n_step must be >= 1, got {batch_size} and {n_step}")
    if not 0.0 <= discount <= 1.0:
        raise ValueError(f"discount must be in [0, 1], got {discount}")
    if reward_key not in ("rewards", "shaped_rewards"):
        raise ValueError(f"reward_key must be 'rewards' or 'shaped_rewards', got {reward_key!r}")


def _physical_memory() -> int:
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


class Replay:
    """FIFO replay of whole episodes in preallocated numpy arrays (see the module docstring).

    ``capacity`` counts rows: an episode of T steps takes T+1. ``offline`` marks the
    rows this replay contributes to batches (``from_offline``). Arrays are allocated
    at the first ``add_episode``, with that episode's observation keys, shapes and dtypes.
    """

    def __init__(self, capacity: int, *, offline: bool = False) -> None:
        if capacity < 2:
            raise ValueError(f"Replay capacity must be >= 2 rows (an episode of T steps takes T+1), got {capacity}")
        self.capacity = int(capacity)
        self.offline = offline
        self._obs_spec: dict[str, dict[str, Any]] | None = None
        self._action: ActionLayout | None = None
        self._arrays: dict[str, np.ndarray] = {}
        self._remaining = np.zeros(self.capacity, np.int64)  # T - t at row t; 0 at final rows
        self._step_rows = np.zeros(self.capacity, np.int64)  # ring of the rows of stored steps
        self._lengths: deque[int] = deque()  # T of each stored episode, oldest first
        self._head = 0  # next row to write
        self._rows = 0
        self._step_head = 0
        self._steps = 0

    @classmethod
    def from_episodes(
        cls, episodes: Sequence[Mapping[str, Any]], *, offline: bool, capacity: int | None = None
    ) -> "Replay":
        """A replay holding ``episodes``; its capacity defaults to exactly what they need."""
        replay = cls(capacity or sum(len(ep["actions"]) + 1 for ep in episodes), offline=offline)
        for episode in episodes:
            replay.add_episode(episode)
        return replay

    @property
    def num_episodes(self) -> int:
        return len(self._lengths)

    @property
    def num_steps(self) -> int:
        return self._steps

    def __len__(self) -> int:
        return self._steps

    @property
    def layout(self) -> Layout | None:
        """Per-step shape and dtype of each stored array (flat keys), or None while empty."""
        return None if self._obs_spec is None else _layout(self._obs_spec, self._action)

    def _allocate(self, episode: Mapping[str, Any]) -> None:
        spec = obs_spec({k: v[0] for k, v in episode["obs"].items()})
        action = ActionLayout.of(episode["behaviour"])
        layout = _layout(spec, action)
        row_bytes = sum(math.prod(shape) * dtype.itemsize for shape, dtype in layout.values())
        total = row_bytes * self.capacity
        if total > 0.9 * _physical_memory():
            raise MemoryError(
                f"Replay of {self.capacity} rows needs {total / 2**30:.1f} GiB for observations "
                f"{ {k: e['shape'] for k, e in spec.items()} }; this machine has "
                f"{_physical_memory() / 2**30:.1f} GiB. Lower the capacity."
            )
        self._arrays = {key: np.zeros((self.capacity, *shape), dtype) for key, (shape, dtype) in layout.items()}
        self._obs_spec, self._action = spec, action

    def add_episode(self, episode: Mapping[str, Any]) -> None:
        """Copy an episode in (team format), evicting the oldest episodes if needed."""
        if self._obs_spec is None:
            validate_episode(episode)
            self._allocate(episode)
        t = validate_episode(episode, self._obs_spec, self._action)
        if t + 1 > self.capacity:
            raise ValueError(f"an episode of {t} steps needs {t + 1} rows; this Replay holds {self.capacity}")
        while self._rows + t + 1 > self.capacity:
            old = self._lengths.popleft()
            self._rows -= old + 1
            self._steps -= old
        rows = (self._head + np.arange(t + 1)) % self.capacity
        for key, value in episode["obs"].items():
            self._arrays[f"obs/{key}"][rows] = value
        steps = rows[:t]
        self._arrays["actions"][steps] = episode["actions"]
        for key in STEP_KEYS:
            self._arrays[key][steps] = episode[key]
        for dist in DIST_KEYS:
            for param, value in episode[dist].items():
                self._arrays[f"{dist}/{param}"][steps] = value
        self._remaining[rows] = np.arange(t, -1, -1)
        self._step_rows[(self._step_head + np.arange(t)) % self.capacity] = steps
        self._head = int(rows[-1] + 1) % self.capacity
        self._rows += t + 1
        self._step_head = (self._step_head + t) % self.capacity
        self._steps += t
        self._lengths.append(t)

    def sample(
        self, rng: np.random.Generator, batch_size: int, n_step: int, discount: float, reward_key: str = "rewards"
    ) -> Batch:
        """A batch of ``batch_size`` uniformly drawn steps with n-step targets (module docstring)."""
        _check_sample_args(rng, batch_size, n_step, discount, reward_key)
        if self._steps == 0:
            raise ValueError("cannot sample from an empty Replay; add_episode() first")
        batch = _empty_batch(self.layout, batch_size)
        self.sample_into(batch, slice(0, batch_size), rng, n_step, discount, reward_key)
        return batch

    def sample_into(
        self, batch: Batch, rows: slice, rng: np.random.Generator, n_step: int, discount: float, reward_key: str
    ) -> None:
        """Fill ``batch[...][rows]`` with sampled steps (no argument checks; used by samplers)."""
        size = rows.stop - rows.start
        u = rng.integers(0, self._steps, size=size)
        start = self._step_rows[(self._step_head - self._steps + u) % self.capacity]
        m = np.minimum(self._remaining[start], n_step)
        offsets = np.arange(n_step)
        window = start[:, None] + offsets
        valid = offsets < m[:, None]
        rewards = np.take(self._arrays[reward_key], window, mode="wrap")
        discounts = np.where(valid, np.take(self._arrays["discounts"], window, mode="wrap"), np.float32(1.0))
        survival = np.cumprod(discounts, axis=1)  # prod_{j<=k} d_{t+j}; 1 past the window end
        powers = np.float32(discount) ** np.arange(n_step + 1, dtype=np.float32)
        weights = powers[:n_step] * np.concatenate([np.ones((size, 1), np.float32), survival[:, :-1]], axis=1)
        batch["returns"][rows] = np.sum(np.where(valid, weights * rewards, np.float32(0.0)), axis=1)
        batch["bootstrap_discount"][rows] = powers[m] * survival[:, -1]
        batch["from_offline"][rows] = self.offline
        after = start + m
        for key, array in self._arrays.items():
            head, _, sub = key.partition("/")
            if head == "obs":
                np.take(array, start, axis=0, out=batch["obs"][sub][rows], mode="wrap")
                np.take(array, after, axis=0, out=batch["next_obs"][sub][rows], mode="wrap")
            elif head in DIST_KEYS:
                np.take(array, start, axis=0, out=batch[head][sub][rows], mode="wrap")
                if head == "teacher":
                    np.take(array, after, axis=0, out=batch["next_teacher"][sub][rows], mode="wrap")
        batch["next_teacher_valid"][rows] = np.take(self._remaining, after, mode="wrap") > 0
        np.take(self._arrays["actions"], start, axis=0, out=batch["actions"][rows], mode="wrap")


class MixedSampler:
    """Batches mixing an offline replay D and an online replay B.

    The first ``round(f·B)`` rows (rounded half up) come from D and the rest from B,
    where f is ``offline_fraction``: a number, or a schedule ``f(step)`` of the
    gradient-step count. When one replay is empty, every row comes from the other.
    Each source fills its slice of one preallocated batch: nothing is concatenated.
    """

    def __init__(
        self, offline: Replay, online: Replay, offline_fraction: float | Callable[[int], float]
    ) -> None:
        if not offline.offline or online.offline:
            raise ValueError(
                "MixedSampler(offline, online, ...) needs Replay(..., offline=True) first and "
                f"Replay(..., offline=False) second; got offline={offline.offline} and offline={online.offline}"
            )
        if not callable(offline_fraction):
            self._check_fraction(offline_fraction)
        self.offline = offline
        self.online = online
        self.offline_fraction = offline_fraction

    @staticmethod
    def _check_fraction(fraction: float) -> float:
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"offline_fraction must be in [0, 1], got {fraction}")
        return float(fraction)

    def fraction(self, step: int | None = None) -> float:
        """The offline fraction in force at gradient step ``step``."""
        if not callable(self.offline_fraction):
            return float(self.offline_fraction)
        if step is None:
            raise ValueError("offline_fraction is a schedule of the gradient step; pass step=<gradient step>")
        return self._check_fraction(self.offline_fraction(step))

    def split(self, batch_size: int, step: int | None = None) -> int:
        """How many of ``batch_size`` rows come from the offline replay."""
        if self.offline.num_steps == 0 and self.online.num_steps == 0:
            raise ValueError("cannot sample: both the offline and the online Replay are empty")
        if self.online.num_steps == 0:
            return batch_size
        if self.offline.num_steps == 0:
            return 0
        return math.floor(self.fraction(step) * batch_size + 0.5)

    def sample(
        self,
        rng: np.random.Generator,
        batch_size: int,
        n_step: int,
        discount: float,
        reward_key: str = "rewards",
        step: int | None = None,
    ) -> Batch:
        """A mixed batch: rows ``[:k]`` from the offline replay, ``[k:]`` from the online one."""
        _check_sample_args(rng, batch_size, n_step, discount, reward_key)
        k = self.split(batch_size, step)
        layouts = [r.layout for r in (self.offline, self.online) if r.num_steps > 0]
        if len(layouts) == 2 and layouts[0] != layouts[1]:
            raise ValueError(
                "offline and online Replays store different observations: "
                f"{ {k: v for k, v in layouts[0].items() if k.startswith('obs/')} } vs "
                f"{ {k: v for k, v in layouts[1].items() if k.startswith('obs/')} }"
            )
        batch = _empty_batch(layouts[0], batch_size)
        if k > 0:
            self.offline.sample_into(batch, slice(0, k), rng, n_step, discount, reward_key)
        if k < batch_size:
            self.online.sample_into(batch, slice(k, batch_size), rng, n_step, discount, reward_key)
        return batch
