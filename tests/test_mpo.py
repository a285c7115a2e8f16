"""MPO's duals on toy problems: the learned temperature and the M-step trust regions."""

import jax
import jax.numpy as jnp
import numpy as np
import optax

from robotime.agents import mpo
from robotime.distributions import ARM_DIMS

CONFIG = mpo.MpoConfig()


def _policy(mean, std, logits, b):
    return {
        "mean": jnp.broadcast_to(jnp.asarray(mean, jnp.float32), (b, 4)),
        "std": jnp.broadcast_to(jnp.asarray(std, jnp.float32), (b, 4)),
        "gripper_logits": jnp.broadcast_to(jnp.asarray(logits, jnp.float32), (b, 2)),
    }


def test_decoupled_kls_by_hand():
    target = _policy(0.0, 0.5, [0.0, 0.0], 1)
    online = _policy(0.1, 1.0, [0.0, np.log(3.0)], 1)  # p(close) = 3/4
    kl_mean, kl_std, kl_gripper = mpo.decoupled_kls(online, target)
    np.testing.assert_allclose(kl_mean, 0.5 * (0.1 / 0.5) ** 2 * np.ones((1, 4)), rtol=1e-6)
    np.testing.assert_allclose(kl_std, (np.log(2.0) + 0.5 * 0.25 - 0.5) * np.ones((1, 4)), rtol=1e-6)
    np.testing.assert_allclose(kl_gripper, [0.5 * np.log(0.5 / 0.25) + 0.5 * np.log(0.5 / 0.75)], rtol=1e-6)


def test_decoupled_log_probs_split_mean_and_std():
    target = _policy(0.0, 0.5, [0.0, 0.0], 1)
    online = _policy(0.2, 0.4, [0.0, 0.0], 1)
    action = jnp.array([[[0.3, 0.3, 0.3, 0.3, 1.0]]])

    def normal(x, m, s):
        return -0.5 * ((x - m) / s) ** 2 - np.log(s) - 0.5 * np.log(2 * np.pi)

    expected = 4 * (normal(0.3, 0.2, 0.5) + normal(0.3, 0.0, 0.4)) + np.log(0.5)
    np.testing.assert_allclose(mpo.decoupled_log_probs(online, target, action), [[expected]], rtol=1e-5)


def test_learned_temperature_holds_the_e_step_kl_at_epsilon():
    rng = np.random.default_rng(0)
    q = jnp.asarray(rng.normal(0.0, 3.0, (32, 20)), jnp.float32)  # known Q-values of 20 samples per state
    target = online = _policy(0.0, 0.5, [0.0, 0.0], 32)
    actions = jnp.zeros((32, 20, 5))
    duals = mpo.init_duals(CONFIG, ARM_DIMS)
    opt = optax.adam(0.05)
    opt_state = opt.init(duals)

    def step(carry, _):
        duals, opt_state = carry
        (_, metrics), grads = jax.value_and_grad(
            lambda d: mpo.mpo_loss(online, target, actions, q, d, CONFIG), has_aux=True)(duals)
        updates, opt_state = opt.update(grads, opt_state)
        return (optax.apply_updates(duals, updates), opt_state), metrics

    _, history = jax.jit(lambda c: jax.lax.scan(step, c, None, length=3000))((duals, opt_state))
    metrics = jax.tree.map(lambda x: x[-1], history)
    assert abs(float(metrics["e_step_kl"]) - CONFIG.mpo_epsilon) < 0.05 * CONFIG.mpo_epsilon
    assert 0.1 < float(metrics["temperature"]) < 100.0


def test_m_step_multipliers_keep_the_kls_within_their_bounds():
    """A free Gaussian per state is pulled by weights that favour far-away actions; the
    learned multipliers hold each KL to the target at or below its bound."""
    b, n = 16, 20
    config = mpo.MpoConfig(mpo_epsilon=1.0, mpo_epsilon_mean=0.01, mpo_epsilon_std=0.005, mpo_epsilon_gripper=0.01,
                           mpo_init_alpha_mean=1.0, mpo_init_alpha_std=1.0, mpo_init_alpha_gripper=1.0)
    target = _policy(0.0, 0.3, [1.0, -1.0], b)
    actions = jnp.concatenate([
        jax.random.uniform(jax.random.PRNGKey(0), (b, n, 4), minval=-1.0, maxval=1.0),
        jnp.ones((b, n, 1)),  # every sample closes the gripper, against the target's 'open'
    ], axis=-1)
    q = 10.0 * jnp.sum(actions[..., :4], axis=-1)  # the further in +x,y,z,yaw the better
    params = {"mean": jnp.zeros((b, 4)), "log_std": jnp.log(jnp.full((b, 4), 0.3)), "logits": jnp.array([[1.0, -1.0]] * b)}
    duals = mpo.init_duals(config, ARM_DIMS)
    opt = optax.adam(1e-2)
    state = opt.init((params, duals))

    def step(carry, _):
        params, duals, state = carry

        def loss(p, d):
            online = {"mean": p["mean"], "std": jnp.exp(p["log_std"]), "gripper_logits": p["logits"]}
            return mpo.mpo_loss(online, target, actions, q, d, config)

        (_, metrics), grads = jax.value_and_grad(loss, argnums=(0, 1), has_aux=True)(params, duals)
        updates, state = opt.update(grads, state)
        params, duals = optax.apply_updates((params, duals), updates)
        return (params, duals, state), jnp.stack([metrics[k] for k in ("kl_mean", "kl_std", "kl_gripper")])

    (params, _, _), kls = jax.jit(lambda c: jax.lax.scan(step, c, None, length=12_000))((params, duals, state))
    kl_mean, kl_std, kl_gripper = np.mean(np.asarray(kls[-1000:]), axis=0)  # after convergence
    # per-dimension bounds: the metrics sum over the 4 arm dimensions
    assert kl_mean <= 4 * config.mpo_epsilon_mean * 1.1
    assert kl_std <= 4 * config.mpo_epsilon_std * 1.1
    assert kl_gripper <= config.mpo_epsilon_gripper * 1.1
    # and the policy did move towards the better actions, as far as the bound lets it
    assert float(jnp.mean(params["mean"])) > 0.5 * 0.3 * np.sqrt(2 * config.mpo_epsilon_mean)


def _std_kl_after(config: mpo.MpoConfig, steps: int) -> float:
    """Weights favour actions near the target's mean, so the M-step wants a narrower std;
    returns the summed per-dimension KL_std to the target after ``steps`` Adam steps."""
    b, n = 16, 20
    target = _policy(0.0, 0.5, [0.0, 0.0], b)
    arm = 0.5 * jax.random.normal(jax.random.PRNGKey(1), (b, n, 4))
    actions = jnp.concatenate([arm, jnp.zeros((b, n, 1))], axis=-1)
    q = -10.0 * jnp.sum(arm**2, axis=-1)
    params = {"mean": jnp.zeros((b, 4)), "log_std": jnp.log(jnp.full((b, 4), 0.5))}
    duals = mpo.init_duals(config, ARM_DIMS)
    opt = optax.adam(1e-3)
    dual_opt = optax.adam(config.mpo_dual_lr)
    state, dual_state = opt.init(params), dual_opt.init(duals)

    def step(carry, _):
        params, duals, state, dual_state = carry

        def loss(p, d):
            online = {"mean": p["mean"], "std": jnp.exp(p["log_std"]), "gripper_logits": target["gripper_logits"]}
            return mpo.mpo_loss(online, target, actions, q, d, config)

        (_, metrics), (g, gd) = jax.value_and_grad(loss, argnums=(0, 1), has_aux=True)(params, duals)
        updates, state = opt.update(g, state)
        dual_updates, dual_state = dual_opt.update(gd, dual_state)
        return (optax.apply_updates(params, updates), optax.apply_updates(duals, dual_updates), state,
                dual_state), metrics["kl_std"]

    _, kls = jax.jit(lambda c: jax.lax.scan(step, c, None, length=steps))((params, duals, state, dual_state))
    return float(np.mean(np.asarray(kls[-200:])))


def test_std_multiplier_started_at_1000_pins_the_std_in_a_short_run():
    """DeepMind's initial alpha_std (1000) falls by about the dual learning rate per step,
    so for thousands of steps it holds the std far inside its bound; started at 10 (the
    run default) the multiplier lets the std's KL reach the bound."""
    bound = 1e-4
    pinned = _std_kl_after(mpo.MpoConfig(mpo_epsilon_std=bound, mpo_init_alpha_std=1000.0), 3000)
    free = _std_kl_after(mpo.MpoConfig(mpo_epsilon_std=bound, mpo_init_alpha_std=10.0), 3000)
    assert pinned < 0.05 * 4 * bound
    assert 0.5 * 4 * bound < free <= 1.1 * 4 * bound
