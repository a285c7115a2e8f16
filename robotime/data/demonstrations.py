"""Demonstrations: episodes of actions without the distribution of the policy that took them
(a Minari dataset robotime did not write, for example one made with ``minari.DataCollector``),
read as robotime episodes.

A run takes them as its teacher data D (``RunConfig.demonstrations``; robotime/run/loop.py):
its first ``n_offline`` episodes, as if a teacher had acted them. A dataset is named by

- the path of a Minari dataset's directory (the one that holds ``data/``), or
- a Minari dataset id, found under ``$MINARI_DATASETS_PATH`` (Minari's own default:
  ``~/.minari/datasets``); nothing is downloaded.

An episode becomes a robotime one (``episode_of``) so:

- observations: a ``Box`` space becomes the key ``state`` (as the environment contract wraps a
  ``Box``), a flat ``Dict`` its own keys; every key the run's environment observes must be there
  with its shape, and is cast to the environment's dtype;
- actions: each continuous dimension from the environment's bounds [low, high] to the policy's
  [-1, 1], ``2 (a - low) / (high - low) - 1``, clipped to [-1, 1] (the environment clips what lies
  outside its bounds); a gripper's class (the layout's last entry) as it is;
- sparse reward, shaped reward and success: from each step's info where the dataset recorded
  them, else from its reward, by the environment contract's rules (``step_signals``);
- discounts: 0 at a termination, else 1;
- the behaviour and teacher distributions: unknown, NaN in every parameter (``unknown_params``),
  until a teacher relabels them (robotime/run/collect.py, ``import_demonstrations``).

Two teacher names go with demonstrations (``RunConfig.teacher``): ``none`` (``NO_TEACHER``): no
teacher can be queried, so only the methods that read neither distribution can learn from them;
``bc:DATASET`` (``bc_dataset``): the teacher is BC trained on every episode of DATASET, in the
run's own sub-directory (robotime/run/loop.py).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import gymnasium as gym
import numpy as np

from robotime.data.episodes import StoreError, step_signals
from robotime.distributions import ActionLayout
from robotime.spaces import STATE_KEY

if TYPE_CHECKING:
    import minari

NO_TEACHER = "none"
BC_PREFIX = "bc:"


def bc_dataset(teacher: str) -> str | None:
    """The demonstrations of teacher name ``bc:DATASET`` (DATASET), or None for another name."""
    return teacher[len(BC_PREFIX):] if teacher.startswith(BC_PREFIX) else None


def open_demonstrations(source: str) -> minari.MinariDataset:
    """The Minari dataset ``source`` names (module docstring), refused where robotime wrote it
    (its episodes hold the teacher's distributions: they are teacher data, not demonstrations)."""
    import minari  # only a run on demonstrations pays for importing it (the teacher names above need none)

    path = Path(source)
    try:
        if (path / "data").is_dir():
            dataset = minari.MinariDataset(path / "data")
        else:
            dataset = minari.load_dataset(source)
    except (FileNotFoundError, ValueError, gym.error.Error, OSError) as err:
        root = os.environ.get("MINARI_DATASETS_PATH", "~/.minari/datasets")
        raise StoreError(f"no demonstrations at {source!r} ({err}): give the directory of a Minari dataset (the one "
                         f"holding data/) or the id of one under MINARI_DATASETS_PATH ({root})") from None
    if "robotime_spec" in dataset.storage.metadata:
        raise StoreError(f"the Minari dataset {source!r} was written by robotime and holds the teacher's distribution "
                         "at every step: it is teacher data, not demonstrations; read it back with 'robotime "
                         "import-minari ID --dataset-cache CACHE'")
    return dataset


def unknown_params(layout: ActionLayout, steps: int) -> dict[str, np.ndarray]:
    """The parameters of an unknown distribution at ``steps`` steps: NaN everywhere (a
    demonstration's behaviour, or the teacher's in a run without one)."""
    return {name: np.full((steps, *shape), np.nan, np.float32) for name, shape in layout.param_shapes().items()}


def _observations(data: Any, obs_spec: Mapping[str, Mapping[str, Any]], steps: int) -> dict[str, np.ndarray]:
    """The episode's observations under the run's keys, checked and cast (module docstring)."""
    given = dict(data) if isinstance(data, Mapping) else {STATE_KEY: data}
    missing = sorted(set(obs_spec) - set(given))
    if missing:
        raise StoreError(f"the demonstrations' observations hold the keys {sorted(given)}; the environment observes "
                         f"{sorted(obs_spec)} (missing {missing}): record the demonstrations in this environment")
    out = {}
    for key, entry in obs_spec.items():
        value = np.asarray(given[key])
        if value.shape != (steps + 1, *entry["shape"]):
            raise StoreError(f"the demonstrations' observation {key!r} has shape {value.shape[1:]} per step; the "
                             f"environment's is {tuple(entry['shape'])}: record the demonstrations in this environment")
        out[key] = value.astype(entry["dtype"])
    return out


def _unit_actions(actions: np.ndarray, layout: ActionLayout, bounds: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Actions in the environment's units -> the policy's (module docstring)."""
    if actions.ndim != 2 or actions.shape[1] != layout.action_dims:
        raise StoreError(f"the demonstrations' actions have shape {actions.shape[1:]} per step; the environment's "
                         f"have ({layout.action_dims},): record the demonstrations in this environment")
    low, high = (np.asarray(b, np.float64) for b in bounds)
    unit = np.array(actions, np.float64)
    arm = unit[:, :layout.arm_dims]
    unit[:, :layout.arm_dims] = np.clip(2.0 * (arm - low) / (high - low) - 1.0, -1.0, 1.0)
    return unit.astype(np.float32)


def _step_infos(infos: Mapping[str, Any], steps: int) -> list[dict[str, Any]]:
    """Each step's info, from the infos of an episode of ``steps`` steps: a key with T+1 entries
    (Minari's collector records the reset's info first) gives entries 1 to T, one with T entries
    gives them all; other keys (nested infos) are left out."""
    columns = {}
    for key, value in infos.items():
        if not isinstance(value, Mapping) and np.ndim(value) >= 1 and len(value) in (steps, steps + 1):
            columns[key] = np.asarray(value)[len(value) - steps:]
    return [{key: column[t] for key, column in columns.items()} for t in range(steps)]


def episode_of(data: Any, obs_spec: Mapping[str, Mapping[str, Any]], layout: ActionLayout,
               bounds: tuple[np.ndarray, np.ndarray]) -> dict[str, Any]:
    """A robotime episode of a Minari ``EpisodeData`` of demonstrations (module docstring);
    ``obs_spec``, ``layout`` and ``bounds``: the run's environment's observations, action layout
    and continuous action bounds."""
    actions = np.asarray(data.actions)
    steps = len(actions)
    signals = [step_signals(float(r), info) for r, info in zip(np.asarray(data.rewards), _step_infos(data.infos, steps))]
    sparse, shaped, success = (np.asarray(column) for column in zip(*signals))
    return {"obs": _observations(data.observations, obs_spec, steps),
            "actions": _unit_actions(actions, layout, bounds),
            "rewards": sparse.astype(np.float32), "shaped_rewards": shaped.astype(np.float32),
            "discounts": np.where(np.asarray(data.terminations, bool), 0.0, 1.0).astype(np.float32),
            "success": success.astype(bool),
            "behaviour": unknown_params(layout, steps), "teacher": unknown_params(layout, steps)}
