"""Student episodes from Ray actors while the learner trains (``RunConfig.actors`` > 0).

The learner (the run's own process) takes the gradient steps owed for the student steps that
have arrived (``run.budget.updates_due``) and publishes its policy every ``publish_every``
of them. Each actor runs whole episodes in its own simulator, starts each with the newest
policy published, and sends the episode back with the distribution every step was sampled
from: R-CRR's prior and the stored behaviour need that one, not the learner's policy when
the episode arrives.

- **The ratio.** The learner never trains ahead of the episodes it holds (it waits for the
  next), and no episode starts while it owes more than ``max_update_lag`` gradient steps
  (the actors wait), so a finished run has taken the serial loop's gradient steps.
- **The budget.** An episode counts once it is in the run's store. An actor that dies is
  replaced; the episode it had in flight never arrives and is not counted (its seed is not
  used again), so a new one is started in its place. A learner killed at any point takes its
  local Ray and actors with it, and the resumed run starts again from the stored episodes.
- **A hung robot.** With ``episode_timeout``, an episode that has not come back that many
  seconds after it started is a hung actor's: the actor is killed (``ray.kill``) and replaced,
  and the episode is lost as a dead actor's is. The clock starts once the actor is ready
  (built: its start-up, importing JAX and building the networks, is no robot's episode), so
  the timeout bounds the episode alone, its first policy call's compilation included.
- **Pace.** With ``control_hz`` each actor's simulator steps at that rate (run/pace.py).

``EpisodeActor`` is what the learner needs of an actor; ``SimulatorActor`` is one for the
built-in tasks, and a real robot's client could implement the same method.
"""

from __future__ import annotations

import functools
import os
import time
from dataclasses import dataclass
from typing import Any, Protocol

import jax

from robotime.config import RunConfig
from robotime.data.normalization import ObsNormalizer
from robotime.processes import WorkerDied
from robotime.run.actors import rollout
from robotime.run.collect import OBS_MODE_OF_DATA
from robotime.run.contract import critic_support
from robotime.run.pace import Paced
from robotime.run.student import build_learner, student_actor, student_keys, student_view
from robotime.tasks.registry import make_env
from robotime.teachers.registry import make_teacher

ACTOR_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"  # one core per actor
DEATHS_PER_ACTOR = 3  # actors dead or hung, per actor of the run, before the run gives up


@dataclass(frozen=True)
class PublishedPolicy:
    """The student policy as the learner published it after ``gradient_steps`` updates."""

    gradient_steps: int
    actor_params: Any  # host arrays
    normalizer: ObsNormalizer | None
    critic_params: Any = None  # host arrays, where the student acts with the teacher's proposals


class EpisodeActor(Protocol):
    def episode(self, policy: PublishedPolicy, seed: int, key: int) -> dict:
        """One whole student episode from reset ``seed``, acting by ``policy`` with PRNG ``key``,
        in the episode-store format (run/actors.py), behaviour and teacher distributions included."""


class SimulatorActor:
    """An ``EpisodeActor`` of a built-in task: its own simulator, the teacher (each step's
    teacher distribution is stored with the episode) and the student's network."""

    def __init__(self, config: RunConfig, cwd: str) -> None:
        os.chdir(cwd)  # a teacher file or run given by a relative path
        self.env = make_env(config.task, config.triplet, obs_mode=OBS_MODE_OF_DATA[config.obs_mode],
                            image_size=config.image_size, reward="sparse")
        config = critic_support(config, self.env)  # the learner's networks, support included
        self.teacher = make_teacher(config.task, config.teacher, config.triplet)
        self.keys = student_keys(self.env.observation_space, config.obs_mode, config.student_previous_action)
        self.learner = build_learner(config, self.env, self.keys)
        self.previous_action = config.student_previous_action
        if config.control_hz:
            self.env = Paced(self.env, config.control_hz)

    def episode(self, policy: PublishedPolicy, seed: int, key: int) -> dict:
        view = functools.partial(student_view, keys=self.keys, normalizer=policy.normalizer,
                                 previous_action=self.previous_action)
        proposals = None if policy.critic_params is None else (policy.critic_params, self.teacher)
        act = student_actor(self.learner, policy.actor_params, view, jax.random.PRNGKey(key), proposals)
        return rollout(self.env, act, self.teacher, seed=seed)


@dataclass(frozen=True)
class Arrival:
    """An episode back from an actor (``episode`` None: the actor died, or hung, with it in flight)."""

    index: int
    episode: dict | None
    policy_steps: int  # the gradient steps of the policy it was sampled with
    hung: bool = False  # the episode ran past ``episode_timeout`` and its actor was killed


@dataclass
class _Flight:
    """An episode in flight: its actor, its index, its policy's gradient steps, and when its
    clock started (None while its actor is still being built)."""

    actor: Any
    index: int
    policy_steps: int
    since: float | None


class ActorPool:
    """``n`` Ray actors (``SimulatorActor``), each with at most one episode in flight; one that
    dies, or whose episode runs past ``episode_timeout`` (module docstring), is replaced by a new
    one (in the driver's Ray, which ``ray_engine.ray_session`` opens)."""

    def __init__(self, config: RunConfig, n: int) -> None:
        import ray  # only a run with actors pays for importing it

        self._ray, self._config, self._created = ray, config, 0
        self._timeout: float | None = config.episode_timeout
        self._actor_class = ray.remote(num_cpus=1, max_restarts=0)(SimulatorActor)
        self.deaths = self.hangs = 0
        self._building: dict[Any, Any] = {}  # actor -> the ref it answers once built (with a timeout only)
        self._idle = [self._new_actor() for _ in range(n)]
        self._flight: dict[Any, _Flight] = {}  # episode ref -> its flight

    def _new_actor(self) -> Any:
        self._created += 1
        actor = self._actor_class.options(name=f"robotime-actor-{self._created}",
                                          runtime_env={"env_vars": {"XLA_FLAGS": ACTOR_XLA_FLAGS}}
                                          ).remote(self._config, os.getcwd())
        if self._timeout is not None:
            self._building[actor] = actor.__ray_ready__.remote()  # every Ray actor's: answers once it is built
        return actor

    @property
    def idle(self) -> int:
        return len(self._idle)

    @property
    def in_flight(self) -> int:
        return len(self._flight)

    def start(self, policy_ref: Any, policy_steps: int, index: int, seed: int, key: int) -> None:
        """Episode ``index`` from reset ``seed`` on an idle actor, with the policy ``policy_ref`` holds."""
        actor = self._idle.pop()
        since = None if actor in self._building else time.monotonic()
        self._flight[actor.episode.remote(policy_ref, seed, key)] = _Flight(actor, index, policy_steps, since)

    def arrivals(self, wait: bool) -> list[Arrival]:
        """The episodes sent back (at least one when ``wait``), and those lost with an actor that
        died or hung."""
        while self._flight:
            self._start_clocks()
            refs = list(self._flight)
            if wait:
                building = [self._building[f.actor] for f in self._flight.values() if f.actor in self._building]
                self._ray.wait(refs + building, num_returns=1, timeout=self._until_timeout())
                self._start_clocks()
            done, _ = self._ray.wait(refs, num_returns=len(refs), timeout=0)  # every one back by now
            arrived = [self._arrival(ref) for ref in done] + self._hung()
            if arrived or not wait:
                return arrived
        return []

    def _arrival(self, ref: Any) -> Arrival:
        flight = self._flight.pop(ref)
        try:
            episode = self._ray.get(ref)
        except self._ray.exceptions.RayActorError:
            self._replace(flight.actor, hung=False)
            return Arrival(flight.index, None, flight.policy_steps)
        except self._ray.exceptions.RayTaskError as err:  # the episode raised: the user sees its own error
            raise err.cause from None
        self._idle.append(flight.actor)
        return Arrival(flight.index, episode, flight.policy_steps)

    def _start_clocks(self) -> None:
        """The episodes of the actors built since the last look start their clocks now."""
        if not self._building:
            return
        built, _ = self._ray.wait(list(self._building.values()), num_returns=len(self._building), timeout=0)
        for actor in [a for a, ref in self._building.items() if ref in built]:
            del self._building[actor]
            for flight in self._flight.values():
                if flight.actor == actor and flight.since is None:
                    flight.since = time.monotonic()

    def _until_timeout(self) -> float | None:
        """Seconds until the first episode in flight runs out of time (None: none can yet)."""
        starts = [f.since for f in self._flight.values() if f.since is not None]
        if self._timeout is None or not starts:
            return None
        return max(0.0, min(starts) + self._timeout - time.monotonic())

    def _hung(self) -> list[Arrival]:
        """The episodes past the timeout, their actors killed and replaced."""
        if self._timeout is None:
            return []
        now = time.monotonic()
        late = [ref for ref, f in self._flight.items() if f.since is not None and now - f.since > self._timeout]
        lost = []
        for ref in late:
            flight = self._flight.pop(ref)
            self._replace(flight.actor, hung=True)
            lost.append(Arrival(flight.index, None, flight.policy_steps, hung=True))
        return lost

    def _replace(self, lost: Any, hung: bool) -> None:
        self._ray.kill(lost)
        self._building.pop(lost, None)
        if hung:
            self.hangs += 1
        else:
            self.deaths += 1
        if self.deaths + self.hangs > DEATHS_PER_ACTOR * (len(self._idle) + len(self._flight) + 1):
            raise WorkerDied(f"{self.deaths} actors died (killed, or out of memory) and {self.hangs} hung (no episode "
                             f"within episode_timeout={self._timeout}); run the same command again: the run resumes "
                             "with every episode it stored")
        self._idle.append(self._new_actor())

    def close(self) -> None:
        for actor in self._idle + [f.actor for f in self._flight.values()]:
            self._ray.kill(actor)
        self._idle, self._flight, self._building = [], {}, {}
