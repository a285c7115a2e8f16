"""Tiny finished runs on ministack, for tests of what reads a run directory."""

from __future__ import annotations

from pathlib import Path

from robotime.config import RunConfig
from robotime.run.loop import train

TINY = dict(hidden=(32, 32), batch_size=16, num_samples=4, eval_episodes=2, eval_episodes_during=1,
            offline_eval_every=5, checkpoint_every=1)


def tiny_run(out: Path, **settings) -> Path:
    """Train (or find finished) a tiny run in ``out``, its teacher data beside it."""
    train(RunConfig(**{**TINY, "dataset_cache": str(out.parent / "datasets"), **settings}), out, show_progress=False)
    return out
