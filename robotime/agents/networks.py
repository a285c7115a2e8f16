"""Actor and distributional critic networks (Flax linen), built from an observation spec.

Observation encoder (shared design, separate parameters for actor and critic):

- vector keys (rank 1, float) are concatenated in key order;
- image keys (rank 3, uint8, H x W x C) each go through their own small conv net
  (uint8 / 255, stride-2 3x3 convs, dense, layer norm, tanh);
- the camera features and the vector keys are fused by a layer-norm MLP
  (Dense -> LayerNorm -> tanh, then Dense -> elu; default 256 x 256).

A student sees only the keys of its spec: extra keys in an observation dict (for
example privileged object poses in a vision student's batch) are ignored.

Actor head: the parameters of the shared action distribution
(``robotime.distributions``): ``mean = tanh(.)`` so the mean, and thus the mode, lies
inside the action bounds [-1, 1]; ``std = min_std + softplus(. + c)`` with ``c`` chosen
so that the initial std is ``init_std``; two gripper logits, or none for a layout
without a gripper (``NetworkConfig.action``).

Critic head: logits over a categorical support of ``critic_atoms`` atoms in
[critic_v_min, critic_v_max]. The state is encoded once, ``(B, F)``, and the head is evaluated on
``K`` actions per state, ``(B, K, action_dims) -> (B, K, critic_atoms)``. Its first layer is a dense
layer on ``concat(features, action)`` written as ``W_s f + W_a a`` so that the state
part is computed once per state, not once per action. The head is where most of an
update's time goes (B x (1 + N + M) rows: batch action, N prior samples, M next
actions), so it is narrow, one relu layer of 128 on top of the 256 x 256 state torso
(1.6x the update rate of a 256 layer at batch 256, N = 20, on 2 CPU cores); 128 relu
units with state-dependent biases leave ample capacity for a 5-D action.

Default support: rewards are sparse 0/1 and gamma = 0.99, so any discounted return,
including ones bootstrapped across a time-limit truncation, lies in
[0, sum_t gamma^t] = [0, 1 / (1 - gamma)] = [0, 100]. (Within a single 100-step
episode the return is at most (1 - gamma^100) / (1 - gamma) = 63.4, but a critic that
bootstraps through truncations estimates the infinite-horizon value.) Values outside
the support would be clipped by the projection and bias the critic, so the default
covers the whole range. 48 atoms (spacing 2.1) suffice because the projection is
linear and preserves the mean of any target inside the support, and the learner
only uses expected values; 48 rather than the customary 51 because the critic head
runs on B x (1 + N + M) actions per update and XLA:CPU's matmuls are markedly
faster (here ~1.5x on that layer) when the width is a multiple of 16.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from robotime.distributions import STACKING, ActionLayout
from robotime.settings import bad, derived, setting

Array = jax.Array
DistParams = dict[str, Array]



@dataclass(frozen=True)
class ObsField:
    """One observation entry as the networks see it (per step, no batch axis)."""

    key: str
    shape: tuple[int, ...]
    dtype: str

    @property
    def is_image(self) -> bool:
        return len(self.shape) == 3


ObsSpec = tuple[ObsField, ...]


def make_obs_spec(spec: Mapping[str, Any], keys: Sequence[str] | None = None) -> ObsSpec:
    """Normalise an observation spec into the networks' frozen form.

    ``spec`` maps key -> ``(shape, dtype)`` or anything with ``.shape`` and ``.dtype``
    (a per-step numpy array, a gymnasium ``Box``, a ``jax.ShapeDtypeStruct``); for a
    gymnasium ``Dict`` space pass ``space.spaces``.
    ``keys`` selects the subset the student uses (default: all keys of ``spec``).
    Vector keys must be rank 1 floats; image keys rank 3 (H, W, C) uint8.
    """
    if isinstance(spec, tuple) and all(isinstance(f, ObsField) for f in spec):
        spec = {f.key: (f.shape, f.dtype) for f in spec}
    keys = tuple(sorted(spec)) if keys is None else tuple(keys)
    missing = [k for k in keys if k not in spec]
    if missing:
        raise ValueError(f"observation keys {missing} are not in the spec; it has {sorted(spec)}")
    if not keys:
        raise ValueError("the observation spec selects no keys")
    fields = []
    for key in sorted(keys):
        entry = spec[key]
        shape, dtype = (entry.shape, entry.dtype) if hasattr(entry, "shape") else entry
        field = ObsField(key, tuple(int(d) for d in shape), np.dtype(dtype).name)
        if field.is_image and field.dtype != "uint8":
            raise ValueError(f"image key {key!r} must be uint8 (H, W, C); got {field.dtype}")
        if len(field.shape) == 1 and not np.issubdtype(np.dtype(field.dtype), np.floating):
            raise ValueError(f"vector key {key!r} must be a float vector; got {field.dtype}")
        if len(field.shape) not in (1, 3):
            raise ValueError(
                f"observation key {key!r} has shape {field.shape}: expected a vector (D,) or an image (H, W, C)"
            )
        fields.append(field)
    return tuple(fields)


def input_dtype(field: ObsField) -> str:
    """The dtype in which the networks take an observation entry: images as uint8, vectors as
    float32 whatever the environment's (``run.student.student_view`` casts them)."""
    return "uint8" if field.is_image else "float32"


def dummy_obs(spec: ObsSpec, batch: int = 1) -> dict[str, Array]:
    """A batch of zero observations as the networks take them (for initialisation and tests)."""
    return {f.key: jnp.zeros((batch,) + f.shape, input_dtype(f)) for f in spec}


@dataclass(frozen=True)
class NetworkConfig:
    """The networks: actor and critic sizes and the critic's support.

    Actor and critic each have their own encoder of these sizes; the critic's categorical
    support spans [critic_v_min, critic_v_max]; ``action`` is the layout the actor's head
    speaks, the environment's."""

    hidden: tuple[int, ...] = setting((256, 256), "layer sizes of each network's observation MLP")
    critic_head: tuple[int, ...] = setting(
        (128,), "layer sizes of the critic's action-dependent head, after the observation MLP (the action enters "
                "at its first layer)")
    camera_channels: tuple[int, ...] = setting(
        (16, 32, 32, 32), "channels of the stride-2 3x3 convs per camera of a vision student (64x64 -> 4x4 with four)")
    camera_features: int = setting(64, "width of the dense layer after each camera's convs")
    min_std: float = setting(1e-2, "floor of the policy's arm std")
    init_std: float = setting(0.5, "the policy's arm std at initialisation")
    critic_v_min: float | None = setting(
        None, "lower end of the critic's return support (None: derived from the env's reward_range and the "
              "discount; returns outside the support are clipped, the clipped share logged as td_clipped)")
    critic_v_max: float | None = setting(None, "upper end of the critic's return support (None: derived likewise)")
    critic_atoms: int = setting(48, "atoms of the critic's categorical support, evenly spaced over it")
    critic_layer_norm: bool = setting(False, "LayerNorm before every activation of the critic, not only its first "
                                             "(RLPD's; it bounds the values the critic extrapolates to)")
    action: ActionLayout = derived(STACKING, "the action layout of the environment")

    def __post_init__(self) -> None:
        for name in ("hidden", "critic_head", "camera_channels"):
            sizes = getattr(self, name)
            if not isinstance(sizes, tuple) or not sizes or min(sizes) < 1:
                raise bad(self, name, "layer sizes: at least one, each a positive integer")
        if not 0.0 < self.min_std < self.init_std:
            raise bad(self, "min_std", f"need 0 < min_std < init_std={self.init_std}")
        if None not in (self.critic_v_min, self.critic_v_max) and not self.critic_v_max > self.critic_v_min:
            raise bad(self, "critic_v_max", f"the critic's support must be an interval: above critic_v_min="
                                            f"{self.critic_v_min}")
        if self.critic_atoms < 2:
            raise bad(self, "critic_atoms", "the critic's support needs at least 2 atoms")

    def atoms(self) -> Array:
        """The categorical support of the critic, ``(critic_atoms,)``; both ends must be set."""
        if None in (self.critic_v_min, self.critic_v_max):
            raise ValueError("the critic's support has an end left None: robotime.run.contract.critic_support "
                             "derives it from the environment")
        return jnp.linspace(self.critic_v_min, self.critic_v_max, self.critic_atoms, dtype=jnp.float32)


class LayerNormMLP(nn.Module):
    """Dense -> LayerNorm -> tanh, then (Dense -> elu) for each further size, with a
    LayerNorm before each elu too where ``every_layer``."""

    sizes: tuple[int, ...]
    every_layer: bool = False

    @nn.compact
    def __call__(self, x: Array) -> Array:
        x = jnp.tanh(nn.LayerNorm()(nn.Dense(self.sizes[0])(x)))
        for size in self.sizes[1:]:
            x = nn.Dense(size)(x)
            x = nn.elu(nn.LayerNorm()(x) if self.every_layer else x)
        return x


class CameraEncoder(nn.Module):
    """uint8 image (B, H, W, C) -> features (B, features)."""

    channels: tuple[int, ...]
    features: int

    @nn.compact
    def __call__(self, image: Array) -> Array:
        x = image.astype(jnp.float32) / 255.0
        for c in self.channels:
            x = nn.relu(nn.Conv(c, (3, 3), strides=(2, 2), padding="SAME")(x))
        x = x.reshape(x.shape[0], -1)
        return jnp.tanh(nn.LayerNorm()(nn.Dense(self.features)(x)))


class ObservationEncoder(nn.Module):
    spec: ObsSpec
    config: NetworkConfig
    every_layer_norm: bool = False

    @nn.compact
    def __call__(self, obs: Mapping[str, Array]) -> Array:
        parts = [
            CameraEncoder(self.config.camera_channels, self.config.camera_features, name=f"conv_{f.key}")(obs[f.key])
            for f in self.spec
            if f.is_image
        ]
        parts += [obs[f.key].astype(jnp.float32) for f in self.spec if not f.is_image]
        return LayerNormMLP(self.config.hidden, self.every_layer_norm)(jnp.concatenate(parts, axis=-1))


class Actor(nn.Module):
    """obs -> action-distribution parameters ``{"mean", "std", "gripper_logits"}``, each (B, .)."""

    spec: ObsSpec
    config: NetworkConfig

    @nn.compact
    def __call__(self, obs: Mapping[str, Array]) -> DistParams:
        h = ObservationEncoder(self.spec, self.config)(obs)
        small = nn.initializers.variance_scaling(1e-4, "fan_in", "uniform")
        d = self.config.action.arm_dims
        out = nn.Dense(2 * d + self.config.action.gripper_classes, kernel_init=small, name="dist")(h)
        mean = jnp.tanh(out[..., :d])
        offset = float(np.log(np.expm1(self.config.init_std - self.config.min_std)))  # softplus^-1
        std = self.config.min_std + nn.softplus(out[..., d : 2 * d] + offset)
        logits = out[..., 2 * d :]
        return {"mean": mean, "std": std, "gripper_logits": logits}


class Critic(nn.Module):
    """Distributional Q(s, a): ``encode(obs) -> (B, F)``, ``head(features, actions (B, K, action_dims)) -> (B, K, A)``."""

    spec: ObsSpec
    config: NetworkConfig

    def setup(self) -> None:
        sizes, norm = self.config.critic_head, self.config.critic_layer_norm
        self.encoder = ObservationEncoder(self.spec, self.config, norm)
        self.state_in = nn.Dense(sizes[0])
        self.action_in = nn.Dense(sizes[0], use_bias=False)
        self.hidden = [nn.Dense(size) for size in sizes[1:]]
        self.norms = [nn.LayerNorm() for _ in sizes] if norm else [lambda x: x for _ in sizes]
        self.out = nn.Dense(self.config.critic_atoms)

    def encode(self, obs: Mapping[str, Array]) -> Array:
        return self.encoder(obs)

    def head(self, features: Array, actions: Array) -> Array:
        x = nn.relu(self.norms[0](self.state_in(features)[:, None, :] + self.action_in(actions)))
        for layer, norm in zip(self.hidden, self.norms[1:]):
            x = nn.relu(norm(layer(x)))
        return self.out(x)

    def __call__(self, obs: Mapping[str, Array], actions: Array) -> Array:
        return self.head(self.encode(obs), actions)


def expected_q(logits: Array, atoms: Array) -> Array:
    """E[Z] of categorical logits ``(..., A)`` over ``atoms`` ``(A,)``."""
    return jnp.sum(jax.nn.softmax(logits, axis=-1) * atoms, axis=-1)


def signed_uniform(rng: Array, shape: tuple[int, ...]) -> Array:
    """Uniform noise on the open interval (-1, 1), the variate ``jax.random.normal`` maps through erfinv."""
    return jax.random.uniform(rng, shape, jnp.float32, minval=np.nextafter(np.float32(-1), np.float32(0)), maxval=1.0)


def actions_from_noise(dist: Mapping[str, Array], noise: Array) -> Array:
    """Actions from distribution params ``(..., .)`` and ``signed_uniform`` noise ``(..., action_dims)``.

    Same law as ``ActionDistribution.sample``: arm = clip(mean + std * sqrt(2) erfinv(u), -1, 1)
    (a clipped Gaussian), gripper class 1 (close) when (u + 1) / 2 < softmax(logits)[1].
    One noise array per draw keeps the update to one random-number kernel per sampler.
    """
    d = dist["mean"].shape[-1]
    eps = np.float32(np.sqrt(2.0)) * jax.lax.erf_inv(noise[..., :d])
    arm = jnp.clip(dist["mean"] + dist["std"] * eps, -1.0, 1.0)
    logits = dist["gripper_logits"]
    if logits.shape[-1] == 0:
        return arm
    p_close = jax.nn.sigmoid(logits[..., 1] - logits[..., 0])
    grip = (0.5 * (noise[..., d] + 1.0) < p_close).astype(arm.dtype)
    return jnp.concatenate([arm, grip[..., None]], axis=-1)


def sample_actions(dist: Mapping[str, Array], rng: Array, num_samples: int) -> Array:
    """Draw ``num_samples`` actions per distribution: params ``(..., .)`` -> ``(..., N, action_dims)``."""
    per_sample = {k: v[..., None, :] for k, v in dist.items()}
    noise = signed_uniform(rng, dist["mean"].shape[:-1] + (num_samples, ActionLayout.of(dist).action_dims))
    return actions_from_noise(per_sample, noise)
