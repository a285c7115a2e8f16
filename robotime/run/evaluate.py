"""Evaluation of a deterministic policy: success rate with a 95 % confidence interval."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator, Sequence

import gymnasium as gym
import numpy as np

from robotime.processes import worker_pool
from robotime.progress import progress_bar

# What an evaluation acts with: one observation to one action (gripper.DeterministicController,
# run.student.ProposalController). Not the class robotime.policy.Policy, which gives distributions.
Controller = Callable[[dict[str, np.ndarray]], np.ndarray]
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


def eval_seed(seed: int, episode: int) -> int:
    """The reset seed of evaluation episode ``episode`` under evaluation seed ``seed``."""
    return EVAL_SEED_OFFSET + seed * 100_003 + episode


def episode_outcome(env: gym.Env, policy: Controller, reset_seed: int) -> tuple[bool, bool]:
    """One episode: (success at the final step, success at any step). A policy with a
    ``reset()`` (one that remembers within an episode) is reset first."""
    obs, _ = env.reset(seed=reset_seed)
    if hasattr(policy, "reset"):
        policy.reset()
    done, hit, info = False, False, {}
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        hit |= bool(info["success"])
        done = terminated or truncated
    return bool(info["success"]), hit


def summarise_outcomes(outcomes: list[tuple[bool, bool]]) -> EvalResult:
    """Success (final step) with its Wilson interval, and success at any step."""
    k = sum(final for final, _ in outcomes)
    n = len(outcomes)
    return EvalResult(k / n, wilson_interval(k, n), float(np.mean([hit for _, hit in outcomes])), n)


def _tally(outcomes: Iterable[tuple[bool, bool]], episodes: int, description: str,
           show_progress: bool) -> EvalResult:
    """Collect episode outcomes as they come, with a progress bar of the success so far."""
    done: list[tuple[bool, bool]] = []
    with progress_bar(show_progress) as bar:
        task = bar.add_task(description, total=episodes)
        for outcome in outcomes:
            done.append(outcome)
            success = np.mean([final for final, _ in done])
            bar.update(task, advance=1, description=f"{description} success {success:.2f}")
    return summarise_outcomes(done)


def evaluate(env: gym.Env, policy: Controller, episodes: int, seed: int = 0,
             description: str = "evaluate", show_progress: bool = True) -> EvalResult:
    """Run ``episodes`` episodes; success = sparse reward 1 at the final step."""
    outcomes = (episode_outcome(env, policy, eval_seed(seed, ep)) for ep in range(episodes))
    return _tally(outcomes, episodes, description, show_progress)


_worker: dict[str, Any] = {}


def _init_worker(factory: Callable[[], tuple[gym.Env, Controller]]) -> None:
    _worker["env"], _worker["policy"] = factory()


def _worker_episode(reset_seed: int) -> tuple[int, bool, bool]:
    return (reset_seed, *episode_outcome(_worker["env"], _worker["policy"], reset_seed))


def outcomes_in_parallel(factory: Callable[[], tuple[gym.Env, Controller]], reset_seeds: Sequence[int],
                         workers: int) -> Iterator[tuple[int, bool, bool]]:
    """(reset seed, success at the final step, success at any step) of one episode per
    seed, in seed order, from ``workers`` processes that each build their environment
    and policy once with ``factory`` (a picklable callable, e.g. a ``functools.partial``
    of a module-level function)."""
    with worker_pool(workers, _init_worker, (factory,)) as pool:
        yield from pool.map(_worker_episode, reset_seeds)


def evaluate_in_parallel(factory: Callable[[], tuple[gym.Env, Controller]], episodes: int, seed: int = 0,
                         workers: int = 2, description: str = "evaluate", show_progress: bool = True) -> EvalResult:
    """``evaluate`` on ``workers`` processes (see ``outcomes_in_parallel``): the same
    episodes, the same result."""
    seeds = [eval_seed(seed, ep) for ep in range(episodes)]
    outcomes = ((final, hit) for _, final, hit in outcomes_in_parallel(factory, seeds, workers))
    return _tally(outcomes, episodes, description, show_progress)
