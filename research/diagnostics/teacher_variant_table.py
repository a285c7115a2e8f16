"""A ministack teacher variant's success on every test triplet: the table that would
choose the learning benchmark's triplet if the variant became the named teacher.

The variant is the named teacher with ``--knob name=value`` (as in
``teacher_variant.py``); with no knob the named teacher itself, which reproduces
``robotime teacher-eval --task ministack --triplet all --episodes N``: the same mode
actions on the same evaluation episodes (seed 0). Prints the table and the weakest
triplet, and writes the JSON (``--out``).

    python research/diagnostics/teacher_variant_table.py --knob yaw_hold=true --knob grip_lead=0.009 \\
        --episodes 200 --out research/results/teacher_variants/both/teacher_table.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from functools import partial
from pathlib import Path

import gymnasium as gym

from teacher_variant import parse_knob  # beside this script
from robotime.cli import teacher_table
from robotime.run.evaluate import Controller
from robotime.tasks.registry import make_env, test_triplets
from robotime.teachers import scripted
from robotime.spaces import batch_obs


def variant_policy(name: str, knobs: scripted.TeacherKnobs, triplet: str) -> tuple[gym.Env, Controller]:
    """A state environment and the variant's mode action on it (picklable through ``partial``)."""
    teacher = scripted.ScriptedTeacher(name, knobs)
    return make_env("ministack", triplet, obs_mode="state"), lambda o: teacher(batch_obs(o)).mode()[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--knob", action="append", default=[], help="name=value of a TeacherKnobs field")
    parser.add_argument("--teacher", default="generalization", choices=sorted(scripted.TEACHERS))
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    base = scripted.TEACHERS[args.teacher]
    knobs = dataclasses.replace(base, **dict(parse_knob(k, base) for k in args.knob))
    per_triplet = teacher_table(partial(variant_policy, args.teacher, knobs), test_triplets("ministack"),
                                args.episodes, workers=args.workers, show_progress=False)
    weakest = min(per_triplet, key=lambda t: per_triplet[t]["success"])
    print(f"weakest: triplet {weakest}")
    out = {"task": "ministack", "teacher": args.teacher, "knobs": dataclasses.asdict(knobs),
           "changed": [k.split("=")[0] for k in args.knob], "episodes": args.episodes,
           "per_triplet": per_triplet, "weakest_triplet": weakest}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
