"""The MJCF scene of ministack: a tray, a parallel-jaw gripper on x/y/z/yaw joints,
three coloured objects and two front cameras. Built as a string per triplet."""

from __future__ import annotations

import numpy as np

from robotime.tasks.ministack.shapes import Shape, Triplet

PHYSICS_TIMESTEP = 0.01
CONTROL_TIMESTEP = 0.1
TRAY_HALF = 0.17
FINGER_MAX = 0.036  # half gap of the open gripper (the open gap is 7.2 cm)
WORKSPACE_LOW = np.array([-0.15, -0.15, 0.008, -np.pi / 2])
WORKSPACE_HIGH = np.array([0.15, 0.15, 0.25, np.pi / 2])
COLOURS = {"red": "0.85 0.15 0.15 1", "green": "0.2 0.7 0.25 1", "blue": "0.2 0.3 0.85 1"}
OBJECT_NAMES = ("red", "green", "blue")
CAMERAS = {"camera_left": ((0.36, 0.28, 0.40), (0.0, 0.0, 0.04)),
           "camera_right": ((0.36, -0.28, 0.40), (0.0, 0.0, 0.04))}


def _prism_vertices(side: float, height: float) -> str:
    """An equilateral triangular prism, axis vertical, centroid of the triangle at 0."""
    h = side * np.sqrt(3) / 2
    tri = [(-side / 2, -h / 3), (side / 2, -h / 3), (0.0, 2 * h / 3)]
    verts = [(x, y, z) for z in (-height / 2, height / 2) for x, y in tri]
    return " ".join(f"{v:.5f}" for vert in verts for v in vert)


def _object_geom(name: str, shape: Shape) -> str:
    common = f'name="{name}" rgba="{COLOURS[name]}" density="450" condim="6" friction="1.0 0.01 0.0006" priority="1"'
    if shape.kind == "box":
        hx, hy, hz = (s / 2 for s in shape.size)
        return f'<geom type="box" size="{hx} {hy} {hz}" {common}/>'
    if shape.kind == "cylinder":
        r, h = shape.size
        return f'<geom type="cylinder" size="{r} {h / 2}" {common}/>'
    if shape.kind == "lying_cylinder":
        r, h = shape.size
        return f'<geom type="cylinder" size="{r} {h / 2}" quat="0.7071068 0 0.7071068 0" {common}/>'
    return f'<geom type="mesh" mesh="{name}_prism" {common}/>'


def _camera(name: str, pos: tuple, target: tuple) -> str:
    pos_a, tgt = np.array(pos), np.array(target)
    forward = (tgt - pos_a) / np.linalg.norm(tgt - pos_a)
    x_axis = np.cross(forward, [0.0, 0.0, 1.0])
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(x_axis, forward)
    xy = " ".join(f"{v:.4f}" for v in (*x_axis, *y_axis))
    return f'<camera name="{name}" pos="{pos[0]} {pos[1]} {pos[2]}" xyaxes="{xy}" fovy="45"/>'


def build_mjcf(triplet: Triplet) -> str:
    """The scene for one triplet (object shapes are compiled into the model)."""
    meshes = "".join(
        f'<mesh name="{n}_prism" vertex="{_prism_vertices(*s.size)}"/>'
        for n, s in zip(OBJECT_NAMES, triplet.shapes)
        if s.kind == "prism"
    )
    objects = "".join(
        f'<body name="{n}" pos="0 0 0.5"><freejoint name="{n}_joint"/>{_object_geom(n, s)}</body>'
        for n, s in zip(OBJECT_NAMES, triplet.shapes)
    )
    walls = "".join(
        f'<geom name="wall_{i}" type="box" pos="{x} {y} 0.025" size="{sx} {sy} 0.025" rgba="0.55 0.45 0.35 1"/>'
        for i, (x, y, sx, sy) in enumerate(
            [(TRAY_HALF, 0, 0.01, TRAY_HALF), (-TRAY_HALF, 0, 0.01, TRAY_HALF),
             (0, TRAY_HALF, TRAY_HALF, 0.01), (0, -TRAY_HALF, TRAY_HALF, 0.01)]
        )
    )
    cameras = "".join(_camera(n, p, t) for n, (p, t) in CAMERAS.items())
    lo, hi = WORKSPACE_LOW, WORKSPACE_HIGH
    return f"""
<mujoco model="ministack">
  <compiler angle="radian"/>
  <option timestep="{PHYSICS_TIMESTEP}" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <visual><global offwidth="640" offheight="640"/><quality shadowsize="0"/></visual>
  <asset>{meshes}
    <texture name="grid" type="2d" builtin="checker" rgb1="0.8 0.78 0.72" rgb2="0.72 0.7 0.65" width="64" height="64"/>
    <material name="floor" texture="grid" texrepeat="6 6"/>
  </asset>
  <worldbody>
    <light pos="0 0 1.2" dir="0 0 -1" diffuse="0.9 0.9 0.9"/>
    <geom name="floor" type="plane" size="{TRAY_HALF} {TRAY_HALF} 0.01" material="floor"/>
    {walls}
    {cameras}
    <body name="gripper" pos="0 0 0" gravcomp="1">
      <joint name="gx" type="slide" axis="1 0 0" range="{lo[0]} {hi[0]}" damping="5" armature="0.1"/>
      <joint name="gy" type="slide" axis="0 1 0" range="{lo[1]} {hi[1]}" damping="5" armature="0.1"/>
      <joint name="gz" type="slide" axis="0 0 1" range="{lo[2]} {hi[2]}" damping="5" armature="0.1"/>
      <joint name="gyaw" type="hinge" axis="0 0 1" range="{lo[3]} {hi[3]}" damping="0.5" armature="0.01"/>
      <geom name="palm" type="box" pos="0 0 0.075" size="0.015 0.055 0.01" rgba="0.3 0.3 0.3 1" mass="0.3"/>
      <site name="pinch" pos="0 0 0" size="0.004" rgba="1 1 0 1"/>
      <body name="finger_left" gravcomp="1">
        <joint name="fl" type="slide" axis="0 1 0" range="0 {FINGER_MAX}" damping="2" armature="0.01"/>
        <geom name="finger_left" type="box" pos="0 0.006 0.035" size="0.009 0.006 0.033" rgba="0.4 0.4 0.4 1" mass="0.05" friction="1.5 0.02 0.002" condim="4"/>
      </body>
      <body name="finger_right" gravcomp="1">
        <joint name="fr" type="slide" axis="0 -1 0" range="0 {FINGER_MAX}" damping="2" armature="0.01"/>
        <geom name="finger_right" type="box" pos="0 -0.006 0.035" size="0.009 0.006 0.033" rgba="0.4 0.4 0.4 1" mass="0.05" friction="1.5 0.02 0.002" condim="4"/>
      </body>
    </body>
    {objects}
  </worldbody>
  <contact>
    <exclude body1="gripper" body2="finger_left"/>
    <exclude body1="gripper" body2="finger_right"/>
    <exclude body1="finger_left" body2="finger_right"/>
  </contact>
  <actuator>
    <position name="ax" joint="gx" kp="600" kv="60" ctrlrange="{lo[0]} {hi[0]}"/>
    <position name="ay" joint="gy" kp="600" kv="60" ctrlrange="{lo[1]} {hi[1]}"/>
    <position name="az" joint="gz" kp="600" kv="60" ctrlrange="{lo[2]} {hi[2]}"/>
    <position name="ayaw" joint="gyaw" kp="20" kv="2" ctrlrange="{lo[3]} {hi[3]}"/>
    <position name="afl" joint="fl" kp="300" kv="10" ctrlrange="0 {FINGER_MAX}" forcerange="-12 12"/>
    <position name="afr" joint="fr" kp="300" kv="10" ctrlrange="0 {FINGER_MAX}" forcerange="-12 12"/>
  </actuator>
</mujoco>
"""
