"""R-CRR learner updates per second: state-based at batch 64 and 256, vision at batch 64,
and, when d3rlpy is installed, d3rlpy 2.8.1's CRR on the same state input in the same run;
then, state-based at batch 256, k = 1, 4 and 10 updates fused into one compiled call
(``Learner.update_many``, a scan over k batches), with one critic and with an ensemble of 10.

Default networks (256 x 256 MLPs; two 64 x 64 cameras + proprio for vision), N = 20
prior samples per state. Synthetic inputs have ministack's shapes: state = proprio (8),
objects (36), object_sizes (9); vision = camera_left, camera_right (64 x 64 x 3 uint8)
and proprio. Each case: one warm-up (compile) update, then the median of ``--repeats``
timed runs of a fixed number of updates on a fixed synthetic batch. Prints a table and writes
benchmarks/results/learner_speed.json.

d3rlpy (optional): ``d3rlpy.algos.CRR`` on CPU with 256 x 256 MLP encoders for actor
and critic, batch 256 and 64, ``n_action_samples`` 20 and 4, on a fixed synthetic
dataset (the 8 + 36 + 9 = 53 state floats concatenated, 5 action dims in [-1, 1]);
each timed step is the public ``algo.update(TransitionMiniBatch)`` (numpy -> torch
conversion plus one gradient step, no training-loop overhead) on batches sampled
before timing. torch uses as many intra-op threads as JAX's CPU client, all the
cores this process may run on. torch's OpenMP threads spin at their barriers, so a
busy process elsewhere on the machine can slow d3rlpy many-fold (far more than JAX):
read its repeats and load averages before trusting a ratio. The JSON gets a ``d3rlpy`` section, or ``null`` with
``d3rlpy_reason`` when d3rlpy is missing. Install it with the ``bench`` extra, then
d3rlpy itself without its pins (it pins gymnasium 1.0.0, robotime 1.4.0):

    pip install -e '.[bench]' && pip install --no-deps d3rlpy==2.8.1

The machine may be shared: the load average and a matmul calibration (GFLOP/s of a
5120 x 256 x 256 float32 product) are recorded with the result so that runs can be
compared.

    python benchmarks/learner_speed.py [--repeats 7] [--out PATH]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from d3rlpy_baseline import import_d3rlpy  # beside this script
from robotime.agents import Learner, LearnerConfig
from robotime.agents.networks import NetworkConfig

CAMERA = (64, 64, 3)
SPEC = {  # ministack's observation (robotime/tasks/ministack/env.py), less previous_action
    "proprio": ((8,), np.float32),
    "objects": ((36,), np.float32),
    "object_sizes": ((9,), np.float32),
    "camera_left": (CAMERA, np.uint8),
    "camera_right": (CAMERA, np.uint8),
}
STATE_KEYS = ("proprio", "objects", "object_sizes")
VISION_KEYS = ("camera_left", "camera_right", "proprio")
CASES = (  # name, obs keys, batch, timed updates per repeat
    ("state_b64", STATE_KEYS, 64, 100),
    ("state_b256", STATE_KEYS, 256, 40),
    ("vision_b64", VISION_KEYS, 64, 4),
)
D3RLPY_CASES = (  # name, batch, n_action_samples, timed updates per repeat
    ("crr_b256_n20", 256, 20, 40),
    ("crr_b256_n4", 256, 4, 40),
    ("crr_b64_n20", 64, 20, 100),
    ("crr_b64_n4", 64, 4, 100),
)
D3RLPY_ACTION_DIMS = 5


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


FUSED = (1, 4, 10)  # gradient steps per compiled call
ENSEMBLES = (1, 10)  # critics


def measure_fused(keys: tuple[str, ...], batch_size: int, fused: int, ensemble: int, updates: int, repeats: int,
                  config: LearnerConfig) -> dict:
    """Updates per second of ``update_many`` over ``fused`` batches a call (``update`` for 1),
    with a critic ensemble of ``ensemble`` members."""
    config = dataclasses.replace(config, critic=dataclasses.replace(config.critic, ensemble=ensemble))
    learner = Learner("r-crr", SPEC, config, obs_keys=keys)
    state = learner.init(jax.random.PRNGKey(0))
    batch = synthetic_batch(keys, batch_size)
    calls = max(1, updates // fused)
    if fused == 1:
        step, inputs = learner.update, [(batch, rng) for rng in jax.random.split(jax.random.PRNGKey(1), calls)]
    else:
        stacked = jax.tree.map(lambda x: np.stack([x] * fused), batch)
        step = learner.update_many
        inputs = [(stacked, rngs) for rngs in jax.random.split(jax.random.PRNGKey(1), (calls, fused))]
    state, _ = step(state, *inputs[0])  # compile
    jax.block_until_ready(state)
    rates = []
    for _ in range(repeats):
        t = time.perf_counter()
        for args in inputs:
            state, metrics = step(state, *args)
        jax.block_until_ready((state, metrics))
        rates.append(calls * fused / (time.perf_counter() - t))
    return {"batch": batch_size, "fused": fused, "ensemble": ensemble, "updates_per_s": float(np.median(rates)),
            "repeats": [round(r, 2) for r in rates], "updates_per_repeat": calls * fused}


def cpu_threads() -> int:
    """Cores this process may run on: the size of JAX's (XLA's) CPU thread pool."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def d3rlpy_dataset(d3rlpy: ModuleType, episodes: int = 10, length: int = 400, seed: int = 0) -> Any:
    """A fixed synthetic continuous-action replay: 53 state floats, 5 actions in [-1, 1]."""
    rng = np.random.default_rng(seed)
    obs_dims = sum(SPEC[key][0][0] for key in STATE_KEYS)
    return d3rlpy.dataset.create_infinite_replay_buffer(
        episodes=[
            d3rlpy.dataset.Episode(
                observations=rng.standard_normal((length, obs_dims)).astype(np.float32),
                actions=rng.uniform(-1, 1, (length, D3RLPY_ACTION_DIMS)).astype(np.float32),
                rewards=(rng.random((length, 1)) < 0.1).astype(np.float32),
                terminated=False,
            )
            for _ in range(episodes)
        ]
    )


def measure_d3rlpy(
    d3rlpy: ModuleType, dataset: Any, batch_size: int, n_action_samples: int, updates: int, repeats: int
) -> dict:
    """Median updates/s of d3rlpy CRR's ``update(batch)`` on pre-sampled mini-batches."""
    encoder = d3rlpy.models.VectorEncoderFactory(hidden_units=[256, 256])
    algo = d3rlpy.algos.CRRConfig(
        batch_size=batch_size,
        n_action_samples=n_action_samples,
        actor_encoder_factory=encoder,
        critic_encoder_factory=encoder,
    ).create(device=False)
    algo.build_with_dataset(dataset)
    batches = [dataset.sample_transition_batch(batch_size) for _ in range(8)]
    t = time.perf_counter()
    for batch in batches[:2]:
        algo.update(batch)
    warmup_s = time.perf_counter() - t
    rates = []
    for _ in range(repeats):
        t = time.perf_counter()
        for i in range(updates):
            algo.update(batches[i % len(batches)])
        rates.append(updates / (time.perf_counter() - t))
    return {
        "batch": batch_size,
        "n_action_samples": n_action_samples,
        "updates_per_s": float(np.median(rates)),
        "updates_per_s_best": float(np.max(rates)),
        "repeats": [round(r, 2) for r in rates],
        "updates_per_repeat": updates,
        "warmup_s": round(warmup_s, 2),
    }


def run_d3rlpy(d3rlpy: ModuleType, repeats: int) -> dict:
    """Every d3rlpy CRR case, with torch limited to JAX's thread count."""
    import torch

    threads = cpu_threads()
    torch.set_num_threads(threads)
    d3rlpy.seed(0)
    np.random.seed(0)  # d3rlpy samples transitions with numpy's global generator
    dataset = d3rlpy_dataset(d3rlpy)
    section: dict[str, Any] = {
        "algo": "d3rlpy.algos.CRR",
        "d3rlpy": d3rlpy.__version__,
        "torch": torch.__version__,
        "device": "cpu",
        "torch_num_threads": torch.get_num_threads(),
        "torch_num_threads_note": f"set to {threads}, the cores JAX's CPU client uses (all this process may run on)",
        "encoders": "VectorEncoderFactory(hidden_units=[256, 256]) for actor and critic",
        "obs_floats": int(dataset.dataset_info.observation_signature.shape[0][0]),
        "action_dims": D3RLPY_ACTION_DIMS,
        "differences": "d3rlpy CRR: one scalar Q critic, one next action for the target, "
        "n_action_samples for the advantage, hard target update every 100 steps; "
        "timed step includes its numpy -> torch batch conversion",
        "cases": {},
        "load_average_before": os.getloadavg(),
    }
    for name, batch, n_samples, updates in D3RLPY_CASES:
        section["cases"][name] = case = measure_d3rlpy(d3rlpy, dataset, batch, n_samples, updates, repeats)
        print(
            f"d3rlpy {name:13s} batch {batch:4d}: {case['updates_per_s']:8.1f} updates/s median "
            f"(best {case['updates_per_s_best']:.1f}; warm-up {case['warmup_s']} s)",
            flush=True,
        )
    section["load_average_after"] = os.getloadavg()
    return section


def print_comparison(cases: dict, d3: dict) -> dict[str, float]:
    """Side-by-side table of state cases; returns robotime/d3rlpy ratios at N = 20 (of medians,
    and of best repeats, which a shared machine's load disturbs less)."""
    header = ("robotime R-CRR", "d3rlpy CRR N=20", "d3rlpy CRR N=4", "ratio (N=20)")
    print(f"\n{'state input':14s} " + " ".join(f"{h:>16s}" for h in header))
    ratios = {}
    for batch in (256, 64):
        ours, n20 = cases[f"state_b{batch}"], d3["cases"][f"crr_b{batch}_n20"]
        n4 = d3["cases"][f"crr_b{batch}_n4"]["updates_per_s"]
        ratios[f"b{batch}_n20"] = ours["updates_per_s"] / n20["updates_per_s"]
        ratios[f"b{batch}_n20_best"] = ours["updates_per_s_best"] / n20["updates_per_s_best"]
        print(f"batch {batch:4d}     {ours['updates_per_s']:16.1f} {n20['updates_per_s']:16.1f} {n4:16.1f} "
              f"{ratios[f'b{batch}_n20']:15.2f}x")
    print(f"robotime / d3rlpy at batch 256, N = 20: {ratios['b256_n20']:.2f}x (updates/s, medians; "
          f"{ratios['b256_n20_best']:.2f}x of best repeats)")
    return ratios


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "learner_speed.json")
    args = parser.parse_args()

    config = LearnerConfig(network=NetworkConfig(critic_v_min=0.0, critic_v_max=100.0))
    result = {
        "method": "r-crr",
        "num_action_samples": config.num_samples,
        "num_next_action_samples": config.critic.td_next_samples,
        "network": {
            "hidden_sizes": config.network.hidden,
            "critic_head_sizes": config.network.critic_head,
            "camera_channels": config.network.camera_channels,
            "num_atoms": config.network.critic_atoms,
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
    result["fused"] = {}
    for ensemble in ENSEMBLES:
        for fused in FUSED:
            name = f"state_b256_k{fused}_e{ensemble}"
            updates = 40 if ensemble == 1 else 20
            result["fused"][name] = case = measure_fused(STATE_KEYS, 256, fused, ensemble, updates, args.repeats,
                                                         config)
            print(f"{name:20s}: {case['updates_per_s']:8.1f} updates/s median", flush=True)
    result["machine"]["load_average_after"] = os.getloadavg()
    d3rlpy, reason = import_d3rlpy()
    if d3rlpy is None:
        result["d3rlpy"], result["d3rlpy_reason"] = None, reason
        print(f"d3rlpy comparison skipped: {reason}")
    else:
        result["d3rlpy"] = section = run_d3rlpy(d3rlpy, args.repeats)
        section["ratio_robotime_over_d3rlpy"] = print_comparison(result["cases"], section)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
