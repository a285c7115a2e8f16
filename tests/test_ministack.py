"""The ministack environment: spaces, determinism, rewards on hand-placed scenes."""

import numpy as np
import pytest
import gymnasium as gym

import robotime  # noqa: F401  (registers the environments)
from robotime.tasks.ministack.env import EPISODE_STEPS, MiniStackEnv
from robotime.tasks.ministack.scene import FINGER_MAX
from robotime.tasks.ministack.shapes import TEST_TRIPLETS

UP = np.array([1.0, 0.0, 0.0, 0.0])
FAR_GRIPPER = np.array([-0.12, -0.12, 0.22, 0.0])


def pose(xyz, quat=UP):
    return np.concatenate([xyz, quat])


def test_registered_and_spaces_match_observations():
    env = gym.make("robotime/MiniStack-v0", triplet="2", obs_mode="both", image_size=32)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert set(obs) == {"proprio", "previous_action", "objects", "object_sizes", "camera_left", "camera_right"}
    assert obs["camera_left"].shape == (32, 32, 3) and obs["camera_left"].dtype == np.uint8
    assert obs["camera_left"].std() > 5  # an actual picture, not a blank frame
    assert {"success", "sparse_reward", "shaped_reward"} <= set(info)


def test_vision_mode_hides_privileged_state_and_state_mode_renders_nothing():
    vision = MiniStackEnv(obs_mode="vision", image_size=24)
    assert set(vision.reset(seed=1)[0]) == {"proprio", "previous_action", "camera_left", "camera_right"}
    state = MiniStackEnv(obs_mode="state")
    state.reset(seed=1)
    state.step(np.zeros(5, np.float32))
    assert state._renderer is None


def test_fixed_length_episode_and_truncation():
    env = MiniStackEnv(triplet="4")
    env.reset(seed=3)
    for t in range(EPISODE_STEPS):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        assert truncated == (t == EPISODE_STEPS - 1)


def test_deterministic_under_a_seed():
    actions = np.random.default_rng(0).uniform(-1, 1, (40, 5)).astype(np.float32)
    actions[:, 4] = actions[:, 4] > 0
    runs = []
    for _ in range(2):
        env = MiniStackEnv(triplet="train")
        obs, _ = env.reset(seed=42)
        trace = [obs["objects"].copy()]
        for a in actions:
            obs, r, *_ = env.step(a)
            trace.append(np.concatenate([obs["proprio"], obs["objects"], [r]]))
        runs.append(trace)
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)
    other = MiniStackEnv(triplet="train").reset(seed=43)[0]
    assert not np.allclose(other["objects"], runs[0][0])


def test_train_and_heldout_draw_disjoint_shapes():
    env_t, env_h = MiniStackEnv(triplet="train"), MiniStackEnv(triplet="heldout")
    aspects = {"train": [], "heldout": []}
    for seed in range(10):
        for name, env in (("train", env_t), ("heldout", env_h)):
            env.reset(seed=seed)
            for shape in env.triplet.shapes:
                if shape.kind == "box":
                    aspects[name].append(shape.size[1] / shape.size[0])
    assert max(aspects["train"]) < min(aspects["heldout"])


@pytest.mark.parametrize("triplet", list(TEST_TRIPLETS))
def test_sparse_reward_is_one_for_red_resting_on_blue(triplet):
    env = MiniStackEnv(triplet=triplet)
    env.reset(seed=0)
    half = env.triplet.red.half_extents[2], env.triplet.blue.half_extents[2]
    stacked = [pose([0.0, 0.0, 2 * half[1] + half[0]]), pose([0.1, 0.1, 0.05]), pose([0.0, 0.0, half[1]])]
    _, info = env.set_state(stacked, gripper=FAR_GRIPPER, settle_steps=20)
    assert info["sparse_reward"] == 1.0 and info["success"]
    assert info["shaped_reward"] == 1.0


def _scene(env):
    t = env.triplet
    return t.red.half_extents[2], t.green.half_extents[2], t.blue.half_extents[2]


def test_sparse_reward_zero_for_red_on_green_or_floor():
    env = MiniStackEnv(triplet="5")
    env.reset(seed=0)
    r, g, b = _scene(env)
    on_green = [pose([0.0, 0.0, 2 * g + r]), pose([0.0, 0.0, g]), pose([0.1, 0.08, b])]
    _, info = env.set_state(on_green, gripper=FAR_GRIPPER, settle_steps=20)
    assert info["sparse_reward"] == 0.0
    on_floor_next_to_blue = [pose([0.045, 0.0, r]), pose([0.1, 0.1, g]), pose([0.0, 0.0, b])]
    _, info = env.set_state(on_floor_next_to_blue, gripper=FAR_GRIPPER, settle_steps=20)
    assert info["sparse_reward"] == 0.0


def test_sparse_reward_zero_while_the_gripper_holds_red_on_blue():
    env = MiniStackEnv(triplet="5")
    env.reset(seed=0)
    r, g, b = _scene(env)
    z_red = 2 * b + r
    held = [pose([0.0, 0.0, z_red]), pose([0.1, 0.1, g]), pose([0.0, 0.0, b])]
    _, info = env.set_state(held, gripper=np.array([0.0, 0.0, z_red - r + 0.005, 0.0]),
                            finger_gap=0.0, settle_steps=20)
    obs = env._observation(env.contacts())
    assert obs["proprio"][5] == 1.0  # the grasp flag sees red between the fingers
    assert info["sparse_reward"] == 0.0
    # open the fingers and lift away: now red rests on blue alone
    _, info = env.set_state(env.object_poses(), gripper=np.array([0.0, 0.0, 0.2, 0.0]),
                            finger_gap=FINGER_MAX, settle_steps=20)
    assert info["sparse_reward"] == 1.0


def test_bad_input_errors_name_the_problem():
    with pytest.raises(ValueError, match="triplet"):
        MiniStackEnv(triplet="7")
    with pytest.raises(ValueError, match="obs_mode"):
        MiniStackEnv(obs_mode="depth")
    env = MiniStackEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="5 finite floats"):
        env.step(np.zeros(3))


def test_yaw_features_are_the_half_turn_symmetric_angle_to_each_object():
    env = MiniStackEnv(triplet="1")
    env.reset(seed=0)
    r, g, b = _scene(env)
    yaws = np.array([0.5, -1.2, 2.0])
    poses = [np.concatenate([[0.05 * i, 0.0, h], [np.cos(y / 2), 0.0, 0.0, np.sin(y / 2)]])
             for i, (h, y) in enumerate(zip((r, g, b), yaws))]
    gripper_yaw = 0.3
    obs, _ = env.set_state(poses, gripper=np.array([0.0, 0.1, 0.2, gripper_yaw]))
    np.testing.assert_allclose(obs["proprio"][6:], [np.sin(2 * gripper_yaw), np.cos(2 * gripper_yaw)], atol=1e-3)
    turn = obs["objects"][30:].reshape(3, 2)
    expected = np.stack([np.sin(2 * (yaws - gripper_yaw)), np.cos(2 * (yaws - gripper_yaw))], axis=-1)
    np.testing.assert_allclose(turn, expected, atol=1e-3)
    # a half turn of an object is the same grasp: the features do not change
    poses[0][3:] = [np.cos((yaws[0] + np.pi) / 2), 0.0, 0.0, np.sin((yaws[0] + np.pi) / 2)]
    obs_turned, _ = env.set_state(poses, gripper=np.array([0.0, 0.1, 0.2, gripper_yaw]))
    np.testing.assert_allclose(obs_turned["objects"][30:32], turn[0], atol=1e-3)
