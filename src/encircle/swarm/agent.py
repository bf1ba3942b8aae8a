"""One quadrotor of the swarm as its own program.

An ``Agent`` drives one vehicle through :class:`encircle.flight.link.VehicleLink`: by default its own
simulated vehicle (:class:`~encircle.flight.simulated.SimulatedVehicle`: the scenario's model, N = 1, and
``sim.sensors.OwnStateSensor``), or a flight controller over MAVLink (:mod:`encircle.flight.mavlink`).
Every control period (20 Hz) it

1. takes its own state from the vehicle (:meth:`VehicleLink.own_state`) and publishes it (STATE, seq = period k);
2. takes in what the transport delivered (validated by ``comms.validate.MessageValidator``): neighbour
   states into its ``NeighbourTable`` (converted to NED with pymap3d about the ground station's origin),
   ground-station heartbeats, commands (acknowledged), target estimates;
3. evaluates *the simulator's function* with M = 1: :func:`encircle.control.law.command_step` (nominal
   law → avoidance filter → caps and Eq. 36), its consensus edges the in-edges of ``Mission.edges`` with
   the received neighbour states (stale ones removed, the weights renormalized) and its avoidance every
   neighbour heard in the last ``avoid_keep_s`` (10 s; a late one at rest at its bounded extrapolation,
   ``comms.transport.avoidance_inputs``); slots come from ``sim.slots.SlotBook`` on the scenario, so every agent
   computes the same assignment (at t = 0 from the scenario's start positions);
4. hands the command to the vehicle (:meth:`VehicleLink.send`; the simulated one advances one period).
   A vehicle that flies modes by itself (a flight controller) lands, returns and holds in its own modes
   (LAND, RTL, BRAKE/LOITER) and the agent sends no set-points then; a pilot's mode change or an
   autopilot failsafe it reports stops the agent commanding (mode EMERGENCY, reason ``pilot_override`` /
   ``autopilot_failsafe``), never fought.

Timing. *Free-running*: period k starts at wall time ``t0 + kT``; the state is stamped with the time it is
measured (that time, or later when the agent runs late); the agent waits ``gather_s`` (20 ms) for the
neighbours' period-k states, then evaluates the law with the neighbours aged against that stamp (a
neighbour whose newest state is older is extrapolated by its velocity for its age, at most ``stale_s``).
A period that starts more than one period late is an overrun (counted, event ``overrun`` / ``caught_up``):
the agent runs the missed periods back to back, without sleeping or gathering, until it is on time again.
*Lockstep*: period k is evaluated only when every neighbour's period-k state (sequence number k) has
arrived (a barrier keyed by sequence number; the state is re-sent every 0.2 s while waiting); with zero
delay and loss this reproduces ``sim.runner.simulate`` (same functions, same numbers).

Failsafes (defaults): every neighbour *and* the ground station silent for 0.5 s -> hold position (until
anything is heard again); ground station silent 10 s -> land; geofence breach (horizontal radius about the
origin or altitude) -> return to the start point. Commands: LOCK (resume tracking, optionally another
target), LAND, RETURN, FORMATION (circle/arc_behind/line_behind with parameters) for its group; each is
acknowledged (ACCEPTED / REJECTED) on ``ack/<id>``, a repeated command id is acknowledged again, not re-run.

Status: a retained STATUS (ONLINE, mode) with a message expiry of 10 s on every mode change and every 1 s;
the last will is a retained STATUS OFFLINE (expiry 60 s).

Ids on the wire: agent k of the scenario (0-based, scenario order) is wire id k; group k is group id k.
The ground station's heartbeat is a STATUS from the reserved id ``GS_HEARTBEAT_ID`` (65534).

Targets: by default (``targets="oracle"``) every agent evaluates the scenario's target trajectory, as the
core simulator does (true target states); ``targets="messages"`` uses the newest TARGET estimate received
from the reconnaissance agents (extrapolated by its velocity), which publish the true target states.
``targets="fused"`` is the paper's loop with no truth in any agent (:mod:`encircle.swarm.recon`): a
reconnaissance agent detects and localizes the targets onboard from its frame source and publishes its
own estimates with their covariance; every agent fuses the estimates it receives
(:class:`~encircle.perception.fusion.TrackFuser`) and its mission's target trajectories are those fused
estimates (:class:`~encircle.swarm.recon.EstimatedTrajectory`); the truth exists only inside the
synthetic frame source, guarded (a read from anywhere else raises ``TruthAccessError``).
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from encircle.comms.formations import formation_from_spec as _formation_from_spec
from encircle.comms.messages import (
    GROUND_STATION_ID,
    MAX_AGENT_ID,
    AckMessage,
    AckStatus,
    AddressKind,
    CommandKind,
    CommandMessage,
    LinkStatus,
    Mode,
    MsgType,
    SequenceCounter,
    StateMessage,
    StatusMessage,
    TargetEstimateMessage,
    VehicleStatusMessage,
    encode,
)
from encircle.comms.topics import ack_topic, command_topic, state_topic, status_topic, target_topic, vehicle_topic
from encircle.comms.transport import NeighbourTable, NeighbourView, avoidance_inputs, renormalize_weights
from encircle.comms.validate import MessageValidator
from encircle.config.scenario import ReconFollow, Scenario
from encircle.control.law import (
    Command,
    ConsensusEdges,
    FormationRef,
    Gains,
    HoldRef,
    LawInputs,
    Neighbours,
    OwnState,
    TargetRef,
    command_step,
)
from encircle.dynamics.base import SwarmState
from encircle.flight.link import VehicleLink
from encircle.flight.simulated import SimulatedVehicle
from encircle.geodesy import DEFAULT_ORIGIN, GeodeticOrigin
from encircle.sim.law_setup import BASELINE_FORMATION_METHODS, build_control_law
from encircle.sim.mission import Mission, build_mission, formation_offsets
from encircle.sim.slots import SlotBook
from encircle.swarm.recon_timing import TARGET_LOST_S, latency_allowance

if TYPE_CHECKING:
    from encircle.perception.fusion import TrackFuser
    from encircle.swarm.recon import ReconPerception, ReconWorker

#: Reserved sender id of the ground station's heartbeat (a STATUS on status/65534).
GS_HEARTBEAT_ID = MAX_AGENT_ID

MODE_NAMES = {int(m): m.name for m in Mode}
#: a neighbour in these modes is out of the formation: it stays in the avoidance, not in the consensus
_LEFT_FORMATION = np.array([int(Mode.LANDING), int(Mode.LANDED), int(Mode.RETURNING), int(Mode.EMERGENCY)])


@dataclass
class AgentOptions:
    swarm: str = "encircle"
    lockstep: bool = False
    origin: GeodeticOrigin = DEFAULT_ORIGIN
    stale_s: float = 0.25  # a neighbour older than this leaves consensus (and is extrapolated no further)
    avoid_keep_s: float = 10.0  # ... and avoidance only when older than this (= land_after_s, docs/design.md §7)
    avoid_margin_max_m: float = 0.0  # > 0: a late neighbour is moved towards the agent by v (age - stale_s), at most this
    extrapolate: bool = True
    hold_after_s: float = 0.5  # all neighbours and the ground station silent -> hold position
    land_after_s: float = 10.0  # ground station silent -> land
    geofence_radius_m: float = 500.0  # horizontal, about the origin
    geofence_max_alt_m: float = 60.0
    return_speed_mps: float = 2.0
    land_speed_mps: float = 0.5
    gather_s: float = 0.020  # free-running: wait this long for the neighbours' states of the period
    resend_s: float = 0.2  # lockstep: re-send the own state while waiting this long
    lockstep_timeout_s: float = 20.0
    avoid_scope: str = "swarm"  # swarm: every other agent's topic; group: group members + consensus in-neighbours
    targets: str = "auto"  # auto (fused with a perception section, else oracle) | oracle | messages | fused (swarm/recon.py)
    frames: str = "synthetic"  # fused recon: synthetic | video | camera (perception/frames.py)
    frames_video: str | None = None  # video source: a video file ...
    frames_folder: str | None = None  # ... or an image folder
    frames_telemetry: str | None = None  # video source: telemetry CSV
    frames_camera_file: str | None = None  # video source: camera YAML
    camera: str | None = None  # camera source: device index, file, RTSP URL or GStreamer pipeline
    detector: str | None = None  # fused recon: camera_model | yolo (default: the scenario's perception.detector)
    yolo_model: str | None = None
    yolo_threads: int | None = 1  # fused recon: onnxruntime intra-op threads (no spinning); None: its default
    recon_thread: bool = False  # fused recon: perception in its own thread (processes); False: inline each period
    target_lost_s: float = TARGET_LOST_S  # fused: no estimate of the own target *received* this long -> lost
    target_latency_s: float | None = (
        None  # fused: longest capture->reception latency used (None: swarm/recon.py latency_allowance)
    )
    target_loss: float = 0.0  # fault injection: share of received TARGET messages dropped (seeded per agent)
    status_period_s: float = 1.0
    status_expiry_s: int = 10
    will_expiry_s: int = 60
    max_state_age_s: float = 1.0  # validator: older messages are rejected as stale
    seed_offset: int = 1000
    vehicle_stale_s: float = 1.0  # a flight controller's state older than this: not published, hold (autopilot's mode)
    vehicle_lost_s: float = (
        3.0  # ... stale this long: the vehicle is lost (EMERGENCY, status VEHICLE_LOST), never commanded again
    )


def agent_neighbours(m: Mission, i: int, scope: str = "swarm") -> list[int]:
    """The agents whose state topics agent i subscribes to (its consensus in-neighbours + avoidance set)."""
    cons = set(int(j) for j in m.edges.src[m.edges.recv == i])
    if scope == "swarm":
        others = set(range(m.n)) - {i}
    elif scope == "group":
        g = m.group_of[i]
        others = set(int(j) for j in m.groups[g].members) - {i} if g >= 0 else set()
    else:
        raise ValueError(f"unknown avoid scope {scope!r} (swarm | group)")
    return sorted(cons | others)


class LockstepBarrier:
    """Period-k states of every neighbour, keyed by sequence number."""

    def __init__(self, ids) -> None:
        self.ids = [int(j) for j in ids]
        self._s: dict[int, dict[int, tuple[np.ndarray, np.ndarray]]] = {j: {} for j in self.ids}

    def add(self, j: int, seq: int, pos, vel) -> None:
        d = self._s.get(int(j))
        if d is not None:
            d[int(seq)] = (np.asarray(pos, float), np.asarray(vel, float))

    def missing(self, k: int) -> list[int]:
        return [j for j in self.ids if k not in self._s[j]]

    def view(self, k: int) -> NeighbourView:
        J = len(self.ids)
        pos, vel = np.zeros((J, 3)), np.zeros((J, 3))
        for r, j in enumerate(self.ids):
            pos[r], vel[r] = self._s[j][k]
            for s in [s for s in self._s[j] if s < k]:
                del self._s[j][s]
        return NeighbourView(np.array(self.ids, dtype=np.intp), pos, vel, np.zeros(J), np.ones(J, dtype=bool))


@dataclass
class AgentLog:
    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    euler: np.ndarray
    cmd: np.ndarray
    limited: np.ndarray
    mode: np.ndarray
    n_fresh: np.ndarray
    max_age: np.ndarray  # largest age of a neighbour state that entered the law this period (s)
    ctl_time: np.ndarray
    wall: np.ndarray  # wall/bus clock at the control evaluation
    #: free-running: clock at the period's start (before the inbox and the gather wait; 0 where not run)
    start: np.ndarray = field(default_factory=lambda: np.zeros(0))
    max_attitude_step: np.ndarray = field(default_factory=lambda: np.zeros(2))
    #: the simulator's true state (SITL's SIM_STATE; NaN without one) next to the reported one above
    sim_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    sim_vel: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    sim_euler: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @staticmethod
    def empty(K: int) -> AgentLog:
        """A log for K periods."""
        n3 = (K, 3)
        return AgentLog(
            t=np.zeros(K),
            pos=np.zeros(n3),
            vel=np.zeros(n3),
            euler=np.zeros(n3),
            cmd=np.zeros(n3),
            limited=np.zeros(K, np.int8),
            mode=np.zeros(K, np.int8),
            n_fresh=np.zeros(K, np.int16),
            max_age=np.full(K, np.nan),
            ctl_time=np.zeros(K),
            wall=np.zeros(K),
            start=np.zeros(K),
            sim_pos=np.full(n3, np.nan),
            sim_vel=np.full(n3, np.nan),
            sim_euler=np.full(n3, np.nan),
        )


class Agent:
    def __init__(
        self,
        scn: Scenario,
        index: int,
        transport,
        options: AgentOptions | None = None,
        mission: Mission | None = None,
        vehicle: VehicleLink | None = None,
    ):
        self.scn = scn
        self.opt = options or AgentOptions()
        if self.opt.targets == "auto":
            self.opt = replace(self.opt, targets="fused" if scn.perception is not None else "oracle")
        if self.opt.targets not in ("oracle", "messages", "fused"):
            raise ValueError(f"targets {self.opt.targets!r}: auto | oracle | messages | fused")
        self.m = mission or build_mission(scn)
        m = self.m
        self.i = i = int(index)
        if not 0 <= i < m.n:
            raise ValueError(f"agent index {i} out of range (scenario has {m.n} agents)")
        self.name = m.ids[i]
        method = scn.method
        if method in BASELINE_FORMATION_METHODS:
            raise ValueError(
                f"method {method!r}: the distributed agent runs the consensus law (Eq. 12) with an "
                "avoidance filter (proposed, hooke-continuous, orca, cbf); apf/leader-follower are simulator-only"
            )
        self.tr = transport
        self.clock = transport.clock
        self.T = scn.control.period_s
        self.K = int(round(scn.duration_s / self.T))
        self.law = build_control_law(scn, m)
        self.fuser: TrackFuser | None = None
        self.recon: ReconPerception | None = None
        if self.opt.targets == "fused":
            self.m = m = self._fused_mission(scn, mission)
        self._own_id = np.array([i], dtype=np.intp)
        if vehicle is None:
            rng = np.random.default_rng(scn.seed + self.opt.seed_offset * (i + 1))
            vehicle = SimulatedVehicle(scn, m.start_pos[i], float(m.yaw[i]), rng)
        self.link: VehicleLink = vehicle
        self.book = SlotBook(m)
        self.origin = self.opt.origin
        self._o = (self.origin.lat0_deg, self.origin.lon0_deg, self.origin.alt0_m)
        self.group = int(m.group_of[i])
        self.events: list[dict] = []
        self._init_links()
        self._init_modes()
        self._subscribe()
        self.log = AgentLog.empty(self.K)
        if self.fuser is not None and not m.hunter[i]:
            self._init_recon()

    def _init_links(self) -> None:
        """Neighbours (subscriptions, consensus in-edges), the neighbour table or lockstep barrier, the
        message validator and the sequence counters."""
        m, i, o = self.m, self.i, self.opt
        self.nbrs = agent_neighbours(m, i, o.avoid_scope)
        sel = m.edges.recv == i
        self.in_src = m.edges.src[sel].astype(np.intp)
        self.in_w = m.edges.w[sel].astype(float)
        self.table = NeighbourTable(
            self.nbrs, o.stale_s, on_event=self._nb_event, extrapolate=o.extrapolate, avoid_age_s=o.avoid_keep_s
        )
        self.barrier = LockstepBarrier(self.nbrs) if o.lockstep else None
        self.recon_ids = [int(j) for j in np.nonzero(~m.hunter)[0]]
        self.validator = MessageValidator(
            o.swarm,
            max_speed_mps=1.5 * self.scn.vehicle.max_speed_mps,
            origin=self._o,
            max_range_m=max(2 * o.geofence_radius_m, 1000.0),
            max_age_s={
                MsgType.STATE: o.max_state_age_s,
                # an estimate is valid at its frame's capture time: it may arrive as late as the detector's
                # latency (YOLO: 1-4 s on a loaded machine) and still be predicted to now (ReceptionWatch)
                MsgType.TARGET: max(o.max_state_age_s, o.target_lost_s + latency_allowance(self.scn, o.target_latency_s)),
                MsgType.STATUS: 2.0,
                MsgType.COMMAND: 10.0,
                MsgType.ACK: 10.0,
            },
            clock=self.clock,
            max_seq_rate_hz={
                MsgType.STATE: max(100.0, 4.0 / self.T),
                MsgType.TARGET: max(100.0, 4.0 * max(1, len(m.targets)) / self.T),
            },
        )
        self.seq_state, self.seq_status, self.seq_ack, self.seq_target = (SequenceCounter() for _ in range(4))
        self.seq_vehicle = SequenceCounter()

    def _init_modes(self) -> None:
        """Mode, failsafe timers, command and override state at the start."""
        m, i = self.m, self.i
        self.mode = Mode.TRACKING if m.hunter[i] else Mode.HOVER
        self.reason = "start"
        self.hold_point = m.start_pos[i].copy()
        self.hold_z = float(m.z_ref[i])
        self.land_z = float(m.z_ref[i])
        self.target_override: int | None = None
        self.formation_override = None
        self.commands: dict[int, AckStatus] = {}
        self.targets_rx: dict[int, TargetEstimateMessage] = {}
        self.t0: float | None = None
        self.last_nb = -math.inf
        self.last_gs = -math.inf
        self._last_status = -math.inf
        self.overruns = 0
        self.max_lag_s = 0.0
        self._late_since: int | None = None
        self._late_max = 0.0
        self.t_meas = -math.inf
        self.resends = 0
        self.alive = True
        self.commanding = True  # False after a pilot override / autopilot failsafe: never fight it
        self.vehicle_stale = False
        self._stale_since = math.inf
        self.link_status = LinkStatus.ONLINE
        self.k = 0
        self.cpu: dict | None = None  # a process's CPU use over the mission (encircle.procs.CpuMeter), set by agent_main

    # ------------------------------------------------------------------------------------------ wiring

    @property
    def wire_id(self) -> int:
        return self.i

    def _subscribe(self) -> None:
        s, i = self.opt.swarm, self.i
        for j in self.nbrs:
            self.tr.subscribe(state_topic(s, j))
        self.tr.subscribe(status_topic(s, GS_HEARTBEAT_ID))
        self.tr.subscribe(command_topic(s, AddressKind.AGENT, i), qos=1)
        self.tr.subscribe(command_topic(s, AddressKind.ALL), qos=1)
        if self.group >= 0:
            self.tr.subscribe(command_topic(s, AddressKind.GROUP, self.group), qos=1)
        if self.opt.targets in ("messages", "fused"):
            for r in self.recon_ids:
                if r != i:
                    self.tr.subscribe(target_topic(s, r))

    def will(self) -> tuple[str, bytes, int, bool, int]:
        """Last will: retained STATUS OFFLINE (seq = max, so it is newer than every status before it)."""
        msg = StatusMessage(self.i, 0xFFFFFFFF, self.clock(), LinkStatus.OFFLINE, Mode.EMERGENCY)
        return status_topic(self.opt.swarm, self.i), encode(msg), 1, True, self.opt.will_expiry_s

    def _event(self, what: str, **kw) -> None:
        t = None if self.t0 is None else (self.clock() - self.t0)
        self.events.append({"t": t, "k": self.k, "event": what, **kw})

    def _nb_event(self, now, j, what, age) -> None:
        if self.t0 is not None:
            self.events.append(
                {
                    "t": now - self.t0,
                    "k": self.k,
                    "event": f"neighbour_{what}",
                    "neighbour": int(j),
                    "age_s": None if not math.isfinite(age) else round(age, 4),
                }
            )

    def publish_status(self, force: bool = False) -> None:
        now = self.clock()
        if not force and now - self._last_status < self.opt.status_period_s:
            return
        self._last_status = now
        link = (
            self.link_status
            if self.link_status != LinkStatus.ONLINE
            else (
                LinkStatus.DEGRADED if getattr(self.tr, "degraded", False) else LinkStatus.ONLINE  # takeover / storm
            )
        )
        msg = StatusMessage(self.i, self.seq_status.next(), now, link, self.mode)
        if self.link.flies_modes:
            self.publish_vehicle(now)
        self.tr.publish(status_topic(self.opt.swarm, self.i), encode(msg), qos=1, retain=True, expiry_s=self.opt.status_expiry_s)

    def publish_vehicle(self, now: float) -> None:
        """VEHICLE: the flight controller's mode, armed state, estimator health, link quality, state age."""
        st = self.link.status()
        msg = VehicleStatusMessage(
            self.i,
            self.seq_vehicle.next(),
            now,
            {"ardupilot": 1, "px4": 2}.get(st.kind, 0),
            int(getattr(self.link, "custom_mode", None) or 0),
            st.armed,
            st.ekf_ok,
            self.commanding,  # the agent is in control (set-points or a mode it asked for), not a pilot / failsafe
            st.link_quality,
            st.state_age_s,
        )
        self.tr.publish(vehicle_topic(self.opt.swarm, self.i), encode(msg), qos=0)

    def set_mode(self, mode: Mode, reason: str) -> None:
        if mode != self.mode or reason != self.reason:
            self._event("mode", mode=mode.name, reason=reason, previous=self.mode.name)
            previous, self.mode, self.reason = self.mode, mode, reason
            self._tell_vehicle(previous)
            self.publish_status(force=True)

    @property
    def state(self) -> SwarmState:
        """The vehicle's best-known state (the simulated model's truth; the autopilot's estimate), N = 1."""
        f = self.link.true_state()
        return SwarmState(f.pos[None], f.vel[None], f.euler[None], np.zeros((1, 3)))

    def _autopilot_flies(self) -> bool:
        """This period the vehicle flies its own mode (land/return/hold) or it was taken over: no set-point."""
        if not self.commanding:
            return True
        if not self.link.flies_modes:
            return False
        return self.mode in (Mode.LANDING, Mode.RETURNING, Mode.LANDED) or (
            self.mode == Mode.HOVER and self.reason in ("comms_silent", "vehicle_stale")
        )

    def _tell_vehicle(self, previous: Mode) -> None:
        """Mode changes the vehicle must know of: landing, return, hold and back to the law."""
        if not self.commanding:
            return
        if self.mode == Mode.LANDING:
            self.link.land()
        elif self.mode == Mode.RETURNING:
            self.link.return_home()
        elif self.mode == Mode.HOVER and self.reason in ("comms_silent", "vehicle_stale"):
            self.link.hold()
        elif previous in (Mode.HOVER, Mode.RETURNING) and self.link.flies_modes and self.mode in (Mode.TRACKING, Mode.HOVER):
            self.link.hand_over()

    def vehicle_events(self) -> None:
        """What the vehicle did by itself: touchdown → LANDED; a pilot's mode change or the autopilot's failsafe
        → stop commanding (EMERGENCY), reported; link loss/return and the autopilot's texts are logged."""
        for ev in self.link.events():
            if ev.kind == "touchdown":
                if self.mode != Mode.LANDED:
                    self.set_mode(Mode.LANDED, "touchdown")
            elif ev.kind in ("override", "failsafe"):
                self._event(ev.kind, **ev.detail)
                self.commanding = False
                reason = "pilot_override" if ev.kind == "override" else "autopilot_failsafe"
                self.set_mode(Mode.EMERGENCY, reason)
                print(f"agent {self.i}: {reason.replace('_', ' ')} ({ev.detail}); the agent stops commanding", flush=True)
            else:
                self._event(f"vehicle_{ev.kind}", **ev.detail)

    # ------------------------------------------------------------------------------------------ inbox

    def process(self) -> int:
        n = 0
        for t_recv, topic, payload in self.tr.poll():
            n += 1
            res = self.validator.validate(topic, payload)
            if not res.ok:
                continue
            msg = res.message
            if isinstance(msg, StateMessage):
                self._on_state(msg, t_recv)
            elif isinstance(msg, StatusMessage):
                if msg.agent_id == GS_HEARTBEAT_ID:
                    self.last_gs = self.clock()
            elif isinstance(msg, CommandMessage):
                self.last_gs = self.clock()
                self._on_command(msg)
            elif isinstance(msg, TargetEstimateMessage):
                if self.fuser is not None:
                    if self._target_drop is not None and self._target_drop.random() < self.opt.target_loss:
                        self.targets_dropped += 1
                        continue
                    self._fuse(msg, t_recv)
                    continue
                old = self.targets_rx.get(msg.target_id)
                if old is None or msg.timestamp > old.timestamp:
                    self.targets_rx[msg.target_id] = msg
        self._drain_own_estimates()
        return n

    def _on_state(self, msg: StateMessage, t_recv: float) -> None:
        j = msg.agent_id
        if j not in self.table:
            return
        p = msg.position_ned(self._o)
        v = msg.velocity_ned()
        if self.barrier is not None:
            self.barrier.add(j, msg.seq, p, v)
            self.last_nb = self.clock()
            return
        if self.table.update(j, msg.seq, msg.timestamp, p, v, int(msg.mode), t_recv):
            self.last_nb = self.clock()

    def _ack(self, cid: int, status: AckStatus) -> None:
        msg = AckMessage(self.i, cid, status, self.seq_ack.next(), self.clock())
        self.tr.publish(ack_topic(self.opt.swarm, self.i), encode(msg), qos=1)

    def _on_command(self, c: CommandMessage) -> None:
        if not c.addresses(self.i, self.group if self.group >= 0 else None):
            return
        if c.command_id in self.commands:  # a retry: acknowledge again, do not run again
            self._ack(c.command_id, self.commands[c.command_id])
            return
        status = self.apply_command(c)
        self.commands[c.command_id] = status
        self._event("command", kind=c.kind.name, command_id=c.command_id, status=status.name)
        self._ack(c.command_id, status)

    def apply_command(self, c: CommandMessage) -> AckStatus:
        m, i = self.m, self.i
        if not self.commanding:  # taken over by a pilot or the autopilot: nothing the agent would fly
            return AckStatus.REJECTED
        p = self.state.pos[0]
        if c.kind == CommandKind.LAND:
            if self.mode not in (Mode.LANDING, Mode.LANDED):
                self.hold_point = p.copy()
                self.land_z = float(p[2])
                self.set_mode(Mode.LANDING, "command")
            return AckStatus.ACCEPTED
        if c.kind == CommandKind.RETURN:
            if self.mode in (Mode.LANDING, Mode.LANDED):
                return AckStatus.REJECTED
            self.set_mode(Mode.RETURNING, "command")
            return AckStatus.ACCEPTED
        if c.kind == CommandKind.LOCK:
            if not 0 <= c.target_id < len(m.targets) or self.mode == Mode.LANDED:
                return AckStatus.REJECTED
            self.target_override = int(c.target_id)
            if self.mode in (Mode.LANDING,):
                return AckStatus.REJECTED
            self.set_mode(Mode.TRACKING if m.hunter[i] else Mode.HOVER, "command")
            return AckStatus.ACCEPTED
        if c.kind == CommandKind.FORMATION:
            if self.group < 0 or c.formation is None:
                return AckStatus.REJECTED
            try:
                self.formation_override = _formation_from_spec(c.formation)
            except (ValueError, TypeError):
                return AckStatus.REJECTED
            return AckStatus.ACCEPTED
        return AckStatus.REJECTED

    # ------------------------------------------------------------------------------------------ targets

    def _fused_mission(self, scn: Scenario, shared: Mission | None) -> Mission:
        """``targets="fused"``: the agent's own mission whose target trajectories are the fused estimates;
        the true trajectories go, guarded, to the synthetic frame source's world (``self._truth``)."""
        from encircle.perception.frames import guard_truth
        from encircle.perception.fusion import TrackFuser
        from encircle.swarm.recon import EstimatedTrajectory, ReceptionWatch, latency_allowance, target_cues

        m = build_mission(scn)  # never the shared one: its trajectories are the truth
        self._truth = guard_truth(m.targets, owner=f"agent {self.i}")
        psd = scn.perception.filter.accel_psd if scn.perception is not None and scn.perception.filter.model != "ctrv" else 0.05
        cues = target_cues(scn)
        lat = latency_allowance(scn, self.opt.target_latency_s)
        fuser = self.fuser = TrackFuser(ReceptionWatch.fusion_config(self.opt.target_lost_s, lat, accel_psd=psd), cues=cues)
        self.watch = ReceptionWatch(fuser, self.opt.target_lost_s, lat)
        hcfg = scn.perception.heading if scn.perception is not None else None
        m.targets = [EstimatedTrajectory(fuser, j, cues[j], lambda: self.t0, hcfg, self.watch) for j in range(len(cues))]
        self._own_est: deque = deque()
        self._target_drop = np.random.default_rng([scn.seed, 31337, self.i]) if self.opt.target_loss > 0 else None
        self.targets_dropped = 0
        self._target_status: dict[int, str] = {}
        self.est_log = np.full((self.K, 6), np.nan)  # own target: fused p_n, p_e, v_n, v_e, sigma_n, sigma_e per period
        self.est_status = np.zeros(self.K, np.int8)  # 0 none, 1 tracking, 2 lost
        self.est_heading = np.full(self.K, np.nan)  # own target: the heading its formation turned by (rad)
        return m

    def _init_recon(self) -> None:
        """A reconnaissance agent's onboard perception (``swarm/recon.py``) on its frame source."""
        from encircle.perception import frames as FR
        from encircle.perception.error_models import PoseErrorModel
        from encircle.swarm.recon import ReconPerception, vehicle_class

        scn, o, i = self.scn, self.opt, self.i
        if scn.perception is None:
            raise ValueError(
                f"agent {self.name}: targets=fused on a reconnaissance agent needs the scenario's perception section"
            )
        prof = scn.perception.profile
        intr, mount = prof.camera.intrinsics(), prof.camera.mount()
        rng = np.random.default_rng([scn.seed, 7919, i])
        detector = o.detector or scn.perception.detector
        yolo = scn.perception.yolo
        if detector == "yolo" and yolo.sources is not None and self.name not in yolo.sources:
            detector = "camera_model"
        self.telemetry = FR.TelemetryBuffer()
        if o.frames == "synthetic":
            world = FR.World(
                self._truth,
                [t.size_m for t in scn.targets],
                [vehicle_class(t.size_m) for t in scn.targets],
                0.0,
                scn.perception.iota_ht,
            )
            self._world = world
            pe = PoseErrorModel(prof.pose, 1, np.random.default_rng([scn.seed, 104729, i]))
            source: FR.FrameSource = FR.SyntheticFrameSource(
                world, intr, mount, pe, render=detector == "yolo", render_seed=scn.seed
            )
        elif o.frames == "video":
            if o.frames_telemetry is None or o.frames_camera_file is None:
                raise ValueError("video frame source: give the telemetry CSV and the camera YAML")
            source = FR.VideoFrameSource(
                o.frames_telemetry, o.frames_camera_file, video=o.frames_video, frames=o.frames_folder, origin=self.origin
            )
        elif o.frames == "camera":
            if o.camera is None:
                raise ValueError("camera frame source: give the camera (device index, file, RTSP URL or GStreamer pipeline)")
            source = FR.CameraFrameSource(o.camera, self.telemetry, intr, mount, clock=self.clock)
        else:
            raise ValueError(f"frame source {o.frames!r}: synthetic | video | camera")
        self.frames = source
        self.recon = ReconPerception(
            scn, i, source, self._publish_estimate, self.clock, rng, detector, o.yolo_model, yolo_threads=o.yolo_threads
        )
        if o.recon_thread:  # a process: the detector's first run before the agent reports ready
            self.recon.warm_up()
        self._worker: ReconWorker | None = None

    def _recon_pose(self, ts: float, fix) -> None:
        """The camera's pose this period: the true pose into the synthetic world (the camera is where the
        vehicle is), the agent's own telemetry into the buffer a live camera's frames are paired with."""
        from encircle.perception.frames import SyntheticFrameSource

        self.telemetry.push(ts, fix.pos, fix.euler)
        if isinstance(self.frames, SyntheticFrameSource):
            true = self.link.true_state()
            self._world.t0 = self._start_time()
            self.frames.observe(ts, true.pos, true.euler)

    def recon_step(self) -> None:
        """Inline perception (in-process runs): the newest frame through the chain; a worker thread's
        failure is raised here."""
        if self.recon is None:
            return
        if self._worker is not None:
            if self._worker.error is not None:
                raise RuntimeError(
                    f"agent {self.name}: reconnaissance thread failed: {self._worker.error}"
                ) from self._worker.error
            return
        every = self.scn.perception.yolo.every_n if self.scn.perception is not None else 1
        if self.recon.kind == "yolo" and self.k % every:
            return  # perception.yolo.every_n: the detector runs every n periods (the rate it achieves)
        self.recon.step()
        self._drain_own_estimates()

    def start_recon_thread(self) -> None:
        from encircle.swarm.recon import ReconWorker

        if self.recon is None or self._worker is not None:
            return
        assert self.scn.perception is not None
        self._worker = ReconWorker(self.recon, self.scn.perception.profile.detection.rate_hz)
        self._worker.start()

    def stop_recon(self) -> None:
        if self.recon is not None:
            if self._worker is not None:
                self._worker.close()
            self.recon.source.close()

    def _publish_estimate(self, msg: TargetEstimateMessage) -> None:
        """A TARGET message of the own perception: on the wire, and into the own fusion (any thread)."""
        self.tr.publish(target_topic(self.opt.swarm, self.i), encode(msg))
        self._own_est.append((self.clock(), msg))

    def _drain_own_estimates(self) -> None:
        if self.fuser is None:
            return
        while self._own_est:
            t_recv, msg = self._own_est.popleft()
            self._fuse(msg, t_recv)

    def _fuse(self, msg: TargetEstimateMessage, t_recv: float) -> None:
        from encircle.perception.fusion import SourceEstimate

        assert self.fuser is not None
        x = np.array([msg.p_ned[0], msg.p_ned[1], msg.v_ned[0], msg.v_ned[1]], float)
        h = None if msg.heading is None else np.array(msg.heading[:2], float)
        Ph = None if msg.heading is None else np.array(msg.heading_covariance(), float)
        self.watch.add(
            SourceEstimate(msg.source_id, msg.target_id, msg.timestamp, x, np.array(msg.covariance(), float), t_recv, h, Ph)
        )

    def _own_target(self) -> int:
        """The scenario target this agent serves: its group's (hunters; a LOCK overrides) or the one its
        follow path names (reconnaissance), else -1."""
        if self.target_override is not None:
            return int(self.target_override)
        if self.m.hunter[self.i]:
            return int(self.m.target_of[self.i])
        path = self.scn.agents[self.i].path
        if isinstance(path, ReconFollow):
            return self.m.target_ids.index(path.target)
        return -1

    def _mark_targets(self) -> None:
        """Only the own target's heading filter runs (``EstimatedTrajectory.active``): the agent flies no
        other group's formation."""
        own = self._own_target()
        for j, tr in enumerate(self.m.targets):
            tr.active = j == own  # type: ignore[attr-defined]  # EstimatedTrajectory in a fused mission

    def _note_target_status(self, k: int, t: float) -> None:
        """The own target's fused estimate into the log; lost/back/acquired as events."""
        ti = self._own_target()
        if ti < 0 or self.fuser is None:
            return
        tr = self.m.targets[ti]
        st = getattr(tr, "status", "none")
        f = self.fuser.for_label(ti, (self.t0 or 0.0) + t) if st != "none" else None
        if f is not None:
            self.est_log[k] = (*f.x[:4], math.sqrt(max(f.P[0, 0], 0.0)), math.sqrt(max(f.P[1, 1], 0.0)))
        self.est_status[k] = {"none": 0, "tracking": 1, "lost": 2}[st]
        old = self._target_status.get(ti, "none")
        if st != old:
            self._target_status[ti] = st
            what = {"lost": "target_lost", "tracking": "target_acquired" if old == "none" else "target_back"}.get(
                st, "target_dropped"
            )
            self._event(what, target=ti)

    def _target_states(self, t: float):
        tstates = [tr.state(t) for tr in self.m.targets]
        if self.opt.targets == "messages" and self.t0 is not None:
            now = self.t0 + t
            out = []
            for ti, s in enumerate(tstates):
                est = self.targets_rx.get(ti)
                if est is None:
                    out.append(s)
                    continue
                age = max(0.0, now - est.timestamp)
                pv = np.array(est.v_ned)
                out.append((np.array(est.p_ned) + pv * age, pv, np.zeros(3)))
            return out
        return tstates

    def publish_targets(self, t: float, ts: float) -> None:
        """Reconnaissance agents publish what they know of every target (the true states here)."""
        if self.m.hunter[self.i] or self.opt.targets != "messages":
            return
        for ti, tr in enumerate(self.m.targets):
            p, v, _ = tr.state(t)
            p3 = (float(p[0]), float(p[1]), float(p[2]))
            v3 = (float(v[0]), float(v[1]), float(v[2]))
            msg = TargetEstimateMessage(self.i, ti, self.seq_target.next(), ts, p3, v3)
            self.tr.publish(target_topic(self.opt.swarm, self.i), encode(msg))

    # ------------------------------------------------------------------------------------------ period

    def start(self, t0: float) -> None:
        self.t0 = float(t0)
        now = self.clock()
        self.last_nb = self.last_gs = now  # the silence timers start now
        self.publish_status(force=True)

    def _start_time(self) -> float:
        """``t0`` of :meth:`start`; a clear error if the agent was not started."""
        if self.t0 is None:
            raise RuntimeError(f"agent {self.i}: start(t0) must be called before the periods")
        return self.t0

    def begin_period(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Measure and publish the own state of period k; returns the measurement (p, v)."""
        self.k = k
        T = self.T
        t = k * T
        # stamped with the time of the measurement: an agent running late publishes where its vehicle is now,
        # not a state that looks late (or stale) to its neighbours (free-running on time: the period's start)
        ts = self.clock() if self.opt.lockstep else max(self._start_time() + t, self.clock())
        self.t_meas = ts
        fix = self.link.own_state(ts)
        self._meas = (fix.pos, fix.vel)
        if self.link.flies_modes and not self._vehicle_fresh(ts, fix):
            self.publish_targets(t, ts)
            return self._meas
        if self.recon is not None:
            self._recon_pose(ts, fix)
        msg = StateMessage.from_ned(self.i, k, ts, fix.pos, fix.vel, self._o, self.mode)
        self._state_payload = encode(msg)
        self.tr.publish(state_topic(self.opt.swarm, self.i), self._state_payload)
        self.publish_targets(t, ts)
        return self._meas

    def _vehicle_fresh(self, now: float, fix) -> bool:
        """A flight controller's state older than ``vehicle_stale_s`` is not published (the others must not avoid
        a guess) and the vehicle holds in its own mode (HOVER, ``vehicle_stale``: BRAKE / LOITER) until the state
        is fresh again (< half that age: back to the law). Stale for ``vehicle_lost_s``: the vehicle is lost —
        EMERGENCY, status VEHICLE_LOST (the ground station flags the agent lost), never commanded again."""
        age = self.link.status().state_age_s
        ok = bool(np.isfinite(fix.pos).all())
        limit = self.opt.vehicle_stale_s * (0.5 if self.vehicle_stale else 1.0)  # hysteresis
        fresh = ok and age <= limit
        a = round(age, 2) if math.isfinite(age) else None
        if not fresh and not self.vehicle_stale:
            self.vehicle_stale, self._stale_since = True, now
            self._event("vehicle_stale", state_age_s=a)
            if self.commanding and self.mode in (Mode.TRACKING, Mode.HOVER):
                self.set_mode(Mode.HOVER, "vehicle_stale")
        elif not fresh and self.link_status == LinkStatus.ONLINE and now - self._stale_since > self.opt.vehicle_lost_s:
            self._event("vehicle_lost", state_age_s=a)
            print(
                f"agent {self.i}: no state from the flight controller for {age:.1f} s: vehicle lost, stops commanding", flush=True
            )
            self.commanding = False
            self.link_status = LinkStatus.VEHICLE_LOST
            self.set_mode(Mode.EMERGENCY, "vehicle_lost")
        elif fresh and self.vehicle_stale:
            self._event("vehicle_back", after_s=round(now - self._stale_since, 2))
            self.vehicle_stale, self._stale_since = False, math.inf
            if self.commanding and self.mode == Mode.HOVER and self.reason == "vehicle_stale":
                self.set_mode(Mode.TRACKING if self.m.hunter[self.i] else Mode.HOVER, "vehicle_back")
        return fresh

    def resend_state(self) -> None:
        self.resends += 1
        self.tr.publish(state_topic(self.opt.swarm, self.i), self._state_payload)

    def _failsafes(self, now: float) -> None:
        if self.mode in (Mode.LANDING, Mode.LANDED) or not self.commanding:
            return
        p = self.state.pos[0]
        gs_silent = now - self.last_gs
        if gs_silent > self.opt.land_after_s:
            self.hold_point, self.land_z = p.copy(), float(p[2])
            self.set_mode(Mode.LANDING, "ground_station_silent")
            return
        if self.mode != Mode.RETURNING:
            r = math.hypot(p[0], p[1])
            if r > self.opt.geofence_radius_m or -p[2] > self.opt.geofence_max_alt_m:
                self._event("geofence_breach", r_m=round(r, 2), alt_m=round(-p[2], 2))
                self.set_mode(Mode.RETURNING, "geofence")
                return
        if self.mode == Mode.RETURNING:
            return
        silent = (now - self.last_nb > self.opt.hold_after_s or not self.nbrs) and gs_silent > self.opt.hold_after_s
        if silent and self.reason != "comms_silent":
            self.hold_point, self.hold_z = p.copy(), float(p[2])
            self.set_mode(Mode.HOVER, "comms_silent")
        elif not silent and self.reason == "comms_silent":
            self.set_mode(Mode.TRACKING if self.m.hunter[self.i] else Mode.HOVER, "comms_back")

    def control(self, k: int, view: NeighbourView) -> None:
        """Period k: the law (:func:`~encircle.control.law.command_step`, the simulator's function, M = 1)
        on the neighbour states in ``view``, the log row, then the vehicle advances one period."""
        t = k * self.T
        now = self.clock()
        self.vehicle_events()
        if not self.opt.lockstep:
            self._failsafes(now)
        if self.recon is not None:
            self.recon_step()
        c0 = time.perf_counter()
        if self.fuser is not None:
            self._mark_targets()
        tstates = self._target_states(t)
        if self.fuser is not None:
            self._note_target_status(k, t)
        formation = self._formation(t, tstates, view)
        if self.fuser is not None and (ti := self._own_target()) >= 0 and self.est_status[k] == 1:
            self.est_heading[k] = self.book.last_heading[ti]
        mode, cmd = self.mode, None
        if mode != Mode.LANDED and not self._autopilot_flies():
            x, v_cap = self._law_inputs(mode, tstates, formation, view)
            # every neighbour heard within avoid_keep_s, not only the fresh ones: a late one must not drop out
            cap = self.book.speed_cap()  # the neighbours fly under the phase's speed cap too
            v_nb = self.scn.vehicle.max_speed_mps if cap is None else min(cap, self.scn.vehicle.max_speed_mps)
            av, p_av, v_av = avoidance_inputs(view, self._meas[0], self.opt.stale_s, v_nb, self.opt.avoid_margin_max_m)
            nbrs = Neighbours(np.zeros(len(av), np.intp), p_av, v_av, view.ids[av], self._own_id)
            cmd = command_step(self.law, x, v_cap, nbrs)
            if len(av):
                self.log.max_age[k] = float(view.age[av].max())
        self._log_period(k, t, now, mode, cmd, int(view.fresh.sum()), time.perf_counter() - c0)
        if cmd is not None:  # landed: on the ground, at rest; an autopilot mode: no set-point
            self.link.send(cmd, now)
            step = getattr(self.link, "max_attitude_step", None)
            if step is not None:
                self.log.max_attitude_step = np.maximum(self.log.max_attitude_step, step)
            self.vehicle_events()

    def _formation(self, t: float, tstates, view: NeighbourView) -> FormationRef:
        """The formation offsets of every agent; slots are (re)assigned at a phase start from the start
        positions (first phase) or the newest known positions, the same on every agent."""
        m = self.m
        if self.book.phase_at(t) == self.book.phase:
            pos_assign = m.start_pos
        elif self.book.phase < 0:
            pos_assign = m.start_pos.copy()
        else:
            pos_assign = self._all_positions(view, self._meas[0])
        f = self.book.offsets(t, tstates, pos_assign)
        if self.formation_override is not None and self.group >= 0:
            g = self.m.groups[self.group]
            psi = self.book.last_heading[g.target]
            _, psi_dot = self.m.targets[g.target].heading(t, psi)
            off = formation_offsets(self.formation_override, len(g.members), t, psi, psi_dot)
            sel = self.book.perm[self.group]
            f.p[g.members], f.v[g.members], f.a[g.members] = off.p[sel], off.v[sel], off.a[sel]
        return f

    def _law_inputs(self, mode: Mode, tstates, formation: FormationRef, view: NeighbourView) -> tuple[LawInputs, float | None]:
        """The law's inputs for this agent in ``mode`` and the speed cap: tracking (and reconnaissance
        hover) use the fresh consensus in-neighbours; holds, return and landing fly a position hold."""
        m, i, o = self.m, self.i, slice(self.i, self.i + 1)
        v_cap = self.book.speed_cap()
        ti = self.target_override if self.target_override is not None else max(int(m.target_of[i]), 0)
        target = TargetRef(*(np.asarray(x, float)[None] for x in tstates[ti]))
        tracking, z_ref, hold = m.hunter[o].copy(), m.z_ref[o].copy(), m.start_pos[o].copy()
        hold_vel = None
        src, w, rows = self.in_src[:0], self.in_w[:0], np.zeros(0, np.intp)
        if self.fuser is not None and mode == Mode.TRACKING and getattr(m.targets[ti], "status", "none") == "none":
            tracking[:] = False  # no estimate of the target (yet, or any more): hold where it was
            hold[0] = self.hold_point
        elif self.fuser is not None and mode == Mode.HOVER and self.reason != "comms_silent" and not m.hunter[i]:
            from encircle.swarm.recon import recon_reference

            mine = self._own_target()
            est = (tstates[mine][0], tstates[mine][1], getattr(m.targets[mine], "status", "none")) if mine >= 0 else None
            p_ref, v_ref = recon_reference(self.scn, i, self.k * self.T, est, self.hold_point)
            if est is not None and est[2] == "tracking":
                self.hold_point = p_ref.copy()
            hold[0, :2], hold_vel = p_ref[:2], v_ref[None]
        if mode == Mode.TRACKING or (mode == Mode.HOVER and self.reason != "comms_silent" and not m.hunter[i]):
            if len(self.in_src):
                rows = view.select(self.in_src)
                f_in = view.fresh[rows]
                if view.mode is not None:  # a neighbour that left the formation (landing, taken over) leaves the consensus
                    f_in = f_in & ~np.isin(view.mode[rows], _LEFT_FORMATION)
                src, w, rows = self.in_src[f_in], renormalize_weights(self.in_w, f_in)[f_in], rows[f_in]
        else:
            tracking[:] = False
            if mode == Mode.HOVER:  # comms-silent hold
                hold[0], z_ref[0] = self.hold_point, self.hold_z
            elif mode == Mode.RETURNING:
                v_cap = self.opt.return_speed_mps if v_cap is None else min(v_cap, self.opt.return_speed_mps)
            elif mode == Mode.LANDING:
                self.land_z = min(0.0, self.land_z + self.opt.land_speed_mps * self.T)
                hold[0], z_ref[0] = self.hold_point, self.land_z
        edges = ConsensusEdges(np.zeros(len(src), np.intp), w, view.pos[rows], view.vel[rows], formation.p[src], formation.v[src])
        own = OwnState(self._meas[0][None], self._meas[1][None])
        f = FormationRef(formation.p[o], formation.v[o], formation.a[o])
        gains = Gains(m.kp[o], m.kv[o], m.pin[o])
        return LawInputs(own, f, target, gains, edges, HoldRef(tracking, hold, z_ref, hold_vel), m.yaw[o]), v_cap

    def _log_period(self, k: int, t: float, now: float, mode: Mode, cmd: Command | None, n_fresh: int, ctl: float) -> None:
        L, s = self.log, self.link.true_state()
        L.t[k], L.pos[k], L.vel[k], L.euler[k] = t, s.pos, s.vel, s.euler
        L.cmd[k] = 0.0 if cmd is None else cmd.setpoint.accel[0]
        L.limited[k] = 0 if cmd is None else int(cmd.limited[0])
        L.mode[k], L.n_fresh[k], L.ctl_time[k], L.wall[k] = int(mode), n_fresh, ctl, now
        sim = getattr(self.link, "sim_state", None)
        if sim is not None and (f := sim(s.t)) is not None:  # SITL: the simulator's truth at the same instant
            L.sim_pos[k], L.sim_vel[k], L.sim_euler[k] = f.pos, f.vel, f.euler

    def _all_positions(self, view: NeighbourView, p: np.ndarray) -> np.ndarray:
        pos = self.m.start_pos.copy()
        ok = np.isfinite(view.pos).all(axis=1)
        pos[view.ids[ok]] = view.pos[ok]
        pos[self.i] = p
        return pos

    def kill(self) -> None:
        """In process: the agent's process dies (its endpoint sends the last will)."""
        self.alive = False
        self._event("killed")
        self.tr.kill()

    # ------------------------------------------------------------------------------------------ loops

    def run_free(self, stop=lambda: False) -> None:
        """Free-running at the control rate on the wall clock, from ``self.t0``."""
        T, o = self.T, self.opt
        if o.recon_thread:
            self.start_recon_thread()
        for k in range(self.K):
            if stop():
                break
            ref = self._start_time() + k * T
            now = self.clock()
            if now < ref:
                time.sleep(ref - now)
                now = self.clock()
            self._note_lag(k, now - ref)
            self.log.start[k] = now
            self.process()
            self.begin_period(k)
            deadline = ref + o.gather_s
            while (now := self.clock()) < deadline:
                self.tr.wait(deadline - now)
                self.process()
            self.process()
            # the neighbours aged against the own measurement's time (late: now, not the period's nominal start)
            self.control(k, self.table.view(self.t_meas))
            self.publish_status()

    def _note_lag(self, k: int, lag: float) -> None:
        """Free-running: a period that starts more than one period late is an overrun (counted); the agent
        catches up by running the missed periods back to back (no sleep, no gather wait) with honest stamps.
        The first overrun of an episode and the catch-up (periods, largest lag) are events; a catch-up from
        more than ``stale_s`` behind is printed too."""
        if lag > self.T:
            self.overruns += 1
            self.max_lag_s = max(self.max_lag_s, lag)
            if self._late_since is None:
                self._late_since, self._late_max = k, lag
                self._event("overrun", lag_s=round(lag, 3))
            self._late_max = max(self._late_max, lag)
        elif self._late_since is not None:
            self._event("caught_up", periods=k - self._late_since, max_lag_s=round(self._late_max, 3))
            if self._late_max > self.opt.stale_s:  # long enough for the neighbours to see it late
                print(
                    f"agent {self.i}: {self._late_max:.2f} s behind the clock, caught up in {k - self._late_since} periods",
                    flush=True,
                )
            self._late_since = None

    def run_lockstep(self, stop=lambda: False) -> None:
        """Period k only after every neighbour's period-k state has arrived."""
        o = self.opt
        barrier = self.barrier
        if barrier is None:
            raise RuntimeError(f"agent {self.i}: run_lockstep needs an agent built with lockstep on")
        for k in range(self.K):
            if stop():
                break
            self.process()
            self.begin_period(k)
            t_wait = self.clock()
            last_send = t_wait
            while True:
                self.process()
                missing = barrier.missing(k)
                if not missing:
                    break
                now = self.clock()
                if now - last_send > o.resend_s:
                    self.resend_state()
                    last_send = now
                if now - t_wait > o.lockstep_timeout_s:
                    raise TimeoutError(
                        f"agent {self.i}: lockstep period {k}: no state from {missing} in {o.lockstep_timeout_s} s"
                    )
                self.tr.wait(0.05)
            self.control(k, barrier.view(k))
            self.publish_status()

    # ------------------------------------------------------------------------------------------ output

    def summary(self) -> dict:
        return {
            "agent": self.name,
            "index": self.i,
            "neighbours": self.nbrs,
            "final_mode": self.mode.name,
            "overruns": self.overruns,
            "max_lag_s": self.max_lag_s,
            "resends": self.resends,
            "deadlock": self.law.deadlock.counters() if self.law.deadlock is not None else None,
            "accepted": self.validator.accepted,
            "rejected": {r.value: n for r, n in self.validator.rejections.items()},
            "max_used_age_s": float(np.nanmax(self.log.max_age)) if np.isfinite(self.log.max_age).any() else None,
            "events": self.events,
            "neighbour_events": [list(e) for e in self.table.events],
            "options": {k: (v if not isinstance(v, GeodeticOrigin) else asdict(v)) for k, v in asdict(self.opt).items()},
            **self._target_summary(),
            "cpu": self.cpu,
            "vehicle": {**asdict(self.link.status()), **(self.link.summary() if hasattr(self.link, "summary") else {})},
        }

    def _target_arrays(self) -> dict:
        """fused: the own target's estimate per period; recon: its raw localizations and published estimates."""
        if self.fuser is None:
            return {}
        out = {
            "est": self.est_log,
            "est_status": self.est_status,
            "est_heading": self.est_heading,
            "est_target": np.array(self._own_target()),
        }
        if self.recon is not None:
            out["recon_raw"] = np.array(self.recon.raw, float).reshape(-1, 3)
            out["recon_published"] = np.array(self.recon.published, float).reshape(-1, 8)
        return out

    def _target_summary(self) -> dict:
        if self.fuser is None:
            return {}
        out: dict = {
            "fusion": {"received": self.fuser.received, "dropped_fault": self.targets_dropped, "events": self.fuser.events[-200:]}
        }
        if self.recon is not None:
            out["recon"] = self.recon.summary()
        return out

    def save(self, folder: str | Path) -> Path:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        L = self.log
        sim: dict = {"sim_pos": L.sim_pos, "sim_vel": L.sim_vel, "sim_euler": L.sim_euler} if np.isfinite(L.sim_pos).any() else {}
        np.savez(
            folder / f"agent-{self.i}.npz",
            t=L.t,
            pos=L.pos,
            vel=L.vel,
            euler=L.euler,
            cmd=L.cmd,
            limited=L.limited,
            mode=L.mode,
            n_fresh=L.n_fresh,
            max_age=L.max_age,
            ctl_time=L.ctl_time,
            wall=L.wall,
            start=L.start,
            max_attitude_step=L.max_attitude_step,
            k_done=np.array(self.k + 1),
            **self._target_arrays(),
            **sim,
        )
        if hasattr(self.link, "log_arrays"):  # a flight controller: set-points sent, ATTITUDE received
            np.savez(folder / f"agent-{self.i}-vehicle.npz", **self.link.log_arrays())
        p = folder / f"agent-{self.i}.json"
        p.write_text(json.dumps(self.summary(), indent=1, default=_json_default))
        return p


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


__all__ = [
    "Agent",
    "AgentOptions",
    "AgentLog",
    "DEFAULT_ORIGIN",
    "GS_HEARTBEAT_ID",
    "LockstepBarrier",
    "agent_neighbours",
    "GROUND_STATION_ID",
]
