"""A robot's pace: each step of an environment takes its control period of wall-clock time.

``Paced(env, hz)`` makes every ``step`` last at least ``1 / hz`` seconds of ``time.monotonic``,
sleeping whatever the simulator left of the period, so that a simulator spends the wall-clock
time a robot at that control rate would (``RunConfig.control_hz``, ``robotime train
--control-hz``). A step slower than its period is not slowed further: it is counted in
``overruns``, and the robot time stays the period's.

- **Robot time.** ``robot_seconds`` is the steps taken times the period: what these steps cost
  a robot, whatever the simulator's own speed.
- **What the period covers.** It is counted from the call of ``step`` to its return; the
  policy's time between steps comes on top (a robot that computes its next action while the
  last one runs would spend the period alone). ``reset`` is not paced: a robot's reset takes
  its own time, which no control rate sets.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym


class Paced(gym.Wrapper):
    """``env`` stepping at ``hz`` steps a second at most (module docstring)."""

    def __init__(self, env: gym.Env, hz: float) -> None:
        if not hz > 0:
            raise ValueError(f"a control rate is a positive number of steps a second; got {hz!r}")
        super().__init__(env)
        self.hz, self.period = float(hz), 1.0 / float(hz)
        self.steps = 0  # steps taken through this wrapper
        self.overruns = 0  # of them, the steps that took longer than the period by themselves

    @property
    def robot_seconds(self) -> float:
        """The robot time of the steps taken: steps times the period."""
        return self.steps * self.period

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        deadline = time.monotonic() + self.period
        result = self.env.step(action)
        self.steps += 1
        now = time.monotonic()
        if now >= deadline:
            self.overruns += 1
        while now < deadline:  # a sleep may end a little early
            time.sleep(deadline - now)
            now = time.monotonic()
        return result
