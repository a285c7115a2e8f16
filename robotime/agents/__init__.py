"""Learner core: networks, distributional critic, Eq. (eqw) objective, method table, learner."""

from robotime.agents.critic import CriticConfig
from robotime.agents.learner import Learner, LearnerConfig, LearnerState
from robotime.agents.methods import METHODS, AwacSchedule, Method, get_method, sample_prior
from robotime.agents.networks import NetworkConfig, make_obs_spec

__all__ = [
    "AwacSchedule",
    "CriticConfig",
    "Learner",
    "LearnerConfig",
    "LearnerState",
    "METHODS",
    "Method",
    "NetworkConfig",
    "get_method",
    "make_obs_spec",
    "sample_prior",
]
