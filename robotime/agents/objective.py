"""The general exponential-weighted objective, paper Eq. (eqw), as pure array functions.

    J(pi_theta; pi_prior) = E_{s ~ D, a ~ pi_prior}[ w(s, a) log pi_theta(a | s) ]

estimated with ``N`` prior samples per state: ``prior_actions (B, N, action_dims)`` with
Q-values ``q_prior (B, N)``. A method chooses the data D, the prior and the weight
rule ``w``:

- ``"one"``: w = 1 (BC, DAgger: plain log-likelihood of the prior's actions).
- ``"advantage"``: w = min(exp(A / eta), max_weight) with
  A(s, a) = Q(s, a) - mean_j Q(s, a_j), a_j ~ pi_current (Eq. (crr); CRR of Wang et
  al. 2020 with exponential weights and the mean advantage estimator; CRR clips the
  weight at 20 so that one over-estimated action cannot dominate the batch).
- ``"softmax"``: w = exp(Q / eta - Z), Z = log mean_j exp(Q(s, a_j) / eta) over the N
  prior samples of the same state (Eqs. (mpo), (eqw)): ``N * softmax_j(Q / eta)``.
  The weights of each state average to one, so the estimate is a per-state weighted
  mean of log-likelihoods.

The loss is the negated estimate, averaged over states and samples; weights are
treated as constants (no gradient flows into the critic through them).
"""

from __future__ import annotations

from typing import Literal, Mapping

import jax
import jax.numpy as jnp

from robotime import distributions

Array = jax.Array
WeightRule = Literal["one", "advantage", "softmax"]
WEIGHT_RULES: tuple[str, ...] = ("one", "advantage", "softmax")


def softmax_weights(q_prior: Array, temperature: Array | float) -> Array:
    """exp(Q/eta - Z) with Z = log mean_j exp(Q_j/eta) over the last axis (Eq. eqw / mpo)."""
    n = q_prior.shape[-1]
    return n * jax.nn.softmax(q_prior / temperature, axis=-1)


def advantage_weights(
    q_prior: Array, q_current: Array, temperature: Array | float, max_weight: float
) -> Array:
    """min(exp(A/eta), max_weight), A = Q(s, a) - mean_j Q(s, a_j), a_j ~ pi_current (Eq. crr).

    ``q_prior (B, N)`` are the Q-values of the actions to weight, ``q_current (B, M)``
    those of M samples of the current policy at the same states.
    """
    advantage = q_prior - jnp.mean(q_current, axis=-1, keepdims=True)
    return jnp.minimum(jnp.exp(advantage / temperature), max_weight)


def eqw_weights(
    rule: WeightRule,
    q_prior: Array,
    temperature: Array | float = 1.0,
    q_current: Array | None = None,
    max_weight: float = 20.0,
) -> Array:
    """The weights w(s, a_j) of Eq. (eqw) for ``q_prior (B, N)`` under ``rule``."""
    if rule == "one":
        return jnp.ones_like(q_prior)
    if rule == "softmax":
        return softmax_weights(q_prior, temperature)
    if rule == "advantage":
        if q_current is None:
            raise ValueError("the 'advantage' weight rule needs q_current, Q-values of current-policy samples")
        return advantage_weights(q_prior, q_current, temperature, max_weight)
    raise ValueError(f"unknown weight rule {rule!r}; expected one of {WEIGHT_RULES}")


def eqw_loss(policy: Mapping[str, Array], prior_actions: Array, weights: Array) -> Array:
    """Negated Monte Carlo estimate of Eq. (eqw): -mean_{s, j} w(s, a_j) log pi(a_j | s).

    ``policy``: the current policy's distribution parameters at the states, ``(B, .)``;
    ``prior_actions (B, N, action_dims)``; ``weights (B, N)`` (gradient stopped here).
    """
    per_sample = {k: v[:, None] for k, v in policy.items()}
    log_probs = distributions.log_prob(per_sample, prior_actions, xp=jnp)
    return -jnp.mean(jax.lax.stop_gradient(weights) * log_probs)
