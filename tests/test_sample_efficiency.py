"""The sample-efficiency mechanisms of the learner: fused updates, a critic ensemble with
RLPD's clipped target, LayerNorm through the critic, IBRL's teacher proposals."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robotime.agents import CriticConfig, Learner
from robotime.agents import critic as critic_lib
from robotime.data.episodes import EpisodeStore
from robotime.run.student import ProposalController
from robotime.study.grid import summarise
from test_learner import CONFIG, SPEC, STATE_KEYS, make_batch
from tiny_runs import tiny_run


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


def test_the_proposal_target_takes_the_higher_valued_proposal_where_the_teacher_is_stored():
    atoms = jnp.array([0.0, 1.0, 2.0])
    actor = jnp.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # values 1, 2, 0
    teacher = jnp.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.5, 0.5]])  # values 2, 1, 1.5
    valid = jnp.array([True, True, False])  # the third's next state is an episode's final observation
    probs, taken = critic_lib.proposal_target_probs(atoms, actor, teacher, valid)
    np.testing.assert_array_equal(taken, [True, False, False])
    np.testing.assert_allclose(probs, [teacher[0], actor[1], actor[2]])


def _proposal_batch(valid: bool) -> dict:
    batch = make_batch()
    return {**batch, "next_teacher": make_batch(seed=5)["teacher"],
            "next_teacher_valid": np.full(len(batch["returns"]), valid)}


def test_teacher_proposals_change_the_update_only_where_the_teacher_is_stored():
    plain = Learner("r-crr", SPEC, CONFIG, obs_keys=STATE_KEYS)
    proposing = Learner("r-crr", SPEC, dataclasses.replace(CONFIG, critic=dataclasses.replace(
        CONFIG.critic, teacher_proposals=True)), obs_keys=STATE_KEYS)
    state = plain.init(jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(1)
    reference, _ = plain.update(state, make_batch(), key)
    unstored, metrics = proposing.update(state, _proposal_batch(False), key)
    assert float(metrics["teacher_proposal_taken"]) == 0.0
    for a, b in zip(jax.tree.leaves(reference), jax.tree.leaves(unstored)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    stored, metrics = proposing.update(state, _proposal_batch(True), key)
    assert 0.0 < float(metrics["teacher_proposal_taken"]) < 1.0  # an untrained critic prefers some of each
    moved = [not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(reference.critic_params),
                                                      jax.tree.leaves(stored.critic_params))]
    assert any(moved)
    with pytest.raises(ValueError, match="next_teacher"):
        proposing.update(state, make_batch(), key)


class _Fixed:
    """A controller that always proposes one action and counts its resets."""

    def __init__(self, action: list[float]) -> None:
        self.action, self.resets = np.asarray(action, np.float32), 0

    def reset(self) -> None:
        self.resets += 1

    def __call__(self, obs: dict) -> np.ndarray:
        return self.action


def test_the_proposal_controller_takes_the_action_the_critic_values_higher():
    student, teacher = _Fixed([0.1, 0.0, 0.0, 0.0, 1.0]), _Fixed([-0.5, 0.0, 0.0, 0.0, 0.0])
    values = {"x": 1.0}

    def q_values(obs: dict, actions: np.ndarray) -> np.ndarray:
        return actions[:, 0] * values["x"]  # the critic prefers a larger first coordinate when x > 0

    controller = ProposalController(student, teacher, q_values)
    controller.reset()
    assert (student.resets, teacher.resets) == (1, 1)
    np.testing.assert_array_equal(controller({}), student.action)
    values["x"] = -1.0
    np.testing.assert_array_equal(controller({}), teacher.action)


def test_a_run_with_teacher_proposals_acts_with_both_and_evaluates_the_pair(tmp_path):
    run = tiny_run(tmp_path / "ibrl", method="r-crr", budget=2, offline_fraction=0.5, updates_per_step=0.05,
                   teacher_proposals=True)
    result = json.loads((run / "result.json").read_text())
    assert 0.0 <= result["final_proposals_success"] <= 1.0
    assert summarise([result], lambda r: r["method"])["r-crr"]["proposals_mean"] == result["final_proposals_success"]
    (episode, _), = EpisodeStore(run / "online").episodes()
    taught = np.all(np.isclose(episode["behaviour"]["mean"], episode["teacher"]["mean"], atol=1e-6), axis=-1)
    # an untrained critic takes some of the teacher's proposals and some of the student's; the
    # stored behaviour is the distribution of the action taken
    assert 0 < taught.sum() < len(taught)
