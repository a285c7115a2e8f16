"""MPO's KL-constrained policy improvement (paper Eq. (mpo), Abdolmaleki et al. 2018).

E-step: the N prior samples of a state are weighted by softmax_j(Q(s, a_j) / eta), the
same weights as Eq. (eqw)'s "softmax" rule, but eta is a dual variable learned so that
the KL between the re-weighted sample distribution and the prior stays at epsilon:
minimising  g(eta) = eta * epsilon + eta * mean_s log mean_j exp(Q(s, a_j) / eta)
gives dg/deta = epsilon - mean_s KL(q_s || prior_s), zero when the mean KL is epsilon.

M-step: weighted maximum likelihood of the samples with decoupled trust regions to the
target policy pi_k (mean mu_k, std sigma_k, gripper logits l_k):

- the arm's log-likelihood is split into ``log N(a; mu_theta, sigma_k)`` (only the
  mean learns) plus ``log N(a; mu_k, sigma_theta)`` (only the std learns);
- KL_mean = KL(N(mu_k, sigma_k) || N(mu_theta, sigma_k)) = (mu_theta - mu_k)^2 / (2 sigma_k^2),
  KL_std = KL(N(mu_k, sigma_k) || N(mu_k, sigma_theta))
         = log(sigma_theta / sigma_k) + sigma_k^2 / (2 sigma_theta^2) - 1/2,
  each per arm dimension (``mpo_per_dimension``) or summed, and
  KL_gripper = KL(Cat(l_k) || Cat(l_theta)) for the gripper, which has no decoupling
  (an action layout without a gripper has no gripper term and no gripper constraint);
- each KL has its own Lagrange multiplier alpha, learned by the dual
  ``alpha * (epsilon - KL)`` while the policy minimises ``alpha * KL``.

rlax's ``mpo_loss`` (with ``LagrangePenalty``) computes the E-step weights, the
temperature dual and the KL penalties from these pieces. Dual variables are stored
unconstrained and projected with softplus.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import rlax

from robotime.settings import bad, setting

Array = jax.Array
LOG_2PI = float(np.log(2.0 * np.pi))
MIN_DUAL = 1e-8


@dataclass(frozen=True)
class MpoConfig:
    """Bounds and initial values of MPO's dual variables (MPO and R-MPO).

    The bounds and initial values are DeepMind's JAX MPO's, except the std's: there its
    bound is 1e-6 and its multiplier starts at 1000, made for runs of 10^6 updates; the
    multiplier learns by Adam at the dual learning rate, about 0.01 per update, so from
    1000 it pins the std at its initial value through any run of robotime's length. The
    gripper bound (not in the reference, whose actions are all Gaussian) is the mean's.
    """

    mpo_epsilon: float = setting(0.1, "KL bound of the E-step")
    mpo_epsilon_mean: float = setting(0.0025, "per-dimension KL bound of the arm mean's trust region to the "
                                              "target policy")
    mpo_epsilon_std: float = setting(1e-3, "per-dimension KL bound of the arm std's trust region")
    mpo_epsilon_gripper: float = setting(0.0025, "KL bound of the gripper's trust region")
    mpo_per_dimension: bool = setting(True, "one arm constraint per action dimension (else one for their sum)")
    mpo_init_temperature: float = setting(10.0, "initial E-step temperature")
    mpo_init_alpha_mean: float = setting(10.0, "initial Lagrange multiplier of the mean's bound")
    mpo_init_alpha_std: float = setting(10.0, "initial Lagrange multiplier of the std's bound")
    mpo_init_alpha_gripper: float = setting(10.0, "initial Lagrange multiplier of the gripper's bound")
    mpo_dual_lr: float = setting(1e-2, "Adam learning rate of the dual variables")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name != "mpo_per_dimension" and getattr(self, f.name) <= 0.0:
                raise bad(self, f.name, "KL bounds, initial multipliers and the dual learning rate must be positive")


class MpoDuals(NamedTuple):
    """Unconstrained dual variables (softplus gives the temperature and multipliers)."""

    temperature: Array  # ()
    alpha_mean: Array  # (arm_dims,) or ()
    alpha_std: Array  # (arm_dims,) or ()
    alpha_gripper: Array  # ()


def _softplus_inverse(x: float) -> float:
    """y with softplus(y) = x, written to stay finite for large x: x + log(1 - e^-x)."""
    return float(x + np.log(-np.expm1(-x)))


def _project(x: Array) -> Array:
    return jax.nn.softplus(x) + MIN_DUAL


def init_duals(config: MpoConfig, arm_dims: int) -> MpoDuals:
    shape = (arm_dims,) if config.mpo_per_dimension else ()
    return MpoDuals(
        temperature=jnp.asarray(_softplus_inverse(config.mpo_init_temperature), jnp.float32),
        alpha_mean=jnp.full(shape, _softplus_inverse(config.mpo_init_alpha_mean), jnp.float32),
        alpha_std=jnp.full(shape, _softplus_inverse(config.mpo_init_alpha_std), jnp.float32),
        alpha_gripper=jnp.asarray(_softplus_inverse(config.mpo_init_alpha_gripper), jnp.float32),
    )


def temperature(duals: MpoDuals) -> Array:
    return _project(duals.temperature)


def _gaussian_log_prob(x: Array, mean: Array, std: Array) -> Array:
    z = (x - mean) / std
    return -0.5 * (z * z + 2.0 * jnp.log(std) + LOG_2PI)


def decoupled_log_probs(online: Mapping[str, Array], target: Mapping[str, Array], actions: Array) -> Array:
    """log N(a; mu_theta, sigma_k) + log N(a; mu_k, sigma_theta) + log Cat(g; l_theta), ``(B, N)``.

    ``online`` / ``target``: distribution params ``(B, .)``; ``actions (B, N, action_dims)``.
    """
    on = {k: v[:, None] for k, v in online.items()}
    tg = {k: v[:, None] for k, v in target.items()}
    d = online["mean"].shape[-1]
    arm = actions[..., :d]
    mean_part = _gaussian_log_prob(arm, on["mean"], tg["std"])
    std_part = _gaussian_log_prob(arm, tg["mean"], on["std"])
    if online["gripper_logits"].shape[-1] == 0:
        return jnp.sum(mean_part + std_part, axis=-1)
    grip = actions[..., d].astype(jnp.int32)
    log_p = jax.nn.log_softmax(on["gripper_logits"], axis=-1)
    grip_part = jnp.take_along_axis(log_p, grip[..., None], axis=-1)[..., 0]
    return jnp.sum(mean_part + std_part, axis=-1) + grip_part


def decoupled_kls(online: Mapping[str, Array], target: Mapping[str, Array]) -> tuple[Array, Array, Array]:
    """(KL_mean, KL_std) per arm dimension ``(B, arm_dims)`` and KL_gripper ``(B,)`` (zeros
    without a gripper) from the target."""
    mu, sigma = online["mean"], online["std"]
    mu_k, sigma_k = target["mean"], target["std"]
    kl_mean = 0.5 * ((mu - mu_k) / sigma_k) ** 2
    kl_std = jnp.log(sigma / sigma_k) + 0.5 * (sigma_k / sigma) ** 2 - 0.5
    if online["gripper_logits"].shape[-1] == 0:
        return kl_mean, kl_std, jnp.zeros(mu.shape[:-1])
    log_p_k = jax.nn.log_softmax(target["gripper_logits"], axis=-1)
    log_p = jax.nn.log_softmax(online["gripper_logits"], axis=-1)
    kl_gripper = jnp.sum(jnp.exp(log_p_k) * (log_p_k - log_p), axis=-1)
    return kl_mean, kl_std, kl_gripper


def mpo_loss(
    online: Mapping[str, Array],
    target: Mapping[str, Array],
    prior_actions: Array,
    q_prior: Array,
    duals: MpoDuals,
    config: MpoConfig,
) -> tuple[Array, dict[str, Array]]:
    """Policy + dual loss of one MPO step (E-step and constrained M-step), batch mean.

    ``online``: the learning policy's params at the states ``(B, .)`` (gradients flow);
    ``target``: pi_k's params (constants); ``prior_actions (B, N, action_dims)`` drawn from the
    prior (pi_k, or its mixture with the teacher for R-MPO); ``q_prior (B, N)`` their
    Q-values (constants); ``duals``: gradients flow into them through the dual terms.
    """
    target = jax.tree.map(jax.lax.stop_gradient, dict(target))
    kl_mean, kl_std, kl_gripper = decoupled_kls(online, target)
    per_dimension = config.mpo_per_dimension
    if not per_dimension:
        kl_mean, kl_std = jnp.sum(kl_mean, -1), jnp.sum(kl_std, -1)
    f32 = jnp.float32
    constraints = [
        (kl_mean, rlax.LagrangePenalty(duals.alpha_mean, jnp.asarray(config.mpo_epsilon_mean, f32), per_dimension)),
        (kl_std, rlax.LagrangePenalty(duals.alpha_std, jnp.asarray(config.mpo_epsilon_std, f32), per_dimension)),
    ]
    if online["gripper_logits"].shape[-1]:
        constraints.append((kl_gripper, rlax.LagrangePenalty(duals.alpha_gripper,
                                                             jnp.asarray(config.mpo_epsilon_gripper, f32))))
    loss, out = rlax.mpo_loss(
        sample_log_probs=decoupled_log_probs(online, target, prior_actions),
        sample_q_values=jax.lax.stop_gradient(q_prior),
        temperature_constraint=rlax.LagrangePenalty(duals.temperature, jnp.asarray(config.mpo_epsilon, f32)),
        kl_constraints=constraints,
        projection_operator=_project,
        sample_axis=1,
    )
    weights = out.normalized_weights
    n = weights.shape[1]
    e_step_kl = jnp.sum(weights * jnp.log(jnp.maximum(weights * n, 1e-12)), axis=1)
    metrics = {
        "temperature": temperature(duals),
        "e_step_kl": jnp.mean(e_step_kl),
        "kl_mean": jnp.mean(jnp.sum(kl_mean, -1) if config.mpo_per_dimension else kl_mean),
        "kl_std": jnp.mean(jnp.sum(kl_std, -1) if config.mpo_per_dimension else kl_std),
        "kl_gripper": jnp.mean(kl_gripper),
        "alpha_mean": jnp.mean(_project(duals.alpha_mean)),
        "alpha_std": jnp.mean(_project(duals.alpha_std)),
        "weights": weights * n,
    }
    return jnp.mean(loss), metrics
