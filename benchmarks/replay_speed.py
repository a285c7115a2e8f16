"""Replay sampling speed: n-step batches from a half-offline, half-online mix, on one core.

Counts an n-step sequence as n transitions, as d3rlpy's MixedReplayBuffer benchmark
does (about 115k transitions/s there); the target here is 20x that, 2.3M/s.

    python benchmarks/replay_speed.py [--repeats 7] [--batches 500]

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
from typing import Any, Callable

import numpy as np

from robotime.data.replay import MixedSampler, Replay
from robotime.distributions import ACTION_DIMS, ARM_DIMS, GRIPPER_CLASSES

TARGET = 2.3e6
RESULT = Path(__file__).parent / "results" / "replay_speed.json"


def state_episode(rng: np.random.Generator, length: int) -> dict[str, Any]:
    """A random episode with state observations (11 + 21 = 32 floats)."""

    def params() -> dict[str, np.ndarray]:
        return {
            "mean": rng.uniform(-1, 1, (length, ARM_DIMS)).astype(np.float32),
            "std": np.full((length, ARM_DIMS), 0.2, np.float32),
            "gripper_logits": rng.normal(size=(length, GRIPPER_CLASSES)).astype(np.float32),
        }

    return {
        "obs": {
            "proprio": rng.normal(size=(length + 1, 11)).astype(np.float32),
            "objects": rng.normal(size=(length + 1, 21)).astype(np.float32),
        },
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--batches", type=int, default=500)
    parser.add_argument("--episodes", type=int, default=250, help="400-step episodes in each replay")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    rng = np.random.default_rng(0)
    batch_size, n_step, length = 256, 5, 400
    offline = Replay.from_episodes([state_episode(rng, length) for _ in range(args.episodes)], offline=True)
    online = Replay(args.episodes * (length + 1))
    for _ in range(args.episodes):
        online.add_episode(state_episode(rng, length))
    sampler = MixedSampler(offline, online, 0.5)
    per_batch = batch_size * n_step
    cases = {
        "mixed_half_half": lambda: sampler.sample(rng, batch_size, n_step, 0.99),
        "single_replay": lambda: online.sample(rng, batch_size, n_step, 0.99),
    }
    results = {}
    for name, sample in cases.items():
        rates = rate(sample, args.batches, args.repeats, per_batch)
        results[name] = {"median_transitions_per_s": statistics.median(rates), "repeats": rates}
        print(f"{name:>16}: {statistics.median(rates) / 1e6:.2f} M transitions/s (median of {args.repeats})")
    median = results["mixed_half_half"]["median_transitions_per_s"]
    report = {
        "batch_size": batch_size,
        "n_step": n_step,
        "obs_floats": 32,
        "steps_per_replay": offline.num_steps,
        "batches_per_repeat": args.batches,
        "target_transitions_per_s": TARGET,
        "meets_target": median >= TARGET,
        "results": results,
        "machine": {"python": platform.python_version(), "numpy": np.__version__, "processor": platform.processor(), "cores_used": 1},
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    RESULT.parent.mkdir(parents=True, exist_ok=True)
    RESULT.write_text(json.dumps(report, indent=2) + "\n")
    print(f"target {TARGET / 1e6:.1f} M/s: {'met' if report['meets_target'] else 'NOT met'}; wrote {RESULT}")


if __name__ == "__main__":
    main()
