"""Replay sampling speed: n-step batches from a half-offline, half-online mix, on one core.

Observations are ministack's state (proprio 8 + objects 36 + object_sizes 9 = 53 floats).
Counts an n-step sequence as n transitions, as d3rlpy's MixedReplayBuffer benchmark
does (about 115k transitions/s there); the target here is 20x that, 2.3M/s.

When d3rlpy 2.8.1 is installed, the same run also times its MixedReplayBuffer (a FIFO
online buffer mixed 0.5 with an offline one, each as many steps as robotime's replays,
with ``MultiStepTransitionPicker(n_steps=5)``): ``sample_transition_batch(256)``, each
multi-step transition counted as n transitions, and a single ReplayBuffer likewise;
the JSON gets a ``d3rlpy`` section with the ratios robotime/d3rlpy (``null`` with
``d3rlpy_reason`` when d3rlpy is missing). Install it with the ``bench`` extra, then
d3rlpy itself without its pins (it pins gymnasium 1.0.0, robotime 1.4.0):

    pip install -e '.[bench]' && pip install --no-deps d3rlpy==2.8.1

    python benchmarks/replay_speed.py [--repeats 7] [--batches 500] [--d3rlpy-batches 50]

Prints the result and writes benchmarks/results/replay_speed.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path
from types import ModuleType
from typing import Any, Callable

import numpy as np

from d3rlpy_baseline import import_d3rlpy  # beside this script
from robotime.data.replay import MixedSampler, Replay
from robotime.distributions import ACTION_DIMS, ARM_DIMS, GRIPPER_CLASSES

TARGET = 2.3e6
RESULT = Path(__file__).parent / "results" / "replay_speed.json"
OBS_DIMS = {"proprio": 8, "objects": 36, "object_sizes": 9}  # ministack's state student keys


def state_episode(rng: np.random.Generator, length: int) -> dict[str, Any]:
    """A random episode with state observations (8 + 36 + 9 = 53 floats)."""

    def params() -> dict[str, np.ndarray]:
        return {
            "mean": rng.uniform(-1, 1, (length, ARM_DIMS)).astype(np.float32),
            "std": np.full((length, ARM_DIMS), 0.2, np.float32),
            "gripper_logits": rng.normal(size=(length, GRIPPER_CLASSES)).astype(np.float32),
        }

    return {
        "obs": {key: rng.normal(size=(length + 1, dims)).astype(np.float32) for key, dims in OBS_DIMS.items()},
        "actions": rng.uniform(-1, 1, (length, ACTION_DIMS)).astype(np.float32),
        "rewards": (rng.random(length) < 0.1).astype(np.float32),
        "shaped_rewards": rng.random(length).astype(np.float32),
        "discounts": np.ones(length, np.float32),
        "success": np.zeros(length, np.bool_),
        "behaviour": params(),
        "teacher": params(),
    }


def rate(sample: Callable[[], Any], batches: int, repeats: int, transitions_per_batch: int) -> list[float]:
    """Transitions per second of each repeat."""
    sample()
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(batches):
            sample()
        rates.append(batches * transitions_per_batch / (time.perf_counter() - start))
    return rates



def d3rlpy_episode(d3rlpy: ModuleType, episode: dict[str, Any]) -> Any:
    """The same episode as a d3rlpy Episode: observations concatenated, one per action."""
    length = len(episode["actions"])
    obs = np.concatenate([episode["obs"][key][:length] for key in OBS_DIMS], axis=1)
    return d3rlpy.dataset.Episode(
        observations=obs, actions=episode["actions"], rewards=episode["rewards"][:, None], terminated=False
    )


def d3rlpy_cases(
    d3rlpy: ModuleType, offline: list[dict[str, Any]], online: list[dict[str, Any]], steps: int, n_step: int,
    discount: float, batch_size: int,
) -> dict[str, Callable[[], Any]]:
    """d3rlpy's MixedReplayBuffer (online primary, offline secondary, mixed half-half) and one buffer."""
    picker = d3rlpy.dataset.MultiStepTransitionPicker(n_steps=n_step, gamma=discount)
    offline_buffer = d3rlpy.dataset.create_infinite_replay_buffer(
        episodes=[d3rlpy_episode(d3rlpy, e) for e in offline], transition_picker=picker
    )
    online_buffer = d3rlpy.dataset.create_fifo_replay_buffer(
        limit=steps, episodes=[d3rlpy_episode(d3rlpy, e) for e in online], transition_picker=picker
    )
    mixed = d3rlpy.dataset.MixedReplayBuffer(
        primary_replay_buffer=online_buffer, secondary_replay_buffer=offline_buffer, secondary_mix_ratio=0.5
    )
    return {
        "mixed_half_half": lambda: mixed.sample_transition_batch(batch_size),
        "single_replay": lambda: online_buffer.sample_transition_batch(batch_size),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--batches", type=int, default=500)
    parser.add_argument("--episodes", type=int, default=250, help="400-step episodes in each replay")
    parser.add_argument("--d3rlpy-batches", type=int, default=50, help="timed batches per repeat for d3rlpy")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    rng = np.random.default_rng(0)
    batch_size, n_step, length, discount = 256, 5, 400, 0.99
    offline_episodes = [state_episode(rng, length) for _ in range(args.episodes)]
    online_episodes = [state_episode(rng, length) for _ in range(args.episodes)]
    offline = Replay.from_episodes(offline_episodes, offline=True)
    online = Replay(args.episodes * (length + 1))
    for episode in online_episodes:
        online.add_episode(episode)
    sampler = MixedSampler(offline, online, 0.5)
    per_batch = batch_size * n_step
    cases = {
        "mixed_half_half": lambda: sampler.sample(rng, batch_size, n_step, discount),
        "single_replay": lambda: online.sample(rng, batch_size, n_step, discount),
    }
    results = {}
    for name, sample in cases.items():
        rates = rate(sample, args.batches, args.repeats, per_batch)
        results[name] = {"median_transitions_per_s": statistics.median(rates), "repeats": rates}
        print(f"{name:>16}: {statistics.median(rates) / 1e6:.2f} M transitions/s (median of {args.repeats})")
    median = results["mixed_half_half"]["median_transitions_per_s"]
    d3rlpy, reason = import_d3rlpy()
    d3rlpy_report: dict[str, Any] | None = None
    if d3rlpy is None:
        print(f"d3rlpy comparison skipped: {reason}")
    else:
        np.random.seed(0)  # d3rlpy samples with numpy's global generator
        d3_cases = d3rlpy_cases(
            d3rlpy, offline_episodes, online_episodes, args.episodes * length, n_step, discount, batch_size
        )
        d3_results, ratios = {}, {}
        for name, sample in d3_cases.items():
            rates = rate(sample, args.d3rlpy_batches, args.repeats, per_batch)
            d3_results[name] = {"median_transitions_per_s": statistics.median(rates), "repeats": rates}
            ratios[name] = results[name]["median_transitions_per_s"] / statistics.median(rates)
            print(f"{'d3rlpy ' + name:>23}: {statistics.median(rates) / 1e6:.3f} M transitions/s "
                  f"(median of {args.repeats}); robotime/d3rlpy {ratios[name]:.1f}x")
        d3rlpy_report = {
            "d3rlpy": d3rlpy.__version__,
            "buffers": "MixedReplayBuffer(primary=FIFO online, secondary=infinite offline, secondary_mix_ratio=0.5); "
            "single_replay: the FIFO online buffer alone",
            "transition_picker": f"MultiStepTransitionPicker(n_steps={n_step}, gamma={discount})",
            "sample": f"sample_transition_batch({batch_size}), each multi-step transition counted as {n_step}",
            "batches_per_repeat": args.d3rlpy_batches,
            "results": d3_results,
            "ratio_robotime_over_d3rlpy": ratios,
        }
    report = {
        "batch_size": batch_size,
        "n_step": n_step,
        "obs_floats": sum(OBS_DIMS.values()),
        "steps_per_replay": offline.num_steps,
        "batches_per_repeat": args.batches,
        "target_transitions_per_s": TARGET,
        "meets_target": median >= TARGET,
        "results": results,
        "machine": {"python": platform.python_version(), "numpy": np.__version__, "processor": platform.processor(), "cores_used": 1},
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "d3rlpy": d3rlpy_report,
    }
    if d3rlpy_report is None:
        report["d3rlpy_reason"] = reason
    RESULT.parent.mkdir(parents=True, exist_ok=True)
    RESULT.write_text(json.dumps(report, indent=2) + "\n")
    print(f"target {TARGET / 1e6:.1f} M/s: {'met' if report['meets_target'] else 'NOT met'}; wrote {RESULT}")


if __name__ == "__main__":
    main()
