"""Categorical n-step TD learning for the distributional critic, and its target network.

The replay hands over n-step quantities per transition (robotime/data/replay.py):
``returns`` R = sum_{i<m} gamma^i r_{t+i} and ``bootstrap_discount``
g = gamma^m * prod(discounts) (0 after a terminal), so the distributional target is

    Z_target = R + g * Z'(s_{t+m}, a'),  a' ~ pi_current(. | s_{t+m}),

with Z' from the target critic, projected onto the support (Bellemare et al. 2017,
``rlax.categorical_l2_project``), and the loss is the cross-entropy of the online
critic's logits to the projected target.

Next action: ``num_next_action_samples`` actions are drawn from the current policy at s_{t+m}
and the target distribution is the mixture (mean of probabilities) of the target
critic's distributions at those actions: a Monte Carlo estimate of
E_{a' ~ pi}[Z'(s', a')], i.e. the return distribution of the current policy, with
less variance than a single sample. The projection is linear in the probabilities,
so projecting the mixture equals mixing the projections.

With ``next_action="mode"`` the target bootstraps with the policy's mode a' = mode pi(. | s_{t+m})
instead: the critic then values the deterministic policy that is evaluated and deployed,
not the sampled one the student acts with online (a sampled policy that hesitates moves
on by chance, so to its critic waiting costs little).

Target network: Polyak averaging ``target <- (1 - tau) target + tau online`` each step,
or a periodic copy every ``period`` steps (``CriticConfig.target_update``).
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from typing import Literal

import jax
import jax.numpy as jnp
import optax
import rlax

Array = jax.Array
NEXT_ACTIONS = ("sampled", "mode")


@dataclass(frozen=True)
class CriticConfig:
    """Critic learning: next-action samples M and the target-network update rule.

    ``next_action``: "sampled" (the paper's: M actions drawn from pi at s_{t+m}) or "mode"
    (the deterministic policy's action there; M is then unused).
    Defaults: M = 4; Polyak averaging with tau = 0.005 (a ~200-step time constant);
    ``period`` applies when ``target_update == "periodic"``.
    """

    num_next_action_samples: int = 4
    next_action: Literal["sampled", "mode"] = "sampled"
    target_update: Literal["polyak", "periodic"] = "polyak"
    tau: float = 0.005
    period: int = 100

    def __post_init__(self) -> None:
        if self.num_next_action_samples < 1:
            raise ValueError(f"num_next_action_samples must be >= 1; got {self.num_next_action_samples}")
        if self.next_action not in NEXT_ACTIONS:
            raise ValueError(f"next_action must be one of {NEXT_ACTIONS}; got {self.next_action!r}")
        if self.target_update not in ("polyak", "periodic"):
            raise ValueError(f"target_update must be 'polyak' or 'periodic'; got {self.target_update!r}")
        if self.target_update == "polyak" and not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1]; got {self.tau}")
        if self.target_update == "periodic" and self.period < 1:
            raise ValueError(f"period must be >= 1; got {self.period}")


def return_support(reward_min: float, reward_max: float, discount: float) -> tuple[float, float]:
    """The smallest [v_min, v_max] holding every discounted return sum_{i<m} gamma^i r_i of
    rewards r_i in [reward_min, reward_max], for any episode length m (an episode may end at
    any step): [min(reward_min, 0), max(reward_max, 0)] / (1 - gamma).

    Worked in the decimals the numbers print as, so 1 / (1 - 0.99) is 100, not the float
    quotient 99.99999999999991: a run's stored support then matches the derived one on resume."""
    scale = 1 / (1 - _decimal(discount))
    return float(min(_decimal(reward_min), 0) * scale), float(max(_decimal(reward_max), 0) * scale)


def _decimal(x: float) -> Fraction:
    """The exact value of the shortest decimal that prints as ``x`` (0.99 -> 99/100)."""
    return Fraction(repr(float(x)))


def mixture_probs(logits: Array) -> Array:
    """Probabilities of the equal-weight mixture of categoricals: ``(..., M, A) -> (..., A)``."""
    return jnp.mean(jax.nn.softmax(logits, axis=-1), axis=-2)


def n_step_target(atoms: Array, returns: Array, bootstrap_discount: Array, next_probs: Array) -> Array:
    """Projected n-step distributional target: probs of R + g Z' on ``atoms``.

    ``atoms (A,)``, ``returns (B,)``, ``bootstrap_discount (B,)``, ``next_probs (B, A)``
    -> ``(B, A)``. Target atoms falling outside [v_min, v_max] are clipped to the ends.
    """
    target_atoms = returns[:, None] + bootstrap_discount[:, None] * atoms[None, :]
    project = jax.vmap(rlax.categorical_l2_project, in_axes=(0, 0, None))
    return project(target_atoms, next_probs, atoms)


def clipped_target_mass(atoms: Array, returns: Array, bootstrap_discount: Array, next_probs: Array) -> Array:
    """The share of each n-step target's probability mass that falls outside the support
    [v_min, v_max] and is clipped to its ends (``n_step_target``): ``(B,)``."""
    target_atoms = returns[:, None] + bootstrap_discount[:, None] * atoms[None, :]
    outside = (target_atoms < atoms[0]) | (target_atoms > atoms[-1])
    return jnp.sum(next_probs * outside, axis=-1)


def categorical_td_loss(
    atoms: Array, q_logits: Array, returns: Array, bootstrap_discount: Array, next_probs: Array
) -> Array:
    """Per-transition n-step categorical TD loss (cross-entropy to the projected target).

    ``q_logits (B, A)`` of the online critic at (s_t, a_t); ``next_probs (B, A)``, the
    target distribution at s_{t+m} (``mixture_probs`` of the target critic over next actions).
    """
    target = n_step_target(atoms, returns, bootstrap_discount, next_probs)
    return optax.softmax_cross_entropy(q_logits, jax.lax.stop_gradient(target))


def update_target(online: optax.Params, target: optax.Params, step: Array, config: CriticConfig) -> optax.Params:
    """New target parameters after optimisation step ``step`` (1-based)."""
    if config.target_update == "polyak":
        return optax.incremental_update(online, target, config.tau)
    return optax.periodic_update(online, target, step, config.period)
