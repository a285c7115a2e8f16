"""The sample-efficiency mechanisms of the learner: fused updates, a critic ensemble with
RLPD's clipped target, LayerNorm through the critic."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robotime.agents import CriticConfig, Learner
from robotime.agents import critic as critic_lib
from test_learner import CONFIG, SPEC, STATE_KEYS, make_batch


def test_k_fused_updates_equal_k_single_updates():
    learner = Learner("r-crr", SPEC, CONFIG, obs_keys=STATE_KEYS)
    batches = [make_batch(seed=i) for i in range(3)]
    keys = [jax.random.PRNGKey(10 + i) for i in range(3)]
    single = learner.init(jax.random.PRNGKey(0))
    for batch, key in zip(batches, keys):
        single, single_metrics = learner.update(single, batch, key)
    fused, fused_metrics = learner.update_many(learner.init(jax.random.PRNGKey(0)),
                                               jax.tree.map(lambda *x: np.stack(x), *batches), jnp.stack(keys))
    assert int(fused.step) == 3
    for a, b in zip(jax.tree.leaves(single), jax.tree.leaves(fused)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5)
    assert float(fused_metrics["critic_loss"]) == pytest.approx(float(single_metrics["critic_loss"]), rel=1e-5)


def test_the_ensemble_target_is_the_lowest_valued_member_of_the_drawn_subset():
    atoms = jnp.array([0.0, 1.0, 2.0])
    # three members' next-state distributions for two transitions; expected values in comments
    probs = jnp.array([
        [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]],  # member 0: 2.0, 0.0
        [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],  # member 1: 1.0, 2.0
        [[0.5, 0.5, 0.0], [0.0, 1.0, 0.0]],  # member 2: 0.5, 1.0
    ])
    # a subset of all three: the minimum over the whole ensemble, whatever the draw
    target, chosen = critic_lib.ensemble_target_probs(atoms, probs, jax.random.PRNGKey(0), subset=3)
    np.testing.assert_array_equal(chosen, [2, 0])
    np.testing.assert_allclose(target, [[0.5, 0.5, 0.0], [1.0, 0.0, 0.0]])
    # subsets of two: for each transition the lower of the two members drawn
    for seed in range(20):
        key = jax.random.PRNGKey(seed)
        drawn = np.argsort(np.asarray(jax.random.uniform(key, (2, 3))), axis=-1)[:, :2]
        target, chosen = critic_lib.ensemble_target_probs(atoms, probs, key, subset=2)
        values = np.asarray(jnp.sum(probs * atoms, -1)).T  # (B, E)
        for b in range(2):
            expected = drawn[b][np.argmin(values[b, drawn[b]])]
            assert chosen[b] == expected
            np.testing.assert_allclose(target[b], probs[expected, b])


def test_an_ensemble_learner_trains_each_member_against_one_target():
    config = dataclasses.replace(CONFIG, critic=CriticConfig(td_next_samples=2, ensemble=4, ensemble_subset=2))
    learner = Learner("r-crr", SPEC, config, obs_keys=STATE_KEYS)
    state = learner.init(jax.random.PRNGKey(0))
    assert {leaf.shape[0] for leaf in jax.tree.leaves(state.critic_params)} == {4}  # one set per member
    members = jax.tree.leaves(state.critic_params)[0]
    assert not np.allclose(members[0], members[1])  # initialised apart
    new, metrics = learner.update(state, make_batch(), jax.random.PRNGKey(1))
    assert np.isfinite(float(metrics["critic_loss"]))
    moved = [not np.allclose(a, b) for a, b in zip(jax.tree.leaves(state.critic_params),
                                                   jax.tree.leaves(new.critic_params))]
    assert any(moved)
    restored = learner.state_from_bytes(learner.state_to_bytes(new))
    for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(restored)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_critic_layer_norm_normalises_every_critic_layer_and_no_actor_layer():
    config = dataclasses.replace(CONFIG, network=dataclasses.replace(CONFIG.network, hidden=(16, 16, 16),
                                                                     critic_layer_norm=True))
    learner = Learner("r-crr", SPEC, config, obs_keys=STATE_KEYS)
    state = learner.init(jax.random.PRNGKey(0))
    plain = Learner("r-crr", SPEC, dataclasses.replace(config, network=dataclasses.replace(
        config.network, critic_layer_norm=False)), obs_keys=STATE_KEYS).init(jax.random.PRNGKey(0))

    def norms(params) -> int:
        return sum(jax.tree_util.keystr(path).endswith("['scale']")  # a LayerNorm's
                   for path, _ in jax.tree_util.tree_leaves_with_path(params))

    assert norms(plain.critic_params) == 1  # the torso's first layer only
    assert norms(state.critic_params) == 3 + 1  # every torso layer and the head's layer
    assert norms(state.actor_params) == norms(plain.actor_params) == 1
    _, metrics = learner.update(state, make_batch(), jax.random.PRNGKey(1))
    assert np.isfinite(float(metrics["critic_loss"]))
