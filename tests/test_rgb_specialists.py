"""The released RGB-stacking specialists, read without TensorFlow.

The key check evaluates each SavedModel's own graph node by node (tests/tf_graph.py)
and compares it with robotime's numpy forward pass. The tests that read the released
files skip where they are absent (``needs_released_files``); the messages for missing
files and a SavedModel of another architecture are checked in every clone.
"""

from pathlib import Path

import numpy as np
import pytest

from robotime.distributions import ActionDistribution
from robotime.teachers.registry import make_teacher
from robotime.teachers.rgb_stacking_specialists import (
    ENV_VAR, MOMA_TO_RELEASED, TRIPLETS, SpecialistArchitectureError, SpecialistTeacher,
    load_specialist, resolve_directory,
)
from robotime.teachers.savedmodel import Function, SavedModelError, read_functions
from tf_graph import GraphInterpreter

BESIDE_PROJECT = Path(__file__).resolve().parents[1].parent / "shared" / "teachers" / "rgb_stacking_mpo_state"
SHARED = resolve_directory()  # $ROBOTIME_RGB_TEACHERS, else the folder beside the project
needs_released_files = pytest.mark.skipif(
    not (SHARED / "rgb_test_triplet1" / "saved_model.pb").is_file(),
    reason=f"the released RGB-stacking specialists are not in {SHARED} (see robotime/teachers/rgb_stacking_specialists.py)",
)

# The step function's outputs, in order (names from the SavedModel's object graph).
STEP_OUTPUTS = ("action", "loc", "scale_diag", "vmin", "vmax", "logits", "log_prob", "critic", "counter")
# robotime runs the six observations as one batch, the graph one at a time, and the BLAS
# sums a batch's dot products in another order than a single row's (which order depends on
# the CPU). The two differ by float32 rounding: 4.8e-5 on a logit of 2.05 on CI's machine of
# 2026-12-18, where this test failed at 1e-5, while one wrong weight or op moves the outputs
# by orders of magnitude more.
FLOAT32_ROUNDING = dict(atol=1e-4, rtol=1e-5)


def _step_function(functions: dict[str, Function]) -> tuple[Function, list[str]]:
    """The pruned step function and the released observation name of each of its arguments,
    read from the function that calls it."""
    for caller in functions.values():
        for node in caller.nodes.values():
            callee = functions.get(node.attrs.get("f"))
            if callee is not None and callee.name.startswith("__inference_pruned_") and node.inputs:
                names = [caller.arg_attrs[caller.input_args.index(t)]["_user_specified_name"].decode()
                         for t in node.inputs]
                return callee, names
    raise AssertionError("no call of a pruned step function")


def _random_graph_inputs(fn: Function, rng: np.random.Generator, scale: float) -> list[np.ndarray]:
    """One observation (batch 1) per argument of the step function, in its dtypes and shapes."""
    feeds = []
    for attrs in fn.arg_attrs:
        shape = attrs["_output_shapes"][0]
        feeds.append(rng.normal(0.0, scale, shape).astype(np.float32))
    return feeds


@pytest.fixture(scope="module")
def teachers() -> dict[str, SpecialistTeacher]:
    return {t: SpecialistTeacher(t, directory=SHARED) for t in TRIPLETS}


@needs_released_files
@pytest.mark.parametrize("triplet", TRIPLETS)
def test_forward_pass_matches_the_graphs_own_operations(triplet, teachers):
    functions = read_functions(SHARED / f"rgb_test_triplet{triplet}" / "saved_model.pb")
    step, names = _step_function(functions)
    assert step.output_args[:1] == ("add_1",) and len(step.output_args) == len(STEP_OUTPUTS)
    teacher = teachers[triplet]
    rng = np.random.default_rng(int(triplet))
    graph = GraphInterpreter(step, seed=int(triplet))
    batch = [_random_graph_inputs(step, rng, scale) for scale in (0.3, 1.0, 1.0, 3.0, 10.0, 30.0)]
    for feeds in batch:  # grasp is uint8 in the graph, counter int64
        feeds[names.index("timestep/observation/gripper/grasp")] = rng.integers(0, 2, (1, 3)).astype(np.uint8)
        feeds[-1] = np.array([7], np.int64)

    obs = {}
    for key in teacher.weights.inputs:
        i = names.index("timestep/observation/" + key.released_name)
        obs[key.env_key] = np.concatenate([feeds[i].reshape(1, -1) for feeds in batch])
    dist = teacher(obs)

    for b, feeds in enumerate(batch):
        out = dict(zip(STEP_OUTPUTS, graph.run(dict(zip(step.input_args, feeds)), list(step.output_args))))
        np.testing.assert_allclose(dist.mean[b], out["loc"][0], **FLOAT32_ROUNDING)
        np.testing.assert_allclose(dist.std[b], out["scale_diag"][0], **FLOAT32_ROUNDING)
        np.testing.assert_allclose(dist.gripper_logits[b], out["logits"][0, 0], **FLOAT32_ROUNDING)
        assert (out["vmin"].item(), out["vmax"].item()) == (-1.0, 1.0) == teacher.weights.gripper_values
        assert out["counter"].item() == 8  # the state counts steps

        # The sampled action is built from these parameters: arm = loc + scale * noise, the
        # gripper value -1 + 2 * class, all times the action bounds.
        noise = next(v[0] for k, v in graph.values.items() if k.endswith("stateless_random_normal"))[:, 0]
        grip_class = next(v[0] for k, v in graph.values.items() if k.endswith("StatelessMultinomial")).item()
        sample = np.append(out["loc"][0] + out["scale_diag"][0] * noise, -1.0 + 2.0 * grip_class)
        np.testing.assert_allclose(out["action"][0], sample * teacher.weights.action_max, rtol=1e-5, atol=1e-5)
        # The graph's log-density of that sample is robotime's, less log 2: it treats the gripper
        # value as the class scaled by 2 and subtracts the scaling's log-Jacobian.
        robotime_action = np.append(sample[:4], grip_class)[None].astype(np.float32)
        np.testing.assert_allclose(dist[b:b + 1].log_prob(robotime_action) - np.log(2.0), out["log_prob"],
                                   rtol=1e-4, atol=1e-4)
        assert np.all(np.isfinite(out["critic"]))


@needs_released_files
def test_graph_facts(teachers):
    w = teachers["1"].weights
    released = [k.released_name for k in w.inputs]
    assert released == sorted(released) == sorted(MOMA_TO_RELEASED.values())
    assert sum(k.size for k in w.inputs) == 292 == w.input_w.shape[0]
    assert {k.env_key: k.shape for k in w.inputs}["previous_action"] == (2, 8)  # 7 joint commands + gripper
    assert [hw.shape for hw, _ in w.hidden] == [(256, 256), (256, 256)]
    assert np.isclose(w.norm_eps, 1e-5) and w.std_multiplier == 1.0 and np.isclose(w.min_std, 1e-4)
    np.testing.assert_allclose(w.action_max, [0.07, 0.07, 0.07, 1.0, 255.0], rtol=1e-6)


def _env_obs(teacher: SpecialistTeacher, batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    obs = {k.env_key: rng.normal(size=(batch, k.size)).astype(np.float32) for k in teacher.weights.inputs}
    obs["gripper_grasp"] = rng.integers(0, 2, (batch, 3)).astype(np.uint8)
    return obs


@needs_released_files
def test_teacher_returns_a_valid_batched_distribution(teachers):
    teacher = teachers["3"]
    obs = _env_obs(teacher, 32)
    dist = teacher(obs)
    assert isinstance(dist, ActionDistribution)
    assert dist.mean.shape == dist.std.shape == (32, 4) and dist.gripper_logits.shape == (32, 2)
    assert all(np.all(np.isfinite(p)) for p in dist.params().values()) and np.all(dist.std > 0)
    assert np.all(np.abs(dist.mean) <= 1.0)
    single = teacher({k: v[5:6] for k, v in obs.items()})
    np.testing.assert_allclose(single.mean[0], dist.mean[5], atol=1e-5)  # float32 matmul order
    as_float = teacher({**obs, "gripper_grasp": obs["gripper_grasp"].astype(np.float64)})
    np.testing.assert_array_equal(as_float.gripper_logits, dist.gripper_logits)
    stacked = teacher({**obs, "previous_action": obs["previous_action"].reshape(32, 2, 8)})
    np.testing.assert_array_equal(stacked.mean, dist.mean)


@needs_released_files
def test_registry_makes_the_specialist_and_keeps_ministack(monkeypatch):
    monkeypatch.setenv(ENV_VAR, str(SHARED))
    teacher = make_teacher("rgb-stacking", "mastery", "2")
    assert isinstance(teacher, SpecialistTeacher) and teacher.path.name == "rgb_test_triplet2"
    for triplet in ("2", "train"):  # the generalization teacher is triplet 5's specialist everywhere
        assert make_teacher("rgb-stacking", "generalization", triplet).path.name == "rgb_test_triplet5"
    with pytest.raises(ValueError, match="no released RGB-stacking specialist for triplet 'train'"):
        make_teacher("rgb-stacking", "mastery", "train")
    assert make_teacher("ministack", "mastery", "1").name == "mastery"


@needs_released_files
def test_directory_resolution(monkeypatch, tmp_path):
    monkeypatch.delenv(ENV_VAR, raising=False)
    assert resolve_directory() == BESIDE_PROJECT
    monkeypatch.setenv(ENV_VAR, str(tmp_path))
    assert resolve_directory() == tmp_path
    assert resolve_directory(SHARED) == SHARED
    (tmp_path / "mpo_state_rgb_test_triplet4").symlink_to(SHARED / "rgb_test_triplet4")
    assert SpecialistTeacher("4").path.name == "mpo_state_rgb_test_triplet4"  # the repository's folder name


def test_missing_files_say_where_the_specialists_come_from(tmp_path):
    with pytest.raises(FileNotFoundError, match=f"assets/saved_models.*{ENV_VAR}"):
        SpecialistTeacher("1", directory=tmp_path / "absent")
    with pytest.raises(FileNotFoundError, match="rgb_test_triplet1"):
        SpecialistTeacher("1", directory=tmp_path)
    with pytest.raises(FileNotFoundError, match="saved_model.pb"):
        load_specialist(tmp_path)
    with pytest.raises(ValueError, match=r"triplet '6'.*'1', '2', '3', '4', '5'"):
        SpecialistTeacher("6", directory=tmp_path)


@pytest.mark.parametrize("content", [b"not a protocol buffer \xff\xff\xff\xff",
                                     pytest.param("truncated", marks=needs_released_files)])  # half the real one
def test_corrupt_saved_model(tmp_path, content):
    folder = tmp_path / "rgb_test_triplet1"
    folder.mkdir()
    if content == "truncated":
        real = (SHARED / "rgb_test_triplet1" / "saved_model.pb").read_bytes()
        content = real[: len(real) // 2]
    (folder / "saved_model.pb").write_bytes(content)
    with pytest.raises(SavedModelError, match="not a readable TensorFlow SavedModel"):
        SpecialistTeacher("1", directory=tmp_path)


def test_other_saved_model_is_an_unexpected_architecture(tmp_path):
    (tmp_path / "saved_model.pb").write_bytes(b"\x12\x02\x12\x00")  # a MetaGraphDef with an empty graph
    with pytest.raises(SpecialistArchitectureError, match="architecture"):
        load_specialist(tmp_path)


@needs_released_files
def test_observation_errors(teachers):
    teacher = teachers["1"]
    obs = _env_obs(teacher, 4)
    with pytest.raises(ValueError, match=r"\['wrist_force', 'wrist_torque'\].*obs_mode='state' or 'both'"):
        teacher({k: v for k, v in obs.items() if not k.startswith("wrist")})
    with pytest.raises(ValueError, match=r"'previous_action'.*has 10 values.*expects 16"):
        teacher({**obs, "previous_action": np.zeros((4, 10), np.float32)})
    with pytest.raises(ValueError, match="batch"):
        teacher({**obs, "wrist_force": np.zeros(9, np.float32)})
