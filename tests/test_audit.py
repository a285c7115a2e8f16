"""The critic audit: exact state restoration by replay, checked at every rollout's start,
and the audit's records."""

import json

import numpy as np
import pytest

from robotime.cli import main
from robotime.config import RunConfig
from robotime.data.episodes import EpisodeStore
from robotime.run.collect import collect_teacher_episodes
from robotime.run.datasets import dataset_dir
from robotime.study import audit
from robotime.study.audit import StateNotRestored, restore
from robotime.tasks.ministack.env import MiniStackEnv
from tiny_runs import tiny_run


@pytest.fixture(scope="module")
def rcrr_run(tmp_path_factory):
    return tiny_run(tmp_path_factory.mktemp("audit") / "r-crr", method="r-crr", budget=2, offline_fraction=0.5,
                    updates_per_step=0.02)


def test_replaying_a_stored_episode_restores_its_exact_state(rcrr_run):
    ep, meta = EpisodeStore(rcrr_run / "online").load(0)
    env = MiniStackEnv(triplet="1")
    for t in (0, 37, len(ep["actions"]) - 1):
        stored = {k: v[t] for k, v in ep["obs"].items()}
        obs = restore(env, meta["seed"], ep["actions"][:t], stored)
        assert all(np.array_equal(obs[k], stored[k]) for k in stored)
        following, *_ = env.step(ep["actions"][t])  # the same next observation as the original episode
        assert all(np.array_equal(following[k], ep["obs"][k][t + 1]) for k in following)
    with pytest.raises(StateNotRestored, match="did not reach the stored state"):
        restore(env, meta["seed"] + 1, ep["actions"][:5], {k: v[5] for k, v in ep["obs"].items()})


def _stored_episodes_by_seed(run_dir) -> dict[int, dict]:
    """Every episode the audit can take states from (the run's student episodes and its
    teacher dataset), by its reset seed."""
    stores = [EpisodeStore(run_dir / "online"), EpisodeStore(dataset_dir(RunConfig.load(run_dir / "config.json")))]
    episodes = [(int(meta["seed"]), ep) for store in stores for ep, meta in store.episodes()]
    assert len({seed for seed, _ in episodes}) == len(episodes)  # a seed names one episode
    return dict(episodes)


def test_the_audit_rolls_every_candidate_out_from_the_stored_state_and_writes_q_and_returns(rcrr_run, tmp_path,
                                                                                             monkeypatch):
    restored = []  # (seed, replayed actions, the stored observation given to check, the observation reached)

    def recording_restore(env, seed, actions, stored_obs=None):
        obs = restore(env, seed, actions, stored_obs)
        restored.append((seed, np.array(actions), stored_obs, obs))
        return obs

    monkeypatch.setattr(audit, "restore", recording_restore)
    assert main(["audit", str(rcrr_run), "--states", "3", "--candidates", "3", "--rollouts", "1", "--quiet",
                 "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "audit.json").read_text())
    assert len(result["per_state"]) == 3 and (tmp_path / "audit.png").exists()
    for record in result["per_state"]:
        assert len(record["q"]) == len(record["mc_return"]) == 3
        assert all(0.0 <= g <= 100.0 for g in record["mc_return"])
        assert record["regret"] == pytest.approx(max(record["mc_return"]) - record["mc_return"][int(np.argmax(record["q"]))])
    assert result["summary"]["states"] == 3

    # Each state is restored once for the critic's Q, then once per candidate's rollout; every one
    # is checked against the stored observation, and reaches the episode's own observation there.
    assert len(restored) == 3 * (1 + 3)
    assert [len(actions) for _, actions, _, _ in restored[::4]] == [r["t"] for r in result["per_state"]]
    episodes = _stored_episodes_by_seed(rcrr_run)
    for seed, actions, stored_obs, obs in restored:
        assert stored_obs is not None, "a restore whose state nobody checked"
        episode, t = episodes[seed], len(actions)
        np.testing.assert_array_equal(actions, episode["actions"][:t])
        for key, value in episode["obs"].items():
            np.testing.assert_array_equal(obs[key], value[t], err_msg=f"{key} at step {t} of seed {seed}")


def test_a_rollout_that_does_not_start_from_the_stored_state_stops_the_audit(rcrr_run, tmp_path, monkeypatch,
                                                                           capsys):
    """An environment that does not repeat itself (the second reset with a seed starts elsewhere):
    the state the critic scores is restored right, but the candidates' rollouts are not, and
    the audit refuses instead of reporting their returns."""
    seeds = []
    reset = MiniStackEnv.reset

    def unrepeatable_reset(env, *, seed=None, options=None):
        again = seed is not None and seed in seeds
        seeds.append(seed)
        return reset(env, seed=seed + 1 if again else seed, options=options)

    monkeypatch.setattr(MiniStackEnv, "reset", unrepeatable_reset)
    assert main(["audit", str(rcrr_run), "--states", "1", "--candidates", "2", "--rollouts", "1", "--quiet",
                 "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "robotime audit: error: replaying the" in err and "did not reach the stored state" in err
    repeated = {s for s in seeds if s is not None and seeds.count(s) > 1}
    assert len(repeated) == 1  # one state audited: restored right for its Q, then wrong for its first rollout
    seed = repeated.pop()
    assert seeds.count(seed) == 2 and f"from seed {seed}" in err
    assert not (tmp_path / "audit.json").exists()


def test_the_audit_takes_teacher_states_only_from_the_episodes_the_run_trained_on(tmp_path, monkeypatch):
    """A dataset cache that a larger budget grew holds teacher episodes the run never saw."""
    config = RunConfig(method="r-crr", budget=2, offline_fraction=0.5, dataset_cache=str(tmp_path / "datasets"))
    grown = collect_teacher_episodes(config.run, 4, dataset_dir(config), show_progress=False)
    trained_on = {int(grown.load(slot)[1]["seed"]) for slot in grown.indices()[: config.n_offline]}
    run = tiny_run(tmp_path / "r-crr", method="r-crr", budget=2, offline_fraction=0.5, updates_per_step=0.02)
    student = {int(meta["seed"]) for _, meta in EpisodeStore(run / "online").episodes()}
    seeds = []

    def recording_restore(env, seed, actions, stored_obs=None):
        seeds.append(int(seed))
        return restore(env, seed, actions, stored_obs)

    monkeypatch.setattr(audit, "restore", recording_restore)
    audit.audit_run(run, states=12, candidates=2, rollouts=1, show_progress=False)
    assert set(seeds) <= trained_on | student and set(seeds) & trained_on  # teacher states, the trained-on ones


def test_the_audit_scores_an_ensembles_candidates_by_the_members_mean(tmp_path):
    run = tiny_run(tmp_path / "r-crr-e2", method="r-crr", budget=2, offline_fraction=0.5, updates_per_step=0.02,
                   ensemble=2, critic_layer_norm=True)
    result = audit.audit_run(run, states=2, candidates=3, rollouts=1, show_progress=False)
    assert [len(record["q"]) for record in result["per_state"]] == [3, 3]


def test_a_run_without_a_critic_is_refused(tmp_path, capsys):
    out = tiny_run(tmp_path / "bc", method="bc", budget=1, offline_fraction=1.0, offline_updates=2)
    assert main(["audit", str(out), "--quiet"]) == 2
    assert "has no critic to audit" in capsys.readouterr().err
