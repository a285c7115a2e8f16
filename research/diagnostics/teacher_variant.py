"""Train a student from a variant of a ministack teacher, and see where its mode policy fails.

A variant changes knobs of ``robotime.teachers.scripted.TeacherKnobs`` (``--knob
yaw_hold=true``, repeatable) of the named teacher. The run uses the β ablation's settings
(triplet 2 unless ``--triplet``, budget 300, batch 256, one update per step, 15,000
offline updates, 100 evaluation episodes), through the Python API, so the variant's
episodes and evaluations stay in the run directory. It then classifies how the failed
evaluation episodes end, as ``research/diagnostics/standstill.py`` does, against the variant, and
writes ``<out>/teacher_variant.json``. Run again on a finished directory, it only redoes
the diagnosis.

    python research/diagnostics/teacher_variant.py --knob yaw_hold=true --method r-crr --seed 0 \\
        --out research/results/teacher_variants/yaw_hold/r-crr-s0
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym

from standstill import diagnose, report  # beside this script
from robotime.agents.methods import get_method
from robotime.config import RunConfig
from robotime.run.loop import train
from robotime.teachers import scripted

SETTINGS = dict(task="ministack", batch_size=256, updates_per_step=1.0, offline_updates=15_000,
                eval_episodes=100)
SUMMARY_KEYS = ("final_success", "final_sampled_success", "teacher_success", "online_student_success", "wall_seconds")


def train_variant(teacher: scripted.ScriptedTeacher, method: str, seed: int, budget: int, out: Path,
                  triplet: str = "2", env: gym.Env | None = None) -> dict:
    """One run with SETTINGS from a variant of a named teacher (offline fraction 1 for the
    offline-only methods, else 0.5), on ``env`` if given; prints and returns its ``result.json``."""
    offline_only = get_method(method).offline_only
    config = RunConfig(**SETTINGS, triplet=triplet, teacher=teacher.name, method=method, seed=seed, budget=budget,
                       offline_fraction=1.0 if offline_only else 0.5)
    result = train(config, out, env=env, teacher=teacher)
    print(f"{method} from {teacher.knobs}: success {100 * result['final_success']:.0f} % (sampled "
          f"{100 * result['final_sampled_success']:.0f} %) against its teacher's "
          f"{100 * result['teacher_success']:.0f} %", flush=True)
    return result


def parse_knob(text: str, base: scripted.TeacherKnobs) -> tuple[str, object]:
    """``name=value`` of a TeacherKnobs field, the value converted to the field's type."""
    name, sep, value = text.partition("=")
    fields = {f.name for f in dataclasses.fields(base)}
    if not sep or name not in fields:
        raise SystemExit(f"--knob takes name=value with a name among {sorted(fields)}; got {text!r}")
    if isinstance(getattr(base, name), bool):
        if value.lower() not in ("true", "false"):
            raise SystemExit(f"--knob {name} is true or false; got {value!r}")
        return name, value.lower() == "true"
    return name, float(value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--knob", action="append", default=[], help="name=value of a TeacherKnobs field")
    parser.add_argument("--teacher", default="generalization", choices=sorted(scripted.TEACHERS))
    parser.add_argument("--method", default="r-crr")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--budget", type=int, default=300)
    parser.add_argument("--triplet", default="2")
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes the diagnosis rolls out")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    base = scripted.TEACHERS[args.teacher]
    knobs = dict(parse_knob(k, base) for k in args.knob)
    teacher = scripted.ScriptedTeacher(args.teacher, dataclasses.replace(base, **knobs))
    result = train_variant(teacher, args.method, args.seed, args.budget, args.out, args.triplet)
    ends = diagnose(args.out, teacher, args.episodes)
    report(ends)
    summary = {"teacher": args.teacher, "knobs": knobs, "triplet": args.triplet, "method": args.method,
               "seed": args.seed, "budget": args.budget, **{k: result[k] for k in SUMMARY_KEYS}, "diagnosis": ends}
    (args.out / "teacher_variant.json").write_text(json.dumps(summary, indent=2))
    print(f"wrote {args.out / 'teacher_variant.json'}")


if __name__ == "__main__":
    main()
