"""The JSON the page draws, one schema for the live ground station and for replays.

``meta`` (sent once per connection, and again when it changes)::

    {"type": "meta", "source": "live" | "replay", "name", "title", "ids": [...], "roles": [...],
     "group_of": [g | -1], "groups": [{"id", "members": [i, ...]}], "targets": [id, ...],
     "Rs_m", "Rc_m", "origin": {lat0_deg, lon0_deg, alt0_m}, "period_s", "t_end" (replay), "formations"}

``snap`` (20 Hz, latest value only)::

    {"type": "snap", "seq", "t" (mission time, s; null before the start), "agents": [{"i", "n", "e", "alt",
     "vn", "ve", "speed", "mode" (wire mode name), "state" (flying | holding | landing | landed | returning |
     idle | lost), "link_age", "err" (tracking error, m), "slot": [n, e] | null, "close" (another agent
     within Rc), "rej": {reason: count}, "rej_total"}], "targets": [{"id", "n", "e"} | null],
     "estimates": [{"source", "target", "n", "e", "cov": [snn, sne, see], "age"}], "dmin" (m),
     "groups": [{"id", "err_mean", "err_max"}], "commands": [...], "replay": {...} (replay only)}

``history`` (on connect and after a seek): ``{"type": "history", "t": [...], "dmin": [...],
"group_err": [[...] per group], "trails": [[[n, e], ...] per agent]}``.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from scipy.spatial import cKDTree

TRAIL_S = 20.0  # trail length on the map
HISTORY_DT = 0.2  # sampling of trails and plot series
SERIES_S = 600.0  # the plots keep this much


def display_state(mode: str, lost: bool) -> str:
    if lost:
        return "lost"
    return {
        "LANDING": "landing",
        "LANDED": "landed",
        "HOVER": "holding",
        "RETURNING": "returning",
        "IDLE": "idle",
        "UNKNOWN": "idle",
        "EMERGENCY": "landing",
    }.get(mode, "flying")


def f(x, nd: int = 3):
    """A float for JSON (None for NaN/inf), rounded."""
    if x is None:
        return None
    x = float(x)
    return round(x, nd) if math.isfinite(x) else None


def mission_meta(m, source: str, origin, title: str = "", **more) -> dict:
    scn = m.scenario
    groups = [{"id": g.id, "members": [int(j) for j in g.members]} for g in m.groups]
    return {
        "type": "meta",
        "source": source,
        "name": scn.name,
        "title": title or scn.name,
        "ids": list(m.ids),
        "roles": [str(r) for r in m.roles],
        "group_of": [int(g) for g in m.group_of],
        "groups": groups,
        "targets": list(m.target_ids),
        "Rs_m": scn.avoidance.Rs_m,
        "Rc_m": scn.max_Rc_m,
        "origin": {"lat0_deg": origin.lat0_deg, "lon0_deg": origin.lon0_deg, "alt0_m": origin.alt0_m},
        "period_s": scn.control.period_s,
        "start": [[f(p[0]), f(p[1])] for p in m.start_pos],
        "formations": ["circle", "arc_behind", "line_behind"],
        **more,
    }


def geometry(pos: np.ndarray, usable: np.ndarray, Rc: float) -> tuple[np.ndarray, float]:
    """Nearest-neighbour distance per agent (3-D, among usable agents; inf otherwise) and the minimum."""
    nn = np.full(len(pos), np.inf)
    idx = np.nonzero(usable)[0]
    if len(idx) > 1:
        dd, _ = cKDTree(pos[idx]).query(pos[idx], k=2)
        nn[idx] = dd[:, 1]
    dmin = float(nn.min()) if len(idx) > 1 else math.nan
    return nn, dmin


def group_errors(m, err: np.ndarray) -> list[dict]:
    out = []
    for g in m.groups:
        e = err[g.members]
        e = e[np.isfinite(e)]
        out.append({"id": g.id, "err_mean": f(e.mean()) if len(e) else None, "err_max": f(e.max()) if len(e) else None})
    return out


class History:
    """Trails and plot series sampled every ``HISTORY_DT`` (live: as it comes; replay: rebuilt on seek)."""

    def __init__(self, n_agents: int, n_groups: int):
        self.n, self.g = n_agents, n_groups
        self.reset()

    def reset(self) -> None:
        nt = int(TRAIL_S / HISTORY_DT)
        ns = int(SERIES_S / HISTORY_DT)
        self.trails: list[deque[list[float | None]]] = [deque(maxlen=nt) for _ in range(self.n)]  # [n, e] per sample
        self.t: deque = deque(maxlen=ns)
        self.dmin: deque = deque(maxlen=ns)
        self.gerr: list[deque[float | None]] = [deque(maxlen=ns) for _ in range(self.g)]
        self.last_t = -math.inf

    def add(self, t: float | None, pos: np.ndarray, ok: np.ndarray, dmin: float, groups: list[dict]) -> None:
        if t is None or t < self.last_t + HISTORY_DT - 1e-9:
            return
        self.last_t = t
        for i in range(self.n):
            if ok[i]:
                self.trails[i].append([f(pos[i, 0], 2), f(pos[i, 1], 2)])
        self.t.append(f(t, 2))
        self.dmin.append(f(dmin))
        for gi, g in enumerate(groups):
            self.gerr[gi].append(g["err_mean"])

    def message(self) -> dict:
        return {
            "type": "history",
            "t": list(self.t),
            "dmin": list(self.dmin),
            "group_err": [list(x) for x in self.gerr],
            "trails": [list(x) for x in self.trails],
        }
