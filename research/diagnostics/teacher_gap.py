"""How far a trained student's policy sits from its teacher on the teacher's own states.

On the first ``--episodes`` episodes of a teacher store (the data D a run trained on), the
student's mean against the teacher's, per arm dimension, in action units and in teacher
standard deviations; the two policies' stds; and how often their argmax grippers agree.
Prints one line per run and writes them all to ``--out``.

    python research/diagnostics/teacher_gap.py STORE RUN [RUN ...] --out gap.json
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from robotime.data.episodes import EpisodeStore
from robotime.policy import load_policy


def teacher_gap(run: str, obs: dict[str, np.ndarray], teacher: dict[str, np.ndarray]) -> dict[str, object]:
    student = load_policy(run).distribution(obs)
    error = np.abs(student.mean - teacher["mean"])
    agree = student.gripper_logits.argmax(-1) == teacher["gripper_logits"].argmax(-1)
    def rounded(x: np.ndarray, digits: int = 3) -> list[float]:
        return [round(float(v), digits) for v in x.mean(0)]

    return {"run": run, "mean_error": rounded(error), "mean_error_in_teacher_stds": rounded(error / teacher["std"], 2),
            "student_std": rounded(student.std), "teacher_std": rounded(teacher["std"]),
            "gripper_agreement": round(float(agree.mean()), 3)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("store", help="a teacher episode store (the run's data D)")
    parser.add_argument("runs", nargs="+", help="trained run directories")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    store = EpisodeStore(args.store)
    episodes = [store.load(i)[0] for i in store.indices()[: args.episodes]]
    obs = {k: np.concatenate([e["obs"][k][:-1] for e in episodes]) for k in episodes[0]["obs"]}
    teacher = {k: np.concatenate([e["teacher"][k] for e in episodes]) for k in ("mean", "std", "gripper_logits")}
    rows = [teacher_gap(run, obs, teacher) for run in args.runs]
    for row in rows:
        print(json.dumps(row))
    args.out.write_text(json.dumps({"store": args.store, "episodes": args.episodes, "runs": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
