"""RunConfig: one budgeted training run, composed of its parts.

The parts are plain frozen dataclasses, each owning its settings, their defaults and
their checks: ``RunSpec`` (what is run: task, teacher, method, budget, split, seed),
``TrainingConfig`` (how the learner is fed), ``LearnerConfig`` with its ``network``,
``critic`` and ``mpo`` parts (robotime.agents), ``ActingConfig`` (a robot's pace, actors while learning)
and ``EvaluationConfig`` (evaluation and bookkeeping). A setting's name is unique across
the parts, so the parts read as one flat set of names: ``RunConfig(budget=300, beta=0.5)``,
``config.budget``, ``robotime train --budget 300``, ``study --sweep beta`` and the flat
``config.json`` files of format 2 all use them. A new setting is one ``setting(...)``
field in one part.

The names of tasks, triplets and teachers are checked against their registries where a
run is built (``robotime.run.names``), not here; the method's name is checked here, since
the method table decides which parts a run uses and how its budget may be split.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from robotime.agents.learner import LearnerConfig
from robotime.agents.methods import METHODS, Method, get_method
from robotime.data.demonstrations import NO_TEACHER, bc_dataset
from robotime.settings import ConfigError, IgnoredSetting, bad, check_choices, setting, setting_fields

STUDENT_PREVIOUS_ACTION = ("none", "gripper", "all")
ACTOR_INIT = ("random", "teacher")
CONFIG_FORMAT = 3  # 1: flat, before files carried a "format"; 2: flat; 3: one object per part

__all__ = ["ConfigError", "IgnoredSetting", "RunConfig", "TrainingDiverged", "SETTINGS", "BEFORE_FIELD"]


class TrainingDiverged(RuntimeError):
    """A loss or a parameter became NaN or infinite: the run stops before it checkpoints it."""


@dataclass(frozen=True)
class RunSpec:
    """What is run: one method on one task/triplet/teacher under a budget of episodes."""

    task: str = setting("ministack", "the task (ministack, rgb-stacking)")
    triplet: str = setting("1", "the object triplet (1-5, train, heldout)")
    env: str = setting("", "an environment of one's own instead of the task: a registered Gymnasium id "
                           "(InvertedPendulum-v5) or module:attribute, a callable returning a gymnasium.Env (the "
                           "module on sys.path or a file, my_envs.py:make)")
    env_kwargs: str = setting("{}", "the env entry's keyword arguments, a JSON object (gymnasium.make's, "
                                    "max_episode_steps among them, or the callable's)")
    teacher: str = setting("generalization", "a teacher name (mastery, generalization; on ministack also the "
                                             "learned generalist), the path of a policy file or run directory, "
                                             "module:attribute, a teacher of one's own, 'bc:DATASET' (BC trained on "
                                             "demonstrations, in the run's teacher/) or 'none' (demonstrations alone)")
    demonstrations: str = setting("", "the teacher data are the first round(p N) episodes of this Minari dataset "
                                      "(its directory or id) instead of teacher rollouts; it needs actions only. "
                                      "Unset: the teacher's rollouts (with teacher 'bc:DATASET': DATASET)")
    method: str = setting("r-crr", "the method, a row of the method table")
    budget: int = setting(300, "N: episodes of robot time, offline (teacher) and online (student)")
    offline_fraction: float = setting(0.5, "p: round(p N) teacher episodes, the rest the student's")
    seed: int = setting(0, "seed of the run's teacher data, networks and episodes")
    obs_mode: str = setting("state", "what the student observes: 'state' or 'vision' (cameras + proprioception)",
                            ("state", "vision"))
    image_size: int = setting(64, "camera images are this many pixels square (vision)")

    def __post_init__(self) -> None:
        object.__setattr__(self, "triplet", str(self.triplet))
        check_choices(self)
        taught_by = bc_dataset(self.teacher)
        if taught_by == "":
            raise bad(self, "teacher", "'bc:' takes the demonstrations BC learns from: bc:DATASET, a Minari dataset's "
                                       "directory or id")
        if taught_by and not self.demonstrations:
            object.__setattr__(self, "demonstrations", taught_by)
        if self.teacher == NO_TEACHER and not self.demonstrations:
            raise bad(self, "teacher", "'none' means no teacher to query, so the teacher data must be demonstrations: "
                                       "give RunConfig.demonstrations (--demonstrations DATASET)")
        try:
            kwargs = json.loads(self.env_kwargs)
        except ValueError:
            kwargs = None
        if not isinstance(kwargs, dict):
            raise bad(self, "env_kwargs", "must be a JSON object of keyword arguments, e.g. '{\"max_episode_steps\": "
                                          "100}'")
        object.__setattr__(self, "env_kwargs", json.dumps(kwargs, sort_keys=True))  # one spelling per value
        if not self.env and kwargs:
            raise bad(self, "env_kwargs", "keyword arguments of an env entry: give the env too")
        if self.env and (self.task, self.triplet) != (RunSpec.task, RunSpec.triplet):
            name = "task" if self.task != RunSpec.task else "triplet"
            raise bad(self, name, f"picks a built-in task's environment, and env={self.env!r} names the "
                                  f"environment instead: leave {name} unset")
        if self.method not in METHODS:
            raise bad(self, "method", f"unknown method; choose one of {sorted(METHODS)}")
        if self.budget < 1:
            raise bad(self, "budget", "the budget is a number of episodes, at least 1")
        if not 0.0 <= self.offline_fraction <= 1.0:
            raise bad(self, "offline_fraction", "must lie in [0, 1]")
        if self.image_size < 1:
            raise bad(self, "image_size", "must be a positive integer")

    @property
    def env_keywords(self) -> dict[str, Any]:
        """The env entry's keyword arguments (``env_kwargs``) as a dict."""
        return json.loads(self.env_kwargs)

    def source(self) -> dict[str, Any]:
        """What the run acts on, as the files it writes record it: the env entry and its keyword
        arguments, or the built-in task and triplet; and the teacher."""
        if self.env:
            return {"env": self.env, "env_kwargs": self.env_keywords, "teacher": self.teacher}
        return {"task": self.task, "triplet": self.triplet, "teacher": self.teacher}

    def omitted(self) -> tuple[str, ...]:
        """The settings ``config.json`` leaves out as not what ran: a run on an env of its own has
        no task or triplet."""
        return ("task", "triplet") if self.env else ()

    @property
    def n_offline(self) -> int:
        return int(round(self.offline_fraction * self.budget))

    @property
    def n_online(self) -> int:
        return self.budget - self.n_offline


@dataclass(frozen=True)
class TrainingConfig:
    """How the learner is fed: batches, gradient steps, and the method's prior and weights."""

    batch_size: int = setting(64, "transitions per gradient step")
    updates_per_step: float = setting(1.0, "gradient steps per environment step of the student (paper: 0.2)")
    fused_updates: int = setting(1, "gradient steps compiled into one call (a scan over that many batches): the "
                                    "same steps, fewer calls")
    offline_updates: int = setting(20_000, "gradient steps of the offline-only methods (BC, CRR) and of AWAC's "
                                           "offline phase")
    warmup_updates: int = setting(0, "gradient steps on the teacher episodes alone before the first student "
                                     "episode, for the methods that learn from both (0, the paper's)")
    offline_batch_fraction: float = setting(0.5, "share of each batch drawn from the teacher episodes where "
                                                 "teacher and student episodes are mixed (paper: 0.5)")
    beta: float | None = setting(None, "the teacher's weight in the prior mixture (None: the method's)")
    gripper_beta: float | None = setting(
        None, "None (the paper's): the gripper comes with its sample's arm from one mixture of whole actions; a "
              "number: the teacher's weight in a mixture of the gripper alone, drawn apart from the arm's")
    eta: float = setting(1.0, "temperature of the exponential weights (MPO and R-MPO learn theirs from a KL bound)")
    student_previous_action: str = setting(
        "none", "what of its previous action the student observes: 'none' (against the copycat problem), "
                "'gripper' (its gripper command), 'all'", STUDENT_PREVIOUS_ACTION)
    actor_init: str | None = setting(
        None, "the student actor's first weights: 'random', or 'teacher', the teacher's own (a robotime policy of "
              "the student's network and observations); None: the teacher's where the student can start from them, "
              "else random (robotime.run.warm_start)", ACTOR_INIT, kind=str)

    def __post_init__(self) -> None:
        check_choices(self)
        for name in ("batch_size", "fused_updates"):
            if getattr(self, name) < 1:
                raise bad(self, name, "must be a positive integer")
        if self.updates_per_step <= 0:
            raise bad(self, "updates_per_step", "must be positive (the paper uses 0.2: 1 gradient step per 5 actor "
                                                "steps)")
        if self.offline_updates < 0 or self.warmup_updates < 0:
            name = "offline_updates" if self.offline_updates < 0 else "warmup_updates"
            raise bad(self, name, "must be 0 or a positive number of gradient steps")
        if not 0.0 < self.offline_batch_fraction < 1.0:
            raise bad(self, "offline_batch_fraction", "must lie in (0, 1) (the paper: 0.5)")
        for name in ("beta", "gripper_beta"):
            if getattr(self, name) is not None and not 0.0 <= getattr(self, name) <= 1.0:
                raise bad(self, name, "the teacher's mixture weight must lie in [0, 1]")
        if self.eta <= 0:
            raise bad(self, "eta", "the temperature must be positive")


@dataclass(frozen=True)
class ActingConfig:
    """How episodes are acted: at a robot's pace, and by a fleet of actors while the learner trains.

    ``control_hz`` paces the budget's episodes, teacher and student, in the run's process and in
    its actors (run/pace.py); evaluation episodes are not robot time spent from the budget and
    run unpaced. ``episode_timeout`` is the time an actor's episode may take once the actor is
    ready; past it the actor counts as hung and is replaced like a dead one (run/parallel.py).
    ``actor_resources`` places actor i on the Ray node holding the i-th custom resource named
    (run/parallel.py), as a robot's own computer would host its actor.
    """

    control_hz: float | None = setting(
        None, "the budget's episodes (teacher and student) step at this control rate, each step taking at least "
              "1/hz s of wall clock as a robot's would, and the result states their robot time (robot_seconds); "
              "evaluation runs unpaced. None: as fast as the simulator")
    actors: int = setting(0, "the budget's episodes, teacher and student, come from this many Ray actors (robots), "
                             "the student's while the learner trains; 0: the serial loop, an episode and then the "
                             "gradient steps it is owed")
    actor_resources: str = setting(
        "", "with actors, Ray custom resources separated by commas, one per actor (robot-a,robot-b): actor i and "
            "its replacements take one unit of the i-th, so they run on the node that holds it (on a cluster, the "
            "robot's computer: ray start --resources='{\"robot-a\": 1}'); a local Ray holds them all. Empty: "
            "anywhere")
    episode_timeout: float | None = setting(
        None, "with actors, an episode that has not come back this many seconds after it started on a ready actor "
              "is a hung robot's: the actor is killed and replaced, the episode neither stored nor counted; choose "
              "it longer than any healthy episode. None: no timeout")
    publish_every: int = setting(100, "with actors, the learner publishes its policy every this many gradient "
                                      "steps, and whenever it has caught up with its episodes; an actor starts each "
                                      "episode with the newest")
    max_update_lag: int = setting(1000, "with actors, no new episode starts while the learner owes more than this "
                                        "many gradient steps")

    def __post_init__(self) -> None:
        if self.publish_every < 1:
            raise bad(self, "publish_every", "must be a positive integer")
        for name in ("actors", "max_update_lag"):
            if getattr(self, name) < 0:
                raise bad(self, name, "must be 0 or a positive integer")
        for name in ("control_hz", "episode_timeout"):
            if getattr(self, name) is not None and not getattr(self, name) > 0:
                raise bad(self, name, "must be a positive number, or None for none")
        if not all(self.actor_resource_names):
            raise bad(self, "actor_resources", "resource names separated by commas, none of them empty")

    @property
    def actor_resource_names(self) -> tuple[str, ...]:
        """The custom resource of each actor, in order (empty: the actors go anywhere)."""
        return tuple(name.strip() for name in self.actor_resources.split(",")) if self.actor_resources else ()


@dataclass(frozen=True)
class EvaluationConfig:
    """Evaluation and bookkeeping."""

    eval_every: int = setting(50, "evaluate every this many episodes used")
    offline_eval_every: int = setting(5_000, "offline-only methods evaluate every this many gradient steps")
    eval_episodes_during: int = setting(20, "episodes of each evaluation during training")
    eval_episodes: int = setting(100, "episodes of the final evaluation, the same for student and teacher")
    checkpoint_every: int = setting(10, "checkpoint the learner every this many student episodes")
    dataset_cache: str = setting("runs/.datasets", "where teacher episodes are kept and shared between runs")
    deploy: str = setting("auto", "the deterministic controller deployed, for student and teacher alike: 'mode' "
                                  "(the paper's), 'switch' (the mode arm, the switch gripper rule) or 'auto' (switch "
                                  "with a gripper, else mode)", ("auto", "mode", "switch"))
    log_every: int = setting(200, "log the training losses (metrics.jsonl, TensorBoard) and check them for NaNs every "
                                  "this many gradient steps")

    def __post_init__(self) -> None:
        check_choices(self)
        for name in ("eval_every", "offline_eval_every", "eval_episodes_during", "eval_episodes", "checkpoint_every",
                     "log_every"):
            if getattr(self, name) < 1:
                raise bad(self, name, "must be a positive integer")


PARTS: dict[str, type] = {"run": RunSpec, "training": TrainingConfig, "learner": LearnerConfig,
                          "acting": ActingConfig, "evaluation": EvaluationConfig}
# Each setting's flat name -> its path from RunConfig, e.g. "critic_atoms": ("learner", "network", "critic_atoms").
_FIELDS = [((part, *path), f) for part, cls in PARTS.items() for path, f in setting_fields(cls)]
SETTINGS: dict[str, tuple[str, ...]] = {path[-1]: path for path, _ in _FIELDS}
SETTING_FIELDS: dict[str, dataclasses.Field] = {path[-1]: f for path, f in _FIELDS}
# The parts that only some methods use, and the methods that use them.
_METHOD_PARTS: dict[tuple[str, ...], tuple[str, Any]] = {
    ("learner", "critic"): ("the methods with a critic", lambda m: m.needs_critic),
    ("learner", "mpo"): ("MPO and R-MPO", lambda m: m.kl_constrained),
}


def unused_part_settings(method: Method) -> frozenset[str]:
    """The settings of the parts ``method`` has no use for (a critic's for a method without one,
    MPO's for the others): a run of it must leave them unset."""
    return frozenset(name for name, path in SETTINGS.items() for part, (_, uses) in _METHOD_PARTS.items()
                     if path[:len(part)] == part and not uses(method))


_ONLINE = ("the methods with student episodes ({which})", lambda c, m: not m.offline_only)
# The settings of the other parts that only some methods use: what uses them, and whether a
# run's method (of the run's config) does. A run warns of each such setting given a value of
# its own that its method ignores (``RunConfig.ignored_settings``), and runs on; ``{which}``
# becomes the methods that use it.
_METHOD_SETTINGS: dict[str, tuple[str, Callable[[Any, Method], bool]]] = {
    "offline_updates": ("the methods with an offline phase ({which}) and a teacher trained from demonstrations "
                        "(teacher 'bc:DATASET')",
                        lambda c, m: m.trains_offline_updates or bc_dataset(c.teacher) is not None),
    "offline_eval_every": ("an offline phase ({which}), a warm-up (warmup_updates) or a teacher trained from "
                           "demonstrations (teacher 'bc:DATASET')",
                           lambda c, m: m.trains_offline_updates or c.warmup_updates > 0
                           or bc_dataset(c.teacher) is not None),
    "offline_batch_fraction": ("the methods whose batches mix teacher and student episodes ({which})",
                               lambda c, m: m.data == "D+B"),
    "eta": ("the methods whose weights have a fixed temperature ({which})",
            lambda c, m: m.needs_critic and not m.kl_constrained and m.schedule is None),
    "num_samples": ("the methods that sample a prior or an advantage baseline ({which})",
                    lambda c, m: m.prior != "behaviour_actions" or m.weight == "advantage"),
    **{name: _ONLINE for name in ("updates_per_step", "eval_every", "checkpoint_every", "publish_every",
                                  "max_update_lag")},
}

# The settings of format 2 (flat config.json files).
FORMAT_2_SETTINGS = (
    "task", "triplet", "teacher", "method", "budget", "offline_fraction", "seed", "obs_mode", "image_size",
    "batch_size", "updates_per_step", "offline_updates", "warmup_updates", "offline_batch_fraction", "beta",
    "gripper_beta", "eta", "num_samples", "actor_lr", "student_previous_action", "hidden", "discount", "n_step",
    "critic_lr", "td_next_action", "critic_head", "critic_v_min", "critic_v_max", "critic_atoms", "mpo_epsilon",
    "mpo_epsilon_mean", "mpo_epsilon_gripper", "mpo_epsilon_std", "mpo_init_alpha_std", "actors", "publish_every",
    "max_update_lag", "eval_every", "offline_eval_every", "eval_episodes_during", "eval_episodes",
    "checkpoint_every", "dataset_cache")
# What a run did before each setting existed, as that setting's value, for the stored
# configs written without it; every setting added from now on needs an entry. MPO's std
# bound and its initial multiplier were fixed at 1e-6 and 1000 before they became settings.
BEFORE_FIELD: dict[str, Any] = {
    "mpo_epsilon": 0.1, "mpo_epsilon_std": 1e-6, "mpo_init_alpha_std": 1000.0,
    "mpo_epsilon_mean": 0.0025, "mpo_epsilon_gripper": 0.0025,
    "critic_head": (128,), "critic_v_min": 0.0, "critic_v_max": 100.0, "critic_atoms": 48,
    "warmup_updates": 0, "student_previous_action": "none", "td_next_action": "sampled",
    "actors": 0, "publish_every": 100, "max_update_lag": 1000, "gripper_beta": None,
    # settings of format 3 that were fixed values before
    "camera_channels": (16, 32, 32, 32), "camera_features": 64, "min_std": 1e-2, "init_std": 0.5,
    "td_next_samples": 4, "target_update": "polyak", "tau": 0.005, "target_period": 100, "max_grad_norm": 40.0,
    "mpo_per_dimension": True, "mpo_init_temperature": 10.0, "mpo_init_alpha_mean": 10.0,
    "mpo_init_alpha_gripper": 10.0, "mpo_dual_lr": 1e-2,
    # settings of format 3 that are new mechanisms, off before
    "fused_updates": 1, "critic_layer_norm": False, "ensemble": 1, "ensemble_subset": 2, "teacher_proposals": False,
    "control_hz": None, "episode_timeout": None, "actor_resources": "", "demonstrations": "", "actor_init": "random",
    # changes no training; the results of older runs are upgraded to the controller "auto" deploys
    "deploy": "auto",
    # changes no training: the loss-logging interval, fixed at 200 before
    "log_every": 200,
    # runs on robotime's own tasks alone before an env of one's own could be named
    "env": "", "env_kwargs": "{}",
}
# Settings that change nothing a run learns or reports (its logging): a stored config written
# before one existed is read with its BEFORE_FIELD value, not refused.
BOOKKEEPING = ("log_every",)
_KIND_WORDS = {int: "an integer", float: "a number", str: "a string", bool: "true or false",
               tuple: "a sequence of layer sizes"}


def describe_source(source: dict[str, Any]) -> str:
    """The environment of a run's ``RunSpec.source()`` in words: its env entry (with its keyword
    arguments), or its task and triplet."""
    if "env" in source:
        kwargs = source.get("env_kwargs") or {}
        return source["env"] + (f" {json.dumps(kwargs, sort_keys=True)}" if kwargs else "")
    return f"{source.get('task', '?')} triplet {source.get('triplet', '?')}"


def setting_groups() -> dict[str, tuple[str, ...]]:
    """The settings by the part that holds them, titled by the part's docstring: the
    sections of ``robotime train --help``."""
    groups: dict[str, list[str]] = {}
    config = RunConfig()
    for name, path in SETTINGS.items():
        part = _get_at(config, path[:-1])
        title = (type(part).__doc__ or type(part).__name__).split("\n")[0].rstrip(".")
        groups.setdefault(title, []).append(name)
    return {title: tuple(names) for title, names in groups.items()}


def setting_kind(name: str) -> type:
    """The type of a setting's values: the ``kind`` its field names, else that of its default
    (float where the default is None)."""
    f = SETTING_FIELDS[name]
    return f.metadata.get("kind") or (float if f.default is None else type(f.default))


def setting_doc(name: str) -> str:
    return SETTING_FIELDS[name].metadata["doc"]


def _checked_value(name: str, value: Any) -> Any:
    """``value`` as setting ``name`` holds it, or the error saying what it must be (for
    example budget="4" from a hand-written dict, instead of a '<' error later)."""
    kind = setting_kind(name)
    if value is None and SETTING_FIELDS[name].default is None:
        return None
    if kind is tuple:
        if isinstance(value, (list, tuple)) and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            return tuple(value)
    elif kind is bool:
        if isinstance(value, bool):
            return value
    elif kind in (int, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool) and (
                kind is float or float(value).is_integer()):
            return kind(value)
    elif isinstance(value, str):
        return value
    raise ConfigError(f"RunConfig.{name}={value!r}: must be {_KIND_WORDS[kind]}, not {type(value).__name__}")


def _replace_all(part: Any, changes: dict[tuple[str, ...], Any]) -> Any:
    """``part`` with the values of ``changes`` (attribute paths below it), each part along
    the way replaced once, so that its checks see all of its new values together."""
    own = {path[0]: value for path, value in changes.items() if len(path) == 1}
    nested: dict[str, dict[tuple[str, ...], Any]] = {}
    for path, value in changes.items():
        if len(path) > 1:
            nested.setdefault(path[0], {})[path[1:]] = value
    own.update({name: _replace_all(getattr(part, name), inner) for name, inner in nested.items()})
    return dataclasses.replace(part, **own)


def _get_at(obj: Any, path: tuple[str, ...]) -> Any:
    for name in path:
        obj = getattr(obj, name)
    return obj


def _unknown(names: list[str]) -> ConfigError:
    hints = [f"{n} (did you mean {', '.join(difflib.get_close_matches(n, SETTINGS, 2))}?)"
             if difflib.get_close_matches(n, SETTINGS, 1) else n for n in names]
    return ConfigError(f"unknown RunConfig settings {', '.join(hints)}; `robotime train --help` lists them all")


@dataclass(frozen=True, init=False)
class RunConfig:
    """One run, composed of its parts (module docstring). Make it from flat settings,
    ``RunConfig(method="bc", budget=100)``, or from parts, ``RunConfig(run=RunSpec(...))``,
    or both (the settings then change the given parts); read a setting flat
    (``config.budget``) or through its part (``config.run.budget``)."""

    run: RunSpec
    training: TrainingConfig
    learner: LearnerConfig
    acting: ActingConfig
    evaluation: EvaluationConfig

    def __init__(self, **settings: Any) -> None:
        parts = {name: settings.pop(name, None) or cls() for name, cls in PARTS.items()}
        unknown = sorted(set(settings) - set(SETTINGS))
        if unknown:
            raise _unknown(unknown)
        checked = {name: _checked_value(name, value) for name, value in settings.items()}
        for part in PARTS:
            changes = {SETTINGS[name][1:]: v for name, v in checked.items() if SETTINGS[name][0] == part}
            try:
                if changes:
                    parts[part] = _replace_all(parts[part], changes)
            except ConfigError as err:
                raise ConfigError(f"RunConfig.{err}") from None
        for name, part in parts.items():
            object.__setattr__(self, name, part)
        self._check()

    def __getattr__(self, name: str) -> Any:
        path = SETTINGS.get(name)
        if path is None:
            raise AttributeError(f"RunConfig has no setting {name!r}")
        return _get_at(self, path)

    def _check(self) -> None:
        """The checks across parts; each part checked its own settings when it was made."""
        c, method = self, self.method_row()

        def bad_split(why: str) -> ConfigError:
            return ConfigError(f"RunConfig.offline_fraction={c.offline_fraction!r}: {why}")

        if c.teacher == NO_TEACHER:
            reads = [what for needed, what in (
                (method.uses_teacher, "the teacher's distribution"),
                (method.prior == "behaviour", "the distribution of the policy that acted the teacher data"),
                (c.teacher_proposals, "the teacher's proposals"), (c.actor_init == "teacher", "the teacher's weights"))
                if needed]
            if reads:
                raise ConfigError(f"RunConfig.method={c.method!r}: {c.method} learns from {' and '.join(reads)}, and "
                                  f"teacher 'none' (demonstrations alone) has none to query: give teacher "
                                  f"'bc:{c.demonstrations}' to train one from the demonstrations, or a policy")
        if c.demonstrations and c.n_offline == 0 and bc_dataset(c.teacher) is None:
            raise ConfigError(f"RunConfig.demonstrations={c.demonstrations!r}: they are teacher data, and {c.method} at "
                              f"a budget of {c.budget} and offline fraction {c.offline_fraction} takes none of them")
        if method.data == "D" and c.n_online:
            raise bad_split(f"{c.method} learns from teacher episodes only: use an offline fraction of 1")
        if method.data == "B" and c.n_offline:
            raise bad_split(f"{c.method} learns from student episodes only: use an offline fraction of 0")
        if method.data in ("D", "scheduled") and c.n_offline == 0:
            raise bad_split(f"{c.method} needs teacher episodes: use a fraction above 0")
        if method.data == "D+B" and c.n_offline == 0:
            raise bad_split(f"{c.method} learns from teacher and student episodes, but a budget of {c.budget} at "
                            f"fraction {c.offline_fraction} leaves 0 teacher episodes: raise the budget or the "
                            "fraction")
        if method.data != "D" and c.n_online == 0:
            raise bad_split(f"{c.method} needs student episodes, but a budget of {c.budget} at fraction "
                            f"{c.offline_fraction} leaves 0: lower the fraction or raise the budget")
        if c.warmup_updates and method.trains_offline_updates:
            raise ConfigError(f"RunConfig.warmup_updates={c.warmup_updates}: {c.method} has its own offline phase "
                              "(offline_updates): leave warmup_updates at 0")
        if c.warmup_updates and c.n_offline == 0:
            raise ConfigError(f"RunConfig.warmup_updates={c.warmup_updates}: a warm-up trains on teacher episodes: "
                              "use an offline fraction above 0")
        resources = c.acting.actor_resource_names
        if resources and len(resources) != c.actors:
            raise ConfigError(f"RunConfig.actor_resources={c.actor_resources!r} names {len(resources)} resources for "
                              f"{c.actors} actors: name one for each actor")
        for path, (users, uses) in _METHOD_PARTS.items():
            given, default = _get_at(self, path), _get_at(LearnerConfig(), path[1:])
            if not uses(method) and given != default:
                changed = [f.name for f in dataclasses.fields(given) if getattr(given, f.name) != getattr(default, f.name)]
                raise ConfigError(f"RunConfig: {', '.join(changed)} apply to {users} only, and {c.method} has no "
                                  f"use for them: leave them unset")

    def ignored_settings(self) -> dict[str, str]:
        """The settings given a value other than their default that this run's method ignores,
        each with the one line that says so (a run warns with it, ``IgnoredSetting``)."""
        method, out = self.method_row(), {}
        for name, (users, uses) in _METHOD_SETTINGS.items():
            value = getattr(self, name)
            if value != SETTING_FIELDS[name].default and not uses(self, method):
                which = [n for n, m in METHODS.items() if uses(self, m)]
                out[name] = (f"RunConfig.{name}={value!r} is ignored: it applies to "
                             f"{users.format(which=', '.join(which))}, not {self.method}")
        return out

    def method_row(self) -> Method:
        """The method-table row with this run's beta, gripper_beta, eta and batch fraction."""
        t = self.training
        overrides: dict[str, Any] = {"temperature": t.eta, "offline_batch_fraction": t.offline_batch_fraction}
        if t.beta is not None:
            overrides["beta"] = t.beta
        if t.gripper_beta is not None:
            overrides["gripper_beta"] = t.gripper_beta
        try:
            return get_method(self.run.method, **overrides)
        except ValueError as err:
            raise ConfigError(f"RunConfig: {err}") from err

    @property
    def n_offline(self) -> int:
        return self.run.n_offline

    @property
    def n_online(self) -> int:
        return self.run.n_online

    def settings(self) -> dict[str, Any]:
        """Every setting by its flat name."""
        return {name: _get_at(self, path) for name, path in SETTINGS.items()}

    def _used(self, path: tuple[str, ...]) -> bool:
        rule = _METHOD_PARTS.get(path)
        return rule is None or rule[1](self.method_row())

    def to_dict(self) -> dict[str, Any]:
        """The ``format`` and one object per part, without the parts this method has no use for
        (nor the task and triplet of a run on an env of its own, ``RunSpec.omitted``)."""
        omitted = self.run.omitted()

        def part_dict(part: Any, path: tuple[str, ...]) -> dict[str, Any]:
            out = {}
            for f in dataclasses.fields(part):
                if f.name in omitted:
                    continue
                value = getattr(part, f.name)
                if dataclasses.is_dataclass(value) and not f.metadata.get("derived"):
                    if self._used((*path, f.name)):
                        out[f.name] = part_dict(value, (*path, f.name))
                elif "doc" in f.metadata and not f.metadata.get("derived"):
                    out[f.name] = list(value) if isinstance(value, tuple) else value
            return out

        return {"format": CONFIG_FORMAT, **{name: part_dict(getattr(self, name), (name,)) for name in PARTS}}

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "the config") -> "RunConfig":
        """The config of ``to_dict``'s output, or of a flat file of format 2. One that lacks
        settings it should hold (written before they existed) is refused rather than
        completed with today's defaults, which may mean another run; ``robotime
        upgrade-config`` writes them as that run had them."""
        data = dict(data)
        version = data.pop("format", 1)
        if not isinstance(version, int) or version > CONFIG_FORMAT:
            raise ConfigError(f"{source} has config format {version!r}; this robotime reads formats up to "
                              f"{CONFIG_FORMAT}: upgrade robotime to read it")
        flat = data if version < 3 else _flatten(data, source)
        unknown = sorted(set(flat) - set(SETTINGS))
        if unknown:
            raise ConfigError(f"unknown RunConfig settings {unknown} in {source}; known settings: {sorted(SETTINGS)}")
        expected = set(FORMAT_2_SETTINGS) if version < 3 else set(SETTINGS) - set(_omitted_settings(data))
        flat = {**{k: BEFORE_FIELD[k] for k in BOOKKEEPING if k in expected - set(flat)}, **flat}
        missing = sorted(expected - set(flat))
        if missing:
            raise ConfigError(f"{source} was written by an older robotime and lacks the settings {missing}; today's "
                              "defaults could change what the run was, so it is not read. 'robotime upgrade-config "
                              "PATH' writes them with the values runs had before they existed")
        if version < 3:  # the settings of format 3 as they were; the parts its method has no use for dropped
            flat = {**{k: v for k, v in BEFORE_FIELD.items() if k not in FORMAT_2_SETTINGS}, **flat}
            method = get_method(flat["method"]) if flat.get("method") in METHODS else None
            unused = {name for name in flat for path, (_, uses) in _METHOD_PARTS.items()
                      if method and SETTINGS[name][:len(path)] == path and not uses(method)}
            flat = {k: v for k, v in flat.items() if k not in unused}
        return cls(**flat)

    @classmethod
    def load(cls, path: str | Path) -> "RunConfig":
        return cls.from_dict(_read_config_file(path), source=str(path))


def _flatten(data: dict[str, Any], source: str) -> dict[str, Any]:
    """A format-3 file's settings by their flat names."""
    flat: dict[str, Any] = {}

    def walk(obj: dict[str, Any], where: str) -> None:
        for key, value in obj.items():
            if isinstance(value, dict):
                walk(value, f"{where}.{key}")
            else:
                flat[key] = value

    for part, value in data.items():
        if part not in PARTS or not isinstance(value, dict):
            raise ConfigError(f"{source}: {part!r} is not a part of a RunConfig; its parts are {sorted(PARTS)}")
        walk(value, part)
    return flat


def _omitted_settings(data: dict[str, Any]) -> Iterator[str]:
    """The settings of the method-dependent parts that a format-3 file leaves out, and the task
    and triplet of a run on an env of its own (``RunSpec.omitted``)."""
    run = data.get("run")
    if isinstance(run, dict) and run.get("env"):
        yield from RunSpec(env=run["env"]).omitted()
    for path in _METHOD_PARTS:
        obj: Any = data
        for name in path:
            obj = obj.get(name) if isinstance(obj, dict) else None
        if obj is None:
            yield from (name for name, p in SETTINGS.items() if p[:len(path)] == path)


def _read_config_file(path: str | Path) -> dict[str, Any]:
    try:
        data = json.loads(Path(path).read_text())
    except json.JSONDecodeError as err:
        raise ConfigError(f"{path} is not valid JSON ({err}); delete it or fix it by hand") from err
    if not isinstance(data, dict):
        raise ConfigError(f"{path} holds {type(data).__name__}, not a RunConfig's settings; delete it or fix it by "
                          "hand")
    return data


def upgrade_config_file(path: str | Path) -> dict[str, Any]:
    """Rewrite an older ``config.json`` in today's format, each setting it lacks set to
    ``BEFORE_FIELD``'s value, what runs did before the setting existed; returns the settings added."""
    data = _read_config_file(path)
    if data.get("format", 1) >= 3:
        flat = _flatten({k: v for k, v in data.items() if k != "format"}, str(path))
        missing = set(SETTINGS) - set(flat) - set(_omitted_settings(data))
        added = {k: v for k, v in BEFORE_FIELD.items() if k in missing}
        config = RunConfig.from_dict({"format": data["format"], **_nest({**flat, **added})}, source=str(path))
    else:
        added = {k: v for k, v in BEFORE_FIELD.items() if k not in data and k in FORMAT_2_SETTINGS}
        config = RunConfig.from_dict({**data, **added}, source=str(path))
        added.update({k: v for k, v in BEFORE_FIELD.items() if k not in FORMAT_2_SETTINGS})
    tmp = Path(str(path) + ".tmp")
    tmp.write_text(json.dumps(config.to_dict(), indent=2))
    tmp.replace(path)
    return added


def _nest(flat: dict[str, Any]) -> dict[str, Any]:
    """Flat settings as the nested objects of format 3."""
    out: dict[str, Any] = {}
    for name, value in flat.items():
        node = out
        for key in SETTINGS[name][:-1]:
            node = node.setdefault(key, {})
        node[name] = value
    return out
