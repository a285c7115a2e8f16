"""A run's metrics as it trains: one JSON line per event in ``metrics.jsonl`` (start, training
report, student episode, evaluation, end) and the same numbers as TensorBoard scalars in ``tb/``."""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np
from tensorboardX import SummaryWriter

from robotime.data.episodes import episode_success
from robotime.run.evaluate import EvalResult


class Recorder:
    """Metrics as JSON lines and TensorBoard scalars."""

    def __init__(self, file: Any, writer: SummaryWriter, start: float):
        self.file, self.writer, self.start = file, writer, start

    def close(self) -> None:
        self.file.close()
        self.writer.close()

    def wall_seconds(self) -> float:
        return time.time() - self.start

    def event(self, record: dict[str, Any]) -> None:
        self.file.write(json.dumps({**record, "wall_seconds": self.wall_seconds()}) + "\n")
        self.file.flush()

    def train(self, step: int, used: int, metrics: dict[str, Any]) -> None:
        scalars = {k: float(v) for k, v in metrics.items()}
        self.event({"kind": "train", "gradient_steps": step, "episodes_used": used, **scalars})
        for k, v in scalars.items():
            self.writer.add_scalar(f"train/{k}", v, step)

    def episode(self, step: int, used: int, episode: dict[str, Any], policy_steps: int) -> None:
        """One student episode as it entered the replay at gradient step ``step``: success, sparse
        and shaped return, and how many gradient steps its policy (of ``policy_steps``) was behind."""
        record = {"success": episode_success(episode), "return": float(np.sum(episode["rewards"])),
                  "shaped_return": float(np.sum(episode["shaped_rewards"]))}
        self.event({"kind": "episode", "gradient_steps": step, "episodes_used": used,
                    "policy_lag": step - policy_steps, **record})
        for k in ("return", "shaped_return"):
            self.writer.add_scalar(f"student/{k}", record[k], used)

    def eval(self, step: int, used: int, online: int, result: EvalResult) -> None:
        self.event({"kind": "eval", "gradient_steps": step, "episodes_used": used, "online_episodes": online,
                    **result.as_dict()})
        self.writer.add_scalar("eval/success_vs_gradient_steps", result.success, step)
        self.writer.add_scalar("eval/success_vs_episodes", result.success, used)
        self.writer.flush()
