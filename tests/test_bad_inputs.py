"""docs/bad-inputs.md against the real messages: every row's input is tried here and must
give the message the table shows ("…" stands for a part left out, such as a long list)."""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np
import pytest

from robotime.cli import main
from robotime.config import RunConfig
from robotime.run.names import check_names
from robotime.distributions import ActionDistribution, ActionLayout
from robotime.run.loop import train

DOC = Path(__file__).parents[1] / "docs" / "bad-inputs.md"
ROW = re.compile(r"^\| `([a-z0-9-]+)` \| (.*?) \| (.*?) \|$", re.M)


def _error(make: Callable[[], object]) -> str:
    try:
        make()
    except Exception as err:  # noqa: BLE001 - any error's message is what the user sees
        return str(err)
    raise AssertionError("no error")


def _cli(*argv: str) -> str:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(list(argv))
        except SystemExit as exit_:  # argparse's own errors
            code = exit_.code
    assert code == 2
    return err.getvalue().strip().splitlines()[-1]


class _Env(gym.Env):
    """A user's environment with one thing wrong at a time (the class attributes)."""

    observation_space: gym.Space = gym.spaces.Box(-1, 1, (3,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (5,), np.float32)
    info = {"success": False, "sparse_reward": 0.0, "shaped_reward": 0.0}

    def reset(self, *, seed=None, options=None):
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, dict(self.info)


def _env(limit: int | None = 10, **wrong) -> gym.Env:
    env = type("UserEnv", (_Env,), wrong)()
    return gym.wrappers.TimeLimit(env, limit) if limit else env


def _check(env: gym.Env) -> None:
    from robotime.run.contract import check_env

    check_env(env)


def _support(env: gym.Env) -> None:
    from robotime.run.contract import critic_support

    critic_support(RunConfig(), env)


def _config_file(data: dict) -> str:
    Path("run").mkdir(exist_ok=True)
    Path("run/config.json").write_text(json.dumps(data))
    return _error(lambda: RunConfig.load("run/config.json"))


def _older_config() -> str:
    old = RunConfig().to_dict()
    del old["learner"]["critic"]["td_next_action"]
    return _config_file(old)


def _load_policy(path: str) -> str:
    from robotime.policy import load_policy

    return _error(lambda: load_policy(path))


def _cli_warning(*argv: str) -> str:
    """The warning line of a command whose run is stopped as soon as it starts (nothing collected)."""
    from unittest import mock

    from robotime.run.loop import Run

    err = io.StringIO()
    with mock.patch.object(Run, "_check_before_collecting", side_effect=ValueError("stopped before collecting")), \
            contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        assert main(list(argv)) == 2
    return next(line for line in err.getvalue().splitlines() if ": warning: " in line)


class _Teacher:
    """A user's teacher of ``_Env``'s five continuous dimensions, its mean and std as given."""

    def __init__(self, mean: list[float], std: list[float]):
        self.mean, self.std = np.float32([mean]), np.float32([std])

    def __call__(self, obs):
        n = len(obs["state"])
        return ActionDistribution(np.repeat(self.mean, n, 0), np.repeat(self.std, n, 0), np.zeros((n, 0), np.float32))


def _teach(teacher: _Teacher) -> str:
    config = RunConfig(method="bc", budget=2, offline_fraction=1.0)
    return _error(lambda: train(config, "run", env=_env(reward_range=(0.0, 1.0)), teacher=teacher, show_progress=False))


def _object_run() -> str:
    """``robotime audit`` of a run trained in Python on env and teacher objects without entries."""
    Path("run").mkdir()
    Path("run/config.json").write_text(json.dumps(RunConfig(env="<Plain>", teacher="<_Still>").to_dict()))
    for name in ("checkpoint.msgpack", "normalizer.json"):
        Path("run", name).write_text("")
    return _cli("audit", "run")


def _env_dataset_into_a_cache() -> str:
    """``robotime import-minari --dataset-cache`` of a dataset collected on an env of one's own."""
    from robotime.data.episodes import EpisodeStore
    from robotime.data.minari_io import export_minari
    from synthetic import synthetic_episode, synthetic_meta, synthetic_spec

    spec = {k: v for k, v in synthetic_spec(env="robotime/MiniStack-v0", env_kwargs={}).items()
            if k not in ("task", "triplet")}
    store = EpisodeStore("store", spec)
    store.append(synthetic_episode(np.random.default_rng(0), length=3), synthetic_meta())
    export_minari("store", "me/own-v0", minari_root="minari")
    return _cli("import-minari", "me/own-v0", "--dataset-cache", "cache")


def _store(path: str) -> str:
    from robotime.data.episodes import EpisodeStore

    return _error(lambda: EpisodeStore(path))


CASES: dict[str, Callable[[], str]] = {
    "config-method": lambda: _error(lambda: RunConfig(method="sac")),
    "config-budget-type": lambda: _error(lambda: RunConfig(budget="4")),
    "config-hidden-type": lambda: _error(lambda: RunConfig(hidden="256,256")),
    "config-budget-zero": lambda: _error(lambda: RunConfig(budget=0)),
    "config-no-teacher-episodes": lambda: _error(lambda: RunConfig(method="r-crr", budget=1, offline_fraction=0.5)),
    "config-offline-only": lambda: _error(lambda: RunConfig(method="bc", offline_fraction=0.5)),
    "config-triplet": lambda: _error(lambda: check_names(RunConfig(triplet="9"))),
    "config-eta": lambda: _error(lambda: RunConfig(eta=0.0)),
    "config-td-next-action": lambda: _error(lambda: RunConfig(td_next_action="greedy")),
    "config-task": lambda: _error(lambda: check_names(RunConfig(task="nope"))),
    "config-teacher": lambda: _error(lambda: check_names(RunConfig(teacher="nobody"))),
    "config-obs-mode": lambda: _error(lambda: RunConfig(obs_mode="depth")),
    "config-teacher-none": lambda: _error(lambda: RunConfig(method="dagger", offline_fraction=0, teacher="none",
                                                            demonstrations="demos")),
    "config-teacher-none-data": lambda: _error(lambda: RunConfig(teacher="none")),
    "config-teacher-path": lambda: _error(lambda: check_names(RunConfig(teacher="runs/missing.policy"))),
    "cli-budget": lambda: _cli("train", "--budget", "abc", "--out", "r"),
    "cli-hidden": lambda: _cli("train", "--hidden", "a,b", "--out", "r"),
    "cli-sweep": lambda: _cli("study", "--sweep", "colour", "--values", "1", "--methods", "bc", "--seeds", "0",
                              "--out", "st"),
    "cli-triplet": lambda: _cli("teacher-eval", "--teacher", "mastery", "--triplet", "7"),
    "cli-collect-into-file": lambda: (Path("taken.json").write_text("{}"),
                                      _cli("collect", "--teacher", "mastery", "--episodes", "1", "--out",
                                           "taken.json"))[1],
    "cli-report": lambda: _cli("report", "nowhere"),
    "cli-evaluate": lambda: _cli("evaluate", "nowhere"),
    "cli-audit": lambda: _cli("audit", "nowhere"),
    "cli-export-policy": lambda: _cli("export-policy", "nowhere", "--out", "x.policy"),
    "cli-export-minari": lambda: _cli("export-minari", "nowhere", "--out", "me/data-v0"),
    "cli-import-minari": lambda: _cli("import-minari", "me/none-v0", "--out", "store"),
    "cli-demonstrations-missing": lambda: _cli("train", "--method", "bc", "--teacher", "none", "--demonstrations",
                                               "nowhere", "--offline-fraction", "1", "--budget", "2", "--out", "r"),
    "cli-upgrade-config": lambda: (Path("empty").mkdir(), _cli("upgrade-config", "empty"))[1],
    "env-no-time-limit": lambda: _error(lambda: _check(_env(limit=None))),
    "env-action-space": lambda: _error(lambda: _check(_env(action_space=gym.spaces.Discrete(3)))),
    "env-action-bounds": lambda: _error(lambda: _check(_env(action_space=gym.spaces.Box(-np.inf, np.inf, (3,))))),
    "env-action-layout": lambda: _error(lambda: _check(_env(action_space=gym.spaces.Box(-1, 1, (3,)),
                                                            action_layout=ActionLayout(arm_dims=3, gripper=True)))),
    "env-observation-space": lambda: _error(lambda: _check(_env(observation_space=gym.spaces.Discrete(3)))),
    "env-reward": lambda: _error(lambda: _check(_env(info={}, step=lambda self, a: (
        self.observation_space.sample(), [0.0, 1.0], False, False, {})))),
    "env-reward-range": lambda: _error(lambda: _support(_env())),
    "api-actors-own-env": lambda: _error(lambda: train(RunConfig(actors=2), "run", env=_env())),
    "api-teacher-bounds": lambda: _teach(_Teacher([0.0, 0.0, 5.0, 0.0, 0.0], [0.1] * 5)),
    "api-teacher-std": lambda: _teach(_Teacher([0.0] * 5, [0.1, 0.0, 0.1, 0.1, 0.1])),
    "cli-option-ignored": lambda: _cli_warning("train", "--method", "r-crr", "--offline-updates", "5000", "--out", "r"),
    "api-load-policy-missing": lambda: _load_policy("nowhere"),
    "api-load-policy-garbage": lambda: (Path("bad.policy").write_bytes(b"garbage"), _load_policy("bad.policy"))[1],
    "file-store-missing": lambda: _store("nowhere"),
    "config-env-kwargs": lambda: _error(lambda: RunConfig(env="Pendulum-v1", env_kwargs="[1]")),
    "config-env-and-task": lambda: _error(lambda: RunConfig(env="Pendulum-v1", task="rgb-stacking")),
    "cli-env-not-importable": lambda: _cli("train", "--env", "my_envs:make", "--teacher", "my_teachers:pd", "--out",
                                           "r"),
    "cli-teacher-not-importable": lambda: _cli("train", "--env", "Pendulum-v1", "--teacher", "my_teachers:pd",
                                               "--out", "r"),
    "cli-env-not-an-env": lambda: _cli("train", "--env", "os:getcwd", "--teacher", "os:getcwd", "--out", "r"),
    "cli-env-teacher-name": lambda: _cli("train", "--env", "Pendulum-v1", "--out", "r"),
    "cli-env-object": _object_run,
    "cli-import-minari-env-cache": _env_dataset_into_a_cache,
    "cli-render-no-image": lambda: _cli("render", "--env", "Pendulum-v1", "--env-kwargs", '{"render_mode": null}',
                                        "--out", "f.png"),
    "file-config-json": lambda: (Path("run").mkdir(), Path("run/config.json").write_text("{"),
                                 _error(lambda: RunConfig.load("run/config.json")))[2],
    "file-config-older": _older_config,
    "file-config-newer": lambda: _config_file({**RunConfig().to_dict(), "format": 99}),
}


def _rows() -> dict[str, str]:
    return {case: message.replace("\\|", "|") for case, _, message in ROW.findall(DOC.read_text())}


def test_the_table_has_every_case_once_and_at_least_twenty():
    cases = [case for case, _, _ in ROW.findall(DOC.read_text())]
    assert len(cases) == len(set(cases)) >= 20
    assert set(cases) == set(CASES)


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_message_is_the_one_the_table_shows(case, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    real = CASES[case]()
    shown = _rows()[case].strip("`")
    position = 0
    for part in shown.split("…"):
        found = real.find(part, position)
        assert found >= 0, f"{case}: the table shows {shown!r}, robotime says {real!r}"
        position = found + len(part)
