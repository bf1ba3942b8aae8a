import ipaddress
import os
import socket

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

_real_connect = socket.socket.connect
_real_connect_ex = socket.socket.connect_ex


def _loopback(address) -> bool:
    if not isinstance(address, tuple):  # AF_UNIX paths and the like
        return True
    host = address[0]
    if host in ("localhost", ""):
        return True
    try:
        return ipaddress.ip_address(host.split("%")[0]).is_loopback
    except ValueError:
        return False  # a host name: would need DNS, i.e. the network


def _guarded_connect(self, address):
    if not _loopback(address):
        raise OSError(f"tests run with the network unavailable: refused connection to {address!r}")
    return _real_connect(self, address)


def _guarded_connect_ex(self, address):
    if not _loopback(address):
        raise OSError(f"tests run with the network unavailable: refused connection to {address!r}")
    return _real_connect_ex(self, address)


@pytest.fixture(autouse=True, scope="session")
def no_network():
    """Nothing the project does at run time may reach the network (only loopback: the test broker)."""
    socket.socket.connect = _guarded_connect
    socket.socket.connect_ex = _guarded_connect_ex
    yield
    socket.socket.connect = _real_connect
    socket.socket.connect_ex = _real_connect_ex


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


# ---------------------------------------------------------------------------------------------- pytest-xdist
# scripts/test.sh runs the suite in a few worker processes (pytest-xdist, ``--dist loadgroup``). Every test
# keeps its module's worker (module-scoped fixtures such as the shared SITL flight run once), except the
# docs' code blocks, which are grouped per page (a page's blocks share a scratch folder and run in page
# order). The modules and pages that fly live missions in real time (agent processes over mosquitto, the
# ArduCopter SITL, the browser against a live swarm) form one group, so at most one live mission runs at a
# time: two at once on two cores starve each other's 20 Hz loops (failsafes, late commands). That group is
# the longest and goes first; the other workers take the CPU-bound tests beside it.
LIVE = {
    "test_sitl.py",
    "test_swarm_mqtt.py",
    "test_swarm_faults.py",
    "test_safety_mqtt.py",
    "test_stress_swarm.py",
    "test_takeover.py",
    "test_late_neighbour.py",
    "test_recon_processes.py",
    "test_web.py",
    "test_recon_web.py",
    "test_broker_limits.py",
    "test_broker_security.py",
    "test_mavlink_messages.py",
}
LIVE_PAGES = {"docs/swarm.md", "docs/web.md", "docs/flight.md"}
_FIRST = ("test_kernels_parallel.py", "test_runner_bench.py", "test_perception_loop.py", "test_recon.py", "test_docs.py")


def _group(item) -> str:
    name = item.path.name
    if name == "test_docs.py" and item.originalname == "test_code_block":
        page = item.callspec.id.split(":")[0]
        return "live" if page in LIVE_PAGES else "docs:" + page
    return "live" if name in LIVE else str(item.path)


def pytest_collection_modifyitems(config, items):
    if not getattr(config.option, "numprocesses", None):
        return
    groups = {id(item): _group(item) for item in items}
    for item in items:
        item.add_marker(pytest.mark.xdist_group(groups[id(item)]))

    def rank(item) -> int:
        if groups[id(item)] == "live":
            return 0
        name = item.path.name
        return 1 + (_FIRST.index(name) if name in _FIRST else len(_FIRST))

    items.sort(key=rank)  # stable: each module keeps its order
