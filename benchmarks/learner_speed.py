"""R-CRR learner updates per second: state-based at batch 64 and 256, vision at batch 64.

Default networks (256 x 256 MLPs; two 64 x 64 cameras + proprio for vision), N = 20
prior samples per state. Each case: one warm-up (compile) update, then the median of
``--repeats`` timed runs of ``--updates`` updates on a fixed synthetic batch. Prints a
table and writes benchmarks/results/learner_speed.json.

The machine may be shared: the load average and a matmul calibration (GFLOP/s of a
5120 x 256 x 256 float32 product) are recorded with the result so that runs can be
compared.

    python benchmarks/learner_speed.py [--repeats 7] [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from robotime.agents import Learner, LearnerConfig

CAMERA = (64, 64, 3)
SPEC = {
    "proprio": ((11,), np.float32),
    "objects": ((21,), np.float32),
    "camera_left": (CAMERA, np.uint8),
    "camera_right": (CAMERA, np.uint8),
}
STATE_KEYS = ("proprio", "objects")
VISION_KEYS = ("camera_left", "camera_right", "proprio")
CASES = (  # name, obs keys, batch, timed updates per repeat
    ("state_b64", STATE_KEYS, 64, 100),
    ("state_b256", STATE_KEYS, 256, 40),
    ("vision_b64", VISION_KEYS, 64, 4),
)


def synthetic_batch(keys: tuple[str, ...], batch: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)

    def obs() -> dict:
        out = {}
        for key in keys:
            shape, dtype = SPEC[key]
            if dtype is np.uint8:
                out[key] = rng.integers(0, 256, (batch,) + shape, dtype=np.uint8)
            else:
                out[key] = rng.standard_normal((batch,) + shape).astype(np.float32)
        return out

    def dist() -> dict:
        return {
            "mean": rng.uniform(-0.5, 0.5, (batch, 4)).astype(np.float32),
            "std": np.full((batch, 4), 0.3, np.float32),
            "gripper_logits": rng.standard_normal((batch, 2)).astype(np.float32),
        }

    actions = np.concatenate([rng.uniform(-1, 1, (batch, 4)), rng.integers(0, 2, (batch, 1))], axis=1)
    return jax.device_put(
        {
            "obs": obs(),
            "actions": actions.astype(np.float32),
            "returns": rng.random(batch).astype(np.float32),
            "bootstrap_discount": np.full(batch, 0.99**5, np.float32),
            "next_obs": obs(),
            "behaviour": dist(),
            "teacher": dist(),
            "from_offline": rng.random(batch) < 0.5,
        }
    )


def matmul_gflops() -> float:
    x, w = jnp.ones((5120, 256)), jnp.ones((256, 256))
    f = jax.jit(lambda x, w: x @ w)
    f(x, w).block_until_ready()
    t = time.perf_counter()
    for _ in range(50):
        y = f(x, w)
    y.block_until_ready()
    return 2 * 5120 * 256 * 256 * 50 / (time.perf_counter() - t) / 1e9


def measure(keys: tuple[str, ...], batch_size: int, updates: int, repeats: int, config: LearnerConfig) -> dict:
    learner = Learner("r-crr", SPEC, config, obs_keys=keys)
    state = learner.init(jax.random.PRNGKey(0))
    batch = synthetic_batch(keys, batch_size)
    rngs = list(jax.random.split(jax.random.PRNGKey(1), updates))
    t = time.perf_counter()
    state, _ = learner.update(state, batch, rngs[0])
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - t
    rates = []
    for _ in range(repeats):
        t = time.perf_counter()
        for rng in rngs:
            state, metrics = learner.update(state, batch, rng)
        jax.block_until_ready((state, metrics))
        rates.append(updates / (time.perf_counter() - t))
    return {
        "batch": batch_size,
        "obs_keys": list(keys),
        "updates_per_s": float(np.median(rates)),
        "updates_per_s_best": float(np.max(rates)),
        "repeats": [round(r, 2) for r in rates],
        "updates_per_repeat": updates,
        "compile_s": round(compile_s, 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "learner_speed.json")
    args = parser.parse_args()

    config = LearnerConfig()
    result = {
        "method": "r-crr",
        "num_action_samples": config.num_action_samples,
        "num_next_action_samples": config.critic.num_next_action_samples,
        "network": {
            "hidden_sizes": config.network.hidden_sizes,
            "critic_head_sizes": config.network.critic_head_sizes,
            "camera_channels": config.network.camera_channels,
            "num_atoms": config.network.num_atoms,
        },
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
            "jax": jax.__version__,
            "backend": jax.default_backend(),
            "device": str(jax.devices()[0]),
            "load_average_before": os.getloadavg(),
            "matmul_gflops": round(matmul_gflops(), 1),
        },
        "cases": {},
    }
    for name, keys, batch, updates in CASES:
        result["cases"][name] = case = measure(keys, batch, updates, args.repeats, config)
        print(
            f"{name:12s} batch {batch:4d}: {case['updates_per_s']:8.1f} updates/s median "
            f"(best {case['updates_per_s_best']:.1f}; compile {case['compile_s']} s)",
            flush=True,
        )
    result["machine"]["load_average_after"] = os.getloadavg()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
