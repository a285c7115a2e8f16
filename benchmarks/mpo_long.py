"""MPO alone (data B only, shaped reward) in a long run: does it learn at all?

The paper finds that MPO from scratch fails at the small budgets where R-MPO and R-CRR
work. This benchmark runs the MPO row for a larger budget and reads its own stored
per-episode records (``metrics.jsonl``) to show whether the student's shaped return and
success rise over the run, so a failure at small budgets can be told apart from a bug.
Prints the shaped return and success of the first and last student episodes and saves
a plot of both against episodes used (``summary-b<budget>-s<seed>.json``,
``mpo_long-b<budget>-s<seed>.png``).

    python benchmarks/mpo_long.py --budget 1000 --triplet 2
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

GRASP_STAGE = 0.4  # the shaped reward's value once red is grasped (robotime/tasks/ministack/rewards.py)


def rolling(values: np.ndarray, window: int) -> np.ndarray:
    """Mean over the last ``window`` values at each point (fewer at the start)."""
    c = np.cumsum(np.insert(values, 0, 0.0))
    lo = np.maximum(np.arange(1, len(values) + 1) - window, 0)
    return (c[1:] - c[lo]) / (np.arange(1, len(values) + 1) - lo)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--triplet", default="2")
    parser.add_argument("--teacher", default="generalization", help="only for teacher_success in the result")
    parser.add_argument("--budget", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--updates-per-step", type=float, default=1.0)
    parser.add_argument("--eval-every", type=int, default=100)
    parser.add_argument("--window", type=int, default=50, help="episodes per rolling mean")
    parser.add_argument("--out", default="benchmarks/results/mpo_long")
    args = parser.parse_args()

    from robotime.config import RunConfig
    from robotime.data.episodes import EpisodeStore
    from robotime.study.grid import GridPoint, run_points

    out = Path(args.out)
    config = RunConfig(task="ministack", triplet=args.triplet, teacher=args.teacher, method="mpo", budget=args.budget,
                       offline_fraction=0.0, seed=args.seed, batch_size=args.batch_size,
                       updates_per_step=args.updates_per_step, eval_every=args.eval_every,
                       dataset_cache=str(out / "datasets"))
    run_dir = out / f"mpo-b{args.budget}-s{args.seed}"
    result = run_points([GridPoint(config, run_dir)])[0]
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    episodes = [r for r in records if r["kind"] == "episode"]
    evals = [r for r in records if r["kind"] == "eval"]
    shaped = np.array([r["shaped_return"] for r in episodes])
    success = np.array([r["success"] for r in episodes], float)
    k = min(args.window, len(shaped) // 2)
    stored = sorted(EpisodeStore(run_dir / "online").episodes(), key=lambda e: e[1]["seed"])
    grasped = np.array([float(np.max(ep["shaped_rewards"]) >= GRASP_STAGE) for ep, _ in stored])
    summary = {
        "budget": args.budget, "seed": args.seed, "student_episodes": len(episodes),
        "shaped_return_first": float(shaped[:k].mean()), "shaped_return_last": float(shaped[-k:].mean()),
        "student_success_first": float(success[:k].mean()), "student_success_last": float(success[-k:].mean()),
        "student_grasped_first": float(grasped[:k].mean()), "student_grasped_last": float(grasped[-k:].mean()),
        "window": k, "final_success": result["final_success"], "final_sampled_success": result["final_sampled_success"],
        "teacher_success": result["teacher_success"], "gradient_steps": result["gradient_steps"],
        "wall_seconds": result["wall_seconds"],
        "evals": [{"episodes_used": e["episodes_used"], "success": e["success"]} for e in evals],
    }
    print(f"MPO, shaped reward, ministack triplet {args.triplet}, budget {args.budget}, seed {args.seed}:")
    print(f"  student shaped return: first {k} episodes {summary['shaped_return_first']:.2f}, "
          f"last {k} {summary['shaped_return_last']:.2f}")
    print(f"  student episodes that grasp red: first {k} {100 * summary['student_grasped_first']:.1f} %, "
          f"last {k} {100 * summary['student_grasped_last']:.1f} %")
    print(f"  student success: first {k} {100 * summary['student_success_first']:.1f} %, "
          f"last {k} {100 * summary['student_success_last']:.1f} %")
    print(f"  final evaluation: mode {100 * result['final_success']:.1f} %, sampled "
          f"{100 * result['final_sampled_success']:.1f} % (teacher {100 * result['teacher_success']:.1f} %); "
          f"{result['gradient_steps']} gradient steps, {result['wall_seconds']:.0f} s")
    name = f"b{args.budget}-s{args.seed}"
    (out / f"summary-{name}.json").write_text(json.dumps(summary, indent=2))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    used = np.array([r["episodes_used"] for r in episodes])
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.plot(used, shaped, ".", alpha=0.3, color="tab:blue")
    a.plot(used, rolling(shaped, args.window), color="tab:blue", label=f"rolling mean of {args.window}")
    a.set_xlabel("episodes used")
    a.set_ylabel("student's shaped return per episode")
    a.legend()
    b.plot(used, rolling(success, args.window), label=f"student episodes (rolling {args.window})")
    b.plot([e["episodes_used"] for e in evals], [e["success"] for e in evals], "o-", label="evaluation (mode)")
    b.axhline(result["teacher_success"], color="k", linestyle="--", label="teacher")
    b.set_xlabel("episodes used")
    b.set_ylabel("success")
    b.set_ylim(0, 1)
    b.legend()
    fig.suptitle(f"MPO alone, shaped reward, ministack triplet {args.triplet}")
    fig.tight_layout()
    fig.savefig(out / f"mpo_long-{name}.png", dpi=120)
    print(f"wrote {out / f'summary-{name}.json'} and {out / f'mpo_long-{name}.png'}")


if __name__ == "__main__":
    main()
