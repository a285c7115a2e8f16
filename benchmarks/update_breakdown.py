"""Where an R-CRR update's time goes: the update's parts timed one by one.

The same learner, networks and synthetic ministack batch as ``learner_speed.py``
(state input, batch 256, N = 20 prior samples, M = 4 next actions). Each part is its
own jit-compiled function, timed as the median of 5 repeats of 40 calls, so that the
parts can be compared with the whole update. The parts overlap a little with the
update's own fusion, so they need not sum to it exactly. Each part's floating-point
operations are XLA's own count of its compiled program (``cost_analysis``), and the whole
update's rate is set beside a matmul calibration on the same cores
(``learner_speed.matmul_gflops``). Pinned to one core by default
(``--cores``) so that the figures do not depend on how XLA splits work across threads.
Prints a table and writes benchmarks/results/update_breakdown.json.

    python benchmarks/update_breakdown.py [--batch 256] [--cores 1]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any, Callable

if __name__ == "__main__":  # affinity before JAX starts its thread pool
    _cores = argparse.ArgumentParser(add_help=False)
    _cores.add_argument("--cores", type=int, default=1)
    os.sched_setaffinity(0, set(range(_cores.parse_known_args()[0].cores)))

import jax
import jax.numpy as jnp
import numpy as np
import optax

from learner_speed import SPEC, STATE_KEYS, matmul_gflops, synthetic_batch  # beside this script
from robotime.agents import Learner, LearnerConfig
from robotime.agents import critic as critic_lib
from robotime.agents.networks import Critic, NetworkConfig, expected_q, sample_actions


def gflop(fn: Callable, *args: Any) -> float:
    """XLA's count of the floating-point operations of ``fn``'s compiled program, in GFLOP."""
    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    return float((cost[0] if isinstance(cost, list) else cost)["flops"]) / 1e9


def median_ms(fn: Callable, *args: Any, calls: int = 40, repeats: int = 5) -> float:
    fn = jax.jit(fn)
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(calls):
            out = fn(*args)
        jax.block_until_ready(out)
        times.append((time.perf_counter() - t) / calls * 1e3)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--cores", type=int, default=1, help="CPU cores to pin this process to")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "update_breakdown.json")
    args = parser.parse_args()
    config = LearnerConfig(network=NetworkConfig(critic_v_min=0.0, critic_v_max=100.0))
    learner = Learner("r-crr", SPEC, config, obs_keys=STATE_KEYS)
    batch = synthetic_batch(STATE_KEYS, args.batch)
    state = learner.init(jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(1)
    actor, critic = learner.actor, learner.critic
    features = critic.apply(state.critic_params, batch["obs"], method=Critic.encode)
    prior = sample_actions(batch["teacher"], key, config.num_samples)
    next_actions = sample_actions(batch["teacher"], key, config.critic.td_next_samples)
    next_probs = critic_lib.mixture_probs(critic.apply(state.target_critic_params, batch["next_obs"], next_actions))
    def adam_step(grads: Any, opt_state: Any, params: Any) -> Any:
        updates, _ = learner._critic_opt.update(grads, opt_state, params)
        return optax.apply_updates(params, updates)

    parts = {
        "whole update": (learner._update, state, batch, key),
        "actor torso + head, forward and gradient": (
            jax.grad(lambda p, o: jnp.sum(actor.apply(p, o)["mean"])), state.actor_params, batch["obs"]),
        "actor at the next states, forward": (actor.apply, state.actor_params, batch["next_obs"]),
        "critic torso, forward and gradient": (
            jax.grad(lambda p, o: jnp.sum(critic.apply(p, o, method=Critic.encode))), state.critic_params,
            batch["obs"]),
        "target critic at the next states (M actions)": (
            lambda p, o, a: critic_lib.mixture_probs(critic.apply(p, o, a)), state.target_critic_params,
            batch["next_obs"], next_actions),
        "critic head on the N prior samples, expected Q": (
            lambda p, f, a: expected_q(critic.apply(p, f, a, method=Critic.head), learner.atoms),
            state.critic_params, features, prior),
        "categorical projection and TD loss": (
            lambda logits, probs: jnp.mean(critic_lib.categorical_td_loss(
                learner.atoms, logits, batch["returns"], batch["bootstrap_discount"], probs)),
            jnp.zeros_like(next_probs), next_probs),
        "drawing N prior samples": (lambda d, k: sample_actions(d, k, config.num_samples),
                                    batch["teacher"], key),
        "Adam step on the critic": (adam_step, state.critic_params, state.critic_opt_state, state.critic_params),
    }
    results = {name: median_ms(fn, *fn_args) for name, (fn, *fn_args) in parts.items()}
    gflops = {name: gflop(fn, *fn_args) for name, (fn, *fn_args) in parts.items()}
    for name, ms in results.items():
        print(f"{name:48s} {ms:7.3f} ms {gflops[name]:7.3f} GFLOP")
    achieved = gflops["whole update"] / (results["whole update"] / 1e3)
    calibration = matmul_gflops()
    print(f"whole update: {achieved:.1f} GFLOP/s; a 5120 x 256 x 256 matmul here: {calibration:.1f} GFLOP/s")
    record = {"batch": args.batch, "cores": args.cores, "num_action_samples": config.num_samples,
              "num_next_action_samples": config.critic.td_next_samples, "ms": results, "gflop": gflops,
              "whole_update_gflops_per_s": achieved, "matmul_gflops": calibration,
              "load_average": os.getloadavg(), "jax": jax.__version__}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
