"""The RGB-stacking cell assembled from dm-robotics components.

A Sawyer arm with a Robotiq FTS300 wrist sensor and a Robotiq 2F-85 gripper faces the
RGB basket holding three RGB objects, as in the released benchmark (Lee et al., CoRL
2021). The arm is driven by MoMa's Cartesian 4D velocity effector (a 6D QP velocity
controller underneath) limited to the workspace box, the gripper by MoMa's min/max
effector; observations come from MoMa's sensors. This module imports dm_robotics, so
import it only when an environment is built.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import mujoco
import numpy as np
from dm_control import mjcf
from dm_control.composer.variation import distributions, rotations
from dm_robotics.geometry import geometry, pose_distribution
from dm_robotics.manipulation.props.rgb_objects import rgb_object
from dm_robotics.manipulation.standard_cell import rgb_basket
from dm_robotics.moma import effector as moma_effector
from dm_robotics.moma import entity_initializer
from dm_robotics.moma import prop as moma_prop
from dm_robotics.moma import robot as moma_robot
from dm_robotics.moma.effectors import (
    arm_effector, cartesian_4d_velocity_effector, cartesian_6d_velocity_effector,
    default_gripper_effector, min_max_effector,
)
from dm_robotics.moma.models.arenas import empty
from dm_robotics.moma.models.end_effectors.robot_hands import robotiq_2f85
from dm_robotics.moma.models.end_effectors.wrist_sensors import robotiq_fts300
from dm_robotics.moma.models.robots.robot_arms import sawyer, sawyer_constants
from dm_robotics.moma.sensors import (
    action_sensor, prop_pose_sensor, robot_arm_sensor, robot_tcp_sensor, robot_wrist_ft_sensor,
    robotiq_gripper_sensor, site_sensor,
)
from dm_robotics.moma.utils import ik_solver

from robotime.tasks.rgb_stacking.constants import (
    BASKET_ORIGIN, CONTROL_TIMESTEP, MAX_VELOCITY, OBJECT_NAMES, PHYSICS_TIMESTEP,
    PROP_POSITION_HIGH, PROP_POSITION_LOW, TCP_POSE_HIGH, TCP_POSE_LOW, WORKSPACE_HIGH,
    WORKSPACE_LOW, WRIST_RANGE,
)

# Cartesian controller settings of the released environment.
_NULLSPACE_JOINT_STATE = np.array(
    [0.0, -0.5186220703125, -0.529384765625, 1.220857421875, 0.40857421875, 1.07831640625, 0.0])
_SETTLE_MAX_TIME = 2.0  # s of simulated time, as dm_control's PropPlacer
_SETTLE_QVEL_TOL = 1e-3
_SETTLE_QACC_TOL = 1e-2
_GRIPPER_ACT_RANGE = (0.0, 255.0)


@dataclass
class Scene:
    """A compiled cell: the MJCF entities, the physics, effectors, sensor readers."""

    arena: empty.Arena
    arm: sawyer.Sawyer
    gripper: robotiq_2f85.Robotiq2F85
    props: list[moma_prop.Prop]
    prop_joints: list[mjcf.Element]
    physics: mjcf.Physics
    arm_effector: moma_effector.Effector      # 4D Cartesian velocity, limited to the workspace
    gripper_effector: moma_effector.Effector  # min/max over the gripper's velocity actuator
    arm_spy: action_sensor.SpyEffector        # records the joint velocities sent to the arm
    gripper_spy: action_sensor.SpyEffector    # records the gripper command after min/max
    readers: dict[str, Callable[[], np.ndarray]]  # MoMa observation name -> current value
    geom_names: list[str]
    object_ids: tuple[str, str, str]
    prop_qvel_idx: np.ndarray = field(init=False)   # the objects' free-joint dofs
    robot_qpos_idx: np.ndarray = field(init=False)  # every other joint: held still while settling
    robot_qvel_idx: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        m = self.physics.model
        prop_qpos, prop_qvel = [], []
        for joint in self.prop_joints:
            jid = self.physics.bind(joint).element_id
            prop_qpos += range(m.jnt_qposadr[jid], m.jnt_qposadr[jid] + 7)
            prop_qvel += range(m.jnt_dofadr[jid], m.jnt_dofadr[jid] + 6)
        self.prop_qvel_idx = np.array(prop_qvel)
        self.robot_qpos_idx = np.setdiff1d(np.arange(m.nq), prop_qpos)
        self.robot_qvel_idx = np.setdiff1d(np.arange(m.nv), prop_qvel)

    def reset(self, random_state: np.random.RandomState) -> None:
        """Start an episode: TCP and objects placed as the released initializers do."""
        physics = self.physics
        with physics.reset_context():
            pos, quat = pose_distribution.UniformPoseDistribution(TCP_POSE_LOW, TCP_POSE_HIGH).sample_pose(random_state)
            self.place_tcp(pos, quat, random_state)
            entity_initializer.PropPlacer(
                props=self.props,
                position=distributions.Uniform(PROP_POSITION_LOW, PROP_POSITION_HIGH),
                quaternion=rotations.UniformQuaternion(),
            )(physics, random_state)
            self._settle_props()
            for effector in (self.arm_effector, self.gripper_effector):
                effector.initialize_episode(physics, random_state)
            for entity in self.arena.iter_entities():
                entity.initialize_episode(physics, random_state)  # gravity compensation of arm and hand

    def place_tcp(self, pos: np.ndarray, quat: np.ndarray, random_state: np.random.RandomState) -> None:
        """Move the arm (by inverse kinematics) so the gripper's TCP is at ``pos``, ``quat``
        (wxyz). A new solver each time, as MoMa's ``position_gripper``: its QP keeps a warm
        start, so a reused one gives other (equally valid) joint angles."""
        solver = ik_solver.IkSolver(self.arena.mjcf_model, self.arm.joints, self.gripper.tool_center_point)
        qpos = solver.solve(ref_pose=geometry.Pose(pos, quat), random_state=random_state)
        if qpos is None:
            raise RuntimeError(f"inverse kinematics found no arm pose for the TCP at {pos}, {quat}")
        self.arm.set_joint_angles(self.physics, qpos)

    def _settle_props(self) -> None:
        """Let the dropped objects come to rest with the robot held still: the steps of
        dm_control's PropPlacer(settle_physics=True) (a physics step, the robot's joints
        put back, a forward pass), with less Python around each."""
        m, d = self.physics.model.ptr, self.physics.data.ptr
        qpos_idx, qvel_idx, prop_idx = self.robot_qpos_idx, self.robot_qvel_idx, self.prop_qvel_idx
        held_qpos, held_qvel = d.qpos[qpos_idx].copy(), d.qvel[qvel_idx].copy()
        start = d.time
        try:
            while d.time - start < _SETTLE_MAX_TIME:
                mujoco.mj_step2(m, d)
                d.qpos[qpos_idx], d.qvel[qvel_idx] = held_qpos, held_qvel
                mujoco.mj_forward(m, d)
                if (np.abs(d.qvel[prop_idx]).max() < _SETTLE_QVEL_TOL
                        and np.abs(d.qacc[prop_idx]).max() < _SETTLE_QACC_TOL):
                    break
        finally:
            d.time = start


def _props(object_ids: Sequence[str]) -> list[moma_prop.Prop]:
    props = []
    for obj_id, name, rgba in zip(object_ids, OBJECT_NAMES, ([1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1])):
        inner = rgb_object.RgbObjectProp(obj_id=obj_id, color=rgba, name=f"rgb_object_{name}")
        props.append(moma_prop.WrapperProp(wrapped_entity=inner, name=f"rgb_object_{name}"))
    return props


def _limit_actuator_activations(arm: sawyer.Sawyer, gripper: robotiq_2f85.Robotiq2F85) -> None:
    """Clamp the integrated-velocity actuators' activations inside MuJoCo.

    MoMa's Sawyer and Robotiq models clip these activations in an ``after_substep``
    hook (a Python call after every physics step); ``actrange`` makes MuJoCo apply the
    same clip when it integrates the activation, so the physics can step 100 times in
    one call.
    """
    for actuator, low, high in zip(arm.actuators, sawyer_constants.JOINT_LIMITS["min"],
                                   sawyer_constants.JOINT_LIMITS["max"]):
        actuator.actlimited, actuator.actrange = "true", (low, high)
    for actuator in gripper.actuators:
        actuator.actlimited, actuator.actrange = "true", _GRIPPER_ACT_RANGE


def build_scene(object_ids: Sequence[str]) -> Scene:
    """Build and compile the cell with the RGB objects ``object_ids`` (red, green, blue)."""
    arena = empty.Arena()
    arena.mjcf_model.option.timestep = PHYSICS_TIMESTEP
    arena.mjcf_model.size.nconmax = 5000
    arena.mjcf_model.size.njmax = 5000
    basket_site = arena.mjcf_model.worldbody.add("site", pos=BASKET_ORIGIN, rgba="0 0 0 0", size="0.01")
    arena.attach(rgb_basket.RGBBasket(), basket_site)

    arm = sawyer.Sawyer(name="robot0", actuation=sawyer_constants.Actuation.INTEGRATED_VELOCITY)
    gripper = robotiq_2f85.Robotiq2F85()
    wrist_ft = robotiq_fts300.RobotiqFTS300()
    moma_robot.standard_compose(arm=arm, gripper=gripper, wrist_ft=wrist_ft, wrist_cameras=[])
    _limit_actuator_activations(arm, gripper)
    arena.attach(arm)

    props = _props(object_ids)
    prop_joints = []
    for p in props:
        prop_joints.append(arena.add_free_entity(p).freejoint)
        p.set_freejoint(prop_joints[-1])

    arm_effector, arm_spy = _arm_effector(arm, gripper)
    gripper_spy = action_sensor.SpyEffector(default_gripper_effector.DefaultGripperEffector(gripper, "robot0"))
    gripper_effector = min_max_effector.MinMaxEffector(base_effector=gripper_spy)

    physics = mjcf.Physics.from_mjcf_model(arena.mjcf_model)
    for effector in (arm_effector, gripper_effector):
        effector.after_compile(arena.mjcf_model, physics)
    return Scene(arena=arena, arm=arm, gripper=gripper, props=props, prop_joints=prop_joints, physics=physics,
                 arm_effector=arm_effector, gripper_effector=gripper_effector, arm_spy=arm_spy,
                 gripper_spy=gripper_spy, readers=_sensor_readers(arm, gripper, wrist_ft, props, physics),
                 geom_names=[physics.model.id2name(i, "geom") for i in range(physics.model.ngeom)],
                 object_ids=tuple(object_ids))


def _arm_effector(arm: sawyer.Sawyer, gripper: robotiq_2f85.Robotiq2F85):
    """The released arm controller: 4D Cartesian velocity of the wrist site (a 6D QP
    velocity mapper underneath), limited to the workspace box of the TCP and to the wrist
    range, sending joint velocities to the arm through a spy that records them."""
    arm_spy = action_sensor.SpyEffector(
        arm_effector.ArmEffector(arm=arm, action_range_override=None, robot_name="robot0"))
    control = cartesian_6d_velocity_effector.ControlParams(
        control_timestep_seconds=CONTROL_TIMESTEP,
        max_lin_vel=float(MAX_VELOCITY[0]),
        max_rot_vel=float(MAX_VELOCITY[3]),
        joint_velocity_limits=np.array(sawyer_constants.VELOCITY_LIMITS["max"]),
        nullspace_gain=0.025,
        nullspace_joint_position_reference=_NULLSPACE_JOINT_STATE,
        regularization_weight=1e-2,
        enable_joint_position_limits=True,
        minimum_distance_from_joint_position_limit=0.01,
        joint_position_limit_velocity_scale=0.95,
        max_cartesian_velocity_control_iterations=300,
        max_nullspace_control_iterations=300,
    )
    effector_6d = cartesian_6d_velocity_effector.Cartesian6dVelocityEffector(
        robot_name="robot0", joint_velocity_effector=arm_spy,
        model_params=cartesian_6d_velocity_effector.ModelParams(element=arm.wrist_site, joints=arm.joints),
        control_params=control, compile_mjcf=False)
    effector_4d = cartesian_4d_velocity_effector.Cartesian4dVelocityEffector(
        effector_6d=effector_6d, element=arm.wrist_site, effector_prefix="robot0_cart_4d_vel")
    limited = cartesian_4d_velocity_effector.limit_to_workspace(
        cartesian_effector=effector_4d, element=gripper.tool_center_point,
        min_workspace_limits=WORKSPACE_LOW, max_workspace_limits=WORKSPACE_HIGH,
        wrist_joint=arm.joints[-1], wrist_limits=WRIST_RANGE, reverse_wrist_range=True)
    return limited, arm_spy


def _sensor_readers(arm, gripper, wrist_ft, props, physics) -> dict[str, Callable[[], np.ndarray]]:
    """Callables reading MoMa's sensor observables by their MoMa names (those the
    released policies were exported with), without composer's observation buffers."""
    gripper_sensor = robotiq_gripper_sensor.RobotiqGripperSensor(gripper=gripper, name="robot0_gripper")
    gripper_sensor.initialize_for_task(CONTROL_TIMESTEP, PHYSICS_TIMESTEP, round(CONTROL_TIMESTEP / PHYSICS_TIMESTEP))
    sensors = [
        robot_arm_sensor.RobotArmSensor(arm=arm, name="robot0_arm", have_torque_sensors=True),
        robot_tcp_sensor.RobotTCPSensor(gripper=gripper, name="robot0"),
        site_sensor.SiteSensor(site=arm.wrist_site, name="robot0_wrist_site"),
        gripper_sensor,
        robot_wrist_ft_sensor.RobotWristFTSensor(wrist_ft_sensor=wrist_ft, name="robot0_wrist"),
        *prop_pose_sensor.build_prop_pose_sensors(props),
    ]
    wanted = ("robot0_arm_joint_pos", "robot0_arm_joint_vel", "robot0_arm_joint_torques", "robot0_tcp_pose",
              "robot0_wrist_site_pose", "robot0_wrist_site_vel_world", "robot0_gripper_pos", "robot0_gripper_grasp",
              "robot0_wrist_force", "robot0_wrist_torque", *(f"rgb_object_{n}_pose" for n in OBJECT_NAMES))
    observables = {k: v for s in sensors for k, v in s.observables.items()}
    return {k: observables[k].observation_callable(physics) for k in wanted}
