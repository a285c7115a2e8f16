"""A student that starts as its teacher (actor_init='teacher', robotime/run/warm_start.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from robotime.config import ConfigError, RunConfig
from robotime.data.episodes import EpisodeStore
from robotime.run.loop import Run, train
from robotime.teachers.registry import make_teacher
from tiny_runs import tiny_run

GENERALIST_NETWORK = dict(hidden=(256, 256))  # the shipped generalist's layer sizes


def test_a_student_started_from_the_teacher_acts_its_first_episode_as_the_teacher(tmp_path):
    # one teacher episode, one student episode acted before any gradient step
    run = tiny_run(tmp_path / "warm", method="r-crr", task="ministack", triplet="2", teacher="generalist", budget=2,
                   offline_fraction=0.5, updates_per_step=0.01, actor_init="teacher", **GENERALIST_NETWORK)
    (episode, _), = EpisodeStore(run / "online").episodes()
    for part in ("mean", "std", "gripper_logits"):
        np.testing.assert_allclose(episode["behaviour"][part], episode["teacher"][part], atol=1e-5)
    teacher = make_teacher("ministack", "generalist", "2")
    stored = json.loads((run / "normalizer.json").read_text())
    for key, mean in teacher.normalizer.mean.items():
        np.testing.assert_allclose(stored["mean"][key], mean)
        np.testing.assert_allclose(stored["std"][key], teacher.normalizer.std[key])


def test_a_student_started_at_random_does_not_act_as_the_teacher(tmp_path):
    run = tiny_run(tmp_path / "cold", method="r-crr", task="ministack", triplet="2", teacher="generalist", budget=2,
                   offline_fraction=0.5, updates_per_step=0.01, actor_init="random", **GENERALIST_NETWORK)
    (episode, _), = EpisodeStore(run / "online").episodes()
    assert not np.allclose(episode["behaviour"]["mean"], episode["teacher"]["mean"], atol=1e-2)


@pytest.mark.parametrize("settings, chosen, why", [
    (dict(teacher="generalist", **GENERALIST_NETWORK), "teacher", "robotime policy of the student's network"),
    (dict(teacher="mastery", **GENERALIST_NETWORK), "random", "no robotime policy"),
    (dict(teacher="generalist", hidden=(32, 32)), "random", "network differs"),
    (dict(teacher="generalist", init_std=0.3, **GENERALIST_NETWORK), "random", "init_std"),  # same shapes
])
def test_an_unset_actor_init_is_decided_by_the_teacher_recorded_and_kept_on_resume(tmp_path, settings, chosen, why):
    config = RunConfig(method="r-crr", task="ministack", triplet="2", budget=2, offline_fraction=0.5,
                       dataset_cache=str(tmp_path / "datasets"), **settings)
    assert config.actor_init is None
    run = Run(config, tmp_path / "run", show_progress=False)
    assert run.config.actor_init == chosen and why in run.actor_init_line
    assert RunConfig.load(tmp_path / "run" / "config.json").actor_init == chosen
    again = Run(config, tmp_path / "run", show_progress=False)  # a resume keeps what config.json recorded
    assert again.config.actor_init == chosen and again.actor_init_line is None


@pytest.mark.parametrize("settings, names", [
    (dict(teacher="mastery", **GENERALIST_NETWORK), "no robotime policy"),  # a scripted teacher has no weights
    (dict(teacher="generalist", hidden=(32, 32)), "network differs"),
    (dict(teacher="generalist", student_previous_action="gripper", **GENERALIST_NETWORK), "previous_action"),
])
def test_a_teacher_the_student_cannot_start_from_is_refused_before_any_episode(tmp_path, settings, names):
    config = RunConfig(method="r-crr", task="ministack", triplet="2", budget=2, offline_fraction=0.5,
                       actor_init="teacher", dataset_cache=str(tmp_path / "datasets"), **settings)
    with pytest.raises(ConfigError, match=names):
        train(config, tmp_path / "run", show_progress=False)
    assert not (tmp_path / "datasets").exists() or not any((tmp_path / "datasets").rglob("*.npz"))
    assert not (tmp_path / "run" / "online").exists() or not any((tmp_path / "run" / "online").iterdir())


def test_with_actor_replaces_the_actor_its_target_and_its_optimiser_and_nothing_else():
    import jax

    from robotime.agents import Learner
    from test_learner import CONFIG, SPEC, STATE_KEYS, make_batch

    learner = Learner("r-crr-target", SPEC, CONFIG, obs_keys=STATE_KEYS)
    trained, _ = learner.update(learner.init(jax.random.PRNGKey(0)), make_batch(), jax.random.PRNGKey(2))
    assert any(np.any(np.asarray(x)) for x in jax.tree.leaves(trained.actor_opt_state))
    other = learner.init(jax.random.PRNGKey(1)).actor_params
    state = learner.with_actor(trained, other)
    for got, want in ((state.actor_params, other), (state.target_actor_params, other),
                      (state.critic_params, trained.critic_params)):
        jax.tree.map(np.testing.assert_array_equal, got, want)
    assert not any(np.any(np.asarray(x)) for x in jax.tree.leaves(state.actor_opt_state))  # Adam starts anew
