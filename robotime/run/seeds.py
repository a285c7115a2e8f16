"""The seeds of a run's student episodes: the reset seed of each and the PRNG seed its actions
are sampled with, functions of the run's seed and the episode's index alone, so the serial loop
and the actors (run/parallel.py) act episode ``i`` alike. (Teacher episodes are seeded in
run/collect.py, evaluation episodes in run/evaluate.py.)"""

from __future__ import annotations


def online_seed(seed: int, slot: int) -> int:
    """The reset seed of student episode ``slot`` of a run with seed ``seed``."""
    return 500_000_000 + seed * 1_000_003 + slot


def online_key(seed: int, slot: int) -> int:
    """The PRNG seed the student samples its actions with in student episode ``slot``."""
    return seed * 104_729 + slot
