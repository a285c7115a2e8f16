"""robotime on a task it does not ship: Gymnasium's MuJoCo Reacher-v5, a two-joint arm with two
continuous torques and no gripper, taught by a Jacobian-transpose controller of a few lines.

Reacher-v5 has no success signal and no reward bounds; the wrapper below gives both, as the
environment contract asks (README, "The environment contract"). Needs the ``examples`` extra
(Gymnasium's MuJoCo tasks read ``imageio``), which the README's set-up installs.

    python examples/gymnasium_reacher.py --method r-crr --budget 200 --out runs/reacher
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from robotime.config import RunConfig
from robotime.distributions import ActionDistribution
from robotime.run.loop import train

REACHED = 0.05  # success: the fingertip within 5 cm of the target at the episode's last step
LINKS = (0.1, 0.11)  # the arm's link lengths (Gymnasium's reacher.xml)


class ReacherTask(gym.Wrapper):
    """Reacher-v5 with ``info["success"]`` and its reward's bounds per step: minus the distance
    to the target (at most 0.42) minus the squared torques (at most 2)."""

    reward_range = (-2.5, 0.0)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, "success": bool(np.linalg.norm(obs[8:10]) < REACHED)}


def jacobian_teacher(obs: dict[str, np.ndarray], gain: float = 50.0, damping: float = 0.1) -> ActionDistribution:
    """Torques gain * J^T (target - fingertip) - damping * joint velocities, for a batch of
    Reacher observations (cos q, sin q, target, q velocities, fingertip - target)."""
    s = obs["state"]
    cos1, cos2, sin1, sin2 = s[:, 0], s[:, 1], s[:, 2], s[:, 3]
    cos12, sin12 = cos1 * cos2 - sin1 * sin2, sin1 * cos2 + cos1 * sin2
    ex, ey = -s[:, 8], -s[:, 9]
    torque1 = (-LINKS[0] * sin1 - LINKS[1] * sin12) * ex + (LINKS[0] * cos1 + LINKS[1] * cos12) * ey
    torque2 = -LINKS[1] * sin12 * ex + LINKS[1] * cos12 * ey
    mean = np.clip(gain * np.stack([torque1, torque2], -1) - damping * s[:, 6:8], -1.0, 1.0).astype(np.float32)
    return ActionDistribution(mean, np.full_like(mean, 0.1), np.zeros((len(s), 0), np.float32))


def run(out: str | Path, **config: Any) -> dict[str, Any]:
    """One robotime run on Reacher-v5 with the Jacobian-transpose teacher; its result."""
    config = RunConfig(**{"method": "r-crr", "budget": 200, "offline_fraction": 0.5, **config})
    return train(config, out, env=ReacherTask(gym.make("Reacher-v5")), teacher=jacobian_teacher,
                 eval_env=ReacherTask(gym.make("Reacher-v5")))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--method", default="r-crr")
    parser.add_argument("--budget", type=int, default=200)
    parser.add_argument("--offline-fraction", type=float, default=0.5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/reacher")
    args = parser.parse_args()
    result = run(args.out, method=args.method, budget=args.budget, offline_fraction=args.offline_fraction,
                 seed=args.seed)
    print(f"{args.method} on Reacher-v5: success {100 * result['final_success']:.0f} % against the teacher's "
          f"{100 * result['teacher_success']:.0f} %, {result['episodes_used']} episodes; results in {args.out}")


if __name__ == "__main__":
    main()
