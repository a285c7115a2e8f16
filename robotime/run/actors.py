"""Actors: run one episode with a policy and return it in the episode-store format,
with the behaviour distribution and the teacher's distribution stored for every step
(the teacher's distribution is computed as each step is taken, so that the learner never
calls the teacher). A teacher's distribution that leaves its units is refused before the
episode is returned (``teachers.base.check_teacher_params``)."""

from __future__ import annotations

from typing import Callable

import gymnasium as gym
import numpy as np

from robotime.data.demonstrations import unknown_params
from robotime.distributions import ActionDistribution
from robotime.spaces import batch_obs
from robotime.teachers.base import Teacher, check_teacher_params

# What acts in an episode: one observation to the action taken and the distribution it was drawn from
# (an episode's "behaviour"); not a network (agents.networks.Actor) nor a Ray actor (run/parallel.py).
Behaviour = Callable[[dict[str, np.ndarray]], tuple[np.ndarray, ActionDistribution]]


def teacher_actor(teacher: Teacher, rng: np.random.Generator) -> Behaviour:
    """Act by sampling the teacher's distribution (the offline data's behaviour policy)."""

    def act(obs: dict[str, np.ndarray]) -> tuple[np.ndarray, ActionDistribution]:
        dist = teacher(batch_obs(obs))
        return dist.sample(rng)[0], dist

    return act


def _stack_params(dists: list[ActionDistribution]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([d.params()[k] for d in dists]).astype(np.float32)
            for k in dists[0].params()}


def rollout(env: gym.Env, act: Behaviour, teacher: Teacher | None, seed: int,
            teacher_is_behaviour: bool = False) -> dict:
    """One full episode. With ``teacher_is_behaviour`` the behaviour distributions are the
    teacher's own and are not queried twice; without a teacher (a run on demonstrations alone)
    the teacher's distribution is unknown, NaN (``data.demonstrations.unknown_params``)."""
    obs, _ = env.reset(seed=seed)
    observations, actions, behaviour = [obs], [], []
    rewards, shaped, success, discounts = [], [], [], []
    done = False
    while not done:
        action, dist = act(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        observations.append(obs)
        actions.append(np.asarray(action, np.float32))
        behaviour.append(dist)
        rewards.append(info["sparse_reward"])
        shaped.append(info["shaped_reward"])
        success.append(info["success"])
        discounts.append(0.0 if terminated else 1.0)
        done = terminated or truncated
    stacked_obs = {k: np.stack([o[k] for o in observations]) for k in observations[0]}
    behaviour_params = _stack_params(behaviour)
    if teacher_is_behaviour:
        teacher_params = behaviour_params
    elif teacher is None:
        teacher_params = unknown_params(behaviour[0].layout, len(actions))
    else:
        teacher_params = teacher({k: v[:-1] for k, v in stacked_obs.items()}).params()
    if teacher is not None:
        check_teacher_params(teacher_params)  # before the episode is stored
    return {
        "obs": stacked_obs,
        "actions": np.stack(actions),
        "rewards": np.asarray(rewards, np.float32),
        "shaped_rewards": np.asarray(shaped, np.float32),
        "discounts": np.asarray(discounts, np.float32),
        "success": np.asarray(success, bool),
        "behaviour": behaviour_params,
        "teacher": {k: np.asarray(v, np.float32) for k, v in teacher_params.items()},
    }
