"""DeepMind's released RGB-stacking specialists as robotime teachers, without TensorFlow.

The ``rgb_stacking`` repository publishes one state-based MPO policy per test triplet
(``assets/saved_models/mpo_state_rgb_test_triplet{1..5}``) as a TensorFlow SavedModel
whose weights are frozen as constants in the graph. ``load_specialist`` reads the
actor's weights and its input layout from that graph (``robotime.teachers.savedmodel``)
and the forward pass below re-implements the actor in numpy:

  292 inputs -> Linear(256) -> LayerNorm -> tanh -> [Linear(256) -> ELU] x 2
    arm head     Linear(8):  mean = tanh(first 4), std = softplus(last 4) * 1 + 1e-4
    gripper head Linear(2):  logits over the gripper values (-1, +1)

The policy's action u in [-1, 1]^5 is what robotime calls an action (arm in [-1, 1]
units, then the gripper): the graph rescales it as u * max with max = (0.07, 0.07,
0.07, 1.0, 255) (m/s, m/s, m/s, rad/s, gripper command), the environment's job here.
Gripper value -1 (open) is robotime's class 0 and +1 (close) class 1.

Inputs are the environment's STATE_ONLY observations, frame-stacked newest first and
concatenated in the graph's order (alphabetical in the released names). The graph's
placeholders carry older MoMa names (``MOMA_TO_RELEASED``); robotime's environment key
for a released name replaces every "/" with "_", except ``action/environment`` (the
command last sent to the 7 arm joints, in rad/s, and to the gripper, +-255), which
robotime calls ``previous_action``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robotime.distributions import ARM_DIMS, GRIPPER_CLASSES, ActionDistribution
from robotime.teachers.savedmodel import Function, Node, read_functions

TRIPLETS = ("1", "2", "3", "4", "5")
ENV_VAR = "ROBOTIME_RGB_TEACHERS"
SOURCE = (
    "The state-based specialists are published in DeepMind's rgb_stacking repository "
    "(github.com/google-deepmind/rgb_stacking, folder assets/saved_models/, one folder "
    "mpo_state_rgb_test_triplet{k} per triplet). Point robotime at the folder that holds "
    f"them with SpecialistTeacher(triplet, directory=...) or the environment variable {ENV_VAR}."
)

# Observation names inside the graph (MoMa sensor names) -> names in the released environment.
MOMA_TO_RELEASED = {
    "robot0_previous_action": "action/environment",
    "robot0_gripper_grasp": "gripper/grasp",
    "robot0_gripper_pos": "gripper/joints/angle",
    "robot0_gripper_vel": "gripper/joints/velocity",
    "rgb_object_blue_pose": "rgb30_blue/abs_pose",
    "blue_to_pinch": "rgb30_blue/to_pinch",
    "rgb_object_green_pose": "rgb30_green/abs_pose",
    "green_to_pinch": "rgb30_green/to_pinch",
    "rgb_object_red_pose": "rgb30_red/abs_pose",
    "red_to_pinch": "rgb30_red/to_pinch",
    "robot0_arm_joint_pos": "sawyer/joints/angle",
    "robot0_arm_joint_torques": "sawyer/joints/torque",
    "robot0_arm_joint_vel": "sawyer/joints/velocity",
    "robot0_tcp_pose": "sawyer/pinch/pose",
    "robot0_wrist_site_pose": "sawyer/tcp/pose",
    "robot0_wrist_site_vel_world": "sawyer/tcp/velocity",
    "robot0_wrist_force": "wrist/force",
    "robot0_wrist_torque": "wrist/torque",
}
RELEASED_TO_MOMA = {v: k for k, v in MOMA_TO_RELEASED.items()}
OBSERVATION_PREFIX = "timestep/observation/"  # how the SavedModel's step function names its inputs

WEIGHTS = "mpo/online/"
INPUT_LAYER = WEIGHTS + "actor_input_normalizer/InputNormalizer/"
HIDDEN_LAYER = WEIGHTS + "actor_mlp/mlp/linear_{}/"
ARM_HEAD = WEIGHTS + "actor_distro/JointGaussianLastDiscreteValued_Gaussian/params/"
GRIPPER_HEAD = WEIGHTS + "actor_distro/JointGaussianLastDiscreteValued_DiscreteValued/params/"


def env_key(released_name: str) -> str:
    """robotime's observation key for a released observation name."""
    return "previous_action" if released_name == "action/environment" else released_name.replace("/", "_")


@dataclass(frozen=True)
class InputKey:
    """One observation the actor reads: its names and its per-step shape (frames first)."""

    graph_name: str
    released_name: str
    env_key: str
    shape: tuple[int, ...]

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))


@dataclass(frozen=True)
class SpecialistWeights:
    """The actor of one specialist, as read from its graph (float32 arrays)."""

    inputs: tuple[InputKey, ...]  # in the order they are concatenated
    input_w: np.ndarray
    input_b: np.ndarray
    norm_gamma: np.ndarray
    norm_beta: np.ndarray
    norm_eps: float
    hidden: tuple[tuple[np.ndarray, np.ndarray], ...]  # (w, b) of each ELU layer
    arm_w: np.ndarray
    arm_b: np.ndarray
    std_multiplier: float
    min_std: float
    gripper_w: np.ndarray
    gripper_b: np.ndarray
    gripper_values: tuple[float, float]  # the action value of each gripper class
    action_max: np.ndarray  # u in [-1, 1]^5 -> u * action_max in environment units


class SpecialistArchitectureError(ValueError):
    """The SavedModel is readable but is not the state-based specialist this module knows."""


def _unexpected(path: Path, what: str) -> SpecialistArchitectureError:
    return SpecialistArchitectureError(
        f"{path} does not have the architecture of a released state-based RGB-stacking "
        f"specialist (mpo_state_rgb_test_triplet*): {what}"
    )


def _source_name(tensor: str) -> str:
    """The node (or function argument) a tensor reference like ``node:output:0`` names."""
    return tensor.lstrip("^").split(":")[0]


def _actor_function(functions: dict[str, Function], path: Path) -> Function:
    for fn in functions.values():
        if fn.name.startswith("__inference_pruned_") and INPUT_LAYER + "linear/w" in fn.nodes:
            return fn
    raise _unexpected(path, f"no __inference_pruned_* graph function holds the constant {INPUT_LAYER}linear/w")


def _const(fn: Function, name: str, path: Path) -> np.ndarray:
    node = fn.nodes.get(name)
    if node is None or node.op != "Const":
        raise _unexpected(path, f"no constant {name}")
    return np.asarray(node.attrs["value"])


def _const_input(fn: Function, node_name: str, index: int, path: Path) -> np.ndarray:
    """The constant feeding input ``index`` of a node, through Identity and BroadcastTo."""
    node = fn.nodes.get(node_name)
    if node is None or len(node.inputs) <= index:
        raise _unexpected(path, f"no node {node_name} with an input {index}")
    source = fn.nodes.get(_source_name(node.inputs[index]))
    while source is not None and source.op in ("Identity", "BroadcastTo"):
        source = fn.nodes.get(_source_name(source.inputs[0]))
    if source is None or source.op != "Const":
        raise _unexpected(path, f"input {index} of {node_name} is not a constant")
    return np.asarray(source.attrs["value"])


def _consumer_of(fn: Function, name: str, path: Path) -> Node:
    """The first node that reads the output of node ``name``."""
    for node in fn.nodes.values():
        if any(_source_name(t) == name for t in node.inputs):
            return node
    raise _unexpected(path, f"nothing reads {name}")


def _check_ops(fn: Function, scope: str, expected: dict[str, str], path: Path) -> None:
    for name, op in expected.items():
        node = fn.nodes.get(scope + name)
        if node is None or node.op != op:
            found = "missing" if node is None else node.op
            raise _unexpected(path, f"expected a {op} node {scope + name}, found {found}")


def _observation_names(functions: dict[str, Function], actor: Function, path: Path) -> list[str]:
    """Released observation names of the actor's arguments, from the function that calls it."""
    for caller in functions.values():
        for node in caller.nodes.values():
            if node.attrs.get("f") == actor.name and node.op.endswith("PartitionedCall") and node.inputs:
                if any(_source_name(t) not in caller.input_args for t in node.inputs):
                    break
                attrs = [caller.arg_attrs[caller.input_args.index(_source_name(t))] for t in node.inputs]
                return [a.get("_user_specified_name", b"").decode().removeprefix(OBSERVATION_PREFIX) for a in attrs]
    raise _unexpected(path, f"no graph function calls {actor.name} with named observations")


def _input_keys(functions: dict[str, Function], actor: Function, scope: str, path: Path) -> tuple[InputKey, ...]:
    """The observations concatenated into the actor's input, in order, traced from the
    concatenation back (through Reshape/Cast) to the function's arguments."""
    concat = actor.nodes.get(scope + "InputNormalizer/FlattenConcat/concat")
    if concat is None or concat.op != "ConcatV2":
        raise _unexpected(path, "no ConcatV2 node InputNormalizer/FlattenConcat/concat")
    released = _observation_names(functions, actor, path)
    placeholders = {n.name: n for n in actor.nodes.values() if n.op == "Placeholder"}
    keys = []
    for tensor in concat.inputs[:-1]:  # the last input is the axis
        source = _source_name(tensor)
        while source in actor.nodes and actor.nodes[source].op in ("Reshape", "Cast", "Identity"):
            source = _source_name(actor.nodes[source].inputs[0])
        if source not in actor.input_args:
            raise _unexpected(path, f"input {tensor} of the concatenation does not come from an argument")
        index = actor.input_args.index(source)
        shapes = actor.arg_attrs[index].get("_output_shapes")
        if not shapes or not shapes[0] or index >= len(released):
            raise _unexpected(path, f"argument {source} has no recorded shape or name")
        shape = tuple(shapes[0][1:])  # drop the batch axis
        name = released[index]
        graph_name = RELEASED_TO_MOMA.get(name)
        if graph_name not in placeholders or tuple(placeholders[graph_name].attrs["shape"]) != shape:
            raise _unexpected(path, f"observation {name!r} of shape {shape} has no matching MoMa placeholder")
        keys.append(InputKey(graph_name, name, env_key(name), shape))
    return tuple(keys)


def load_specialist(path: str | Path) -> SpecialistWeights:
    """Read one specialist's actor from its SavedModel folder (or its saved_model.pb)."""
    path = Path(path)
    pb = path if path.suffix == ".pb" else path / "saved_model.pb"
    if not pb.is_file():
        raise FileNotFoundError(f"no RGB-stacking specialist at {path}: {pb} does not exist. {SOURCE}")
    functions = read_functions(pb)
    actor = _actor_function(functions, pb)
    # The actor's operations live under the scope of the node that reads its first weight.
    scope = _consumer_of(actor, INPUT_LAYER + "linear/w", pb).name.split("InputNormalizer/")[0]

    hidden = []
    while HIDDEN_LAYER.format(len(hidden)) + "w" in actor.nodes:
        layer = HIDDEN_LAYER.format(len(hidden))
        hidden.append((_const(actor, layer + "w", pb), _const(actor, layer + "b", pb)))
    elus = {("mlp/Elu" if i == 0 else f"mlp/Elu_{i}"): "Elu" for i in range(len(hidden))}
    gaussian = "JointGaussianLastDiscreteValued/JointGaussianLastDiscreteValued_Gaussian/"
    discrete = "JointGaussianLastDiscreteValued/JointGaussianLastDiscreteValued_DiscreteValued/"
    _check_ops(actor, scope, {"InputNormalizer/layer_norm/batchnorm/Rsqrt": "Rsqrt", "InputNormalizer/Tanh": "Tanh",
                              **elus, gaussian + "Tanh": "Tanh", gaussian + "Softplus": "Softplus"}, pb)

    weights = SpecialistWeights(
        inputs=_input_keys(functions, actor, scope, pb),
        input_w=_const(actor, INPUT_LAYER + "linear/w", pb),
        input_b=_const(actor, INPUT_LAYER + "linear/b", pb),
        norm_gamma=_const(actor, INPUT_LAYER + "layer_norm/gamma", pb),
        norm_beta=_const(actor, INPUT_LAYER + "layer_norm/beta", pb),
        norm_eps=float(_const_input(actor, scope + "InputNormalizer/layer_norm/batchnorm/add", 1, pb)),
        hidden=tuple(hidden),
        arm_w=_const(actor, ARM_HEAD + "w", pb),
        arm_b=_const(actor, ARM_HEAD + "b", pb),
        std_multiplier=float(_const_input(actor, scope + gaussian + "mul", 1, pb)),
        min_std=float(_const_input(actor, scope + gaussian + "add", 1, pb)),
        gripper_w=_const(actor, GRIPPER_HEAD + "w", pb),
        gripper_b=_const(actor, GRIPPER_HEAD + "b", pb),
        gripper_values=(float(_const_input(actor, scope + discrete + "BroadcastTo", 0, pb)),
                        float(_const_input(actor, scope + discrete + "BroadcastTo_1", 0, pb))),
        action_max=_const_input(actor, "sub", 0, pb).astype(np.float32),
    )
    _check_shapes(weights, pb)
    if not np.allclose(_const_input(actor, "sub", 1, pb), -weights.action_max):
        raise _unexpected(pb, "the action bounds are not symmetric")
    return weights


def _check_shapes(w: SpecialistWeights, path: Path) -> None:
    n_in = sum(k.size for k in w.inputs)
    width = w.input_w.shape[1] if w.input_w.ndim == 2 else -1
    expected = {
        "input layer": (w.input_w.shape, (n_in, width)),
        "layer norm": (w.norm_gamma.shape + w.norm_beta.shape, (width, width)),
        **{f"hidden layer {i}": (hw.shape, (width, width)) for i, (hw, _) in enumerate(w.hidden)},
        "arm head": (w.arm_w.shape, (width, 2 * ARM_DIMS)),
        "gripper head": (w.gripper_w.shape, (width, GRIPPER_CLASSES)),
        "action bounds": (w.action_max.shape, (ARM_DIMS + 1,)),
    }
    for what, (got, want) in expected.items():
        if got != want:
            raise _unexpected(path, f"{what} has shape {got}, expected {want}")
    if w.gripper_values != (-1.0, 1.0):
        raise _unexpected(path, f"gripper values {w.gripper_values}, expected (-1, 1)")


def observation_vector(weights: SpecialistWeights, obs: dict[str, np.ndarray]) -> np.ndarray:
    """The actor's input (B, 292) from robotime's batched, frame-stacked observations."""
    missing = [k.env_key for k in weights.inputs if k.env_key not in obs]
    if missing:
        raise ValueError(
            f"the RGB-stacking specialist needs the state observations {missing}; "
            "make the environment with obs_mode='state' or 'both'"
        )
    batch = np.shape(obs[weights.inputs[0].env_key])[:1]
    parts = []
    for key in weights.inputs:
        value = np.asarray(obs[key.env_key], dtype=np.float32)  # gripper/grasp may come as uint8
        if value.shape[:1] != batch:
            raise ValueError(
                f"observation {key.env_key!r} has shape {value.shape}; the teacher takes batched "
                f"observations with a leading batch axis of {batch[0] if batch else '(none)'}"
            )
        value = value.reshape(value.shape[0], -1)
        if value.shape[1] != key.size:
            raise ValueError(
                f"observation {key.env_key!r} ({key.released_name}) has {value.shape[1]} values per step; "
                f"the specialist expects {key.size} (frames x values {key.shape})"
            )
        parts.append(value)
    return np.concatenate(parts, axis=1)


def actor_params(w: SpecialistWeights, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(arm mean, arm std, gripper logits) for a batch of actor inputs (B, 292)."""
    h = x.astype(np.float32) @ w.input_w + w.input_b
    mu = h.mean(axis=-1, keepdims=True)
    var = np.square(h - mu).mean(axis=-1, keepdims=True)
    h = np.tanh((h - mu) / np.sqrt(var + w.norm_eps) * w.norm_gamma + w.norm_beta)
    for hw, hb in w.hidden:
        z = h @ hw + hb
        h = np.where(z > 0, z, np.expm1(np.minimum(z, 0)))
    arm = h @ w.arm_w + w.arm_b
    mean = np.tanh(arm[:, :ARM_DIMS])
    std = np.logaddexp(0, arm[:, ARM_DIMS:]) * w.std_multiplier + w.min_std
    logits = h @ w.gripper_w + w.gripper_b
    return mean.astype(np.float32), std.astype(np.float32), logits.astype(np.float32)


def resolve_directory(directory: str | Path | None = None) -> Path:
    """Where the specialists live: the argument, else $ROBOTIME_RGB_TEACHERS, else the
    shared teacher folder beside the project (``<project>/../shared/teachers/...``)."""
    if directory is not None:
        return Path(directory)
    if os.environ.get(ENV_VAR):
        return Path(os.environ[ENV_VAR])
    project_root = Path(__file__).resolve().parents[2]
    return project_root.parent / "shared" / "teachers" / "rgb_stacking_mpo_state"


def specialist_path(triplet: str, directory: str | Path | None = None) -> Path:
    """A triplet's SavedModel folder, named as robotime's shared copy or as the repository names it."""
    triplet = str(triplet)
    if triplet not in TRIPLETS:
        raise ValueError(f"no released RGB-stacking specialist for triplet {triplet!r}; choose one of {TRIPLETS}")
    root = resolve_directory(directory)
    if not root.is_dir():
        raise FileNotFoundError(f"the RGB-stacking specialist folder {root} does not exist. {SOURCE}")
    names = (f"rgb_test_triplet{triplet}", f"mpo_state_rgb_test_triplet{triplet}")
    for name in names:
        if (root / name).is_dir():
            return root / name
    raise FileNotFoundError(f"{root} holds no folder {' or '.join(names)}. {SOURCE}")


class SpecialistTeacher:
    """A released RGB-stacking specialist: batched observations -> ``ActionDistribution``."""

    def __init__(self, triplet: str, directory: str | Path | None = None):
        self.triplet = str(triplet)
        self.path = specialist_path(self.triplet, directory)
        self.weights = load_specialist(self.path)
        self.needs_keys = tuple(k.env_key for k in self.weights.inputs)

    def __call__(self, obs: dict[str, np.ndarray]) -> ActionDistribution:
        mean, std, logits = actor_params(self.weights, observation_vector(self.weights, obs))
        return ActionDistribution(mean, std, logits)

