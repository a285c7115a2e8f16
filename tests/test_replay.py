"""In-memory replay and mixed sampling (robotime.data.replay)."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic import synthetic_episode

from robotime.data.episodes import EpisodeFormatError
from robotime.data.replay import MixedSampler, Replay


def tagged_episode(rng: np.random.Generator, length: int, tag: float, **fields: np.ndarray) -> dict:
    """A synthetic episode whose observations say (tag, t) in ``proprio[:, :2]``."""
    episode = synthetic_episode(rng, length)
    episode["obs"]["proprio"][:, 0] = tag
    episode["obs"]["proprio"][:, 1] = np.arange(length + 1)
    for key, value in fields.items():
        episode[key] = np.asarray(value, np.float32)
    return episode


def reference(episode: dict, t: int, n: int, gamma: float, key: str = "rewards") -> tuple[float, float, int]:
    """(return, bootstrap discount, next t) by the definition, one loop per step."""
    r, d = episode[key], episode["discounts"]
    m = min(n, len(r) - t)
    ret, survive = 0.0, 1.0
    for k in range(m):
        ret += gamma**k * survive * r[t + k]
        survive *= d[t + k]
    return ret, gamma**m * survive, t + m


def rows(batch: dict) -> list[tuple[int, int]]:
    """(tag, t) of each batch row."""
    return [(int(a), int(b)) for a, b in batch["obs"]["proprio"][:, :2]]


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def test_n_step_targets_worked_by_hand(rng: np.random.Generator) -> None:
    # T = 4, rewards 1, 2, 3, 4, the env discount 0 after step 1 (a true terminal), γ = 0.5, n = 2:
    # t=0: 1 + .5·1·2 = 2,  boot .25·1·0 = 0,  next 2
    # t=1: 2 + .5·0·3 = 2,  boot .25·0·1 = 0,  next 3
    # t=2: 3 + .5·1·4 = 5,  boot .25·1·1 = .25, next 4 (the final observation)
    # t=3: 4 (window cut by the episode end), boot .5·1 = .5, next 4
    episode = tagged_episode(rng, 4, 7.0, rewards=[1, 2, 3, 4], discounts=[1, 0, 1, 1])
    replay = Replay.from_episodes([episode], offline=False)
    assert replay.capacity == 5
    batch = replay.sample(rng, 400, n_step=2, discount=0.5)
    expected = {0: (2.0, 0.0, 2), 1: (2.0, 0.0, 3), 2: (5.0, 0.25, 4), 3: (4.0, 0.5, 4)}
    assert {t for _, t in rows(batch)} == set(expected)
    for i, (tag, t) in enumerate(rows(batch)):
        ret, boot, nxt = expected[t]
        assert tag == 7 and batch["returns"][i] == ret and batch["bootstrap_discount"][i] == boot
        np.testing.assert_array_equal(batch["next_obs"]["proprio"][i], episode["obs"]["proprio"][nxt])
        np.testing.assert_array_equal(batch["actions"][i], episode["actions"][t])
        for dist in ("behaviour", "teacher"):
            for param, value in episode[dist].items():
                np.testing.assert_array_equal(batch[dist][param][i], value[t])
        # the teacher at the next observation, stored for every step but the final observation's
        assert batch["next_teacher_valid"][i] == (nxt < 4)
        if nxt < 4:
            for param, value in episode["teacher"].items():
                np.testing.assert_array_equal(batch["next_teacher"][param][i], value[nxt])
    assert not batch["from_offline"].any()


@pytest.mark.parametrize(("n", "key"), [(1, "rewards"), (3, "shaped_rewards"), (12, "rewards")])
def test_n_step_matches_definition_across_wraparound(rng: np.random.Generator, n: int, key: str) -> None:
    episodes = [
        tagged_episode(rng, 10, i, rewards=rng.normal(size=10), discounts=rng.random(10) > 0.2) for i in range(5)
    ]
    replay = Replay(25)  # 2 episodes of 11 rows fit: adding more evicts and wraps around the ring
    for episode in episodes:
        replay.add_episode(episode)
    assert (replay.num_episodes, replay.num_steps) == (2, 20)
    batch = replay.sample(rng, 500, n_step=n, discount=0.9, reward_key=key)
    assert {tag for tag, _ in rows(batch)} == {3, 4}
    for i, (tag, t) in enumerate(rows(batch)):
        ret, boot, nxt = reference(episodes[tag], t, n, 0.9, key)
        assert batch["returns"][i] == pytest.approx(ret, rel=1e-5, abs=1e-6)
        assert batch["bootstrap_discount"][i] == pytest.approx(boot, rel=1e-5, abs=1e-7)
        for obs_key, value in episodes[tag]["obs"].items():
            np.testing.assert_array_equal(batch["obs"][obs_key][i], value[t])
            np.testing.assert_array_equal(batch["next_obs"][obs_key][i], value[nxt])


def test_sampling_is_uniform_over_steps(rng: np.random.Generator) -> None:
    replay = Replay(100)
    for length in (3, 7, 10):
        replay.add_episode(tagged_episode(rng, length, length))
    counts: dict[tuple[int, int], int] = {}
    for row in rows(replay.sample(rng, 40_000, n_step=1, discount=1.0)):
        counts[row] = counts.get(row, 0) + 1
    assert len(counts) == 20  # every step, never a final observation as a start
    assert all(abs(c - 2000) < 300 for c in counts.values())


def test_images_are_gathered(rng: np.random.Generator) -> None:
    episode = synthetic_episode(rng, 6, image_size=8)
    replay = Replay.from_episodes([episode], offline=True)
    batch = replay.sample(rng, 50, n_step=6, discount=0.9)
    assert batch["obs"]["camera_left"].dtype == np.uint8 and batch["obs"]["camera_left"].shape == (50, 8, 8, 3)
    np.testing.assert_array_equal(batch["next_obs"]["camera_right"], np.broadcast_to(episode["obs"]["camera_right"][6], (50, 8, 8, 3)))
    assert batch["from_offline"].all()


def test_add_episode_errors(rng: np.random.Generator) -> None:
    replay = Replay(10)
    with pytest.raises(ValueError, match="needs 11 rows"):
        replay.add_episode(synthetic_episode(rng, 10))
    replay.add_episode(synthetic_episode(rng, 3))
    other = synthetic_episode(rng, 3, image_size=8)
    with pytest.raises(EpisodeFormatError, match="unknown"):
        replay.add_episode(other)
    with pytest.raises(ValueError, match="empty Replay"):
        Replay(10).sample(rng, 4, 1, 0.9)


def mixed(rng: np.random.Generator, fraction) -> MixedSampler:
    offline = Replay.from_episodes([tagged_episode(rng, 5, 1) for _ in range(3)], offline=True)
    online = Replay(100)
    online.add_episode(tagged_episode(rng, 5, 2))
    return MixedSampler(offline, online, fraction)


@pytest.mark.parametrize(("fraction", "batch_size", "k"), [(0.5, 64, 32), (1 / 3, 10, 3), (0.25, 6, 2), (0.0, 8, 0), (1.0, 8, 8)])
def test_mixed_batch_ratio_is_exact(rng: np.random.Generator, fraction: float, batch_size: int, k: int) -> None:
    batch = mixed(rng, fraction).sample(rng, batch_size, n_step=3, discount=0.99)
    expected = np.arange(batch_size) < k
    np.testing.assert_array_equal(batch["from_offline"], expected)
    np.testing.assert_array_equal([tag for tag, _ in rows(batch)], np.where(expected, 1, 2))


def test_mixed_schedule_is_respected(rng: np.random.Generator) -> None:
    sampler = mixed(rng, lambda step: min(1.0, step / 100))
    for step, k in [(0, 0), (50, 32), (75, 48), (100, 64), (1000, 64)]:
        assert sampler.sample(rng, 64, 2, 0.99, step=step)["from_offline"].sum() == k
    with pytest.raises(ValueError, match="pass step="):
        sampler.sample(rng, 64, 2, 0.99)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        mixed(rng, lambda step: 2.0).sample(rng, 8, 1, 0.9, step=0)


def test_mixed_with_an_empty_source(rng: np.random.Generator) -> None:
    offline = Replay.from_episodes([tagged_episode(rng, 5, 1)], offline=True)
    assert MixedSampler(offline, Replay(50), 0.5).sample(rng, 16, 2, 0.9)["from_offline"].all()
    online = Replay(50)
    online.add_episode(tagged_episode(rng, 5, 2))
    assert not MixedSampler(Replay(50, offline=True), online, 0.5).sample(rng, 16, 2, 0.9)["from_offline"].any()
    with pytest.raises(ValueError, match="both"):
        MixedSampler(Replay(50, offline=True), Replay(50), 0.5).sample(rng, 16, 2, 0.9)


def test_mixed_checks_its_sources(rng: np.random.Generator) -> None:
    with pytest.raises(ValueError, match="offline=True"):
        MixedSampler(Replay(50), Replay(50), 0.5)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        MixedSampler(Replay(50, offline=True), Replay(50), 1.5)
    offline = Replay.from_episodes([synthetic_episode(rng, 3)], offline=True)
    online = Replay.from_episodes([synthetic_episode(rng, 3, image_size=8)], offline=False)
    with pytest.raises(ValueError, match="different observations"):
        MixedSampler(offline, online, 0.5).sample(rng, 4, 1, 0.9)
