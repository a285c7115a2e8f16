"""Object shapes of ministack: a small parametric family, five test triplets, random sets.

A shape is a box, an upright cylinder, a cylinder lying on its side, or a triangular
prism standing on its triangle. Every triplet is (red, green, blue): red is stacked on
blue, green is a distractor. The five test triplets each carry one difficulty in the
spirit of RGB-stacking's figure 2; ``train`` and ``heldout`` draw a fresh random triplet
per episode from two disjoint shape sets.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

Kind = Literal["box", "cylinder", "lying_cylinder", "prism"]


@dataclass(frozen=True)
class Shape:
    """A shape by kind and size (metres). ``size`` is (x, y, z) full extents for a box,
    (radius, height) for cylinders, (side, height) for an equilateral prism."""

    kind: Kind
    size: tuple[float, ...]

    @property
    def half_extents(self) -> np.ndarray:
        """Half extents of the shape's bounding box in its own resting frame."""
        if self.kind == "box":
            return np.array(self.size, np.float64) / 2
        if self.kind == "cylinder":
            r, h = self.size
            return np.array([r, r, h / 2])
        if self.kind == "lying_cylinder":
            r, h = self.size
            return np.array([h / 2, r, r])
        side, h = self.size
        return np.array([side / 2, side / np.sqrt(3) * 0.75, h / 2])

    @property
    def footprint_radius(self) -> float:
        return float(np.linalg.norm(self.half_extents[:2]))


@dataclass(frozen=True)
class Triplet:
    name: str
    red: Shape
    green: Shape
    blue: Shape
    challenge: str

    @property
    def shapes(self) -> tuple[Shape, Shape, Shape]:
        return (self.red, self.green, self.blue)


TEST_TRIPLETS: dict[str, Triplet] = {
    "1": Triplet(
        "1",
        red=Shape("box", (0.024, 0.075, 0.04)),
        green=Shape("cylinder", (0.025, 0.05)),
        blue=Shape("box", (0.07, 0.07, 0.03)),
        challenge="precise grasp: the red bar is wider than the open gripper along its long "
        "side, so it must be grasped across its narrow side at the right yaw",
    ),
    "2": Triplet(
        "2",
        red=Shape("box", (0.045, 0.045, 0.04)),
        green=Shape("prism", (0.05, 0.04)),
        blue=Shape("box", (0.022, 0.10, 0.03)),
        challenge="precise alignment: the blue base is a narrow bar, so red must be "
        "centred across it to stay up",
    ),
    "3": Triplet(
        "3",
        red=Shape("lying_cylinder", (0.02, 0.06)),
        green=Shape("box", (0.04, 0.04, 0.05)),
        blue=Shape("box", (0.065, 0.065, 0.03)),
        challenge="a top object that rolls: red is a cylinder on its side and rolls off "
        "when it is dropped from too high",
    ),
    "4": Triplet(
        "4",
        red=Shape("cylinder", (0.022, 0.045)),
        green=Shape("box", (0.03, 0.06, 0.04)),
        blue=Shape("box", (0.07, 0.07, 0.035)),
        challenge="a round top object: yaw does not matter for the grasp, but the upright "
        "cylinder must be released gently to stay standing",
    ),
    "5": Triplet(
        "5",
        red=Shape("box", (0.04, 0.04, 0.04)),
        green=Shape("lying_cylinder", (0.02, 0.05)),
        blue=Shape("prism", (0.085, 0.03)),
        challenge="a triangular base: blue's top face is a triangle whose centroid is the "
        "only safe spot for red",
    ),
}

TRIPLET_NAMES = tuple(TEST_TRIPLETS) + ("train", "heldout")


def _random_shape(rng: np.random.Generator, split: str) -> Shape:
    """Draw a shape; ``train`` and ``heldout`` use disjoint aspect-ratio bands."""
    kind = rng.choice(["box", "cylinder", "prism", "lying_cylinder"])
    # train: compact shapes (aspect in [1.0, 1.6]); heldout: elongated (aspect in [1.8, 2.6]).
    lo, hi = (1.0, 1.6) if split == "train" else (1.8, 2.6)
    aspect = rng.uniform(lo, hi)
    base = rng.uniform(0.03, 0.045)
    if kind == "box":
        return Shape("box", (base, min(base * aspect, 0.09), rng.uniform(0.03, 0.05)))
    if kind == "cylinder":
        return Shape("cylinder", (base / 2, rng.uniform(0.035, 0.055)))
    if kind == "lying_cylinder":
        return Shape("lying_cylinder", (base / 2.2, min(base * aspect, 0.08)))
    return Shape("prism", (base * 1.3, rng.uniform(0.03, 0.045) * min(aspect, 1.3)))


def triplet_for_episode(name: str, rng: np.random.Generator) -> Triplet:
    """The triplet an episode uses: a fixed test triplet, or a random train/heldout one."""
    if name in TEST_TRIPLETS:
        return TEST_TRIPLETS[name]
    if name not in ("train", "heldout"):
        raise ValueError(f"unknown ministack triplet {name!r}; choose one of {TRIPLET_NAMES}")
    red, green, blue = (_random_shape(rng, name) for _ in range(3))
    return Triplet(name, red, green, blue, challenge=f"random {name} triplet")
