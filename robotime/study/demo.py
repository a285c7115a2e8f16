"""The main job: on ministack triplet 1, where the learned generalist teacher's argmax is
weakest, run BC and CRR on teacher episodes only and R-CRR on half teacher / half student
episodes, all at the same budget; print a table (the teacher measured by the same
evaluation) and save a plot of success against episodes."""

from __future__ import annotations

from pathlib import Path

from robotime.config import RunConfig
from robotime.run.loop import train
from robotime.study.report import plot_learning_curves, results_table

DEMO_RUNS = {"bc": 1.0, "crr": 1.0, "r-crr": 0.5}  # method -> offline fraction
TEACHER, TRIPLET = "generalist", "1"


def run_demo(out: str | Path, budget: int = 200, seed: int = 0, show_progress: bool = True) -> list[dict]:
    out = Path(out)
    results, dirs = [], {}
    for method, fraction in DEMO_RUNS.items():
        config = RunConfig(task="ministack", triplet=TRIPLET, teacher=TEACHER, method=method, budget=budget,
                           offline_fraction=fraction, seed=seed, dataset_cache=str(out / "datasets"))
        dirs[f"{method} (offline {fraction:.0%})"] = out / method
        print(f"== {method}: {config.n_offline} teacher + {config.n_online} student episodes")
        results.append(train(config, out / method, show_progress=show_progress))
    teacher = {"success": results[0]["teacher_success"], "ci95": results[0]["teacher_ci95"],
               "mode_success": results[0]["teacher_mode_success"]}
    table = results_table(results, teacher)
    print(table)
    (out / "table.txt").write_text(table + "\n")
    plot_learning_curves(dirs, out / "success_vs_episodes.png", teacher_success=teacher["success"],
                         title=f"ministack triplet {TRIPLET}, {TEACHER} teacher, budget {budget}")
    print(f"wrote {out / 'table.txt'} and {out / 'success_vs_episodes.png'}")
    return results
