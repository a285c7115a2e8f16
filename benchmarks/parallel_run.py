"""One budgeted run serial and with actors (``RunConfig.actors``), in the same process, and the
two parts of its work, each measured alone:

- ``sim_s``: the student's simulation and policy inference, from a ``SimulatorActor`` running
  ``--sim-episodes`` episodes with the parallel run's final policy, scaled to the run's student
  episodes;
- ``learner_s``: sampling and gradient steps on the parallel run's data, ``--learner-updates``
  of them timed and scaled to the run's gradient steps.

A run's wall time is its training (the ``trained`` event of its ``metrics.jsonl``; the final
evaluation is left out, the same for both). The goal (issue 22): the parallel run at most 1.15x
max(sim_s, learner_s) and at most 0.7x the serial run, with the same gradient steps.
Results: ``<out>/summary.json`` (``summary-ups<rate>.json`` at another ``--updates-per-step``:
``serial_wall_s``, ``parallel_wall_s``, ``sim_s``, ``learner_s``, both runs' final successes)
and the run directories.

    python benchmarks/parallel_run.py --budget 1000 --actors 1
    python benchmarks/parallel_run.py --budget 1000 --actors 1 --updates-per-step 0.2
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import jax

os.environ.setdefault("MUJOCO_GL", "egl")

from robotime.config import RunConfig  # noqa: E402
from robotime.run.loop import train  # noqa: E402
from robotime.run.parallel import PublishedPolicy, SimulatorActor  # noqa: E402
from robotime.run.trained import load_trained  # noqa: E402
from run_timing import learner_seconds, trained_seconds  # noqa: E402  (benchmarks/run_timing.py)


def simulation_seconds(run: Path, config: RunConfig, episodes: int) -> float:
    """Seconds per student episode of simulation and inference, acting with ``run``'s final policy."""
    trained, learner, state = load_trained(run)
    policy = PublishedPolicy(int(state.step), jax.device_get(state.actor_params), trained.normalizer)
    actor = SimulatorActor(config, os.getcwd())
    actor.episode(policy, seed=0, key=0)  # compiles
    start = time.perf_counter()
    for i in range(episodes):
        actor.episode(policy, seed=1 + i, key=1 + i)
    return (time.perf_counter() - start) / episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=int, default=1000)
    parser.add_argument("--actors", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--updates-per-step", type=float, default=1.0, help="the budget study's 1; the paper's 0.2")
    parser.add_argument("--sim-episodes", type=int, default=100)
    parser.add_argument("--learner-updates", type=int, default=5000)
    parser.add_argument("--dataset-cache", default="benchmarks/results/generalist_budget/datasets")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/parallel_run"))
    args = parser.parse_args()
    # The budget study's R-CRR (benchmarks/results/generalist_budget); no evaluations during the run.
    base = RunConfig(task="ministack", triplet="1", teacher="generalist", method="r-crr", budget=args.budget,
                     offline_fraction=0.5, batch_size=256, updates_per_step=args.updates_per_step, eval_episodes=100,
                     eval_every=args.budget, seed=args.seed, dataset_cache=args.dataset_cache)
    rate = "" if args.updates_per_step == 1.0 else f"-ups{args.updates_per_step:g}"
    runs = {"serial": (args.out / f"serial{rate}-s{args.seed}", base),
            "parallel": (args.out / f"actors{args.actors}{rate}-s{args.seed}",
                         dataclasses.replace(base, actors=args.actors))}
    results = {name: train(config, out) for name, (out, config) in runs.items()}
    out, config = runs["parallel"]
    sim_s = simulation_seconds(out, config, args.sim_episodes) * config.n_online
    learner_s = learner_seconds(out, config, args.learner_updates) * results["parallel"]["gradient_steps"]
    summary = {
        "budget": args.budget, "actors": args.actors, "seed": args.seed, "cpus": os.cpu_count(),
        "updates_per_step": args.updates_per_step,
        "serial_wall_s": trained_seconds(runs["serial"][0]), "parallel_wall_s": trained_seconds(out),
        "sim_s": sim_s, "learner_s": learner_s,
        "gradient_steps": {k: r["gradient_steps"] for k, r in results.items()},
        "final_success": {k: r["final_success"] for k, r in results.items()},
        "final_switch_success": {k: r.get("final_switch_success") for k, r in results.items()},
        "sim_episodes_timed": args.sim_episodes, "learner_updates_timed": args.learner_updates,
    }
    summary["parallel_over_bound"] = summary["parallel_wall_s"] / max(sim_s, learner_s)
    summary["parallel_over_serial"] = summary["parallel_wall_s"] / summary["serial_wall_s"]
    (args.out / f"summary{rate}.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
