"""ministack environment speed: steps per second state-only and with two cameras,
and the cost of a reset. Median of repeats on one core; prints and saves JSON.

    python benchmarks/env_speed.py [--repeats 5] [--steps 1000]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from robotime.tasks.ministack.env import MiniStackEnv  # noqa: E402


def steps_per_second(env: MiniStackEnv, steps: int, rng: np.random.Generator) -> float:
    env.reset(seed=0)
    actions = rng.uniform([-1, -1, -1, -1, 0], 1, (steps, 5)).astype(np.float32)
    start = time.perf_counter()
    for i, a in enumerate(actions):
        _, _, _, truncated, _ = env.step(a)
        if truncated:
            env.reset(seed=i)
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--out", default="benchmarks/results/env_speed.json")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    configs = {"state": dict(obs_mode="state"),
               "vision 64x64 (2 cameras)": dict(obs_mode="vision", image_size=64),
               "vision 128x128 (2 cameras)": dict(obs_mode="vision", image_size=128)}
    results = {}
    for label, kwargs in configs.items():
        env = MiniStackEnv(triplet="1", **kwargs)
        steps = args.steps if kwargs["obs_mode"] == "state" else args.steps // 5
        env.reset(seed=0)
        env.step(np.zeros(5, np.float32))  # warm-up (renderer creation)
        rates = [steps_per_second(env, steps, rng) for _ in range(args.repeats)]
        resets = []
        for i in range(20):
            t = time.perf_counter()
            env.reset(seed=i)
            resets.append(time.perf_counter() - t)
        results[label] = {"steps_per_second": statistics.median(rates), "all_repeats": rates,
                          "reset_seconds": statistics.median(resets)}
        print(f"{label:28s} {statistics.median(rates):8.0f} steps/s   reset {1e3 * statistics.median(resets):.2f} ms")
    state = results["state"]["steps_per_second"]
    for label in configs:
        results[label]["cost_vs_state"] = state / results[label]["steps_per_second"]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=2))
    print(f"cameras cost {results['vision 64x64 (2 cameras)']['cost_vs_state']:.1f}x (64 px) and "
          f"{results['vision 128x128 (2 cameras)']['cost_vs_state']:.1f}x (128 px) the state-only step; wrote {args.out}")


if __name__ == "__main__":
    main()
