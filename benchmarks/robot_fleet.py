"""A fleet of 1, 2 and 4 paced robots feeding one learner (issue 35): the budget study's R-CRR
on ministack (triplet 1, the learned generalist teacher, batch 256, one gradient step per
student step, 100 evaluation episodes), each robot a Ray actor whose simulator steps at a
robot's control rate (``--control-hz``), so that robot time dominates the learner's time for
one robot. Each fleet collects its own teacher episodes (a dataset cache of its own) and then
the student's while the learner trains.

For each number of robots N: ``wall_s``, the run's training in wall-clock seconds (its start to
its last gradient step, from ``metrics.jsonl``; the final evaluation, the same work for every N,
is left out); ``robot_s``, the robot time of the budget (its steps times the control period, the
same for every N); ``learner_s``, the learner's time alone (gradient steps on the run's own
episodes, ``--learner-updates`` of them timed after the runs and scaled to the run's); and
``success``, the deployed controller's. The bounds a fleet can reach are robot_s / N and
learner_s; the goal: with 4 robots at most 0.3x the 1-robot wall time and at most 1.15x
max(robot_s / 4, learner_s), with success within the spread of the serial loop's over seeds
(``--serial-seeds``, unpaced runs of the same setting, untimed), and, with ``--fleet-seeds``,
the largest fleet's over seeds too (untimed, after the rest).

Results: ``<out>/summary.json`` (those four, keyed by N as a string, with the serial successes,
the ratios, each run's largest policy lag, its command and the machine's load before and after
it), ``<out>/wall_vs_robots.png``, and the runs (``robots<N>/``, with ``learner_s.json`` and
``load.json``, ``robots<N>-s<seed>/`` and ``serial-s<seed>/``). A point whose run finished is read again, not
rerun, and so is its learner's timing; one left unfinished must be deleted for a timing.

    python benchmarks/robot_fleet.py --serial-only   # the untimed serial runs first
    python benchmarks/robot_fleet.py                 # then the timed fleets, on a quiet machine
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from robotime.config import RunConfig
from robotime.study.report import mean_and_spread
from run_timing import learner_seconds, run_events, trained_seconds  # benchmarks/run_timing.py

# The budget study's R-CRR (benchmarks/results/generalist_budget), without evaluations during the run.
SETTING = dict(task="ministack", triplet="1", teacher="generalist", method="r-crr", offline_fraction=0.5,
               batch_size=256, updates_per_step=1.0)


def flags(settings: dict) -> list[str]:
    """``robotime train``'s options for ``settings`` (layer sizes joined by commas)."""
    out = []
    for name, value in settings.items():
        out += [f"--{name.replace('_', '-')}", ",".join(map(str, value)) if isinstance(value, tuple) else str(value)]
    return out


def train(settings: dict, out: Path) -> tuple[dict, list[str]]:
    """The result of ``robotime train`` with ``settings`` into ``out`` (run as its own process, so
    that no run inherits another's compiled programs or Ray), and the command."""
    command = [sys.executable, "-m", "robotime.cli", "train", *flags(settings), "--out", str(out)]
    if not (out / "result.json").exists():
        if out.exists():
            raise SystemExit(f"{out} holds an unfinished run: delete it (and its dataset cache "
                             f"{settings['dataset_cache']}) for a timing")
        subprocess.run(command, check=True, env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    return json.loads((out / "result.json").read_text()), command


def fleet(base: dict, robots: int, seed: int, hz: float, out: Path, run: Path) -> tuple[dict, list[str]]:
    """A run of ``base`` with seed ``seed`` on ``robots`` paced robots into ``run``, with a dataset
    cache of its own, so that its robots collect its teacher episodes."""
    cache = out / "datasets" / run.name
    cache.mkdir(parents=True, exist_ok=True)
    # The teacher's evaluation, the same episodes for every run of this seed, is computed once.
    for done in (out / "datasets" / "serial").glob(f"teacher-eval-*-s{seed}.json"):
        shutil.copy(done, cache / done.name)
    return train({**base, "seed": seed, "actors": robots, "control_hz": hz, "dataset_cache": str(cache)}, run)


def learner_time(run: Path, updates: int) -> float:
    """The learner's time alone for ``run``'s gradient steps: ``updates`` of them timed on its
    episodes (``run_timing.learner_seconds``) and scaled, timed once and kept in
    ``<run>/learner_s.json`` with the machine's load, so that a later call reads the same timing."""
    path = run / "learner_s.json"
    if not path.exists():
        per_step = learner_seconds(run, RunConfig.load(run / "config.json"), updates)
        path.write_text(json.dumps({"seconds_per_step": per_step, "updates_timed": updates,
                                    "load_average_1_5_15": list(os.getloadavg())}) + "\n")
    steps = json.loads((run / "result.json").read_text())["gradient_steps"]
    return json.loads(path.read_text())["seconds_per_step"] * steps


def largest_policy_lag(run: Path) -> int:
    """The most gradient steps a stored student episode's policy was behind the learner."""
    return max(e["policy_lag"] for e in run_events(run) if e["kind"] == "episode")


def halves(run: Path) -> dict[str, float]:
    """A run's training in two: from its start until the teacher data is whole and the learner
    ready (the robots' start-up included), and from there to its last gradient step."""
    (start,) = [e["wall_seconds"] for e in run_events(run) if e["kind"] == "start"]
    return {"teacher_s": start, "student_s": trained_seconds(run) - start}


def plot(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robots = [int(n) for n in summary["wall_s"]]
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.plot(robots, [summary["wall_s"][str(n)] for n in robots], "o-", label="wall time of the run's training")
    ax.plot(robots, [summary["robot_s"] / n for n in robots], "--", label="robot time / robots")
    ax.plot(robots, [summary["learner_s"][str(n)] for n in robots], ":", label="learner time alone")
    ax.plot(robots, [1.15 * max(summary["robot_s"] / n, summary["learner_s"][str(n)]) for n in robots], color="grey",
            lw=0.8, label="1.15 x the larger bound")
    ax.set_xscale("log", base=2)
    ax.set_xticks(robots, [str(n) for n in robots])
    ax.set_xlabel("robots (Ray actors)")
    ax.set_ylabel("seconds")
    ax.set_ylim(bottom=0)
    ax.set_title(f"R-CRR, {summary['budget']} episodes at {summary['control_hz']:g} Hz")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=int, default=96,
                        help="episodes (96: 48 teacher and 48 student episodes, in whole rounds of 1, 2 or 4 robots)")
    parser.add_argument("--control-hz", type=float, default=5.0,
                        help="the robots' control rate (5: 20 s an episode, against ministack's simulated 10 Hz; a "
                             "slow robot, beside the paper's 86 s, so that the fleet's start-up, paid once, is small "
                             "beside the robot time it divides)")
    parser.add_argument("--robots", type=int, nargs="+", default=[1, 2, 4], help="numbers of robots, run in this order")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--serial-seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--eval-episodes", type=int, default=100, help="the final evaluation's episodes")
    parser.add_argument("--learner-updates", type=int, default=1000, help="gradient steps timed for learner_s")
    parser.add_argument("--fleet-seeds", type=int, nargs="*", default=[],
                        help="more seeds of the largest fleet, for its success over seeds (untimed; after the rest)")
    parser.add_argument("--serial-only", action="store_true", help="run the untimed serial runs and stop")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/robot_fleet"))
    args = parser.parse_args()
    base = {**SETTING, "budget": args.budget, "eval_every": args.budget, "eval_episodes": args.eval_episodes}

    serial = {}
    for seed in args.serial_seeds:
        settings = {**base, "seed": seed, "dataset_cache": str(args.out / "datasets" / "serial")}
        serial[str(seed)] = train(settings, args.out / f"serial-s{seed}")[0]["final_success"]
    print(f"serial loop: success {serial} over seeds")
    if args.serial_only:
        return

    results, commands, load, runs = {}, {}, {}, {}
    for n in args.robots:
        runs[n] = args.out / f"robots{n}"
        record, before = runs[n] / "load.json", list(os.getloadavg())  # the load while the point ran, kept with it
        fresh = not (runs[n] / "result.json").exists()
        results[n], command = fleet(base, n, args.seed, args.control_hz, args.out, runs[n])
        if fresh:
            record.write_text(json.dumps({"before": before, "after": list(os.getloadavg())}) + "\n")
        load[str(n)] = json.loads(record.read_text())
        commands[str(n)] = shlex.join(command)
        print(f"{n} robots: {trained_seconds(runs[n]):.0f} s of training, success {results[n]['final_success']}")

    robots = sorted(args.robots)  # run in the order given, reported in ascending order
    robot_s = {results[n]["robot_seconds"] for n in robots}
    if len(robot_s) != 1:
        raise SystemExit(f"the runs' robot times differ: {robot_s}")
    (robot_s,) = robot_s
    learner_s = {str(n): learner_time(runs[n], args.learner_updates) for n in robots}
    wall_s = {str(n): trained_seconds(runs[n]) for n in robots}
    most = max(robots)  # the largest fleet's success over seeds, beside the serial loop's (untimed)
    over_seeds = {str(args.seed): results[most]["final_success"]}
    for seed in args.fleet_seeds:
        run = args.out / f"robots{most}-s{seed}"
        over_seeds[str(seed)] = fleet(base, most, seed, args.control_hz, args.out, run)[0]["final_success"]
    spread = [min(serial.values()), max(serial.values())]
    paired = [over_seeds[s] - serial[s] for s in over_seeds if s in serial]
    paired_mean, paired_sd = mean_and_spread(paired)
    fleet_mean = float(np.mean(list(over_seeds.values())))
    summary = {
        "wall_s": wall_s, "robot_s": robot_s, "learner_s": learner_s,
        "success": {str(n): results[n]["final_success"] for n in robots},
        "budget": args.budget, "control_hz": args.control_hz, "seed": args.seed,
        "deployed": results[robots[0]]["deployed"],
        "serial_success": serial, "serial_spread": spread, f"success_{most}_robots_over_seeds": over_seeds,
        "within_serial_spread": {str(n): spread[0] <= results[n]["final_success"] <= spread[1] for n in robots},
        f"success_{most}_robots_mean": fleet_mean, "serial_mean": float(np.mean(list(serial.values()))),
        f"mean_{most}_robots_within_serial_spread": spread[0] <= fleet_mean <= spread[1],
        # the fleet's success minus the serial loop's, seed by seed: mean and its standard error
        f"paired_difference_{most}_robots": {
            "per_seed": paired, "mean": paired_mean,
            "standard_error": paired_sd / len(paired) ** 0.5 if len(paired) > 1 else None},
        "wall_over_bound": {str(n): wall_s[str(n)] / max(robot_s / n, learner_s[str(n)]) for n in robots},
        "wall_over_one_robot": {str(n): wall_s[str(n)] / wall_s["1"] for n in robots} if "1" in wall_s else None,
        "gradient_steps": {str(n): results[n]["gradient_steps"] for n in robots},
        "policy_lag_max": {str(n): largest_policy_lag(runs[n]) for n in robots},
        "halves": {str(n): halves(runs[n]) for n in robots},
        "cpus": os.cpu_count(), "load_average_1_5_15": load,
        "commands": commands,
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    plot(summary, args.out / "wall_vs_robots.png")
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
