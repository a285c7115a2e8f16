"""Does a critic see the placement once blue's yaw no longer decides it?

On ministack triplet 2 the generalization teacher's placement error points the same way
in the world in every episode. So blue's yaw decides how far from blue's centre line red
lands (correlation 0.89, ``research/diagnostics/placement_credit.py``), and the critics trained on
its data do not learn what moving red toward the centre line is worth. This benchmark
trains a method from a variant of that teacher whose error turns with the state
(``TeacherKnobs.placement_turn``: up to ``--turn`` rad either way, a smooth function of
the distractor's position), with the beta ablation's settings, through the Python API
(the variant's episodes and evaluations stay in the run directory). It then probes the
run's critic as ``placement_credit.py`` does, on the variant's episodes, and writes
``<out>/placement_confound.json``.

    python research/diagnostics/placement_confound.py --method crr --out research/results/placement_confound/crr-s0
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
from teacher_variant import train_variant
from robotime.teachers import scripted


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--method", default="crr")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--budget", type=int, default=300)
    parser.add_argument("--turn", type=float, default=np.pi, help="amplitude (rad) of the error direction's turn")
    parser.add_argument("--episodes", type=int, default=30, help="teacher episodes the critic is probed on")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    knobs = dataclasses.replace(scripted.TEACHERS["generalization"], placement_turn=args.turn)
    teacher = scripted.ScriptedTeacher("generalization", knobs)
    result = train_variant(teacher, args.method, args.seed, args.budget, args.out)
    critic = critic_credit(args.out, teacher, args.episodes, 0.035)
    print_critic(critic)
    summary = {"turn": args.turn, "method": args.method, "seed": args.seed, "budget": args.budget,
               "probe_episodes": args.episodes, "final_success": result["final_success"], "final_sampled_success": result["final_sampled_success"],
               "teacher_success": result["teacher_success"], "critic": critic}
    (args.out / "placement_confound.json").write_text(json.dumps(summary, indent=2))
    print(f"wrote {args.out / 'placement_confound.json'}")


if __name__ == "__main__":
    main()
