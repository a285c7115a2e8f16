"""Does a critic see the placement once blue's yaw no longer decides it?

On ministack triplet 2 the generalization teacher's placement error points the same way
in the world in every episode. So blue's yaw decides how far from blue's centre line red
lands (correlation 0.89, ``benchmarks/placement_credit.py``), and the critics trained on
its data do not learn what moving red toward the centre line is worth. This benchmark
trains a method from a variant of that teacher whose error turns with the state
(``TeacherKnobs.placement_turn``: up to ``--turn`` rad either way, a smooth function of
the distractor's position), with the beta ablation's settings, through the Python API
(the variant's episodes and evaluations stay in the run directory). It then probes the
run's critic as ``placement_credit.py`` does, on the variant's episodes, and writes
``<out>/placement_confound.json``.

    python benchmarks/placement_confound.py --method crr --out benchmarks/results/placement_confound/crr-s0
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from placement_credit import critic_credit, print_critic  # beside this script
from robotime.agents.methods import get_method
from robotime.config import RunConfig
from robotime.run.loop import train
from robotime.teachers import scripted

SETTINGS = dict(task="ministack", triplet="2", teacher="generalization", batch_size=256, updates_per_step=1.0,
                offline_updates=15_000, eval_episodes=100)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--method", default="crr")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--budget", type=int, default=300)
    parser.add_argument("--turn", type=float, default=np.pi, help="amplitude (rad) of the error direction's turn")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    knobs = dataclasses.replace(scripted.TEACHERS["generalization"], placement_turn=args.turn)
    teacher = scripted.ScriptedTeacher("generalization", knobs)
    offline_only = get_method(args.method).data == "D"
    config = RunConfig(**SETTINGS, method=args.method, seed=args.seed, budget=args.budget,
                       offline_fraction=1.0 if offline_only else 0.5)
    result = train(config, args.out, teacher=teacher)
    print(f"{args.method}: success {100 * result['final_success']:.0f} % (sampled "
          f"{100 * result['final_sampled_success']:.0f} %) against the variant teacher's "
          f"{100 * result['teacher_success']:.0f} %", flush=True)
    critic = critic_credit(args.out, teacher, 30, 0.035)
    print_critic(critic)
    summary = {"turn": args.turn, "method": args.method, "seed": args.seed, "budget": args.budget,
               "final_success": result["final_success"], "final_sampled_success": result["final_sampled_success"],
               "teacher_success": result["teacher_success"], "critic": critic}
    (args.out / "placement_confound.json").write_text(json.dumps(summary, indent=2))
    print(f"wrote {args.out / 'placement_confound.json'}")


if __name__ == "__main__":
    main()
