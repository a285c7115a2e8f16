"""Does any XLA:CPU compiler option speed up the R-CRR update? An interleaved A/B in one process.

The same learner and synthetic ministack batch as ``learner_speed.py`` (state input,
N = 20 prior samples). The update is compiled once per option set
(``jax.jit(..., compiler_options=...)``), and the compiled variants then run in turn,
``--block`` updates each, for ``--rounds`` rounds. Interleaving in one process means
that every variant sees the same machine state: this machine's speed drifts by 2-3x over
minutes, far more than any option changes, so runs in separate processes, one after the
other, cannot tell the options apart. Reports each variant's median updates/s and its
ratio to the default compilation, and checks that every variant computes the same
update (parameters after one step within 1e-4 of the default's). Prints a table and
writes benchmarks/results/xla_options.json.

    python benchmarks/xla_options.py [--batch 256] [--rounds 10] [--block 20]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from learner_speed import SPEC, STATE_KEYS, matmul_gflops, synthetic_batch  # beside this script
from robotime.agents import Learner, LearnerConfig
from robotime.agents.networks import NetworkConfig

VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "vector width 512": {"xla_cpu_prefer_vector_width": 512},
    "XNNPACK dot fusion": {"xla_cpu_experimental_xnn_fusion_type": "LIBRARY_FUSION_TYPE_DOT"},
    "XNNPACK graph fusion": {"xla_cpu_experimental_xnn_graph_fusion_mode": "XNN_GRAPH_FUSION_MODE_GREEDY"},
    "oneDNN": {"xla_cpu_use_onednn": True},
    "fast math": {"xla_cpu_enable_fast_math": True},
    "concurrency scheduler": {"xla_cpu_enable_concurrency_optimized_scheduler": True},
    "single-threaded Eigen": {"xla_cpu_multi_thread_eigen": False},
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--block", type=int, default=20, help="updates per variant per round")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "xla_options.json")
    args = parser.parse_args()

    learner = Learner("r-crr", SPEC, LearnerConfig(network=NetworkConfig(critic_v_min=0.0, critic_v_max=100.0)), obs_keys=STATE_KEYS)
    state0 = learner.init(jax.random.PRNGKey(0))
    batch = synthetic_batch(STATE_KEYS, args.batch)
    rng = jax.random.PRNGKey(1)
    compiled, deviation = {}, {}
    reference = None
    for name, options in VARIANTS.items():
        compiled[name] = jax.jit(learner._update, compiler_options=options).lower(state0, batch, rng).compile()
        after_one = jax.block_until_ready(compiled[name](state0, batch, rng)[0])
        if reference is None:
            reference = after_one
        deviation[name] = max(float(np.max(np.abs(a - b))) for a, b in
                              zip(jax.tree.leaves(after_one), jax.tree.leaves(reference)))
    load_before, gflops = os.getloadavg(), matmul_gflops()
    rates: dict[str, list[float]] = {name: [] for name in VARIANTS}
    for _ in range(args.rounds):
        for name, update in compiled.items():
            state = state0
            t = time.perf_counter()
            for _ in range(args.block):
                state, _ = update(state, batch, rng)
            jax.block_until_ready(state)
            rates[name].append(args.block / (time.perf_counter() - t))
    base = float(np.median(rates["default"]))
    result = {
        "batch": args.batch, "rounds": args.rounds, "block": args.block, "jax": jax.__version__,
        "cpu_count": os.cpu_count(), "matmul_gflops": round(gflops, 1),
        "load_average_before": load_before, "load_average_after": os.getloadavg(),
        "variants": {
            name: {
                "compiler_options": VARIANTS[name],
                "updates_per_s": round(float(np.median(r)), 1),
                "ratio_to_default": round(float(np.median(r)) / base, 3),
                "rounds": [round(x, 1) for x in r],
                "max_param_deviation_after_one_update": deviation[name],
            }
            for name, r in rates.items()
        },
    }
    print(f"R-CRR update, state input, batch {args.batch}; medians of {args.rounds} interleaved rounds "
          f"of {args.block} updates (matmul {gflops:.0f} GFLOP/s)")
    print(f"{'compilation':24s} {'updates/s':>10s} {'vs default':>11s} {'max |dparam|':>13s}")
    for name, row in result["variants"].items():
        print(f"{name:24s} {row['updates_per_s']:10.1f} {row['ratio_to_default']:10.2f}x "
              f"{row['max_param_deviation_after_one_update']:13.1e}")
    bad = [name for name, d in deviation.items() if d > 1e-4]
    if bad:
        print(f"warning: {bad} compute a different update (parameters differ by more than 1e-4)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
