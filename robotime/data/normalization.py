"""Observation normalisation: per-dimension mean and std of the vector observations.

Positions in a tray span centimetres, so a policy's decisions hinge on millimetre
differences of raw inputs; z-scoring each vector dimension with statistics of the
run's data (the teacher dataset, or else the student episodes so far) makes them
visible to the networks. Normalised values are clipped: a dimension that barely
moved in the teacher's data (an object's tilt) may move a lot in a student's. Images pass through unchanged (the encoder scales them).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

MIN_STD = 1e-2  # dimensions that hardly vary in the first data (object sizes, tilt) stay tame
CLIP = 5.0  # states unlike the first data (a knocked-over object) cannot blow the inputs up


@dataclass(frozen=True)
class ObsNormalizer:
    mean: dict[str, np.ndarray]
    std: dict[str, np.ndarray]

    @classmethod
    def from_episodes(cls, episodes: Sequence[Mapping], keys: Sequence[str]) -> "ObsNormalizer":
        if not episodes:
            raise ValueError("observation statistics need at least one episode")
        vector_keys = [k for k in keys if episodes[0]["obs"][k].ndim == 2]
        stacked = {k: np.concatenate([ep["obs"][k] for ep in episodes]).astype(np.float64) for k in vector_keys}
        return cls({k: v.mean(0).astype(np.float32) for k, v in stacked.items()},
                   {k: np.maximum(v.std(0), MIN_STD).astype(np.float32) for k, v in stacked.items()})

    def __call__(self, obs: Mapping[str, np.ndarray], keys: Sequence[str]) -> dict[str, np.ndarray]:
        """The observations of ``keys``, vector ones z-scored and clipped to ±CLIP."""
        return {k: np.clip((obs[k] - self.mean[k]) / self.std[k], -CLIP, CLIP).astype(np.float32)
                if k in self.mean else obs[k] for k in keys}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps({"mean": {k: v.tolist() for k, v in self.mean.items()},
                                          "std": {k: v.tolist() for k, v in self.std.items()}}))

    @classmethod
    def load(cls, path: str | Path) -> "ObsNormalizer":
        try:
            data = json.loads(Path(path).read_text())
            return cls({k: np.asarray(v, np.float32) for k, v in data["mean"].items()},
                       {k: np.asarray(v, np.float32) for k, v in data["std"].items()})
        except (OSError, ValueError, KeyError) as err:
            raise ValueError(f"{path} is not a robotime observation normaliser ({err}); delete it and it is "
                             "recomputed from the run's data") from err
