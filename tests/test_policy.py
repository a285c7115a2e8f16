"""A trained policy as a file and a teacher: round trip, mismatch errors, runs taught by one."""

import json
import shutil
from pathlib import Path

import gymnasium as gym
import jax
import numpy as np
import pytest

from robotime.cli import main
from robotime.config import ConfigError, RunConfig
from robotime.policy import POLICY_VERSION, PolicyError, load_policy
from robotime.run.datasets import dataset_name
from robotime.run.loop import train
from robotime.run.names import check_names
from robotime.run.trained import load_trained
from robotime.tasks.ministack.env import MiniStackEnv
from robotime.spaces import batch_obs
from robotime.teachers.registry import GENERALIST_FILE, make_teacher, teacher_version
from tiny_runs import TINY, tiny_run


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """A tiny BC run that sees its last gripper command (so that path is covered too)."""
    return tiny_run(tmp_path_factory.mktemp("runs") / "bc", method="bc", budget=2, offline_fraction=1.0,
                    offline_updates=10, student_previous_action="gripper")


def _observations(n: int, triplet: str = "4") -> dict[str, np.ndarray]:
    env = MiniStackEnv(triplet=triplet)
    obs = [env.reset(seed=s)[0] for s in range(n)]
    return {k: np.stack([o[k] for o in obs]) for k in obs[0]}


def test_the_exported_file_gives_the_run_students_distribution(trained_run, tmp_path):
    run, learner, state = load_trained(trained_run)
    obs = _observations(5)
    expected = jax.device_get(learner.actor.apply(state.actor_params, run.student_obs(obs)))
    assert main(["export-policy", str(trained_run), "--out", str(tmp_path / "p.policy")]) == 0
    for policy in (load_policy(trained_run), load_policy(tmp_path / "p.policy")):
        dist = policy(obs)
        for key, value in expected.items():
            np.testing.assert_allclose(dist.params()[key], value, atol=1e-6)
        one = {k: v[0] for k, v in obs.items()}
        np.testing.assert_allclose(policy.act(one), dist.mode()[0], atol=1e-6)
        assert policy.act(one, deterministic=False, rng=np.random.default_rng(0)).shape == (5,)
    assert load_policy(trained_run).digest == load_policy(tmp_path / "p.policy").digest
    assert load_policy(tmp_path / "p.policy").source["method"] == "bc"


def test_mismatched_observations_are_one_line_errors_naming_what_differs(trained_run):
    policy = load_policy(trained_run)
    obs = _observations(2)
    with pytest.raises(PolicyError, match=r"lacks the keys \['objects'\]"):
        policy({k: v for k, v in obs.items() if k != "objects"})
    with pytest.raises(PolicyError, match=r"'proprio' has per-step shape \(3,\)"):
        policy({**obs, "proprio": obs["proprio"][:, :3]})
    assert load_policy(trained_run, env=MiniStackEnv(triplet="2")).digest == policy.digest  # fits: loads
    with pytest.raises(PolicyError, match=r"it lacks \['object_sizes', 'objects'\]"):
        load_policy(trained_run, env=MiniStackEnv(triplet="2", obs_mode="vision"))


def test_corrupt_truncated_and_newer_policy_files_are_refused(trained_run, tmp_path):
    import flax.serialization

    good = load_policy(trained_run).to_bytes()
    (tmp_path / "junk.policy").write_bytes(b"\x00not a policy at all")
    (tmp_path / "cut.policy").write_bytes(good[: len(good) // 2])
    payload = flax.serialization.msgpack_restore(good)
    (tmp_path / "new.policy").write_bytes(flax.serialization.msgpack_serialize({**payload, "version": POLICY_VERSION + 1}))
    (tmp_path / "keys.policy").write_bytes(flax.serialization.msgpack_serialize({**payload, "behaviour": "{}"}))
    for name, message in [("junk", "not a robotime policy file"), ("cut", "not a robotime policy file"),
                          ("new", f"version {POLICY_VERSION + 1}; this robotime reads versions up to"),
                          ("keys", "truncated or corrupt")]:
        with pytest.raises(PolicyError, match=message):
            load_policy(tmp_path / f"{name}.policy")
    with pytest.raises(PolicyError, match="no policy file or run directory"):
        load_policy(tmp_path / "absent.policy")
    with pytest.raises(PolicyError, match="not a trained run directory"):
        load_policy(tmp_path)


def test_a_policy_file_teaches_a_run_and_keys_its_caches_by_its_weights(trained_run, tmp_path):
    path = load_policy(trained_run).save(tmp_path / "teacher.policy")
    config = RunConfig(**TINY, method="r-crr", budget=2, offline_fraction=0.5, updates_per_step=0.01,
                       teacher=str(path), dataset_cache=str(tmp_path / "datasets"))
    assert f"policy-{teacher_version('ministack', str(path))}" in dataset_name(config)
    assert teacher_version("ministack", str(path)) == f"sha-{load_policy(path).digest}"
    result = train(config, tmp_path / "run", show_progress=False)
    assert result["teacher"] == str(path) and result["episodes_used"] == 2
    stored = json.loads(next((tmp_path / "datasets").glob("*/store.json")).read_text())
    assert stored["teacher_version"] == teacher_version("ministack", str(path))
    with pytest.raises(ConfigError, match="no policy file or run directory at .*absent.policy"):
        check_names(RunConfig(teacher=str(tmp_path / "absent.policy")))


def test_the_shipped_generalist_is_a_policy_that_acts_on_every_test_triplet():
    from robotime.run.evaluate import evaluate

    assert GENERALIST_FILE.stat().st_size < 4e6
    teacher = make_teacher("ministack", "generalist", "1")
    recorded = json.loads((Path(__file__).parents[1] / "benchmarks/results/generalist/teacher.json").read_text())
    assert teacher.digest == recorded["digest"]  # the file make_generalist.py wrote and measured
    assert teacher.source["triplet"] == "train" and teacher.source["teacher"] == "mastery"
    for triplet in "12345":
        env = MiniStackEnv(triplet=triplet)
        result = evaluate(env, lambda o: teacher(batch_obs(o)).mode()[0], 1, show_progress=False)
        assert result.episodes == 1


def test_a_policy_acts_in_the_environments_units_and_in_its_own_on_request(trained_run, tmp_path):
    import flax.serialization

    assert json.loads((trained_run / "action_bounds.json").read_text()) == {"low": [-1.0] * 4, "high": [1.0] * 4}
    # A run on an environment whose arm moves in [-2, 2] records those bounds, as this copy does.
    wide = gym.wrappers.RescaleAction(MiniStackEnv(triplet="4"), np.float32([-2] * 4 + [0]), np.float32([2] * 4 + [1]))
    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    (run / "action_bounds.json").write_text(json.dumps({"low": [-2.0] * 4, "high": [2.0] * 4}))
    policy, in_env = load_policy(run), load_policy(run, env=wide)
    obs = {k: v[0] for k, v in _observations(1).items()}
    own = policy.act(obs, units="normalised")
    np.testing.assert_allclose(policy.act(obs), in_env.act(obs), atol=1e-6)  # the env's units, with env or without
    np.testing.assert_allclose(policy.act(obs), np.append(2.0 * own[:4], own[4]), atol=1e-6)
    dist, dist_own = policy.distribution(obs), policy.distribution(obs, units="normalised")
    np.testing.assert_allclose(dist.mean, 2.0 * dist_own.mean, atol=1e-6)
    np.testing.assert_allclose(dist.std, 2.0 * dist_own.std, atol=1e-6)
    np.testing.assert_allclose(dist.mode(), policy.act(obs), atol=1e-6)
    np.testing.assert_allclose(policy.controller()(obs)[:4], 2.0 * policy.controller(units="normalised")(obs)[:4],
                               atol=1e-6)
    np.testing.assert_allclose(policy(_observations(1)).mean[0], dist_own.mean, atol=1e-6)  # a teacher: [-1, 1]
    saved = load_policy(policy.save(tmp_path / "wide.policy"))  # the file records the bounds
    np.testing.assert_allclose(saved.act(obs), policy.act(obs), atol=1e-6)
    assert saved.digest == load_policy(trained_run).digest  # the bounds change no behaviour in its own units
    with pytest.raises(PolicyError, match=r"action bounds \[-1\. -1\. -1\. -1\.\] to \[1\. 1\. 1\. 1\.\] are not "
                                          r"those the policy was trained in, \[-2\. -2\. -2\. -2\.\]"):
        load_policy(run, env=MiniStackEnv(triplet="4"))
    with pytest.raises(PolicyError, match=r"units='raw': choose one of \('env', 'normalised'\)"):
        policy.act(obs, units="raw")
    # A file of version 1 records no bounds: it acts in [-1, 1], or in the bounds of the env it is loaded with.
    payload = flax.serialization.msgpack_restore(saved.to_bytes())
    del payload["action_bounds"]
    (tmp_path / "v1.policy").write_bytes(flax.serialization.msgpack_serialize({**payload, "version": 1}))
    assert POLICY_VERSION == 2 and load_policy(tmp_path / "v1.policy").action_bounds is None
    np.testing.assert_allclose(load_policy(tmp_path / "v1.policy").act(obs), own, atol=1e-6)
    np.testing.assert_allclose(load_policy(tmp_path / "v1.policy", env=wide).act(obs), policy.act(obs), atol=1e-6)
