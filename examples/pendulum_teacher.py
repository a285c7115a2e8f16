"""A PD teacher for Gymnasium's InvertedPendulum-v5, named on robotime's command line as
``examples/pendulum_teacher.py:pd`` (README, "Bring your own environment and teacher"):

    robotime train --env InvertedPendulum-v5 --teacher examples/pendulum_teacher.py:pd --method r-crr \\
        --budget 20 --critic-v-min 0 --critic-v-max 100 --out runs/pend

InvertedPendulum-v5 rewards every step the pole stays up (1, and 0 when it falls) and declares no
reward bounds, hence the critic's support [0, 100] at the discount 0.99; its dense reward gets
one-step TD targets by itself (robotime/run/env_defaults.py).
"""

from __future__ import annotations

import numpy as np

from robotime.distributions import ActionDistribution

GAINS = np.array([1.0, 10.0, 1.0, 1.0], np.float32)  # cart position, pole angle, cart velocity, pole velocity
FORCE = 3.0  # the env's action bounds are [-3, 3]: the teacher's [-1, 1] stands for them
STD = 0.1  # the teacher's spread, in the policy's units


def pd(obs: dict[str, np.ndarray]) -> ActionDistribution:
    """Push the cart under the falling pole: a force proportional to the pole's angle and the cart's
    position and to their velocities, for a batch of observations (the env's Box, robotime's key
    ``state``), in the policy's units (force / 3)."""
    state = np.asarray(obs["state"], np.float32)
    mean = np.clip(state @ GAINS / FORCE, -1.0, 1.0)[:, None]
    return ActionDistribution(mean, np.full_like(mean, STD), np.zeros((len(state), 0), np.float32))
