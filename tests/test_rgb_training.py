"""Training on RGB-stacking with the released specialist as the teacher, relabelled at
insertion: state and vision students through the same run loop (episodes shortened so
that the test stays small; ``robotime train --task rgb-stacking`` runs full episodes)."""

import os

import numpy as np
import pytest

from robotime.config import RunConfig
from robotime.data.episodes import EpisodeStore
from robotime.run.loop import train
from robotime.teachers.rgb_stacking_specialists import SpecialistTeacher, resolve_directory

pytestmark = pytest.mark.skipif(not resolve_directory().exists(),
                                reason=f"the released specialists are not at {resolve_directory()}")

SMALL = dict(task="rgb-stacking", triplet="1", teacher="mastery", budget=2, offline_fraction=0.5, hidden=(32, 32),
             batch_size=8, num_samples=4, eval_episodes=1, eval_episodes_during=1, offline_updates=4,
             updates_per_step=0.1)


def _env(obs_mode: str):
    from robotime.tasks.rgb_stacking.env import RGBStackingEnv

    return RGBStackingEnv(triplet="1", obs_mode=obs_mode, image_size=32, episode_steps=12)


@pytest.mark.parametrize("method, obs_mode, env_mode", [("r-crr", "state", "state"), ("bc", "vision", "both")])
def test_a_small_run_trains_on_rgb_stacking_with_the_specialist(tmp_path, method, obs_mode, env_mode):
    if obs_mode == "vision" and os.environ.get("MUJOCO_GL") not in ("egl", "osmesa", "glfw"):
        pytest.skip("vision needs a MuJoCo GL backend (set MUJOCO_GL=egl with EGL/Mesa installed)")
    fraction = 1.0 if method == "bc" else 0.5
    config = RunConfig(**{**SMALL, "method": method, "obs_mode": obs_mode, "offline_fraction": fraction,
                          "image_size": 32, "dataset_cache": str(tmp_path / "d")})
    teacher = SpecialistTeacher("1")
    result = train(config, tmp_path / "run", env=_env(env_mode), teacher=teacher, show_progress=False)
    assert result["episodes_used"] == 2 and result["gradient_steps"] > 0
    offline = EpisodeStore(tmp_path / "run" / "offline")
    episode, _ = offline.load(offline.indices()[0])
    # relabelled at insertion: the stored teacher parameters are the specialist's on the stored states
    obs0 = {k: v[:1] for k, v in episode["obs"].items()}
    stored = {k: v[:1] for k, v in episode["teacher"].items()}
    expected = teacher(obs0).params()
    for k in expected:
        np.testing.assert_allclose(stored[k], expected[k], rtol=1e-5, atol=1e-6)
    if obs_mode == "vision":
        assert episode["obs"]["basket_front_left"].shape[1:] == (32, 32, 3)
