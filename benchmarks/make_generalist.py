"""Make ministack's learned generalist teacher and measure it on the five test triplets.

The paper's generalization teacher is one policy trained on the training triplets and
run on the test triplets, weak where the test objects differ. This trains that policy
with robotime itself: a student of the scripted mastery teacher on the ``train`` shape
distribution only (compact shapes; the test triplets' shapes are never seen), exports
it as a policy file (``robotime export-policy``) and evaluates its mode and its sampled
actions on every test triplet, beside the paper's generalization row.

    python benchmarks/make_generalist.py --out benchmarks/results/generalist \\
        --export robotime/teachers/ministack_generalist.policy

The run directory (``<out>/run``) is kept outside git; ``<out>/recipe.json``,
``run_result.json`` (its success on the train shapes beside the mastery teacher's),
``teacher.json`` and ``table.txt`` are the record. Running it again resumes the run
and reuses its evaluations.
"""

from __future__ import annotations

import argparse
import json
import os
from functools import partial
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from robotime.cli import teacher_policy, teacher_table  # noqa: E402
from robotime.config import RunConfig  # noqa: E402
from robotime.policy import load_policy  # noqa: E402
from robotime.run.loop import train  # noqa: E402
from robotime.tasks.registry import test_triplets  # noqa: E402

PAPER_GENERALIZATION = {"1": 0.365, "2": 0.411, "3": 0.447, "4": 0.815, "5": 0.904}


def recipe(args: argparse.Namespace) -> RunConfig:
    """The generalist's training run: imitation of the mastery teacher on the train shapes."""
    return RunConfig(task="ministack", triplet="train", teacher="mastery", method=args.method, budget=args.budget,
                     offline_fraction=args.offline_fraction, offline_updates=args.updates,
                     updates_per_step=args.updates_per_step, batch_size=args.batch_size, hidden=args.hidden,
                     student_previous_action=args.previous_action, seed=args.seed, eval_episodes=args.episodes,
                     dataset_cache=str(args.out / "datasets"))


def table(per_mode: dict[str, dict], episodes: int) -> str:
    lines = [f"ministack generalist teacher, {episodes} episodes per triplet (95 % Wilson intervals)",
             "triplet   mode                    sampled                 paper's generalization"]
    for t in test_triplets("ministack"):
        cells = []
        for mode in ("mode", "sampled"):
            r = per_mode[mode][t]
            cells.append(f"{100 * r['success']:5.1f} % ({100 * r['ci95'][0]:.0f}-{100 * r['ci95'][1]:.0f})".ljust(24))
        lines.append(f"{t:<9} {cells[0]}{cells[1]}{100 * PAPER_GENERALIZATION[t]:.1f} %")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/generalist"))
    parser.add_argument("--export", type=Path, help="also write the policy file here")
    parser.add_argument("--method", default="bc")
    parser.add_argument("--budget", type=int, default=2000)
    parser.add_argument("--offline-fraction", type=float, default=1.0)
    parser.add_argument("--updates", type=int, default=60_000, help="gradient steps of an offline method")
    parser.add_argument("--updates-per-step", type=float, default=0.5, help="of an online method")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--hidden", type=lambda v: tuple(int(x) for x in v.split(",")), default=(256, 256))
    parser.add_argument("--previous-action", default="none", choices=["none", "gripper", "all"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=200, help="evaluation episodes per triplet")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()

    config = recipe(args)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "recipe.json").write_text(json.dumps(config.to_dict(), indent=2))
    result = train(config, args.out / "run")
    (args.out / "run_result.json").write_text(json.dumps(result, indent=2))  # the run itself stays out of git
    policy = load_policy(args.out / "run")
    path = policy.save(args.export or args.out / "generalist.policy")
    print(f"wrote {path} (digest {policy.digest})")
    per_mode = {}
    for mode, sampled_seed in (("mode", None), ("sampled", args.seed)):
        per_mode[mode] = teacher_table(partial(teacher_policy, "ministack", str(path), sampled_seed=sampled_seed),
                                       test_triplets("ministack"), args.episodes, args.seed, args.workers,
                                       f"generalist, {mode}")
    record = {"digest": policy.digest, "episodes": args.episodes, "paper_generalization": PAPER_GENERALIZATION,
              **per_mode}
    (args.out / "teacher.json").write_text(json.dumps(record, indent=2))
    text = table(per_mode, args.episodes)
    (args.out / "table.txt").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
