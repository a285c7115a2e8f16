"""The budgeted training run: plan, collect, train, evaluate, record.

``train(config, out)`` runs one method on one task under a budget of episodes and
leaves in ``out``:

    config.json        the RunConfig
    online/            every student episode (an episode store), saved as it completes
    normalizer.json    observation statistics: of the teacher data, fixed; in a run without
                       teacher data, of all student episodes so far, refitted after each; with
                       actor_init 'teacher', the teacher's own (``run.warm_start``)
    action_bounds.json the environment's bounds of its continuous action dimensions, which
                       the run rescales to [-1, 1] and a policy loaded from it acts in
    checkpoint.msgpack learner state at the last checkpoint, with progress.json
    metrics.jsonl      one JSON line per evaluation and per training report (every
                       ``log_every`` gradient steps: the losses, also in tb/)
    tb/                the same metrics for TensorBoard
    result.json        the final result; with ``control_hz``, ``robot_seconds`` too: the robot
                       time of the budget's episodes, their steps times the control period
    offline/           the teacher episodes, where they are the run's own: for a user's
                       environment or teacher, and for demonstrations (their first n_offline
                       episodes, relabelled by the run's teacher)
    teacher/           with teacher ``bc:DATASET``: the run of BC on every demonstration of
                       DATASET, without a teacher, whose policy is this run's teacher

Demonstrations (``RunConfig.demonstrations``, robotime/data/demonstrations.py) stand in for the
teacher's rollouts as the run's teacher data; with teacher ``none`` no teacher is queried, so a
student step's teacher distribution is unknown (NaN) and the methods that would read it are
refused (``RunConfig``), and with ``bc:DATASET`` the teacher is BC trained on them. Settings left
None for the environment's reward (``n_step``) are fitted to it (robotime/run/env_defaults.py).

With ``control_hz`` the run collects (teacher and student episodes) through ``run.pace.Paced``,
each step taking the period a robot would; evaluation is not the budget's robot time and runs
unpaced. With ``actors``, a fleet of Ray actors acts the budget's episodes, teacher and student,
with the serial loop's seeds, while the learner trains (``run.fleet``, ``run.parallel``).

A run killed at any point resumes from ``out``: the student episodes on disk are the
episodes used (none counted twice, none lost), the learner restarts from its last
checkpoint and the gradient steps due are recomputed from the environment steps.

The rooms beside it: where the teacher data is cached (``run.datasets``), the seeds of the
student episodes (``run.seeds``), the metrics files (``run.recorder``), and a finished run
loaded to act or evaluated again (``run.trained``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from tensorboardX import SummaryWriter

from robotime.agents.learner import CHECKPOINT_FILE, Learner, LearnerConfig, LearnerState
from robotime.agents.methods import Method
from robotime.config import (ConfigError, EvaluationConfig, IgnoredSetting, RunConfig, TrainingConfig,
                             TrainingDiverged)
from robotime.data.demonstrations import NO_TEACHER, bc_dataset, open_demonstrations
from robotime.data.episodes import EpisodeStore, episode_success
from robotime.data.normalization import ObsNormalizer
from robotime.data.replay import MixedSampler, Replay
from robotime.distributions import ActionDistribution
from robotime.gripper import DeterministicController
from robotime.progress import progress_bar
from robotime.run.actors import rollout
from robotime.run.budget import updates_due
from robotime.run.collect import OBS_MODE_OF_DATA, collect_into_store, dataset_spec, import_demonstrations
from robotime.run.contract import (ACTION_BOUNDS, action_bounds, check_env, critic_support, episode_limit,
                                   write_action_bounds)
from robotime.run.datasets import dataset_dir
from robotime.run.env_defaults import fit_defaults, fitted_line
from robotime.run.evaluate import EVAL_SEED_OFFSET, EvalResult, evaluate
from robotime.run.fleet import Fleet, collect_on_fleet
from robotime.run.names import check_names
from robotime.run.pace import Paced
from robotime.run.parallel import ActorPool, Order, PublishedPolicy
from robotime.run.proposals import fit_teacher_proposals
from robotime.run.recorder import Recorder
from robotime.run.results import CONTROLLERS, controller_fields, deployed_controller
from robotime.run.seeds import online_key, online_seed
from robotime.run.sources import own_teacher, recorded, source_env, source_teacher, teacher_version_of
from robotime.run.student import ProposalController, build_learner, student_actor, student_keys, student_view
from robotime.run.warm_start import fit_actor_init, teacher_start
from robotime.spaces import action_layout, batch_obs
from robotime.teachers.base import Teacher, check_teacher
from robotime.teachers.registry import policy_loader, teacher_key

PROGRESS, RESULT = "progress.json", "result.json"
TEACHER_RUN = "teacher"  # the run of a teacher trained from demonstrations (teacher 'bc:DATASET')
CLIPPED_WARNING = 0.01  # share of TD-target mass outside the critic's support that earns a warning
OVERRUN_WARNING = 0.1  # share of paced steps slower than their period that earns a warning
# With actors, the learner looks for robots back after every stretch of this many gradient steps
# (or of fused_updates, if more), so that a robot waits no longer than that for its next episode.
DISPATCH_STEPS = 10


def non_finite(metrics: dict[str, Any], state: LearnerState) -> list[str]:
    """The names of the losses and statistics in ``metrics``, and of the networks of ``state``
    (actor, critic), that hold a NaN or an infinity."""
    bad = [k for k, v in metrics.items() if not np.all(np.isfinite(np.asarray(v)))]
    for name, params in (("actor parameters", state.actor_params), ("critic parameters", state.critic_params)):
        if params is not None and not all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(params)):
            bad.append(name)
    return bad


def write_json(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


@dataclass
class _Progress:
    gradient_steps: int = 0
    online_env_steps: int = 0  # environment steps of the student episodes so far


@dataclass
class _Session:
    """What the phases of one run share once its data is on disk (``Run._open``)."""

    learner: Learner
    state: LearnerState
    progress: _Progress
    sampler: MixedSampler
    offline_eps: list[dict]
    online_eps: list[dict]
    online: Replay  # the student replay B
    online_store: EpisodeStore
    running_stats: bool  # the normaliser follows the student episodes (no teacher data)
    recorder: Recorder
    next_index: int  # the index (reset seed) of the next student episode to start
    bar: Any = None
    task: Any = None
    last_eval: float | None = None
    warned_clipping: bool = False

    @property
    def used(self) -> int:
        """Episodes of the budget spent so far."""
        return len(self.offline_eps) + len(self.online_eps)


class Run:
    """One run's directory, data, learner and bookkeeping (see module docstring)."""

    def __init__(self, config: RunConfig, out: str | Path, env: gym.Env | None = None,
                 teacher: Teacher | None = None, eval_env: gym.Env | None = None,
                 show_progress: bool = True, task_name: str | None = None, ray_address: str | None = None):
        self.out, self.show_progress = Path(out), show_progress
        self.task_name, self.ray_address = task_name, ray_address
        self.method: Method = config.method_row()
        config = recorded(config, env, teacher, task_name)  # objects under their entries (run/sources.py)
        self.custom_env = bool(config.env)  # an env of one's own, object or entry
        # A teacher of one's own: its data and evaluations stay in this run's directory.
        self.custom_teacher = teacher is not None or own_teacher(config.run)
        self.given_envs = env, eval_env  # as the user gave them, for the run of a teacher from demonstrations
        if config.actors and (self.custom_env or self.custom_teacher):
            raise ConfigError("actors build robotime's own tasks and teachers in their own processes; a run on an env "
                              "or a teacher of one's own (an object or an entry) is serial: use RunConfig.actors=0 "
                              "with them")
        if config.actors and config.demonstrations:
            raise ConfigError("actors build the run's teacher by its name in their own processes, and a run on "
                              "demonstrations has a teacher of its own ('none' or 'bc:DATASET'): use RunConfig.actors=0 "
                              "with demonstrations")
        # A new run's teacher is checked before anything is built; a run loaded again builds it where
        # first needed (the ``teacher`` property), so that acting or auditing its critic needs none.
        check_names(config, task=env is None, teacher=teacher is None and not (self.out / "config.json").exists())
        self._teacher = teacher
        if env is None and config.env:  # an entry's env is one of one's own, as an object given is
            env = source_env(config.run, OBS_MODE_OF_DATA[config.obs_mode])
        # A user's environment is checked against the contract (run/contract.py) before anything is collected.
        self.env = check_env(env) if env is not None else source_env(config.run, OBS_MODE_OF_DATA[config.obs_mode])
        self.action_bounds = action_bounds(env if env is not None else self.env)  # before check_env rescaled them
        self.eval_env = check_env(eval_env) if eval_env is not None else (
            self.env if self.custom_env else source_env(config.run, config.obs_mode))
        stored = RunConfig.load(self.out / "config.json") if (self.out / "config.json").exists() else None
        config = critic_support(config, self.env)  # stored complete: a resume compares numbers
        self.config, self.fitted = fit_defaults(config, self.env, stored)  # n_step for the env's reward
        config = self.config
        # What the budget's episodes are collected on: the env at a robot's pace where one is set.
        self.collect_env = Paced(self.env, config.control_hz) if config.control_hz else self.env
        self.keys = student_keys(self.env.observation_space, config.obs_mode, config.student_previous_action)
        if config.student_previous_action == "gripper" and not action_layout(self.env).gripper:
            raise ConfigError("student_previous_action='gripper' needs a gripper, and the environment's actions have "
                              "none: use 'all' or 'none'")
        # The actor's first weights: the teacher's where the student can start from them (run/warm_start.py).
        self.config, self.actor_init_line = fit_actor_init(config, stored, lambda: self.teacher, self._learner)
        # The teacher's proposals beside the actor's, for the methods that learn with it (run/proposals.py).
        self.config, self.proposals_line = fit_teacher_proposals(self.config, stored)
        self.deployed = deployed_controller(config.deploy, action_layout(self.env))
        self.normalizer: ObsNormalizer | None = None
        self._check_directory(stored)

    @functools.cached_property
    def teacher(self) -> Teacher | None:
        """The run's teacher: the object it was given, else the one its config names, built when
        first needed: none for ``none`` (demonstrations alone), BC trained on demonstrations for
        ``bc:DATASET`` (``_bc_teacher``)."""
        if self._teacher is not None:
            return self._teacher
        c = self.config
        if c.teacher == NO_TEACHER:
            return None
        dataset = bc_dataset(c.teacher)
        if dataset:
            return self._bc_teacher(dataset)
        check_names(c, task=False)
        return source_teacher(c.run)

    # -- set-up ----------------------------------------------------------------------
    def _check_directory(self, stored: RunConfig | None) -> None:
        """Refuse a directory that holds another run (``stored``, its config), else record this one's."""
        self.out.mkdir(parents=True, exist_ok=True)
        path = self.out / "config.json"
        if stored is not None:
            # beta None stands for the method's own: compare the beta each run trains with.
            stored, given = (dataclasses.replace(c, beta=c.method_row().beta) for c in (stored, self.config))
            if stored != given:
                diff = {k: (v, given.settings()[k]) for k, v in stored.settings().items() if v != given.settings()[k]}
                raise ConfigError(f"{self.out} holds another run (fields differ, stored vs given: {diff}); "
                                  "resume it with the same settings or choose another --out")
        else:
            write_json(path, self.config.to_dict())
        if not (self.out / ACTION_BOUNDS).exists():  # a run from before runs recorded them gets them now
            write_action_bounds(self.out, self.action_bounds)

    def teacher_data_dir(self) -> Path:
        """Where this run's teacher episodes (data D) are stored: under its own directory
        (``offline/``) for an environment or teacher of the user's and for demonstrations, else in
        the shared cache (``dataset_dir``)."""
        if self.custom_env or self.custom_teacher or self.config.demonstrations:
            return self.out / "offline"
        return dataset_dir(self.config)

    def _bc_teacher(self, dataset: str) -> Teacher:
        """The teacher of ``bc:DATASET``: BC on every episode of the demonstrations DATASET,
        trained (or resumed, or read back finished) as a run of its own in ``teacher/`` under
        this run's directory (``bc_teacher_config``), then loaded like any trained run."""
        env, eval_env = self.given_envs
        teacher_run = self.out / TEACHER_RUN
        config = bc_teacher_config(self.config, open_demonstrations(dataset).total_episodes, dataset)
        Run(config, teacher_run, env=env, eval_env=eval_env, show_progress=self.show_progress,
            task_name=self.task_name).run()
        return policy_loader()(teacher_run)

    def _teacher_version(self) -> str:
        """What identifies the teacher in the teacher data's spec: a registered teacher's version
        (``run.sources.teacher_version_of``), the weights' hash of a BC teacher from demonstrations,
        ``custom`` for a teacher of one's own."""
        c = self.config
        if self.custom_teacher:
            return "custom"
        if c.teacher == NO_TEACHER:
            return NO_TEACHER
        if bc_dataset(c.teacher):
            return f"sha-{self.teacher.digest}"
        return teacher_version_of(c.run)

    def _learner(self) -> Learner:
        return build_learner(self.config, self.env, self.keys)

    # -- pieces ----------------------------------------------------------------------
    def student_obs(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """What the student networks see of batched ``obs`` (``run.student.student_view``)."""
        return student_view(obs, self.keys, self.normalizer, self.config.student_previous_action)

    def _fit_normalizer(self, episodes: list[dict], refit: bool = False) -> None:
        """Load the run's statistics, or (first time, or ``refit``) compute them from ``episodes``."""
        path = self.out / "normalizer.json"
        if path.exists() and not refit:
            self.normalizer = ObsNormalizer.load(path)
        elif self.config.actor_init == "teacher":  # the statistics the teacher's weights were trained with
            self.normalizer = self.teacher.normalizer
            self.normalizer.save(path)
        elif episodes:
            self.normalizer = ObsNormalizer.from_episodes(episodes, self.keys)
            self.normalizer.save(path)

    def _student_actor(self, learner: Learner, state: LearnerState, key: jax.Array):
        proposals = (state.critic_params, self.teacher) if self.config.teacher_proposals else None
        return student_actor(learner, state.actor_params, self.student_obs, key, proposals)

    def _evaluate(self, learner: Learner, state: LearnerState, episodes: int, label: str,
                  acting: str = "mode") -> EvalResult:
        """Success on the run's evaluation seeds of the student acting by ``acting``: its
        "mode" (the paper's evaluation), its mode arm with the "switch" gripper rule
        (``robotime.gripper``), "sampled" actions, as it acts online, or "proposals": its
        deployed controller beside the teacher's, the critic taking the higher-valued action
        (``run.student.ProposalController``; on the run's environment, which the teacher reads)."""
        counter = iter(range(1 << 30))
        key = jax.random.PRNGKey(EVAL_SEED_OFFSET + self.config.seed)

        def sampled(obs: dict[str, np.ndarray]) -> np.ndarray:
            student_obs = self.student_obs(batch_obs(obs))
            return np.asarray(learner.act(state.actor_params, student_obs, jax.random.fold_in(key, next(counter)))[0][0])

        def distribution(obs: dict[str, np.ndarray]) -> ActionDistribution:
            params = learner.distribution(state.actor_params, self.student_obs(obs))
            return ActionDistribution.from_params(jax.device_get(params))

        def q_values(obs: dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
            return np.asarray(learner.q_values(state.critic_params, self.student_obs(batch_obs(obs)), actions[None]))[0]

        env = self.eval_env
        if acting == "sampled":
            policy = sampled
        elif acting == "proposals":
            rule = CONTROLLERS[self.deployed]
            policy = ProposalController(DeterministicController(distribution, rule),
                                        DeterministicController(self.teacher, rule), q_values)
            env = self.env
        else:
            policy = DeterministicController(distribution, CONTROLLERS[acting])
        return evaluate(env, policy, episodes, seed=self.config.seed, description=label,
                        show_progress=self.show_progress)

    def _teacher_success(self, acting: str = "mode") -> EvalResult | None:
        """The teacher under the same evaluation (same seeds and episodes, its mode arm and
        the gripper by ``CONTROLLERS[acting]``), cached; None for a run without a teacher."""
        c = self.config
        if self.teacher is None:
            return None
        rule = CONTROLLERS[acting]
        cache = None if self.custom_env or self.custom_teacher or bc_dataset(c.teacher) is not None else (
            Path(c.dataset_cache)
            / f"teacher-eval-{c.task}-{c.triplet}-{teacher_key(c.task, c.teacher)}"
              f"{'' if rule == 'argmax' else '-' + rule}-m{c.eval_episodes}-s{c.seed}.json")
        if cache is not None and cache.exists():
            d = json.loads(cache.read_text())
            return EvalResult(d["success"], tuple(d["ci95"]), d["any_step_success"], d["episodes"])
        env = self.env if self.custom_env else source_env(c.run, "state")
        result = evaluate(env, DeterministicController(self.teacher, rule), c.eval_episodes, seed=c.seed,
                          description=f"teacher{'' if rule == 'argmax' else ', ' + rule + ' gripper'}",
                          show_progress=self.show_progress)
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            write_json(cache, result.as_dict())
        return result

    # -- the run ---------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """The run's phases in order; each resumes from what its directory holds."""
        if (self.out / RESULT).exists():
            return json.loads((self.out / RESULT).read_text())
        for message in self.config.ignored_settings().values():  # one line each, and the run goes on
            warnings.warn(message, IgnoredSetting, stacklevel=3)
        c = self.config
        if self.fitted:
            print(f"{self.out}: {fitted_line(self.fitted)}", flush=True)
        for line in (self.actor_init_line, self.proposals_line):
            if line:
                print(f"{self.out}: {line}", flush=True)
        start = time.time()
        spec, limit = self._check_before_collecting()
        recorder = Recorder((self.out / "metrics.jsonl").open("a"), SummaryWriter(str(self.out / "tb")), start)
        teacher_store = EpisodeStore(self.teacher_data_dir(), spec) if c.n_offline else None
        online_store = EpisodeStore(self.out / "online", {**spec, "policy": "student"})
        with Fleet(c, self.ray_address, recorder.event) as fleet:
            lacking = len(online_store) < c.n_online or (teacher_store is not None and len(teacher_store) < c.n_offline)
            if c.actors and lacking:
                fleet.pool()  # the robots start at once, and get their first teacher episodes as they are ready
            built: list[tuple[Learner, tuple[LearnerState, _Progress]]] = []  # the learner at its last checkpoint
            offline_eps = self._teacher_episodes(teacher_store, fleet, lambda: built.append(self._built_learner()))
            (learner, restored), = built
            s = self._open(limit, offline_eps, online_store, recorder, learner, restored)
            with progress_bar(self.show_progress) as bar:
                s.bar, s.task = bar, bar.add_task(self._describe(s), **self._progress_count(s))
                self._offline_phase(s)
                self._online_phase(s, fleet)
                self._checkpoint(s)
        s.recorder.event({"kind": "trained", "gradient_steps": s.progress.gradient_steps, "episodes_used": s.used})
        self._warn_if_pace_overran()
        return self._final_evaluation(s)

    # -- the phases ------------------------------------------------------------------
    def _check_before_collecting(self) -> tuple[dict[str, Any], int]:
        """The teacher against the environment, and the episode length (an episode without
        an end never finishes), before any robot time is spent; the teacher data's spec."""
        c = self.config
        obs0, _ = self.env.reset(seed=c.seed)
        if self.teacher is not None:
            check_teacher(self.teacher, self.env, obs0)
        if c.actor_init == "teacher":
            teacher_start(self.teacher, self._learner(), c.student_previous_action)
        limit = episode_limit(self.env)
        spec = dataset_spec(c.run.source(), c.seed, self.env, self._teacher_version())
        return {**spec, "demonstrations": c.demonstrations} if c.demonstrations else spec, limit

    def _built_learner(self) -> tuple[Learner, tuple[LearnerState, _Progress]]:
        """The run's learner and its state and progress at the last checkpoint."""
        learner = self._learner()
        return learner, self._restore(learner)

    def _teacher_episodes(self, store: EpisodeStore | None, fleet: Fleet,
                          meanwhile: Callable[[], None]) -> list[dict]:
        """The run's n_offline teacher episodes (data D), collected into their ``store`` (None: the
        run has none) as needed, by the fleet's actors where the run has actors; ``meanwhile`` is
        called once, while the fleet acts its first teacher episodes, else before collecting."""
        c = self.config
        if store is not None and c.actors and len(store) < c.n_offline:
            collect_on_fleet(store, fleet.pool(), c.n_offline, c.seed, self.show_progress, meanwhile)
        else:
            meanwhile()
            if store is None:
                return []
            if c.demonstrations:
                import_demonstrations(store, c.demonstrations, self.teacher, c.n_offline, self.action_bounds,
                                      self.show_progress)
            else:
                collect_into_store(store, self.collect_env, self.teacher, c.n_offline, c.seed, self.show_progress)
        # The first n_offline slots: a store shared by concurrent runs may hold one more.
        return [store.load(slot)[0] for slot in store.indices()[: c.n_offline]]

    def _open(self, limit: int, offline_eps: list[dict], online_store: EpisodeStore, recorder: Recorder,
              learner: Learner, restored: tuple[LearnerState, _Progress]) -> _Session:
        """The student episodes on disk (in ``online_store``), both replays and the normaliser, for
        the ``learner`` at its last checkpoint (``restored``); the run's start in its metrics."""
        c = self.config
        offline = Replay.from_episodes(offline_eps, offline=True) if offline_eps else Replay(2, offline=True)
        online_store.discard_partial()
        stored = online_store.load_all()
        online_eps = [ep for ep, _ in stored]
        if len(online_eps) > c.n_online:
            raise ConfigError(f"{self.out / 'online'} holds {len(online_eps)} student episodes, more than the "
                              f"budget's {c.n_online}; it belongs to another run")
        steps_per_episode = max([len(ep["actions"]) for ep in offline_eps] or [limit])
        online = Replay(max(2, c.n_online * (steps_per_episode + 1)), offline=False)
        for ep in online_eps:
            online.add_episode(ep)
        # Without teacher data the first student episodes are a near-random policy's, in which
        # the objects hardly move: statistics follow all student episodes instead of freezing there.
        running_stats = not offline_eps and c.actor_init != "teacher"
        self._fit_normalizer(offline_eps or online_eps, refit=running_stats)
        state, progress = restored
        recorder.event({"kind": "start", "offline_episodes": len(offline_eps), "online_episodes": len(online_eps),
                        "gradient_steps": progress.gradient_steps, **({"fitted": self.fitted} if self.fitted else {})})
        # Past every stored episode's index (a serial run's are its slots), so no reset seed is used twice.
        next_index = 1 + max((meta.get("index", slot) for slot, (_, meta) in zip(online_store.indices(), stored)),
                             default=-1)
        return _Session(learner, state, progress, MixedSampler(offline, online, self._batch_fraction(learner)),
                        offline_eps, online_eps, online, online_store, running_stats, recorder, next_index)

    def _offline_phase(self, s: _Session) -> None:
        """Gradient steps on D alone: all of an offline-only method's training, AWAC's first
        phase, or a mixed method's warm-up; a checkpoint and an evaluation every
        ``offline_eval_every`` steps."""
        c, end = self.config, self._offline_steps()
        while s.progress.gradient_steps < end:
            next_stop = (s.progress.gradient_steps // c.offline_eval_every + 1) * c.offline_eval_every
            self._train_until(s, min(next_stop, end))
            if self.method.offline_only:
                s.bar.update(s.task, completed=s.progress.gradient_steps)
            self._checkpoint(s)
            if s.progress.gradient_steps < end:
                self._evaluate_during(s)

    def _online_phase(self, s: _Session, fleet: Fleet) -> None:
        """Student episodes until the budget is spent, each saved as it completes and followed
        by the gradient steps it is owed; after a resume, first the steps owed for the
        episodes on disk. With ``actors``, the episodes come from the fleet meanwhile."""
        c = self.config
        s.progress.online_env_steps = sum(len(e["actions"]) for e in s.online_eps)
        self._train_until(s, self._owed(s))
        if c.actors and len(s.online_eps) < c.n_online:
            return self._online_phase_with_actors(s, fleet.pool())
        while len(s.online_eps) < c.n_online:
            slot = s.online_store.begin_episode({"policy": "student"})
            actor = self._student_actor(s.learner, s.state, jax.random.PRNGKey(online_key(c.seed, slot)))
            ep = rollout(self.collect_env, actor, self.teacher, seed=online_seed(c.seed, slot))
            self._keep_student_episode(s, ep, slot, s.progress.gradient_steps, slot)
            self._train_until(s, self._owed(s))
            self._after_student_episode(s)

    def _online_phase_with_actors(self, s: _Session, pool: ActorPool) -> None:
        """The online phase with episodes from the fleet's actors while the learner trains
        (run/parallel.py): episode i starts from the serial loop's reset seed of slot i. The
        learner never trains ahead of the episodes it holds (it waits for the next), and no
        episode starts while it owes more than ``max_update_lag`` gradient steps (the actors
        wait), so a finished run has taken the serial loop's gradient steps. It trains in short
        stretches (``DISPATCH_STEPS``), giving each robot back its next episode in between, and
        publishes its policy every ``publish_every`` steps and whenever it has caught up."""
        import ray  # only a run with actors pays for importing it

        c = self.config

        def publish() -> tuple[Any, int]:
            host = jax.device_get(s.state.actor_params)
            steps = s.progress.gradient_steps
            critic = jax.device_get(s.state.critic_params) if c.teacher_proposals else None
            return ray.put(PublishedPolicy(steps, host, self.normalizer, critic)), steps

        def dispatch() -> None:
            while (pool.idle and len(s.online_eps) + pool.in_flight < c.n_online
                   and self._owed(s) - s.progress.gradient_steps <= c.max_update_lag):
                pool.start(Order(s.next_index, policy, policy_steps))
                s.next_index += 1

        policy, policy_steps = publish()
        dispatch()
        self._compile_updates(s)  # while the robots act their first episodes, not once the first is back
        while len(s.online_eps) < c.n_online:
            dispatch()
            behind = self._owed(s) > s.progress.gradient_steps
            if behind:
                stretch = max(DISPATCH_STEPS, c.fused_updates)
                self._train_until(s, min(self._owed(s), s.progress.gradient_steps + stretch))
                steps = s.progress.gradient_steps
                if steps - policy_steps >= c.publish_every or steps == self._owed(s):
                    policy, policy_steps = publish()
            for arrival in pool.arrivals(wait=not behind):
                if arrival.episode is None:  # lost with its actor (recorded); its index is not started again
                    continue
                slot = s.online_store.begin_episode({"policy": "student"})
                order = arrival.order
                self._keep_student_episode(s, arrival.episode, slot, order.policy_steps, order.index)
                self._after_student_episode(s)
        self._train_until(s, self._owed(s))

    def _compile_updates(self, s: _Session) -> None:
        """Compile the gradient step (and the fused one, with ``fused_updates``) on a batch of the
        data held, its result discarded: a jitted function compiles at its first call, which would
        otherwise come with the first episode back, every robot waiting for it."""
        if not (s.sampler.offline.num_steps or s.sampler.online.num_steps):
            return
        batch, key = self._batch(s, s.progress.gradient_steps)
        jax.block_until_ready(s.learner.update(s.state, batch, key))
        k = self.config.fused_updates
        if k > 1:
            stacked = jax.tree.map(lambda x: np.stack([x] * k), batch)
            jax.block_until_ready(s.learner.update_many(s.state, stacked, jnp.stack([key] * k)))

    def _owed(self, s: _Session) -> int:
        """The gradient steps due for the student steps stored so far (``run.budget.updates_due``)."""
        return updates_due(s.progress.online_env_steps, self.config.updates_per_step, self._offline_steps())

    def _keep_student_episode(self, s: _Session, ep: dict, slot: int, policy_steps: int, index: int) -> None:
        """Store a student episode in the slot it began and give it to the replay; ``policy_steps``:
        the gradient steps of the policy that acted, ``index``: the episode's reset seed's index."""
        c = self.config
        s.online_store.append(ep, {"policy": "student", "seed": online_seed(c.seed, index), "index": index,
                                   "success": episode_success(ep), "gradient_steps": policy_steps}, slot=slot)
        s.online_eps.append(ep)
        s.online.add_episode(ep)
        s.recorder.episode(s.progress.gradient_steps, s.used, ep, policy_steps)
        if s.running_stats:
            self._fit_normalizer(s.online_eps, refit=True)
        s.progress.online_env_steps += len(ep["actions"])

    def _after_student_episode(self, s: _Session) -> None:
        """The progress bar, and the checkpoint and evaluation that fall due with a stored episode."""
        c = self.config
        s.bar.update(s.task, completed=len(s.online_eps), description=self._describe(s))
        if len(s.online_eps) % c.checkpoint_every == 0:
            self._checkpoint(s)
        if s.used % c.eval_every == 0 and len(s.online_eps) < c.n_online:
            self._evaluate_during(s)

    def _offline_steps(self) -> int:
        """Gradient steps on D alone before the first student episode: all of an offline-only
        method's training, AWAC's first phase, or a mixed method's warm-up."""
        c = self.config
        return c.offline_updates if self.method.trains_offline_updates else c.warmup_updates

    def _final_evaluation(self, s: _Session) -> dict[str, Any]:
        """The student's deterministic controllers (the mode, and with a gripper the switch
        rule) and sampled actions, and the teacher's controllers, on the same evaluation
        episodes; the deployed controller's are the result's success (run/results.py)."""
        c, m = self.config, self.method
        controllers = ("mode", "switch") if action_layout(self.env).gripper else ("mode",)
        students = {name: self._evaluate(s.learner, s.state, c.eval_episodes, f"final eval, {name}", acting=name)
                    for name in controllers}
        teachers = {name: self._teacher_success(name) for name in controllers}
        deployed = self.deployed
        s.recorder.eval(s.progress.gradient_steps, s.used, len(s.online_eps), students[deployed])
        sampled = self._evaluate(s.learner, s.state, c.eval_episodes, "final eval, sampled actions", acting="sampled")
        proposals = {}
        if c.teacher_proposals:
            both = self._evaluate(s.learner, s.state, c.eval_episodes, "final eval, with the teacher's proposals",
                                  acting="proposals")
            proposals = {"final_proposals_success": both.success, "final_proposals_ci95": list(both.ci95)}
        online_eps = s.online_eps
        result = {
            "method": m.name, **self._what_ran(),
            "obs_mode": c.obs_mode, "budget": c.budget, "offline_fraction": c.offline_fraction, "seed": c.seed,
            "beta": m.beta, "gripper_beta": m.gripper_beta, "eta": c.eta,
            **controller_fields(deployed, students, teachers), "eval_episodes": c.eval_episodes,
            "final_sampled_success": sampled.success, "final_sampled_ci95": list(sampled.ci95), **proposals,
            "episodes_used": s.used, "offline_episodes": len(s.offline_eps), "online_episodes": len(online_eps),
            "online_student_success": float(np.mean([episode_success(e) for e in online_eps])) if online_eps else None,
            "gradient_steps": s.progress.gradient_steps, "updates_per_step": c.updates_per_step,
            "wall_seconds": s.recorder.wall_seconds(),
        }
        if c.control_hz:  # from the steps, whatever the simulator's speed and wherever the episodes were acted
            steps = sum(len(e["actions"]) for e in s.offline_eps + online_eps)
            result["robot_seconds"] = steps / c.control_hz
        write_json(self.out / RESULT, result)
        s.recorder.event({"kind": "end", **result})
        s.recorder.close()
        return result

    def _what_ran(self) -> dict[str, Any]:
        """What a result records of what ran: the config's source (``RunSpec.source``: the task
        and triplet, or the env entry and its keyword arguments; the teacher), and for an env of
        one's own a ``task`` in words, the name the user gave, else its registered id, else its class."""
        c = self.config
        if not self.custom_env:
            return c.run.source()
        spec = self.env.unwrapped.spec
        task = self.task_name or (spec.id if spec is not None else type(self.env.unwrapped).__name__)
        return {"task": task, "triplet": None, **c.run.source()}

    # -- within the phases -----------------------------------------------------------
    def _train_until(self, s: _Session, target_steps: int) -> None:
        """Gradient steps until ``target_steps``, ``fused_updates`` of them to a compiled call
        where that many are due (the rest one by one, so the call compiles for one length)."""
        c = self.config
        while s.progress.gradient_steps < target_steps:
            step = s.progress.gradient_steps
            k = c.fused_updates if target_steps - step >= c.fused_updates else 1
            batches, keys = zip(*(self._batch(s, step + i) for i in range(k)))
            if k == 1:
                s.state, metrics = s.learner.update(s.state, batches[0], keys[0])
            else:
                s.state, metrics = s.learner.update_many(s.state, jax.tree.map(lambda *x: np.stack(x), *batches),
                                                         jnp.stack(keys))
            s.progress.gradient_steps += k
            if s.progress.gradient_steps // c.log_every > step // c.log_every:  # a training report is due
                metrics = jax.device_get(metrics)
                self._stop_if_diverged(s, metrics)
                self._warn_if_support_clips(s, metrics)
                s.recorder.train(s.progress.gradient_steps, s.used, metrics)
                s.bar.update(s.task, description=self._describe(s))

    def _batch(self, s: _Session, step: int) -> tuple[dict[str, Any], jax.Array]:
        """Gradient step ``step``'s batch and PRNG key, each a function of the seed and the step."""
        c = self.config
        n_step = c.n_step if self.method.needs_critic else 1  # the n-step returns feed the critic alone
        batch = s.sampler.sample(np.random.default_rng([c.seed, step]), c.batch_size, n_step, c.discount,
                                 reward_key=self.method.reward_key, step=step)
        batch = {**batch, "obs": self.student_obs(batch["obs"]), "next_obs": self.student_obs(batch["next_obs"])}
        return batch, jax.random.PRNGKey(c.seed * 7919 + step)

    def _progress_count(self, s: _Session) -> dict[str, int]:
        """What the progress bar counts: an offline-only method's gradient steps, else student episodes."""
        if self.method.offline_only:
            return {"total": self.config.offline_updates, "completed": s.progress.gradient_steps}
        return {"total": self.config.n_online, "completed": len(s.online_eps)}

    def _describe(self, s: _Session) -> str:
        student = (f" | student success (last 20) {np.mean([episode_success(e) for e in s.online_eps[-20:]]):.2f}"
                   if s.online_eps else "")
        ev = f" | eval {s.last_eval:.2f}" if s.last_eval is not None else ""
        return f"{self.method.name}: episodes {s.used}/{self.config.budget}{student}{ev} | grad steps " \
               f"{s.progress.gradient_steps}"

    def _evaluate_during(self, s: _Session) -> None:
        result = self._evaluate(s.learner, s.state, self.config.eval_episodes_during, "eval", acting=self.deployed)
        s.last_eval = result.success
        s.recorder.eval(s.progress.gradient_steps, s.used, len(s.online_eps), result)

    def _warn_if_support_clips(self, s: _Session, metrics: dict[str, Any]) -> None:
        """Once a run: a warning when more than ``CLIPPED_WARNING`` of the TD targets' mass
        falls outside the critic's support, whose returns the critic then cannot represent."""
        clipped = float(metrics.get("td_clipped", 0.0))
        if clipped > CLIPPED_WARNING and not s.warned_clipping:
            s.warned_clipping = True
            c = self.config
            warnings.warn(f"{100 * clipped:.1f} % of the critic's TD-target mass falls outside its support "
                          f"[{c.critic_v_min:g}, {c.critic_v_max:g}] at gradient step {s.progress.gradient_steps} and "
                          "is clipped to its ends: widen it (--critic-v-min, --critic-v-max) to hold the returns of "
                          "this task's rewards at this discount", RuntimeWarning, stacklevel=2)

    def _warn_if_pace_overran(self) -> None:
        """A warning when more than ``OVERRUN_WARNING`` of the steps this process paced took longer
        than their period: the simulator is slower than the control rate, so the run's wall time
        exceeds its robot time (the actors' steps are not counted here)."""
        env = self.collect_env
        if isinstance(env, Paced) and env.steps and env.overruns > OVERRUN_WARNING * env.steps:
            warnings.warn(f"{env.overruns} of {env.steps} paced steps took longer than their period of "
                          f"{1000 * env.period:.3g} ms at control_hz={env.hz:g}: the simulator is slower than this "
                          "control rate, and the run's wall time exceeds its robot time", RuntimeWarning, stacklevel=2)

    def _stop_if_diverged(self, s: _Session, metrics: dict[str, Any]) -> None:
        """Stop the run, keeping the last checkpoint (every one written was checked here
        first), when a loss or the parameters are not finite."""
        bad = non_finite(metrics, s.state)
        if not bad:
            return
        step = s.progress.gradient_steps
        last = json.loads((self.out / PROGRESS).read_text())["gradient_steps"] if (self.out / PROGRESS).exists() else 0
        s.recorder.event({"kind": "diverged", "gradient_steps": step, "non_finite": bad})
        raise TrainingDiverged(
            f"training diverged: {', '.join(bad)} not finite (NaN or inf) at gradient step {step} (checked every "
            f"{self.config.log_every} steps, log_every, and before each checkpoint); the run stopped. "
            f"Its episodes are kept, and {self.out / CHECKPOINT_FILE} holds the last good learner state (step {last}); "
            "the losses before it are in metrics.jsonl. Lower the learning rates or check the rewards and "
            "observations for infinities, then train into a new --out")

    def _batch_fraction(self, learner: Learner):
        schedule_steps = learner.config.schedule_steps
        return lambda step: self.method.offline_fraction(step / schedule_steps)

    def _checkpoint(self, s: _Session) -> None:
        self._stop_if_diverged(s, {})
        tmp = self.out / (CHECKPOINT_FILE + ".tmp")
        tmp.write_bytes(s.learner.state_to_bytes(s.state))
        os.replace(tmp, self.out / CHECKPOINT_FILE)
        write_json(self.out / PROGRESS, s.progress.__dict__)

    def _restore(self, learner: Learner) -> tuple[LearnerState, _Progress]:
        path = self.out / CHECKPOINT_FILE
        if not path.exists():
            state = learner.init(jax.random.PRNGKey(self.config.seed))
            if self.config.actor_init == "teacher":
                weights, _ = teacher_start(self.teacher, learner, self.config.student_previous_action)
                state = learner.with_actor(state, weights)
            return state, _Progress()
        try:
            state = learner.state_from_bytes(path.read_bytes())
            progress = _Progress(**json.loads((self.out / PROGRESS).read_text()))
        except (ValueError, OSError, TypeError) as err:
            raise ConfigError(f"cannot resume from {path}: {err}; delete {path} and {self.out / PROGRESS} to "
                              "restart the learner (collected episodes are kept)") from err
        if int(state.step) != progress.gradient_steps:
            raise ConfigError(f"{path} and {self.out / PROGRESS} disagree on the gradient steps; delete both to "
                              "restart the learner (collected episodes are kept)")
        return state, progress


def bc_teacher_config(config: RunConfig, episodes: int, dataset: str) -> RunConfig:
    """The run that makes the teacher of ``teacher='bc:DATASET'``: BC, without a teacher, on all
    ``episodes`` episodes of the demonstrations ``dataset``, with the student's task,
    observations, seed, network and its optimiser, batch size, offline updates and the
    evaluation settings of an offline method."""
    run = dataclasses.replace(config.run, method="bc", teacher=NO_TEACHER, demonstrations=dataset, budget=episodes,
                              offline_fraction=1.0)
    training = TrainingConfig(batch_size=config.batch_size, offline_updates=config.offline_updates,
                              student_previous_action=config.student_previous_action)
    learner = LearnerConfig(network=config.learner.network, actor_lr=config.actor_lr,
                            max_grad_norm=config.max_grad_norm)
    online = EvaluationConfig()  # the settings of student episodes, which BC has none of
    evaluation = dataclasses.replace(config.evaluation, eval_every=online.eval_every,
                                     checkpoint_every=online.checkpoint_every)
    return RunConfig(run=run, training=training, learner=learner, evaluation=evaluation)


def train(config: RunConfig, out: str | Path, env: gym.Env | None = None, teacher: Teacher | None = None,
          eval_env: gym.Env | None = None, show_progress: bool = True, task_name: str | None = None,
          ray_address: str | None = None) -> dict[str, Any]:
    """Run (or resume) one budgeted training run and return its result (see module docstring).

    ``env`` and ``teacher`` replace the task's own: any ``gymnasium.Env`` that keeps the
    environment contract (``run/contract.py``), and any callable from batched observations to
    a ``robotime.distributions.ActionDistribution`` of its action layout; without them the run
    builds the ones ``config.env`` and ``config.teacher`` name (entries, ``robotime.entries``).
    The run's files record objects by their entries (``run.sources.recorded``). ``task_name`` is
    what the result records as the task of such an env (default: its registered id, else its class).
    With ``config.actors``, the actors run on the Ray cluster at ``ray_address``, else on the
    Ray already initialised, else on a local Ray that the run starts and stops.
    """
    return Run(config, out, env=env, teacher=teacher, eval_env=eval_env, show_progress=show_progress,
               task_name=task_name, ray_address=ray_address).run()
