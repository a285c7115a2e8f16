"""How a ministack controller's episodes end: stacked at the last step, never stacked, or
stacked at some step and lost by the last.

Plays a teacher's deployed controller (``--teacher NAME --triplet T``) or a trained run's
(``--run RUN``, on its own triplet) on the evaluation episodes of ``--seed`` and sorts every
episode that stacked and lost it by what happened at the first step after its last stacked
step: red on the tray (it toppled off blue), red beyond the stack's x-y tolerance while still
off the tray (it slid to blue's edge), red touched by the gripper (taken or pushed off), or
none of those. For each kind it gives the steps stacked and red's x-y distance from blue's
centre at the end. Prints one JSON line and writes it to ``--out``.

    python research/diagnostics/stack_loss.py --teacher generalist --triplet 2 --out loss.json
    python research/diagnostics/stack_loss.py --run RUN --out loss.json
"""

from __future__ import annotations

import argparse
import json
import os
from collections import defaultdict
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from robotime.gripper import DeterministicController
from robotime.policy import load_policy
from robotime.run.evaluate import eval_seed
from robotime.tasks.ministack.rewards import XY_TOLERANCE
from robotime.tasks.registry import make_env
from robotime.teachers.registry import make_teacher

KINDS = ("toppled onto the tray", "slid beyond the tolerance", "moved by the gripper", "other")


def step_record(env, info: dict) -> dict[str, object]:
    """Whether red was stacked after one step, and the parts of the stack's definition."""
    sim = env.unwrapped
    contacts, poses = sim.contacts(), sim.object_poses()
    return {"stacked": bool(info["success"]), "red_gripper": contacts.touching("red", "gripper"),
            "red_tray": contacts.touching("red", "tray"),
            "xy": float(np.linalg.norm(poses[0, :2] - poses[2, :2]))}


def episode_trace(env, controller, reset_seed: int) -> list[dict[str, object]]:
    """The record of every step of one episode from ``reset_seed``."""
    obs, _ = env.reset(seed=reset_seed)
    controller.reset()
    trace, done = [], False
    while not done:
        obs, _, terminated, truncated, info = env.step(controller(obs))
        trace.append(step_record(env, info))
        done = terminated or truncated
    return trace


def loss_kind(after: dict[str, object]) -> str:
    """What moved red off the stack, from the first step after it was last stacked."""
    if after["red_gripper"]:
        return KINDS[2]
    if after["red_tray"]:
        return KINDS[0]
    return KINDS[1] if after["xy"] > XY_TOLERANCE else KINDS[3]


def summarise(traces: list[list[dict[str, object]]]) -> dict[str, object]:
    """Counts of the endings, and for each kind of loss its steps stacked and final x-y distance."""
    ends: dict[str, list] = defaultdict(list)
    for trace in traces:
        stacked = [i for i, step in enumerate(trace) if step["stacked"]]
        if trace[-1]["stacked"]:
            ends["success"].append(trace)
        elif not stacked:
            ends["never stacked"].append(trace)
        else:
            ends[loss_kind(trace[stacked[-1] + 1])].append(trace)
    lost = {kind: {"episodes": len(ends[kind]),
                   "steps_stacked_median": float(np.median([sum(s["stacked"] for s in t) for t in ends[kind]])),
                   "final_xy_cm_median": round(100 * float(np.median([t[-1]["xy"] for t in ends[kind]])), 2)}
            for kind in KINDS if ends[kind]}
    return {"episodes": len(traces), "success": len(ends["success"]) / len(traces),
            "any_step_success": 1 - len(ends["never stacked"]) / len(traces),
            "never_stacked": len(ends["never stacked"]), "lost": lost,
            "xy_tolerance_cm": 100 * XY_TOLERANCE}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--teacher", help="a ministack teacher (robotime teacher-eval's names)")
    source.add_argument("--run", help="a trained ministack run directory")
    parser.add_argument("--triplet", default="2", help="the teacher's triplet (a run plays its own)")
    parser.add_argument("--gripper", default="switch", choices=("switch", "argmax"))
    parser.add_argument("--seed", type=int, default=0, help="whose evaluation episodes")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    if args.run:
        triplet = str(json.loads((Path(args.run) / "config.json").read_text())["run"]["triplet"])
        controller = load_policy(args.run).controller(args.gripper)
    else:
        triplet = args.triplet
        controller = DeterministicController(make_teacher("ministack", args.teacher, triplet), args.gripper)
    env = make_env("ministack", triplet)
    traces = [episode_trace(env, controller, eval_seed(args.seed, i)) for i in range(args.episodes)]
    row = {"source": args.run or args.teacher, "triplet": triplet, "gripper": args.gripper, "seed": args.seed,
           **summarise(traces)}
    print(json.dumps(row))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(row, indent=1) + "\n")


if __name__ == "__main__":
    main()
