"""The ground station. It monitors and commands; it takes no part in control.

* subscribes to everything of the swarm (``encircle/<swarm>/#``; the only client that does) and records
  every message it receives, raw, with its reception time (``comms.recording.RecordWriter``), plus its own events;
* monitors every agent: newest state (NED), link age (time since its last accepted message), mode and link
  from its STATUS, rejected-message counters per reason (its own validator, attributed to the topic's
  sender); an agent silent for ``lost_after_s`` (1 s) is flagged *lost* (event ``lost``; ``back`` when it
  is heard again; a last will OFFLINE flags it at once);
* publishes a heartbeat (STATUS from ``GS_HEARTBEAT_ID`` at 5 Hz) so that agents know it is alive;
* sends commands (LOCK, LAND, RETURN, FORMATION; QoS 1) and waits for every addressed agent's ACK,
  re-sending the same command id every ``retry_s`` (0.3 s) up to ``retries`` times;
* raises *alarms* (``alarms``, event ``alarm``, a line ``ALARM ...`` on stderr, and the live page):
  ``session_takeover`` — an agent's last will arrived while the agent was talking (a message less than
  ``takeover_alive_s`` = 1 s before it; a dropped network connection is noticed only after 1.5
  keep-alive periods of silence) and the agent is heard again within 2 s: the broker closed a live
  connection because another client connected with the same client id (MQTT v5 *session taken
  over*; mosquitto 2.0.11 sends no DISCONNECT 0x8E, the closed connection's will is what shows it) or
  the connection was reset; ``reconnect_storm`` — 3 wills of one agent within 10 s; ``link_degraded`` —
  an agent reports (STATUS DEGRADED) that its own client saw a takeover or a storm;
  ``ground_station_link`` — the ground station's own client did; ``sequence_jump`` — messages of an
  agent rejected for an implausible sequence jump (poisoning attempt, ``comms.validate``). An alarm of
  one kind and agent is raised at most once every ``alarm_repeat_s`` (5 s); every occurrence is counted.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import sys
import time
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from encircle.comms.messages import (
    NO_TARGET,
    AckMessage,
    AddressKind,
    CommandKind,
    CommandMessage,
    FormationSpec,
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
from encircle.comms.topics import command_topic, parse_topic, status_topic, swarm_prefix
from encircle.comms.validate import MessageValidator, Reason
from encircle.config.scenario import Scenario
from encircle.geodesy import GeodeticOrigin
from encircle.sim.mission import Mission, build_mission
from encircle.swarm.agent import DEFAULT_ORIGIN, GS_HEARTBEAT_ID
from encircle.swarm.recon_timing import TARGET_LOST_S, latency_allowance


@dataclass
class AgentMonitor:
    index: int
    name: str
    last_msg: float = -math.inf  # clock time of its last accepted message
    last_state_seq: int = -1
    pos: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    vel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    mode: str = "UNKNOWN"
    link: str = "UNKNOWN"
    lost: bool = False
    lost_at: float | None = None  # mission time
    states: int = 0
    rejected: Counter = field(default_factory=Counter)
    last_state_ts: float = -math.inf  # sender timestamp of the newest state shown
    last_status_ts: float = -math.inf
    wills: deque = field(default_factory=lambda: deque(maxlen=16))  # clock times of its last wills
    will_while_alive: float | None = None  # clock time of a will that came while it was talking
    vehicle: dict | None = None  # its flight controller (VEHICLE messages), None for a simulated vehicle

    def row(self, now: float) -> dict:
        return {
            "agent": self.name,
            "id": self.index,
            "link_age_s": None if not math.isfinite(self.last_msg) else round(now - self.last_msg, 3),
            "mode": self.mode,
            "link": self.link,
            "lost": self.lost,
            "states": self.states,
            "pos_ned_m": [None if not np.isfinite(x) else round(float(x), 3) for x in self.pos],
            "rejected": dict(self.rejected),
            "vehicle": self.vehicle,
        }


@dataclass
class PendingCommand:
    msg: CommandMessage
    topic: str
    expect: set[int]
    acks: dict[int, str] = field(default_factory=dict)
    attempts: int = 1
    next_retry: float = 0.0
    sent_at: float = 0.0
    done_at: float | None = None
    gave_up: bool = False


_COMMAND_KINDS = {
    "lock": CommandKind.LOCK,
    "land": CommandKind.LAND,
    "return": CommandKind.RETURN,
    "formation": CommandKind.FORMATION,
}


def parse_command(spec: str) -> dict:
    """``"T:KIND[:ADDRESS][:target=J][:name=circle,radius_m=4]"``, e.g. ``12:land:all``, ``8:return:agent=2``,
    ``5:lock:group=0:target=0``, ``10:formation:group=0:name=circle,radius_m=4``."""
    parts = spec.split(":")
    if len(parts) < 2:
        raise ValueError(f"--command {spec!r}: expected T:KIND[:ADDRESS]")
    out = {"t": float(parts[0]), "kind": parts[1].lower(), "address": "all", "target": NO_TARGET, "formation": None}
    if out["kind"] not in _COMMAND_KINDS:
        raise ValueError(f"--command {spec!r}: kind must be one of {sorted(_COMMAND_KINDS)}")
    for p in parts[2:]:
        if p == "all" or p.startswith("agent=") or p.startswith("group="):
            out["address"] = p
        elif p.startswith("target="):
            out["target"] = int(p.split("=", 1)[1])
        elif p.startswith("name="):
            kv = dict(x.split("=", 1) for x in p.split(","))
            name = kv.pop("name")
            out["formation"] = FormationSpec(name, {k: float(v) for k, v in kv.items()})
        else:
            raise ValueError(f"--command {spec!r}: cannot read {p!r}")
    return out


class GroundStation:
    def __init__(
        self,
        scn: Scenario,
        transport,
        *,
        swarm: str = "encircle",
        origin: GeodeticOrigin = DEFAULT_ORIGIN,
        record=None,
        lost_after_s: float = 1.0,
        target_lost_s: float | None = None,
        heartbeat_hz: float = 5.0,
        retries: int = 5,
        retry_s: float = 0.3,
        mission: Mission | None = None,
        takeover_alive_s: float = 1.0,
        alarm_repeat_s: float = 5.0,
        alarm_stream=None,
    ):
        self.scn = scn
        self.m = mission or build_mission(scn)
        self.tr = transport
        self.clock = transport.clock
        self.swarm = swarm
        self.origin = origin
        self._o = (origin.lat0_deg, origin.lon0_deg, origin.alt0_m)
        self.record = record
        self.lost_after_s = lost_after_s
        #: a designated target is lost after this much silence of its estimates (an *agent* after ``lost_after_s``)
        self.target_lost_s = TARGET_LOST_S if target_lost_s is None else float(target_lost_s)
        self.heartbeat_period = 1.0 / heartbeat_hz
        self.retries, self.retry_s = retries, retry_s
        self.validator = MessageValidator(
            swarm,
            max_speed_mps=1.5 * scn.vehicle.max_speed_mps,
            origin=self._o,
            max_age_s={
                MsgType.STATE: 1.0,
                MsgType.TARGET: max(1.0, self.target_lost_s + latency_allowance(scn)),  # valid at capture time (agent.py)
                MsgType.STATUS: 3600.0,
                MsgType.ACK: 10.0,
                MsgType.COMMAND: 10.0,
            },
            clock=self.clock,
            max_seq_rate_hz={
                MsgType.STATE: max(100.0, 4.0 / scn.control.period_s),
                MsgType.TARGET: max(100.0, 4.0 * max(1, len(self.m.targets)) / scn.control.period_s),
            },
        )
        self.takeover_alive_s, self.alarm_repeat_s = takeover_alive_s, alarm_repeat_s
        self.alarm_stream = sys.stderr if alarm_stream is None else alarm_stream
        self.alarms: list[dict] = []
        self.alarm_counts: Counter[str] = Counter()
        self._alarm_last: dict[tuple[str, int | None], float] = {}
        self._own_link = (0, 0)  # (takeovers, short connections in a row) of the own client, last seen
        self.agents = {i: AgentMonitor(i, name) for i, name in enumerate(self.m.ids)}
        self.events: list[dict] = []
        #: mission time (s) after which targets are no longer flagged lost or back: the reconnaissance agents
        #: stop at the mission's end, and the silence after it is not a loss (free-running: set by the loop)
        self.mission_end_s: float | None = None
        self.pending: dict[int, PendingCommand] = {}
        self.estimates: dict[tuple[int, int], tuple[float, TargetEstimateMessage]] = {}  # (source, target) -> newest
        self._init_tracks(self.target_lost_s)
        self._cid = itertools.count(1)
        self._seq_cmd, self._seq_hb = SequenceCounter(), SequenceCounter()
        self._last_hb = -math.inf
        self.t0: float | None = None
        self.messages = 0
        self.heartbeat_enabled = True
        self.cpu: dict | None = None  # a process's CPU use over the mission (encircle.procs.CpuMeter), set by ground_main
        transport.subscribe(f"{swarm_prefix(swarm)}/#", qos=1)

    # ------------------------------------------------------------------------------------------ helpers

    def mission_time(self, now: float | None = None) -> float | None:
        if self.t0 is None:
            return None
        return (self.clock() if now is None else now) - self.t0

    def _event(self, what: str, **kw) -> None:
        now = self.clock()
        ev = {"t": self.mission_time(now), "wall": now, "event": what, **kw}
        self.events.append(ev)
        if self.record is not None:
            self.record.event(now, ev)
        if self.echo_events and (what.startswith("target_") or what in ("lost", "back", "will")):
            t = ev["t"]
            detail = " ".join(f"{k}={v}" for k, v in kw.items())
            print(f"[ground t={'-' if t is None else f'{t:7.2f}'} s] {what} {detail}", flush=True)

    def alarm(self, kind: str, agent: AgentMonitor | None = None, **kw) -> dict | None:
        """Raise an alarm (at most once per ``alarm_repeat_s`` for one kind and agent; all are counted)."""
        now = self.clock()
        self.alarm_counts[kind] += 1
        key = (kind, None if agent is None else agent.index)
        if now - self._alarm_last.get(key, -math.inf) < self.alarm_repeat_s:
            return None
        self._alarm_last[key] = now
        who = {} if agent is None else {"agent": agent.name, "id": agent.index}
        a = {"t": self.mission_time(now), "wall": now, "kind": kind, **who, **kw}
        self.alarms.append(a)
        self._event("alarm", **{k: v for k, v in a.items() if k not in ("t", "wall")})
        where = f" {agent.name} (id {agent.index})" if agent is not None else ""
        detail = " ".join(f"{k}={v}" for k, v in kw.items())
        try:
            print(f"ALARM {kind}{where}: {detail}", file=self.alarm_stream, flush=True)
        except (OSError, ValueError):
            pass
        return a

    def _on_will(self, a: AgentMonitor) -> None:
        now = self.clock()
        a.wills.append(now)
        if now - a.last_msg <= self.takeover_alive_s:
            a.will_while_alive = now
        recent = [w for w in a.wills if now - w <= 10.0]
        if len(recent) >= 3:
            self.alarm("reconnect_storm", a, wills_10s=len(recent))

    def _check_own_link(self) -> None:
        c = getattr(self.tr, "client", None)
        if c is None:
            return
        state = (int(getattr(c, "takeovers", 0)), int(getattr(c, "short_in_row", 0)))
        if state != self._own_link:
            if state[0] > self._own_link[0] or state[1] >= 2:
                self.alarm("ground_station_link", takeovers=state[0], short_connections_in_row=state[1])
            self._own_link = state

    def start(self, t0: float) -> None:
        self.t0 = float(t0)
        now = self.clock()
        for a in self.agents.values():  # silence counts from the start
            if not math.isfinite(a.last_msg):
                a.last_msg = max(now, t0)
        self._event("start", t0=t0)

    # ------------------------------------------------------------------------------------------ inbox

    def process(self) -> int:
        n = 0
        for t_recv, topic, payload in self.tr.poll():
            n += 1
            self.messages += 1
            if self.record is not None:
                self.record.message(t_recv, topic, payload)
            info = parse_topic(topic)
            res = self.validator.validate(topic, payload)
            sender = info.sender_id if info is not None and info.msg_type != MsgType.COMMAND else None
            if res.reason is not None:  # not res.ok
                if sender in self.agents:
                    self.agents[sender].rejected[res.reason.value] += 1
                    if res.reason == Reason.SEQ_JUMP:
                        self.alarm("sequence_jump", self.agents[sender], detail=res.detail)
                continue
            msg = res.message
            assert msg is not None  # a result without a reason carries its message
            if isinstance(msg, CommandMessage) or getattr(msg, "sender", None) == GS_HEARTBEAT_ID:
                continue
            a = self.agents.get(msg.sender)
            if a is None:
                continue
            if isinstance(msg, StateMessage):
                if msg.timestamp > a.last_state_ts:  # the newest by its time (a late one is not shown)
                    a.last_state_ts = msg.timestamp
                    a.pos = np.array(msg.position_ned(self._o))
                    a.vel = np.array(msg.velocity_ned())
                    a.last_state_seq = msg.seq
                    a.mode = msg.mode.name
                a.states += 1
                self._heard(a, t_recv)
            elif isinstance(msg, StatusMessage):
                if msg.link == LinkStatus.OFFLINE:
                    a.link, a.mode = msg.link.name, msg.mode.name
                    self.validator.reset_sender(MsgType.STATUS, msg.sender)
                    self._event("will", agent=a.name, id=a.index)
                    self._on_will(a)
                    self._flag_lost(a, "last will")
                elif msg.link == LinkStatus.VEHICLE_LOST:  # the agent is up, its flight controller is gone
                    a.last_status_ts = max(a.last_status_ts, msg.timestamp)
                    a.link, a.mode = msg.link.name, msg.mode.name
                    self._flag_lost(a, "vehicle lost")
                elif msg.timestamp >= a.last_status_ts:
                    a.last_status_ts = msg.timestamp
                    a.link, a.mode = msg.link.name, msg.mode.name
                    if msg.link == LinkStatus.DEGRADED:
                        self.alarm(
                            "link_degraded", a, detail="the agent's client saw its session taken over or a reconnect storm"
                        )
                    if self.clock() - msg.timestamp < 2.0:
                        self._heard(a, t_recv)
            elif isinstance(msg, VehicleStatusMessage):
                self._on_vehicle(a, msg)
            elif isinstance(msg, TargetEstimateMessage):
                self.estimates[(msg.source_id, msg.target_id)] = (t_recv, msg)
                self._on_estimate(msg, t_recv)
                self._heard(a, t_recv)
            elif isinstance(msg, AckMessage):
                self._heard(a, t_recv)
                p = self.pending.get(msg.command_id)
                if p is not None and msg.sender not in p.acks:
                    p.acks[msg.sender] = msg.status.name
                    if p.expect <= set(p.acks) and p.done_at is None:
                        p.done_at = self.clock()
                        self._event(
                            "command_acked",
                            command_id=msg.command_id,
                            kind=p.msg.kind.name,
                            attempts=p.attempts,
                            latency_s=round(p.done_at - p.sent_at, 4),
                            acks=p.acks,
                        )
        return n

    def _on_vehicle(self, a: AgentMonitor, msg: VehicleStatusMessage) -> None:
        """An agent's flight controller: mode (named), armed, EKF, commanding, link quality; an alarm when the
        agent stops commanding it (pilot override, autopilot failsafe, vehicle lost)."""
        from encircle.flight.mavlink import COPTER_MODE_NAMES, PX4_MODE_NAMES

        kind = {1: "ardupilot", 2: "px4"}.get(msg.autopilot, "sim")
        names = COPTER_MODE_NAMES if msg.autopilot == 1 else PX4_MODE_NAMES if msg.autopilot == 2 else {}
        was = a.vehicle
        a.vehicle = {
            "autopilot": kind,
            "mode": names.get(msg.custom_mode, f"MODE{msg.custom_mode}"),
            "armed": msg.armed,
            "ekf_ok": msg.ekf_ok,
            "commanding": msg.commanding,
            "link_quality": round(float(msg.link_quality), 3),
            "state_age_s": round(float(msg.state_age_s), 3) if msg.state_age_s < 1e8 else None,
        }
        if was is not None and was["commanding"] and not msg.commanding:
            self.alarm(
                "vehicle_not_commanded",
                a,
                detail=f"the agent no longer commands its flight controller (mode {a.vehicle['mode']})",
            )

    def _heard(self, a: AgentMonitor, t: float) -> None:
        w = a.will_while_alive
        if w is not None:
            a.will_while_alive = None
            if t - w <= 2.0:
                self.alarm(
                    "session_takeover",
                    a,
                    detail=f"its connection was closed while it was talking and it was back {max(0.0, t - w):.2f} s later "
                    "(another client with its id, or a reset connection)",
                )
        a.last_msg = max(a.last_msg, t)
        if a.lost:
            a.lost = False
            self._event("back", agent=a.name, id=a.index)

    def _flag_lost(self, a: AgentMonitor, why: str) -> None:
        if a.lost:
            return
        a.lost = True
        a.lost_at = self.mission_time()
        self._event(
            "lost",
            agent=a.name,
            id=a.index,
            why=why,
            silent_s=round(self.clock() - a.last_msg, 3) if math.isfinite(a.last_msg) else None,
        )

    # ------------------------------------------------------------------------------------------ targets

    def _init_tracks(self, target_lost_s: float) -> None:
        """The ground station's own fusion of the reconnaissance estimates (no truth: the same
        :class:`~encircle.perception.fusion.TrackFuser` as the agents) and per-recon link figures."""
        from encircle.perception.fusion import TrackFuser
        from encircle.swarm.recon import ReceptionWatch, latency_allowance, target_cues

        lat = latency_allowance(self.scn)
        self.fuser = TrackFuser(ReceptionWatch.fusion_config(target_lost_s, lat), cues=target_cues(self.scn))
        self.watch = ReceptionWatch(self.fuser, target_lost_s, lat)
        self.track_status: dict[int, str] = {}
        self.echo_events = False  # print target/agent events on the terminal (encircle ground)
        self._last_print = -math.inf
        #: how often a target's lost/back status is checked (the fused estimate predicted to now); the station
        #: steps on every message burst (~50 Hz), and the flag is due within 1 s
        self.track_check_s = 0.1
        self._last_track_check = -math.inf
        self.recon_rx: dict[int, dict] = {}  # source -> {"times": deque of capture times, "lat": deque of latencies}

    def _on_estimate(self, msg: TargetEstimateMessage, t_recv: float) -> None:
        from collections import deque

        from encircle.perception.fusion import SourceEstimate

        x = np.array([msg.p_ned[0], msg.p_ned[1], msg.v_ned[0], msg.v_ned[1]], float)
        h = None if msg.heading is None else np.array(msg.heading[:2], float)
        Ph = None if msg.heading is None else np.array(msg.heading_covariance(), float)
        self.watch.add(
            SourceEstimate(msg.source_id, msg.target_id, msg.timestamp, x, np.array(msg.covariance(), float), t_recv, h, Ph)
        )
        r = self.recon_rx.setdefault(msg.source_id, {"times": deque(maxlen=400), "lat": deque(maxlen=400), "n": 0})
        if not r["times"] or msg.timestamp > r["times"][-1]:
            r["times"].append(msg.timestamp)  # one capture time per processed frame
        r["lat"].append(t_recv - msg.timestamp)
        r["n"] += 1

    def _track_status(self, now: float) -> None:
        """Flag a designated target lost (no estimate received for ``target_lost_s``) or back, once each
        (not after :attr:`mission_end_s`)."""
        mt = self.mission_time(now)
        if self.mission_end_s is not None and mt is not None and mt > self.mission_end_s:
            return
        for j in range(len(self.m.targets)):
            st = self.watch.target_state(j, now)[3]
            old = self.track_status.get(j, "none")
            if st != old:
                self.track_status[j] = st
                what = {"lost": "target_lost", "tracking": "target_acquired" if old == "none" else "target_back"}
                self._event(what.get(st, "target_dropped"), target=self.m.target_ids[j], id=j)

    def _print_status(self, now: float) -> None:
        """The terminal station's line every 5 s: each target's status and σ, each recon's rate and latency."""
        tr = " ".join(
            f"{x['target'] or '#' + str(x['track'])}:{x['status']}(age {x['age_s']:.2f}s, σ {math.sqrt(max(x['cov'][0] + x['cov'][2], 0)):.3f} m)"
            for x in self.tracks(now)
            if x["target"] is not None
        )
        rc = " ".join(f"{r['agent']}:{r['rate_hz']:.1f}Hz/{(r['latency_p50_s'] or 0) * 1e3:.0f}ms" for r in self.recon_links(now))
        fc = " ".join(
            f"{a.name}:{v['mode']}/{'armed' if v['armed'] else 'disarmed'}/EKF {'ok' if v['ekf_ok'] else 'BAD'}/"
            f"{100 * v['link_quality']:.0f}%{'' if v['commanding'] else '/NOT COMMANDED'}"
            for a in self.agents.values()
            if (v := a.vehicle) is not None
        )
        print(
            f"[ground t={self.mission_time(now):7.2f} s] targets {tr} | recon {rc}" + (f" | autopilots {fc}" if fc else ""),
            flush=True,
        )

    def tracks(self, now: float | None = None) -> list[dict]:
        """Every fused track: designation, status, age, position, velocity and its 2×2 position covariance."""
        now = self.clock() if now is None else now
        out = []
        for e in self.fuser.estimates(now):
            P = e.P[:2, :2]
            out.append(
                {
                    "track": e.track,
                    "target": None if e.label is None else self.m.target_ids[e.label],
                    "status": "lost"
                    if e.lost or now - self.watch.rx.get(e.track, -math.inf) > self.watch.silence_s(e.track)
                    else "tracking",
                    "age_s": round(e.age_s, 3),
                    "n": round(float(e.x[0]), 3),
                    "e": round(float(e.x[1]), 3),
                    "vn": round(float(e.x[2]), 3),
                    "ve": round(float(e.x[3]), 3),
                    "cov": [round(float(P[0, 0]), 6), round(float(P[0, 1]), 6), round(float(P[1, 1]), 6)],
                    "sources": [self.m.ids[s] if 0 <= s < self.m.n else str(s) for s in e.sources],
                }
            )
        return out

    def recon_links(self, now: float | None = None, window_s: float = 2.0) -> list[dict]:
        """Per reconnaissance agent: the detection rate it achieves (distinct capture times per second over
        the last ``window_s``) and the capture→reception latency (p50 / p99 of the newest 400 estimates)."""
        now = self.clock() if now is None else now
        out = []
        for src, r in sorted(self.recon_rx.items()):
            recent = [t for t in r["times"] if t >= now - window_s]
            lat = np.array(r["lat"], float)
            out.append(
                {
                    "agent": self.m.ids[src] if 0 <= src < self.m.n else str(src),
                    "rate_hz": round(len(recent) / window_s, 2),
                    "latency_p50_s": round(float(np.percentile(lat, 50)), 4) if len(lat) else None,
                    "latency_p99_s": round(float(np.percentile(lat, 99)), 4) if len(lat) else None,
                    "estimates": r["n"],
                }
            )
        return out

    # ------------------------------------------------------------------------------------------ periodic

    def step(self) -> None:
        self.process()
        self._check_own_link()
        now = self.clock()
        if self.heartbeat_enabled and now - self._last_hb >= self.heartbeat_period:
            self._last_hb = now
            hb = StatusMessage(GS_HEARTBEAT_ID, self._seq_hb.next(), now, LinkStatus.ONLINE, Mode.IDLE)
            self.tr.publish(status_topic(self.swarm, GS_HEARTBEAT_ID), encode(hb))
        if self.t0 is not None and now >= self.t0:
            for a in self.agents.values():
                if not a.lost and now - a.last_msg > self.lost_after_s:
                    self._flag_lost(a, "silent")
            if now - self._last_track_check >= self.track_check_s:  # not on every message: 10 Hz is enough
                self._last_track_check = now
                self._track_status(now)
            shows = self.recon_rx or any(a.vehicle is not None for a in self.agents.values())
            if self.echo_events and shows and now - self._last_print >= 5.0:
                self._last_print = now
                self._print_status(now)
        for cid, p in self.pending.items():
            if p.done_at is None and not p.gave_up and now >= p.next_retry:
                if p.attempts > self.retries:
                    p.gave_up = True
                    self._event(
                        "command_failed",
                        command_id=cid,
                        kind=p.msg.kind.name,
                        acks=p.acks,
                        missing=sorted(p.expect - set(p.acks)),
                    )
                    continue
                p.attempts += 1
                p.next_retry = now + self.retry_s
                self._publish_command(p, now)

    def _publish_command(self, p: PendingCommand, now: float) -> None:
        c = p.msg
        msg = CommandMessage(
            c.command_id, self._seq_cmd.next(), now, c.kind, c.address_kind, c.address_id, c.target_id, c.formation
        )
        self.tr.publish(p.topic, encode(msg), qos=1)

    # ------------------------------------------------------------------------------------------ commands

    def send(
        self, kind: CommandKind | str, address: str = "all", target_id: int = NO_TARGET, formation: FormationSpec | None = None
    ) -> int:
        """Send a command (``address``: ``all``, ``agent=K``, ``group=G``); returns its command id.
        ``step()`` re-sends it until every addressed agent has acknowledged it."""
        if isinstance(kind, str):
            kind = _COMMAND_KINDS[kind.lower()]
        if address == "all":
            ak, aid = AddressKind.ALL, 0
            expect = {i for i, a in self.agents.items() if not a.lost}
        elif address.startswith("agent="):
            ak, aid = AddressKind.AGENT, int(address.split("=", 1)[1])
            expect = {aid}
        elif address.startswith("group="):
            ak, aid = AddressKind.GROUP, int(address.split("=", 1)[1])
            expect = {int(j) for j in self.m.groups[aid].members}
        else:
            raise ValueError(f"address {address!r}: all | agent=K | group=G")
        if kind == CommandKind.LOCK and target_id == NO_TARGET:
            target_id = 0
        now = self.clock()
        cid = next(self._cid)
        msg = CommandMessage(cid, 0, now, kind, ak, aid, target_id, formation)
        p = PendingCommand(msg, command_topic(self.swarm, ak, aid), expect, sent_at=now, next_retry=now + self.retry_s)
        self.pending[cid] = p
        self._publish_command(p, now)
        self._event("command_sent", command_id=cid, kind=kind.name, address=address, target=target_id)
        return cid

    # ------------------------------------------------------------------------------------------ report

    def monitor(self) -> list[dict]:
        now = self.clock()
        return [a.row(now) for a in self.agents.values()]

    def summary(self) -> dict:
        return {
            "messages": self.messages,
            "accepted": self.validator.accepted,
            "rejected": {r.value: n for r, n in self.validator.rejections.items()},
            "agents": self.monitor(),
            "alarms": self.alarms,
            "alarm_counts": dict(self.alarm_counts),
            "tracks": self.tracks(),
            "recon": self.recon_links(),
            "events": self.events,
            "cpu": self.cpu,
            "commands": {
                cid: {
                    "kind": p.msg.kind.name,
                    "attempts": p.attempts,
                    "acks": p.acks,
                    "latency_s": None if p.done_at is None else round(p.done_at - p.sent_at, 4),
                    "gave_up": p.gave_up,
                }
                for cid, p in self.pending.items()
            },
        }

    def run(self, until: float, schedule: list[dict] | None = None, stop=lambda: False, tick_s: float = 0.02, hook=None) -> None:
        """Until wall time ``until``: heartbeat, monitoring, and the scheduled commands (mission times).
        ``hook()`` runs after every step (the web page's snapshots and commands, ``encircle.web.live``)."""
        todo = sorted(schedule or [], key=lambda c: c["t"])
        while self.clock() < until and not stop():
            self.tr.wait(tick_s)
            self.step()
            if hook is not None:
                hook()
            mt = self.mission_time()
            while todo and mt is not None and mt >= todo[0]["t"]:
                c = todo.pop(0)
                self.send(c["kind"], c["address"], c["target"], c["formation"])
        self.step()


def write_summary(gs: GroundStation, path, final: bool = True) -> None:
    """The monitor summary as JSON, replaced atomically; ``final`` False: a periodic one while the mission
    runs (what is left should the station be killed), with its mission time."""
    from pathlib import Path

    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps({**gs.summary(), "final": final, "mission_time_s": gs.mission_time()}, indent=1, default=str))
    tmp.replace(p)


def _periodic_summary(gs: GroundStation, summary: str | None, hook, every_s: float = 1.0):
    """``hook`` plus a non-final summary every ``every_s`` (``ground_main``)."""
    if not summary:
        return hook
    last = [time.monotonic()]

    def tick() -> None:
        if hook is not None:
            hook()
        now = time.monotonic()
        if now - last[0] >= every_s:
            last[0] = now
            write_summary(gs, summary, final=False)

    return tick


def _ground_record(record: str, scn: Scenario, m, swarm: str, origin: GeodeticOrigin, lockstep: bool, faults: dict | None):
    """The recording writer of ``ground_main(record=...)``, its header describing the run."""
    from dataclasses import asdict

    from encircle.comms.recording import RecordWriter

    return RecordWriter(
        record,
        {
            "format": "encircle-swarm-record",
            "version": 1,
            "swarm": swarm,
            "origin": asdict(origin),
            "period_s": scn.control.period_s,
            "ids": m.ids,
            "lockstep": lockstep,
            "faults": faults or {},
            "scenario": scn.model_dump(mode="json"),
        },
    )


def _ground_web(gs: GroundStation, web: dict, password: str | None):
    """The live page for ``ground_main(web=...)``: (server, LiveWeb)."""
    from encircle.comms.broker import GROUND_STATION_USER
    from encircle.web.live import LiveWeb
    from encircle.web.server import WebServer, is_loopback

    host = web.get("host", "127.0.0.1")
    auth: tuple[str, str] | None = None
    if not is_loopback(host):
        if not password:
            raise ValueError(
                f"--web-host {host}: serving beyond the loopback needs basic auth with the ground-station "
                "user's broker password (--credentials of a --secure swarm)"
            )
        auth = (GROUND_STATION_USER, password)
    server = WebServer(host, int(web.get("port", 8765)), auth=auth).start()
    print(f"ground station page: {server.url}", flush=True)
    return server, LiveWeb(gs, server)


def _await_start(gs: GroundStation, start_file: str | None, t0: float | None, stop: dict, hook) -> float | None:
    """Heartbeat while waiting for the launcher's start signal (at most 120 s); the mission's t0 or None."""
    from encircle.swarm.process import wait_start

    end_wait = time.time() + 120.0
    while not stop["flag"] and time.time() < end_wait:
        gs.step()
        if hook is not None:
            hook()
        if t0 is not None or start_file is None or os.path.exists(start_file):
            return wait_start(start_file, t0)
        time.sleep(0.02)
    return None


def _ground_loop(gs: GroundStation, scn: Scenario, start: float, dur: float, lockstep: bool, schedule, stop: dict, hook) -> None:
    """Monitor and command until the end: free-running until ``start + dur``; lockstep at the swarm's own
    pace, until every agent has sent its last state (or is lost)."""
    if not lockstep:
        gs.mission_end_s = dur
        gs.run(start + dur + 1.0, schedule, stop=lambda: stop["flag"], hook=hook)
        return
    K = int(round(scn.duration_s / scn.control.period_s))
    hard_end = time.time() + 20 * dur + 60
    while time.time() < hard_end and not stop["flag"]:
        gs.run(time.time() + 0.2, stop=lambda: stop["flag"], hook=hook)
        if all(a.last_state_seq >= K - 1 or a.lost for a in gs.agents.values()):
            break
    gs.run(time.time() + 0.5, hook=hook)


def _ground_close(gs: GroundStation, tr, rec, server, summary: str | None) -> None:
    """End of ``ground_main``: close the recording, write the summary, stop the page and the transport."""
    if rec is not None:
        rec.close()
    if summary:
        write_summary(gs, summary)
    if server is not None:
        server.close()
    tr.close()


def ground_main(
    scenario: str,
    broker: str = "mqtt://127.0.0.1:1883",
    *,
    overrides: dict | None = None,
    swarm: str = "encircle",
    origin: GeodeticOrigin = DEFAULT_ORIGIN,
    credentials: str | None = None,
    ca_cert: str | None = None,
    record: str | None = None,
    summary: str | None = None,
    start_file: str | None = None,
    t0: float | None = None,
    ready_file: str | None = None,
    duration_s: float | None = None,
    commands: list[str] | None = None,
    lost_after_s: float = 1.0,
    lockstep: bool = False,
    faults: dict | None = None,
    web: dict | None = None,
) -> int:
    """``encircle ground``: monitor, command, record until the end of the scenario (or SIGTERM / Ctrl-C).
    ``web={"host": H, "port": P}``: also serve the live page (``encircle.web``); on another address than
    the loopback behind basic auth with the ground-station user's broker credentials."""
    from encircle.comms.broker import GROUND_STATION_USER
    from encircle.config.scenario import load_scenario
    from encircle.procs import CpuMeter
    from encircle.swarm.process import _dump_profile, _profiler, connect_transport, stop_flag, touch

    scn = load_scenario(scenario, overrides)
    tr, password = connect_transport(GROUND_STATION_USER, broker, credentials, ca_cert)
    m = build_mission(scn)
    rec = _ground_record(record, scn, m, swarm, origin, lockstep, faults) if record else None
    gs = GroundStation(scn, tr, swarm=swarm, origin=origin, record=rec, lost_after_s=lost_after_s, mission=m)
    gs.echo_events = True
    schedule = [parse_command(c) for c in commands or []]
    server, live = _ground_web(gs, web, password) if web is not None else (None, None)
    hook = _periodic_summary(gs, summary, live.tick if live is not None else None)
    stop = stop_flag()
    tr.start()
    try:
        if not tr.wait_connected(30.0):
            raise ConnectionError(f"ground station: no connection to {broker} in 30 s")
        time.sleep(0.2)
        touch(ready_file)
        start = _await_start(gs, start_file, t0, stop, hook)
        if start is None:
            return 1
        gs.start(start)
        if rec is not None:
            rec.header_update(time.time(), {"t0": start})
        meter = CpuMeter()
        prof = _profiler("ground")
        try:
            _ground_loop(gs, scn, start, scn.duration_s if duration_s is None else duration_s, lockstep, schedule, stop, hook)
        except KeyboardInterrupt:
            pass
        finally:
            _dump_profile(prof, "ground")
            mt = gs.mission_time()
            gs.cpu = meter.report(min(mt if mt is not None else 0.0, scn.duration_s if duration_s is None else duration_s))
        return 0
    finally:
        _ground_close(gs, tr, rec, server, summary)
