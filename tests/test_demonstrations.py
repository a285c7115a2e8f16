"""Demonstrations as teacher data: a Minari dataset written by Minari's own DataCollector (not
robotime's export) on InvertedPendulum-v5 trains BC directly and R-CRR with a teacher trained
from it (teacher 'bc:DATASET'); a run that would query a teacher it lacks is refused."""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import gymnasium as gym
import minari
import numpy as np
import pytest

from robotime.config import ConfigError, RunConfig
from robotime.data.demonstrations import episode_of, open_demonstrations
from robotime.data.episodes import EpisodeStore, StoreError
from robotime.distributions import ActionLayout
from robotime.policy import load_policy
from robotime.run.loop import train
from robotime.study.audit import audit_run

STEPS, EPISODES = 20, 6
TINY = dict(hidden=(32, 32), batch_size=16, eval_episodes=2, eval_episodes_during=1, critic_v_min=0.0,
            critic_v_max=100.0)  # the returns of a reward of 1 a step, at 0.99
OFFLINE = dict(offline_updates=20, offline_eval_every=5)  # BC's, and a teacher's trained from demonstrations


def pendulum() -> gym.Env:
    return gym.make("InvertedPendulum-v5", max_episode_steps=STEPS)


def balance(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A noisy PD controller of the pole, in the environment's units (torque in [-3, 3])."""
    return np.clip([10 * obs[1] + obs[3] + 0.5 * obs[0] + 0.3 * rng.normal()], -3, 3).astype(np.float32)


@pytest.fixture(scope="module")
def demonstrations(tmp_path_factory) -> Path:
    """The directory of a Minari dataset of EPISODES demonstrations, made by ``minari.DataCollector``."""
    root = tmp_path_factory.mktemp("minari")
    env, rng = minari.DataCollector(pendulum()), np.random.default_rng(0)
    for seed in range(EPISODES):
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            obs, _, terminated, truncated, _ = env.step(balance(obs, rng))
            done = terminated or truncated
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        with warnings.catch_warnings():  # Minari asks for an author, a permalink, ...
            warnings.simplefilter("ignore", UserWarning)
            env.create_dataset("lab/pendulum-v0", algorithm_name="pd")
    finally:
        os.environ.pop("MINARI_DATASETS_PATH") if old is None else os.environ.update(MINARI_DATASETS_PATH=old)
    return root / "lab" / "pendulum-v0"


def test_a_demonstration_becomes_an_episode_in_the_policys_units_with_unknown_distributions(demonstrations):
    dataset = open_demonstrations(str(demonstrations))
    data = dataset[0]
    spec = {"state": {"shape": [4], "dtype": "float64"}}
    ep = episode_of(data, spec, ActionLayout(1, gripper=False), (np.float32([-3.0]), np.float32([3.0])))
    np.testing.assert_allclose(ep["actions"], np.asarray(data.actions) / 3.0, rtol=1e-6)
    np.testing.assert_array_equal(ep["obs"]["state"], data.observations)
    assert ep["rewards"].tolist() == ep["shaped_rewards"].tolist() == [1.0] * len(data.actions)
    assert ep["discounts"].tolist() == [0.0 if t else 1.0 for t in data.terminations]
    assert all(np.isnan(v).all() for d in ("behaviour", "teacher") for v in ep[d].values())
    with pytest.raises(StoreError, match=r"observes \['proprio'\] \(missing \['proprio'\]\)"):
        episode_of(data, {"proprio": {"shape": [4], "dtype": "float64"}}, ActionLayout(1, gripper=False),
                   (np.float32([-3.0]), np.float32([3.0])))


def test_bc_trains_on_the_demonstrations_with_no_teacher(demonstrations, tmp_path):
    config = RunConfig(method="bc", teacher="none", demonstrations=str(demonstrations), budget=4,
                       offline_fraction=1.0, **TINY, **OFFLINE)
    result = train(config, tmp_path / "bc", env=pendulum(), show_progress=False)
    assert result["episodes_used"] == result["offline_episodes"] == 4 and result["teacher_success"] is None
    store = EpisodeStore(tmp_path / "bc" / "offline")
    first, meta = store.load(0)
    assert len(store) == 4 and meta["policy"] == "demonstrations" and np.isnan(first["teacher"]["mean"]).all()
    with pytest.raises(StoreError, match="hold 6 episodes, and the run's teacher data takes 8"):
        train(RunConfig(**{**config.settings(), "budget": 8}), tmp_path / "more", env=pendulum(), show_progress=False)


def test_r_crr_learns_from_the_demonstrations_and_a_bc_teacher_trained_from_them(demonstrations, tmp_path, capsys):
    out = tmp_path / "r-crr"
    config = RunConfig(method="r-crr", teacher=f"bc:{demonstrations}", budget=4, offline_fraction=0.5,
                       updates_per_step=0.2, eval_every=4, num_samples=4, checkpoint_every=1, **TINY, **OFFLINE)
    assert config.demonstrations == str(demonstrations)  # bc:DATASET's demonstrations are the teacher data too
    result = train(config, out, env=pendulum(), show_progress=False)
    assert result["offline_episodes"] == result["online_episodes"] == 2 and result["teacher_success"] is not None
    teacher_run = json.loads((out / "teacher" / "result.json").read_text())
    assert teacher_run["method"] == "bc" and teacher_run["offline_episodes"] == EPISODES  # every demonstration
    demo, _ = EpisodeStore(out / "offline").load(0)
    teacher = load_policy(out / "teacher").distribution({"state": demo["obs"]["state"][:-1]}, units="normalised")
    np.testing.assert_allclose(demo["teacher"]["mean"], teacher.mean, rtol=1e-5)
    np.testing.assert_array_equal(demo["behaviour"]["mean"], demo["teacher"]["mean"])
    # InvertedPendulum rewards every step: the run takes one-step TD targets, says so and records it.
    assert json.loads((out / "config.json").read_text())["learner"]["critic"]["n_step"] == 1
    assert "n_step=1 for a dense reward: its reward is 1 at the check step" in capsys.readouterr().out
    again = train(config, out, env=pendulum(), show_progress=False)  # finished: read back, nothing retrained
    assert again == result
    audit = audit_run(out, states=2, candidates=2, rollouts=1, show_progress=False)
    assert {record["source"] for record in audit["per_state"]} == {"student"}  # no demonstration has a seed


def test_on_demonstrations_alone_a_method_that_queries_a_teacher_is_refused_and_crr_mixed_runs(demonstrations,
                                                                                              tmp_path):
    with pytest.raises(ConfigError, match=r"r-crr learns from the teacher's distribution and the distribution of the "
                                          r"policy that acted the teacher data, and teacher 'none'.*'bc:"):
        RunConfig(method="r-crr", teacher="none", demonstrations=str(demonstrations))
    config = RunConfig(method="crr-mixed", teacher="none", demonstrations=str(demonstrations), budget=4,
                       offline_fraction=0.5, updates_per_step=0.2, eval_every=4, num_samples=4, **TINY)
    result = train(config, tmp_path / "crr-mixed", env=pendulum(), show_progress=False)
    assert result["online_episodes"] == 2 and result["teacher_success"] is None
    student, _ = EpisodeStore(tmp_path / "crr-mixed" / "online").load(0)
    assert np.isnan(student["teacher"]["mean"]).all() and np.isfinite(student["behaviour"]["mean"]).all()


def test_a_dataset_robotime_wrote_is_teacher_data_not_demonstrations(tmp_path):
    from synthetic import synthetic_episode, synthetic_meta, synthetic_spec

    from robotime.data.minari_io import export_minari

    store = EpisodeStore(tmp_path / "store", synthetic_spec())
    store.append(synthetic_episode(np.random.default_rng(0), 3), synthetic_meta())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        export_minari(store.directory, "robotime/own-v0", minari_root=tmp_path / "minari")
    with pytest.raises(StoreError, match="written by robotime .* import-minari"):
        open_demonstrations(str(tmp_path / "minari" / "robotime" / "own-v0"))
