"""robotime on a task from another suite: Gymnasium-Robotics' FetchReach-v4, a 7-joint Fetch arm
moved by 3 Cartesian velocities and a gripper command (4 continuous dimensions), with goals in
its observation. The teacher is a proportional controller of one line.

Fetch reports success as ``info["is_success"]`` and its reward is -1 until the goal is reached
(0 after), as the environment contract reads them (README, "The environment contract"); it
declares no reward bounds, so the run gives the critic's support itself. Needs the
``examples`` extra, which the README's set-up installs.

    python examples/fetch_reach.py --method r-crr --budget 100 --out runs/fetch-reach
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import gymnasium as gym
import gymnasium_robotics
import numpy as np

from robotime.config import RunConfig
from robotime.distributions import ActionDistribution
from robotime.run.loop import train

gym.register_envs(gymnasium_robotics)


def toward_the_goal(obs: dict[str, np.ndarray], gain: float = 10.0) -> ActionDistribution:
    """Move the gripper toward the goal in proportion to the distance, the gripper idle."""
    move = np.clip(gain * (obs["desired_goal"] - obs["achieved_goal"]), -1.0, 1.0)
    mean = np.concatenate([move, np.zeros_like(move[:, :1])], -1).astype(np.float32)
    return ActionDistribution(mean, np.full_like(mean, 0.2), np.zeros((len(mean), 0), np.float32))


def run(out: str | Path, **config: Any) -> dict[str, Any]:
    """One robotime run on FetchReach-v4 with the proportional teacher; its result. Returns
    lie in [-1 / (1 - discount), 0]: the critic's support is [-100, 0] at 0.99."""
    config = RunConfig(**{"method": "r-crr", "budget": 100, "offline_fraction": 0.5, "critic_v_min": -100.0,
                          "critic_v_max": 0.0, **config})
    return train(config, out, env=gym.make("FetchReach-v4"), teacher=toward_the_goal,
                 eval_env=gym.make("FetchReach-v4"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--method", default="r-crr")
    parser.add_argument("--budget", type=int, default=100)
    parser.add_argument("--offline-fraction", type=float, default=0.5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/fetch-reach")
    args = parser.parse_args()
    result = run(args.out, method=args.method, budget=args.budget, offline_fraction=args.offline_fraction,
                 seed=args.seed)
    print(f"{args.method} on FetchReach-v4: success {100 * result['final_success']:.0f} % against the teacher's "
          f"{100 * result['teacher_success']:.0f} %, {result['episodes_used']} episodes; results in {args.out}")


if __name__ == "__main__":
    main()
