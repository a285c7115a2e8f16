"""One learner for every row of the method table: critic TD step and Eq. (eqw) actor step.

``Learner(method, obs_spec, config)`` builds the networks of one method and a single
jit-compiled ``update(state, batch, rng) -> (state, metrics)`` that, in one pass,

1. evaluates the policy at the batch states,
2. (methods with a critic) encodes the states once with the critic, takes the n-step
   categorical TD loss of the batch actions against the target critic at
   ``next_obs`` with next actions sampled from the current policy, or its mode
   (``CriticConfig.td_next_action``; critic.py), the teacher's proposal beside them with
   ``CriticConfig.teacher_proposals`` (IBRL; the batch's ``next_teacher``),
3. draws the method's prior actions (methods.py), evaluates the critic head on them
   (and, for "advantage" weights, on N current-policy samples for the baseline) with
   the state encoding reused, turns Q-values into weights (objective.py),
4. takes one Adam step on the actor and one on the critic (separate optimisers,
   gradient norms clipped per network) and updates the target critic.

Methods with a "target" prior keep a target actor pi_k, updated like the target critic.
KL-constrained methods (MPO, R-MPO) replace step 3's fixed-temperature weights and
weighted log-likelihood by MPO's loss (mpo.py) and take one more Adam step, on its
dual variables.

The Q-values for the weights come from the online critic of this step, gradient
stopped. The state is a ``LearnerState`` pytree of arrays: checkpoint it with
``state_to_bytes`` / ``state_from_bytes`` (flax msgpack; ``read_checkpoint`` reads the format,
for every reader of ``CHECKPOINT_FILE``), or pickle it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any, Mapping, NamedTuple, Sequence

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import optax

from robotime import distributions
from robotime.distributions import STACKING, ActionLayout
from robotime.agents import critic as critic_lib
from robotime.agents import mpo
from robotime.agents.methods import Method, get_method, sample_prior
from robotime.agents.networks import (
    Actor,
    Critic,
    NetworkConfig,
    ObsSpec,
    dummy_obs,
    expected_q,
    make_obs_spec,
    sample_actions,
)
from robotime.agents.objective import eqw_loss, eqw_weights
from robotime.settings import bad, derived, setting

Array = jax.Array
Params = Any
CHECKPOINT_FORMAT = 2
CHECKPOINT_FILE = "checkpoint.msgpack"  # a run directory's learner state (``state_to_bytes``), which policies read too


PAPER_SCHEDULE_STEPS = 1_100_000  # AWAC's schedule in the paper (methods.AwacSchedule)


@dataclass(frozen=True)
class LearnerConfig:
    """The learner's optimisers and samples.

    With its parts: the networks, the critic's TD target and MPO's duals. The method's own
    settings (beta, eta, ...) live in its ``Method`` row."""

    network: NetworkConfig = field(default_factory=NetworkConfig)
    critic: critic_lib.CriticConfig = field(default_factory=critic_lib.CriticConfig)
    mpo: mpo.MpoConfig = field(default_factory=mpo.MpoConfig)
    actor_lr: float = setting(3e-4, "Adam learning rate of the actor")
    critic_lr: float = setting(3e-4, "Adam learning rate of the critic")
    max_grad_norm: float = setting(40.0, "each network's gradient norm is clipped to this")
    num_samples: int = setting(20, "N: samples per state of a sampled prior and of the current policy for the "
                                   "advantage baseline")
    schedule_steps: int = derived(PAPER_SCHEDULE_STEPS, "the updates that progress 1.0 of a scheduled method "
                                                        "(AWAC) stands for")

    def __post_init__(self) -> None:
        for name in ("actor_lr", "critic_lr", "max_grad_norm"):
            if getattr(self, name) <= 0.0:
                raise bad(self, name, "must be positive")
        for name in ("num_samples", "schedule_steps"):
            if getattr(self, name) < 1:
                raise bad(self, name, "must be a positive integer")


class LearnerState(NamedTuple):
    """Everything an update changes. Entries a method does not use are None: the critic's
    without a critic, the target actor's without a "target" prior, the duals unless
    KL-constrained."""

    step: Array
    actor_params: Params
    actor_opt_state: optax.OptState
    critic_params: Params | None
    target_critic_params: Params | None
    critic_opt_state: optax.OptState | None
    target_actor_params: Params | None = None
    duals: mpo.MpoDuals | None = None
    dual_opt_state: optax.OptState | None = None


def _optimizer(learning_rate: float, max_grad_norm: float) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), optax.adam(learning_rate))


def _check_obs(obs: Mapping[str, Any], spec: ObsSpec, name: str) -> None:
    if not isinstance(obs, Mapping):
        raise ValueError(f"{name} must be a dict of arrays keyed by observation name; got {type(obs).__name__}")
    missing = [f.key for f in spec if f.key not in obs]
    if missing:
        raise ValueError(f"{name} lacks observation keys {missing}; it has {sorted(obs)}")
    wrong = {f.key: tuple(obs[f.key].shape) for f in spec if tuple(obs[f.key].shape[1:]) != f.shape}
    if wrong:
        expected = {f.key: ("B",) + f.shape for f in spec if f.key in wrong}
        raise ValueError(f"{name} has shapes {wrong}; expected {expected} (leading batch axis)")


class Learner:
    """Networks, optimisers and the jit-compiled update of one method.

    ``method``: a ``Method`` row or its name in ``METHODS``. ``obs_spec``: key ->
    (shape, dtype) per step (see ``networks.make_obs_spec``); ``obs_keys`` selects the
    keys the student sees (the run loop derives them with ``robotime.run.loop.student_keys``), other keys
    of observations and batches are ignored.

    - ``init(rng) -> LearnerState``
    - ``update(state, batch, rng) -> (state, metrics)`` (jit): one gradient step.
    - ``act(state.actor_params, obs, rng) -> (actions (B, action_dims), dist params)`` (jit):
      sampled actions and the distribution to store as the step's behaviour.
    - ``mode_action(state.actor_params, obs) -> (B, action_dims)`` (jit): evaluation action.
    - ``distribution(state.actor_params, obs) -> params`` (jit): the policy's action distribution.
    - ``q_values(state.critic_params, obs, actions (B, K, action_dims)) -> (B, K)`` (jit): the
      critic's expected Q of K actions per state (the members' mean with an ensemble).
    - ``with_actor(state, actor_params) -> LearnerState``: the state with other actor weights (a
      student that starts as its teacher, ``robotime.run.warm_start``).
    - ``state_to_bytes(state)`` / ``state_from_bytes(data)``: checkpoints.

    Observations are batched dicts (leading axis B); images uint8.
    """

    def __init__(
        self,
        method: Method | str,
        obs_spec: Mapping[str, Any],
        config: LearnerConfig | None = None,
        obs_keys: Sequence[str] | None = None,
    ) -> None:
        self.method = get_method(method)
        self.config = config or LearnerConfig()
        self.spec = make_obs_spec(obs_spec, obs_keys)
        self.atoms = self.config.network.atoms()
        self.layout = self.config.network.action
        self.actor = Actor(self.spec, self.config.network)
        self.critic = Critic(self.spec, self.config.network)
        self._actor_opt = _optimizer(self.config.actor_lr, self.config.max_grad_norm)
        self._critic_opt = _optimizer(self.config.critic_lr, self.config.max_grad_norm)
        self._dual_opt = optax.adam(self.config.mpo.mpo_dual_lr)
        self.update = jax.jit(self._update)
        self.update_many = jax.jit(self._update_many)
        self.act = jax.jit(self._act)
        self.mode_action = jax.jit(self._mode_action)
        self.distribution = jax.jit(self._distribution)
        self.q_values = jax.jit(self._q_values)

    def init(self, rng: Array) -> LearnerState:
        actor_key, critic_key = jax.random.split(rng)
        obs = dummy_obs(self.spec)
        actor_params = self.actor.init(actor_key, obs)
        critic_params = target = critic_opt_state = None
        if self.method.needs_critic:
            actions = jnp.zeros((1, 1, self.layout.action_dims))
            members = self.config.critic.ensemble
            if members == 1:
                critic_params = self.critic.init(critic_key, obs, actions)
            else:  # one set of parameters per member, stacked on a leading axis
                critic_params = jax.vmap(lambda k: self.critic.init(k, obs, actions))(
                    jax.random.split(critic_key, members))
            target = jax.tree.map(jnp.copy, critic_params)
            critic_opt_state = self._critic_opt.init(critic_params)
        target_actor = jax.tree.map(jnp.copy, actor_params) if self.method.needs_target_actor else None
        duals = dual_opt_state = None
        if self.method.kl_constrained:
            duals = mpo.init_duals(self.config.mpo, self.layout.arm_dims)
            dual_opt_state = self._dual_opt.init(duals)
        return LearnerState(
            step=jnp.zeros((), jnp.int32),
            actor_params=actor_params,
            actor_opt_state=self._actor_opt.init(actor_params),
            critic_params=critic_params,
            target_critic_params=target,
            critic_opt_state=critic_opt_state,
            target_actor_params=target_actor,
            duals=duals,
            dual_opt_state=dual_opt_state,
        )

    def with_actor(self, state: LearnerState, actor_params: Params) -> LearnerState:
        """``state`` with the actor's weights replaced by ``actor_params`` (a tree of the actor's
        shapes), its optimiser state new and a target actor, where the method keeps one, a copy."""
        params = jax.tree.map(jnp.asarray, actor_params)
        target = jax.tree.map(jnp.copy, params) if state.target_actor_params is not None else None
        return state._replace(actor_params=params, actor_opt_state=self._actor_opt.init(params),
                              target_actor_params=target)

    # ---------------------------------------------------------------- the critic ensemble
    def _encode(self, critic_params: Params, obs: Mapping[str, Array]) -> Array:
        """Each member's state encoding, ``(E, B, F)`` (E = 1 without an ensemble)."""
        if self.config.critic.ensemble == 1:
            return self.critic.apply(critic_params, obs, method=Critic.encode)[None]
        return jax.vmap(lambda p: self.critic.apply(p, obs, method=Critic.encode))(critic_params)

    def _head(self, critic_params: Params, features: Array, actions: Array) -> Array:
        """Each member's logits at ``actions (B, K, action_dims)``: ``(E, B, K, A)``."""
        if self.config.critic.ensemble == 1:
            return self.critic.apply(critic_params, features[0], actions, method=Critic.head)[None]
        return jax.vmap(lambda p, f: self.critic.apply(p, f, actions, method=Critic.head))(critic_params, features)

    def _target_probs(self, probs: Array, rng: Array) -> Array:
        """The TD target's next-state distribution ``(B, A)`` of the members' ``(E, B, A)``: the
        only member's, or the ensemble's clipped choice (``critic.ensemble_target_probs``)."""
        if self.config.critic.ensemble == 1:
            return probs[0]
        return critic_lib.ensemble_target_probs(self.atoms, probs, jax.random.fold_in(rng, 1),
                                                self.config.critic.ensemble_subset)[0]

    # ---------------------------------------------------------------- acting
    def _act(self, actor_params: Params, obs: Mapping[str, Array], rng: Array) -> tuple[Array, dict[str, Array]]:
        """Sampled actions ``(B, action_dims)`` and the distribution params to store as behaviour."""
        _check_obs(obs, self.spec, "obs")
        dist = self.actor.apply(actor_params, obs)
        return sample_actions(dist, rng, 1)[:, 0], dist

    def _distribution(self, actor_params: Params, obs: Mapping[str, Array]) -> dict[str, Array]:
        """The policy's action distribution parameters (``distributions.PARAM_KEYS``)."""
        _check_obs(obs, self.spec, "obs")
        return self.actor.apply(actor_params, obs)

    def _mode_action(self, actor_params: Params, obs: Mapping[str, Array]) -> Array:
        """The deterministic (evaluation) action ``(B, action_dims)``."""
        return distributions.mode(self._distribution(actor_params, obs), xp=jnp)

    def _q_values(self, critic_params: Params, obs: Mapping[str, Array], actions: Array) -> Array:
        """Expected Q ``(B, K)`` of ``actions (B, K, action_dims)``: the members' mean."""
        _check_obs(obs, self.spec, "obs")
        logits = self._head(critic_params, self._encode(critic_params, obs), actions)
        return jnp.mean(expected_q(logits, self.atoms), axis=0)

    # ---------------------------------------------------------------- learning
    def _check_batch(self, batch: Mapping[str, Any]) -> None:
        missing = [k for k in ("obs",) + self.method.batch_keys if k not in batch]
        if missing:
            raise ValueError(f"method {self.method.name!r} needs batch entries {missing}; the batch has {sorted(batch)}")
        _check_obs(batch["obs"], self.spec, "batch['obs']")
        size = batch["obs"][self.spec[0].key].shape[0]
        dims = self.layout.action_dims
        if "actions" in self.method.batch_keys and batch["actions"].shape != (size, dims):
            raise ValueError(f"batch['actions'] must be ({size}, {dims}); got {batch['actions'].shape}")
        if self.method.needs_critic and self.config.critic.teacher_proposals:
            missing = [k for k in ("next_teacher", "next_teacher_valid") if k not in batch]
            if missing:
                raise ValueError(f"teacher_proposals needs batch entries {missing} (Replay.sample gives them); the "
                                 f"batch has {sorted(batch)}")
        if self.method.needs_critic:
            _check_obs(batch["next_obs"], self.spec, "batch['next_obs']")
            for k in ("returns", "bootstrap_discount"):
                if batch[k].shape != (size,):
                    raise ValueError(f"batch[{k!r}] must be ({size},); got {batch[k].shape}")
        for k in ("behaviour", "teacher"):
            if k in self.method.batch_keys and set(batch[k]) != set(distributions.PARAM_KEYS):
                raise ValueError(f"batch[{k!r}] must hold {distributions.PARAM_KEYS}; got {sorted(batch[k])}")
            if k in self.method.batch_keys and ActionLayout.of(batch[k]) != self.layout:
                raise ValueError(f"batch[{k!r}] is of the action layout {ActionLayout.of(batch[k])}; this learner's "
                                 f"is {self.layout}")

    def _update(self, state: LearnerState, batch: Mapping[str, Any], rng: Array) -> tuple[LearnerState, dict[str, Array]]:
        """One gradient step on ``batch`` (replay format; entries: ``method.batch_keys`` and ``obs``).

        Metrics (scalars): actor_loss, weight_max, weight_ess (mean per-state effective
        sample size of the weights / N), policy_std, temperature, actor_grad_norm and,
        with a critic, critic_loss, q_mean (expected Q of the batch actions), critic_grad_norm;
        KL-constrained methods add e_step_kl, kl_mean, kl_std, kl_gripper, alpha_mean, alpha_std.
        """
        self._check_batch(batch)
        method, cfg = self.method, self.config
        n = cfg.num_samples
        eta = method.temperature_at(state.step / cfg.schedule_steps, xp=jnp)
        next_key, prior_key, baseline_key = jax.random.split(rng, 3)
        sg = jax.lax.stop_gradient

        target_policy = None
        if method.needs_target_actor:
            target_policy = sg(self.actor.apply(state.target_actor_params, batch["obs"]))

        def loss_fn(params: tuple[Params, Params, mpo.MpoDuals | None]) -> tuple[Array, dict[str, Array]]:
            actor_params, critic_params, duals = params
            policy = self.actor.apply(actor_params, batch["obs"])
            prior_actions = sample_prior(method, batch, sg(policy), prior_key, n, target=target_policy)
            metrics: dict[str, Array] = {}
            critic_loss = jnp.zeros(())
            weights = jnp.ones(prior_actions.shape[:-1])
            if method.needs_critic:
                features = self._encode(critic_params, batch["obs"])
                q_logits = self._head(critic_params, features, batch["actions"][:, None])[:, :, 0]  # (E, B, A)
                next_policy = self.actor.apply(sg(actor_params), batch["next_obs"])
                if cfg.critic.td_next_action == "mode":
                    next_actions = distributions.mode(next_policy, xp=jnp)[:, None]
                else:
                    next_actions = sample_actions(next_policy, next_key, cfg.critic.td_next_samples)
                target_params = state.target_critic_params
                next_features = self._encode(target_params, batch["next_obs"])
                next_probs = self._target_probs(critic_lib.mixture_probs(self._head(
                    target_params, next_features, next_actions)), rng)  # (B, A)
                if cfg.critic.teacher_proposals:
                    teacher_next = batch["next_teacher"]
                    proposal = (distributions.mode(teacher_next, xp=jnp)[:, None] if cfg.critic.td_next_action == "mode"
                                else sample_actions(teacher_next, jax.random.fold_in(rng, 2), 1))
                    teacher_probs = self._target_probs(jax.nn.softmax(self._head(
                        target_params, next_features, proposal)[:, :, 0], axis=-1), rng)
                    next_probs, taken = critic_lib.proposal_target_probs(self.atoms, next_probs, teacher_probs,
                                                                         batch["next_teacher_valid"])
                    metrics["teacher_proposal_taken"] = jnp.mean(taken)
                critic_loss = jnp.mean(critic_lib.categorical_td_loss(  # each member's, to the one target
                    self.atoms, q_logits, batch["returns"], batch["bootstrap_discount"], next_probs))
                metrics["td_clipped"] = jnp.mean(critic_lib.clipped_target_mass(
                    self.atoms, batch["returns"], batch["bootstrap_discount"], next_probs))
                scored = prior_actions
                if method.weight == "advantage":
                    # The baseline is the value of the policy the critic evaluates: E_pi Q, or Q at the mode.
                    baseline = (distributions.mode(sg(policy), xp=jnp)[:, None] if cfg.critic.td_next_action == "mode"
                                else sample_actions(sg(policy), baseline_key, n))
                    scored = jnp.concatenate([prior_actions, baseline], axis=1)
                # The actor's Q: the members' mean (their only member without an ensemble).
                q = jnp.mean(expected_q(self._head(sg(critic_params), sg(features), scored), self.atoms), axis=0)
                k = prior_actions.shape[1]
                metrics |= {"critic_loss": critic_loss, "q_mean": jnp.mean(expected_q(q_logits, self.atoms))}
                if method.kl_constrained:
                    actor_loss, mpo_metrics = mpo.mpo_loss(policy, target_policy, prior_actions, q[:, :k], duals,
                                                           cfg.mpo)
                    weights = mpo_metrics.pop("weights")
                    metrics |= mpo_metrics
                else:
                    weights = eqw_weights(method.weight, q[:, :k], eta, q[:, k:], method.max_weight)
            if not method.kl_constrained:
                actor_loss = eqw_loss(policy, prior_actions, weights)
            ess = jnp.sum(weights, -1) ** 2 / jnp.maximum(jnp.sum(weights**2, -1), 1e-12) / weights.shape[-1]
            metrics |= {
                "actor_loss": actor_loss,
                "weight_max": jnp.max(weights),
                "weight_ess": jnp.mean(ess),
                "policy_std": jnp.mean(policy["std"]),
            }
            return actor_loss + critic_loss, metrics

        grads, metrics = jax.grad(loss_fn, has_aux=True)((state.actor_params, state.critic_params, state.duals))
        actor_grads, critic_grads, dual_grads = grads
        updates, actor_opt_state = self._actor_opt.update(actor_grads, state.actor_opt_state, state.actor_params)
        step = state.step + 1
        new_state = state._replace(
            step=step,
            actor_params=optax.apply_updates(state.actor_params, updates),
            actor_opt_state=actor_opt_state,
        )
        metrics.setdefault("temperature", jnp.asarray(eta, jnp.float32))
        metrics["actor_grad_norm"] = optax.tree.norm(actor_grads)
        if method.needs_target_actor:
            new_state = new_state._replace(target_actor_params=critic_lib.update_target(
                new_state.actor_params, state.target_actor_params, step, cfg.critic))
        if method.kl_constrained:
            updates, dual_opt_state = self._dual_opt.update(dual_grads, state.dual_opt_state, state.duals)
            new_state = new_state._replace(duals=optax.apply_updates(state.duals, updates),
                                           dual_opt_state=dual_opt_state)
        if method.needs_critic:
            updates, critic_opt_state = self._critic_opt.update(critic_grads, state.critic_opt_state, state.critic_params)
            critic_params = optax.apply_updates(state.critic_params, updates)
            new_state = new_state._replace(
                critic_params=critic_params,
                target_critic_params=critic_lib.update_target(critic_params, state.target_critic_params, step, cfg.critic),
                critic_opt_state=critic_opt_state,
            )
            metrics["critic_grad_norm"] = optax.tree.norm(critic_grads)
        return new_state, metrics

    def _update_many(self, state: LearnerState, batches: Mapping[str, Any], rngs: Array
                     ) -> tuple[LearnerState, dict[str, Array]]:
        """k gradient steps in one compiled call: ``update`` scanned over ``batches`` (each
        entry with a leading axis k) and ``rngs (k, 2)``; the metrics are the last step's."""
        def step(carry: LearnerState, inputs: tuple[Mapping[str, Any], Array]) -> tuple[LearnerState, dict]:
            return self._update(carry, *inputs)

        state, metrics = jax.lax.scan(step, state, (batches, rngs))
        return state, jax.tree.map(lambda m: m[-1], metrics)

    # ---------------------------------------------------------------- checkpoints
    def _identity(self) -> str:
        identity: dict[str, Any] = {"method": self.method.name, "obs": [[f.key, list(f.shape), f.dtype] for f in self.spec]}
        if self.layout != STACKING:  # the stacking tasks' checkpoints were written before layouts were general
            identity["action"] = self.layout.to_json()
        return json.dumps(identity)

    def state_to_bytes(self, state: LearnerState) -> bytes:
        """Serialise a state (flax msgpack), tagged with this learner's method and obs spec."""
        payload = {
            "format": CHECKPOINT_FORMAT,
            "learner": self._identity(),
            "state": flax.serialization.to_state_dict(jax.device_get(state)),
        }
        return flax.serialization.msgpack_serialize(payload)

    def state_from_bytes(self, data: bytes) -> LearnerState:
        """Restore a state written by ``state_to_bytes`` of a learner with the same method, spec and sizes."""
        identity, state_dict = read_checkpoint(data)
        if identity != json.loads(self._identity()):
            raise ValueError(f"checkpoint is for learner {json.dumps(identity)}, not {self._identity()}")
        template = jax.eval_shape(self.init, jax.random.PRNGKey(0))
        try:
            state = flax.serialization.from_state_dict(template, state_dict)
        except (ValueError, KeyError) as err:
            raise ValueError(f"checkpoint does not match this learner's state structure: {err}") from err
        shapes = jax.tree.map(lambda t, x: t.shape == np.shape(x), template, state)
        if not all(jax.tree.leaves(shapes)):
            raise ValueError("checkpoint parameter shapes differ from this learner's (network sizes changed?)")
        return jax.tree.map(jnp.asarray, state)


def read_checkpoint(data: bytes) -> tuple[dict[str, Any], dict[str, Any]]:
    """The two parts of a checkpoint that ``Learner.state_to_bytes`` wrote: the learner's identity
    (``method``, ``obs`` as [key, shape, dtype] rows and, but on the stacking tasks, ``action``, its
    layout) and the state as a flax state dict (``actor_params``, ``step``, ...); a ValueError that
    says why for a file that is not one, or one of another format."""
    try:
        payload = flax.serialization.msgpack_restore(data)
    except Exception as err:  # msgpack raises several unrelated types on bad input
        raise ValueError("not a robotime learner checkpoint (unreadable msgpack)") from err
    if not isinstance(payload, dict) or "format" not in payload:
        raise ValueError("not a robotime learner checkpoint")
    if payload["format"] != CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint format {payload['format']}; this version of robotime reads format "
                         f"{CHECKPOINT_FORMAT} only")
    try:
        identity, state = json.loads(payload["learner"]), payload["state"]
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"not a robotime learner checkpoint (its learner or state is missing or unreadable: "
                         f"{err!r})") from None
    if not isinstance(identity, dict) or not isinstance(state, dict):
        raise ValueError("not a robotime learner checkpoint (its learner or state is not a dictionary)")
    return identity, state
