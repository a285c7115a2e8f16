"""Categorical n-step TD learning for the distributional critic, and its target network.

The replay hands over n-step quantities per transition (robotime/data/replay.py):
``returns`` R = sum_{i<m} gamma^i r_{t+i} and ``bootstrap_discount``
g = gamma^m * prod(discounts) (0 after a terminal), so the distributional target is

    Z_target = R + g * Z'(s_{t+m}, a'),  a' ~ pi_current(. | s_{t+m}),

with Z' from the target critic, projected onto the support (Bellemare et al. 2017,
``rlax.categorical_l2_project``), and the loss is the cross-entropy of the online
critic's logits to the projected target.

Next action: ``td_next_samples`` actions are drawn from the current policy at s_{t+m}
and the target distribution is the mixture (mean of probabilities) of the target
critic's distributions at those actions: a Monte Carlo estimate of
E_{a' ~ pi}[Z'(s', a')], i.e. the return distribution of the current policy, with
less variance than a single sample. The projection is linear in the probabilities,
so projecting the mixture equals mixing the projections.

With ``td_next_action="mode"`` the target bootstraps with the policy's mode a' = mode pi(. | s_{t+m})
instead: the critic then values the deterministic policy that is evaluated and deployed,
not the sampled one the student acts with online (a sampled policy that hesitates moves
on by chance, so to its critic waiting costs little).

Teacher proposals (``teacher_proposals``, IBRL: Hu et al. 2023): the teacher's action at
s_{t+m} (sampled from its distribution stored with the replay, or its mode) stands beside the
actor's, and the target bootstraps from the higher-valued of the two,
Z'(s', argmax_{a in {a_pi, a_teacher}} Q'(s', a)) (``proposal_target_probs``).

Target network: Polyak averaging ``target <- (1 - tau) target + tau online`` each step,
or a periodic copy every ``target_period`` steps (``CriticConfig.target_update``).
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import jax
import jax.numpy as jnp
import optax
import rlax

from robotime.settings import bad, check_choices, setting

Array = jax.Array
NEXT_ACTIONS = ("sampled", "mode")


@dataclass(frozen=True)
class CriticConfig:
    """The critic's n-step TD target and its target network."""

    discount: float = setting(0.99, "the discount gamma of the critic's returns")
    n_step: int | None = setting(
        None, "the TD target bootstraps after this many steps of the stored episode, with no off-policy correction; "
              "None: fitted to the environment's reward where the run is built, 1 for a dense reward and 5 (the "
              "paper's) for a sparse one (robotime/run/env_defaults.py)", kind=int)
    td_next_action: str = setting(
        "sampled", "the next action of the TD target: 'sampled' from the policy (the paper's; the critic values "
                   "the sampled policy) or its 'mode' (the critic values the deterministic policy)", NEXT_ACTIONS)
    td_next_samples: int = setting(4, "M: policy samples at the next state whose target distributions are mixed")
    target_update: str = setting("polyak", "how the target critic follows the critic: 'polyak' averaging or a "
                                           "'periodic' copy", ("polyak", "periodic"))
    tau: float = setting(0.005, "Polyak rate of the target critic (a time constant of 1/tau steps)")
    target_period: int = setting(100, "gradient steps between copies of a 'periodic' target critic")
    ensemble: int = setting(1, "critics in the ensemble; the TD target comes from the lowest-valued of a random "
                               "subset (ensemble_subset), the actor's weights from their mean (RLPD)")
    ensemble_subset: int = setting(2, "members of the ensemble each TD target chooses among")
    teacher_proposals: bool | None = setting(
        None, "IBRL's rule: the teacher proposes an action beside the actor's and the critic takes the "
              "higher-valued one, in the TD target and when the student acts online; the student with the "
              "teacher's proposals is evaluated beside the deployed controller (result: final_proposals_success); "
              "None: on for the methods with a critic and the teacher in their prior (R-CRR, R-MPO), off for the "
              "baselines (robotime.run.proposals)", kind=bool)

    def __post_init__(self) -> None:
        check_choices(self)
        if self.ensemble < 1 or not 1 <= self.ensemble_subset <= max(self.ensemble, 2):
            raise bad(self, "ensemble_subset" if self.ensemble >= 1 else "ensemble",
                      "the ensemble has at least 1 member, and a target chooses among 1 to all of them")
        if not 0.0 < self.discount < 1.0:
            raise bad(self, "discount", "must lie in (0, 1)")
        for name in ("n_step", "td_next_samples", "target_period"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise bad(self, name, "must be a positive integer")
        if not 0.0 < self.tau <= 1.0:
            raise bad(self, "tau", "must lie in (0, 1]")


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


def ensemble_target_probs(atoms: Array, next_probs: Array, key: Array, subset: int) -> tuple[Array, Array]:
    """The ensemble's next-state distribution for each transition: among ``subset`` members
    drawn at random (without replacement) per transition, the one whose distribution has the
    lowest expected value. RLPD's clipped target (the minimum over a random subset of the
    critics' values) applied to distributions: the chosen member's whole distribution, so
    the target stays a distribution whose mean is that minimum.

    ``next_probs (E, B, A)`` -> ``(probs (B, A), chosen member (B,))``."""
    members, batch = next_probs.shape[0], next_probs.shape[1]
    subset = min(subset, members)
    drawn = jnp.argsort(jax.random.uniform(key, (batch, members)), axis=-1)[:, :subset]  # (B, subset)
    values = jnp.sum(next_probs * atoms, axis=-1).T  # (B, E)
    lowest = jnp.argmin(jnp.take_along_axis(values, drawn, axis=-1), axis=-1)
    chosen = jnp.take_along_axis(drawn, lowest[:, None], axis=-1)[:, 0]
    return next_probs[chosen, jnp.arange(batch)], chosen


def proposal_target_probs(atoms: Array, actor_probs: Array, teacher_probs: Array, valid: Array
                          ) -> tuple[Array, Array]:
    """IBRL's next-state distribution (Hu et al. 2023, the bootstrap of its TD target): of the actor's
    proposal and the teacher's, the distribution of the one with the higher expected value,
    Z'(s', argmax_{a in {a_pi, a_teacher}} Q'(s', a)); the actor's where the teacher's
    distribution at s' is not stored (``valid`` False: an episode's final observation).

    ``actor_probs, teacher_probs (B, A)``, ``valid (B,)`` -> ``(probs (B, A), teacher taken (B,))``."""
    taken = valid & (jnp.sum(teacher_probs * atoms, -1) > jnp.sum(actor_probs * atoms, -1))
    return jnp.where(taken[:, None], teacher_probs, actor_probs), taken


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

    ``q_logits (..., B, A)`` of the online critic (or of each ensemble member) at (s_t, a_t);
    ``next_probs (B, A)``, the target distribution at s_{t+m} (``mixture_probs`` of the target
    critic over next actions) -> ``(..., B)``.
    """
    target = n_step_target(atoms, returns, bootstrap_discount, next_probs)
    return optax.softmax_cross_entropy(q_logits, jax.lax.stop_gradient(target))


def update_target(online: optax.Params, target: optax.Params, step: Array, config: CriticConfig) -> optax.Params:
    """New target parameters after optimisation step ``step`` (1-based)."""
    if config.target_update == "polyak":
        return optax.incremental_update(online, target, config.tau)
    return optax.periodic_update(online, target, step, config.target_period)
