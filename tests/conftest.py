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
# scripts/test.sh runs the suite in a few worker processes (pytest-xdist, ``--dist loadgroup``): most of the
# wall time is real-time missions that wait on the clock, not on a core. Every test keeps its module's
# worker (module-scoped fixtures such as the shared SITL flight run once), except the docs' code blocks,
# which are grouped per page (a page's blocks share a scratch folder and run in page order). The modules
# that take longest go first, so that no long one starts last.
_FIRST = (
    "test_sitl.py",
    "test_swarm_mqtt.py",
    "test_kernels_parallel.py",
    "test_runner_bench.py",
    "test_perception_loop.py",
    "test_web.py",
    "test_swarm_faults.py",
    "test_recon.py",
    "test_safety_mqtt.py",
)


def _group(item) -> str:
    path = item.path.name
    if path == "test_docs.py" and item.originalname == "test_code_block":
        return "docs:" + item.callspec.id.split(":")[0]
    return str(item.path)


def pytest_collection_modifyitems(config, items):
    if not getattr(config.option, "numprocesses", None):
        return
    for item in items:
        item.add_marker(pytest.mark.xdist_group(_group(item)))
    rank = {name: k for k, name in enumerate(_FIRST)}
    items.sort(key=lambda it: rank.get(it.path.name, len(_FIRST)))  # stable: each module keeps its order
