"""ArduCopter SITL instances for a swarm: one per agent, each with its own instance number (``-I k``: every
port + 10 k, MAVLink on TCP 5760 + 10 k), its own working folder (SITL writes ``eeprom.bin``, ``logs/``,
``terrain/`` into its cwd), its own system id (k + 1) and its home at the agent's start point (latitude,
longitude about the scenario origin, ground at the origin's height, heading = the agent's yaw).

The binary is found at ``--sitl-binary``, then ``../shared/sitl/arducopter`` beside the repository, then
``$ENCIRCLE_SITL_BINARY``, then ``arducopter`` on ``PATH`` (:func:`find_sitl_binary`). Every instance
is started with :func:`encircle.procs.child_popen_kwargs` (own process group, ``PR_SET_PDEATHSIG``: it dies
with the process that started it, however that ends); the launcher watches it (kind ``sitl``) and stops it
at the end (SIGTERM, then SIGKILL).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from encircle.geodesy import GeodeticOrigin, ned_to_geodetic
from encircle.procs import child_popen_kwargs

SITL_MISSING = (
    "ArduCopter SITL not found: put the binary at ../shared/sitl/arducopter, set ENCIRCLE_SITL_BINARY or "
    "pass --sitl-binary (build it from ArduPilot's source: ./waf configure --board sitl && ./waf copter)"
)
BASE_PORT = 5760
#: SERIAL1 (TCP 5762 + 10 k) is free for a second client (a pilot's ground station, tests)
SECOND_PORT = 5762


def find_sitl_binary(explicit: str | os.PathLike | None = None) -> Path | None:
    """The ArduCopter SITL binary (see the module docstring), or None."""
    cands: list[Path] = []
    if explicit:
        cands.append(Path(explicit))
    repo = Path(__file__).resolve().parents[3]
    cands.append(repo.parent / "shared" / "sitl" / "arducopter")
    env = os.environ.get("ENCIRCLE_SITL_BINARY")
    if env:
        cands.append(Path(env))
    w = shutil.which("arducopter")
    if w:
        cands.append(Path(w))
    for c in cands:
        if c.is_file() and os.access(c, os.X_OK):
            return c.resolve()
    return None


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


def free_instance_base(n: int, start: int = 1, limit: int = 200) -> int:
    """The first instance number k ≥ ``start`` such that instances k … k+n−1 have their ports free."""
    for k in range(start, limit):
        ports = [BASE_PORT + 10 * j + d for j in range(k, k + n) for d in (0, 2, 3)]
        if all(_port_free(p) for p in ports):
            return k
    raise RuntimeError(f"no {n} free SITL instance slots (TCP ports from {BASE_PORT + 10 * start})")


@dataclass
class SitlInstance:
    index: int  # the agent's index
    instance: int  # -I
    home: tuple[float, float, float, float]  # lat, lon, alt, heading (deg)
    folder: Path
    proc: subprocess.Popen | None = None
    extra_args: list[str] = field(default_factory=list)

    @property
    def port(self) -> int:
        return BASE_PORT + 10 * self.instance

    @property
    def url(self) -> str:
        return f"tcp:127.0.0.1:{self.port}"

    @property
    def second_url(self) -> str:
        return f"tcp:127.0.0.1:{SECOND_PORT + 10 * self.instance}"

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


def sitl_homes(start_pos: np.ndarray, yaw: np.ndarray, origin: GeodeticOrigin) -> list[tuple[float, float, float, float]]:
    """Each agent's home: its start point's latitude/longitude, on the ground at the origin's height, heading = yaw."""
    ground = np.asarray(start_pos, float).copy()
    ground[:, 2] = 0.0
    lla = ned_to_geodetic(ground, origin)
    return [(float(a[0]), float(a[1]), float(a[2]), float(np.rad2deg(y)) % 360.0) for a, y in zip(lla, yaw)]


class SitlSwarm:
    """Start / stop one SITL per agent (all started at once: each needs ≈ 40 s to be ready to arm)."""

    def __init__(
        self,
        binary: str | os.PathLike,
        folder: str | os.PathLike,
        homes: list[tuple[float, float, float, float]],
        *,
        defaults: str | os.PathLike | None = None,
        speedup: float = 1.0,
        first_instance: int | None = None,
        extra_args: dict[int, list[str]] | None = None,
    ):
        self.binary = Path(binary)
        self.folder = Path(folder)
        self.defaults = Path(defaults) if defaults else self.binary.parent / "copter.parm"
        self.speedup = speedup
        k0 = first_instance if first_instance is not None else free_instance_base(len(homes))
        self.instances = [
            SitlInstance(i, k0 + i, h, self.folder / f"sitl-{i}", extra_args=list((extra_args or {}).get(i, [])))
            for i, h in enumerate(homes)
        ]

    def command(self, s: SitlInstance) -> list[str]:
        lat, lon, alt, hdg = s.home
        args = [str(self.binary), "--model", "quad", "--speedup", f"{self.speedup:g}", f"-I{s.instance}"]
        args += ["--sysid", str(s.instance + 1), "--home", f"{lat:.8f},{lon:.8f},{alt:.2f},{hdg:.1f}"]
        if self.defaults.is_file():
            args += ["--defaults", str(self.defaults.resolve())]
        return args + s.extra_args

    def start(self) -> None:
        for s in self.instances:
            s.folder.mkdir(parents=True, exist_ok=True)
            log = open(s.folder / "sitl.log", "wb")
            try:
                s.proc = subprocess.Popen(
                    self.command(s),
                    cwd=s.folder,
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    **child_popen_kwargs(),
                )
            finally:
                log.close()

    def wait_listening(self, timeout_s: float = 20.0) -> None:
        """Until every instance accepts TCP on its MAVLink port (the firmware is up; not yet ready to arm)."""
        end = time.time() + timeout_s
        for s in self.instances:
            while True:
                if not s.alive():
                    raise RuntimeError(f"SITL {s.index} exited ({_tail(s.folder / 'sitl.log')})")
                with socket.socket() as c:
                    c.settimeout(0.5)
                    if c.connect_ex(("127.0.0.1", s.port)) == 0:
                        break
                if time.time() > end:
                    raise TimeoutError(f"SITL {s.index}: port {s.port} not listening after {timeout_s:.0f} s")
                time.sleep(0.2)

    def pids(self) -> list[int]:
        return [s.proc.pid for s in self.instances if s.proc is not None]

    def kill(self, i: int) -> None:
        """Fault injection: SIGKILL agent i's SITL."""
        p = self.instances[i].proc
        if p is not None and p.poll() is None:
            p.kill()
            p.wait(5.0)

    def close(self, grace_s: float = 3.0) -> None:
        for s in self.instances:
            if s.alive() and s.proc is not None:
                s.proc.send_signal(signal.SIGTERM)
        end = time.time() + grace_s
        for s in self.instances:
            if s.proc is None:
                continue
            try:
                s.proc.wait(max(0.05, end - time.time()))
            except subprocess.TimeoutExpired:
                s.proc.kill()
                s.proc.wait(5.0)

    def __enter__(self) -> SitlSwarm:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _tail(p: Path, n: int = 600) -> str:
    try:
        return p.read_text(errors="replace")[-n:]
    except OSError:
        return ""


class SwarmSitl:
    """The launcher's hook (``encircle swarm --vehicle ardupilot-sitl``): one SITL per agent in ``RUN/sitl/``,
    the agents' ``--vehicle`` options, SITL kills of the fault plan, and the stop at the end."""

    def __init__(
        self,
        run_dir: Path,
        start_pos: np.ndarray,
        yaw: np.ndarray,
        origin: GeodeticOrigin,
        binary: str | os.PathLike | None = None,
        *,
        vehicle_urls: dict[int, str] | None = None,
        sitl_args: dict[int, list[str]] | None = None,
        kills: list[tuple[int, float]] | None = None,
        first_instance: int | None = None,
    ):
        b = find_sitl_binary(binary)
        if b is None:
            raise FileNotFoundError(SITL_MISSING)
        homes = sitl_homes(start_pos, yaw, origin)
        self.swarm = SitlSwarm(b, Path(run_dir) / "sitl", homes, extra_args=sitl_args, first_instance=first_instance)
        self.vehicle_urls = dict(vehicle_urls or {})
        self.kills = sorted(((float(t), int(i)) for i, t in (kills or [])))

    def start(self) -> None:
        self.swarm.start()

    def agent_args(self, i: int) -> list[str]:
        url = self.vehicle_urls.get(i, self.swarm.instances[i].url)
        return ["--vehicle", f"mavlink:{url}"]

    def due(self, t: float) -> list[int]:
        """Agents whose SITL the fault plan kills at or before mission time t (each once)."""
        out = []
        while self.kills and self.kills[0][0] <= t:
            out.append(self.kills.pop(0)[1])
        return out

    def kill(self, i: int) -> None:
        self.swarm.kill(i)

    def pids(self) -> list[int]:
        return self.swarm.pids()

    def close(self) -> None:
        self.swarm.close()

    def summary(self) -> dict:
        """For metrics.json: the binary, and per agent the instance, home, port, pid and exit status."""
        return {
            "binary": str(self.swarm.binary),
            "instances": [
                {
                    "agent": s.index,
                    "instance": s.instance,
                    "home": list(s.home),
                    "url": self.vehicle_urls.get(s.index, s.url),
                    "pid": s.proc.pid if s.proc else None,
                    "returncode": s.proc.poll() if s.proc else None,
                }
                for s in self.swarm.instances
            ],
        }
