"""Named bundles of run settings, and study rows that are a method with presets.

- ``paper``: the paper's training (Lee et al. 2021, appendix): batches of 64, half teacher and
  half student transitions, one gradient step per 5 student steps, 1M gradient steps for the
  offline-only methods, one critic without LayerNorm and without proposals, a randomly initialised actor.
- ``rlpd``: RLPD's critic (Ball et al. 2023): LayerNorm, an ensemble of 10 whose TD target
  takes the lowest-valued of a random 2, 20 gradient steps per student step, fused 20 to a call.
- ``ibrl``: IBRL's proposal rule (Hu et al. 2023): the teacher proposes beside the actor, the
  critic chooses (``CriticConfig.teacher_proposals``); ``no-proposals``: the actor's actions alone.
- ``from-teacher``: the student's actor starts from the teacher's weights
  (``TrainingConfig.actor_init``, ``robotime.run.warm_start``); ``scratch``: from random ones.

``robotime train --preset NAME`` starts from a preset and the flags given override it. A
study's row ``METHOD+PRESET[+PRESET...]`` (``r-crr+paper``) is that method with those presets
applied in order over the study's shared settings: the presets make the row what it is.
"""

from __future__ import annotations

from typing import Any

from robotime.agents.methods import get_method
from robotime.config import ConfigError, unused_part_settings

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {"batch_size": 64, "offline_batch_fraction": 0.5, "updates_per_step": 0.2, "fused_updates": 1,
              "offline_updates": 1_000_000, "critic_layer_norm": False, "ensemble": 1, "teacher_proposals": False,
              "actor_init": "random"},
    "rlpd": {"critic_layer_norm": True, "ensemble": 10, "ensemble_subset": 2, "updates_per_step": 20.0,
             "fused_updates": 20},
    "ibrl": {"teacher_proposals": True},
    "no-proposals": {"teacher_proposals": False},
    "from-teacher": {"actor_init": "teacher"},
    "scratch": {"actor_init": "random"},
}


def preset_settings(names: list[str] | tuple[str, ...], method: str) -> dict[str, Any]:
    """The settings of ``names`` applied in order (a later preset's value wins), less those of
    the parts that ``method`` has no use for (the paper's critic settings for BC, say)."""
    unknown = [n for n in names if n not in PRESETS]
    if unknown:
        raise ConfigError(f"unknown preset {unknown[0]!r}: choose among {sorted(PRESETS)}")
    settings: dict[str, Any] = {}
    for name in names:
        settings |= PRESETS[name]
    unused = unused_part_settings(get_method(method))
    return {name: value for name, value in settings.items() if name not in unused}


def split_row(row: str) -> tuple[str, dict[str, Any]]:
    """A study row ``METHOD+PRESET...`` -> (the method, its presets' settings)."""
    method, *presets = row.split("+")
    return method, preset_settings(presets, method)
