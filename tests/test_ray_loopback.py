"""The local Ray that a run with actors starts listens on loopback only, and starting it forks
nothing from the learner (robotime/ray_engine.py)."""

import ipaddress
import socket
import threading
import time
import warnings

import psutil

from robotime.config import RunConfig
from robotime.run.loop import train

TINY = dict(hidden=(32, 32), batch_size=16, num_samples=4, eval_episodes=1, eval_episodes_during=1,
            offline_eval_every=5, checkpoint_every=1, method="r-crr", offline_fraction=0.5, updates_per_step=0.2,
            publish_every=10)


def is_loopback(host: str) -> bool:
    """127.0.0.0/8 or ::1, also written as an IPv4-mapped IPv6 address (::ffff:127.0.0.1)."""
    address = ipaddress.ip_address(host.split("%")[0])
    if address.version == 6 and address.ipv4_mapped is not None:
        address = address.ipv4_mapped
    return address.is_loopback


def listening_sockets() -> dict[tuple[str, str, int], str]:
    """The sockets this process and its descendants listen on, as ``ss -ltu`` lists them
    (TCP in LISTEN, UDP bound and unconnected): (protocol, address, port) -> process name."""
    me = psutil.Process()
    found = {}
    for process in [me, *me.children(recursive=True)]:
        try:
            name = process.name()
            connections = process.net_connections(kind="inet")
        except (psutil.NoSuchProcess, psutil.ZombieProcess):
            continue  # it ended meanwhile
        for c in connections:
            if c.type == socket.SOCK_STREAM and c.status == psutil.CONN_LISTEN:
                found[("tcp", c.laddr.ip, c.laddr.port)] = name
            elif c.type == socket.SOCK_DGRAM and c.laddr and not c.raddr:
                found[("udp", c.laddr.ip, c.laddr.port)] = name
    return found


def test_a_run_with_actors_listens_on_loopback_only_and_forks_nothing_from_the_learner(tmp_path, capfd):
    import ray

    assert not ray.is_initialized(), "the run must start its own Ray for this test"
    config = RunConfig(**{**TINY, "dataset_cache": str(tmp_path / "datasets"), "budget": 2, "actors": 1})
    outcome, seen = {}, {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        runner = threading.Thread(target=lambda: outcome.update(train(config, tmp_path / "run", show_progress=False)))
        runner.start()
        while runner.is_alive():
            seen.update(listening_sockets())
            time.sleep(1.0)  # Ray's servers live as long as the run's Ray; listing them costs a tenth of a core
        runner.join()

    assert outcome["online_episodes"] == 1, outcome
    names = set(seen.values())
    # The sockets were listed while Ray ran (process names are cut to 15 characters).
    assert {"gcs_server", "raylet"} <= names and any("SimulatorActor" in n for n in names), seen
    exposed = {key: name for key, name in seen.items() if not is_loopback(key[1])}
    assert not exposed, f"listening beyond loopback: {exposed}"
    forks = [str(w.message) for w in caught if "os.fork()" in str(w.message)]
    assert not forks, forks
    assert "os.fork()" not in capfd.readouterr().err
