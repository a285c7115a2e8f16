"""RunConfig: everything one budgeted training run needs, validated at construction."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


STUDENT_PREVIOUS_ACTION = ("none", "gripper", "all")
OPTIONAL_NUMBERS = ("beta", "gripper_beta", "critic_v_min", "critic_v_max")  # None: the method's, the derived support
_KIND_WORDS = {int: "an integer", float: "a number", str: "a string", tuple: "a sequence of layer sizes"}


CONFIG_FORMAT = 2  # format 1: the config.json files written before they carried a "format"

# What a run did before each field existed, as that field's value, for the config.json files
# written without it (robotime upgrade-config); every field added from now on needs an entry.
# It is the field's default except where the default is not what ran before: MPO's std bound
# and its initial multiplier were fixed at 1e-6 and 1000 before they became settings (444a051).
BEFORE_FIELD: dict[str, Any] = {
    "mpo_epsilon": 0.1, "mpo_epsilon_std": 1e-6, "mpo_init_alpha_std": 1000.0,
    "mpo_epsilon_mean": 0.0025, "mpo_epsilon_gripper": 0.0025,
    "critic_head": (128,),  # (256,) before 4edaba7 (2026-12-14 19:37); no stored run is that old
    "critic_v_min": 0.0, "critic_v_max": 100.0,
    "critic_atoms": 48,  # 51 before 2bbab6e (2026-12-14 19:31); no stored run is that old
    "warmup_updates": 0, "student_previous_action": "none", "td_next_action": "sampled",
    "actors": 0, "publish_every": 100, "max_update_lag": 1000, "gripper_beta": None,
}


# RunConfig's fields by what they set, in their order there: the sections of its docstring
# and of `robotime train --help`.
FIELD_GROUPS: dict[str, tuple[str, ...]] = {
    "the run": ("task", "triplet", "teacher", "method", "budget", "offline_fraction", "seed", "obs_mode",
                "image_size"),
    "the learner": ("batch_size", "updates_per_step", "offline_updates", "warmup_updates", "offline_batch_fraction",
                    "beta", "gripper_beta", "eta", "num_samples", "actor_lr", "student_previous_action", "hidden"),
    "the critic": ("discount", "n_step", "critic_lr", "td_next_action", "critic_head", "critic_v_min", "critic_v_max",
                   "critic_atoms"),
    "MPO and R-MPO": ("mpo_epsilon", "mpo_epsilon_mean", "mpo_epsilon_gripper", "mpo_epsilon_std",
                      "mpo_init_alpha_std"),
    "acting while learning": ("actors", "publish_every", "max_update_lag"),
    "evaluation and bookkeeping": ("eval_every", "offline_eval_every", "eval_episodes_during", "eval_episodes",
                                   "checkpoint_every", "dataset_cache"),
}


class ConfigError(ValueError):
    """A run configuration that cannot work; the message names the field and the fix."""


class TrainingDiverged(RuntimeError):
    """A loss or a parameter became NaN or infinite: the run stops before it checkpoints it."""


@dataclass(frozen=True)
class RunConfig:
    """One run of one method on one task/triplet/teacher under a budget of episodes. The
    fields come in the groups of ``FIELD_GROUPS`` (the sections of ``robotime train --help``).

    The run
    teacher           a teacher name (mastery, generalization; on ministack also the learned
                      generalist) or the path of a policy file or trained run directory
    budget            N: episodes of robot time, offline (teacher) and online (student)
    offline_fraction  p: n_offline = round(p·N) teacher episodes, the rest online

    The learner
    updates_per_step  gradient steps per environment step of the student (paper: 0.2)
    offline_updates   gradient steps of offline-only methods (BC, CRR) and of AWAC's
                      offline phase (the paper: 1M for offline methods, 500k for AWAC)
    warmup_updates    gradient steps on the teacher episodes D alone before the first
                      student episode, for the online methods that learn from D and B
                      (0, the paper's setting: the student acts from its first update on)
    offline_batch_fraction  share of each batch drawn from D when D and B are mixed
    beta              prior mixture weight of the teacher (None: the method's default)
    gripper_beta      None (the paper's): the gripper comes with its sample's arm from one
                      mixture of whole actions; a number: the teacher's weight in a mixture
                      of the gripper alone, drawn apart from the arm's. Made to let R-CRR's
                      argmax gripper leave the teacher's near-zero release probability
                      where its critic prefers releasing; at 0.25 it costs every
                      evaluation on ministack at 300 (docs/findings.md, "The gripper's
                      prior")
    eta               temperature of the exponential weights (KL-constrained methods,
                      MPO and R-MPO, learn theirs from the KL bound instead)
    student_previous_action  what of its previous action the student observes: "none"
                      (against the copycat problem: a student imitating a smooth teacher
                      learns to repeat its last action), "gripper" (only its last component,
                      the gripper command, which the teacher's close decision reads), "all"
                      (the whole vector)
    hidden            layer sizes of each network's observation MLP

    The critic
    n_step            the TD target bootstraps after this many steps of the stored episode,
                      with no off-policy correction: 5 (the paper's) for a reward only at
                      success; 1 for a reward at every step (on Reacher-v5, MPO ends at -9.9
                      with 5 and -6.5 with 1; docs/results.md, "Checked against a peer")
    td_next_action    the next action of the critic's TD target: "sampled" from the policy (the
                      paper's; the critic values the sampled policy) or its "mode" (the
                      critic values the deterministic policy that is evaluated; CRR's
                      advantage baseline is then Q at the mode)
    critic_head       layer sizes of the critic's action-dependent head, after the
                      observation MLP (the action enters at its first layer)
    critic_v_min, critic_v_max, critic_atoms  the critic's categorical support: atoms
                      evenly spaced over [v_min, v_max]. Returns outside it are clipped to its
                      ends; the share of TD-target mass clipped is logged (``td_clipped``), with
                      a warning above 1 %. An end left None is derived from the environment's
                      ``reward_range`` and the discount (``agents.critic.return_support``):
                      [0, 100] for robotime's tasks, whose rewards lie in [0, 1], at 0.99.

    MPO and R-MPO
    mpo_epsilon       KL bound of the E-step (DeepMind's default 0.1)
    mpo_epsilon_mean  per-dimension KL bound of the arm mean's trust region to the target
                      policy (DeepMind's default 0.0025)
    mpo_epsilon_gripper  KL bound of the gripper's trust region (0.0025)
    mpo_epsilon_std   per-dimension KL bound of the std's trust region to the target policy
                      (DeepMind's default 1e-6; see below)
    mpo_init_alpha_std  initial Lagrange multiplier of that bound (DeepMind's default 1000).
                      The multiplier learns by Adam at the dual learning rate 1e-2, so it
                      falls by about 0.01 per update: from 1000 it is still above 850 after
                      15,000 updates and pins the std at its initial 0.5 whatever the bound.
                      DeepMind's values are made for runs of 10^6 updates. With 10 and 1e-3
                      the std follows the E-step: in R-MPO on ministack it fell from 0.5 to
                      0.29 in 15,000 updates (0.35 with 1e-4).

    Acting while learning
    actors            student episodes come from this many Ray actors (simulators) while the
                      learner trains (robotime/run/parallel.py); 0: the serial loop, an
                      episode and then the gradient steps it is owed
    publish_every     with actors, the learner publishes its policy every this many
                      gradient steps; an actor starts each episode with the newest
    max_update_lag    with actors, no new episode starts while the learner owes more than
                      this many gradient steps (it never runs ahead of the episodes it has)

    Evaluation and bookkeeping
    eval_every        evaluate every this many episodes used (and every
                      ``offline_eval_every`` gradient steps for offline-only methods)
    """

    # the run
    task: str = "ministack"
    triplet: str = "1"
    teacher: str = "generalization"
    method: str = "r-crr"
    budget: int = 300
    offline_fraction: float = 0.5
    seed: int = 0
    obs_mode: str = "state"
    image_size: int = 64
    # the learner
    batch_size: int = 64
    updates_per_step: float = 1.0
    offline_updates: int = 20_000
    warmup_updates: int = 0
    offline_batch_fraction: float = 0.5
    beta: float | None = None
    gripper_beta: float | None = None
    eta: float = 1.0
    num_samples: int = 20
    actor_lr: float = 3e-4
    student_previous_action: str = "none"
    hidden: tuple[int, ...] = (256, 256)
    # the critic
    discount: float = 0.99
    n_step: int = 5
    critic_lr: float = 3e-4
    td_next_action: str = "sampled"
    critic_head: tuple[int, ...] = (128,)
    critic_v_min: float | None = None
    critic_v_max: float | None = None
    critic_atoms: int = 48
    # MPO and R-MPO
    mpo_epsilon: float = 0.1
    mpo_epsilon_mean: float = 0.0025
    mpo_epsilon_gripper: float = 0.0025
    mpo_epsilon_std: float = 1e-3
    mpo_init_alpha_std: float = 10.0
    # acting while learning
    actors: int = 0
    publish_every: int = 100
    max_update_lag: int = 1000
    # evaluation and bookkeeping
    eval_every: int = 50
    offline_eval_every: int = 5_000
    eval_episodes_during: int = 20
    eval_episodes: int = 100
    checkpoint_every: int = 10
    dataset_cache: str = field(default="runs/.datasets")

    def __post_init__(self) -> None:
        from robotime.agents.critic import NEXT_ACTIONS
        from robotime.agents.methods import METHODS
        from robotime.tasks.registry import TASKS, triplet_names
        from robotime.teachers.registry import check_teacher_name

        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"RunConfig.{name}={getattr(self, name)!r}: {why}")

        object.__setattr__(self, "triplet", str(self.triplet))
        for f in dataclasses.fields(self):  # e.g. budget="4" from a hand-written dict: say so, not '<' errors
            value = getattr(self, f.name)
            kind = float if f.name in OPTIONAL_NUMBERS else type(f.default)
            if value is None and f.name in OPTIONAL_NUMBERS:
                continue
            if kind in (int, float):
                fits = isinstance(value, (int, float)) and not isinstance(value, bool) and (
                    kind is float or float(value).is_integer())
            else:
                fits = isinstance(value, str) == (kind is str)
            if not fits:
                raise bad(f.name, f"must be {_KIND_WORDS[kind]}, not {type(value).__name__}")
        for name in ("hidden", "critic_head"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
            if not getattr(self, name) or min(getattr(self, name)) < 1:
                raise bad(name, "layer sizes: at least one, each a positive integer")
        if self.task not in TASKS:
            raise bad("task", f"unknown task; choose one of {TASKS}")
        if self.triplet not in triplet_names(self.task):
            raise bad("triplet", f"choose one of {triplet_names(self.task)}")
        try:
            check_teacher_name(self.task, self.teacher)
        except ValueError as err:
            raise bad("teacher", str(err)) from None
        if self.method not in METHODS:
            raise bad("method", f"unknown method; choose one of {sorted(METHODS)}")
        if self.obs_mode not in ("state", "vision"):
            raise bad("obs_mode", "the student observes 'state' or 'vision' (cameras + proprioception)")
        if self.student_previous_action not in STUDENT_PREVIOUS_ACTION:
            raise bad("student_previous_action", f"choose one of {STUDENT_PREVIOUS_ACTION}")
        if self.td_next_action not in NEXT_ACTIONS:
            raise bad("td_next_action", f"choose one of {NEXT_ACTIONS}")
        if self.budget < 1:
            raise bad("budget", "the budget is a number of episodes, at least 1")
        if not 0.0 <= self.offline_fraction <= 1.0:
            raise bad("offline_fraction", "must lie in [0, 1]")
        for name in ("batch_size", "num_samples", "n_step", "eval_every", "eval_episodes", "checkpoint_every",
                     "offline_eval_every", "publish_every"):
            if getattr(self, name) < 1:
                raise bad(name, "must be a positive integer")
        for name in ("actors", "max_update_lag"):
            if getattr(self, name) < 0:
                raise bad(name, "must be 0 or a positive integer")
        if self.updates_per_step <= 0:
            raise bad("updates_per_step", "must be positive (the paper uses 0.2: 1 gradient step per 5 actor steps)")
        if not 0.0 < self.discount < 1.0:
            raise bad("discount", "must lie in (0, 1)")
        if self.eta <= 0:
            raise bad("eta", "the temperature must be positive")
        if None not in (self.critic_v_min, self.critic_v_max) and not self.critic_v_max > self.critic_v_min:
            raise bad("critic_v_max", f"the critic's support must be an interval: above critic_v_min={self.critic_v_min}")
        if self.critic_atoms < 2:
            raise bad("critic_atoms", "the critic's support needs at least 2 atoms")
        for name in ("mpo_epsilon", "mpo_epsilon_mean", "mpo_epsilon_gripper", "mpo_epsilon_std",
                     "mpo_init_alpha_std"):
            if getattr(self, name) <= 0:
                raise bad(name, "KL bounds and initial multipliers must be positive")
        for name in ("beta", "gripper_beta"):
            if getattr(self, name) is not None and not 0.0 <= getattr(self, name) <= 1.0:
                raise bad(name, "the teacher's mixture weight must lie in [0, 1]")
        if not 0.0 < self.offline_batch_fraction < 1.0:
            raise bad("offline_batch_fraction", "must lie in (0, 1) (the paper: 0.5)")
        try:
            method = self.method_row()
        except ValueError as err:
            raise ConfigError(f"RunConfig: {err}") from err
        if method.data == "D" and self.n_online:
            raise bad("offline_fraction", f"{self.method} learns from teacher episodes only: use an offline fraction of 1")
        if method.data == "B" and self.n_offline:
            raise bad("offline_fraction", f"{self.method} learns from student episodes only: use an offline fraction of 0")
        if method.data in ("D", "scheduled") and self.n_offline == 0:
            raise bad("offline_fraction", f"{self.method} needs teacher episodes: use a fraction above 0")
        if method.data == "D+B" and self.n_offline == 0:
            raise bad("offline_fraction", f"{self.method} learns from teacher and student episodes, but a budget of "
                                          f"{self.budget} at fraction {self.offline_fraction} leaves 0 teacher "
                                          "episodes: raise the budget or the fraction")
        if method.data != "D" and self.n_online == 0:
            raise bad("offline_fraction", f"{self.method} needs student episodes, but a budget of {self.budget} at "
                                          f"fraction {self.offline_fraction} leaves 0: lower the fraction or raise "
                                          "the budget")
        if self.warmup_updates < 0:
            raise bad("warmup_updates", "must be 0 (no warm-up) or a positive number of gradient steps")
        if self.warmup_updates and method.trains_offline_updates:
            raise bad("warmup_updates", f"{self.method} has its own offline phase (offline_updates): "
                                        "leave warmup_updates at 0")
        if self.warmup_updates and self.n_offline == 0:
            raise bad("warmup_updates", "a warm-up trains on teacher episodes: use an offline fraction above 0")

    def method_row(self):
        """The method-table row with this run's beta, gripper_beta, eta and batch fraction."""
        from robotime.agents.methods import get_method

        overrides = {"temperature": self.eta, "offline_batch_fraction": self.offline_batch_fraction}
        if self.beta is not None:
            overrides["beta"] = self.beta
        if self.gripper_beta is not None:
            overrides["gripper_beta"] = self.gripper_beta
        return get_method(self.method, **overrides)

    @property
    def n_offline(self) -> int:
        return int(round(self.offline_fraction * self.budget))

    @property
    def n_online(self) -> int:
        return self.budget - self.n_offline

    def to_dict(self) -> dict[str, Any]:
        """Every field, and the ``format`` of the file it goes into."""
        return {"format": CONFIG_FORMAT, **dataclasses.asdict(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "the config") -> "RunConfig":
        """The config of ``to_dict``'s output. One that lacks fields (written before they
        existed) is refused rather than completed with today's defaults, which may mean
        another run; ``robotime upgrade-config`` writes them as that run had them."""
        data = dict(data)
        version = data.pop("format", 1)
        if not isinstance(version, int) or version > CONFIG_FORMAT:
            raise ConfigError(f"{source} has config format {version!r}; this robotime reads formats up to "
                              f"{CONFIG_FORMAT}: upgrade robotime to read it")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown RunConfig fields {unknown} in {source}; known fields: {sorted(known)}")
        missing = sorted(known - set(data))
        if missing:
            raise ConfigError(f"{source} was written by an older robotime and lacks the fields {missing}; today's "
                              "defaults could change what the run was, so it is not read. 'robotime upgrade-config "
                              "PATH' writes them with the values runs had before they existed")
        return cls(**data)

    @classmethod
    def load(cls, path: str | Path) -> "RunConfig":
        return cls.from_dict(_read_config_file(path), source=str(path))


def _read_config_file(path: str | Path) -> dict[str, Any]:
    try:
        data = json.loads(Path(path).read_text())
    except json.JSONDecodeError as err:
        raise ConfigError(f"{path} is not valid JSON ({err}); delete it or fix it by hand") from err
    if not isinstance(data, dict):
        raise ConfigError(f"{path} holds {type(data).__name__}, not a RunConfig's fields; delete it or fix it by hand")
    return data


def upgrade_config_file(path: str | Path) -> dict[str, Any]:
    """Rewrite an older ``config.json`` in today's format, each field it lacks set to
    ``BEFORE_FIELD``'s value, what runs did before the field existed; returns the fields added."""
    data = _read_config_file(path)
    added = {k: v for k, v in BEFORE_FIELD.items() if k not in data}
    config = RunConfig.from_dict({**data, **added}, source=str(path))
    tmp = Path(str(path) + ".tmp")
    tmp.write_text(json.dumps(config.to_dict(), indent=2))
    tmp.replace(path)
    return added
