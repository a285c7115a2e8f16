"""Does a student beat the teacher once its state holds where red sits on blue?

On ministack triplet 2 the generalization teacher fails by where it lets red go: red's
distance from blue's centre line decides the outcome (``research/diagnostics/placement_credit.py``),
and neither the critics nor a supervised fit find that distance in the students' state
(``research/diagnostics/placement_fit.py``). This benchmark hands it over: the environment is
wrapped so that every observation also holds red's x-y position in blue's frame (key
``red_in_blue_frame``, which the state student then sees), and a method trains on it
with the β ablation's settings through the Python API (the run's teacher episodes and
evaluations stay in its directory). Prints the run's result and writes
``<out>/placement_feature.json``.

    python research/diagnostics/placement_feature.py --method r-crr --seed 0 --out research/results/placement_feature/r-crr-s0
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np

from placement_fit import BLUE_FRAME_KEY, red_in_blue_frame  # beside this script
from teacher_variant import SUMMARY_KEYS, train_variant
from robotime.tasks.registry import make_env
from robotime.teachers import scripted


class WithRedInBlueFrame(gym.ObservationWrapper):
    """Adds red's x-y position in blue's frame (m) to every observation."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = gym.spaces.Dict(
            {**env.observation_space.spaces, BLUE_FRAME_KEY: gym.spaces.Box(-1.0, 1.0, (2,), np.float32)})

    def observation(self, observation: dict) -> dict:
        return {**observation, BLUE_FRAME_KEY: red_in_blue_frame(observation)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--method", default="r-crr")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--budget", type=int, default=300)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    teacher = scripted.ScriptedTeacher("generalization")
    env = WithRedInBlueFrame(make_env("ministack", "2", obs_mode="state", reward="sparse"))
    result = train_variant(teacher, args.method, args.seed, args.budget, args.out, env=env)
    summary = {"feature": BLUE_FRAME_KEY, "method": args.method, "seed": args.seed, "budget": args.budget,
               **{k: result[k] for k in SUMMARY_KEYS}}
    (args.out / "placement_feature.json").write_text(json.dumps(summary, indent=2))
    print(f"wrote {args.out / 'placement_feature.json'}")


if __name__ == "__main__":
    main()
