"""RGB-stacking environment speed: seconds per control step state-only and with the two
front cameras at 128 x 128, seconds per reset, and the state-only step against its bare
physics (the same 100 ``mujoco.mj_step`` calls per control step on a copy of the env's
compiled model and data). Medians over repeats; prints and saves JSON.

    python benchmarks/rgb_env_speed.py [--repeats 5] [--steps 100] [--resets 5] [--triplet 1]
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import statistics
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from robotime.tasks.rgb_stacking.env import RGBStackingEnv  # noqa: E402



def seconds_per_step(env: RGBStackingEnv, steps: int, rng: np.random.Generator) -> float:
    actions = rng.uniform([-1, -1, -1, -1, 0], 1, (steps, 5)).astype(np.float32)
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    return (time.perf_counter() - start) / steps


def bare_physics_per_step(model: mujoco.MjModel, data: mujoco.MjData, steps: int) -> float:
    """100 mj_step calls per control step (0.05 s / 0.0005 s) on the given model and data."""
    substeps = round(0.05 / model.opt.timestep)
    start = time.perf_counter()
    for _ in range(steps):
        for _ in range(substeps):
            mujoco.mj_step(model, data)
    return (time.perf_counter() - start) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--resets", type=int, default=5)
    parser.add_argument("--triplet", default="1")
    parser.add_argument("--out", default="benchmarks/results/rgb_env_speed/speed.json")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    results: dict = {"triplet": args.triplet, "steps_per_repeat": args.steps, "repeats": args.repeats,
                     "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
                     "mujoco_gl": os.environ.get("MUJOCO_GL")}
    for label, kwargs in {"state": dict(obs_mode="state"),
                          "vision 128x128 (2 front cameras)": dict(obs_mode="vision", image_size=128)}.items():
        env = RGBStackingEnv(triplet=args.triplet, **kwargs)
        env.reset(seed=0)
        steps = args.steps if kwargs["obs_mode"] == "state" else max(args.steps // 4, 10)
        times, bare = [], []
        for i in range(args.repeats):
            env.reset(seed=i)
            # Bare physics from the same start: copies of the env's compiled model and data.
            model, data = copy.copy(env.scene.physics.model.ptr), copy.copy(env.scene.physics.data.ptr)
            times.append(seconds_per_step(env, steps, rng))
            if kwargs["obs_mode"] == "state":
                bare.append(bare_physics_per_step(model, data, steps))
        resets = []
        for i in range(args.resets):
            start = time.perf_counter()
            env.reset(seed=100 + i)
            resets.append(time.perf_counter() - start)
        entry = {"seconds_per_step": statistics.median(times), "all_repeats": times,
                 "seconds_per_reset": statistics.median(resets), "all_resets": resets}
        if bare:
            entry["bare_physics_seconds_per_step"] = statistics.median(bare)
            entry["step_over_bare_physics"] = statistics.median(t / b for t, b in zip(times, bare))
        results[label] = entry
        env.close()
        extra = (f"   bare physics {entry['bare_physics_seconds_per_step']:.4f} s "
                 f"(x{entry['step_over_bare_physics']:.2f})" if "bare_physics_seconds_per_step" in entry else "")
        print(f"{label:34s} {entry['seconds_per_step']:.4f} s/step   reset {entry['seconds_per_reset']:.2f} s{extra}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
