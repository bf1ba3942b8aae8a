"""The live page of a running ground station: snapshots of ``GroundStation``'s monitor at 20 Hz, commands
from the page through ``GroundStation.send`` (acks and retries as for any command).

``LiveWeb(gs, server).tick()`` runs in the ground station's thread (every loop iteration of
``GroundStation.run``, and while it waits for the start): it answers the page's requests and publishes a
snapshot every ``1 / rate_hz``. Slots and tracking errors are the ground station's own reckoning with the
simulator's definitions (``SlotBook`` on the scenario's target trajectories = the true target positions of
a simulated mission, and the received agent states); a FORMATION command acknowledged by a group replaces
that group's formation in this reckoning as it does on board. Every snapshot carries the ground station's
latest alarms (``GroundStation.alarm``: session takeover, reconnect storm, sequence jump), which the page
shows in a red banner.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Sequence

import numpy as np

from encircle.comms.messages import NO_TARGET, FormationSpec
from encircle.geodesy import ned_to_geodetic
from encircle.sim.slots import SlotBook
from encircle.web.snapshot import History, display_state, f, geometry, group_errors, mission_meta

_ADDRESS = re.compile(r"^(all|agent=\d+|group=\d+)$")
_KINDS = ("lock", "land", "return", "formation")


class CommandError(ValueError):
    pass


def check_command(req: dict, n_agents: int, n_groups: int, n_targets: int) -> dict:
    """A command request of the page -> arguments of ``GroundStation.send``; ``CommandError`` if invalid.
    Land and return for every agent need ``"confirm": true`` (the page asks first)."""
    kind = str(req.get("kind", "")).lower()
    if kind not in _KINDS:
        raise CommandError(f"unknown command {kind!r}")
    address = str(req.get("address", "all"))
    if not _ADDRESS.match(address):
        raise CommandError(f"bad address {address!r}")
    if address.startswith("agent=") and not 0 <= int(address[6:]) < n_agents:
        raise CommandError(f"no agent {address[6:]}")
    if address.startswith("group=") and not 0 <= int(address[6:]) < n_groups:
        raise CommandError(f"no group {address[6:]}")
    if address == "all" and kind in ("land", "return") and req.get("confirm") is not True:
        raise CommandError(f"{kind} of all agents needs a confirmation")
    target = NO_TARGET
    if kind == "lock":
        target = int(req.get("target", 0))
        if not 0 <= target < max(1, n_targets):
            raise CommandError(f"no target {target}")
    formation = None
    if kind == "formation":
        fo = req.get("formation") or {}
        name = str(fo.get("name", ""))
        if name not in ("circle", "arc_behind", "line_behind"):
            raise CommandError(f"unknown formation {name!r}")
        params: dict[str, float | tuple[float, ...]] = {}  # FormationSpec's type; floats here
        for k, v in (fo.get("params") or {}).items():
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise CommandError(f"formation parameter {k}: not a number") from None
            if not math.isfinite(v) or not re.match(r"^[a-z_]{1,32}$", str(k)):
                raise CommandError(f"formation parameter {k!r}")
            params[str(k)] = v
        formation = FormationSpec(name, params)
    return {"kind": kind, "address": address, "target_id": target, "formation": formation}


def geo_reply(req: dict, origin) -> dict:
    n, e = float(req.get("n", 0.0)), float(req.get("e", 0.0))
    lla = ned_to_geodetic(np.array([n, e, 0.0]), origin)
    return {"type": "geo", "req": req.get("req"), "n": n, "e": e, "lat": float(lla[0]), "lon": float(lla[1])}


class LiveWeb:
    def __init__(self, gs, server, rate_hz: float = 20.0, title: str = ""):
        self.gs, self.server = gs, server
        self.m = gs.m
        self.period = 1.0 / rate_hz
        self._last = -math.inf
        self._error_at = -math.inf
        self.seq = 0
        self.book = SlotBook(self.m)
        self.hist = History(self.m.n, len(self.m.groups))
        self.meta = mission_meta(self.m, "live", gs.origin, title=title or f"{self.m.scenario.name} (live)", swarm=gs.swarm)
        self.overrides: dict[int, object] = {}  # group -> formation (acknowledged FORMATION command)
        self._applied: set[int] = set()
        self.commands: dict[int, dict] = {}  # command id -> what the page asked

    # ------------------------------------------------------------------------------------------ requests

    def handle(self) -> None:
        for conn, req in self.server.poll_requests():
            op = req.get("op")
            if op == "hello":
                self.server.send_to(conn, self.meta)
                self.server.send_to(conn, self.hist.message())
            elif op == "command":
                try:
                    args = check_command(req, self.m.n, len(self.m.groups), len(self.m.targets))
                    cid = self.gs.send(args["kind"], args["address"], args["target_id"], args["formation"])
                    self.commands[cid] = {"address": args["address"], "from": "web"}
                    self.server.send_to(conn, {"type": "reply", "req": req.get("req"), "ok": True, "cid": cid})
                except (CommandError, ValueError, KeyError) as exc:
                    self.server.send_to(conn, {"type": "reply", "req": req.get("req"), "ok": False, "error": str(exc)})
            elif op == "geo":
                try:
                    self.server.send_to(conn, geo_reply(req, self.gs.origin))
                except (TypeError, ValueError):
                    pass

    # ------------------------------------------------------------------------------------------ snapshot

    def _formation_overrides(self) -> None:
        from encircle.comms.formations import formation_from_spec
        from encircle.comms.messages import AddressKind, CommandKind

        for cid, p in self.gs.pending.items():
            if cid in self._applied or p.msg.kind != CommandKind.FORMATION or not p.acks:
                continue
            if not any(s in ("ACCEPTED", "COMPLETED") for s in p.acks.values()):
                continue
            self._applied.add(cid)
            try:
                fo = formation_from_spec(p.msg.formation)
            except Exception:
                continue
            groups: Sequence[int]
            if p.msg.address_kind == AddressKind.ALL:
                groups = range(len(self.m.groups))
            elif p.msg.address_kind == AddressKind.GROUP:
                groups = [p.msg.address_id]
            else:
                groups = [int(self.m.group_of[p.msg.address_id])] if self.m.group_of[p.msg.address_id] >= 0 else []
            for g in groups:
                self.overrides[g] = fo

    def _slots(self, t: float, ts, pos: np.ndarray) -> np.ndarray:
        from encircle.sim.mission import formation_offsets

        m = self.m
        rp = self.book.offsets(t, ts, pos).p
        for gi, fo in self.overrides.items():
            g = m.groups[gi]
            psi = self.book.last_heading[g.target]
            _, psi_dot = m.targets[g.target].heading(t, psi)
            off = formation_offsets(fo, len(g.members), t, psi, psi_dot)
            rp[g.members] = off.p[self.book.perm[gi]]
        tgt = np.where(m.target_of >= 0, m.target_of, 0)
        tp = np.array([s[0] for s in ts]) if ts else np.zeros((1, 3))
        slot = tp[tgt] + rp
        slot[~m.hunter] = np.nan
        return slot

    def snapshot(self) -> dict:
        gs, m = self.gs, self.m
        now = gs.clock()
        t = gs.mission_time(now)
        N = m.n
        pos = np.array([a.pos for a in gs.agents.values()])
        vel = np.array([a.vel for a in gs.agents.values()])
        known = np.isfinite(pos).all(axis=1)
        lost = np.array([a.lost for a in gs.agents.values()])
        slot = np.full((N, 3), np.nan)
        targets: list = [None] * len(m.targets)
        if t is not None and t >= 0:
            ts = [tr.state(t) for tr in m.targets]
            targets = [{"id": m.target_ids[j], "n": f(s[0][0]), "e": f(s[0][1])} for j, s in enumerate(ts)]
            self._formation_overrides()
            slot = self._slots(t, ts, np.where(known[:, None], pos, m.start_pos))
        err = np.hypot(pos[:, 0] - slot[:, 0], pos[:, 1] - slot[:, 1])
        err[~known | lost] = np.nan
        nn, dmin = geometry(np.where(known[:, None], pos, 0.0), known & ~lost, m.scenario.max_Rc_m)
        Rc = m.scenario.max_Rc_m
        agents = []
        for i, a in enumerate(gs.agents.values()):
            agents.append(
                {
                    "i": i,
                    "n": f(pos[i, 0]),
                    "e": f(pos[i, 1]),
                    "alt": f(-pos[i, 2]),
                    "vn": f(vel[i, 0]),
                    "ve": f(vel[i, 1]),
                    "speed": f(np.linalg.norm(vel[i])),
                    "mode": a.mode,
                    "state": display_state(a.mode, a.lost),
                    "link_age": f(now - a.last_msg) if math.isfinite(a.last_msg) else None,
                    "err": f(err[i]),
                    "slot": None if not np.isfinite(slot[i, 0]) else [f(slot[i, 0]), f(slot[i, 1])],
                    "close": bool(nn[i] < Rc),
                    "rej": dict(a.rejected),
                    "rej_total": int(sum(a.rejected.values())),
                    "vehicle": getattr(a, "vehicle", None),
                }
            )
        estimates = []
        for (src, tgt), (_t_recv, msg) in sorted(getattr(gs, "estimates", {}).items()):
            age = now - msg.timestamp
            if age > 2.0:
                continue
            c = msg.cov_upper
            estimates.append(
                {
                    "source": m.ids[src] if 0 <= src < N else str(src),
                    "target": m.target_ids[tgt] if 0 <= tgt < len(m.target_ids) else str(tgt),
                    "n": f(msg.p_ned[0]),
                    "e": f(msg.p_ned[1]),
                    "cov": [f(c[0], 5), f(c[1], 5), f(c[4], 5)],
                    "age": f(age),
                }
            )
        groups = group_errors(m, err)
        self.hist.add(t, pos, known, dmin, groups)
        self.seq += 1
        return {
            "type": "snap",
            "seq": self.seq,
            "t": f(t),
            "wall": now,
            "agents": agents,
            "targets": targets,
            "estimates": estimates,
            "tracks": gs.tracks(now) if hasattr(gs, "tracks") else [],  # fused, no truth (swarm/ground.py)
            "recon": gs.recon_links(now) if hasattr(gs, "recon_links") else [],
            "dmin": f(dmin),
            "groups": groups,
            "commands": self._commands(now),
            "alarms": self._alarms(now),
            "clients": self.server.n_clients,
        }

    def _alarms(self, now: float) -> list[dict]:
        """The ground station's alarms (session takeover, reconnect storm, sequence jump ...), newest last."""
        out = []
        for a in list(getattr(self.gs, "alarms", []))[-8:]:
            out.append(
                {
                    "kind": a["kind"],
                    "agent": a.get("agent"),
                    "t": f(a["t"]) if a.get("t") is not None else None,
                    "age_s": f(now - a["wall"], 1),
                    "detail": str(a.get("detail", "")),
                }
            )
        return out

    def _commands(self, now: float) -> list[dict]:
        out = []
        for cid, p in list(self.gs.pending.items())[-12:]:
            ask = self.commands.get(cid, {})
            status = "acked" if p.done_at is not None else "failed" if p.gave_up else "pending"
            if p.done_at is not None and any(s in ("REJECTED", "FAILED") for s in p.acks.values()):
                status = "rejected"
            out.append(
                {
                    "cid": cid,
                    "kind": p.msg.kind.name,
                    "address": ask.get("address", _address(p.msg)),
                    "attempts": p.attempts,
                    "acks": {self.m.ids[i] if 0 <= i < self.m.n else str(i): s for i, s in p.acks.items()},
                    "expect": [self.m.ids[i] for i in sorted(p.expect) if 0 <= i < self.m.n],
                    "status": status,
                    "latency_s": None if p.done_at is None else f(p.done_at - p.sent_at, 4),
                    "age_s": f(now - p.sent_at, 1),
                    "from": ask.get("from", "schedule"),
                }
            )
        return out

    def tick(self, force: bool = False) -> None:
        """Never raises: the page must not take the ground station down (an error is printed, once a minute)."""
        try:
            self.handle()
            now = time.monotonic()
            if force or now - self._last >= self.period - 1e-3:
                self._last = now
                self.server.publish(self.snapshot())
        except Exception:  # pragma: no cover - reported, not fatal
            now = time.monotonic()
            self._last = now
            if now - self._error_at > 60.0:
                self._error_at = now
                import traceback

                traceback.print_exc()


def _address(c) -> str:
    from encircle.comms.messages import AddressKind

    return {AddressKind.ALL: "all", AddressKind.GROUP: f"group={c.address_id}"}.get(c.address_kind, f"agent={c.address_id}")
