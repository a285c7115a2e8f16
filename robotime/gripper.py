"""How a deterministic policy decides its gripper command: the paper's argmax, or the
switch rule, which cannot wait for ever.

The argmax closes the gripper only where p(close) > 1/2. Where a trained student's
p(close) sits at 0.3 at the state where it should close, its arm at rest, the argmax
policy stands there for good; the sampled policy, the one its critic values, closes
within a few steps (research/findings.md, "Where R-CRR's arm stops" and "A gripper that
cannot wait for ever").

The switch rule keeps the arm at its mode and changes the gripper command when the
probability of changing, summed over the steps since the last change, reaches one: after
1/p steps at a constant change probability p, the mean wait of the sampled gripper; at
once where a change is more likely than not, as the argmax does. It is deterministic and
needs one episode's memory (the command and the running sum), so it is a controller with
``reset()``, not a function of the observation. Without a gripper (``ActionLayout``) both
rules are the mode.
"""

from __future__ import annotations

from typing import Callable, Mapping

import numpy as np

from robotime.distributions import ActionDistribution, gripper_probs
from robotime.spaces import batch_obs

GRIPPER_RULES = ("argmax", "switch")
OPEN = 0.0  # every episode starts with the gripper open


def check_gripper_rule(rule: str) -> str:
    if rule not in GRIPPER_RULES:
        raise ValueError(f"unknown gripper rule {rule!r}; choose one of {GRIPPER_RULES}")
    return rule


def switch_step(p_close: float, command: float, summed: float) -> tuple[float, float]:
    """One step of the switch rule: (the gripper command now, the summed change probability)."""
    p_change = p_close if command == OPEN else 1.0 - p_close
    summed += p_change
    if p_change > 0.5 or summed >= 1.0:
        return 1.0 - command, 0.0
    return command, summed


class DeterministicController:
    """A policy's deterministic actions over one episode at a time: the arm at its mode,
    the gripper by ``rule``. ``distribution`` maps a batch of observations to
    ``ActionDistribution``s (a teacher, a ``Policy``); call ``reset()`` when an episode
    starts (``robotime.run.evaluate`` does). ``to_env`` maps the action into the
    environment's bounds (``Policy``)."""

    def __init__(self, distribution: Callable[[Mapping[str, np.ndarray]], ActionDistribution],
                 rule: str = "argmax", to_env: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        self.distribution, self.rule = distribution, check_gripper_rule(rule)
        self.to_env = to_env or (lambda action: action)
        self.reset()

    def reset(self) -> None:
        self.command, self.summed = OPEN, 0.0

    def __call__(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """The action at one (unbatched) observation."""
        dist = self.distribution(batch_obs(obs))
        action = dist.mode()[0]
        if self.rule == "switch" and dist.layout.gripper:
            p_close = float(gripper_probs(dist.params())[0, 1])
            self.command, self.summed = switch_step(p_close, self.command, self.summed)
            action[dist.layout.arm_dims] = self.command
        return self.to_env(action)
