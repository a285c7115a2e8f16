"""What an RGB-stacking budget costs with N actors, from two measurements on this machine:
``rgb_env_speed.py`` (seconds per step and per reset, one core) and ``learner_speed.py``
(R-CRR updates per second, state batch 256 and vision batch 64).

Per run of ``--budget`` episodes at offline fraction 0.5: the teacher half is collected once
(the table gives it on one core; a run with N actors collects it on them, N at a time) and
shared by every run of the same task, triplet and teacher; the student half comes from N
actors, one core each, while the learner trains on its own cores. A run's wall time for the
student half is then about max(simulation / N, learner), the bound that ``parallel_run.py``
measures against on ministack. Inference of the student's policy in the
actors is left out (a state policy's forward pass is well under a millisecond; the vision
encoder's more). Prints a Markdown table.

    python benchmarks/rgb_cost.py --budget 5000 --actors 1 4 16 64
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from robotime.tasks.rgb_stacking.constants import EPISODE_STEPS

RESULTS = Path(__file__).parent / "results"
CASES = {"state": ("state", "state_b256"), "vision": ("vision 128x128 (2 front cameras)", "vision_b64")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=int, default=5000)
    parser.add_argument("--actors", type=int, nargs="+", default=[1, 4, 16, 64])
    parser.add_argument("--updates-per-step", type=float, nargs="+", default=[0.2, 1.0])
    args = parser.parse_args()
    env = json.loads((RESULTS / "rgb_env_speed" / "speed.json").read_text())
    learner = json.loads((RESULTS / "learner_speed.json").read_text())["cases"]
    student = teacher = args.budget // 2
    print(f"RGB-stacking, budget {args.budget} ({teacher} teacher and {student} student episodes of "
          f"{EPISODE_STEPS} steps)\n")
    runs = " | ".join(f"run, {n} actor{'s' if n > 1 else ''}" for n in args.actors)
    print(f"| observations | one episode, one core | episodes per hour per actor core | teacher episodes, one core "
          f"| updates per step | learner | {runs} |")
    print("|---" * (6 + len(args.actors)) + "|")
    for name, (env_case, learner_case) in CASES.items():
        episode_s = env[env_case]["seconds_per_step"] * EPISODE_STEPS + env[env_case]["seconds_per_reset"]
        rate = learner[learner_case]["updates_per_s"]
        for ups in args.updates_per_step:
            learner_h = student * EPISODE_STEPS * ups / rate / 3600
            walls = " | ".join(f"{max(student * episode_s / n / 3600, learner_h):.1f} h" for n in args.actors)
            print(f"| {name} | {episode_s:.1f} s | {3600 / episode_s:.0f} | {teacher * episode_s / 3600:.1f} h | "
                  f"{ups:g} | {learner_h:.1f} h ({rate:.0f} updates/s) | {walls} |")

if __name__ == "__main__":
    main()
