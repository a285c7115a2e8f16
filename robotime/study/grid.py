"""Studies: grids of budgeted runs (method x one swept setting x seed).

A study directory holds one ordinary run directory per grid point,
``<out>/<method>/<param>=<value>/s<seed>``, so every point can be inspected, resumed
or re-run with ``robotime train``. Running a study again skips the finished points
(their ``result.json`` exists) and resumes the unfinished ones; tables and figures are
computed from the stored results alone (``robotime report``), never from memory.
"""

from __future__ import annotations

import json
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from robotime.agents.methods import get_method
from robotime.config import SETTINGS, ConfigError, RunConfig, describe_source, setting_kind
from robotime.presets import split_row
from robotime.processes import WorkerDied, worker_pool
from robotime.run.collect import collect_teacher_episodes
from robotime.run.datasets import dataset_dir
from robotime.run.loop import train
from robotime.run.sources import own_teacher
from robotime.run.names import check_names
from robotime.study.ray_points import run_on_ray
from robotime.study.report import load_result, mean_and_spread

# Any setting but the method and the seed (a study's axes of its own) and the layer sizes.
SWEEPABLE = tuple(name for name in SETTINGS if name not in ("method", "seed") and setting_kind(name) is not tuple)
STUDY_FILE = "study.json"
ENGINES = ("processes", "ray")  # what runs a study's points: a local process pool, or Ray tasks
# A method's share of teacher episodes when a study leaves --offline-fraction unset: all
# of the budget for the offline methods, none for the online ones, half for the mixed
# ones (the paper's figure 3).
OFFLINE_FRACTION_OF_DATA = {"D": 1.0, "B": 0.0, "D+B": 0.5, "scheduled": 0.5}


@dataclass(frozen=True)
class GridPoint:
    """One run of a study: its config, its run directory and its row (the method, with any
    presets: ``robotime.presets``)."""

    config: RunConfig
    out: Path
    row: str


def _point_dir(out: Path, method: str, param: str, value: Any, seed: int) -> Path:
    return out / method / f"{param}={value}" / f"s{seed}"


# The settings a run decides where it is built, from its teacher and method: the actor's first
# weights (robotime/run/warm_start.py) and the teacher's proposals (robotime/run/proposals.py).
DECIDED_AT_BUILD = ("actor_init", "teacher_proposals")


def _row_began(out: Path, row: str, param: str) -> dict[str, Any]:
    """The settings of ``DECIDED_AT_BUILD`` but the swept ``param`` as the row's stored points
    recorded them, so that a row that grows stays one thing whatever those decisions would be
    now; empty for a new row."""
    stored = [RunConfig.load(path) for path in sorted((out / row).glob("*=*/s*/config.json"))]
    began = {}
    for name in (n for n in DECIDED_AT_BUILD if n != param):
        recorded = {getattr(config, name) for config in stored}
        if len(recorded) > 1:
            raise ConfigError(f"the points of row {row!r} in {out} differ in {name} ({sorted(recorded, key=str)}): "
                              "move the points of one kind to a row of their own (a preset, say 'scratch', "
                              "'from-teacher', 'ibrl' or 'no-proposals')")
        if recorded:
            began[name] = recorded.pop()
    return began


def make_grid(base: dict[str, Any], methods: Sequence[str], param: str, values: Sequence[Any],
              seeds: Sequence[int], out: str | Path) -> list[GridPoint]:
    """Every (method, value, seed) point as a validated RunConfig; a method may be a row
    ``METHOD+PRESET...`` (``robotime.presets``), its presets over the shared settings;
    ``base`` holds the settings shared by all points; without an ``offline_fraction`` there each method gets
    its own (``OFFLINE_FRACTION_OF_DATA``), and without a ``dataset_cache`` the teacher data
    goes under ``out/datasets`` (studies begun before that keep the default cache). Writes
    ``study.json`` describing the study: a grid run
    into a directory that already holds a study with the same swept setting and base
    adds its methods, values and seeds to it (more seeds for some points, say), and a row's new
    points are built as its stored ones were (``_row_began``)."""
    if param not in SWEEPABLE:
        raise ConfigError(f"a study sweeps one of {SWEEPABLE}; got {param!r}")
    if param in base or "method" in base or "seed" in base:
        raise ConfigError(f"the base settings must not fix the swept {param!r}, the method or the seed")
    if not methods or not values or not seeds:
        raise ConfigError("a study needs at least one method, one value and one seed")
    out = Path(out)
    path = out / STUDY_FILE
    stored = json.loads(path.read_text()) if path.exists() else None
    if "dataset_cache" not in base and (stored is None or "dataset_cache" in stored["base"]):
        base = {**base, "dataset_cache": str(out / "datasets")}  # a study's teacher data stays under it

    def settings(row: str) -> dict[str, Any]:
        """The row's method and presets, over the shared settings, with its offline fraction."""
        method, preset = split_row(row)
        if param in preset:
            raise ConfigError(f"the study sweeps {param!r}, which row {row!r}'s presets set: sweep another setting "
                              "or leave that preset out")
        fraction = {} if "offline_fraction" in base or param == "offline_fraction" else {
            "offline_fraction": OFFLINE_FRACTION_OF_DATA[get_method(method).data]}
        return {**base, **fraction, **preset, "method": method}

    began = {row: _row_began(out, row, param) for row in methods}
    points = [GridPoint(RunConfig(**{**began[row], **settings(row)}, seed=s, **{param: v}),
                        _point_dir(out, row, param, v, s), row)
              for row in methods for v in values for s in seeds]
    for point in points:
        check_names(point.config)
    out.mkdir(parents=True, exist_ok=True)
    study = json.loads(json.dumps({"param": param, "values": list(values), "methods": list(methods),
                                   "seeds": list(seeds), "base": base}))
    if stored is not None:  # the study grows: its description is the union of every grid run into it
        if (stored["param"], stored["base"]) != (param, study["base"]):
            raise ConfigError(f"{out} holds a study of {stored['param']!r} with other shared settings "
                              f"({stored['base']}); give this grid another --out")
        study = {**study, **{k: stored[k] + [x for x in study[k] if x not in stored[k]]
                             for k in ("values", "methods", "seeds")}}
    path.write_text(json.dumps(study, indent=2))
    return points


def collect_datasets(configs: Iterable[RunConfig]) -> None:
    """Collect (or complete) each teacher dataset the configs need, once, before runs start,
    so that parallel runs never race to collect the same cache."""
    largest: dict[Path, RunConfig] = {}  # the runs of one store train on prefixes of its episodes
    for c in configs:
        if c.env or own_teacher(c.run):  # a run on an env or teacher of its own collects into its directory
            continue
        store_dir = dataset_dir(c)
        if c.n_offline and c.n_offline > (largest[store_dir].n_offline if store_dir in largest else 0):
            largest[store_dir] = c
    for store_dir, c in largest.items():
        collect_teacher_episodes(c.run, c.n_offline, store_dir)


def _train_quietly(config: RunConfig, out: str) -> dict:
    return train(config, out, show_progress=False)


def run_points(points: Sequence[GridPoint], workers: int = 1,
               on_result: Callable[[GridPoint, dict], None] | None = None, engine: str = "processes",
               ray_address: str | None = None) -> list[dict]:
    """Run every unfinished point, return all results in grid order: in ``workers``
    processes, or with ``engine="ray"`` as Ray tasks (``study.ray_points``: a local Ray of
    ``workers`` CPUs, or the cluster at ``ray_address``). Finished points are loaded, not
    re-run; interrupted ones resume from their directory. A worker that dies is
    ``WorkerDied``, naming its point."""
    if engine not in ENGINES:
        raise ConfigError(f"unknown study engine {engine!r}; choose one of {ENGINES}")
    collect_datasets(p.config for p in points)
    results: dict[int, dict] = {}
    todo = []
    for i, p in enumerate(points):
        if (p.out / "result.json").exists():
            results[i] = load_result(p.out)
        else:
            todo.append(i)
    if todo and engine == "ray":
        report = None if on_result is None else (lambda i, result: on_result(points[i], result))
        results.update(run_on_ray({i: (points[i].config, points[i].out) for i in todo}, workers, ray_address, report))
    elif todo:
        with worker_pool(workers) as pool:
            futures = {i: pool.submit(_train_quietly, points[i].config, str(points[i].out)) for i in todo}
            for i, fut in futures.items():
                try:
                    results[i] = fut.result()
                except BrokenProcessPool:
                    raise WorkerDied(f"a study worker died (killed, or out of memory) while {points[i].out} or a "
                                     "point beside it ran; run the same command again: finished points are kept, "
                                     "and interrupted ones resume with every episode they stored") from None
                if on_result is not None:
                    on_result(points[i], results[i])
    return [results[i] for i in range(len(points))]


def load_study(out: str | Path) -> tuple[dict, list[dict]]:
    """The study's description (values and seeds in order) and the results of its
    finished points, each with the swept value under ``"value"`` (read from the point's
    stored config) and its row under ``"method"`` (the method with any presets)."""
    out = Path(out)
    path = out / STUDY_FILE
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: {out} is not a study directory (make one with "
                                "'robotime study')")
    study = json.loads(path.read_text())
    study["values"], study["seeds"] = sorted(study["values"]), sorted(study["seeds"])  # a grown study appends
    param, results = study["param"], []
    for method in study["methods"]:
        for value in study["values"]:
            for seed in study["seeds"]:
                run_dir = _point_dir(out, method, param, value, seed)
                if (run_dir / "result.json").exists():
                    config = RunConfig.load(run_dir / "config.json")
                    results.append({**load_result(run_dir), "value": getattr(config, param), "method": method})
    return study, results


def _mean_of(rs: list[dict], field: str) -> float | None:
    """Mean of a result field over runs; None when a run lacks it (older results, or no student episodes)."""
    values = [r.get(field) for r in rs]
    return None if any(v is None for v in values) else mean_and_spread(values)[0]


def summarise(results: Iterable[dict], key: Callable[[dict], Any]) -> dict[Any, dict]:
    """Mean and standard deviation over seeds of the deployed controller's success
    (run/results.py) and of the mode controller's, and means of the other rates (the
    switch controller, sampled actions, with the teacher's proposals, red on blue at some step, the run's own student
    episodes, the teacher's by the deployed and the mode controller), per ``key(result)``."""
    groups: dict[Any, list[dict]] = {}
    for r in results:
        groups.setdefault(key(r), []).append(r)
    summary = {}
    for k, rs in groups.items():
        mean, std = mean_and_spread([r["final_success"] for r in rs])
        mode_mean, mode_std = mean_and_spread([r["final_mode_success"] for r in rs])
        walls = [r["wall_seconds"] for r in rs]
        summary[k] = {"deployed": sorted({r["deployed"] for r in rs}),
                      "success_mean": mean, "success_std": std, "seeds": [r["seed"] for r in rs],
                      "per_seed": [r["final_success"] for r in rs],
                      "mode_mean": mode_mean, "mode_std": mode_std,
                      "switch_mean": _mean_of(rs, "final_switch_success"),
                      "sampled_mean": _mean_of(rs, "final_sampled_success"),
                      "proposals_mean": _mean_of(rs, "final_proposals_success"),
                      "any_step_mean": _mean_of(rs, "final_any_step_success"),
                      "online_student_success_mean": _mean_of(rs, "online_student_success"),
                      "teacher_mean": _mean_of(rs, "teacher_success"),
                      "teacher_mode_mean": _mean_of(rs, "teacher_mode_success"),
                      "offline_fraction": rs[0]["offline_fraction"], "gradient_steps": rs[0]["gradient_steps"],
                      "wall_seconds_mean": mean_and_spread(walls)[0], "wall_seconds_range": [min(walls), max(walls)]}
    return summary


def _name_width(methods: Sequence[str]) -> int:
    """The width of a table's first column: its longest row name, and at least 14."""
    return max([14] + [len(m) + 1 for m in methods])


def _rows(methods: Sequence[str], values: Sequence[Any], widths: Sequence[int],
          cell: Callable[[str, Any], str | None], every_method: bool = False) -> list[str]:
    """One table row per method ("-" where it has no cell), leaving out the methods with
    no cell at all unless ``every_method``."""
    rows = []
    for method in methods:
        cells = [cell(method, v) for v in values]
        if every_method or any(c is not None for c in cells):
            rows.append(f"{method:{_name_width(methods)}s}" + "".join(("-" if c is None else c).rjust(w) for c, w in zip(cells, widths)))
    return rows


def sweep_table(study: dict, results: list[dict]) -> str:
    """Rows: methods; columns: the swept values; cells: mean ± sd of the deployed
    controller's success over the finished seeds (with the seed count), and each method's
    paired gap to the best method; then the same for the mode controller, the mean success
    of the same students with sampled actions, each point's gradient steps, and the teacher."""
    param, values, methods = study["param"], study["values"], study["methods"]
    summary = summarise(results, lambda r: (r["method"], r["value"]))
    widths = [max(18, len(f"{param}={v}") + 2) for v in values]

    def rate(mean_key: str, std_key: str, seeds: bool = False) -> Callable[[str, Any], str | None]:
        def cell(method: str, v: Any) -> str | None:
            s = summary.get((method, v))
            if s is None or s[mean_key] is None:
                return None
            return f"{100 * s[mean_key]:7.1f} ± {100 * s[std_key]:4.1f}%" + (f" ({len(s['seeds'])})" if seeds else "")
        return cell

    def gap(gaps: dict[str, dict]) -> Callable[[str, Any], str | None]:
        def cell(method: str, v: Any) -> str | None:
            g = gaps.get(f"{method} {param}={v}")
            if g is None or g["best"] == method:
                return None if g is None else "best"
            spread = "(1 seed)" if g["gap_se"] is None else f"± {100 * g['gap_se']:.1f}"
            return f"{100 * g['gap_mean']:+.1f} {spread}"
        return cell

    rows = [f"{'method':{_name_width(methods)}s}" + "".join(f"{param}={v}".rjust(w) for v, w in zip(values, widths))]
    deployed = "/".join(sorted({r["deployed"] for r in results}))
    rows += _rows(methods, values, widths, rate("success_mean", "success_std", seeds=True), every_method=True)
    rows.append(f"success of the deployed controller ({deployed}), minus the best method's at each value, paired "
                "over seeds (± standard error):")
    rows += _rows(methods, values, widths, gap(gaps_to_best(study, results)), every_method=True)
    rows += ["the mode controller (the paper's evaluation), mean ± sd over the seeds:"]
    rows += _rows(methods, values, widths, rate("mode_mean", "mode_std"))
    rows += ["its gap to the best method's, paired over seeds:"]
    rows += _rows(methods, values, widths, gap(gaps_to_best(study, results, "final_mode_success")))
    sampled = _rows(methods, values, widths, lambda m, v: None if summary.get((m, v), {}).get("sampled_mean") is None
                    else f"{100 * summary[(m, v)]['sampled_mean']:7.1f}%")
    if sampled:
        rows += ["the same students acting with sampled actions (mean over the seeds):"] + sampled
    proposing = _rows(methods, values, widths, lambda m, v: None if summary.get((m, v), {}).get("proposals_mean") is None
                      else f"{100 * summary[(m, v)]['proposals_mean']:7.1f}%")
    if proposing:
        rows += ["the same students with the teacher's proposals, the critic choosing (mean over the seeds):"] + proposing
    steps = _rows(methods, values, widths, lambda m, v: None if (m, v) not in summary
                  else f"{summary[(m, v)]['gradient_steps']:d}")
    rows += ["gradient steps of each point:"] + steps
    for label, by_seed in ((f"teacher ({deployed})", teacher_by_seed(results)),
                           ("teacher (mode)", teacher_by_seed(results, "teacher_mode_success"))):
        if by_seed:
            per_seed = ", ".join(f"{100 * t:.1f}% (seed {seed})" for seed, t in by_seed.items())
            rows.append(f"{label:14s}  {per_seed}, the teacher on each seed's evaluation episodes")
    return "\n".join(rows)


def gaps_to_best(study: dict, results: list[dict], field: str = "final_success") -> dict[str, dict]:
    """At each swept value, every method's success (``field``) minus the best method's
    (the highest mean), paired over the seeds both finished: the mean difference and its
    standard error (sd / sqrt(seeds); None from one seed), keyed ``"<method> <param>=<value>"``.
    Runs that lack ``field`` (older results) are left out."""
    by = {(r["method"], r["value"], r["seed"]): r[field] for r in results if r.get(field) is not None}
    means: dict[tuple[str, Any], list[float]] = {}
    for (m, v, _), x in by.items():
        means.setdefault((m, v), []).append(x)
    gaps = {}
    for v in study["values"]:
        ranked = [m for m in study["methods"] if (m, v) in means]
        if not ranked:
            continue
        best = max(ranked, key=lambda m: float(np.mean(means[(m, v)])))
        for m in ranked:
            seeds = [s for s in study["seeds"] if (m, v, s) in by and (best, v, s) in by]
            diff = [by[(m, v, s)] - by[(best, v, s)] for s in seeds]
            mean, sd = mean_and_spread(diff)
            gaps[f"{m} {study['param']}={v}"] = {"best": best, "seeds": seeds, "gap_mean": mean,
                                                 "gap_se": sd / len(diff) ** 0.5 if len(diff) > 1 else None}
    return gaps


def teacher_by_seed(results: Iterable[dict], field: str = "teacher_success") -> dict[int, float]:
    """The teacher's success (``field``) on each seed's evaluation episodes (the same for
    every point of a seed, whatever the method or the swept value)."""
    return {r["seed"]: r[field] for r in sorted(results, key=lambda r: r["seed"]) if r.get(field) is not None}


def plot_sweep(study: dict, results: list[dict], out: str | Path) -> None:
    """Success (mean ± sd over seeds) against the swept value, one line per method, with
    the teacher as a dashed line: the paper's figure 5 style; the deployed controller, and
    beside it the mode controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    param = study["param"]
    summary = summarise(results, lambda r: (r["method"], r["value"]))
    deployed = "/".join(sorted({r["deployed"] for r in results}))
    panels = [("success_mean", "success_std", "teacher_success", f"the deployed controller ({deployed})"),
              ("mode_mean", "mode_std", "teacher_mode_success", "the mode controller (the paper's evaluation)")]
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4), squeeze=False)
    base = study["base"]
    values = study["values"]
    numeric = all(isinstance(v, (int, float)) for v in values)  # else categories: student_previous_action
    for ax, (mean_key, std_key, teacher_key, title) in zip(axes[0], panels):
        for method in study["methods"]:
            xs = [v for v in values if (method, v) in summary and summary[(method, v)][mean_key] is not None]
            ax.errorbar(xs, [summary[(method, v)][mean_key] for v in xs],
                        yerr=[summary[(method, v)][std_key] for v in xs], marker="o", capsize=3, label=method)
        teacher = list(teacher_by_seed(results, teacher_key).values())
        if teacher:
            ax.axhline(mean_and_spread(teacher)[0], color="k", linestyle="--", label="teacher (mean over seeds)")
        if numeric and min(values) > 0 and max(values) >= 30 * min(values):  # temperatures, learning rates, bounds
            ax.set_xscale("log")
        ax.set_xlabel(param)
        ax.set_ylabel("success (mean ± sd over seeds)")
        ax.set_ylim(0, 1)
        source = ({"env": base["env"], "env_kwargs": json.loads(base.get("env_kwargs", "{}"))} if base.get("env")
                  else {"task": base.get("task", "ministack"), "triplet": base.get("triplet", "1")})
        ax.set_title(f"{describe_source(source)}, "
                     f"{base.get('teacher', 'generalization')} teacher: {title}", fontsize=9)
        ax.legend(fontsize=8)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)


def write_report(out: str | Path) -> str:
    """Regenerate ``table.txt``, ``summary.json`` and ``success_vs_<param>.png`` of a study
    from its stored results; returns the table."""
    out = Path(out)
    study, results = load_study(out)
    table = sweep_table(study, results)
    (out / "table.txt").write_text(table + "\n")
    summary = summarise(results, lambda r: f"{r['method']} {study['param']}={r['value']}")
    (out / "summary.json").write_text(json.dumps({
        "study": study, "summary": summary, "gap_to_best": gaps_to_best(study, results),
        "mode_gap_to_best": gaps_to_best(study, results, "final_mode_success")}, indent=2))
    plot_sweep(study, results, out / f"success_vs_{study['param']}.png")
    return table
