"""Pure losses of the learner core on small hand-worked inputs."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robotime.agents import critic, objective
from robotime.agents.networks import expected_q

LOG_2PI = math.log(2 * math.pi)


def test_softmax_weights_are_exp_q_over_eta_minus_log_mean_exp():
    # exp(Q/eta) = [1, 3], Z = log mean = log 2  ->  w = [1/2, 3/2]
    q = jnp.array([[0.0, 2 * math.log(3.0)]])
    np.testing.assert_allclose(objective.softmax_weights(q, 2.0), [[0.5, 1.5]], rtol=1e-6)
    # weights of every state average to one, whatever the Q scale
    q = jnp.array([[10.0, 11.0, 12.0], [-5.0, 0.0, 5.0]])
    np.testing.assert_allclose(jnp.mean(objective.softmax_weights(q, 0.7), axis=-1), [1.0, 1.0], rtol=1e-6)


def test_advantage_weights_use_mean_of_current_policy_q_and_clip():
    q_current = jnp.array([[1.0, 3.0, 2.0, 0.0]])  # mean 1.5
    np.testing.assert_allclose(objective.advantage_weights(jnp.array([[2.0]]), q_current, 0.5, 20.0), [[math.e]], rtol=1e-6)
    np.testing.assert_allclose(
        objective.advantage_weights(jnp.array([[0.5]]), q_current, 1.0, 20.0), [[math.exp(-1.0)]], rtol=1e-6
    )
    # A = 8.5: exp(8.5) = 4914.8, clipped at the CRR bound
    np.testing.assert_allclose(objective.advantage_weights(jnp.array([[10.0]]), q_current, 1.0, 20.0), [[20.0]])


def test_eqw_weights_dispatch_and_errors():
    q = jnp.array([[1.0, 2.0]])
    np.testing.assert_array_equal(objective.eqw_weights("one", q), [[1.0, 1.0]])
    np.testing.assert_allclose(objective.eqw_weights("softmax", q, 1.0), objective.softmax_weights(q, 1.0))
    with pytest.raises(ValueError, match="q_current"):
        objective.eqw_weights("advantage", q)
    with pytest.raises(ValueError, match="unknown weight rule"):
        objective.eqw_weights("exp", q)


def test_eqw_loss_is_negative_weighted_mean_log_likelihood():
    policy = {"mean": jnp.zeros((1, 4)), "std": jnp.ones((1, 4)), "gripper_logits": jnp.zeros((1, 2))}
    actions = jnp.array([[[0.0, 0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0, 1.0]]])
    lp0 = -2 * LOG_2PI - math.log(2.0)  # standard normal at 0 in 4-D, gripper 1/2
    lp1 = lp0 - 2.0  # each unit deviation costs 1/2
    weights = jnp.array([[0.5, 1.5]])
    loss = objective.eqw_loss(policy, actions, weights)
    np.testing.assert_allclose(loss, -(0.5 * lp0 + 1.5 * lp1) / 2, rtol=1e-6)
    # weights are constants of the policy update
    grad_w = jax.grad(lambda w: objective.eqw_loss(policy, actions, w))(weights)
    np.testing.assert_array_equal(grad_w, jnp.zeros_like(weights))


def test_n_step_target_projects_onto_three_atom_support():
    atoms = jnp.array([0.0, 1.0, 2.0])
    next_probs = jnp.array([[0.2, 0.3, 0.5]] * 3)
    target = critic.n_step_target(
        atoms,
        returns=jnp.array([0.5, 1.25, 1.0]),
        bootstrap_discount=jnp.array([0.5, 0.0, 1.0]),
        next_probs=next_probs,
    )
    # row 0: atoms -> 0.5, 1.0, 1.5: 0.5 splits 0.1/0.1, 1.0 -> 0.3, 1.5 splits 0.25/0.25
    # row 1: terminal, all mass at 1.25 -> 0.75 on atom 1, 0.25 on atom 2
    # row 2: atoms -> 1, 2, 3; 3 is clipped to v_max = 2
    np.testing.assert_allclose(target, [[0.1, 0.65, 0.25], [0.0, 0.75, 0.25], [0.0, 0.2, 0.8]], atol=1e-6)


def test_categorical_td_loss_is_cross_entropy_to_projected_target():
    atoms = jnp.array([0.0, 1.0, 2.0])
    returns, discount = jnp.array([0.5]), jnp.array([0.5])
    next_probs = jnp.array([[0.2, 0.3, 0.5]])
    target = np.array([0.1, 0.65, 0.25])
    loss = critic.categorical_td_loss(atoms, jnp.log(jnp.asarray(target))[None], returns, discount, next_probs)
    np.testing.assert_allclose(loss, [-np.sum(target * np.log(target))], rtol=1e-5)
    uniform = critic.categorical_td_loss(atoms, jnp.zeros((1, 3)), returns, discount, next_probs)
    np.testing.assert_allclose(uniform, [math.log(3.0)], rtol=1e-6)
    # no gradient into the target distribution
    grad_next = jax.grad(lambda p: critic.categorical_td_loss(atoms, jnp.zeros((1, 3)), returns, discount, p).sum())(
        next_probs
    )
    np.testing.assert_array_equal(grad_next, jnp.zeros_like(next_probs))


def test_mixture_probs_and_expected_q():
    logits = jnp.array([[[0.0, 0.0, math.log(2.0)], [0.0, -1e9, -1e9]]])  # (B=1, M=2, A=3)
    np.testing.assert_allclose(critic.mixture_probs(logits), [[0.625, 0.125, 0.25]], rtol=1e-6)
    np.testing.assert_allclose(expected_q(jnp.zeros((2, 3)), jnp.array([0.0, 1.0, 2.0])), [1.0, 1.0])


def test_target_updates():
    online, target = {"w": jnp.ones(2)}, {"w": jnp.zeros(2)}
    polyak = critic.CriticConfig(target_update="polyak", tau=0.1)
    np.testing.assert_allclose(critic.update_target(online, target, jnp.array(1), polyak)["w"], [0.1, 0.1])
    # leaves of several shapes keep their shapes and their own values
    layers = {"b": jnp.full((3,), 2.0), "w": jnp.ones((2, 2))}
    layers_target = {"b": jnp.zeros((3,)), "w": jnp.full((2, 2), -1.0)}
    new = critic.update_target(layers, layers_target, jnp.array(1), polyak)
    np.testing.assert_allclose(new["b"], [0.2, 0.2, 0.2], rtol=1e-6)
    np.testing.assert_allclose(new["w"], np.full((2, 2), -0.8), rtol=1e-6)
    periodic = critic.CriticConfig(target_update="periodic", target_period=3)
    np.testing.assert_array_equal(critic.update_target(online, target, jnp.array(3), periodic)["w"], [1.0, 1.0])
    np.testing.assert_array_equal(critic.update_target(online, target, jnp.array(4), periodic)["w"], [0.0, 0.0])
    with pytest.raises(ValueError, match="target_update"):
        critic.CriticConfig(target_update="hard")


def test_clipped_target_mass_is_the_next_mass_that_lands_outside_the_support():
    from robotime.agents.critic import clipped_target_mass

    atoms = jnp.array([0.0, 5.0, 10.0])
    next_probs = jnp.array([[0.2, 0.3, 0.5], [0.2, 0.3, 0.5], [0.2, 0.3, 0.5]])
    # R + g z: [4, 9, 14] (14 > 10), [-1, 1.5, 4] (-1 < 0), [1, 3.5, 6] (inside)
    clipped = clipped_target_mass(atoms, jnp.array([4.0, -1.0, 1.0]), jnp.array([1.0, 0.5, 0.5]), next_probs)
    np.testing.assert_allclose(clipped, [0.5, 0.2, 0.0], atol=1e-7)
