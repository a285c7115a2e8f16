"""Evaluation of a deterministic policy: success rate with a 95 % confidence interval."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import gymnasium as gym
import numpy as np

from robotime.progress import progress_bar

Policy = Callable[[dict[str, np.ndarray]], np.ndarray]
EVAL_SEED_OFFSET = 10_000_000  # evaluation episodes never share seeds with collection


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95 % for z = 1.96)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (float(max(0.0, centre - half)), float(min(1.0, centre + half)))


@dataclass(frozen=True)
class EvalResult:
    success: float
    ci95: tuple[float, float]
    any_step_success: float
    episodes: int

    def as_dict(self) -> dict:
        return {"success": self.success, "ci95": list(self.ci95),
                "any_step_success": self.any_step_success, "episodes": self.episodes}


def evaluate(env: gym.Env, policy: Policy, episodes: int, seed: int = 0,
             description: str = "evaluate", show_progress: bool = True) -> EvalResult:
    """Run ``episodes`` episodes; success = sparse reward 1 at the final step."""
    final, anywhere = [], []
    with progress_bar(show_progress) as bar:
        task = bar.add_task(description, total=episodes)
        for ep in range(episodes):
            obs, _ = env.reset(seed=EVAL_SEED_OFFSET + seed * 100_003 + ep)
            done, hit, info = False, False, {}
            while not done:
                obs, _, terminated, truncated, info = env.step(policy(obs))
                hit |= bool(info["success"])
                done = terminated or truncated
            final.append(bool(info["success"]))
            anywhere.append(hit)
            bar.update(task, advance=1, description=f"{description} success {np.mean(final):.2f}")
    k = int(np.sum(final))
    return EvalResult(k / episodes, wilson_interval(k, episodes), float(np.mean(anywhere)), episodes)
