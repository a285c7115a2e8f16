"""Where a trained student's mode policy loses to its sampled one: arm and gripper apart.

Loads a finished run directory (its config, normaliser and last checkpoint) and
evaluates the student four ways on the run's evaluation seeds: mode arm and mode
gripper (the run's own evaluation), sampled gripper only, sampled arm only, and both
sampled. Prints the success rates and writes them to ``<run>/mode_vs_sampled.json``.
A run that already has that file for the same number of episodes, written after its
last checkpoint, is read, not evaluated again (the evaluation is seeded). With several
runs (the seeds of one method) it also prints the mean of each rate over them and writes
all of it to ``--out``.

    python research/diagnostics/mode_vs_sampled.py runs/demo/bc [--episodes 100]
    python research/diagnostics/mode_vs_sampled.py RUN_S0 RUN_S1 RUN_S2 --out summary.json
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import jax
import numpy as np

from robotime.agents.learner import CHECKPOINT_FILE
from robotime.agents.networks import sample_actions
from robotime.distributions import ARM_DIMS, mode
from robotime.run.evaluate import evaluate
from robotime.run.student import student_view
from robotime.run.trained import load_trained
from robotime.spaces import batch_obs

VARIANTS = {  # name: (sample the arm, sample the gripper)
    "mode": (False, False),
    "sampled gripper": (False, True),
    "sampled arm": (True, False),
    "sampled": (True, True),
}


def _print(name: str, success: float, any_step: float) -> None:
    print(f"  {name:16s} success {100 * success:5.1f} %, red on blue at some step {100 * any_step:5.1f} %", flush=True)


def evaluate_run(run_dir: Path, episodes: int) -> dict:
    """{variant: evaluation result} for one run, from its saved file when it has one; prints each rate."""
    print(run_dir, flush=True)
    saved = run_dir / "mode_vs_sampled.json"
    if saved.is_file() and saved.stat().st_mtime >= (run_dir / CHECKPOINT_FILE).stat().st_mtime:
        results = json.loads(saved.read_text())
        if results["episodes"] == episodes:
            for name in VARIANTS:
                _print(name, results[name]["success"], results[name]["any_step_success"])
            print(f"read {saved}")
            return {name: results[name] for name in VARIANTS}
    run, learner, state = load_trained(run_dir)
    config = run.config
    apply = jax.jit(learner.actor.apply)
    results = {}
    for name, (arm_sampled, grip_sampled) in VARIANTS.items():
        keys = iter(jax.random.split(jax.random.PRNGKey(config.seed), 200 * episodes))

        def policy(obs: dict, arm_sampled: bool = arm_sampled, grip_sampled: bool = grip_sampled) -> np.ndarray:
            dist = apply(state.actor_params, student_view(batch_obs(obs), run.keys, run.normalizer,
                                                         config.student_previous_action))
            sampled = np.asarray(sample_actions(dist, next(keys), 1)[0, 0])
            modal = np.asarray(mode(dist)[0])
            arm = sampled[:ARM_DIMS] if arm_sampled else modal[:ARM_DIMS]
            grip = sampled[ARM_DIMS:] if grip_sampled else modal[ARM_DIMS:]
            return np.concatenate([arm, grip])

        result = evaluate(run.eval_env, policy, episodes, seed=config.seed, description=name, show_progress=False)
        results[name] = result.as_dict()
        _print(name, result.success, result.any_step_success)
    saved.write_text(json.dumps({"episodes": episodes, **results}, indent=2))
    print(f"wrote {saved}")
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--out", type=Path, help="summary JSON (the mean over the runs, and each run's rates)")
    args = parser.parse_args()
    per_run = {}
    for run_dir in args.runs:
        per_run[str(run_dir)] = evaluate_run(run_dir, args.episodes)
    mean = {name: {key: float(np.mean([r[name][key] for r in per_run.values()]))
                   for key in ("success", "any_step_success")} for name in VARIANTS}
    if len(args.runs) > 1:
        print(f"mean over {len(args.runs)} runs")
        for name, r in mean.items():
            _print(name, r["success"], r["any_step_success"])
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"episodes": args.episodes, "mean": mean, "runs": per_run}, indent=2))
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
