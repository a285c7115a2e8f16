"""An env and a teacher of one's own named on the command line (``--env ENTRY``, ``--teacher
ENTRY``), and what every file of such a run records of them, read again by the commands that
take a finished run or store."""

from __future__ import annotations

import contextlib
import io
import json
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from robotime.cli import main
from robotime.config import RunConfig
from robotime.data.episodes import EpisodeStore
from robotime.entries import env_entry_of, load_attribute, make_entry_env, teacher_entry_of
from robotime.policy import load_policy
from robotime.run.sources import recorded

ROOT = Path(__file__).parents[1]
TEACHER = "examples/pendulum_teacher.py:pd"  # as a user in the repository names it
STEPS = 20
PENDULUM = ["--env", "InvertedPendulum-v5", "--env-kwargs", json.dumps({"max_episode_steps": STEPS})]
TINY = ["--hidden", "32,32", "--batch-size", "16", "--num-samples", "4", "--eval-episodes", "1",
        "--eval-episodes-during", "1", "--checkpoint-every", "1", "--updates-per-step", "0.1", "--n-step", "1",
        "--critic-v-min", "0", "--critic-v-max", "20", "--quiet"]


def _cli(*argv: str) -> str:
    """Run a command from the repository's root, as the README's user does; its output."""
    out = io.StringIO()
    with contextlib.chdir(ROOT), contextlib.redirect_stdout(out), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Gymnasium's float64 Box and Minari's optional metadata
        assert main(list(argv)) == 0
    return out.getvalue()


@pytest.fixture(scope="module")
def pendulum_run(tmp_path_factory) -> Path:
    """A finished R-CRR run of the README's command, at a tiny budget: one teacher, one student episode."""
    out = tmp_path_factory.mktemp("pendulum") / "run"
    _cli("train", *PENDULUM, "--teacher", TEACHER, "--method", "r-crr", "--budget", "2", "--out", str(out), *TINY)
    return out


def test_every_file_of_a_run_on_entries_records_them_and_no_built_in_task(pendulum_run):
    source = {"env": "InvertedPendulum-v5", "env_kwargs": {"max_episode_steps": STEPS}, "teacher": TEACHER}
    stored = json.loads((pendulum_run / "config.json").read_text())["run"]
    assert (stored["env"], json.loads(stored["env_kwargs"]), stored["teacher"]) == tuple(source.values())
    assert "task" not in stored and "triplet" not in stored
    for store in ("offline", "online"):
        spec = EpisodeStore(pendulum_run / store).spec
        assert {k: spec[k] for k in source} == source and "task" not in spec
    result = json.loads((pendulum_run / "result.json").read_text())
    assert {k: result[k] for k in source} == source and result["task"] == "InvertedPendulum-v5"
    policy = load_policy(pendulum_run)
    assert {k: policy.source[k] for k in source} == source and "task" not in policy.source


def test_the_policy_of_such_a_run_acts_in_the_envs_units_without_the_env(pendulum_run, tmp_path):
    env = gym.make("InvertedPendulum-v5")
    obs, _ = env.reset(seed=3)
    _cli("export-policy", str(pendulum_run), "--out", str(tmp_path / "p.policy"))
    exported = load_policy(tmp_path / "p.policy")
    assert exported.source["env"] == "InvertedPendulum-v5"
    np.testing.assert_array_equal(load_policy(pendulum_run).act(obs), load_policy(pendulum_run, env=env).act(obs))
    np.testing.assert_allclose(exported.act(obs), load_policy(pendulum_run).act(obs, units="normalised") * 3,
                               rtol=1e-6, atol=1e-6)  # the env's bounds are [-3, 3]; float32 near 0


def test_evaluate_audit_and_export_minari_rebuild_the_env_from_its_entry(pendulum_run, tmp_path):
    assert "success" in _cli("evaluate", str(pendulum_run))
    _cli("audit", str(pendulum_run), "--states", "1", "--candidates", "2", "--rollouts", "1", "--quiet",
         "--out", str(tmp_path / "audit"))
    assert json.loads((tmp_path / "audit" / "audit.json").read_text())["summary"]["states"] == 1
    _cli("export-minari", str(pendulum_run / "offline"), "--out", "me/pendulum-v0", "--root", str(tmp_path / "minari"))
    minari_env = _recovered(tmp_path / "minari", "me/pendulum-v0")
    assert minari_env.spec.id == "InvertedPendulum-v5" and minari_env.spec.max_episode_steps == STEPS
    assert type(minari_env.unwrapped).__name__ == "InvertedPendulumEnv"


def _recovered(root: Path, dataset_id: str) -> gym.Env:
    """What ``minari.load_dataset(dataset_id).recover_environment()`` builds under ``root``."""
    import minari

    from robotime.data.minari_io import datasets_path

    with datasets_path(root), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return minari.load_dataset(dataset_id).recover_environment()


def test_teacher_eval_and_collect_take_the_entries_and_a_run_is_a_teacher_on_its_env(pendulum_run, tmp_path):
    _cli("teacher-eval", *PENDULUM, "--teacher", TEACHER, "--episodes", "2", "--json", str(tmp_path / "pd.json"),
         "--quiet")
    data = json.loads((tmp_path / "pd.json").read_text())
    assert (data["env"], data["env_kwargs"], data["teacher"]) == ("InvertedPendulum-v5", {"max_episode_steps": STEPS},
                                                                  TEACHER)
    assert data["result"]["success"] == 1.0 and data["result"]["episodes"] == 2  # the PD teacher keeps it up
    printed = _cli("teacher-eval", *PENDULUM, "--teacher", str(pendulum_run), "--episodes", "1", "--quiet")
    assert printed.startswith("env InvertedPendulum-v5: success")
    _cli("collect", *PENDULUM, "--teacher", TEACHER, "--episodes", "1", "--out", str(tmp_path / "store"), "--quiet")
    store = EpisodeStore(tmp_path / "store")
    assert len(store) == 1 and store.spec["env"] == "InvertedPendulum-v5" and "task" not in store.spec
    assert len(store.load(0)[0]["actions"]) == STEPS


def test_an_entry_is_a_gymnasium_id_or_a_callable_or_teacher_of_a_module_or_a_file(tmp_path, monkeypatch):
    (tmp_path / "my_envs.py").write_text(
        "import gymnasium as gym\n\n"
        "def make(steps=5):\n"
        "    return gym.make('InvertedPendulum-v5', max_episode_steps=steps)\n")
    monkeypatch.chdir(tmp_path)
    assert make_entry_env("InvertedPendulum-v5", {"max_episode_steps": 7}).spec.max_episode_steps == 7
    assert make_entry_env("my_envs:make", {"steps": 3}).spec.max_episode_steps == 3  # found in the working directory
    assert make_entry_env(f"{tmp_path / 'my_envs.py'}:make").spec.max_episode_steps == 5  # or given as a file
    pd = load_attribute(str(ROOT / TEACHER), "teacher")
    assert teacher_entry_of(pd) == str(ROOT / TEACHER)  # an object imported by an entry is recorded by it
    monkeypatch.chdir(ROOT)
    assert load_attribute(TEACHER, "teacher") is pd  # one module per file, however it is named


def test_an_object_given_in_python_is_recorded_by_the_entry_that_rebuilds_it_else_by_its_name():
    made = gym.make("InvertedPendulum-v5", max_episode_steps=7, reset_noise_scale=0.2)
    assert env_entry_of(made) == ("InvertedPendulum-v5", {"reset_noise_scale": 0.2, "max_episode_steps": 7})
    assert env_entry_of(gym.wrappers.ClipAction(made)) is None  # a wrapper no entry names
    def still(obs):
        """A teacher defined where no entry imports it."""

    config = recorded(RunConfig(triplet="4"), env=made, teacher=still)
    assert (config.env, config.run.env_keywords, config.teacher) == (
        "InvertedPendulum-v5", {"reset_noise_scale": 0.2, "max_episode_steps": 7}, "<still>")
    assert "task" not in config.to_dict()["run"]  # nor the triplet given, which did not run
    wrapped = recorded(RunConfig(teacher="my_teachers:pd"), env=gym.wrappers.ClipAction(made), task_name="my-arm")
    assert (wrapped.env, wrapped.teacher) == ("<my-arm>", "my_teachers:pd")  # the user's entry for the object


def test_a_study_on_an_env_entry_leaves_the_teacher_data_to_each_run(tmp_path):
    from robotime.study.grid import collect_datasets, make_grid

    base = {"env": "InvertedPendulum-v5", "teacher": TEACHER, "budget": 2, "n_step": 1, "critic_v_min": 0.0,
            "critic_v_max": 20.0}
    with contextlib.chdir(ROOT):
        points = make_grid(base, ["r-crr"], "beta", [0.5], [0], tmp_path / "study")
        collect_datasets(p.config for p in points)
    assert points[0].config.env == "InvertedPendulum-v5" and not (tmp_path / "study" / "datasets").exists()


def test_render_saves_the_image_an_env_entry_renders(tmp_path, monkeypatch):
    (tmp_path / "lit.py").write_text(
        "import gymnasium as gym\nimport numpy as np\n\n"
        "class Lit(gym.Env):\n"
        "    observation_space = gym.spaces.Box(-1, 1, (1,))\n"
        "    action_space = gym.spaces.Box(-1, 1, (1,))\n"
        "    def reset(self, *, seed=None, options=None):\n"
        "        return np.zeros(1, np.float32), {}\n"
        "    def render(self):\n"
        "        return np.full((8, 8, 3), 200, np.uint8)\n")
    monkeypatch.chdir(tmp_path)
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["render", "--env", "lit.py:Lit", "--out", "frame.png"]) == 0
    assert (tmp_path / "frame.png").stat().st_size > 0
