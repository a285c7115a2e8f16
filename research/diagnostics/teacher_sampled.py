"""A ministack teacher acting with its mode and with sampled actions, on the runs' evaluation seeds.

The students' mode policies fall well short of their sampled actions
(``research/diagnostics/mode_vs_sampled.py``). This measures the same for the teacher: its
success on the evaluation episodes of each seed (those of ``robotime train --seed S``,
on which ``teacher_success`` is measured) with its mode action (``teacher_success``)
and with actions sampled from its distribution (as its dataset episodes are collected).
Prints the rates and writes them to ``--out``.

    python research/diagnostics/teacher_sampled.py --triplet 2 --seeds 0 1 2 --out research/results/teacher_sampled.json
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from robotime.run.evaluate import evaluate
from robotime.tasks.registry import make_env
from robotime.spaces import batch_obs
from robotime.teachers.scripted import TEACHERS, ScriptedTeacher


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--teacher", default="generalization", choices=sorted(TEACHERS))
    parser.add_argument("--triplet", default="2")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    env, teacher = make_env("ministack", args.triplet), ScriptedTeacher(args.teacher)
    results = {}
    for seed in args.seeds:
        rng = np.random.default_rng(seed)
        policies = {"mode": lambda o: teacher(batch_obs(o)).mode()[0],
                    "sampled": lambda o: teacher(batch_obs(o)).sample(rng)[0]}
        results[seed] = {name: evaluate(env, policy, args.episodes, seed=seed, description=name,
                                        show_progress=False).as_dict() for name, policy in policies.items()}
        rates = [f"{name} {100 * r['success']:.0f} % (red on blue at some step {100 * r['any_step_success']:.0f} %)"
                 for name, r in results[seed].items()]
        print(f"seed {seed}: " + ", ".join(rates), flush=True)
    means = {name: float(np.mean([results[s][name]["success"] for s in args.seeds])) for name in ("mode", "sampled")}
    print(f"mean over seeds: mode {100 * means['mode']:.1f} %, sampled {100 * means['sampled']:.1f} %")
    summary = {"teacher": args.teacher, "triplet": args.triplet, "episodes": args.episodes, "mean": means,
               "per_seed": results}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(summary, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
