"""Action layouts: the stacking tasks' runs are what they were before layouts were general,
and an environment with any number of continuous dimensions and no gripper trains end to end."""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from robotime.config import RunConfig
from robotime.run.loop import train

PINNED = Path(__file__).parent / "data" / "pinned_runs.json"
METRICS = ("actor_loss", "critic_loss", "q_mean", "weight_ess", "policy_std", "kl_mean", "temperature")


def _short_run(tmp_path: Path, method: str) -> dict:
    config = RunConfig(method=method, budget=4, offline_fraction=0.5, updates_per_step=1.0, hidden=(32, 32),
                       batch_size=16, num_samples=4, eval_episodes=2, eval_episodes_during=1, eval_every=100,
                       offline_eval_every=5, dataset_cache=str(tmp_path / "datasets"))
    result = train(config, tmp_path / method, show_progress=False)
    events = [json.loads(line) for line in (tmp_path / method / "metrics.jsonl").read_text().splitlines()]
    last = [e for e in events if e["kind"] == "train"][-1]
    return {"gradient_steps": result["gradient_steps"], "final_success": result["final_success"],
            **{k: last[k] for k in METRICS if k in last}}


@pytest.mark.parametrize("method", ["r-crr", "r-mpo"])
def test_a_short_stacking_run_has_the_metrics_it_had_before_layouts_were_general(tmp_path, method):
    got = _short_run(tmp_path, method)
    if os.environ.get("ROBOTIME_RECORD_PINNED"):
        pinned = json.loads(PINNED.read_text()) if PINNED.exists() else {}
        PINNED.write_text(json.dumps({**pinned, method: got}, indent=1, sort_keys=True) + "\n")
    want = json.loads(PINNED.read_text())[method]
    assert got.keys() == want.keys()
    for key, value in want.items():
        assert got[key] == pytest.approx(value, rel=1e-4, abs=1e-5), key
