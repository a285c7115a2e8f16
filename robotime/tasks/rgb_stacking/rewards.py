"""Sparse and staged shaped rewards of RGB-stacking, as in the released environment.

Sparse: 1 in a step where red is within ``XY_CLOSE`` of blue in x-y, its centre more
than ``ON_TOP`` above blue's, red touches blue, and red touches neither the robot nor
the "floor"; else 0. Which geoms count as floor is the ``floor_check`` switch:

- ``"released"``: geoms named ``ground*`` or ``work_surface*``, as the released code
  looks for. In this cell that is only the arena's ground plane under the basket, which
  the objects never reach, so red leaning on blue while resting on the basket floor
  still counts. This reproduces the published teacher success rates.
- ``"basket"``: the basket's floor (``base/basket_base_surface*``), the check as meant.

Shaped (the reward the released MPO agents were trained with): five stages, each in
[0, 1], combined by ``staged`` — reach red and grasp it, lift it, hover it above blue,
stack it, stack it and move the gripper up and away. It is a function of the per-step
(unstacked) released observations, keyed by their released names.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from robotime.tasks.rgb_stacking.constants import BASKET_HEIGHT, WORKSPACE_CENTER, WORKSPACE_SIZE

XY_CLOSE = 0.05
ON_TOP = 0.02
CONTACT_MARGIN = 1e-8  # contacts farther apart than this do not count as touching
FLOOR_PREFIXES = {"released": ("ground", "work_surface"), "basket": ("base/basket_base_surface",)}
ROBOT_PREFIX = "robot"

# Geom labels used by ``contact_pairs``.
NONE, RED, BLUE, ROBOT, FLOOR = 0, 1, 2, 3, 4

# Shaped reward constants of the released environment.
INWARD_GRASP = 2  # value of gripper/grasp while the fingers hold an object
LIFT_Z_MIN = BASKET_HEIGHT + 0.055
LIFT_Z_MAX = BASKET_HEIGHT + 0.1
OBJECT_HEIGHT = 0.04  # nominal height used to place and stack
STACK_XY_TOLERANCE = 0.03
STACK_Z_TOLERANCE = 0.01
HOVER_OFFSET = 0.1
STAGE_THRESHOLD = 0.01
_TINY = 1e-9


def geom_labels(geom_names: list[str], floor_check: str) -> np.ndarray:
    """One label per geom (``RED``, ``BLUE``, ``ROBOT``, ``FLOOR`` or ``NONE``)."""
    floor = FLOOR_PREFIXES[floor_check]
    labels = np.full(len(geom_names), NONE, np.int8)
    for i, name in enumerate(geom_names):
        if name.startswith("rgb_object_red/"):
            labels[i] = RED
        elif name.startswith("rgb_object_blue/"):
            labels[i] = BLUE
        elif name.startswith(ROBOT_PREFIX):
            labels[i] = ROBOT
        elif name.startswith(floor):
            labels[i] = FLOOR
    return labels


def contact_pairs(contact_geoms: np.ndarray, contact_dist: np.ndarray, labels: np.ndarray) -> set[frozenset]:
    """The label pairs in touch (contact distance <= ``CONTACT_MARGIN``)."""
    touching = contact_geoms[contact_dist <= CONTACT_MARGIN]
    return {frozenset((int(a), int(b))) for a, b in labels[touching]}


def sparse_reward(red_pos: np.ndarray, blue_pos: np.ndarray, pairs: set[frozenset]) -> float:
    """1.0 when red rests on blue alone (module docstring), else 0.0."""
    aligned = np.linalg.norm(red_pos[:2] - blue_pos[:2]) < XY_CLOSE
    on_top = red_pos[2] - blue_pos[2] > ON_TOP
    resting = (frozenset((RED, BLUE)) in pairs and frozenset((RED, FLOOR)) not in pairs
               and frozenset((RED, ROBOT)) not in pairs)
    return float(aligned and on_top and resting)


def tanh_squared(error: np.ndarray, margin: float, loss_at_margin: float = 0.95) -> float:
    """A sigmoid-shaped loss in [0, 1) of the error's norm, ``loss_at_margin`` at ``margin``."""
    scale = np.arctanh(np.sqrt(loss_at_margin)) / margin
    return float(np.tanh(scale * np.linalg.norm(error)) ** 2)


def distance_reward(error: np.ndarray, tolerance: np.ndarray, shaping: float) -> float:
    """1 inside the ellipsoid ``|error / tolerance| <= 1``, else ``1 - tanh_squared``."""
    tolerance = np.where(np.asarray(tolerance) == 0, _TINY, tolerance)
    if np.linalg.norm(error / tolerance) <= 1.0:
        return 1.0
    return 1.0 - tanh_squared(error, shaping)


def _stage_terms(obs: Mapping[str, np.ndarray]) -> list[float]:
    pinch = obs["sawyer/pinch/pose"][:3].astype(np.float64)
    red = obs["rgb30_red/abs_pose"][:3].astype(np.float64)
    blue = obs["rgb30_blue/abs_pose"][:3].astype(np.float64)
    finger = float(obs["gripper/joints/angle"][0])
    grasped = float(obs["gripper/grasp"][0]) == INWARD_GRASP

    reach = distance_reward(red - pinch, np.full(3, 0.02), 0.15)
    closed = distance_reward(np.array([255.0 - finger]), np.array([_TINY]), 255.0)
    grasp = max(0.5 * closed, float(grasped))
    reach_grasp = (0.5 + grasp / 2) * reach if reach > 0.9 else 0.5 * reach

    if red[2] <= LIFT_Z_MIN:
        lift = 0.0
    elif red[2] >= LIFT_Z_MAX:
        lift = 1.0
    else:
        lift = (red[2] - LIFT_Z_MIN) / (LIFT_Z_MAX - LIFT_Z_MIN)
    inside = float(np.linalg.norm((WORKSPACE_CENTER - red) / (WORKSPACE_SIZE / 2)) <= 1.0)
    lift_red = grasp * lift * inside

    hover_point = blue + [0.0, 0.0, OBJECT_HEIGHT]
    place = 0.0 if red[2] < 0.1 else distance_reward(hover_point - red, np.full(3, 0.01), 0.2)

    stacked = (np.linalg.norm(red[:2] - blue[:2]) <= STACK_XY_TOLERANCE
               and abs(red[2] - blue[2] - OBJECT_HEIGHT) <= STACK_Z_TOLERANCE and not grasped)
    away = distance_reward(red + [0.0, 0.0, HOVER_OFFSET] - pinch, np.array([1.0, 1.0, 0.03]), 0.05)
    return [reach_grasp, lift_red, place, float(stacked), float(stacked) * away]


def staged(terms: list[float], threshold: float = STAGE_THRESHOLD) -> float:
    """The last stage whose term exceeds ``threshold``, plus that term, over the number
    of stages; the first term over the number of stages when none does."""
    terms = [float(np.clip(t, 0.0, 1.0)) for t in terms]
    for i in reversed(range(len(terms))):
        if terms[i] > threshold:
            return (i + terms[i]) / len(terms)
    return terms[0] / len(terms)


def shaped_reward(obs: Mapping[str, np.ndarray]) -> float:
    """The released staged shaped reward in [0, 1] of one step's observations."""
    return staged(_stage_terms(obs))
