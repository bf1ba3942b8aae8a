"""The same page over a recording (``*.encrec``) or a finished simulation's output folder (``timeseries``):
``load_frames`` turns either into arrays on the control grid, ``ReplayPlayer`` plays them (play, pause,
speed, seek, from the page) and publishes the same snapshots as the live ground station.

A recording: agent i's row k is its STATE message with sequence number k (``sim.recorded.build_result``,
lat/lon/alt -> NED with pymap3d about the recorded origin), its mode is that message's mode, *lost* is the
ground station's recorded ``lost`` / ``back`` events (else: after its last state), link age is the time
since the last message the ground station received from it, rejected counters come from running the
validator over the recording on its reception times, target estimates are the recorded TARGET messages,
commands the recorded command events. A simulation folder: the rows of its ``timeseries`` / ``targets``
tables, Parquet or CSV (every agent flying, no link).
"""

from __future__ import annotations

import json
import math
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from encircle.geodesy import DEFAULT_ORIGIN, GeodeticOrigin
from encircle.web.snapshot import HISTORY_DT, SERIES_S, TRAIL_S, History, display_state, f, group_errors


@dataclass
class Frames:
    name: str
    source: str
    t: np.ndarray  # (K,)
    ids: list[str]
    roles: list[str]
    group_of: np.ndarray  # (N,)
    groups: list[dict]  # {"id", "members"}
    target_ids: list[str]
    pos: np.ndarray  # (K, N, 3) NED
    vel: np.ndarray  # (K, N, 3)
    slot: np.ndarray  # (K, N, 2), NaN for recon agents
    err: np.ndarray  # (K, N)
    nn: np.ndarray  # (K, N)
    tpos: np.ndarray  # (K, M, 2)
    Rs: float
    Rc: float
    origin: GeodeticOrigin
    period_s: float
    modes: np.ndarray | None = None  # (K, N) mode names
    lost: np.ndarray | None = None  # (K, N) bool
    recv: list[np.ndarray] = field(default_factory=list)  # per agent: sorted reception times (mission time)
    rejects: list[tuple[float, int, str]] = field(default_factory=list)  # (t, agent, reason), sorted by t
    estimates: dict = field(default_factory=dict)  # (source, target) -> (t (L,), n, e, cov (L, 3))
    commands: list[dict] = field(default_factory=list)  # recorded command events (mission time "t")

    @property
    def K(self) -> int:
        return len(self.t)

    def meta(self, path: str) -> dict:
        start = self.pos[0]
        return {
            "type": "meta",
            "source": "replay",
            "name": self.name,
            "title": f"{self.name} (replay of {Path(path).name})",
            "ids": self.ids,
            "roles": self.roles,
            "group_of": [int(g) for g in self.group_of],
            "groups": self.groups,
            "targets": self.target_ids,
            "Rs_m": self.Rs,
            "Rc_m": self.Rc,
            "origin": {"lat0_deg": self.origin.lat0_deg, "lon0_deg": self.origin.lon0_deg, "alt0_m": self.origin.alt0_m},
            "period_s": self.period_s,
            "t_end": float(self.t[-1]) if self.K else 0.0,
            "path": str(path),
            "start": [[f(p[0]), f(p[1])] for p in start],
            "formations": [],
            "kind": self.source,
        }


def _groups(m) -> list[dict]:
    return [{"id": g.id, "members": [int(j) for j in g.members]} for g in m.groups]


def _role(r) -> str:
    return str(getattr(r, "value", r))


def frames_from_record(path: str | Path, agent_logs: str | Path | None = None) -> Frames:
    """A recording on the control grid (see the module docstring): positions from its STATE messages
    (``build_result``), then modes, reception times, rejections and target estimates from replaying its
    messages through the validator, lost flags and commands from the ground station's events."""
    from encircle.comms.recording import iter_events, read_record
    from encircle.sim.recorded import build_result

    res = build_result(path, agent_logs)
    header, recs = read_record(path)
    m, log = res.mission, res.log
    scn = m.scenario
    K, N = log.pos.shape[:2]
    T = scn.control.period_s
    origin = _record_origin(header)
    t0 = header.get("t0")
    if t0 is None:
        t0 = recs[0][0] if recs else 0.0
    heard = _replay_messages(recs, header, scn, origin, t0, K, N)
    evs = list(iter_events(recs))
    return Frames(
        name=scn.name,
        source="record",
        t=log.t.copy(),
        ids=list(m.ids),
        roles=[_role(r) for r in m.roles],
        group_of=m.group_of.copy(),
        groups=_groups(m),
        target_ids=list(m.target_ids),
        pos=log.pos,
        vel=log.vel,
        slot=log.slot[:, :, :2],
        err=log.track_err,
        nn=log.nn_dist,
        tpos=log.target_pos[:, :, :2],
        Rs=scn.avoidance.Rs_m,
        Rc=scn.max_Rc_m,
        origin=origin,
        period_s=T,
        modes=_mode_names(heard.modes),
        lost=_lost_flags(evs, K, N, T, res.extra),
        recv=[np.array(sorted(r)) for r in heard.recv],
        rejects=sorted(heard.rejects),
        estimates={k: np.array(v) for k, v in heard.estimates.items()},
        commands=_command_events(evs),
    )


def _record_origin(header: dict) -> GeodeticOrigin:
    """The recording's NED origin (the default origin for any part its header lacks)."""
    o = header.get("origin", {})
    return GeodeticOrigin(
        o.get("lat0_deg", DEFAULT_ORIGIN.lat0_deg),
        o.get("lon0_deg", DEFAULT_ORIGIN.lon0_deg),
        o.get("alt0_m", DEFAULT_ORIGIN.alt0_m),
    )


@dataclass
class _Heard:
    """What the ground station heard, by replaying a recording's messages: each STATE message's mode by
    (sequence number, sender) (-1 where none), each agent's reception times, the (time, sender, reason)
    of rejected messages, and the target estimates by (sender, target) as (t, n, e, cov nn, ne, ee)."""

    modes: np.ndarray
    recv: list[list[float]]
    rejects: list[tuple[float, int, str]]
    estimates: defaultdict[tuple[int, int], list[tuple[float, ...]]]


def _replay_messages(recs: list, header: dict, scn, origin: GeodeticOrigin, t0: float, K: int, N: int) -> _Heard:
    """Run the recorded messages through the validator on their reception times (mission time: less
    ``t0``); only the messages of agents ``0 .. N-1`` count."""
    from encircle.comms.messages import MsgType, StateMessage, TargetEstimateMessage
    from encircle.comms.topics import parse_topic
    from encircle.comms.validate import MessageValidator

    heard = _Heard(np.full((K, N), -1, dtype=np.int16), [[] for _ in range(N)], [], defaultdict(list))
    cur_t = [0.0]
    validator = MessageValidator(
        header.get("swarm", "encircle"),
        max_speed_mps=1.5 * scn.vehicle.max_speed_mps,
        origin=(origin.lat0_deg, origin.lon0_deg, origin.alt0_m),
        max_age_s={MsgType.STATE: 1.0, MsgType.TARGET: 1.0, MsgType.STATUS: 3600.0, MsgType.ACK: 10.0, MsgType.COMMAND: 10.0},
        clock=lambda: cur_t[0],
    )
    for t_recv, kind, topic, payload in recs:
        if kind != 0:
            continue
        info = parse_topic(topic)
        sender = info.sender_id if info is not None and info.msg_type != MsgType.COMMAND else None
        cur_t[0] = t_recv
        r = validator.validate(topic, payload)
        if r.reason is not None:  # not r.ok
            if sender is not None and 0 <= sender < N:
                heard.rejects.append((t_recv - t0, sender, r.reason.value))
            continue
        msg = r.message
        s = getattr(msg, "sender", None)
        if s is None or not 0 <= s < N:
            continue
        heard.recv[s].append(t_recv - t0)
        # a valid message's type is its topic's (the validator refuses others): STATE ⇔ StateMessage
        if isinstance(msg, StateMessage) and 0 <= msg.seq < K:
            heard.modes[msg.seq, s] = int(msg.mode)
        elif isinstance(msg, TargetEstimateMessage):
            c = msg.cov_upper
            heard.estimates[(s, msg.target_id)].append((msg.timestamp - t0, msg.p_ned[0], msg.p_ned[1], c[0], c[1], c[4]))
    return heard


def _mode_names(modes: np.ndarray) -> np.ndarray:
    """Mode codes by (row, agent) as names: the last known mode held forward and the first one backward;
    ``UNKNOWN`` for an agent that sent no mode, or a code that is no mode."""
    from encircle.comms.messages import Mode

    K = modes.shape[0]
    valid = modes >= 0
    idx = np.maximum.accumulate(np.where(valid, np.arange(K)[:, None], 0), axis=0)
    first = np.where(valid.any(axis=0), valid.argmax(axis=0), 0)
    idx = np.where(np.maximum.accumulate(valid, axis=0), idx, first[None, :])
    modes = np.take_along_axis(modes, idx, axis=0)
    names = np.array([m_.name for m_ in Mode] + ["UNKNOWN"], dtype=object)
    code = {int(m_): j for j, m_ in enumerate(Mode)}
    lut = np.full(256, len(names) - 1)
    for mc, j in code.items():
        lut[mc] = j
    return names[lut[np.where(modes >= 0, modes, 255)]]


def _lost_flags(evs: list[dict], K: int, N: int, T: float, extra: dict) -> np.ndarray:
    """Lost by (row, agent): the ground station's own ``lost`` / ``back`` verdicts from the control period
    they fall in, or, in a recording without them, not alive (after an agent's last state)."""
    lost = np.zeros((K, N), bool)
    have_lost_events = False
    for e in evs:
        if e.get("event") in ("lost", "back") and e.get("t") is not None and 0 <= int(e.get("id", -1)) < N:
            have_lost_events = True
            k = max(0, int(math.ceil(float(e["t"]) / T - 1e-9)))
            lost[k:, int(e["id"])] = e["event"] == "lost"
    if not have_lost_events:
        lost = ~extra["alive"]
    return lost


def _command_events(evs: list[dict]) -> list[dict]:
    """The recorded command events (sent, acknowledged, failed) in time order."""
    return sorted(
        [e for e in evs if e.get("event") in ("command_sent", "command_acked", "command_failed") and e.get("t") is not None],
        key=lambda e: float(e["t"]),
    )


def _index(names: np.ndarray, order: list[str]) -> np.ndarray:
    """Each name's position in ``order`` (−1 for names not there)."""
    lut = {x: i for i, x in enumerate(order)}
    uniq, inv = np.unique(names.astype(str), return_inverse=True)
    return np.array([lut.get(str(u), -1) for u in uniq], dtype=np.intp)[inv] if len(uniq) else np.zeros(0, np.intp)


def frames_from_dir(folder: str | Path) -> Frames:
    """A finished simulation's (or replay's) output folder: ``timeseries`` and ``targets`` (Parquet or CSV,
    read by :mod:`encircle.sim.tables`), ``scenario.json``."""
    from encircle.config.scenario import load_scenario_dict
    from encircle.sim.mission import build_mission
    from encircle.sim.tables import read_table, table_path

    folder = Path(folder)
    scn = load_scenario_dict(json.loads((folder / "scenario.json").read_text()), str(folder / "scenario.json"))
    m = build_mission(scn)
    N = m.n
    cols = ["t_s", "agent", "n_m", "e_m", "d_m", "vn_mps", "ve_mps", "vd_mps", "slot_n_m", "slot_e_m", "track_err_m", "nn_dist_m"]
    ts = read_table(folder, "timeseries", cols)
    i = _index(ts["agent"], list(m.ids))
    keep = i >= 0
    t, k = np.unique(np.round(ts["t_s"][keep], 9), return_inverse=True)
    i = i[keep]
    K = len(t)
    pos, vel = np.full((K, N, 3), np.nan), np.zeros((K, N, 3))
    slot, err, nn = np.full((K, N, 2), np.nan), np.full((K, N), np.nan), np.full((K, N), np.inf)
    pos[k, i] = np.column_stack([ts[c][keep] for c in ("n_m", "e_m", "d_m")])
    vel[k, i] = np.column_stack([ts[c][keep] for c in ("vn_mps", "ve_mps", "vd_mps")])
    slot[k, i] = np.column_stack([ts[c][keep] for c in ("slot_n_m", "slot_e_m")])
    err[k, i] = ts["track_err_m"][keep]
    nn[k, i] = ts["nn_dist_m"][keep]
    del ts
    M = len(m.target_ids)
    tpos = np.full((K, M, 2), np.nan)
    if table_path(folder, "targets") is not None:
        tg = read_table(folder, "targets", ["t_s", "target", "n_m", "e_m"])
        j = _index(tg["target"], list(m.target_ids))
        kt = np.searchsorted(t, np.round(tg["t_s"], 9))
        ok = (j >= 0) & (kt < K)
        ok[ok] &= np.isclose(t[kt[ok]], tg["t_s"][ok], atol=5e-4)
        tpos[kt[ok], j[ok]] = np.column_stack([tg["n_m"][ok], tg["e_m"][ok]])
    origin = DEFAULT_ORIGIN
    mj = folder / "metrics.json"
    if mj.exists():
        try:
            o = json.loads(mj.read_text()).get("swarm", {}).get("header", {}).get("origin")
            if o:
                origin = GeodeticOrigin(o["lat0_deg"], o["lon0_deg"], o.get("alt0_m", 0.0))
        except (ValueError, KeyError, AttributeError):
            pass
    period = float(np.median(np.diff(t))) if K > 1 else scn.control.period_s
    return Frames(
        name=scn.name,
        source="simulation",
        t=t,
        ids=list(m.ids),
        roles=[_role(r) for r in m.roles],
        group_of=m.group_of.copy(),
        groups=_groups(m),
        target_ids=list(m.target_ids),
        pos=pos,
        vel=vel,
        slot=slot,
        err=err,
        nn=nn,
        tpos=tpos,
        Rs=scn.avoidance.Rs_m,
        Rc=scn.max_Rc_m,
        origin=origin,
        period_s=period,
    )


def load_frames(path: str | Path, agent_logs: str | Path | None = None) -> Frames:
    from encircle.sim.tables import table_path

    p = Path(path)
    if p.is_dir():
        if table_path(p, "timeseries") is None:
            raise ValueError(f"{p}: no timeseries.parquet or timeseries.csv (not a simulation output folder)")
        return frames_from_dir(p)
    return frames_from_record(p, agent_logs)


class _GroupsOnly:
    """What ``group_errors`` needs of a mission."""

    def __init__(self, groups):
        self.groups = [type("G", (), {"id": g["id"], "members": np.array(g["members"], int)})() for g in groups]


class ReplayPlayer:
    """Plays ``Frames`` on the wall clock; requests from the page: play, pause, speed, seek, geo."""

    def __init__(self, frames: Frames, server, path: str, rate_hz: float = 20.0):
        self.fr, self.server, self.path = frames, server, str(path)
        self.period = 1.0 / rate_hz
        self.t = float(frames.t[0]) if frames.K else 0.0
        self.playing = False
        self.speed = 1.0
        self.seq = 0
        self._gm = _GroupsOnly(frames.groups)
        self._meta = frames.meta(path)

    def k_at(self, t: float) -> int:
        return int(np.clip(np.searchsorted(self.fr.t, t + 1e-6, side="right") - 1, 0, max(0, self.fr.K - 1)))

    def _agents(self, k: int) -> list[dict]:
        fr = self.fr
        t = float(fr.t[k])
        out = []
        rej_counts: defaultdict[int, defaultdict[str, int]] = defaultdict(lambda: defaultdict(int))
        for tr, i, reason in fr.rejects:
            if tr > t:
                break
            rej_counts[i][reason] += 1
        for i in range(len(fr.ids)):
            p, v = fr.pos[k, i], fr.vel[k, i]
            mode = fr.modes[k, i] if fr.modes is not None else "TRACKING"
            lost = bool(fr.lost[k, i]) if fr.lost is not None else False
            la = None
            if fr.recv and len(fr.recv[i]):
                j = np.searchsorted(fr.recv[i], t + 1e-9, side="right") - 1
                la = f(t - fr.recv[i][j]) if j >= 0 else None
            sl = fr.slot[k, i]
            rej = dict(rej_counts.get(i, {}))
            out.append(
                {
                    "i": i,
                    "n": f(p[0]),
                    "e": f(p[1]),
                    "alt": f(-p[2]),
                    "vn": f(v[0]),
                    "ve": f(v[1]),
                    "speed": f(np.linalg.norm(v)),
                    "mode": mode,
                    "state": display_state(mode, lost),
                    "link_age": la,
                    "err": f(fr.err[k, i]),
                    "slot": None if not np.isfinite(sl[0]) else [f(sl[0]), f(sl[1])],
                    "close": bool(fr.nn[k, i] < fr.Rc),
                    "rej": rej,
                    "rej_total": int(sum(rej.values())),
                }
            )
        return out

    def snapshot(self) -> dict:
        fr = self.fr
        k = self.k_at(self.t)
        t = float(fr.t[k])
        targets = [
            None if not np.isfinite(fr.tpos[k, j, 0]) else {"id": tid, "n": f(fr.tpos[k, j, 0]), "e": f(fr.tpos[k, j, 1])}
            for j, tid in enumerate(fr.target_ids)
        ]
        estimates = []
        for (src, tgt), a in sorted(fr.estimates.items()):
            j = np.searchsorted(a[:, 0], t + 1e-9, side="right") - 1
            if j < 0 or t - a[j, 0] > 2.0:
                continue
            estimates.append(
                {
                    "source": fr.ids[src],
                    "target": fr.target_ids[tgt] if 0 <= tgt < len(fr.target_ids) else str(tgt),
                    "n": f(a[j, 1]),
                    "e": f(a[j, 2]),
                    "cov": [f(a[j, 3], 5), f(a[j, 4], 5), f(a[j, 5], 5)],
                    "age": f(t - a[j, 0]),
                }
            )
        live = np.isfinite(fr.nn[k])
        dmin = float(fr.nn[k][live].min()) if live.any() else math.nan
        err = fr.err[k]
        merged: dict = {}
        for c in fr.commands:
            if c.get("t") is None or float(c["t"]) > t + 1e-9:
                break
            merged.setdefault(c.get("command_id"), {}).update({k: v for k, v in c.items() if v is not None})
        cmds = list(merged.values())[-12:]
        self.seq += 1
        return {
            "type": "snap",
            "seq": self.seq,
            "t": f(t),
            "agents": self._agents(k),
            "targets": targets,
            "estimates": estimates,
            "dmin": f(dmin),
            "groups": group_errors(self._gm, err),
            "commands": [_replay_command(c, fr.ids) for c in cmds],
            "replay": {"t": f(t), "k": k, "t_end": f(fr.t[-1]), "playing": self.playing, "speed": self.speed},
            "clients": self.server.n_clients,
        }

    def history(self) -> dict:
        """Trails (the last ``TRAIL_S``) and series (from the start, at most ``SERIES_S``) up to the current t."""
        fr = self.fr
        k = self.k_at(self.t)
        step = max(1, int(round(HISTORY_DT / max(fr.period_s, 1e-6))))
        h = History(len(fr.ids), len(fr.groups))
        k_from = max(0, k - int(SERIES_S / max(fr.period_s, 1e-6)))
        for kk in range(k_from - k_from % step, k + 1, step):
            live = np.isfinite(fr.nn[kk])
            dmin = float(fr.nn[kk][live].min()) if live.any() else math.nan
            ok = np.isfinite(fr.pos[kk]).all(axis=1)
            if kk < k - int(TRAIL_S / max(fr.period_s, 1e-6)):
                ok = np.zeros_like(ok)
            h.last_t = -math.inf
            h.add(float(fr.t[kk]), fr.pos[kk], ok, dmin, group_errors(self._gm, fr.err[kk]))
        return h.message()

    def handle(self) -> bool:
        """Answer the page; True if the time jumped (history resent)."""
        jumped = False
        for conn, req in self.server.poll_requests():
            op = req.get("op")
            if op == "hello":
                self.server.send_to(conn, self._meta)
                self.server.send_to(conn, self.history())
            elif op == "play":
                if self.t >= float(self.fr.t[-1]) - 1e-9:
                    self.t = float(self.fr.t[0])
                    jumped = True
                self.playing = True
            elif op == "pause":
                self.playing = False
            elif op == "speed":
                try:
                    self.speed = float(np.clip(float(req.get("speed", 1.0)), 0.05, 64.0))
                except (TypeError, ValueError):
                    pass
            elif op == "seek":
                try:
                    self.t = float(np.clip(float(req.get("t", 0.0)), self.fr.t[0], self.fr.t[-1]))
                    jumped = True
                except (TypeError, ValueError):
                    pass
            elif op == "geo":
                from encircle.web.live import geo_reply

                try:
                    self.server.send_to(conn, geo_reply(req, self.fr.origin))
                except (TypeError, ValueError):
                    pass
            elif op == "command":
                self.server.send_to(
                    conn, {"type": "reply", "req": req.get("req"), "ok": False, "error": "a replay takes no commands"}
                )
        if jumped:
            self.server.broadcast(self.history())
        return jumped

    def run(self, stop=lambda: False, duration_s: float | None = None) -> None:
        end = None if duration_s is None else time.monotonic() + duration_s
        last = time.monotonic()
        while not stop() and (end is None or time.monotonic() < end):
            self.handle()
            now = time.monotonic()
            if self.playing:
                self.t += (now - last) * self.speed
                if self.t >= float(self.fr.t[-1]):
                    self.t = float(self.fr.t[-1])
                    self.playing = False
            last = now
            self.server.publish(self.snapshot())
            time.sleep(max(0.0, self.period - (time.monotonic() - now)))


def _replay_command(e: dict, ids: list[str]) -> dict:
    status = {"command_sent": "pending", "command_acked": "acked", "command_failed": "failed"}[e["event"]]
    if status == "acked" and any(s in ("REJECTED", "FAILED") for s in (e.get("acks") or {}).values()):
        status = "rejected"

    def name(k):
        try:
            return ids[int(k)]
        except (ValueError, IndexError):
            return str(k)

    return {
        "cid": e.get("command_id"),
        "kind": e.get("kind"),
        "address": e.get("address", ""),
        "status": status,
        "acks": {name(k): v for k, v in (e.get("acks") or {}).items()},
        "latency_s": e.get("latency_s"),
        "attempts": e.get("attempts"),
        "expect": [],
        "from": "record",
        "t": e.get("t"),
    }


def serve_replay(
    path: str | Path,
    host: str = "127.0.0.1",
    port: int = 8765,
    agent_logs=None,
    auth=None,
    stop=lambda: False,
    duration_s: float | None = None,
    on_ready=None,
) -> None:
    """``encircle replay PATH --web``: load, serve, play until ``stop()`` (Ctrl-C in the CLI)."""
    from encircle.web.server import WebServer

    fr = load_frames(path, agent_logs)
    server = WebServer(host, port, auth=auth).start()
    try:
        player = ReplayPlayer(fr, server, str(path))
        if on_ready is not None:
            on_ready(server)
        player.run(stop=stop, duration_s=duration_s)
    finally:
        server.close()
