"""The budgeted run: config validation, budget accounting, results, resume after a kill."""

import dataclasses
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from robotime.config import ConfigError, RunConfig
from robotime.data.episodes import EpisodeStore
from robotime.distributions import ActionLayout
from robotime.run.budget import updates_due
from robotime.run.loop import Run, train
from robotime.run.trained import load_trained

TINY = dict(hidden=(32, 32), batch_size=16, num_samples=4, eval_episodes=2, eval_episodes_during=1,
            offline_eval_every=5, checkpoint_every=1)
RESULT_KEYS = {"method", "task", "triplet", "teacher", "budget", "offline_fraction", "seed", "final_success", "deployed",
               "success_ci95", "teacher_success", "episodes_used", "offline_episodes", "online_episodes",
               "gradient_steps", "wall_seconds"}


def tiny(tmp_path, **kw) -> RunConfig:
    return RunConfig(**{**TINY, "dataset_cache": str(tmp_path / "datasets"), **kw})


@pytest.mark.parametrize("kwargs, field", [
    (dict(method="bc", offline_fraction=0.5), "offline_fraction"),
    (dict(method="dagger", offline_fraction=0.5), "offline_fraction"),
    (dict(method="r-crr", offline_fraction=1.0), "offline_fraction"),
    (dict(method="awac", offline_fraction=0.0), "offline_fraction"),
    (dict(method="sac"), "method"),
    (dict(budget=0), "budget"),
    (dict(eta=0.0), "eta"),
    (dict(beta=1.5), "beta"),
    (dict(obs_mode="depth"), "obs_mode"),
    (dict(mpo_epsilon_std=0.0), "mpo_epsilon_std"),
    (dict(mpo_epsilon_mean=-0.01), "mpo_epsilon_mean"),
    (dict(mpo_init_alpha_std=-1.0), "mpo_init_alpha_std"),
    (dict(critic_head=()), "critic_head"),
    (dict(hidden=(256, 0)), "hidden"),
    (dict(warmup_updates=-1), "warmup_updates"),
    (dict(method="bc", offline_fraction=1.0, warmup_updates=10), "warmup_updates"),
    (dict(method="awac", warmup_updates=10), "warmup_updates"),
    (dict(method="dagger", offline_fraction=0.0, warmup_updates=10), "warmup_updates"),
    (dict(student_previous_action="arm"), "student_previous_action"),
    (dict(method="r-crr", budget=1, offline_fraction=0.5), "leaves 0 teacher episodes"),
    (dict(budget="4"), "budget='4': must be an integer, not str"),
    (dict(hidden="256,256"), "hidden='256,256': must be a sequence of layer sizes"),
    (dict(eta="1"), "eta='1': must be a number"),
])
def test_bad_configs_name_the_field(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        RunConfig(**kwargs)


def test_an_option_the_method_ignores_is_warned_about_in_one_line_and_the_run_goes_on(tmp_path, recwarn, monkeypatch):
    from robotime.config import IgnoredSetting

    class Started(Exception):
        pass

    def stop(run: Run) -> None:
        raise Started

    def started(run: Run) -> None:  # the warnings come as the run starts: stop it there
        monkeypatch.setattr(Run, "_check_before_collecting", stop)
        with pytest.raises(Started):
            run.run()

    with pytest.warns(IgnoredSetting) as warned:
        started(Run(tiny(tmp_path, method="r-crr", offline_updates=5000, offline_eval_every=20_000), tmp_path / "a",
                    show_progress=False))
    assert sorted(str(w.message) for w in warned) == [
        "RunConfig.offline_eval_every=20000 is ignored: it applies to an offline phase (bc, crr, awac), a warm-up "
        "(warmup_updates) or a teacher trained from demonstrations (teacher 'bc:DATASET'), not r-crr",
        "RunConfig.offline_updates=5000 is ignored: it applies to the methods with an offline phase (bc, crr, awac) "
        "and a teacher trained from demonstrations (teacher 'bc:DATASET'), not r-crr"]
    recwarn.clear()
    started(Run(tiny(tmp_path, method="r-crr", offline_eval_every=20_000, warmup_updates=10), tmp_path / "b",
                show_progress=False))  # a warm-up evaluates every offline_eval_every steps
    started(Run(RunConfig(method="bc", offline_fraction=1.0, offline_updates=5000,
                          dataset_cache=str(tmp_path / "datasets")), tmp_path / "c", show_progress=False))
    RunConfig.load(tmp_path / "a" / "config.json")  # a stored config that sets one is read as it is
    assert not [w for w in recwarn if issubclass(w.category, IgnoredSetting)]
    assert RunConfig(method="bc", offline_fraction=1.0, eta=2.0, eval_every=3).ignored_settings().keys() == {
        "eta", "eval_every"}


def test_names_are_checked_where_a_run_is_built(tmp_path):
    from robotime.run.names import check_names

    config = RunConfig(triplet="9", dataset_cache=str(tmp_path / "datasets"))  # a config is plain data
    with pytest.raises(ConfigError, match="triplet='9': choose one of"):
        check_names(config)
    with pytest.raises(ConfigError, match="triplet='9': choose one of"):
        train(config, tmp_path / "run", show_progress=False)


def test_the_critic_head_sizes_reach_the_learner(tmp_path):
    import jax

    learner = Run(tiny(tmp_path, critic_head=[8, 6]), tmp_path / "run", show_progress=False)._learner()
    params = learner.init(jax.random.PRNGKey(0)).critic_params["params"]
    assert params["action_in"]["kernel"].shape == (5, 8) and params["hidden_0"]["kernel"].shape == (8, 6)
    assert RunConfig.load(tmp_path / "run" / "config.json").critic_head == (8, 6)


@pytest.mark.parametrize("seen, width", [("none", None), ("gripper", 1), ("all", 5)])
def test_the_student_sees_of_its_previous_action_what_the_config_says(tmp_path, seen, width):
    config = tiny(tmp_path, method="bc", budget=2, offline_fraction=1.0, offline_updates=3,
                  student_previous_action=seen)
    train(config, tmp_path / "run", show_progress=False)
    run, learner, _ = load_trained(tmp_path / "run")
    fields = {f.key: f.shape for f in learner.spec}
    assert fields.get("previous_action") == (None if width is None else (width,))
    obs, _ = run.env.reset(seed=0)
    obs, *_ = run.env.step(np.array([0.5, -0.5, 0.2, 0.1, 1.0], np.float32))
    student = run.student_obs({k: v[None] for k, v in obs.items()})
    assert {k: v.shape[1:] for k, v in student.items() if v.ndim == 2} == fields
    if seen == "gripper":  # the gripper command, 1, normalised as in the full vector
        expected = (1.0 - run.normalizer.mean["previous_action"][-1]) / run.normalizer.std["previous_action"][-1]
        np.testing.assert_allclose(student["previous_action"][0], [expected], rtol=1e-5)


def test_budget_split_and_updates_due():
    c = RunConfig(budget=301, offline_fraction=0.5)
    assert (c.n_offline, c.n_online) == (150, 151)  # round half to even, the rest online
    assert updates_due(0, 0.2) == 0 and updates_due(5, 0.2) == 1 and updates_due(499, 0.2) == 99
    assert updates_due(100, 1.0, offline_phase=50) == 150


def test_an_online_run_spends_exactly_its_budget_and_writes_its_results(tmp_path):
    config = tiny(tmp_path, method="r-crr", budget=4, offline_fraction=0.5, updates_per_step=0.05, eval_every=2,
                  log_every=3)
    result = train(config, tmp_path / "run", show_progress=False)
    assert RESULT_KEYS <= set(result)
    assert (result["episodes_used"], result["offline_episodes"], result["online_episodes"]) == (4, 2, 2)
    assert result["gradient_steps"] == updates_due(200, 0.05)
    assert 0.0 <= result["success_ci95"][0] <= result["final_success"] <= result["success_ci95"][1] <= 1.0
    assert result["final_sampled_ci95"][0] <= result["final_sampled_success"] <= result["final_sampled_ci95"][1]
    assert len(EpisodeStore(tmp_path / "run" / "online")) == 2
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    evals = [r for r in records if r["kind"] == "eval"]
    assert [e["episodes_used"] for e in evals] == [4]  # the end; budget reached before the next eval point
    assert [r["gradient_steps"] for r in records if r["kind"] == "train"] == [3, 6, 9]  # every log_every steps
    stored = [ep for ep, _ in EpisodeStore(tmp_path / "run" / "online").episodes()]
    logged = [r for r in records if r["kind"] == "episode"]
    assert [r["episodes_used"] for r in logged] == [3, 4]
    assert [r["shaped_return"] for r in logged] == pytest.approx([float(ep["shaped_rewards"].sum()) for ep in stored])
    assert json.loads((tmp_path / "run" / "result.json").read_text()) == result
    assert list((tmp_path / "run" / "tb").iterdir())
    # the same config on the same directory returns the stored result without spending anything
    assert train(config, tmp_path / "run", show_progress=False) == result


def test_a_run_repeated_on_one_machine_is_the_same_run(tmp_path):
    config = tiny(tmp_path, method="r-crr", budget=4, offline_fraction=0.5, updates_per_step=0.05)
    first, again = ({**train(config, tmp_path / name, show_progress=False), "wall_seconds": None} for name in "ab")
    assert first == again
    assert (tmp_path / "a" / "checkpoint.msgpack").read_bytes() == (tmp_path / "b" / "checkpoint.msgpack").read_bytes()


def test_a_warm_up_trains_on_the_teacher_data_before_the_first_student_episode(tmp_path):
    config = tiny(tmp_path, method="r-crr", budget=4, offline_fraction=0.5, updates_per_step=0.05, warmup_updates=7)
    result = train(config, tmp_path / "run", show_progress=False)
    assert result["gradient_steps"] == 7 + updates_due(200, 0.05)
    acted_after = [meta["gradient_steps"] for _, meta in EpisodeStore(tmp_path / "run" / "online").episodes()]
    assert acted_after == [7, 7 + updates_due(100, 0.05)]


@pytest.mark.parametrize("method, fraction, reward_key", [("mpo", 0.0, "shaped_rewards"), ("r-mpo", 0.5, "rewards")])
def test_kl_constrained_methods_run_end_to_end_on_their_reward(tmp_path, monkeypatch, method, fraction, reward_key):
    from robotime.data.replay import MixedSampler

    seen = set()
    sample = MixedSampler.sample

    def spy(self, *args, **kwargs):
        seen.add(kwargs["reward_key"])
        return sample(self, *args, **kwargs)

    monkeypatch.setattr(MixedSampler, "sample", spy)
    config = tiny(tmp_path, method=method, budget=2, offline_fraction=fraction, updates_per_step=2.0)
    result = train(config, tmp_path / "run", show_progress=False)
    assert result["online_episodes"] == 2 - config.n_offline and result["gradient_steps"] > 0
    assert seen == {reward_key}  # the paper's MPO baseline learns from the shaped reward
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert any("e_step_kl" in r for r in records if r["kind"] == "train")


def test_the_runs_mpo_settings_reach_the_learner(tmp_path):
    from robotime.run.loop import Run

    config = tiny(tmp_path, method="r-mpo", mpo_epsilon=0.05, mpo_epsilon_mean=0.01, mpo_epsilon_gripper=0.02,
                  mpo_epsilon_std=3e-4, mpo_init_alpha_std=7.0)
    mpo = Run(config, tmp_path / "run", show_progress=False)._learner().config.mpo
    assert (mpo.mpo_epsilon, mpo.mpo_epsilon_mean, mpo.mpo_epsilon_gripper, mpo.mpo_epsilon_std,
            mpo.mpo_init_alpha_std) == (
        0.05, 0.01, 0.02, 3e-4, 7.0)


def test_without_teacher_data_the_replay_fits_the_environments_episodes(tmp_path):
    from robotime.tasks.ministack.env import MiniStackEnv
    from robotime.teachers.scripted import ScriptedTeacher

    config = tiny(tmp_path, method="dagger", budget=2, offline_fraction=0.0, updates_per_step=0.01)
    env = MiniStackEnv(triplet="1", episode_steps=130)  # longer than ministack's default 100
    result = train(config, tmp_path / "run", env=env, teacher=ScriptedTeacher("mastery"), show_progress=False)
    assert result["online_episodes"] == 2
    assert [len(ep["actions"]) for ep, _ in EpisodeStore(tmp_path / "run" / "online").episodes()] == [130, 130]


def test_without_teacher_data_the_statistics_follow_every_student_episode(tmp_path):
    from robotime.data.normalization import ObsNormalizer
    from robotime.run.loop import student_keys
    from robotime.tasks.registry import make_env

    config = tiny(tmp_path, method="dagger", budget=3, offline_fraction=0.0, updates_per_step=0.05)
    train(config, tmp_path / "run", show_progress=False)
    episodes = [ep for ep, _ in EpisodeStore(tmp_path / "run" / "online").episodes()]
    keys = student_keys(make_env("ministack", "1").observation_space, "state")
    expected = ObsNormalizer.from_episodes(episodes, keys)  # all three, not the first one's
    stored = ObsNormalizer.load(tmp_path / "run" / "normalizer.json")
    for k in expected.mean:
        np.testing.assert_allclose(stored.mean[k], expected.mean[k], rtol=1e-5)
        np.testing.assert_allclose(stored.std[k], expected.std[k], rtol=1e-5)


def test_offline_methods_share_the_cached_dataset(tmp_path):
    bc = train(tiny(tmp_path, method="bc", budget=2, offline_fraction=1.0, offline_updates=10),
               tmp_path / "bc", show_progress=False)
    crr = train(tiny(tmp_path, method="crr", budget=2, offline_fraction=1.0, offline_updates=10),
                tmp_path / "crr", show_progress=False)
    assert bc["gradient_steps"] == crr["gradient_steps"] == 10
    assert bc["online_episodes"] == 0 and bc["teacher_success"] == crr["teacher_success"]
    stores = list((tmp_path / "datasets").glob("ministack-*"))
    assert len(stores) == 1 and len(EpisodeStore(stores[0])) == 2


def test_budgets_share_one_growing_store_and_a_store_named_by_its_size_is_taken_over(tmp_path):
    from robotime.run.datasets import dataset_dir

    small = tiny(tmp_path, method="bc", budget=2, offline_fraction=1.0, offline_updates=2)
    store_dir = dataset_dir(small)
    legacy = store_dir.with_name(store_dir.name.replace(f"-s{small.seed}", f"-n2-s{small.seed}"))
    train(small, tmp_path / "two", show_progress=False)
    store_dir.rename(legacy)  # as the cache was named before stores grew
    seeds = [m["seed"] for _, m in EpisodeStore(legacy).episodes()]
    train(dataclasses.replace(small, budget=3), tmp_path / "three", show_progress=False)
    assert not legacy.exists() and [m["seed"] for _, m in EpisodeStore(store_dir).episodes()][:2] == seeds
    assert len(EpisodeStore(store_dir)) == 3  # the two episodes kept, one more collected
    again = train(small, tmp_path / "two-again", show_progress=False)  # the first two of three
    assert again["offline_episodes"] == 2 and len(EpisodeStore(store_dir)) == 3


def test_a_changed_teacher_never_reuses_the_cached_dataset(tmp_path, monkeypatch):
    from robotime.teachers.scripted import ScriptedTeacher

    config = tiny(tmp_path, method="bc", budget=2, offline_fraction=1.0, offline_updates=2)
    train(config, tmp_path / "v2", show_progress=False)
    monkeypatch.setattr(ScriptedTeacher, "VERSION", ScriptedTeacher.VERSION + 1)
    train(config, tmp_path / "v3", show_progress=False)
    stores = sorted((tmp_path / "datasets").glob("ministack-*"))
    assert [EpisodeStore(s).spec["teacher_version"] for s in stores] == ["v2", "v3"]
    assert len(list((tmp_path / "datasets").glob("teacher-eval-*"))) == 4  # each version, argmax and switch


def test_a_users_teacher_keeps_its_data_in_the_run_directory(tmp_path):
    from robotime.teachers.scripted import ScriptedTeacher

    config = tiny(tmp_path, method="bc", budget=2, offline_fraction=1.0, offline_updates=2)
    train(config, tmp_path / "run", teacher=ScriptedTeacher("mastery"), show_progress=False)
    assert not (tmp_path / "datasets").exists()  # nothing under the named teacher's cache key
    assert EpisodeStore(tmp_path / "run" / "offline").spec["teacher_version"] == "custom"
    teacher = ScriptedTeacher("mastery")
    run, _, _ = load_trained(tmp_path / "run", teacher)  # loaded again with that teacher: the same data
    assert run.teacher is teacher and run.teacher_data_dir() == tmp_path / "run" / "offline"


def test_another_config_in_the_same_directory_is_refused(tmp_path):
    train(tiny(tmp_path, method="bc", budget=2, offline_fraction=1.0, offline_updates=2), tmp_path / "r",
          show_progress=False)
    with pytest.raises(ConfigError, match="another run"):
        train(tiny(tmp_path, method="crr", budget=2, offline_fraction=1.0, offline_updates=2), tmp_path / "r",
              show_progress=False)

    # beta None is the method's own beta: naming it is the same run, another value is not
    config = tiny(tmp_path, method="r-crr", budget=2, offline_fraction=0.5, updates_per_step=0.05)
    train(config, tmp_path / "b", show_progress=False)
    train(dataclasses.replace(config, beta=0.75), tmp_path / "b", show_progress=False)
    with pytest.raises(ConfigError, match="another run.*'beta': \\(0.75, 0.5\\)"):
        train(dataclasses.replace(config, beta=0.5), tmp_path / "b", show_progress=False)


def test_a_killed_run_resumes_with_the_budget_accounted_exactly(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "robotime.cli", "train", "--method", "dagger-mixed", "--budget", "10",
           "--offline-fraction", "0.2", "--updates-per-step", "0.05", "--hidden", "32,32", "--batch-size", "16",
           "--num-samples", "4", "--eval-episodes", "2", "--eval-episodes-during", "1", "--eval-every", "100",
           "--checkpoint-every", "2", "--dataset-cache", str(tmp_path / "datasets"), "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while len(list((out / "online").glob("episode_*.npz"))) < 3 and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = {p.name: p.read_bytes() for p in (out / "online").glob("episode_*.npz")}
    assert len(before) >= 3 and not (out / "result.json").exists()
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    result = json.loads((out / "result.json").read_text())
    assert (result["episodes_used"], result["offline_episodes"], result["online_episodes"]) == (10, 2, 8)
    store = EpisodeStore(out / "online")
    assert len(store) == 8
    seeds = [meta["seed"] for _, meta in store.episodes()]
    assert len(set(seeds)) == 8  # no episode collected twice
    for name, data in before.items():  # episodes collected before the kill are kept as they were
        assert (out / "online" / name).read_bytes() == data
    assert result["gradient_steps"] == updates_due(800, 0.05)


def test_the_readme_python_examples_run(tmp_path, monkeypatch):
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", readme, re.S)
    monkeypatch.chdir(tmp_path)
    for code in blocks:  # in order: the training example, then what uses its run
        exec(compile(code, "README.md", "exec"), {})
    result = json.loads((tmp_path / "runs" / "api-example" / "result.json").read_text())
    assert result["episodes_used"] == 4


def test_the_td_next_action_option_reaches_the_learner_and_round_trips(tmp_path):
    config = tiny(tmp_path, method="r-crr", td_next_action="mode")
    assert RunConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    assert Run(config, tmp_path / "run", show_progress=False)._learner().config.critic.td_next_action == "mode"
    with pytest.raises(ConfigError, match="td_next_action"):
        tiny(tmp_path, td_next_action="greedy")


def test_an_environment_without_a_time_limit_is_refused_before_anything_is_collected_and_a_time_limit_fixes_it(tmp_path):
    from robotime.tasks.ministack.env import MiniStackEnv
    from robotime.teachers.scripted import ScriptedTeacher

    class Endless(MiniStackEnv):
        """Built directly, with no time limit robotime can read: its episodes never end."""

        def __init__(self):
            super().__init__(triplet="1")
            self.episode_steps = None

        def step(self, action):
            self.episode_steps = 1 << 30  # MiniStackEnv truncates at episode_steps
            try:
                return super().step(action)
            finally:
                self.episode_steps = None

    with pytest.raises(ConfigError, match="cannot tell how long episodes"):
        train(tiny(tmp_path, method="r-crr", budget=2), tmp_path / "run", env=Endless(),
              teacher=ScriptedTeacher("mastery"), show_progress=False)
    assert not list((tmp_path / "run").glob("offline/episode_*"))

    from gymnasium.wrappers import TimeLimit

    result = train(tiny(tmp_path, method="bc", budget=2, offline_fraction=1.0, offline_updates=2), tmp_path / "timed",
                   env=TimeLimit(Endless(), max_episode_steps=30), teacher=ScriptedTeacher("mastery"),
                   show_progress=False)
    assert result["episodes_used"] == 2
    assert len(EpisodeStore(tmp_path / "timed" / "offline").load(0)[0]["actions"]) <= 30


class _Still:
    """A teacher for any observations: the arm still, the gripper (if any) open."""

    def __init__(self, layout=None):
        from robotime.distributions import STACKING

        self.layout = layout or STACKING

    def __call__(self, obs):
        from robotime.distributions import ActionDistribution

        n, d = len(next(iter(obs.values()))), self.layout.arm_dims
        logits = np.tile(np.float32([[2.0, -2.0]]), (n, 1)) if self.layout.gripper else np.zeros((n, 0), np.float32)
        return ActionDistribution(np.zeros((n, d), np.float32), np.full((n, d), 0.3, np.float32), logits)


def test_an_environment_with_box_observations_is_read_as_one_state_key(tmp_path):
    from gymnasium.wrappers import FlattenObservation

    from robotime.tasks.ministack.env import MiniStackEnv

    env = FlattenObservation(MiniStackEnv(triplet="1"))  # one Box: no keys at all
    result = train(tiny(tmp_path, method="bc", budget=2, offline_fraction=1.0, offline_updates=2), tmp_path / "run",
                   env=env, teacher=_Still(), show_progress=False)
    assert result["episodes_used"] == 2
    stored = EpisodeStore(tmp_path / "run" / "offline").load(0)[0]
    assert set(stored["obs"]) == {"state"} and stored["obs"]["state"].shape[1:] == env.observation_space.shape
    from robotime.policy import load_policy

    obs, _ = env.reset(seed=3)
    action = load_policy(tmp_path / "run", env=env).act(obs)  # the environment's own Box observation
    assert action.shape == (5,) and action[4] in (0.0, 1.0)
    run, learner, _ = load_trained(tmp_path / "run", _Still(), env)  # its own env and teacher again
    assert [f.key for f in learner.spec] == ["state"]


@pytest.mark.parametrize("breaks, message", [
    ("reward", "gave the reward \\[0.0, 0.0\\]; robotime reads one number per step"),
    ("actions", "action_layout .* does not fit its action space Box\\(-1.0, 1.0, \\(7,\\)"),
    ("observations", "observations as a Dict"),
])
def test_an_environment_that_breaks_the_contract_is_refused_before_anything_is_collected(tmp_path, breaks, message):
    import gymnasium as gym

    from robotime.tasks.ministack.env import MiniStackEnv

    class Broken(gym.Wrapper):
        def __init__(self):
            super().__init__(MiniStackEnv(triplet="1"))
            if breaks == "actions":
                self.action_space = gym.spaces.Box(-1.0, 1.0, (7,), np.float32)
            if breaks == "observations":
                self.observation_space = gym.spaces.Discrete(3)

        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            if breaks == "reward":  # not one number, and no sparse_reward in the info to read instead
                return obs, [0.0, 0.0], terminated, truncated, {k: v for k, v in info.items() if k != "sparse_reward"}
            return obs, reward, terminated, truncated, info

    with pytest.raises(ConfigError, match=message):
        train(tiny(tmp_path, method="r-crr", budget=2), tmp_path / "run", env=Broken(), teacher=_Still(),
              show_progress=False)
    assert not list((tmp_path / "run").glob("offline/episode_*"))


def test_a_loss_that_turns_nan_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    import jax

    from robotime.config import TrainingDiverged

    make_learner = Run._learner

    def poisoned_learner(self):
        learner = make_learner(self)
        update = learner.update

        def update_that_diverges(state, batch, key):  # from step 300 on, as a learning rate far too high would
            state, metrics = update(state, batch, key)
            if int(state.step) >= 300:
                state = state._replace(actor_params=jax.tree_util.tree_map(lambda x: x * np.nan, state.actor_params))
                metrics = {**metrics, "critic_loss": np.float32(np.inf)}
            return state, metrics

        learner.update = update_that_diverges
        return learner

    monkeypatch.setattr(Run, "_learner", poisoned_learner)
    config = tiny(tmp_path, method="crr", budget=2, offline_fraction=1.0, offline_updates=600, offline_eval_every=200)
    with pytest.raises(TrainingDiverged, match=r"critic_loss.*actor parameters.* not finite .* at gradient step 400.*step 200"):
        train(config, tmp_path / "run", show_progress=False)
    monkeypatch.undo()
    _, learner, state = load_trained(tmp_path / "run")
    assert int(state.step) == 200 and all(np.isfinite(x).all() for x in jax.tree_util.tree_leaves(state.actor_params))
    events = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    diverged = [e for e in events if e["kind"] == "diverged"]
    assert len(diverged) == 1 and diverged[0]["gradient_steps"] == 400
    assert {"critic_loss", "actor parameters"} <= set(diverged[0]["non_finite"])
    assert not (tmp_path / "run" / "result.json").exists()


def test_an_environment_with_only_a_reward_and_is_success_gets_the_rest_from_them(tmp_path):
    import gymnasium as gym
    from gymnasium.wrappers import TimeLimit

    class Plain(gym.Env):
        """Gymnasium-Robotics' way: the reward, success as info['is_success'], continuous actions only."""

        observation_space = gym.spaces.Box(-1, 1, (3,), np.float32)
        action_space = gym.spaces.Box(-1, 1, (4,), np.float32)
        reward_range = (0.0, 1.0)

        def reset(self, *, seed=None, options=None):
            self.t = 0
            return np.zeros(3, np.float32), {}

        def step(self, action):
            self.t += 1
            return np.zeros(3, np.float32), float(self.t >= 3), False, False, {"is_success": np.float32(self.t >= 5)}

    result = train(tiny(tmp_path, method="bc", budget=2, offline_fraction=1.0, offline_updates=2), tmp_path / "run",
                   env=TimeLimit(Plain(), 8), teacher=_Still(ActionLayout(4, gripper=False)), show_progress=False)
    assert (result["task"], result["triplet"], result["teacher"]) == ("Plain", None, "<_Still>")  # what ran, not ministack
    stored = json.loads((tmp_path / "run" / "config.json").read_text())["run"]
    assert (stored["env"], stored["teacher"]) == ("<Plain>", "<_Still>") and "task" not in stored  # objects, by name
    episode = EpisodeStore(tmp_path / "run" / "offline").load(0)[0]
    assert list(episode["rewards"]) == [0, 0, 1, 1, 1, 1, 1, 1]  # the sparse reward is the env's reward
    assert list(episode["shaped_rewards"]) == list(episode["rewards"])  # and the shaped one, without its own
    assert list(episode["success"]) == [False] * 4 + [True] * 4  # success from is_success


def test_a_critic_support_too_narrow_for_the_returns_is_logged_and_warned_about(tmp_path):
    config = tiny(tmp_path, method="crr", budget=2, offline_fraction=1.0, offline_updates=200, critic_v_max=0.5,
                  critic_atoms=11)
    with pytest.warns(RuntimeWarning, match=r"% of the critic's TD-target mass falls outside its support \[0, 0.5\]"):
        train(config, tmp_path / "run", show_progress=False)
    events = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    clipped = [e["td_clipped"] for e in events if e["kind"] == "train"]
    assert clipped and clipped[-1] > 0.01
    with pytest.raises(ConfigError, match="critic_v_max"):
        tiny(tmp_path, critic_v_min=0.0, critic_v_max=-1.0)
    with pytest.raises(ConfigError, match=r"support \[0, -1\] .* is not an interval"):  # v_min derived: 0
        train(tiny(tmp_path, critic_v_max=-1.0), tmp_path / "other", show_progress=False)


def test_the_critic_support_is_derived_from_the_reward_range_and_the_discount():
    from robotime.agents.critic import return_support

    assert return_support(0.0, 1.0, 0.99) == (0.0, 100.0)  # robotime's tasks: exactly, so older runs resume
    assert return_support(-2.0, 0.5, 0.9) == (-20.0, 5.0)
    assert return_support(0.5, 1.0, 0.5) == (0.0, 2.0)  # an episode may end after one reward


def test_a_run_stores_the_support_it_derived_and_a_user_env_without_a_reward_range_is_told_what_to_give(tmp_path):
    import gymnasium as gym
    from gymnasium.wrappers import TimeLimit

    class Costs(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
        action_space = gym.spaces.Box(-1, 1, (2,), np.float32)
        reward_range = (-1.0, 0.0)

        def reset(self, *, seed=None, options=None):
            return np.zeros(2, np.float32), {}

        def step(self, action):
            return np.zeros(2, np.float32), -float(np.abs(action).sum()) / 2, False, False, {}

    still = _Still(ActionLayout(2, gripper=False))
    config = tiny(tmp_path, method="crr", budget=1, offline_fraction=1.0, offline_updates=1, discount=0.95)
    train(config, tmp_path / "run", env=TimeLimit(Costs(), 4), teacher=still, show_progress=False)
    stored = RunConfig.load(tmp_path / "run" / "config.json")
    assert (stored.critic_v_min, stored.critic_v_max) == pytest.approx((-20.0, 0.0))
    Costs.reward_range = None  # as Gymnasium's own environments: no reward_range
    with pytest.raises(ConfigError, match="declares no reward_range.*'reward_range = \\(r_min, r_max\\)'.*critic_v_min"):
        train(config, tmp_path / "other", env=TimeLimit(Costs(), 4), teacher=still, show_progress=False)
    given = dataclasses.replace(config, critic_v_min=-5.0, critic_v_max=1.0)
    result = train(given, tmp_path / "given", env=TimeLimit(Costs(), 4), teacher=still, show_progress=False,
                   task_name="my-arm")
    assert RunConfig.load(tmp_path / "given" / "config.json").critic_v_min == -5.0
    assert (result["task"], result["env"], result["teacher"]) == ("my-arm", "<my-arm>", "<_Still>")  # the user's name
