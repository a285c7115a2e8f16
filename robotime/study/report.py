"""Reports from stored run results: tables and learning-curve plots."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable

import numpy as np

from robotime.run.results import RESULT_FORMAT


def load_result(run_dir: str | Path) -> dict:
    path = Path(run_dir) / "result.json"
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: the run in {run_dir} has not finished (resume it with the "
                                "same command)")
    result = json.loads(path.read_text())
    if result.get("result_format", 1) < RESULT_FORMAT:
        raise ValueError(f"{path} is a result of an older robotime, whose success is the mode controller's: "
                         f"'robotime upgrade-config {run_dir}' makes it the deployed controller's")
    return result


def load_evals(run_dir: str | Path) -> list[dict]:
    """The evaluation records of a run, in order."""
    lines = (Path(run_dir) / "metrics.jsonl").read_text().splitlines()
    return [r for r in map(json.loads, lines) if r.get("kind") == "eval"]


def _percent(x: float | None) -> str:
    return f"{'-':>8s}" if x is None else f"{100 * x:7.1f}%"


def results_table(results: Iterable[dict], teacher: dict | None = None) -> str:
    """A plain-text table: method, budget, offline fraction, success of the deployed
    controller (run/results.py) with its CI, of the mode controller (the paper's evaluation),
    of the sampled policy (the student as it acts online), gradient steps, wall time.
    ``teacher``: its ``success``, ``ci95`` and ``mode_success``."""
    rows = [f"{'method':14s} {'budget':>6s} {'offline':>7s} {'success':>8s} {'95% CI':>13s} {'mode':>8s} "
            f"{'sampled':>8s} {'grad steps':>10s} {'wall s':>7s}"]
    if teacher is not None:
        lo, hi = teacher["ci95"]
        rows.append(f"{'teacher':14s} {'':>6s} {'':>7s} {100 * teacher['success']:7.1f}% {100 * lo:5.1f}-{100 * hi:5.1f}% "
                    f"{_percent(teacher.get('mode_success'))}")
    for r in results:
        lo, hi = r["success_ci95"]
        rows.append(f"{r['method']:14s} {r['budget']:6d} {r['offline_fraction']:7.2f} {100 * r['final_success']:7.1f}% "
                    f"{100 * lo:5.1f}-{100 * hi:5.1f}% {_percent(r.get('final_mode_success'))} "
                    f"{_percent(r.get('final_sampled_success'))} {r['gradient_steps']:10d} {r['wall_seconds']:7.0f}")
    return "\n".join(rows)


def plot_learning_curves(run_dirs: dict[str, Path], out: str | Path, teacher_success: float | None = None,
                         title: str = "") -> None:
    """Success against episodes used, one line per run (offline-only runs: one point at
    their budget), with the teacher as a dashed line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for label, run_dir in run_dirs.items():
        evals = load_evals(run_dir)
        final = load_result(run_dir)
        x = [e["episodes_used"] for e in evals]
        y = [e["success"] for e in evals]
        if final["online_episodes"] == 0:  # offline-only: all evaluations sit at the full budget
            x, y = [final["episodes_used"]], [final["final_success"]]
        lo, hi = final["success_ci95"]
        line, = ax.plot(x, y, marker="o", label=label)
        ax.errorbar([x[-1]], [final["final_success"]], yerr=[[final["final_success"] - lo], [hi - final["final_success"]]],
                    color=line.get_color(), capsize=4)
    if teacher_success is not None:
        ax.axhline(teacher_success, color="k", linestyle="--", label="teacher")
    ax.set_xlabel("episodes used (teacher + student)")
    ax.set_ylabel("success rate (mode policy)")
    ax.set_ylim(0, 1)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)


def mean_and_spread(values: list[float]) -> tuple[float, float]:
    """Mean and standard deviation over seeds."""
    arr = np.asarray(values, float)
    return float(arr.mean()), float(arr.std(ddof=1)) if len(arr) > 1 else 0.0
