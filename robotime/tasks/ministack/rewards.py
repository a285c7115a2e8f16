"""Sparse and shaped rewards of ministack, as pure functions of poses and contacts.

Sparse (RGB-stacking's definition, scaled to ministack's objects): 1 in a step where
red is within ``XY_TOLERANCE`` of blue in x-y, its centre at least ``MIN_HEIGHT_GAP``
above blue's, red touches blue, and red touches neither the tray (floor or walls) nor
the gripper; 0 otherwise.

Shaped (staged, for the MPO baseline): reach red (up to 0.25), grasp it (0.4), lift it
(up to 0.6), hover it above blue (up to 0.9), stack (1.0); the highest stage reached.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

XY_TOLERANCE = 0.03
MIN_HEIGHT_GAP = 0.02
LIFT_HEIGHT = 0.05
NAMES = ("red", "green", "blue")


@dataclass(frozen=True)
class Contacts:
    """Which of the interesting bodies touch: ``pairs`` holds frozensets of names among
    red, green, blue, tray, gripper; ``grasped`` is the object both fingers touch."""

    pairs: frozenset
    grasped: str | None

    def touching(self, a: str, b: str) -> bool:
        return frozenset((a, b)) in self.pairs


def contacts_from_data(data: mujoco.MjData, geom_ids: dict) -> Contacts:
    """Summarise the active contacts of a ministack simulation."""
    label = {geom_ids["red"]: "red", geom_ids["green"]: "green", geom_ids["blue"]: "blue",
             geom_ids["floor"]: "tray", geom_ids["palm"]: "gripper"}
    label.update({g: "tray" for g in geom_ids["walls"]})
    left, right = geom_ids["fingers"]
    label[left] = label[right] = "gripper"
    pairs, by_left, by_right = set(), set(), set()
    geoms = data.contact.geom[: data.ncon]
    for g1, g2 in geoms:
        a, b = label.get(int(g1)), label.get(int(g2))
        if a is None or b is None or a == b:
            continue
        pairs.add(frozenset((a, b)))
        if left in (g1, g2):
            by_left.add(b if g1 == left else a)
        if right in (g1, g2):
            by_right.add(b if g1 == right else a)
    both = [n for n in NAMES if n in by_left and n in by_right]
    return Contacts(frozenset(pairs), both[0] if both else None)


def sparse_reward(poses: np.ndarray, contacts: Contacts) -> float:
    """1.0 when red rests on blue (module docstring), else 0.0. ``poses`` is (3, 7)."""
    red, blue = poses[0, :3], poses[2, :3]
    aligned = np.linalg.norm(red[:2] - blue[:2]) <= XY_TOLERANCE
    above = red[2] - blue[2] >= MIN_HEIGHT_GAP
    resting = (contacts.touching("red", "blue") and not contacts.touching("red", "tray")
               and not contacts.touching("red", "gripper"))
    return float(aligned and above and resting)


def shaped_reward(pinch: np.ndarray, poses: np.ndarray, half_extents: np.ndarray, contacts: Contacts) -> float:
    """The staged shaped reward in [0, 1] (module docstring)."""
    if sparse_reward(poses, contacts):
        return 1.0
    red, blue = poses[0, :3], poses[2, :3]
    reach = 1.0 - np.tanh(10.0 * np.linalg.norm(pinch - red))
    stage = 0.25 * reach
    if contacts.grasped == "red":
        lift = np.clip((red[2] - half_extents[0, 2]) / LIFT_HEIGHT, 0.0, 1.0)
        stage = max(stage, 0.4 + 0.2 * lift)
        if lift >= 1.0:
            hover_point = blue + [0.0, 0.0, half_extents[2, 2] + half_extents[0, 2] + 0.01]
            hover = 1.0 - np.tanh(10.0 * np.linalg.norm(red - hover_point))
            stage = max(stage, 0.6 + 0.3 * hover)
    return float(stage)
