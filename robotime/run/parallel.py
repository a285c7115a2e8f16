"""The fleet's actors: Ray actors (robots), each with its own environment, acting the budget's
episodes, teacher and student, while the learner trains (``RunConfig.actors`` > 0).

The learner (the run's own process) gives each idle actor an ``Order``: teacher episode ``i``,
into slot ``i`` of the teacher data's store, from that slot's reset seed and PRNG
(run/collect.py), or student episode ``i``, from the serial loop's seeds of slot ``i``
(run/seeds.py), acting by the newest policy the learner published (every ``publish_every``
gradient steps). An actor runs the whole episode in its own simulator and sends it back with
the distribution every step was sampled from: R-CRR's prior and the stored behaviour need that
one, not the learner's policy when the episode arrives. How the learner spends the episodes
(teacher episodes first, then the student's while it trains) is run/fleet.py's and run/loop.py's.

- **The budget.** An episode counts once it is in its store. An actor that dies is replaced;
  the episode it had in flight never arrives and is not counted: a student episode's index is
  not started again (a new one takes its place), a teacher episode's slot is collected again
  from the same start (a slot is the same episode whoever collects it). A learner killed at any
  point takes its local Ray and actors with it, and the resumed run starts again from the
  stored episodes.
- **A hung robot.** With ``episode_timeout``, an episode that has not come back that many
  seconds after it started is a hung actor's: the actor is killed (``ray.kill``) and replaced,
  and the episode is lost as a dead actor's is. The clock starts once the actor is ready
  (built: its start-up, importing JAX and building the networks, is no robot's episode), so
  the timeout bounds the episode alone, its first policy call's compilation included.
- **Placement.** With ``actor_resources``, actor ``i`` (and each actor replacing it) takes one
  unit of the ``i``-th custom resource, so Ray starts it on the node that holds it: a robot's
  own computer, joined to the cluster with that resource. Each actor, once built, says where
  Ray put it (``SimulatorActor.ready``: its node and its resources), which the run records as
  an ``actor_ready`` event; ``actor_died`` and ``actor_hung`` are recorded alike.
- **Pace.** With ``control_hz`` each actor's simulator steps at that rate (run/pace.py).

``EpisodeActor`` is what the learner needs of an actor; ``SimulatorActor`` is one for the
built-in tasks, and a real robot's client could implement the same methods.
"""

from __future__ import annotations

import functools
import os
import time
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import jax

from robotime.config import RunConfig
from robotime.data.normalization import ObsNormalizer
from robotime.processes import WorkerDied
from robotime.run.actors import rollout
from robotime.run.collect import OBS_MODE_OF_DATA, teacher_episode
from robotime.run.contract import critic_support
from robotime.run.pace import Paced
from robotime.run.seeds import online_key, online_seed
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

    def teacher_episode(self, seed: int, slot: int) -> dict:
        """Teacher episode ``slot`` of the dataset with seed ``seed`` (``run.collect.teacher_episode``)."""

    def ready(self) -> dict:
        """Where the actor runs, once it is built: its ``node`` and the ``resources`` it holds."""


class SimulatorActor:
    """An ``EpisodeActor`` of a built-in task: its own simulator, the teacher (each step's
    teacher distribution is stored with the episode) and the student's network."""

    def __init__(self, config: RunConfig, cwd: str) -> None:
        if os.path.isdir(cwd):  # the driver's directory, where a relative teacher path points (on its machine)
            os.chdir(cwd)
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

    def teacher_episode(self, seed: int, slot: int) -> dict:
        return teacher_episode(self.env, self.teacher, seed, slot)

    def ready(self) -> dict:
        import ray  # this runs in a Ray worker

        context = ray.get_runtime_context()
        return {"node": ray.util.get_node_ip_address(), "resources": context.get_assigned_resources()}


@dataclass(frozen=True)
class Order:
    """An episode for an actor to act: student episode ``index`` acting by the policy that
    ``policy`` (a Ray reference to a ``PublishedPolicy``) holds, after ``policy_steps`` gradient
    steps, or with ``policy`` None the teacher episode of store slot ``index``."""

    index: int
    policy: Any = None
    policy_steps: int = 0

    @property
    def kind(self) -> str:
        return "teacher" if self.policy is None else "student"


@dataclass(frozen=True)
class Arrival:
    """An order's episode back from an actor (``episode`` None: the actor died, or hung, with it)."""

    order: Order
    episode: dict | None


@dataclass
class _Flight:
    """An episode in flight: its actor, its order, and when its clock started (None while its
    actor is still being built)."""

    actor: Any
    order: Order
    since: float | None


class ActorPool:
    """``n`` Ray actors (``SimulatorActor``), each with at most one episode in flight; one that
    dies, or whose episode runs past ``episode_timeout`` (module docstring), is replaced by a new
    one on the same robot's resource (in the driver's Ray, which ``ray_engine.ray_session``
    opens). ``record`` gets the fleet's events: each actor ready, dead or hung."""

    def __init__(self, config: RunConfig, n: int, record: Callable[[dict], None]) -> None:
        import ray  # only a run with actors pays for importing it

        self._ray, self._config, self._record, self._created = ray, config, record, 0
        self._timeout: float | None = config.episode_timeout
        self._resources = config.acting.actor_resource_names
        self._actor_class = ray.remote(num_cpus=1, max_restarts=0)(SimulatorActor)
        self.size, self.deaths, self.hangs = n, 0, 0
        self._robot: dict[Any, int] = {}  # actor -> the robot it is (its index among the n)
        self._name: dict[Any, str] = {}
        self._building: dict[Any, Any] = {}  # actor -> its ``ready`` reference, until it answers
        self._idle = [self._new_actor(robot) for robot in range(n)]
        self._flight: dict[Any, _Flight] = {}  # episode ref -> its flight

    def _new_actor(self, robot: int) -> Any:
        self._created += 1
        name = f"robotime-actor-{self._created}"
        placement = {"resources": {self._resources[robot]: 1}} if self._resources else {}
        actor = self._actor_class.options(name=name, runtime_env={"env_vars": {"XLA_FLAGS": ACTOR_XLA_FLAGS}},
                                          **placement).remote(self._config, os.getcwd())
        self._robot[actor], self._name[actor] = robot, name
        self._building[actor] = actor.ready.remote()
        return actor

    @property
    def idle(self) -> int:
        return len(self._idle)

    @property
    def in_flight(self) -> int:
        return len(self._flight)

    def start(self, order: Order) -> None:
        """``order``'s episode on an idle actor."""
        actor, seed = self._idle.pop(), self._config.seed
        if order.policy is None:
            ref = actor.teacher_episode.remote(seed, order.index)
        else:
            ref = actor.episode.remote(order.policy, online_seed(seed, order.index), online_key(seed, order.index))
        since = None if actor in self._building else time.monotonic()
        self._flight[ref] = _Flight(actor, order, since)

    def arrivals(self, wait: bool) -> list[Arrival]:
        """The episodes sent back (at least one when ``wait`` and any is in flight), and those
        lost with an actor that died or hung."""
        while self._flight:
            self._note_built()
            refs = list(self._flight)
            if wait:
                building = [self._building[f.actor] for f in self._flight.values() if f.actor in self._building]
                self._ray.wait(refs + building, num_returns=1, timeout=self._until_timeout())
                self._note_built()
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
            self._replace(flight, hung=False)
            return Arrival(flight.order, None)
        except self._ray.exceptions.RayTaskError as err:  # the episode raised: the user sees its own error
            raise err.cause from None
        self._idle.append(flight.actor)
        return Arrival(flight.order, episode)

    def _note_built(self) -> None:
        """The actors built since the last look: each is recorded where Ray put it, and its
        episode in flight starts its clock now."""
        if not self._building:
            return
        built, _ = self._ray.wait(list(self._building.values()), num_returns=len(self._building), timeout=0)
        for actor in [a for a, ref in self._building.items() if ref in built]:
            try:
                where = self._ray.get(self._building.pop(actor))
            except self._ray.exceptions.RayActorError:  # died while built: its episode in flight says so
                continue
            self._record({"kind": "actor_ready", **self._who(actor), **where})
            for flight in self._flight.values():
                if flight.actor == actor and flight.since is None:
                    flight.since = time.monotonic()

    def _who(self, actor: Any) -> dict:
        """An actor as the fleet's events name it: its Ray name and its robot (index, resource)."""
        robot = self._robot[actor]
        return {"actor": self._name[actor], "robot": robot,
                **({"resource": self._resources[robot]} if self._resources else {})}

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
            self._replace(flight, hung=True)
            lost.append(Arrival(flight.order, None))
        return lost

    def _replace(self, flight: _Flight, hung: bool) -> None:
        """Record the loss of ``flight``'s actor and episode, and put a new actor on its robot."""
        lost = flight.actor
        self._record({"kind": "actor_hung" if hung else "actor_died", "episode": flight.order.kind,
                      "index": flight.order.index, **self._who(lost)})
        self._ray.kill(lost)
        self._building.pop(lost, None)
        if hung:
            self.hangs += 1
        else:
            self.deaths += 1
        if self.deaths + self.hangs > DEATHS_PER_ACTOR * self.size:
            raise WorkerDied(f"{self.deaths} actors died (killed, or out of memory) and {self.hangs} hung (no episode "
                             f"within episode_timeout={self._timeout}); run the same command again: the run resumes "
                             "with every episode it stored")
        self._idle.append(self._new_actor(self._robot[lost]))

    def close(self) -> None:
        for actor in self._idle + [f.actor for f in self._flight.values()]:
            self._ray.kill(actor)
        self._idle, self._flight, self._building = [], {}, {}
