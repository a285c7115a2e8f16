"""Learner: one update per method (state and vision), acting, checkpoints, a toy improvement."""

import functools
import pickle

import flax.serialization
import jax
import numpy as np
import pytest

from robotime.agents import (
    METHODS,
    CriticConfig,
    Learner,
    LearnerConfig,
    NetworkConfig,
)

IMAGE = (16, 16, 3)
SPEC = {
    "proprio": ((11,), np.float32),
    "objects": ((21,), np.float32),
    "camera_left": (IMAGE, np.uint8),
    "camera_right": (IMAGE, np.uint8),
}
TINY = NetworkConfig(
    hidden=(16, 16), critic_head=(16,), camera_channels=(4, 4), camera_features=8, critic_atoms=11, critic_v_min=0.0, critic_v_max=10.0
)
# AWAC on an 11-step schedule: temperature 1 until progress 4/11, 0.1 from 5/11
CONFIG = LearnerConfig(
    network=TINY,
    actor_lr=1e-3,
    critic_lr=1e-3,
    num_samples=4,
    critic=CriticConfig(td_next_samples=2),
    schedule_steps=11,
)


STATE_KEYS = ("proprio", "objects")
VISION_KEYS = ("camera_left", "camera_right", "proprio")


@functools.cache
def learner(name, keys=STATE_KEYS):
    """One compiled learner per (method, keys), shared by the tests."""
    return Learner(name, SPEC, CONFIG, obs_keys=keys)


def _dist(b, rng):
    return {
        "mean": rng.uniform(-0.5, 0.5, (b, 4)).astype(np.float32),
        "std": np.full((b, 4), 0.3, np.float32),
        "gripper_logits": rng.standard_normal((b, 2)).astype(np.float32),
    }


def make_batch(b=8, seed=0):
    rng = np.random.default_rng(seed)

    def obs():
        return {
            "proprio": rng.standard_normal((b, 11)).astype(np.float32),
            "objects": rng.standard_normal((b, 21)).astype(np.float32),
            "camera_left": rng.integers(0, 256, (b,) + IMAGE, dtype=np.uint8),
            "camera_right": rng.integers(0, 256, (b,) + IMAGE, dtype=np.uint8),
        }

    actions = np.concatenate([rng.uniform(-1, 1, (b, 4)), rng.integers(0, 2, (b, 1))], axis=1).astype(np.float32)
    return {
        "obs": obs(),
        "actions": actions,
        "returns": rng.random(b).astype(np.float32),
        "bootstrap_discount": np.full(b, 0.97, np.float32),
        "next_obs": obs(),
        "behaviour": _dist(b, rng),
        "teacher": _dist(b, rng),
        "from_offline": rng.random(b) < 0.5,
    }


def _run(learner, steps, batch=None):
    state = learner.init(jax.random.PRNGKey(0))
    batch = make_batch() if batch is None else batch
    history = []
    for key in jax.random.split(jax.random.PRNGKey(1), steps):
        state, metrics = learner.update(state, batch, key)
        history.append({k: float(v) for k, v in metrics.items()})
    return state, history


@pytest.mark.parametrize("name", sorted(METHODS))
def test_state_update_runs_for_every_method(name):
    state, history = _run(learner(name), 6)
    assert int(state.step) == 6
    for metrics in history:
        assert all(np.isfinite(v) for v in metrics.values()), metrics
    assert ("critic_loss" in history[0]) == METHODS[name].needs_critic
    assert (state.critic_params is not None) == METHODS[name].needs_critic
    temps = [m["temperature"] for m in history]
    if name == "awac":
        np.testing.assert_allclose(temps, [1.0] * 5 + [0.1], rtol=1e-5)
    elif METHODS[name].kl_constrained:  # learned by its dual, from MPO's initial 10
        assert temps[0] == pytest.approx(10.0, rel=1e-4) and temps[-1] != temps[0]
        assert {"e_step_kl", "kl_mean", "kl_std", "kl_gripper"} <= set(history[0])
    else:
        assert temps == [METHODS[name].temperature] * 6
    assert (state.target_actor_params is not None) == METHODS[name].needs_target_actor
    if METHODS[name].needs_target_actor:  # Polyak-averaged: moved, but less than the actor
        init = learner(name).init(jax.random.PRNGKey(0)).actor_params
        leaf = lambda p: jax.tree.leaves(p)[-1]
        moved = np.abs(np.asarray(leaf(state.target_actor_params) - leaf(init))).max()
        assert 0 < moved < np.abs(np.asarray(leaf(state.actor_params) - leaf(init))).max()


def test_vision_update_runs():
    """Cameras + proprio through actor and critic (the encoder is all that differs from state)."""
    vision = learner("r-crr", VISION_KEYS)
    assert [f.key for f in vision.spec] == ["camera_left", "camera_right", "proprio"]
    state, history = _run(vision, 2)
    assert all(np.isfinite(v) for m in history for v in m.values())
    assert any("conv_camera_left" in k for k in state.actor_params["params"]["ObservationEncoder_0"])


def test_act_mode_and_checkpoint_roundtrip():
    rcrr = learner("r-crr")
    state, _ = _run(rcrr, 2)
    obs = make_batch(5)["obs"]
    actions, dist = rcrr.act(state.actor_params, obs, jax.random.PRNGKey(3))
    assert actions.shape == (5, 5) and set(dist) == {"mean", "std", "gripper_logits"}
    assert np.all(np.abs(actions[:, :4]) <= 1.0) and np.all(dist["std"] > 0)
    mode = rcrr.mode_action(state.actor_params, obs)
    np.testing.assert_allclose(mode[:, :4], dist["mean"], rtol=1e-6)
    np.testing.assert_array_equal(mode[:, 4], np.argmax(dist["gripper_logits"], -1))

    restored = rcrr.state_from_bytes(rcrr.state_to_bytes(state))
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(restored)):
        np.testing.assert_array_equal(a, b)
    # the restored state keeps training
    rcrr.update(restored, make_batch(), jax.random.PRNGKey(4))
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(pickle.loads(pickle.dumps(state)))):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="checkpoint is for learner"):
        learner("crr").state_from_bytes(rcrr.state_to_bytes(state))


def test_checkpoint_of_another_format_is_refused_by_number():
    rcrr = learner("r-crr")
    payload = flax.serialization.msgpack_restore(rcrr.state_to_bytes(rcrr.init(jax.random.PRNGKey(0))))
    payload["format"] = 1
    with pytest.raises(ValueError, match="checkpoint format 1; this version of robotime reads format 2"):
        rcrr.state_from_bytes(flax.serialization.msgpack_serialize(payload))


def test_clear_errors_for_bad_inputs():
    rcrr = learner("r-crr")
    state = rcrr.init(jax.random.PRNGKey(0))
    batch = make_batch()
    del batch["teacher"]
    with pytest.raises(ValueError, match=r"needs batch entries \['teacher'\]"):
        rcrr.update(state, batch, jax.random.PRNGKey(0))
    batch = make_batch()
    batch["obs"]["proprio"] = batch["obs"]["proprio"][:, :5]
    with pytest.raises(ValueError, match="proprio"):
        rcrr.update(state, batch, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="not in the spec"):
        Learner("bc", SPEC, CONFIG, obs_keys=("proprio", "depth"))
    with pytest.raises(ValueError, match="uint8"):
        Learner("bc", {"camera_left": ((8, 8, 3), np.float32)}, CONFIG)


def test_r_crr_moves_actor_toward_better_action():
    """One state; the action with arm x = +0.8 earns return 8, x = -0.8 earns 0.

    The prior (behaviour = teacher = N(0, 0.6)) is reweighted by exp(Q / eta - Z), so
    the policy mean moves from 0 toward the mean of the prior's good half (~0.45).
    """
    b = 8
    batch = make_batch(b)
    batch["obs"] = jax.tree.map(lambda x: np.repeat(x[:1], b, 0), batch["obs"])
    batch["next_obs"] = batch["obs"]
    good = np.arange(b) % 2 == 0
    batch["actions"] = np.zeros((b, 5), np.float32)
    batch["actions"][:, 0] = np.where(good, 0.8, -0.8)
    batch["returns"] = np.where(good, 8.0, 0.0).astype(np.float32)
    batch["bootstrap_discount"] = np.zeros(b, np.float32)
    wide = {"mean": np.zeros((b, 4), np.float32), "std": np.full((b, 4), 0.6, np.float32), "gripper_logits": np.zeros((b, 2), np.float32)}
    batch["behaviour"] = batch["teacher"] = wide
    rcrr = learner("r-crr")
    state, history = _run(rcrr, 400, batch)
    mean_x = float(rcrr.act(state.actor_params, batch["obs"], jax.random.PRNGKey(0))[1]["mean"][0, 0])
    assert mean_x > 0.25, (mean_x, history[-1])
    assert history[-1]["critic_loss"] < 0.5 * history[0]["critic_loss"]
    np.testing.assert_allclose(history[-1]["q_mean"], 4.0, atol=0.5)  # half the batch earns 8


@pytest.mark.parametrize("method", ["r-crr", "crr"])
def test_a_mode_td_target_bootstraps_with_the_policys_mode_action(method):
    """critic_loss with ``next_action="mode"`` is the cross-entropy to R + g Z'(s', mode pi(s')),
    worked out here from the networks by hand, and differs from that at a sampled next action."""
    import dataclasses

    import jax.numpy as jnp

    from robotime import distributions
    from robotime.agents.critic import categorical_td_loss

    config = dataclasses.replace(CONFIG, critic=CriticConfig(td_next_action="mode"))
    mode_learner = Learner(method, SPEC, config, obs_keys=STATE_KEYS)
    state = mode_learner.init(jax.random.PRNGKey(0))
    # Give the target critic and the actor weights of their own so that the next action matters.
    state = state._replace(target_critic_params=mode_learner.init(jax.random.PRNGKey(5)).critic_params,
                           actor_params=mode_learner.init(jax.random.PRNGKey(6)).actor_params)
    batch = make_batch()
    _, metrics = mode_learner.update(state, batch, jax.random.PRNGKey(1))

    def loss_at(next_actions):
        q_logits = mode_learner.critic.apply(state.critic_params, batch["obs"], batch["actions"][:, None])[:, 0]
        next_logits = mode_learner.critic.apply(state.target_critic_params, batch["next_obs"], next_actions)
        return float(jnp.mean(categorical_td_loss(mode_learner.atoms, q_logits, batch["returns"],
                                                  batch["bootstrap_discount"], jax.nn.softmax(next_logits[:, 0]))))

    next_policy = mode_learner.actor.apply(state.actor_params, batch["next_obs"])
    mode_action = distributions.mode(next_policy, xp=jnp)[:, None]
    assert float(metrics["critic_loss"]) == pytest.approx(loss_at(mode_action), rel=1e-5)
    assert float(metrics["critic_loss"]) != pytest.approx(loss_at(-mode_action), rel=1e-5)
    with pytest.raises(ValueError, match="td_next_action=.greedy.: choose one of"):
        CriticConfig(td_next_action="greedy")
