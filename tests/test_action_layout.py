"""Action layouts: a stacking run is reproducible to the bit, and an environment with any
number of continuous dimensions and no gripper trains end to end."""

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import TimeLimit

from robotime.config import RunConfig
from robotime.data.episodes import EpisodeStore
from robotime.distributions import ActionDistribution, ActionLayout
from robotime.policy import load_policy
from robotime.run.loop import train

METRICS = ("actor_loss", "critic_loss", "q_mean", "weight_ess", "policy_std", "kl_mean", "temperature")


def _short_run(tmp_path: Path, method: str) -> dict:
    config = RunConfig(method=method, budget=4, offline_fraction=0.5, updates_per_step=1.0, hidden=(32, 32),
                       batch_size=16, num_samples=4, eval_episodes=2, eval_episodes_during=1, eval_every=100,
                       offline_eval_every=5, dataset_cache=str(tmp_path / "datasets"))
    result = train(config, tmp_path / method, show_progress=False)
    events = [json.loads(line) for line in (tmp_path / method / "metrics.jsonl").read_text().splitlines()]
    last = [e for e in events if e["kind"] == "train"][-1]
    return {"gradient_steps": result["gradient_steps"], "final_success": result["final_success"],
            "weights": load_policy(tmp_path / method).digest, **{k: last[k] for k in METRICS if k in last}}


@pytest.mark.parametrize("method", ["r-crr", "r-mpo"])
def test_a_short_stacking_run_is_reproducible_to_the_bit(tmp_path, method):
    """The same config gives the same trained weights (their digest), training metrics and
    success twice, each run collecting its own teacher data: what resuming and comparing runs
    on one machine rely on. (Numbers pinned in a file would hold on one machine only: XLA's
    float rounding differs between processors.)"""
    first = _short_run(tmp_path / "first", method)
    logged = set(METRICS) - ({"kl_mean"} if method == "r-crr" else set())  # R-CRR has no KL constraint
    assert logged <= first.keys(), "a training metric this comparison relies on is no longer logged"
    assert first == _short_run(tmp_path / "second", method)
    assert first["gradient_steps"] == 200 and all(np.isfinite(v) for k, v in first.items() if k != "weights")


class Reach(gym.Env):
    """A point in ``dims`` dimensions that must reach a target: observations ``position`` and
    ``target``; actions move the point, in [-0.5, 0.5] per dimension (so robotime rescales
    them), then, with ``gripper``, a gripper class the task ignores."""

    reward_range = (0.0, 1.0)  # the critic's support: [0, 100] at a discount of 0.99

    def __init__(self, dims: int, gripper: bool = False):
        self.dims, self.gripper = dims, gripper
        box = gym.spaces.Box(-1.0, 1.0, (dims,), np.float32)
        self.observation_space = gym.spaces.Dict({"position": box, "target": box})
        if gripper:  # a gripper's layout keeps its arm in [-1, 1] (run/contract.py)
            self.action_layout = ActionLayout(arm_dims=dims, gripper=True)
            self.action_space = gym.spaces.Box(np.float32([-1.0] * dims + [0.0]), np.ones(dims + 1, np.float32))
        else:
            self.action_space = gym.spaces.Box(-0.5, 0.5, (dims,), np.float32)

    def _obs(self) -> dict:
        return {"position": self.position.copy(), "target": self.target.copy()}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position = self.np_random.uniform(-1, 1, self.dims).astype(np.float32)
        self.target = self.np_random.uniform(-1, 1, self.dims).astype(np.float32)
        return self._obs(), {}

    def step(self, action):
        step = np.asarray(action[: self.dims], np.float32) * (0.5 if self.gripper else 1.0)
        self.position = np.clip(self.position + step, -1, 1).astype(np.float32)
        reached = float(np.linalg.norm(self.position - self.target) < 0.2)
        return self._obs(), reached, False, False, {}


class Pointing:
    """A teacher of ``Reach``: towards the target, in the policy's [-1, 1] units."""

    def __init__(self, layout: ActionLayout):
        self.layout = layout

    def __call__(self, obs):
        gap = np.clip(2.0 * (obs["target"] - obs["position"]), -1, 1).astype(np.float32)
        n = len(gap)
        logits = np.tile(np.float32([[1.0, -1.0]]), (n, 1)) if self.layout.gripper else np.zeros((n, 0), np.float32)
        return ActionDistribution(gap, np.full_like(gap, 0.1), logits)


@pytest.mark.parametrize("dims, gripper, method", [(3, False, "bc"), (3, False, "r-crr"), (2, False, "r-mpo"),
                                                   (7, True, "r-crr")])
def test_an_arm_of_any_size_with_or_without_a_gripper_trains_end_to_end(tmp_path, dims, gripper, method):
    layout = ActionLayout(dims, gripper)
    config = RunConfig(method=method, budget=4, offline_fraction=1.0 if method == "bc" else 0.5, offline_updates=50,
                       updates_per_step=1.0, hidden=(32, 32), batch_size=16, num_samples=4, eval_episodes=2,
                       eval_episodes_during=1, offline_eval_every=25, eval_every=100)
    result = train(config, tmp_path / "run", env=TimeLimit(Reach(dims, gripper), 12), teacher=Pointing(layout),
                   show_progress=False)
    assert result["episodes_used"] == 4 and result["task"] == "Reach"
    stores = [EpisodeStore(tmp_path / "run" / d) for d in ("offline", "online") if (tmp_path / "run" / d).exists()]
    for store in (s for s in stores if len(s)):
        episode = store.load(store.indices()[0])[0]
        assert store.layout == layout and episode["actions"].shape == (12, layout.action_dims)
        assert episode["behaviour"]["gripper_logits"].shape == (12, layout.gripper_classes)
    policy = load_policy(tmp_path / "run")  # in the environment's bounds, which the run recorded
    obs, _ = Reach(dims, gripper).reset(seed=1)
    bound = 1.0 if gripper else 0.5
    for units, within in (("normalised", 1.0), ("env", bound)):
        for acting in (policy.act(obs, units=units), policy.act(obs, deterministic=False, units=units),
                       policy.controller("switch", units=units)(obs)):
            assert acting.shape == (layout.action_dims,) and np.all(np.abs(acting[:dims]) <= within + 1e-6)
    in_env = load_policy(tmp_path / "run", env=Reach(dims, gripper))
    np.testing.assert_allclose(policy.act(obs), in_env.act(obs), atol=1e-6)  # with env or without: its units
    np.testing.assert_allclose(policy.act(obs)[:dims], bound * policy.act(obs, units="normalised")[:dims], atol=1e-6)
    assert np.array_equal(policy.act(obs)[dims:], policy.act(obs, units="normalised")[dims:])
    with pytest.raises(ValueError, match="the environment's actions are"):
        load_policy(tmp_path / "run", env=Reach(dims, not gripper))
    saved = load_policy(policy.save(tmp_path / "reach.policy"))
    assert saved.digest == policy.digest and saved.network.action == layout
    np.testing.assert_allclose(saved.distribution(obs).mean, policy.distribution(obs).mean, atol=1e-6)


def test_a_student_imitates_a_teacher_of_three_continuous_dimensions(tmp_path):
    layout = ActionLayout(3, gripper=False)
    config = RunConfig(method="bc", budget=30, offline_fraction=1.0, offline_updates=1500, hidden=(64, 64),
                       batch_size=64, eval_episodes=20, offline_eval_every=1500)
    result = train(config, tmp_path / "run", env=TimeLimit(Reach(3), 12), teacher=Pointing(layout),
                   show_progress=False)
    assert result["teacher_success"] >= 0.9
    assert result["final_success"] >= result["teacher_success"] - 0.15


def test_without_a_gripper_a_distribution_is_its_gaussian_part():
    rng = np.random.default_rng(0)
    mean, std = rng.uniform(-1, 1, (6, 3)).astype(np.float32), rng.uniform(0.1, 0.5, (6, 3)).astype(np.float32)
    logits = rng.normal(size=(6, 2)).astype(np.float32)
    with_gripper = ActionDistribution(mean, std, logits)
    without = ActionDistribution(mean, std, np.zeros((6, 0), np.float32))
    assert without.layout == ActionLayout(3, gripper=False) and with_gripper.layout == ActionLayout(3, gripper=True)
    actions = with_gripper.sample(rng)
    gripper_term = np.log(np.exp(logits) / np.exp(logits).sum(-1, keepdims=True))[np.arange(6), actions[:, 3].astype(int)]
    np.testing.assert_allclose(without.log_prob(actions[:, :3]), with_gripper.log_prob(actions) - gripper_term, rtol=1e-5)
    assert np.array_equal(without.mode(), np.clip(mean, -1, 1)) and without.sample(rng).shape == (6, 3)
    with pytest.raises(ValueError, match="gripper_logits must have shape"):
        ActionDistribution(mean, std, np.zeros((6, 3), np.float32))


class Declares(gym.Wrapper):
    """A user's wrapper that declares what robotime reads of an environment (its keyword arguments)."""

    def __init__(self, env: gym.Env, **declared):
        super().__init__(env)
        for name, value in declared.items():
            setattr(self, name, value)


def test_a_wrappers_declarations_are_read_the_outermost_winning():
    from robotime.run.contract import check_env, critic_support, episode_limit
    from robotime.spaces import action_layout
    from robotime.teachers.base import check_teacher

    gripper = ActionLayout(arm_dims=2, gripper=True)
    inner = Reach(2, gripper=True)  # declares ActionLayout(arm_dims=2, gripper=True) and reward_range (0, 1)
    inner.episode_steps = 40
    plain = Reach(2, gripper=True)
    del plain.action_layout  # declares none: its three action entries are continuous
    assert action_layout(plain) == ActionLayout(3, gripper=False)
    # action_layout: a wrapper's own, under another wrapper that declares nothing
    assert action_layout(TimeLimit(Declares(plain, action_layout=gripper), 9)) == gripper
    assert action_layout(Declares(inner, action_layout=ActionLayout(3, gripper=False))) == ActionLayout(3, False)
    assert action_layout(TimeLimit(inner, 9)) == gripper  # the environment's own, under a wrapper
    env = check_env(TimeLimit(Declares(plain, action_layout=gripper), 9))
    check_teacher(Pointing(gripper), env, env.reset(seed=0)[0])  # the teacher of the declared layout fits
    # episode_steps: the wrapper's over the environment's, and over a TimeLimit around it
    assert episode_limit(Declares(inner, episode_steps=7)) == 7 and episode_limit(inner) == 40
    assert episode_limit(TimeLimit(Declares(plain, episode_steps=7), 9)) == 7
    # reward_range: the wrapper's over the environment's (0, 1), which gives [0, 100]
    config = critic_support(RunConfig(discount=0.99), Declares(inner, reward_range=(-1.0, 0.0)))
    assert (config.critic_v_min, config.critic_v_max) == pytest.approx((-100.0, 0.0))
    assert critic_support(RunConfig(discount=0.99), Declares(inner)).critic_v_max == pytest.approx(100.0)
