"""The method table, prior sampling and the AWAC schedule."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robotime.agents import methods, networks
from robotime.agents.methods import AWAC, METHODS, AwacSchedule, Method, get_method

# compiled once per (method, N): eager mode would compile every primitive separately
sample_prior = jax.jit(methods.sample_prior, static_argnums=(0, 4))
sample_actions = jax.jit(networks.sample_actions, static_argnums=2)

# name: (data, prior, weight, beta, needs_critic, offline_only)
TABLE = {
    "bc": ("D", "behaviour_actions", "one", 0.0, False, True),
    "crr": ("D", "behaviour_actions", "advantage", 0.0, True, True),
    "crr-mixed": ("D+B", "behaviour_actions", "advantage", 0.0, True, False),
    "awac": ("scheduled", "behaviour_actions", "advantage", 0.0, True, False),
    "dagger": ("B", "teacher", "one", 0.0, False, False),
    "dagger-mixed": ("D+B", "teacher", "one", 0.0, False, False),
    "r-crr": ("D+B", "behaviour", "softmax", 0.75, True, False),
    "r-crr-target": ("D+B", "target", "softmax", 0.75, True, False),
    "mpo": ("B", "target", "softmax", 0.0, True, False),
    "r-mpo": ("D+B", "target", "softmax", 0.1, True, False),
}


@pytest.mark.parametrize("name", sorted(TABLE))
def test_table_rows(name):
    m = METHODS[name]
    assert (m.data, m.prior, m.weight, m.beta, m.needs_critic, m.offline_only) == TABLE[name]
    assert (m.schedule is not None) == (name == "awac")
    assert m.kl_constrained == (name in ("mpo", "r-mpo"))
    assert m.reward == ("shaped" if name == "mpo" else "sparse")  # the paper's MPO baseline learns from shaped reward
    assert m.reward_key == {"sparse": "rewards", "shaped": "shaped_rewards"}[m.reward]


def test_batch_keys_follow_the_row():
    assert METHODS["bc"].batch_keys == ("actions",)
    assert METHODS["dagger"].batch_keys == ("teacher",)
    assert METHODS["crr"].batch_keys == ("actions", "returns", "bootstrap_discount", "next_obs")
    assert set(METHODS["r-crr"].batch_keys) == {"actions", "returns", "bootstrap_discount", "next_obs", "behaviour", "teacher"}
    assert "behaviour" not in METHODS["r-crr-target"].batch_keys


def test_get_method_and_validation():
    assert get_method("r-crr", beta=0.5).beta == 0.5
    assert METHODS["r-crr"].beta == 0.75  # the table is not modified
    with pytest.raises(ValueError, match="known methods"):
        get_method("mpo-typo")
    with pytest.raises(ValueError, match="teacher mixture"):
        Method("x", data="B", prior="teacher", weight="one", beta=0.5)
    with pytest.raises(ValueError, match="needs a schedule"):
        Method("x", data="scheduled", prior="behaviour_actions", weight="advantage")
    with pytest.raises(ValueError, match="data must be one of"):
        Method("x", data="online", prior="behaviour", weight="softmax")
    with pytest.raises(ValueError, match="learn nothing"):
        Method("x", data="B", prior="current", weight="one")
    with pytest.raises(ValueError, match="KL-constrained update needs"):
        Method("x", data="B", prior="behaviour", weight="softmax", kl_constrained=True)
    with pytest.raises(ValueError, match="reward must be one of"):
        Method("x", data="B", prior="target", weight="softmax", reward="dense")


def _dist(mean, std, batch):
    return {
        "mean": jnp.full((batch, 4), mean, jnp.float32),
        "std": jnp.full((batch, 4), std, jnp.float32),
        "gripper_logits": jnp.zeros((batch, 2), jnp.float32),
    }


def test_behaviour_actions_prior_is_the_stored_action():
    actions = jnp.arange(15, dtype=jnp.float32).reshape(3, 5)
    prior = sample_prior(METHODS["crr"], {"actions": actions}, _dist(0.0, 1.0, 3), jax.random.PRNGKey(0), 20)
    np.testing.assert_array_equal(prior, actions[:, None, :])


@pytest.mark.parametrize("name,beta", [("r-crr", 0.75), ("r-crr-target", 0.75), ("r-mpo", 0.1)])
def test_mixture_prior_draws_teacher_with_probability_beta(name, beta):
    b, n = 200, 50
    batch = {"behaviour": _dist(-0.5, 1e-3, b), "teacher": _dist(0.5, 1e-3, b)}
    current = target = _dist(-0.5, 1e-3, b)
    prior = sample_prior(METHODS[name], batch, current, jax.random.PRNGKey(1), n, target)
    assert prior.shape == (b, n, 5)
    from_teacher = np.asarray(prior[..., 0] > 0)
    # 10,000 Bernoulli(beta) draws: std at most 0.005
    assert abs(from_teacher.mean() - beta) < 0.02
    # each sample is wholly from one component
    np.testing.assert_array_equal(np.asarray(prior[..., :4] > 0), np.repeat(from_teacher[..., None], 4, -1))


def test_gripper_beta_draws_the_gripper_apart_from_the_arm():
    b, n = 200, 50
    teacher, behaviour = _dist(0.5, 1e-3, b), _dist(-0.5, 1e-3, b)
    teacher["gripper_logits"] = jnp.tile(jnp.array([[-30.0, 30.0]]), (b, 1))  # the teacher closes, the student opens
    behaviour["gripper_logits"] = -teacher["gripper_logits"]
    method = get_method("r-crr", gripper_beta=0.25)
    prior = np.asarray(sample_prior(method, {"behaviour": behaviour, "teacher": teacher}, behaviour,
                                    jax.random.PRNGKey(4), n))
    arm_from_teacher, grip_from_teacher = prior[..., 0] > 0, prior[..., 4] == 1.0
    assert abs(arm_from_teacher.mean() - 0.75) < 0.02 and abs(grip_from_teacher.mean() - 0.25) < 0.02
    # independent draws: the gripper's share is the same whichever component the arm came from
    assert abs(grip_from_teacher[arm_from_teacher].mean() - grip_from_teacher[~arm_from_teacher].mean()) < 0.04
    assert METHODS["r-crr"].gripper_beta is None  # the paper's joint mixture stays the default
    with pytest.raises(ValueError, match="gripper_beta must be in"):
        get_method("r-crr", gripper_beta=1.5)
    with pytest.raises(ValueError, match="teacher mixture"):
        get_method("crr", gripper_beta=0.5)


def test_teacher_prior_samples_stored_teacher():
    batch = {"teacher": _dist(0.3, 0.1, 500)}
    prior = sample_prior(METHODS["dagger"], batch, _dist(0.0, 1.0, 500), jax.random.PRNGKey(2), 20)
    np.testing.assert_allclose(prior[..., :4].mean(), 0.3, atol=0.01)
    np.testing.assert_allclose(prior[..., :4].std(), 0.1, atol=0.01)


def test_sample_actions_law():
    dist = _dist(0.9, 0.5, 1000)
    dist["gripper_logits"] = jnp.tile(jnp.array([[0.0, np.log(3.0)]], jnp.float32), (1000, 1))  # p(close) = 3/4
    a = sample_actions(dist, jax.random.PRNGKey(3), 10)
    assert a.shape == (1000, 10, 5) and a.dtype == jnp.float32
    assert float(a[..., :4].max()) <= 1.0 and float(a[..., :4].min()) >= -1.0  # clipped like the env
    assert set(np.unique(np.asarray(a[..., 4]))) == {0.0, 1.0}
    assert abs(float(a[..., 4].mean()) - 0.75) < 0.02


def test_awac_schedule_values():
    s = AWAC
    # paper steps / 1.1M: temperature 1 until 400k, 0.1 from 500k; offline only until 500k, 20% from 1.1M
    for step, temp, offline in [
        (0, 1.0, 1.0),
        (400_000, 1.0, 1.0),
        (450_000, 0.55, 1.0),
        (500_000, 0.1, 1.0),
        (800_000, 0.1, 0.6),
        (1_100_000, 0.1, 0.2),
        (2_000_000, 0.1, 0.2),
    ]:
        p = step / 1_100_000
        np.testing.assert_allclose(s.temperature(p), temp, rtol=1e-6)
        np.testing.assert_allclose(s.offline_fraction(p), offline, rtol=1e-6)
    np.testing.assert_allclose(s.online_start * 1_100_000, 500_000)
    # also usable inside jit
    np.testing.assert_allclose(jax.jit(lambda p: s.temperature(p, jnp))(450_000 / 1_100_000), 0.55, rtol=1e-6)
    with pytest.raises(ValueError, match="increase"):
        AwacSchedule(online_start=0.8, mix_end=0.5)


def test_offline_fraction_per_data_source():
    assert METHODS["bc"].offline_fraction(0.3) == 1.0
    assert METHODS["dagger"].offline_fraction(0.3) == 0.0
    assert METHODS["r-crr"].offline_fraction(0.3) == 0.5
    assert METHODS["awac"].offline_fraction(0.3) == 1.0
    assert METHODS["r-crr"].temperature_at(0.9) == METHODS["r-crr"].temperature
    np.testing.assert_allclose(METHODS["awac"].temperature_at(1.0), 0.1)
