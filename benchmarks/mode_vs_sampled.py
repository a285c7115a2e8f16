"""Where a trained student's mode policy loses to its sampled one: arm and gripper apart.

Loads a finished run directory (its config, normaliser and last checkpoint) and
evaluates the student four ways on the run's evaluation seeds: mode arm and mode
gripper (the run's own evaluation), sampled gripper only, sampled arm only, and both
sampled. Prints the success rates and writes them to ``<run>/mode_vs_sampled.json``.

    python benchmarks/mode_vs_sampled.py runs/demo/bc [--episodes 100]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import jax
import numpy as np

from robotime.agents.networks import sample_actions
from robotime.distributions import ARM_DIMS, mode
from robotime.run.evaluate import evaluate
from robotime.run.loop import load_trained
from robotime.teachers.base import batch_obs

VARIANTS = {  # name: (sample the arm, sample the gripper)
    "mode": (False, False),
    "sampled gripper": (False, True),
    "sampled arm": (True, False),
    "sampled": (True, True),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path)
    parser.add_argument("--episodes", type=int, default=100)
    args = parser.parse_args()
    run, learner, state = load_trained(args.run)
    config = run.config
    apply = jax.jit(learner.actor.apply)
    results = {}
    for name, (arm_sampled, grip_sampled) in VARIANTS.items():
        keys = iter(jax.random.split(jax.random.PRNGKey(config.seed), 200 * args.episodes))

        def policy(obs: dict, arm_sampled: bool = arm_sampled, grip_sampled: bool = grip_sampled) -> np.ndarray:
            dist = apply(state.actor_params, run._student_obs(batch_obs(obs)))
            sampled = np.asarray(sample_actions(dist, next(keys), 1)[0, 0])
            modal = np.asarray(mode(dist)[0])
            arm = sampled[:ARM_DIMS] if arm_sampled else modal[:ARM_DIMS]
            grip = sampled[ARM_DIMS:] if grip_sampled else modal[ARM_DIMS:]
            return np.concatenate([arm, grip])

        result = evaluate(run.eval_env, policy, args.episodes, seed=config.seed, description=name,
                          show_progress=False)
        results[name] = result.as_dict()
        print(f"{name:16s} success {100 * result.success:5.1f} % (95 % CI {100 * result.ci95[0]:.1f}-"
              f"{100 * result.ci95[1]:.1f}), red on blue at some step {100 * result.any_step_success:.1f} %",
              flush=True)
    (args.run / "mode_vs_sampled.json").write_text(json.dumps({"episodes": args.episodes, **results}, indent=2))
    print(f"wrote {args.run / 'mode_vs_sampled.json'}")


if __name__ == "__main__":
    main()
