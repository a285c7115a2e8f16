"""The method table (paper table "method_distributions") as data.

Every method is one instance of Eq. (eqw): a weighted log-likelihood of actions drawn
from a prior, on states from a data source. A row fixes

- ``data``: ``"D"`` (teacher dataset only; offline), ``"B"`` (student replay only),
  ``"D+B"`` (batches mixing both, ``offline_batch_fraction`` from D; paper: half),
  ``"scheduled"`` (AWAC: D, then a growing share of B, see ``AwacSchedule``);
- ``prior``, the distribution the weighted actions come from:
  ``"behaviour_actions"``: the stored action itself, a single sample of pi_b per state
  (BC, CRR, CRR-mixed, AWAC: "they only consider the actions in the data");
  ``"behaviour"``: N samples of the stored behaviour distribution, which for a
  dataset step is the teacher (it generated D) and for a replay step the student as it
  was when it acted;
  ``"teacher"``: N samples of the stored teacher distribution (relabelled at
  insertion, DAgger); ``"current"``: N samples of the current policy pi_theta;
  ``"target"``: N samples of the target policy pi_k, a slowly updated copy of the
  actor (MPO's prior);
- ``beta``: the teacher share of the prior mixture ``(1 - beta) prior + beta teacher``
  (Eqs. (prior_rcrr), (prior_rmpo)); each of the N samples comes from the teacher
  with probability beta;
- ``gripper_beta``: None (the paper's: one mixture of whole actions), or the teacher share
  of the gripper's own mixture: the prior is then the product of an arm mixture (weight
  beta) and a gripper mixture (weight gripper_beta), the gripper of each sample drawn from
  the teacher with probability gripper_beta, independently of its arm (less teacher in
  the gripper's prior than in the arm's costs R-CRR on ministack; research/findings.md, "The
  gripper's prior");
- ``weight``: the rule of ``robotime.agents.objective`` ("one", "advantage",
  "softmax") with its fixed temperature ``eta`` and, for "advantage", ``max_weight``;
- ``kl_constrained``: MPO's update instead (robotime.agents.mpo): "softmax" weights
  whose temperature is learned from a KL bound, and a weighted maximum likelihood with
  decoupled KL trust regions to the target policy;
- ``reward``: the reward the critic learns, ``"sparse"`` (the task's) or ``"shaped"``
  (the staged shaped reward; the paper's MPO baseline). Success is always sparse.

DAgger's teacher supervision uses N samples of the stored teacher distribution with
uniform weights, the eqw form (a Monte Carlo estimate of E_teacher[log pi]).

MPO and R-MPO are rows like the others: data "B" / "D+B", prior "target" with beta
0 / 0.1 (Eq. (prior_rmpo)), "softmax" weights, ``kl_constrained``. R-CRR-target is
R-CRR's KL-regularised objective (fixed eta) with R-MPO's prior.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from robotime.agents.networks import actions_from_noise, sample_actions, signed_uniform
from robotime.agents.objective import WEIGHT_RULES, WeightRule
from robotime.distributions import PARAM_KEYS, ActionLayout

Array = jax.Array
DataSource = Literal["D", "B", "D+B", "scheduled"]
PriorKind = Literal["behaviour_actions", "behaviour", "teacher", "current", "target"]
RewardKind = Literal["sparse", "shaped"]
DATA_SOURCES: tuple[str, ...] = ("D", "B", "D+B", "scheduled")
PRIORS: tuple[str, ...] = ("behaviour_actions", "behaviour", "teacher", "current", "target")
REWARD_KEYS = {"sparse": "rewards", "shaped": "shaped_rewards"}  # replay columns


def _ramp(x: Any, x0: float, x1: float, y0: float, y1: float, xp: Any) -> Any:
    t = xp.clip((x - x0) / (x1 - x0), 0.0, 1.0)
    return y0 + t * (y1 - y0)


@dataclass(frozen=True)
class AwacSchedule:
    """AWAC's offline-to-online schedule (paper appendix "AWAC Settings") in progress units.

    The paper, in gradient steps: only D for the first 500k steps; the replay starts
    filling at 500k; the offline share of a batch falls linearly from 100% to 20%
    over the next 600k steps; the temperature falls linearly from 1 to 0.1 between
    400k and 500k. Progress 1.0 is the end of that 1.1M-step schedule, so the
    defaults are those step counts divided by 1.1M; the run loop scales the schedule
    by its choice of ``LearnerConfig.schedule_steps``. Progress beyond 1 keeps the
    final values.
    """

    online_start: float = 5.0 / 11.0
    mix_end: float = 1.0
    final_offline_fraction: float = 0.2
    temperature_start: float = 1.0
    temperature_end: float = 0.1
    temperature_ramp: tuple[float, float] = (4.0 / 11.0, 5.0 / 11.0)

    def __post_init__(self) -> None:
        t0, t1 = self.temperature_ramp
        if not 0.0 <= self.online_start < self.mix_end or not 0.0 <= t0 < t1:
            raise ValueError("AWAC schedule breakpoints must increase: online_start < mix_end, ramp start < end")
        if not 0.0 <= self.final_offline_fraction <= 1.0:
            raise ValueError(f"final_offline_fraction must be in [0, 1]; got {self.final_offline_fraction}")
        if min(self.temperature_start, self.temperature_end) <= 0.0:
            raise ValueError("AWAC temperatures must be positive")

    def offline_fraction(self, progress: Any, xp: Any = np) -> Any:
        """Share of each batch drawn from D at ``progress`` (1 before ``online_start``)."""
        return _ramp(progress, self.online_start, self.mix_end, 1.0, self.final_offline_fraction, xp)

    def temperature(self, progress: Any, xp: Any = np) -> Any:
        """eta at ``progress``."""
        t0, t1 = self.temperature_ramp
        return _ramp(progress, t0, t1, self.temperature_start, self.temperature_end, xp)


@dataclass(frozen=True)
class Method:
    name: str
    data: DataSource
    prior: PriorKind
    weight: WeightRule
    beta: float = 0.0
    gripper_beta: float | None = None
    temperature: float = 1.0
    max_weight: float = 20.0
    offline_batch_fraction: float = 0.5
    schedule: AwacSchedule | None = None
    kl_constrained: bool = False
    reward: RewardKind = "sparse"

    def __post_init__(self) -> None:
        for field, value, allowed in (
            ("data", self.data, DATA_SOURCES),
            ("prior", self.prior, PRIORS),
            ("weight", self.weight, WEIGHT_RULES),
        ):
            if value not in allowed:
                raise ValueError(f"method {self.name!r}: {field} must be one of {allowed}; got {value!r}")
        if not 0.0 <= self.beta <= 1.0:
            raise ValueError(f"method {self.name!r}: beta must be in [0, 1]; got {self.beta}")
        if self.gripper_beta is not None and not 0.0 <= self.gripper_beta <= 1.0:
            raise ValueError(f"method {self.name!r}: gripper_beta must be in [0, 1]; got {self.gripper_beta}")
        if self.mixes_teacher and self.prior not in ("behaviour", "current", "target"):
            raise ValueError(
                f"method {self.name!r}: a teacher mixture (beta or gripper_beta > 0) mixes into a 'behaviour', 'current' or "
                f"'target' prior; got prior {self.prior!r}"
            )
        if self.kl_constrained and (self.weight != "softmax" or self.prior != "target"):
            raise ValueError(f"method {self.name!r}: MPO's KL-constrained update needs 'softmax' weights on "
                             f"samples of the 'target' prior; got {self.weight!r} weights, prior {self.prior!r}")
        if self.reward not in REWARD_KEYS:
            raise ValueError(f"method {self.name!r}: reward must be one of {tuple(REWARD_KEYS)}; got {self.reward!r}")
        if self.prior in ("current", "target") and self.beta == 0.0 and self.weight == "one":
            raise ValueError(f"method {self.name!r}: uniform weights on the current policy's own samples learn nothing")
        if self.temperature <= 0.0 or self.max_weight <= 0.0:
            raise ValueError(f"method {self.name!r}: temperature and max_weight must be positive")
        if not 0.0 < self.offline_batch_fraction < 1.0:
            raise ValueError(f"method {self.name!r}: offline_batch_fraction must be in (0, 1)")
        if (self.data == "scheduled") != (self.schedule is not None):
            raise ValueError(f"method {self.name!r}: data 'scheduled' needs a schedule, and only it takes one")

    @property
    def mixes_teacher(self) -> bool:
        """Whether the prior mixes in the teacher (beta > 0, or a gripper_beta > 0)."""
        return self.beta > 0.0 or bool(self.gripper_beta)

    @property
    def needs_critic(self) -> bool:
        return self.weight != "one"

    @property
    def needs_target_actor(self) -> bool:
        return self.prior == "target"

    @property
    def reward_key(self) -> str:
        """The replay column the critic's returns are computed from."""
        return REWARD_KEYS[self.reward]

    @property
    def offline_only(self) -> bool:
        """Trained for a fixed number of gradient steps on D, no student episodes."""
        return self.data == "D"

    @property
    def trains_offline_updates(self) -> bool:
        """Whether the run starts with ``RunConfig.offline_updates`` steps on D: all of
        training for offline-only methods, AWAC's first phase for the scheduled one."""
        return self.offline_only or self.schedule is not None

    @property
    def uses_teacher(self) -> bool:
        """Whether batches must carry the stored teacher distribution ``batch["teacher"]``."""
        return self.prior == "teacher" or self.mixes_teacher

    @property
    def batch_keys(self) -> tuple[str, ...]:
        """Top-level batch entries the update reads (besides ``obs``)."""
        keys = ["actions"] if self.prior == "behaviour_actions" or self.needs_critic else []
        if self.needs_critic:
            keys += ["returns", "bootstrap_discount", "next_obs"]
        if self.prior == "behaviour":
            keys.append("behaviour")
        if self.uses_teacher:
            keys.append("teacher")
        return tuple(keys)

    def offline_fraction(self, progress: float) -> float:
        """Share of a batch to draw from D at training ``progress`` (see ``AwacSchedule``)."""
        if self.schedule is not None:
            return float(self.schedule.offline_fraction(progress))
        return {"D": 1.0, "B": 0.0, "D+B": self.offline_batch_fraction}[self.data]

    def temperature_at(self, progress: Any, xp: Any = np) -> Any:
        """eta at training ``progress``: the schedule's for AWAC, else the fixed one."""
        if self.schedule is not None:
            return self.schedule.temperature(progress, xp)
        return self.temperature


def sample_prior(
    method: Method,
    batch: Mapping[str, Any],
    current: Mapping[str, Array],
    rng: Array,
    num_samples: int,
    target: Mapping[str, Array] | None = None,
) -> Array:
    """Actions of the method's prior per state: ``(B, K, action_dims)``, K = 1 for "behaviour_actions" else N.

    ``current`` / ``target``: the current and the target policy's (gradient-stopped)
    distributions at the batch states (``target`` only for a "target" prior).
    A mixture picks the component of each sample by a Bernoulli(beta) draw and samples
    from the chosen component's parameters (one noise array serves both draws); with a
    ``gripper_beta`` the gripper's component is a second, independent Bernoulli(gripper_beta).
    """
    if method.prior == "behaviour_actions":
        return batch["actions"][:, None, :]
    base = {"behaviour": batch.get("behaviour"), "teacher": batch.get("teacher"), "current": current,
            "target": target}[method.prior]
    if base is None:
        raise ValueError(f"method {method.name!r}: its {method.prior!r} prior was not given")
    if not method.mixes_teacher:
        return sample_actions(base, rng, num_samples)
    teacher = batch["teacher"]
    layout = ActionLayout.of(base)
    dims = layout.action_dims
    own_gripper = method.gripper_beta is not None and layout.gripper
    noise = signed_uniform(rng, base["mean"].shape[:-1] + (num_samples, dims + 1 + own_gripper))
    from_teacher = 0.5 * (noise[..., dims] + 1.0) < method.beta
    gripper_from_teacher = 0.5 * (noise[..., -1] + 1.0) < method.gripper_beta if own_gripper else from_teacher
    mixed = {k: jnp.where((gripper_from_teacher if k == "gripper_logits" else from_teacher)[..., None],
                          teacher[k][:, None], base[k][:, None]) for k in PARAM_KEYS}
    return actions_from_noise(mixed, noise[..., :dims])


AWAC = AwacSchedule()

METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("bc", data="D", prior="behaviour_actions", weight="one"),
        Method("crr", data="D", prior="behaviour_actions", weight="advantage"),
        Method("crr-mixed", data="D+B", prior="behaviour_actions", weight="advantage"),
        Method("awac", data="scheduled", prior="behaviour_actions", weight="advantage", schedule=AWAC),
        Method("dagger", data="B", prior="teacher", weight="one"),
        Method("dagger-mixed", data="D+B", prior="teacher", weight="one"),
        Method("r-crr", data="D+B", prior="behaviour", weight="softmax", beta=0.75),
        Method("r-crr-target", data="D+B", prior="target", weight="softmax", beta=0.75),
        Method("mpo", data="B", prior="target", weight="softmax", kl_constrained=True, reward="shaped"),
        Method("r-mpo", data="D+B", prior="target", weight="softmax", beta=0.1, kl_constrained=True),
    )
}


def get_method(name: str | Method, **overrides: Any) -> Method:
    """A row of the table by name (or a given Method), with fields replaced by ``overrides``."""
    if isinstance(name, Method):
        method = name
    elif name in METHODS:
        method = METHODS[name]
    else:
        raise ValueError(f"unknown method {name!r}; known methods: {sorted(METHODS)}")
    return dataclasses.replace(method, **overrides) if overrides else method
