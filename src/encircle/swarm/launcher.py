"""Run a whole swarm: over a real broker with one process per agent (``run_swarm``, ``encircle swarm``), or
every agent in this process on an ``InProcessBus`` (``run_in_process``). Same agent code either way.

``run_swarm``:

1. writes the (overridden) scenario as YAML and a mosquitto config for the swarm on loopback
   (``comms.broker.generate_swarm_config``: ``set_tcp_nodelay true``; with ``secure``: per-agent
   credentials, ``use_username_as_clientid``, ACL; optional TLS); starts *its own* mosquitto (never the
   system service); where mosquitto is missing, ``MosquittoNotFound`` says how to install it;
2. starts the ground station and one process per agent (``python -m encircle.cli.swarm_cmds agent|ground``),
   each with ``PR_SET_PDEATHSIG`` so nothing outlives the launcher; waits until every process is connected
   and subscribed (ready files), then writes the start signal (mission time 0 = now + 0.5 s);
3. runs the fault plan on mission time (agent killed with SIGKILL at t, broker stopped at t1 and started
   again at t2), waits for the processes to finish, and stops every child (SIGTERM, then SIGKILL) and the
   broker on completion, error or Ctrl-C;
4. replays the ground station's recording with the agents' logs into ``metrics.json``, time series and
   figures (``write_run``, as ``encircle run``), and keeps the run's files in ``OUT/swarm/`` (recording,
   ground-station summary, agent logs, process logs, broker config).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml

from encircle.comms.broker import AgentSpec, BrokerSetup, MosquittoBroker, Role, generate_swarm_config, private_runtime_dir
from encircle.comms.transport import InProcessBus
from encircle.config.scenario import Scenario
from encircle.procs import Children, Guardian, child_popen_kwargs, pid_cpu_s
from encircle.sim.mission import build_mission
from encircle.staging import SCRATCH, lock_path, output_lock, scratch_dir, staged_dir
from encircle.swarm.agent import Agent, AgentOptions
from encircle.swarm.faults import FaultPlan
from encircle.swarm.ground import GroundStation, parse_command

# ------------------------------------------------------------------------------------------ in process


class VirtualClock:
    def __init__(self, t: float = 1.7e9):
        self.t = t

    def __call__(self) -> float:
        return self.t


@dataclass
class InProcessRun:
    agents: list[Agent]
    ground: GroundStation | None
    bus: InProcessBus
    t0: float
    record: Path | None = None


def _in_process_agents(
    scn: Scenario, m, bus: InProcessBus, opt: AgentOptions, faults: FaultPlan, range_m: float | None
) -> list[Agent]:
    """One agent per scenario agent, each on its own bus endpoint (with its last will and link faults)."""
    agents: list[Agent] = []
    for i in range(m.n):
        holder: list[Agent] = []

        def own_position(h: list[Agent] = holder) -> np.ndarray:
            return h[0].state.pos[0]

        ep = bus.endpoint(
            f"agent-{i}",
            position=own_position if range_m else None,
            impairment=faults.impairment(i) if faults.any_link else None,
        )
        a = Agent(scn, i, ep, opt, mission=m)
        holder.append(a)
        ep.set_will(*a.will()[:2])
        agents.append(a)
    return agents


def _in_process_ground(scn: Scenario, m, bus: InProcessBus, opt: AgentOptions, faults: FaultPlan, record: str | Path | None):
    """The ground station and, with ``record``, its recording writer."""
    from encircle.comms.recording import RecordWriter

    rec = None
    if record is not None:
        rec = RecordWriter(
            record,
            {
                "format": "encircle-swarm-record",
                "version": 1,
                "swarm": opt.swarm,
                "origin": asdict(opt.origin),
                "period_s": scn.control.period_s,
                "ids": m.ids,
                "lockstep": False,
                "in_process": True,
                "faults": asdict(faults),
                "scenario": scn.model_dump(mode="json"),
            },
        )
    gs = GroundStation(scn, bus.endpoint("ground-station"), swarm=opt.swarm, origin=opt.origin, record=rec, mission=m)
    return gs, rec


def _apply_fault(what: str, arg, agents: list[Agent], bus: InProcessBus) -> None:
    if what == "kill":
        agents[int(arg)].kill()
    elif what == "broker_stop":
        bus.set_down(True)
    elif what == "broker_start":
        bus.set_down(False)


def run_in_process(
    scn: Scenario,
    *,
    options: AgentOptions | None = None,
    faults: FaultPlan | None = None,
    range_m: float | None = None,
    commands: list[str] | None = None,
    record: str | Path | None = None,
    ground: bool = True,
    ground_down: tuple[float, float] | None = None,
) -> InProcessRun:
    """Every agent (and the ground station) on one ``InProcessBus`` with a virtual clock.

    Each period k: the ground station runs; every live agent takes in its messages and publishes its
    state of period k; the clock moves on by ``gather_s``; every agent takes in what was delivered and
    evaluates the law for t = kT. With no delay/loss this is the lockstep schedule. ``ground_down``:
    the ground station is silent in this mission-time window (failsafe tests)."""
    opt = options or AgentOptions()
    opt = AgentOptions(**{**asdict(opt), "origin": opt.origin, "lockstep": False})
    faults = faults or FaultPlan()
    clock = VirtualClock()
    bus = InProcessBus(clock, range_m)
    m = build_mission(scn)
    agents = _in_process_agents(scn, m, bus, opt, faults, range_m)
    gs, rec = _in_process_ground(scn, m, bus, opt, faults, record) if ground else (None, None)
    T = scn.control.period_s
    t0 = clock.t = clock.t + 1.0
    for a in agents:
        a.start(t0)
    if gs is not None:
        gs.start(t0)
        if rec is not None:
            rec.header_update(t0, {"t0": t0})
    events = faults.events()
    schedule = sorted([parse_command(c) for c in commands or []], key=lambda c: c["t"])
    for k in range(int(round(scn.duration_s / T))):
        t = k * T
        clock.t = t0 + t
        while events and events[0][0] <= t + 1e-9:
            _apply_fault(*events.pop(0)[1:], agents, bus)
        if gs is not None:
            gs.heartbeat_enabled = not (ground_down and ground_down[0] <= t < ground_down[1])
            gs.step()
            while schedule and schedule[0]["t"] <= t + 1e-9:
                c = schedule.pop(0)
                gs.send(c["kind"], c["address"], c["target"], c["formation"])
        live = [a for a in agents if a.alive]
        for a in live:
            a.process()
            a.begin_period(k)
        clock.t = t0 + t + opt.gather_s
        for a in live:
            a.process()
            a.control(k, a.table.view(t0 + t))
            a.publish_status()
        if gs is not None:
            gs.step()
    if rec is not None:
        rec.close()
    return InProcessRun(agents, gs, bus, t0, Path(record) if record else None)


def in_process_result(run: InProcessRun):
    """The agents' own logs of an in-process run as a ``SimResult`` (true states, like the simulator)."""
    import tempfile

    from encircle.sim.recorded import build_result

    if run.record is None:
        raise ValueError("run_in_process(record=...) is needed for a result")
    from encircle.swarm.recon import attach_distributed_perception

    with tempfile.TemporaryDirectory() as d:
        for a in run.agents:
            a.save(d)
        res = build_result(run.record, d, run.agents[0].scn if run.agents else None)
        attach_distributed_perception(res, d)
        return res


# ------------------------------------------------------------------------------------------ processes

#: exit codes of ``encircle swarm`` by the kind of the first fault the launcher saw (docs/cli.md)
EXIT_OK = 0
EXIT_BROKER = 10  # the broker exited without the fault plan stopping it
EXIT_GROUND = 11  # the ground station exited before the end (crash, signal)
EXIT_AGENT = 12  # an agent process exited before the end without the fault plan killing it
EXIT_OTHER = 13  # another watched child (a SITL flight controller...) exited before the end
EXIT_STALLED = 14  # a process was stopped (SIGSTOP) or still running at the hard time limit
EXIT_FAILSAFE = 15  # every process ran, but an agent ended the mission in a failsafe (hold, land, return)
_EXIT_BY_KIND = {"broker": EXIT_BROKER, "ground": EXIT_GROUND, "agent": EXIT_AGENT}
#: an agent's mode change for one of these reasons is a failsafe (swarm.agent ``_failsafes``)
FAILSAFE_REASONS = ("comms_silent", "ground_station_silent", "geofence", "autopilot_failsafe", "vehicle_lost")


def exit_code(event: dict) -> int:
    """The exit code for one unplanned event of the fault timeline."""
    if event["event"] in ("stopped", "continued", "hung"):
        return EXIT_STALLED
    if event["event"] == "failsafe":
        return EXIT_FAILSAFE
    return _EXIT_BY_KIND.get(event.get("kind", ""), EXIT_OTHER)


def outcome(timeline: list[dict]) -> dict:
    """``{"exit_code", "completed_as_planned", "faults", "first_fault"}``: the code of the first unplanned
    event in time (usually the cause of the rest); 0 when every event was planned."""
    faults = sorted((e for e in timeline if not e.get("planned")), key=lambda e: (e["t"] is None, e["t"] or 0.0))
    if not faults:
        return {"exit_code": EXIT_OK, "completed_as_planned": True, "faults": 0, "first_fault": None}
    return {"exit_code": exit_code(faults[0]), "completed_as_planned": False, "faults": len(faults), "first_fault": faults[0]}


@dataclass
class SwarmRun:
    scenario: Scenario
    out_dir: Path
    secure: bool = False
    tls: bool = False
    lockstep: bool = False
    faults: FaultPlan = field(default_factory=FaultPlan)
    commands: list[str] = field(default_factory=list)
    plots: bool = True
    animation: bool = False
    swarm: str = "encircle"
    agent_args: list[str] = field(default_factory=list)  # extra ``encircle agent`` options
    ground_args: list[str] = field(default_factory=list)  # extra ``encircle ground`` options (``--web --port P``)
    ready_timeout_s: float = 90.0
    keep_run_files: bool = True
    quiet: bool = True
    on_start: Callable[[BrokerSetup, float], object] | None = None  # run in a thread once the start signal is written (tests)
    on_event: Callable[[dict], object] | None = None  # each fault-timeline event as the launcher sees it (the CLI prints it)
    vehicle: str = "sim"  # sim | ardupilot-sitl (one ArduCopter SITL per agent, swarm/sitl.py)
    sitl_binary: str | None = None
    sitl_kill: list[tuple[int, float]] = field(default_factory=list)  # fault: (agent, mission time) SIGKILL its SITL
    vehicle_urls: dict[int, str] = field(default_factory=dict)  # agent -> MAVLink URL instead of its SITL's TCP port
    sitl_args: dict[int, list[str]] = field(default_factory=dict)  # agent -> extra SITL arguments (--serial1 …)
    land_timeout_s: float = 90.0  # SITL: the agents land and disarm after the mission
    sitl_first_instance: int | None = None  # SITL -I of agent 0 (default: the first free slots)
    agent_extra: dict[int, list[str]] = field(default_factory=dict)  # agent -> extra ``encircle agent`` options


def _spawn(args: list[str], log: Path) -> subprocess.Popen:
    """``python -m encircle.cli.swarm_cmds ARGS``: its own process group, killed by the kernel when the
    launcher dies (``encircle.procs``); ``ENCIRCLE_LAUNCHER_PID`` lets it watch the launcher too."""
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    # one BLAS / OpenMP thread per agent: the processes share the machine's cores, and a BLAS pool that
    # spins between calls takes from the other agents what it saves (a 640 x 480 renderer's ray rotation:
    # 45 ms of CPU, 180 ms of wall time per frame with OpenBLAS's pool at a load of 5, 3.7 ms with one
    # thread; the same numbers)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    env["ENCIRCLE_LAUNCHER_PID"] = str(os.getpid())
    f = open(log, "wb")
    try:
        return subprocess.Popen(
            [sys.executable, "-m", "encircle.cli.swarm_cmds", *args],
            stdin=subprocess.DEVNULL,
            stdout=f,
            stderr=subprocess.STDOUT,
            env=env,
            **child_popen_kwargs(),
        )
    finally:
        f.close()


def _tail(path: Path, n: int = 1500) -> str:
    try:
        return path.read_text(errors="replace")[-n:]
    except OSError:
        return ""


class _SwarmSession:
    """The processes of one ``run_swarm``: its hidden run folder, the broker, the ground station and the
    agents (steps 1–3 of the module docstring), watched as :class:`encircle.procs.Children`."""

    def __init__(self, cfg: SwarmRun):
        self.cfg, scn = cfg, cfg.scenario
        self.m = m = build_mission(scn)
        self.t_launch = time.time()
        self.t0: float | None = None
        self.run = run = scratch_dir(cfg.out_dir, "swarm")
        # cleans up should this process die without doing so (SIGKILL): the children's groups, the run
        # folder, the output folder's lock file
        self.guardian = Guardian(SCRATCH)
        self.guardian.folder(run)
        self.guardian.lock(lock_path(cfg.out_dir))
        self.logs, self.ready, self.record = run / "logs", run / "ready", run / "record.encrec"
        self.logs.mkdir()
        self.ready.mkdir()
        self.scn_path = run / "scenario.yaml"
        self.scn_path.write_text(yaml.safe_dump(scn.model_dump(mode="json"), sort_keys=False))
        specs = [
            AgentSpec(i, Role.HUNTER if m.hunter[i] else Role.RECON, int(m.group_of[i]) if m.group_of[i] >= 0 else None)
            for i in range(m.n)
        ]
        # clear-text secrets (passwords, TLS key) live in a private 0700 runtime folder, removed in stop()
        # (or by the guardian, should this process be killed)
        self.secrets = private_runtime_dir()
        (self.secrets / SCRATCH).write_text("secrets of one encircle swarm run\n")
        self.guardian.folder(self.secrets)
        self.setup = generate_swarm_config(
            run / "broker", cfg.swarm, specs, secure=cfg.secure, tls=cfg.tls, secrets_dir=self.secrets
        )
        self.broker = MosquittoBroker(self.setup)
        self.children = Children(clock=self.mission_time, guardian=self.guardian)
        self.names = ["ground"] + [f"agent-{i}" for i in range(m.n)]
        self.error: str | None = None
        self.broker_cpu: dict | None = None
        self.sitl = None
        if cfg.vehicle == "ardupilot-sitl":
            from encircle.geodesy import DEFAULT_ORIGIN
            from encircle.swarm.sitl import SwarmSitl

            self.sitl = SwarmSitl(
                run,
                m.start_pos,
                m.yaw,
                DEFAULT_ORIGIN,
                cfg.sitl_binary,
                vehicle_urls=cfg.vehicle_urls,
                sitl_args=cfg.sitl_args,
                kills=cfg.sitl_kill,
                first_instance=cfg.sitl_first_instance,
            )
            cfg.ready_timeout_s = max(cfg.ready_timeout_s, 300.0)
        elif cfg.vehicle != "sim":
            raise ValueError(f"vehicle {cfg.vehicle!r}: sim | ardupilot-sitl")

    def mission_time(self) -> float:
        """Seconds since the mission start (before it: since the launch, negative once t0 is known)."""
        return time.time() - (self.t0 if self.t0 is not None else self.t_launch)

    @property
    def timeline(self) -> list[dict]:
        return self.children.events

    @property
    def procs(self) -> list[subprocess.Popen]:
        """The ground station and the agents, in ``self.names`` order."""
        return [p for n in self.names if (p := self.children[n].proc) is not None]

    def common_args(self) -> list[str]:
        cfg, setup = self.cfg, self.setup
        url = f"{'mqtts' if cfg.tls else 'mqtt'}://127.0.0.1:{setup.port}"
        args = [
            "--scenario",
            str(self.scn_path),
            "--broker",
            url,
            "--swarm",
            cfg.swarm,
            "--start-file",
            str(self.run / "start.json"),
        ]
        if cfg.secure:
            args += ["--credentials", str(setup.credentials_path)]
        if cfg.tls:
            args += ["--ca-cert", str(setup.ca_cert)]
        return args + (["--lockstep"] if cfg.lockstep else [])

    def start_processes(self) -> None:
        """The broker, then the ground station and one process per agent, each added to the watch list."""
        cfg, common = self.cfg, self.common_args()
        from encircle.swarm.process import have_numba, warm_vehicle

        if cfg.vehicle == "sim" and have_numba() and not any("vehicle-kernel" in a for a in cfg.agent_args):
            warm_vehicle(
                cfg.scenario.model_copy(update={"vehicle": cfg.scenario.vehicle.model_copy(update={"backend": "numba"})})
            )
        self.broker.start()
        self.children.add("broker", "mosquitto", self.broker.process, str(self.broker.log_path))
        if self.sitl is not None:  # one ArduCopter SITL per agent, watched like every child
            self.sitl.start()
            for inst in self.sitl.swarm.instances:
                self.children.add("sitl", f"sitl-{inst.index}", inst.proc, str(inst.folder / "sitl.log"))
        gs_args = [
            "ground",
            *common,
            "--record",
            str(self.record),
            "--summary",
            str(self.run / "ground.json"),
            "--ready-file",
            str(self.ready / "ground"),
            "--faults",
            json.dumps(asdict(cfg.faults)),
            *cfg.ground_args,
        ]
        for c in cfg.commands:
            gs_args += ["--command", c]
        self.children.add("ground", "ground", _spawn(gs_args, self.logs / "ground.log"), str(self.logs / "ground.log"))
        for i in range(self.m.n):
            a_args = [
                "agent",
                "--id",
                str(i),
                *common,
                "--log-dir",
                str(self.logs),
                "--ready-file",
                str(self.ready / f"agent-{i}"),
                *cfg.faults.to_args(),
                *cfg.agent_args,
                *(self.sitl.agent_args(i) if self.sitl is not None else []),
                *cfg.agent_extra.get(i, []),
            ]
            log = self.logs / f"agent-{i}.log"
            self.children.add("agent", f"agent-{i}", _spawn(a_args, log), str(log))

    def wait_ready_and_start(self) -> None:
        """Wait until every process is connected and subscribed, then write the start signal."""
        cfg, ready = self.cfg, self.ready
        end = time.time() + cfg.ready_timeout_s
        while not all((ready / n).exists() for n in self.names):
            for c in self.children.items:
                if c.proc is not None and c.proc.poll() is not None:
                    log = Path(c.log) if c.log else self.logs / f"{c.name}.log"
                    raise RuntimeError(f"{c.name} exited with {c.proc.returncode} before the start:\n{_tail(log)}")
            if time.time() > end:
                missing = [n for n in self.names if not (ready / n).exists()]
                raise TimeoutError(f"not ready after {cfg.ready_timeout_s} s: {missing}")
            time.sleep(0.05)
        self.t0 = time.time() + 0.5
        self._broker_cpu0 = (self.broker.pid, pid_cpu_s(self.broker.pid) if self.broker.pid else None)
        tmp = self.run / "start.tmp"
        tmp.write_text(json.dumps({"t0": self.t0}))
        tmp.rename(self.run / "start.json")
        if cfg.on_start is not None:
            import threading

            threading.Thread(target=cfg.on_start, args=(self.setup, self.t0), daemon=True).start()

    def _fault(self, te: float, what: str, arg) -> None:
        """One planned fault: noted first (so what follows is marked planned), then done."""
        if what == "kill":
            name = f"agent-{int(arg)}"
            self._report(self.children.planned(name, "kill", "SIGKILL (fault plan)", arg=arg, planned_t=te))
            p = self.children[name].proc
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGKILL)
        elif what == "broker_stop":
            self._report(
                self.children.planned("mosquitto", "broker_stop", "SIGTERM (fault plan)", down=True, arg=None, planned_t=te)
            )
            self.broker.stop()
        elif what == "broker_start":
            self.broker.start()
            if self.broker.process is not None:
                self.children.replace("mosquitto", self.broker.process)
            self._report(self.children.note("mosquitto", "broker_start", "started again (fault plan)", arg=None, planned_t=te))

    def _report(self, event: dict) -> None:
        if self.cfg.on_event is not None:
            try:
                self.cfg.on_event(event)
            except Exception:  # a printing callback must not stop the supervision
                pass

    def _early(self, child) -> bool:
        """A clean exit that is still too early (free-running: before the end of the mission)."""
        if self.cfg.lockstep or self.t0 is None or child.kind == "broker":
            return child.kind == "broker"
        return time.time() < self.t0 + self.cfg.scenario.duration_s - 0.5

    def _poll(self) -> None:
        for e in self.children.poll(early=self._early):
            self._report(e)

    def supervise(self, progress=None) -> None:
        """Run the fault plan on mission time and watch every child until the ground station and the agents
        have ended (or the hard time limit: who is still running then is reported ``hung``)."""
        scn, t0 = self.cfg.scenario, self.t0
        if t0 is None:
            raise RuntimeError("supervise: call wait_ready_and_start() first (no start time yet)")
        events = self.cfg.faults.events()
        T = scn.control.period_s
        K = int(round(scn.duration_s / T))
        hard_end = t0 + (20 * scn.duration_s + 60 if self.cfg.lockstep else scn.duration_s + 30)
        if self.sitl is not None:  # the agents land and disarm after the mission
            hard_end += self.cfg.land_timeout_s + 10
        while time.time() < hard_end:
            now = time.time()
            if self.sitl is not None:
                for i in self.sitl.due(now - t0):
                    self._report(self.children.planned(f"sitl-{i}", "kill", "SIGKILL (fault plan)", arg=i))
                    self.sitl.swarm.kill(i)
            while events and now >= t0 + events[0][0]:
                self._fault(*events.pop(0))
            self._poll()
            if not self.children.running(("ground", "agent")):
                break
            if progress is not None:
                progress(min(K, int((now - t0) / T)), K)
            time.sleep(0.02)
        self._poll()
        self._note_broker_cpu(t0)
        left = [c.name for c in self.children.running(("ground", "agent"))]
        for e in self.children.hung(left):
            self._report(e)

    def _note_broker_cpu(self, t0: float) -> None:
        """Mosquitto's CPU seconds over the mission (``/proc``), where the same process ran all along."""
        pid, c0 = getattr(self, "_broker_cpu0", (None, None))
        c1 = pid_cpu_s(pid) if pid is not None and pid == self.broker.pid else None
        sim = min(time.time() - t0, self.cfg.scenario.duration_s)
        if c0 is not None and c1 is not None:
            self.broker_cpu = {
                "cpu_s": round(c1 - c0, 3),
                "sim_s": round(sim, 3),
                "cpu_per_sim_s": round((c1 - c0) / sim, 4) if sim > 0 else None,
            }

    def stop(self) -> None:
        """Every child: the ground station and the agents first, then the SITLs and the broker (SIGTERM, then SIGKILL)."""
        self.children.stop_all(grace_s=15.0 if self.sitl is not None else 3.0, order=("agent", "ground", "sitl"))
        self.broker.close()
        shutil.rmtree(self.secrets, ignore_errors=True)

    def ground_summary(self) -> dict:
        """The ground station's counters: its last summary (written every second and at its end)."""
        p = self.run / "ground.json"
        keys = ("messages", "accepted", "rejected", "agents", "commands", "alarms", "cpu")
        try:
            gsum = json.loads(p.read_text())
        except (OSError, ValueError):
            return {**{k: None for k in keys}, "complete": False, "note": "the ground station wrote no summary"}
        out = {k: gsum.get(k) for k in keys}
        final = bool(gsum.get("final", True))
        out["complete"] = final
        if not final:
            out["note"] = f"the ground station ended early: its counters as of mission time {gsum.get('mission_time_s')} s"
        return out

    def failsafe_events(self) -> list[dict]:
        """Agents that ended the mission in a failsafe (the last mode change was for a failsafe reason).
        Mode changes in the last half second of the mission (or after it, for an agent running late) are
        not counted: that is the neighbours finishing their mission first, not a fault."""
        out = []
        t_last = self.cfg.scenario.duration_s - 0.5
        for i in range(self.m.n):
            p = self.logs / f"agent-{i}.json"
            try:
                s = json.loads(p.read_text())
            except (OSError, ValueError):
                continue
            modes = [
                e
                for e in s.get("events", [])
                if e.get("event") == "mode" and e.get("reason") != "touchdown" and (e.get("t") or 0.0) < t_last
            ]
            if modes and modes[-1].get("reason") in FAILSAFE_REASONS:
                e = modes[-1]
                t = e.get("t")
                out.append(
                    {
                        "t": None if t is None else round(float(t), 3),
                        "process": f"agent-{i}",
                        "kind": "agent",
                        "event": "failsafe",
                        "detail": f"{e.get('mode')} ({e['reason']}) until the end; final mode {s.get('final_mode')}",
                        "planned": False,
                    }
                )
        return out

    def write_results(self) -> dict:
        """Step 4: the recording and the agents' logs → ``OUT/metrics.json`` and figures, with the fault
        timeline and the outcome; the run's files go to ``OUT/swarm/`` (or are removed). When the
        recording cannot be replayed, ``OUT`` still gets ``metrics.json`` (the timeline, the outcome,
        the error) and ``swarm/``."""
        from encircle.swarm.replay import replay

        cfg, run, out_dir = self.cfg, self.run, Path(self.cfg.out_dir)
        for e in self.failsafe_events():
            self.timeline.append(e)
            self._report(e)
        result = outcome(self.timeline)
        (run / "timeline.json").write_text(json.dumps({"t0": self.t0, "faults": self.timeline, "outcome": result}, indent=1))
        swarm = {
            "mode": "lockstep" if cfg.lockstep else "free-running",
            "secure": cfg.secure,
            "tls": cfg.tls,
            "faults": asdict(cfg.faults),
            "fault_timeline": self.timeline,
            "outcome": result,
            "ground_station": self.ground_summary(),
            "agents": _agent_summaries(self.logs, self.m.n),
            "broker_cpu": self.broker_cpu,
        }
        if self.sitl is not None:
            swarm["sitl"] = self.sitl.summary()
        try:
            metrics = replay(
                self.record, out_dir, agent_logs=self.logs, plots=cfg.plots, animation=cfg.animation, scenario=cfg.scenario
            )
        except Exception as exc:  # no usable recording: write what there is
            self.error = f"the recording could not be replayed: {type(exc).__name__}: {exc}"
            metrics = {"scenario": cfg.scenario.name, "seed": cfg.scenario.seed, "swarm": {"error": self.error}}
            with staged_dir(out_dir):
                pass  # OUT (marked as encircle's), filled below
            if result["completed_as_planned"]:
                result.update(exit_code=1, completed_as_planned=False)
        metrics["swarm"].update(swarm)
        if self.sitl is not None and self.error is None:  # where SITL exposes its truth: the same metrics from it
            from encircle.swarm.replay import true_state_metrics

            metrics["true_state"] = true_state_metrics(self.record, self.logs, cfg.scenario)
            metrics["vehicle_model"] = cfg.vehicle  # flown by ArduCopter SITL, not the scenario's model (terminal header)
        if metrics.get("deadlock", {}).get("enabled"):  # each agent counted its own firings (control/deadlock.py)
            per = [a.get("deadlock") or {} for a in metrics["swarm"]["agents"].values()]
            metrics["deadlock"].update(
                events=sum(d.get("events", 0) for d in per),
                agents=sum(d.get("events", 0) > 0 for d in per),
                bias_agent_s=round(sum(d.get("bias_agent_s", 0.0) for d in per), 6),
            )
        (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2, default=str))
        self._keep_run_files(cfg.keep_run_files)
        return metrics

    def _keep_run_files(self, keep: bool) -> None:
        """The hidden run folder becomes ``OUT/swarm`` (or is removed)."""
        run, out_dir = self.run, Path(self.cfg.out_dir)
        if keep:
            dst = out_dir / "swarm"
            if dst.exists():
                shutil.rmtree(dst)
            (run / SCRATCH).unlink(missing_ok=True)
            shutil.move(str(run), str(dst))
        else:
            shutil.rmtree(run, ignore_errors=True)

    def write_failure(self, error: str) -> Path:
        """A run that failed before its mission could be replayed: ``OUT/metrics.json`` with the error and
        the fault timeline, and the run's files in ``OUT/swarm``; returns that folder."""
        out_dir = Path(self.cfg.out_dir)
        try:
            (self.run / "timeline.json").write_text(json.dumps({"t0": self.t0, "faults": self.timeline}, indent=1))
            with staged_dir(out_dir):
                pass
            doc = {
                "scenario": self.cfg.scenario.name,
                "seed": self.cfg.scenario.seed,
                "swarm": {"error": error, "fault_timeline": self.timeline, "outcome": {**outcome(self.timeline), "exit_code": 1}},
            }
            (out_dir / "metrics.json").write_text(json.dumps(doc, indent=2, default=str))
            self._keep_run_files(True)
            return out_dir / "swarm"
        except (OSError, ValueError):  # pragma: no cover - the output folder itself is the problem
            return self.run


def run_swarm(cfg: SwarmRun, progress=None) -> dict:
    """See the module docstring. Returns the metrics (also in ``OUT/metrics.json``); what the launcher saw
    is in ``metrics["swarm"]["fault_timeline"]`` and ``["outcome"]`` (``exit_code``: :func:`outcome`).
    Holds the output folder's lock (:func:`encircle.staging.output_lock`) throughout: a second run
    into the same folder at once is refused with :class:`~encircle.staging.OutputBusyError`."""
    with output_lock(cfg.out_dir):
        session = _SwarmSession(cfg)
        try:
            try:
                session.start_processes()
                session.wait_ready_and_start()
                session.supervise(progress)
            except KeyboardInterrupt:
                session.stop()
                shutil.rmtree(session.run, ignore_errors=True)
                raise
            except BaseException as exc:
                session.stop()
                where = session.write_failure(f"{type(exc).__name__}: {exc}")
                raise RuntimeError(f"swarm run failed ({exc}); its files (logs, broker config) are in {where}") from exc
            finally:
                session.stop()
            return session.write_results()
        finally:
            session.guardian.close()


def _agent_summaries(logs: Path, n: int) -> dict:
    out = {}
    for i in range(n):
        p = logs / f"agent-{i}.json"
        if p.exists():
            s = json.loads(p.read_text())
            out[s["agent"]] = {
                k: s.get(k)
                for k in ("final_mode", "overruns", "resends", "accepted", "rejected", "max_used_age_s", "deadlock", "cpu")
            }
            out[s["agent"]]["events"] = [
                e
                for e in s.get("events", [])
                if e.get("event")
                in ("mode", "command", "geofence_breach", "override", "failsafe", "vehicle_lost", "airborne", "vehicle_end")
            ]
            if "vehicle" in s and s["vehicle"].get("kind") != "sim":
                out[s["agent"]]["vehicle"] = s["vehicle"]
        else:
            out[f"#{i}"] = {"final_mode": "no log (killed)"}
    return out
