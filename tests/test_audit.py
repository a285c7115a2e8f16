"""The critic audit: exact state restoration by replay, and the audit's records."""

import json

import numpy as np
import pytest

from robotime.cli import main
from robotime.data.episodes import EpisodeStore
from robotime.study.audit import restore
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
    with pytest.raises(RuntimeError, match="did not reach the stored state"):
        restore(env, meta["seed"] + 1, ep["actions"][:5], {k: v[5] for k, v in ep["obs"].items()})


def test_the_audit_writes_q_and_monte_carlo_returns_per_state(rcrr_run, tmp_path):
    assert main(["audit", str(rcrr_run), "--states", "3", "--candidates", "3", "--rollouts", "1", "--quiet",
                 "--out", str(tmp_path)]) == 0
    audit = json.loads((tmp_path / "audit.json").read_text())
    assert len(audit["per_state"]) == 3 and (tmp_path / "audit.png").exists()
    for record in audit["per_state"]:
        assert len(record["q"]) == len(record["mc_return"]) == 3
        assert all(0.0 <= g <= 100.0 for g in record["mc_return"])
        assert record["regret"] == pytest.approx(max(record["mc_return"]) - record["mc_return"][int(np.argmax(record["q"]))])
    assert audit["summary"]["states"] == 3


def test_a_run_without_a_critic_is_refused(tmp_path, capsys):
    out = tiny_run(tmp_path / "bc", method="bc", budget=1, offline_fraction=1.0, offline_updates=2)
    assert main(["audit", str(out), "--quiet"]) == 2
    assert "has no critic to audit" in capsys.readouterr().err
