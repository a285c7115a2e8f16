"""The Ray that robotime runs on: one the caller has initialised, the cluster at an address,
or a local Ray that robotime starts by itself (and stops). Study points (``study/ray_points``)
and a run's actors (``run/parallel``) both go through ``ray_session``.

A local Ray is reachable from this machine only: every server it starts (the GCS, the raylet,
the gRPC server of each worker, actor and driver, the runtime-env agent, the autoscaler's
metrics) listens on 127.0.0.1, and it starts no dashboard. Joining a cluster (an ``address``,
``--ray-address``) is the one way to reach other machines.

- **Loopback.** Ray's C++ servers listen on every interface unless the node's address is
  exactly ``127.0.0.1``, and on Linux ``ray.init`` replaces a loopback node address with the
  machine's (``ray._private.services.resolve_ip_for_localhost``) unless multi-node clusters
  are switched off (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, the default on Windows and macOS).
  The local Ray's processes run with that switch off; this process, which may have imported
  Ray already, turns Ray's flag off only while it connects (``_single_node``).
- **No fork.** The local Ray is started by a small process of its own (``python -m
  robotime.ray_engine``), which this one spawns and then connects to, not by ``ray.init`` here:
  Ray starts each of its processes with a ``preexec_fn``, so Python runs in a forked child of
  the starting process, and by the time the actors start, this process runs JAX's threads (JAX
  warns that "os.fork() ... will likely lead to a deadlock"). The starter imports no JAX.
- **Its life.** The starter stops the local Ray when this process closes the pipe to it or
  dies (kill -9 included: the pipe closes); Ray's processes die with the starter.
- **Custom resources.** A local Ray can be given custom resources (``resources``: a name to
  its amount), the ones a run's actors are placed by (``RunConfig.actor_resources``): on a
  cluster each robot's computer joins with its own; locally this one machine holds them all.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from contextlib import contextmanager
from typing import Iterator, Mapping

LOOPBACK = "127.0.0.1"
# Ray's own switch for a single-node Ray (ray._private.ray_constants.ENABLE_RAY_CLUSTER, read
# when Ray is imported): the node's address stays 127.0.0.1, and no other node may join.
SINGLE_NODE_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
_READY = "robotime-local-ray "  # the starter's one line on its stdout: this, then the GCS address


@contextmanager
def ray_session(address: str | None, cpus: int, resources: Mapping[str, float] | None = None) -> Iterator[None]:
    """Ray within the block: the one already initialised, else the cluster at ``address``,
    else a local Ray of ``cpus`` CPUs and the custom ``resources`` on the loopback address;
    what this starts, it stops."""
    import ray

    if ray.is_initialized():
        yield
        return
    head = None
    try:
        if address in (None, "local"):  # Ray's own word for a new local Ray
            head = _LocalRay(max(1, cpus), dict(resources or {}))
            with _single_node():
                ray.init(address=head.address, log_to_driver=False)
            if ray.util.get_node_ip_address() != LOOPBACK:
                raise RuntimeError(f"the local Ray's node address is {ray.util.get_node_ip_address()}, "
                                   f"not {LOOPBACK}; robotime's local Ray listens on loopback only")
        else:
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
        yield
    finally:
        if ray.is_initialized():
            ray.shutdown()
        if head is not None:
            head.stop()


@contextmanager
def _single_node() -> Iterator[None]:
    """Ray's single-node switch in this process, for ``ray.init`` connecting to the local Ray:
    Ray read it when it was imported, perhaps before robotime could set ``SINGLE_NODE_ENV``.
    With the switch on, ``ray.init`` would turn the address 127.0.0.1 into the machine's
    (``services.canonicalize_bootstrap_address``, where the GCS does not listen) and look for
    this process's node there."""
    from ray._private import ray_constants

    before = ray_constants.ENABLE_RAY_CLUSTER
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = before


class _LocalRay:
    """A local Ray of ``cpus`` CPUs and custom ``resources`` on 127.0.0.1, started by a process
    of its own (``_serve``); ``address`` is its GCS's."""

    def __init__(self, cpus: int, resources: dict[str, float]) -> None:
        env = {**os.environ, SINGLE_NODE_ENV: "0"}
        # Ray nices its workers by default; robotime's work runs at the user's priority
        env.setdefault("RAY_worker_niceness", "0")
        self._process = subprocess.Popen([sys.executable, "-m", "robotime.ray_engine", str(cpus), json.dumps(resources)],
                                         env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            line = self._process.stdout.readline()
        except BaseException:  # Ctrl-C while it starts
            self.stop()
            raise
        if not line.startswith(_READY):
            self.stop()
            raise RuntimeError(f"the local Ray did not start (its starter exited with {self._process.returncode}; "
                               "its error is above)")
        self.address = line[len(_READY):].strip()

    def stop(self) -> None:
        """Stop the local Ray: the starter shuts it down once its stdin closes."""
        try:
            self._process.stdin.close()
            self._process.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        finally:
            self._process.stdout.close()


def _serve(cpus: int, resources: dict[str, float]) -> None:
    """The starter of a local Ray (``python -m robotime.ray_engine CPUS RESOURCES``, the custom
    resources as a JSON object, environment ``SINGLE_NODE_ENV=0``): start it, write its GCS
    address on stdout, and shut it down when stdin closes (the process that started this one
    closed it, or died)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C stops the run, which then stops this
    reply = os.fdopen(os.dup(sys.stdout.fileno()), "w")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # what Ray prints goes to stderr, not into the reply
    import ray

    ray.init(address="local", num_cpus=cpus, resources=resources, include_dashboard=False, log_to_driver=False,
             _node_ip_address=LOOPBACK)
    try:
        if ray.util.get_node_ip_address() != LOOPBACK:
            raise SystemExit(f"robotime: Ray put its node on {ray.util.get_node_ip_address()}, not {LOOPBACK} "
                             f"(is {SINGLE_NODE_ENV}=0 ignored by this Ray version?)")
        reply.write(_READY + ray.get_runtime_context().gcs_address + "\n")
        reply.flush()
        sys.stdin.read()
    finally:
        ray.shutdown()


if __name__ == "__main__":
    _serve(int(sys.argv[1]), json.loads(sys.argv[2]))
