"""Budget accounting: how a run's episodes and gradient steps are planned and counted.

A run spends ``budget`` episodes: ``n_offline`` teacher episodes (the dataset D,
collected once and shared by every run with the same task/triplet/teacher/count/seed)
and ``n_online`` student episodes (the replay B, each saved to the run directory as it
completes). Episodes used = n_offline + completed student episodes on disk, so a run
that is killed and resumed counts every collected episode exactly once.

Gradient steps of online methods are a pure function of the student's environment
steps: after S steps, ``floor(S * updates_per_step)`` updates are due (plus the
offline phase of methods that have one), which a resumed run recomputes exactly.
"""

from __future__ import annotations

import math


def updates_due(online_env_steps: int, updates_per_step: float, offline_phase: int = 0) -> int:
    """Total gradient steps that should have been taken after ``online_env_steps``."""
    return offline_phase + math.floor(online_env_steps * updates_per_step + 1e-9)


def awac_schedule_steps(offline_phase: int) -> int:
    """Gradient steps that AWAC's schedule (progress 0..1) spans, scaled so that its
    online phase starts after ``offline_phase`` steps: the paper's 500k of 1.1M."""
    return max(1, round(offline_phase * 11 / 5))
