"""Facts of the released RGB-stacking environment (Lee et al., CoRL 2021), in SI units."""

from __future__ import annotations

import numpy as np

CONTROL_TIMESTEP = 0.05
PHYSICS_TIMESTEP = 0.0005
# Actions per episode. (The released environment counts its reset observation as the
# first of its 400 steps, so there an agent acts 399 times.)
EPISODE_STEPS = 400

# Arm command: Cartesian velocity of the wrist in x, y, z (m/s) and about z (rad/s).
MAX_VELOCITY = np.array([0.07, 0.07, 0.07, 1.0])
GRIPPER_OPEN, GRIPPER_CLOSE = -255.0, 255.0  # the min/max gripper command
WRIST_RANGE = (-np.pi / 2, np.pi / 2)

BASKET_CENTER = (0.6, 0.0)
BASKET_HEIGHT = 0.0498
BASKET_ORIGIN = (*BASKET_CENTER, BASKET_HEIGHT)
WORKSPACE_CENTER = np.array([*BASKET_CENTER, 0.1698])
WORKSPACE_SIZE = np.array([0.25, 0.25, 0.2])
WORKSPACE_LOW = WORKSPACE_CENTER - WORKSPACE_SIZE / 2
WORKSPACE_HIGH = WORKSPACE_CENTER + WORKSPACE_SIZE / 2

# Initial distributions: objects dropped at z 0.12 with a uniform orientation; the TCP
# pointing down (roll pi) with a yaw in [-pi/4, pi/4] (x, y, z, then Euler XYZ).
PROP_POSITION_LOW = (0.50, -0.10, 0.12)
PROP_POSITION_HIGH = (0.70, 0.10, 0.12)
TCP_POSE_LOW = (0.5, -0.14, 0.22, np.pi, 0.0, -np.pi / 4)
TCP_POSE_HIGH = (0.7, 0.14, 0.43, np.pi, 0.0, np.pi / 4)

OBJECT_NAMES = ("red", "green", "blue")
FRONT_CAMERAS = ("basket_front_left", "basket_front_right")
