"""A trained policy as one object and one file: act with it, export it, teach with it.

``load_policy(path)`` reads a finished (or checkpointed) run directory or a policy file
written by ``Policy.save`` (``robotime export-policy RUN --out FILE``) and returns a
``Policy``:

- ``policy.controller()``: the deployed controller, the one a run's ``success`` measures: a
  deterministic policy whose gripper follows the switch rule and cannot wait for ever
  (``robotime.gripper``; call its ``reset()`` at each episode's start); ``controller("argmax")``
  is the mode controller, the paper's evaluation;
- ``policy.act(obs, deterministic=True)``: the raw environment observation (one, or a
  batch with a leading axis) in, the mode action out (stateless, so its gripper is the
  argmax), or a sample with ``deterministic=False``;
- ``policy.distribution(obs)``: the ``ActionDistribution`` it acts from;
- ``policy(obs)``: the distribution for a batch in the policy's units, so a policy is a
  ``Teacher`` and relabels episodes like every other teacher.

Units: ``act``, ``distribution`` and ``controller`` give the environment's units, its action
bounds [low, high] per continuous dimension as the run recorded them, and take
``units="normalised"`` for the policy's own [-1, 1] (``UNITS``; a run rescales an
environment's bounds to them, ``robotime.run.contract``). ``load_policy(path, env=env)``
checks ``env`` against the policy and refuses one of other bounds. A policy file of format
version 1, or a run directory written before runs recorded their bounds, records none: it acts
in [-1, 1] unless loaded with ``env``, whose bounds it then takes.

A policy file is one flax-msgpack dictionary: the format name and version, the actor's
weights, its network sizes, the observation spec it reads (keys, per-step shapes and
dtypes of the network's inputs), the observation normaliser, what it sees of its
previous action, the action layout, the environment's action bounds, and where it came
from (method, the task and triplet or the env entry with its keyword arguments, teacher,
seed). ``policy.digest`` hashes what decides its behaviour in its own units (weights, spec,
normaliser, sizes; not the bounds): teacher datasets and evaluations are cached under it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any, Mapping

import flax.serialization
import jax
import numpy as np

from robotime.agents.learner import CHECKPOINT_FILE, read_checkpoint
from robotime.agents.networks import Actor, NetworkConfig, ObsField, ObsSpec, dummy_obs
from robotime.data.normalization import ObsNormalizer
from robotime.distributions import STACKING, ActionDistribution, ActionLayout
from robotime.gripper import DeterministicController
from robotime.config import RunConfig, describe_source
from robotime.run.contract import read_action_bounds
from robotime.run.student import student_view
from robotime.spaces import PREVIOUS_ACTION, STATE_KEY, action_layout, continuous_bounds

POLICY_FORMAT = "robotime-policy"
POLICY_VERSION = 2  # 2: the environment's action bounds
UNITS = ("env", "normalised")  # the environment's action bounds, or the policy's [-1, 1]
Bounds = tuple[np.ndarray, np.ndarray]


class PolicyError(ValueError):
    """A policy file or run that cannot be read, or an observation it cannot act on."""


class Policy:
    """An actor network with its weights and the observation pipeline it was trained with."""

    def __init__(self, spec: ObsSpec, network: NetworkConfig, params: Any, normalizer: ObsNormalizer,
                 previous_action: str = "none", source: Mapping[str, Any] | None = None,
                 action_bounds: Bounds | None = None):
        self.spec, self.network, self.normalizer = spec, network, normalizer
        self.previous_action, self.source = previous_action, dict(source or {})
        self.action_bounds = None if action_bounds is None else self._checked_bounds(action_bounds)
        self.actor = Actor(spec, network)
        template = jax.eval_shape(self.actor.init, jax.random.PRNGKey(0), dummy_obs(spec))  # shapes only
        try:
            self.params = jax.tree.map(np.asarray, flax.serialization.from_state_dict(template, params))
        except (ValueError, KeyError) as err:
            raise PolicyError(f"the policy's weights do not fit its network ({err})") from err
        fits = jax.tree.map(lambda t, x: tuple(t.shape) == np.shape(x), template, self.params)
        if not all(jax.tree.leaves(fits)):
            raise PolicyError("the policy's weight shapes differ from its network's sizes")
        self._apply = jax.jit(self.actor.apply)

    # -- acting ----------------------------------------------------------------------
    def _raw_shape(self, field: ObsField) -> tuple[int, ...]:
        """The per-step shape the environment must give for a network input."""
        if field.key == PREVIOUS_ACTION and self.previous_action == "gripper":
            return (self.network.action.action_dims,)
        return field.shape

    def _inputs(self, obs: Mapping[str, Any]) -> tuple[dict[str, np.ndarray], bool]:
        """The network's inputs of raw observations, and whether they were one step (unbatched)."""
        if not isinstance(obs, Mapping) and [f.key for f in self.spec] == [STATE_KEY]:
            obs = {STATE_KEY: obs}  # trained on an environment of Box observations (run/contract.py)
        if not isinstance(obs, Mapping):
            raise PolicyError(f"a policy acts on a dict of observations; got {type(obs).__name__}")
        missing = [f.key for f in self.spec if f.key not in obs]
        if missing:
            raise PolicyError(f"the observation lacks the keys {missing} that the policy reads (it has "
                              f"{sorted(obs)}; the policy reads {[f.key for f in self.spec]}, as trained on "
                              f"{self._trained_on()})")
        first = self.spec[0]
        single = np.ndim(obs[first.key]) == len(first.shape)
        seen = {}
        for f in self.spec:
            x = np.asarray(obs[f.key])
            shape = x.shape if single else x.shape[1:]
            if shape != self._raw_shape(f):
                raise PolicyError(f"observation {f.key!r} has per-step shape {shape}; the policy reads "
                                  f"{self._raw_shape(f)} (trained on {self._trained_on()})")
            seen[f.key] = x[None] if single else x
        return student_view(seen, list(seen), self.normalizer, self.previous_action), single

    def _trained_on(self) -> str:
        return describe_source(self.source) if self.source else "an unknown task"

    def _normalised(self, obs: Mapping[str, Any]) -> ActionDistribution:
        inputs, single = self._inputs(obs)
        dist = ActionDistribution.from_params(jax.device_get(self._apply(self.params, inputs)))
        return dist[0] if single else dist

    def _env_units(self, units: str) -> bool:
        """Whether ``units`` asks for the environment's units where they are not the policy's own
        (and a check that it is one of ``UNITS``)."""
        if units not in UNITS:
            raise PolicyError(f"units={units!r}: choose one of {UNITS} (the environment's action bounds, or the "
                              "policy's [-1, 1])")
        bounds = self.action_bounds
        return units == "env" and bounds is not None and not (np.all(bounds[0] == -1.0) and np.all(bounds[1] == 1.0))

    def distribution(self, obs: Mapping[str, Any], units: str = "env") -> ActionDistribution:
        """The action distribution at one observation or a batch (leading axis kept as given),
        in the environment's units (its mode and samples within its bounds) or, with
        ``units="normalised"``, the policy's [-1, 1]."""
        dist = self._normalised(obs)
        return dist.to_bounds(*self.action_bounds) if self._env_units(units) else dist

    def __call__(self, obs: Mapping[str, np.ndarray]) -> ActionDistribution:
        """The teacher protocol: batched observations in, a batch of distributions out, in the
        policy's units as every teacher speaks (``robotime.teachers.base``)."""
        return self._normalised(obs)

    def act(self, obs: Mapping[str, Any], deterministic: bool = True, rng: np.random.Generator | None = None,
            units: str = "env") -> np.ndarray:
        """The action for one observation (or a batch): the mode, or a sample with ``deterministic=False``;
        in the environment's units, or the policy's [-1, 1] with ``units="normalised"``."""
        to_env = self._env_units(units)
        dist = self._normalised(obs)
        action = dist.mode() if deterministic else dist.sample(rng or np.random.default_rng())
        return self._to_env(action) if to_env else action

    def controller(self, gripper: str = "switch", units: str = "env") -> DeterministicController:
        """The deterministic policy for one episode at a time (``reset()`` at its start):
        the mode arm, the gripper by ``gripper`` ("switch", the deployed controller's:
        ``robotime.gripper``; or "argmax", the mode controller's); its actions in ``units``."""
        return DeterministicController(self._normalised, gripper, to_env=self._to_env if self._env_units(units) else None)

    def _to_env(self, action: np.ndarray) -> np.ndarray:
        """An action of the policy's [-1, 1] in the environment's bounds."""
        low, high = self.action_bounds
        action = np.array(action, np.float32)
        action[..., : len(low)] = low + (action[..., : len(low)] + 1.0) * (high - low) / 2.0
        return action

    def _checked_bounds(self, bounds: Any) -> Bounds:
        n = self.network.action.arm_dims
        try:
            low, high = (np.asarray(b, np.float32) for b in bounds)
            valid = low.shape == high.shape == (n,) and bool(np.all(np.isfinite([low, high])) and np.all(low < high))
        except (TypeError, ValueError):
            valid = False
        if not valid:
            raise PolicyError(f"the action bounds {bounds!r} are not {n} finite intervals, one per continuous "
                              "dimension of the policy's actions")
        return low, high

    def check_action_space(self, env: Any) -> None:
        """Refuse an environment whose actions this policy does not give, or whose bounds are not
        those it was trained in (its actions would mean other motions there); a policy that
        records no bounds (module docstring) takes the environment's from now on."""
        layout = action_layout(env)
        if layout != self.network.action:
            raise PolicyError(f"the environment's actions are {layout}; the policy, trained on {self._trained_on()}, "
                              f"gives {self.network.action}")
        unit = (-np.ones(layout.arm_dims, np.float32), np.ones(layout.arm_dims, np.float32))
        low, high = continuous_bounds(env) or unit
        if self.action_bounds is not None and not (np.allclose(low, self.action_bounds[0])
                                                   and np.allclose(high, self.action_bounds[1])):
            raise PolicyError(f"the environment's action bounds {low} to {high} are not those the policy was trained "
                              f"in, {self.action_bounds[0]} to {self.action_bounds[1]}: give the environment it was "
                              "trained on, or load it without env and map act(obs, units='normalised') yourself")
        self.action_bounds = (low, high)

    def check_observation_space(self, space: Any) -> None:
        """Refuse, naming what differs, an environment whose observations this policy cannot read."""
        spaces = getattr(space, "spaces", None) or {STATE_KEY: space}  # a Box is read as one key
        missing = [f.key for f in self.spec if f.key not in spaces]
        wrong = [f"{f.key}: {tuple(spaces[f.key].shape)} (trained on {self._raw_shape(f)})"
                 for f in self.spec if f.key in spaces and tuple(spaces[f.key].shape) != self._raw_shape(f)]
        if missing or wrong:
            raise PolicyError(f"the environment's observations do not fit the policy trained on {self._trained_on()}: "
                              + "; ".join(([f"it lacks {missing}"] if missing else []) + wrong))

    # -- the file --------------------------------------------------------------------
    def _behaviour(self) -> dict[str, Any]:
        return {
            "spec": [[f.key, list(f.shape), f.dtype] for f in self.spec],
            "network": {"hidden_sizes": list(self.network.hidden), "min_std": self.network.min_std,
                        "init_std": self.network.init_std, "camera_channels": list(self.network.camera_channels),
                        "camera_features": self.network.camera_features},
            "normalizer": {"mean": {k: v.tolist() for k, v in self.normalizer.mean.items()},
                           "std": {k: v.tolist() for k, v in self.normalizer.std.items()}},
            "previous_action": self.previous_action,
            "action_layout": self.network.action.to_json(),
        }

    @property
    def digest(self) -> str:
        """sha256 (first 16 hex digits) of the weights and of everything else that decides the actions."""
        h = hashlib.sha256(json.dumps(self._behaviour(), sort_keys=True).encode())
        for leaf in jax.tree.leaves(jax.device_get(self.params)):
            h.update(np.ascontiguousarray(leaf, np.float32).tobytes())
        return h.hexdigest()[:16]

    def to_bytes(self) -> bytes:
        bounds = None if self.action_bounds is None else {"low": self.action_bounds[0].tolist(),
                                                          "high": self.action_bounds[1].tolist()}
        return flax.serialization.msgpack_serialize({
            "format": POLICY_FORMAT, "version": POLICY_VERSION, "behaviour": json.dumps(self._behaviour()),
            "source": json.dumps(self.source), "action_bounds": json.dumps(bounds),
            "params": flax.serialization.to_state_dict(jax.device_get(self.params)),
        })

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_bytes(self.to_bytes())
        tmp.replace(path)
        return path

    @classmethod
    def from_bytes(cls, data: bytes, origin: str = "the data") -> "Policy":
        fix = "export one with 'robotime export-policy RUN --out FILE'"
        try:
            payload = flax.serialization.msgpack_restore(data)
        except Exception as err:  # msgpack raises several unrelated types on bad input
            raise PolicyError(f"{origin} is not a robotime policy file (unreadable: {err}); {fix}") from None
        if not isinstance(payload, dict) or payload.get("format") != POLICY_FORMAT:
            raise PolicyError(f"{origin} is not a robotime policy file; {fix}")
        if not isinstance(payload.get("version"), int) or payload["version"] > POLICY_VERSION:
            raise PolicyError(f"{origin} is policy format version {payload.get('version')}; this robotime reads "
                              f"versions up to {POLICY_VERSION}: upgrade robotime")
        try:
            behaviour, source = json.loads(payload["behaviour"]), json.loads(payload["source"])
            spec = tuple(ObsField(k, tuple(shape), dtype) for k, shape, dtype in behaviour["spec"])
            net = behaviour["network"]
            network = NetworkConfig(hidden=tuple(net["hidden_sizes"]), min_std=net["min_std"],
                                    init_std=net["init_std"], camera_channels=tuple(net["camera_channels"]),
                                    camera_features=net["camera_features"])
            norm = behaviour["normalizer"]
            normalizer = ObsNormalizer({k: np.asarray(v, np.float32) for k, v in norm["mean"].items()},
                                       {k: np.asarray(v, np.float32) for k, v in norm["std"].items()})
            layout, previous_action = behaviour["action_layout"], behaviour["previous_action"]
            params = payload["params"]
            bounds = json.loads(payload["action_bounds"]) if payload["version"] >= 2 else None  # 1: none recorded
            bounds = None if bounds is None else (bounds["low"], bounds["high"])
        except (KeyError, TypeError, ValueError) as err:
            raise PolicyError(f"{origin} is a truncated or corrupt robotime policy file ({err!r}); {fix}") from None
        try:
            network = dataclasses.replace(network, action=ActionLayout.from_json(layout))
        except ValueError as err:
            raise PolicyError(f"{origin}: {err}") from None
        try:
            return cls(spec, network, params, normalizer, previous_action, source, bounds)
        except PolicyError as err:
            raise PolicyError(f"{origin}: {err}") from None

    @classmethod
    def from_run(cls, run_dir: str | Path) -> "Policy":
        """The student of a run directory at its last checkpoint, in the action bounds the run
        recorded (none for a run written before runs recorded them)."""
        run_dir = Path(run_dir)
        needed = [run_dir / n for n in ("config.json", CHECKPOINT_FILE, "normalizer.json")]
        absent = [p.name for p in needed if not p.exists()]
        if absent:
            raise PolicyError(f"{run_dir} is not a trained run directory (it lacks {absent}): give a run that "
                              "'robotime train' has checkpointed, or a policy file")
        config = RunConfig.load(needed[0])
        try:
            learner, state = read_checkpoint(needed[1].read_bytes())
            params, steps = state["actor_params"], int(state["step"])
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise PolicyError(f"{needed[1]} is not a readable learner checkpoint ({err!r}); train the run again "
                              "or resume it to write a new one") from None
        spec = tuple(ObsField(k, tuple(shape), dtype) for k, shape, dtype in learner["obs"])
        source = {"method": config.method, **config.run.source(), "seed": config.seed, "budget": config.budget,
                  "gradient_steps": steps, "run": str(run_dir)}
        layout = ActionLayout.from_json(learner["action"]) if "action" in learner else STACKING
        try:
            bounds = read_action_bounds(run_dir)
            return cls(spec, dataclasses.replace(config.learner.network, action=layout), params,
                       ObsNormalizer.load(needed[2]), config.student_previous_action, source, bounds)
        except ValueError as err:  # PolicyError, ConfigError
            raise PolicyError(f"{run_dir}: {err}") from None


def load_policy(path: str | Path, env: Any = None) -> Policy:
    """A policy file or a trained run directory, ready to act (see module docstring);
    with ``env``, checked first to read that environment's observations and act in its bounds."""
    path = Path(path)
    if path.is_dir():
        policy = Policy.from_run(path)
    elif not path.exists():
        raise PolicyError(f"no policy file or run directory at {path}")
    else:
        policy = Policy.from_bytes(path.read_bytes(), origin=str(path))
    if env is not None:
        policy.check_observation_space(env.observation_space)
        policy.check_action_space(env)
    return policy
