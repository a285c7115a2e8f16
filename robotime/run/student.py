"""The student as the run's learner process and its actors both build it: the observations it
sees (``student_keys``, ``student_view``), its networks and update (``build_learner``) and how it
acts online (``student_actor``, with the teacher's proposals where the run takes them)."""

from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import gymnasium as gym
import jax
import numpy as np

from robotime.agents.learner import Learner
from robotime.config import ConfigError, RunConfig
from robotime.data.normalization import ObsNormalizer
from robotime.distributions import ActionDistribution
from robotime.gripper import DeterministicController
from robotime.run.actors import Behaviour
from robotime.run.budget import awac_schedule_steps
from robotime.spaces import PREVIOUS_ACTION, action_layout, batch_obs
from robotime.teachers.base import Teacher


def student_keys(space: gym.spaces.Dict, obs_mode: str, previous_action: str = "none") -> tuple[str, ...]:
    """The observation keys a student sees: every vector key (state), or the cameras
    plus ``proprio`` (vision). The ``previous_action`` key is left out unless the argument
    ``previous_action`` (``RunConfig.student_previous_action``) is "gripper" or "all": a
    student imitating a smooth teacher learns to repeat its last action (the copycat
    problem) and freezes wherever it once paused."""
    images = [k for k, s in space.items() if len(s.shape) == 3]
    vectors = [k for k, s in space.items() if len(s.shape) == 1 and k != PREVIOUS_ACTION]
    if obs_mode == "vision":
        if not images:
            raise ConfigError("obs_mode='vision' needs camera observations; the environment has none "
                              f"(keys {sorted(space)}); make it with cameras or use obs_mode='state'")
        keys = images + [k for k in vectors if k == "proprio"]
    else:
        keys = vectors
    if previous_action != "none":
        if PREVIOUS_ACTION not in space.spaces:
            raise ConfigError(f"student_previous_action={previous_action!r} needs a {PREVIOUS_ACTION!r} "
                              f"observation; the environment has {sorted(space)}: use 'none'")
        keys.append(PREVIOUS_ACTION)
    return tuple(keys)


def build_learner(config: RunConfig, env: gym.Env, keys: Sequence[str]) -> Learner:
    """The learner of ``config``'s method for ``env``'s spaces; the student sees ``keys``."""
    c, method = config, config.method_row()
    learner = c.learner
    network = dataclasses.replace(learner.network, action=action_layout(env))
    schedule = {"schedule_steps": awac_schedule_steps(c.offline_updates)} if method.schedule else {}
    cfg = dataclasses.replace(learner, network=network, **schedule)
    spec = dict(env.observation_space.spaces)
    if c.student_previous_action == "gripper":
        spec[PREVIOUS_ACTION] = ((1,), np.float32)
    return Learner(method, spec, cfg, obs_keys=tuple(keys))


def student_view(obs: dict[str, np.ndarray], keys: Sequence[str], normalizer: ObsNormalizer | None,
                 previous_action: str) -> dict[str, np.ndarray]:
    """What the student networks see of batched ``obs``: its keys, vector ones normalised
    (``normalizer`` None only before the first episode of a run without teacher data) and
    float32 whatever the environment gives (a Gymnasium MuJoCo task's float64: the networks
    compute in float32, ``agents.networks.input_dtype``), and of ``previous_action`` only the
    gripper command where ``previous_action`` is "gripper"."""
    seen = {k: obs[k] for k in keys} if normalizer is None else normalizer(obs, keys)
    seen = {k: np.asarray(v, np.float32) if np.issubdtype(np.asarray(v).dtype, np.floating) else v
            for k, v in seen.items()}
    if previous_action == "gripper":
        seen[PREVIOUS_ACTION] = seen[PREVIOUS_ACTION][..., -1:]
    return seen


def student_actor(learner: Learner, actor_params: object, view: Callable[[dict], dict], key: jax.Array,
                  proposals: tuple[object, Teacher] | None = None) -> Behaviour:
    """Act online as the student does: a sample of its policy at ``actor_params``, with the
    distribution it was sampled from (the step's behaviour distribution). With ``proposals``
    ``(critic_params, teacher)`` (``CriticConfig.teacher_proposals``, IBRL), a sample of the
    teacher's distribution stands beside it and the critic takes the higher-valued of the two;
    the behaviour stored is the distribution of the action taken."""
    counter = iter(range(1 << 30))
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)))  # the teacher's samples

    def act(obs: dict[str, np.ndarray]) -> tuple[np.ndarray, ActionDistribution]:
        batched = batch_obs(obs)
        seen = view(batched)
        action, params = learner.act(actor_params, seen, jax.random.fold_in(key, next(counter)))
        action, student = np.asarray(action[0]), ActionDistribution.from_params(jax.device_get(params))
        if proposals is None:
            return action, student
        critic_params, teacher = proposals
        taught = teacher(batched)
        proposal = taught.sample(rng)[0].astype(np.float32)
        q = np.asarray(learner.q_values(critic_params, seen, np.stack([action, proposal])[None]))[0]
        return (proposal, taught) if q[1] > q[0] else (action, student)

    return act


class ProposalController:
    """IBRL's deployment: the student's deployed controller and the teacher's side by side, the
    critic ``q_values(obs, actions (2, action_dims)) -> (2,)`` taking the higher-valued of their
    actions at each step. Both controllers advance every step, each gripper rule following its
    own proposals; ``reset()`` at an episode's start resets both."""

    def __init__(self, student: DeterministicController, teacher: DeterministicController,
                 q_values: Callable[[dict, np.ndarray], np.ndarray]) -> None:
        self.student, self.teacher, self.q_values = student, teacher, q_values

    def reset(self) -> None:
        self.student.reset()
        self.teacher.reset()

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        proposals = np.stack([self.student(obs), self.teacher(obs)]).astype(np.float32)
        q = self.q_values(obs, proposals)
        return proposals[1] if q[1] > q[0] else proposals[0]
