"""Learning benchmark: every method at one budget on a task (ministack by default), several seeds.

Offline-only methods (BC, CRR) spend the budget on teacher episodes, DAgger on
student episodes, and the mixed methods split it by ``--offline-fraction``. Each run
is a normal ``robotime train`` run directory under ``--out``; the summary (mean and
standard deviation over seeds, the teacher under the same evaluation, wall time per
run) is printed, saved as JSON and plotted. A vision pass runs every method end to end
on cameras + proprioception at a small budget.

    python benchmarks/learning.py --triplet 2 --budget 300 --seeds 0 1 2 --workers 2
"""

from __future__ import annotations

import argparse
import json
import os
from operator import itemgetter
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

METHODS = ("bc", "crr", "crr-mixed", "awac", "dagger", "dagger-mixed", "r-crr", "r-crr-target", "mpo", "r-mpo")
OFFLINE_FRACTION = {"bc": 1.0, "crr": 1.0, "dagger": 0.0, "mpo": 0.0}  # the rest: --offline-fraction


def learner_issue_checks(state: dict, teacher: float) -> dict[str, bool]:
    """The learner issue's targets on ministack, for the methods that ran."""
    checks = {}
    if {"r-crr"} <= set(state):
        checks["r-crr beats the teacher by >= 20 points"] = state["r-crr"]["success_mean"] >= teacher + 0.2
    if {"crr", "bc"} <= set(state):
        checks["crr beats bc"] = state["crr"]["success_mean"] > state["bc"]["success_mean"]
    if {"dagger-mixed", "dagger"} <= set(state):
        checks["dagger-mixed beats dagger"] = state["dagger-mixed"]["success_mean"] > state["dagger"]["success_mean"]
    return checks


def plot(summary: dict, teacher: float, out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(summary)
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.bar(x - 0.2, [summary[n]["success_mean"] for n in names], 0.4, yerr=[summary[n]["success_std"] for n in names],
           capsize=4, color="tab:blue", label="mode policy (the evaluation)")
    ax.bar(x + 0.2, [summary[n]["sampled_mean"] for n in names], 0.4, color="tab:orange", label="sampled actions")
    ax.set_xticks(x, names)
    ax.axhline(teacher, color="k", linestyle="--", label="teacher")
    ax.set_ylabel("success (mean over seeds)")
    ax.set_ylim(0, 1)
    ax.set_title(title)
    ax.legend()
    plt.setp(ax.get_xticklabels(), rotation=30, ha="right")
    fig.tight_layout()
    fig.savefig(out, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="ministack", help="ministack or rgb-stacking")
    parser.add_argument("--triplet", default="2")
    parser.add_argument("--teacher", default="generalization")
    parser.add_argument("--budget", type=int, default=300)
    parser.add_argument("--offline-fraction", type=float, default=0.5)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--methods", nargs="+", default=list(METHODS))
    parser.add_argument("--updates-per-step", type=float, default=1.0)
    parser.add_argument("--offline-updates", type=int, default=15_000)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--vision-budget", type=int, default=0, help="0: skip the vision pass")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="benchmarks/results/learning")
    args = parser.parse_args()
    out = Path(args.out)
    common = dict(task=args.task, triplet=args.triplet, teacher=args.teacher, budget=args.budget,
                  updates_per_step=args.updates_per_step, offline_updates=args.offline_updates,
                  batch_size=args.batch_size, eval_episodes=args.eval_episodes,
                  dataset_cache=str(out / "datasets"))
    from robotime.config import RunConfig
    from robotime.study.grid import GridPoint, run_points, summarise

    points = []
    for method in args.methods:
        for seed in args.seeds:
            kwargs = {**common, "method": method, "seed": seed,
                      "offline_fraction": OFFLINE_FRACTION.get(method, args.offline_fraction)}
            points.append(GridPoint(RunConfig(**kwargs), out / "state" / f"{method}-s{seed}"))
    if args.vision_budget:
        for method in args.methods:
            kwargs = {**common, "method": method, "seed": 0, "obs_mode": "vision", "budget": args.vision_budget,
                      "offline_updates": min(200, args.offline_updates), "updates_per_step": 0.05,
                      "eval_episodes": min(10, args.eval_episodes),
                      "eval_every": args.vision_budget, "offline_eval_every": 200,
                      "offline_fraction": OFFLINE_FRACTION.get(method, args.offline_fraction)}
            points.append(GridPoint(RunConfig(**kwargs), out / "vision" / f"{method}-s0"))

    def show(_: GridPoint, r: dict) -> None:
        print(f"{r['obs_mode']:6s} {r['method']:13s} seed {r['seed']}: success {100 * r['final_success']:5.1f} % "
              f"(sampled actions {100 * r['final_sampled_success']:.1f} %, teacher {100 * r['teacher_success']:.1f} %), "
              f"{r['gradient_steps']} steps, {r['wall_seconds']:.0f} s", flush=True)

    results = run_points(points, workers=args.workers, on_result=show)
    by_method = itemgetter("method")
    state = summarise([r for r in results if r["obs_mode"] == "state"], by_method)
    vision = summarise([r for r in results if r["obs_mode"] == "vision"], by_method)
    teacher = next(iter(state.values()))["teacher_mean"] if state else 0.0
    print(f"\n{args.task} triplet {args.triplet}, {args.teacher} teacher ({100 * teacher:.1f} %), budget {args.budget}, "
          f"seeds {args.seeds}")
    for method, s in state.items():
        print(f"  {method:13s} offline {s['offline_fraction']:.2f}: {100 * s['success_mean']:5.1f} ± "
              f"{100 * s['success_std']:4.1f} %  (per seed {[round(100 * v, 1) for v in s['per_seed']]}; "
              f"sampled actions {100 * s['sampled_mean']:.1f} %), "
              f"{s['gradient_steps']} grad steps, {s['wall_seconds_mean']:.0f} s per run")
    checks = learner_issue_checks(state, teacher) if args.task == "ministack" else {}
    for name, ok in checks.items():
        print(f"  {'PASS' if ok else 'FAIL'}: {name}")
    for method, s in vision.items():
        print(f"  vision {method:13s} budget {args.vision_budget}: success {100 * s['success_mean']:.1f} %, "
              f"{s['wall_seconds_mean']:.0f} s")
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps({"args": vars(args), "teacher": teacher, "state": state,
                                                   "vision": vision, "checks": checks}, indent=2))
    if state:
        plot(state, teacher, out / "success_by_method.png",
             f"{args.task} triplet {args.triplet}, {args.teacher} teacher, budget {args.budget}")
    print(f"wrote {out / 'summary.json'}")


if __name__ == "__main__":
    main()
