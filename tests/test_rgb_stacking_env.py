"""The RGB-stacking environment: observation spec, frame stacking, actions, the sparse
reward on hand-placed scenes, agreement with a composer/MoMa assembly of the released
task, rendering, running without GL, registration."""

import os
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest

import robotime  # noqa: F401  (registers the environments)
from robotime.tasks import registry
from robotime.tasks.rgb_stacking import rewards
from robotime.tasks.rgb_stacking.constants import GRIPPER_CLOSE, GRIPPER_OPEN
from robotime.tasks.rgb_stacking.env import (
    PROPRIO_KEYS, STATE_DIMS, STATE_KEYS, RGBStackingEnv, stack_depth, state_vector,
)

UP = [1.0, 0.0, 0.0, 0.0]
FAR_TCP = (0.6, 0.0, 0.35, 0.0)
FLOOR_TOP = 0.0498  # the basket floor's surface
OPEN = np.array([0, 0, 0, 0, 0], np.float32)


@pytest.fixture(scope="module")
def env():
    env = RGBStackingEnv(triplet="1")
    env.reset(seed=0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def rest(env):
    """Red, green, blue resting upright apart on the basket floor (3 x 7)."""
    poses = np.array([[0.55, 0.05, 0.12, *UP], [0.65, 0.08, 0.12, *UP], [0.62, -0.05, 0.12, *UP]])
    env.set_state(poses, tcp_pose=FAR_TCP, settle_steps=2000)
    return _poses(env)


def _poses(env):
    return np.stack([np.concatenate(p.get_pose(env.scene.physics)) for p in env.scene.props])


def _red_on_blue(rest):
    """Red dropped 3 mm above blue's top (heights from the resting poses)."""
    poses = rest.copy()
    blue = rest[2]
    poses[0, :3] = [blue[0], blue[1], blue[2] + (blue[2] - FLOOR_TOP) + (rest[0, 2] - FLOOR_TOP) + 0.003]
    poses[0, 3:] = UP
    return poses


# -- observations ------------------------------------------------------------------
def test_state_observation_spec(env):
    obs, info = env.reset(seed=0)
    expected = {key for key, _ in STATE_KEYS.values()} | {"proprio"}
    assert set(obs) == expected == set(env.observation_space.spaces)
    assert list(obs) == list(env.observation_space.spaces)
    assert env.observation_space.contains(obs)
    for name, (key, per_frame) in STATE_KEYS.items():
        assert obs[key].dtype == np.float32 and obs[key].shape == (per_frame * stack_depth(name),), key
    assert obs["previous_action"].shape == (16,)  # 2 frames of 7 joint velocities + the gripper command
    assert obs["gripper_grasp"].shape == (3,) and obs["rgb30_red_abs_pose"].shape == (21,)
    assert obs["proprio"].shape == (66,) and obs["proprio"].dtype == np.float32
    assert STATE_DIMS == 292 and state_vector(obs).shape == (292,)
    assert sum(obs[k].size for k, _ in STATE_KEYS.values()) == 292
    assert {"sparse_reward", "shaped_reward", "success", "triplet", "object_ids"} <= set(info)
    assert info["triplet"] == "1" and info["object_ids"] == ("r3", "s0", "b2")


def test_spaces_per_mode():
    state_keys = {key for key, _ in STATE_KEYS.values()}
    cameras = {"basket_front_left", "basket_front_right"}
    vision = RGBStackingEnv(obs_mode="vision", image_size=64).observation_space
    assert set(vision) == cameras | {"proprio", "previous_action"}
    assert vision["basket_front_left"].shape == (64, 64, 3) and vision["basket_front_left"].dtype == np.uint8
    assert set(RGBStackingEnv(obs_mode="both").observation_space) == state_keys | cameras | {"proprio"}
    assert list(vision) == sorted(vision)  # a stable order


def _frames(obs, released_name):
    key, n = STATE_KEYS[released_name]
    return obs[key].reshape(stack_depth(released_name), n)


def test_frame_stacking_newest_first(env):
    obs0, _ = env.reset(seed=1)
    for name in STATE_KEYS:  # at reset every frame repeats the first observation
        frames = _frames(obs0, name)
        assert np.array_equal(frames, np.broadcast_to(frames[0], frames.shape)), name
    # The reset ends with the released no-op step: gripper open, zero Cartesian velocity.
    assert _frames(obs0, "action/environment")[0, 7] == GRIPPER_OPEN
    obs1, *_ = env.step(np.array([0.5, -0.5, 0.3, 0.2, 1.0], np.float32))
    for name in STATE_KEYS:
        assert np.array_equal(_frames(obs1, name)[1], _frames(obs0, name)[0]), name
    action = _frames(obs1, "action/environment")[0]
    arm_ctrl = env.scene.physics.bind(env.scene.arm.actuators).ctrl  # joint velocities sent
    np.testing.assert_allclose(action[:7], arm_ctrl, rtol=1e-6, atol=1e-7)
    assert action[7] == GRIPPER_CLOSE
    assert not np.array_equal(_frames(obs1, "sawyer/pinch/pose")[0], _frames(obs0, "sawyer/pinch/pose")[0])
    proprio = np.concatenate([obs1[STATE_KEYS[k][0]] for k in PROPRIO_KEYS])
    np.testing.assert_array_equal(obs1["proprio"], proprio)
    # to_pinch is the object's pose minus the pinch pose, entry by entry
    np.testing.assert_allclose(_frames(obs1, "rgb30_red/to_pinch")[0],
                               _frames(obs1, "rgb30_red/abs_pose")[0] - _frames(obs1, "sawyer/pinch/pose")[0])


def test_deterministic_reset_and_arm_clipping(env):
    first, _ = env.reset(seed=7)
    big, *_ = env.step(np.array([5.0, -3.0, 2.0, -9.0, 0.0], np.float32))
    again, _ = env.reset(seed=7)
    clipped, *_ = env.step(np.array([1.0, -1.0, 1.0, -1.0, 0.0], np.float32))
    for key in first:
        np.testing.assert_array_equal(first[key], again[key])
        np.testing.assert_array_equal(big[key], clipped[key])
    other, _ = env.reset(seed=8)
    assert not np.array_equal(other["rgb30_red_abs_pose"], first["rgb30_red_abs_pose"])


def test_gripper_command_is_a_class(env):
    env.reset(seed=2)
    for value, command in ((0.49, GRIPPER_OPEN), (0.5, GRIPPER_CLOSE), (0.0, GRIPPER_OPEN), (1.0, GRIPPER_CLOSE)):
        obs, *_ = env.step(np.array([0, 0, 0, 0, value], np.float32))
        assert obs["previous_action"][7] == command


def test_bad_actions_and_arguments(env):
    for bad in (np.zeros(4), np.zeros(6), np.array([0, 0, np.nan, 0, 1.0])):
        with pytest.raises(ValueError, match="5 finite floats"):
            env.step(bad)
    for kwargs, choices in ((dict(triplet="6"), "heldout"), (dict(obs_mode="pixels"), "vision"),
                            (dict(reward="dense"), "shaped"), (dict(floor_check="table"), "basket")):
        with pytest.raises(ValueError, match=choices):
            RGBStackingEnv(**kwargs)


def test_truncation_and_shaped_reward_in_info(env):
    env.reset(seed=3)
    env.episode_steps = 3
    try:
        for t in range(3):
            obs, reward, terminated, truncated, info = env.step(OPEN)
            assert not terminated and truncated == (t == 2)
            assert reward == info["sparse_reward"] and 0.0 <= info["shaped_reward"] <= 1.0
            frame = {name: _frames(obs, name)[0] for name in STATE_KEYS}
            assert info["shaped_reward"] == pytest.approx(rewards.shaped_reward(frame))
    finally:
        env.episode_steps = 400


def test_random_triplets_drawn_from_the_seed():
    from dm_robotics.manipulation.props.rgb_objects import rgb_object

    train, heldout = RGBStackingEnv(triplet="train"), RGBStackingEnv(triplet="heldout")
    a = train.draw_object_ids(np.random.default_rng(0))
    assert a == train.draw_object_ids(np.random.default_rng(0))
    assert set(a) <= set(rgb_object.RGB_OBJECTS_TRAIN_SET)
    assert len({train.draw_object_ids(np.random.default_rng(s)) for s in range(5)}) > 1
    assert set(heldout.draw_object_ids(np.random.default_rng(0))) <= set(rgb_object.RGB_OBJECTS_HELDOUT_SET)


# -- rewards -----------------------------------------------------------------------
def test_sparse_reward_on_placed_scenes(env, rest):
    on_blue = _red_on_blue(rest)
    _, info = env.set_state(on_blue, tcp_pose=FAR_TCP, settle_steps=1000)
    assert info["sparse_reward"] == 1.0 and info["success"]
    stacked = _poses(env)

    beside = stacked.copy()
    beside[0, :3] = [rest[2, 0] + 0.08, rest[2, 1], rest[0, 2]]
    _, info = env.set_state(beside, settle_steps=500)
    assert info["sparse_reward"] == 0.0 and frozenset((rewards.RED, rewards.BLUE)) not in env.contact_pairs()

    above = stacked.copy()
    above[0, 2] += 0.05  # aligned and higher, but in the air
    _, info = env.set_state(above)
    assert info["sparse_reward"] == 0.0

    # Stacked, but a finger of the open gripper touches red.
    red = stacked[0, :3]
    _, info = env.set_state(stacked, tcp_pose=(red[0], red[1] + 0.03, red[2], 0.0))
    pairs = env.contact_pairs()
    assert frozenset((rewards.RED, rewards.ROBOT)) in pairs and frozenset((rewards.RED, rewards.BLUE)) in pairs
    assert info["sparse_reward"] == 0.0


def test_floor_check_switch(env, rest):
    """Red touching blue and the basket floor (constructed overlapping, not settled)
    counts in the released check (which looks for a geom named ``ground``) but not in
    the ``basket`` check."""
    poses = rest.copy()
    poses[2, 2] = 0.06  # blue sunk 1 cm into the floor
    poses[0, :3] = [rest[2, 0] + 0.03, rest[2, 1], 0.06 + 0.022]
    poses[0, 3:] = UP
    _, info = env.set_state(poses, tcp_pose=FAR_TCP)
    assert info["sparse_reward"] == 1.0
    basket = RGBStackingEnv(triplet="1", floor_check="basket")
    try:
        basket.reset(seed=0)
        _, info = basket.set_state(poses, tcp_pose=FAR_TCP)
        assert frozenset((rewards.RED, rewards.FLOOR)) in basket.contact_pairs()
        assert info["sparse_reward"] == 0.0
    finally:
        basket.close()


def test_reward_functions():
    labels = rewards.geom_labels(["ground", "base/basket_base_surface_CollisionGeom", "rgb_object_red/x",
                                  "rgb_object_blue/y", "robot0/l6"], "released")
    assert list(labels) == [rewards.FLOOR, rewards.NONE, rewards.RED, rewards.BLUE, rewards.ROBOT]
    assert rewards.geom_labels(["base/basket_base_surface_CollisionGeom"], "basket")[0] == rewards.FLOOR
    red, blue = np.array([0.6, 0.0, 0.12]), np.array([0.62, 0.01, 0.07])
    stack = {frozenset((rewards.RED, rewards.BLUE))}
    assert rewards.sparse_reward(red, blue, stack) == 1.0
    assert rewards.sparse_reward(red, blue, stack | {frozenset((rewards.RED, rewards.FLOOR))}) == 0.0
    assert rewards.sparse_reward(red, blue + [0.06, 0, 0], stack) == 0.0
    assert rewards.sparse_reward(blue + [0, 0, 0.01], blue, stack) == 0.0

    def obs(pinch, red, blue, finger=0.0, grasp=1.0):
        return {"sawyer/pinch/pose": np.array([*pinch, *UP]), "rgb30_red/abs_pose": np.array([*red, *UP]),
                "rgb30_blue/abs_pose": np.array([*blue, *UP]), "gripper/joints/angle": np.array([finger]),
                "gripper/grasp": np.array([grasp])}

    blue = [0.6, 0.0, 0.07]
    far = rewards.shaped_reward(obs([0.6, 0.1, 0.4], [0.55, 0.0, 0.07], blue))
    reached = rewards.shaped_reward(obs([0.55, 0.0, 0.07], [0.55, 0.0, 0.07], blue, finger=255, grasp=2))
    lifted = rewards.shaped_reward(obs([0.55, 0.0, 0.2], [0.55, 0.0, 0.2], blue, finger=255, grasp=2))
    left = rewards.shaped_reward(obs([0.6, 0.0, 0.21], [0.6, 0.0, 0.11], blue))
    assert 0.0 < far < 0.2 <= reached <= 0.4 < lifted <= 0.6 and left == 1.0


# -- fidelity ----------------------------------------------------------------------
MOMA_NAMES = {  # released observation name -> MoMa sensor observation
    "gripper/grasp": "robot0_gripper_grasp", "gripper/joints/angle": "robot0_gripper_pos",
    "gripper/joints/velocity": "robot0_gripper_vel", "sawyer/joints/angle": "robot0_arm_joint_pos",
    "sawyer/joints/torque": "robot0_arm_joint_torques", "sawyer/joints/velocity": "robot0_arm_joint_vel",
    "sawyer/pinch/pose": "robot0_tcp_pose", "sawyer/tcp/pose": "robot0_wrist_site_pose",
    "sawyer/tcp/velocity": "robot0_wrist_site_vel_world", "wrist/force": "robot0_wrist_force",
    "wrist/torque": "robot0_wrist_torque",
    **{f"rgb30_{c}/abs_pose": f"rgb_object_{c}_pose" for c in ("red", "green", "blue")},
}


def _composer_task(object_ids, seed):
    """The released task assembled the standard MoMa way: a composer environment over a
    BaseTask, with the entities' Python hooks, composer's observation buffers and MoMa's
    initializers. Returns the environment and the arm and gripper effectors."""
    from dm_control import composer
    from dm_control.composer.variation import distributions, rotations
    from dm_robotics.geometry import pose_distribution
    from dm_robotics.manipulation.standard_cell import rgb_basket
    from dm_robotics.moma import base_task, entity_initializer
    from dm_robotics.moma import robot as moma_robot
    from dm_robotics.moma.effectors import default_gripper_effector, min_max_effector
    from dm_robotics.moma.models.arenas import empty
    from dm_robotics.moma.models.end_effectors.robot_hands import robotiq_2f85
    from dm_robotics.moma.models.end_effectors.wrist_sensors import robotiq_fts300
    from dm_robotics.moma.models.robots.robot_arms import sawyer, sawyer_constants
    from dm_robotics.moma.sensors import (
        action_sensor, prop_pose_sensor, robot_arm_sensor, robot_tcp_sensor, robot_wrist_ft_sensor,
        robotiq_gripper_sensor, site_sensor,
    )

    from robotime.tasks.rgb_stacking import constants as c
    from robotime.tasks.rgb_stacking.scene import _arm_effector, _props

    arena = empty.Arena()
    arena.mjcf_model.size.nconmax = arena.mjcf_model.size.njmax = 5000
    arena.attach(rgb_basket.RGBBasket(), arena.mjcf_model.worldbody.add("site", pos=c.BASKET_ORIGIN, size="0.01"))
    arm = sawyer.Sawyer(name="robot0", actuation=sawyer_constants.Actuation.INTEGRATED_VELOCITY)
    gripper, wrist_ft = robotiq_2f85.Robotiq2F85(), robotiq_fts300.RobotiqFTS300()
    moma_robot.standard_compose(arm=arm, gripper=gripper, wrist_ft=wrist_ft, wrist_cameras=[])
    arena.attach(arm)
    props = _props(object_ids)
    for prop in props:
        prop.set_freejoint(arena.add_free_entity(prop).freejoint)
    arm_effector, arm_spy = _arm_effector(arm, gripper)
    gripper_spy = action_sensor.SpyEffector(default_gripper_effector.DefaultGripperEffector(gripper, "robot0"))
    gripper_effector = min_max_effector.MinMaxEffector(base_effector=gripper_spy)
    sensors = [
        robot_arm_sensor.RobotArmSensor(arm=arm, name="robot0_arm", have_torque_sensors=True),
        robot_tcp_sensor.RobotTCPSensor(gripper=gripper, name="robot0"),
        site_sensor.SiteSensor(site=arm.wrist_site, name="robot0_wrist_site"),
        robotiq_gripper_sensor.RobotiqGripperSensor(gripper=gripper, name="robot0_gripper"),
        robot_wrist_ft_sensor.RobotWristFTSensor(wrist_ft_sensor=wrist_ft, name="robot0_wrist"),
        action_sensor.ActionSensor(arm_spy, name=arm_spy.prefix),
        action_sensor.ActionSensor(gripper_spy, name=gripper_spy.prefix),
    ]
    robot = moma_robot.StandardRobot(arm=arm, arm_base_site_name="base_site", gripper=gripper,
                                     robot_sensors=sensors, arm_effector=arm_effector,
                                     gripper_effector=gripper_effector, wrist_ft=wrist_ft, name="robot0")
    tcp = pose_distribution.UniformPoseDistribution(c.TCP_POSE_LOW, c.TCP_POSE_HIGH)
    initializer = entity_initializer.TaskEntitiesInitializer([
        entity_initializer.PoseInitializer(robot.position_gripper, tcp.sample_pose),
        entity_initializer.PropPlacer(props=props, settle_physics=True, quaternion=rotations.UniformQuaternion(),
                                      position=distributions.Uniform(c.PROP_POSITION_LOW, c.PROP_POSITION_HIGH))])
    task = base_task.BaseTask(task_name="rgb_stacking", arena=arena, robots=[robot], props=props,
                              extra_sensors=prop_pose_sensor.build_prop_pose_sensors(props), extra_effectors=[],
                              scene_initializer=lambda _: None, episode_initializer=initializer,
                              control_timestep=c.CONTROL_TIMESTEP)
    task.physics_timestep = c.PHYSICS_TIMESTEP  # after the sensors are built, as the released code does
    environment = composer.Environment(task, strip_singleton_obs_buffer_dim=True, random_state=seed)
    return environment, arm_effector, gripper_effector


def test_matches_a_composer_assembly_of_the_released_task(env):
    """Same seed, same actions: identical observations, bit for bit (the actuator clamps
    inside MuJoCo, the forward passes, the gripper velocity's 25-step window, the no-op
    step that ends a reset)."""
    seed = 11
    reference, arm_effector, gripper_effector = _composer_task(("r3", "s0", "b2"),
                                                               int(np.random.default_rng(seed).integers(2**31)))

    def reference_step(arm, gripper):
        arm_effector.set_control(reference.physics, np.asarray(arm, np.float32))
        gripper_effector.set_control(reference.physics, np.array([gripper], np.float32))
        return reference.step(np.zeros(0, np.float32)).observation

    reference.reset()
    expected = reference_step(np.zeros(4), GRIPPER_OPEN)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(0)
    for t in range(40):
        for name, moma in MOMA_NAMES.items():
            np.testing.assert_array_equal(_frames(obs, name)[0], np.asarray(expected[moma], np.float32).reshape(-1),
                                          err_msg=f"{name} at step {t}")
        previous = np.concatenate([expected["robot0_arm_joint_previous_action"],
                                   expected["robot0_gripper_previous_action"]]).astype(np.float32)
        np.testing.assert_array_equal(_frames(obs, "action/environment")[0], previous)
        action = rng.uniform([-1, -1, -1, -1, 0], 1).astype(np.float32)
        action[4] = float(t >= 15)
        obs, *_ = env.step(action)
        expected = reference_step(action[:4] * np.array([0.07, 0.07, 0.07, 1.0]),
                                  GRIPPER_CLOSE if action[4] >= 0.5 else GRIPPER_OPEN)
    reference.close()


# -- rendering, GL, registration ---------------------------------------------------
def _egl_available() -> bool:
    try:
        from dm_control import _render

        _render.Renderer(max_width=16, max_height=16).free()
        return True
    except Exception:  # noqa: BLE001 (any failure means no usable GL)
        return False


def test_vision_mode_renders_the_front_cameras():
    if not _egl_available():
        pytest.skip("no MuJoCo GL backend (set MUJOCO_GL=egl with EGL/Mesa installed)")
    env = RGBStackingEnv(triplet="2", obs_mode="vision", image_size=32)
    try:
        obs, _ = env.reset(seed=0)
        assert set(obs) == {"basket_front_left", "basket_front_right", "proprio", "previous_action"}
        assert env.observation_space.contains(obs)
        for cam in ("basket_front_left", "basket_front_right"):
            assert obs[cam].shape == (32, 32, 3) and obs[cam].dtype == np.uint8 and obs[cam].std() > 5
        assert not np.array_equal(obs["basket_front_left"], obs["basket_front_right"])
        assert env.render().shape == (32, 64, 3)
    finally:
        env.close()


def test_state_mode_runs_without_gl(tmp_path):
    script = textwrap.dedent("""
        import numpy as np
        from robotime.tasks.rgb_stacking.env import RGBStackingEnv
        env = RGBStackingEnv(triplet="3")
        obs, _ = env.reset(seed=0)
        for _ in range(3):
            obs, *_ = env.step(np.array([0.2, 0.0, -0.2, 0.0, 1.0], np.float32))
        assert obs["sawyer_joints_angle"].shape == (21,)
        try:
            env.render()
        except RuntimeError as e:
            print("no GL:", e)
        else:
            raise SystemExit("rendering worked, so GL was available")
        print("stepped without GL")
    """)
    environ = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "PYOPENGL_PLATFORM", "WAYLAND_DISPLAY")}
    environ["MUJOCO_GL"] = "disable"
    result = subprocess.run([sys.executable, "-c", script], env=environ, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "no GL" in result.stdout and "stepped without GL" in result.stdout


def test_registered_with_gymnasium_and_the_task_registry():
    env = gym.make("robotime/RGBStacking-v0", triplet="1")
    assert isinstance(env.unwrapped, RGBStackingEnv)
    assert registry.TASKS == ("ministack", "rgb-stacking")
    assert registry.test_triplets("rgb-stacking") == ("1", "2", "3", "4", "5")
    assert set(registry.triplet_names("rgb-stacking")) == {"1", "2", "3", "4", "5", "train", "heldout"}
    made = registry.make_env("rgb-stacking", "4", obs_mode="both", image_size=128, reward="shaped")
    assert isinstance(made, RGBStackingEnv) and made.reward_kind == "shaped"
    assert made.observation_space["basket_front_left"].shape == (128, 128, 3)
    assert type(registry.make_env("ministack", "1")).__name__ == "MiniStackEnv"
