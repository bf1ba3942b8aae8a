"""What a run's time series reduce to, computed piece by piece so that no ``records × agents`` table is
ever needed whole: the metrics of docs/design.md §5 (:class:`MetricsReducer`), the per-pair minima of
``pair_min_distance`` (:class:`PairMinima`) and what the figures draw (:class:`FigureReducer`).

Each reducer is fed consecutive pieces of the log (:class:`~encircle.sim.log.SimLog` objects of a few
records, ``update(r0, piece)``): a streamed run feeds them while it runs (the float64 rows, before they
are written), an in-memory log is fed in pieces after the run; both give the same numbers (up to the
order of floating-point sums).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from encircle.sim.distances import PairCandidates

if TYPE_CHECKING:
    from encircle.sim.log import SimLog
    from encircle.sim.mission import Mission


def _pair_minima_kernel():
    """:func:`encircle.kernels.outputs.pair_minima_update`, or None without numba (imported on first use)."""
    try:
        from encircle.kernels.outputs import pair_minima_update
    except ImportError:  # pragma: no cover - numba not installed
        return None
    return pair_minima_update


def _fin(x):
    return None if x is None or not np.isfinite(x) else float(x)


class _Settling:
    """Per column c of a ``(rows, C)`` error table over one phase: the first time after which every row
    stays good (``encirclement_time``) and the max / sum / count of the errors from then on."""

    def __init__(self, C: int):
        self.C = C
        self.reset()

    def reset(self) -> None:
        C = self.C
        self.pending = np.ones(C, bool)  # the next good row starts the settled stretch
        self.te = np.full(C, np.nan)
        self.mx = np.full(C, -np.inf)
        self.sm = np.zeros(C)
        self.n = np.zeros(C, np.int64)

    def update(self, t: np.ndarray, bad: np.ndarray, mx: np.ndarray, sm: np.ndarray, cnt: np.ndarray) -> None:
        """``bad, mx, sm (S, C)``: per row whether any member is bad, the row max and sum; ``cnt (C,)``."""
        S = len(t)
        if S == 0:
            return
        rows = np.arange(S)[:, None]
        last_bad = np.where(bad.any(axis=0), S - 1 - np.argmax(bad[::-1], axis=0), -1)  # (C,)
        after = rows > last_bad[None, :]
        reset = last_bad >= 0
        self.mx[reset], self.sm[reset], self.n[reset] = -np.inf, 0.0, 0
        self.pending[reset] = True
        first = np.minimum(last_bad + 1, S - 1)
        starts = self.pending & (last_bad < S - 1)
        self.te[starts] = t[first[starts]]
        self.pending[starts] = False
        self.pending[last_bad == S - 1] = True
        self.te[self.pending] = np.nan
        n_after = (S - 1 - last_bad).astype(np.int64)
        if after.any():
            self.mx = np.maximum(self.mx, np.where(after, mx, -np.inf).max(axis=0))
            self.sm = self.sm + np.where(after, sm, 0.0).sum(axis=0)
            self.n = self.n + n_after * cnt


class MetricsReducer:
    """The metrics of docs/design.md §5 that come from the log: per group and for all hunters, over the
    last phase, the encirclement time and the max / mean tracking error after it; the minimum logged
    distance per group; the final speeds and errors; the largest roll and pitch; the limited fraction.
    (The full-rate minimum distance and collision counts come from the simulator's own check.)"""

    def __init__(self, m: Mission):
        self.m = m
        self.thr = m.scenario.metrics.encirclement_threshold_m
        self.G = len(m.groups)
        self.order = np.concatenate([g.members for g in m.groups]) if self.G else np.zeros(0, np.intp)
        sizes = np.array([len(g.members) for g in m.groups], np.int64)
        self.starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.intp) if self.G else np.zeros(0, np.intp)
        self.hunters = np.nonzero(m.hunter)[0]
        self.cnt = np.concatenate([sizes, [len(self.hunters)]])
        self.settle = _Settling(self.G + 1)  # the groups, then all hunters
        self.phase: int | None = None
        self.group_nn = np.full(self.G, np.inf)
        self.max_roll = self.max_pitch = -np.inf
        self.limited = 0
        self.values = 0
        self.last_err: np.ndarray | None = None
        self.last_vel: np.ndarray | None = None
        self.records = 0

    def _by_group(self, x: np.ndarray, ufunc) -> np.ndarray:
        if not self.G:
            return np.zeros((len(x), 0), x.dtype)
        return ufunc.reduceat(x[:, self.order], self.starts, axis=1)

    def update(self, r0: int, L: SimLog) -> None:
        S = len(L.t)
        if S == 0:
            return
        self.records += S
        err = np.asarray(L.track_err, dtype=np.float64)
        ph = np.asarray(L.phase)
        cuts = [0, *(np.nonzero(np.diff(ph))[0] + 1).tolist(), S]
        for a, b in zip(cuts[:-1], cuts[1:]):
            p = int(ph[a])
            if p != self.phase:
                self.phase = p
                self.settle.reset()
            e = err[a:b]
            bad_h = ~(e < self.thr)
            bad = np.column_stack([self._by_group(bad_h, np.logical_or), bad_h[:, self.hunters].any(axis=1)])
            mx = np.column_stack([self._by_group(e, np.maximum), e[:, self.hunters].max(axis=1, initial=-np.inf)])
            sm = np.column_stack([self._by_group(e, np.add), e[:, self.hunters].sum(axis=1)])
            self.settle.update(np.asarray(L.t[a:b], dtype=np.float64), bad, mx, sm, self.cnt)
        if self.m.n > 1 and self.G:
            self.group_nn = np.minimum(self.group_nn, self._by_group(np.asarray(L.nn_dist), np.minimum).min(axis=0))
        eu = np.asarray(L.euler)
        self.max_roll = float(np.maximum(self.max_roll, np.abs(eu[:, :, 0]).max()))  # NaN stays NaN, as np.max
        self.max_pitch = float(np.maximum(self.max_pitch, np.abs(eu[:, :, 1]).max()))
        lim = np.asarray(L.limited)
        self.limited += int(np.count_nonzero(lim))
        self.values += lim.size
        self.last_err = np.array(err[-1])
        self.last_vel = np.array(L.vel[-1], dtype=np.float64)

    def run(self, log: SimLog) -> MetricsReducer:
        for r0, piece in log.pieces():
            self.update(r0, piece)
        return self

    def result(self) -> dict:
        """``{"groups": [...], "all": {...}}`` with the fields :func:`~encircle.experiments.metrics.compute_metrics` reports."""
        assert self.last_err is not None and self.last_vel is not None, "no records"
        m, s = self.m, self.settle
        te = [None if s.pending[c] else float(s.te[c]) for c in range(self.G + 1)]
        groups = []
        for gi, g in enumerate(m.groups):
            out: dict[str, Any] = {
                "group": g.id,
                "target": m.target_ids[g.target],
                "agents": [m.ids[i] for i in g.members],
                "gains": {"kp": g.kp, "kv": g.kv, **g.gain_info},
                "phase": self.phase,
                "encirclement_time_s": te[gi],
                "max_tracking_error_m": None,
                "mean_tracking_error_m": None,
            }
            if te[gi] is not None:
                out["max_tracking_error_m"] = float(s.mx[gi])
                out["mean_tracking_error_m"] = float(s.sm[gi] / s.n[gi])
            out["min_distance_m"] = _fin(float(self.group_nn[gi])) if m.n > 1 else None
            out["final_tracking_error_m"] = float(self.last_err[g.members].max())
            out["final_speed_mps"] = float(np.linalg.norm(self.last_vel[g.members], axis=1).max())
            groups.append(out)
        tes = [g["encirclement_time_s"] for g in groups]
        enc = None if any(x is None for x in tes) else max(tes)
        max_err = mean_err = None
        if enc is not None and len(self.hunters):
            max_err, mean_err = float(s.mx[self.G]), float(s.sm[self.G] / s.n[self.G])
        return {
            "groups": groups,
            "phase": self.phase,
            "encirclement_time_s": enc,
            "max_tracking_error_m": max_err,
            "mean_tracking_error_m": mean_err,
            "final_max_speed_mps": float(np.linalg.norm(self.last_vel, axis=1).max()),
            "final_max_tracking_error_m": float(np.nanmax(self.last_err)) if len(self.hunters) else None,
            "max_roll_deg": float(np.rad2deg(self.max_roll)),
            "max_pitch_deg": float(np.rad2deg(self.max_pitch)),
            "limited_fraction": float(self.limited / self.values) if self.values else 0.0,
        }


class PairMinima:
    """Per pair of quadrotors that ever came within ``radius`` (default 2 Rc) of each other: the minimum
    3-D distance and when it happened (pairs found with a k-d tree or the spatial hash per logged record,
    a Verlet list for large swarms, :class:`~encircle.sim.distances.PairCandidates`; not all N² pairs)."""

    def __init__(self, m: Mission, radius: float | None = None):
        self.m = m
        self.radius = radius or 2 * m.scenario.max_Rc_m
        self.N = m.n
        self.keys = np.zeros(0, np.int64)  # i * N + j, sorted
        self.d = np.zeros(0)
        self.t = np.zeros(0)
        self._candidates = PairCandidates(self.radius)
        self._version: int | None = None
        self._at = np.zeros(0, np.intp)

    def update(self, r0: int, L: SimLog) -> None:
        """Records ``r0 …`` of the piece ``L`` (in record order)."""
        for k in range(len(L.t)):
            P = np.asarray(L.pos[k], dtype=np.float64)
            pairs = self._candidates(P)
            version = self._candidates.version
            if version is None:
                self.add(float(L.t[k]), P, pairs)
                continue
            if version != self._version:  # a new Verlet list: its pairs get their rows once
                self._register(pairs)
                self._version = version
            self._update_listed(float(L.t[k]), P, pairs)

    def _register(self, pairs: np.ndarray) -> None:
        """Rows for every pair of a candidate list (new ones with d = inf: not yet within the radius;
        :meth:`table` leaves those out); ``_at``: each listed pair's row."""
        keys = pairs[:, 0].astype(np.int64) * self.N + pairs[:, 1]
        at = np.searchsorted(self.keys, keys)
        seen = at < len(self.keys)
        seen[seen] = self.keys[at[seen]] == keys[seen]
        if not seen.all():
            new = keys[~seen]
            allk = np.concatenate([self.keys, new])
            o = np.argsort(allk, kind="stable")
            self.keys = allk[o]
            self.d = np.concatenate([self.d, np.full(len(new), np.inf)])[o]
            self.t = np.concatenate([self.t, np.full(len(new), np.nan)])[o]
            at = np.searchsorted(self.keys, keys)
        self._at = at

    def _update_listed(self, t: float, P: np.ndarray, pairs: np.ndarray) -> None:
        """:meth:`add` for the pairs of the registered list: no search, no insertion."""
        kernel = _pair_minima_kernel()
        if kernel is not None:  # one pass (encircle.kernels.outputs), the same numbers
            kernel(np.ascontiguousarray(P), pairs, self._at, self.d, self.t, float(self.radius), t)
            return
        d = np.linalg.norm(P[pairs[:, 0]] - P[pairs[:, 1]], axis=1)
        closer = (d <= self.radius) & (d < self.d[self._at])  # strictly: the earliest time of the minimum stays
        at = self._at[closer]
        self.d[at], self.t[at] = d[closer], t

    def add(self, t: float, P: np.ndarray, pairs: np.ndarray) -> None:
        """One record at time t: positions ``P (N, 3)`` and candidate pairs ``(i, j)``, i < j (the pairs
        within ``radius`` among them are kept; their order does not matter)."""
        if len(pairs) == 0:
            return
        d = np.linalg.norm(P[pairs[:, 0]] - P[pairs[:, 1]], axis=1)
        ok = d <= self.radius
        keys, d = pairs[ok, 0].astype(np.int64) * self.N + pairs[ok, 1], d[ok]
        at = np.searchsorted(self.keys, keys)
        seen = at < len(self.keys)
        seen[seen] = self.keys[at[seen]] == keys[seen]
        closer = np.zeros(len(keys), bool)
        closer[seen] = d[seen] < self.d[at[seen]]  # strictly: the earliest time of the minimum stays
        self.d[at[closer]], self.t[at[closer]] = d[closer], t
        if not seen.all():
            new = ~seen
            allk = np.concatenate([self.keys, keys[new]])
            o = np.argsort(allk, kind="stable")
            self.keys = allk[o]
            self.d = np.concatenate([self.d, d[new]])[o]
            self.t = np.concatenate([self.t, np.full(int(new.sum()), t)])[o]

    def run(self, log: SimLog) -> PairMinima:
        for r0, piece in log.pieces():
            self.update(r0, piece)
        return self

    def table(self) -> dict:
        """The ``pair_min_distance`` table, closest pair first."""
        came = np.flatnonzero(self.d < np.inf)  # rows of a candidate list whose pair never came within the radius: out
        o = came[np.argsort(self.d[came], kind="stable")]
        i, j = self.keys[o] // self.N, self.keys[o] % self.N
        return {"agent_a": (i, self.m.ids), "agent_b": (j, self.m.ids), "min_distance_m": self.d[o], "t_s": self.t[o]}


# ------------------------------------------------------------------------------------------- figures
PER_AGENT_MAX = 64  # up to this many agents the figures draw every agent (the paper's figures)
SAMPLE_AGENTS = 12  # above it: this many agents drawn individually, the rest as percentiles and density
MAX_POINTS = 4000  # records drawn per curve at most (longer runs: every s-th record; minima over each stretch)
MAX_FRAMES = 160  # animation frames


@dataclass
class FigureData:
    """What the figures of a run draw, in memory whatever the run's size: a few agents' series, per-record
    percentiles over all agents, the closest distance per record, and all agents' positions at the
    animation's frames."""

    n: int
    t: np.ndarray  # (P,) drawn records
    sample: np.ndarray  # (S,) agent indices drawn individually
    pos: np.ndarray  # (P, S, 3)
    speed: np.ndarray  # (P, S)
    track_err: np.ndarray  # (P, S)
    roll: np.ndarray  # (P, S)
    pitch: np.ndarray  # (P, S)
    slot_end: np.ndarray  # (S, 2) last slot
    target_pos: np.ndarray  # (P, M, 2)
    speed_pct: np.ndarray  # (P, 3): p50, p95, max over all agents
    err_pct: np.ndarray  # (P, 3): p50, p95, max over hunters
    tilt_pct: np.ndarray  # (P, 2): p95, max of max(|roll|, |pitch|) over all agents
    nn_min: np.ndarray  # (P,) min over all agents and the stretch of records
    nn_p5: np.ndarray  # (P,) 5th percentile of the nearest-neighbour distance
    frame_t: np.ndarray  # (F,)
    frame_pos: np.ndarray  # (F, N, 2) float32 north, east
    frame_nn: np.ndarray  # (F, N) float32
    frame_targets: np.ndarray  # (F, M, 2)
    start_pos: np.ndarray  # (N, 2)
    end_pos: np.ndarray  # (N, 2)
    extra: dict = field(default_factory=dict)


def sample_agents(m: Mission, k: int = SAMPLE_AGENTS) -> np.ndarray:
    """``k`` agents spread over the groups (one per group, groups evenly spaced) and the reconnaissance
    agents first; deterministic."""
    recon = np.nonzero(~m.hunter)[0][: max(1, k // 4)]
    left = k - len(recon)
    G = len(m.groups)
    picks = (
        [int(m.groups[gi].members[0]) for gi in np.unique(np.linspace(0, G - 1, min(G, left)).round().astype(int))] if G else []
    )
    out = list(recon) + picks
    if len(out) < k:
        rest = np.setdiff1d(np.arange(m.n), out)
        out += list(rest[np.linspace(0, len(rest) - 1, min(len(rest), k - len(out))).round().astype(int)]) if len(rest) else []
    return np.array(sorted(set(int(i) for i in out)), np.intp)


class FigureReducer:
    """Builds :class:`FigureData` from the log's pieces (K records known in advance)."""

    def __init__(self, m: Mission, K: int, max_points: int = MAX_POINTS, max_frames: int = MAX_FRAMES):
        self.m, self.K = m, K
        self.stride = max(1, int(np.ceil(K / max_points)))
        self.fstep = max(1, int(np.ceil(K / max_frames)))
        self.sample = sample_agents(m)
        self.hunters = np.nonzero(m.hunter)[0]
        P = (K + self.stride - 1) // self.stride
        S, M, N = len(self.sample), len(m.targets), m.n
        F = (K + self.fstep - 1) // self.fstep
        self.d = FigureData(
            n=N,
            t=np.zeros(P),
            sample=self.sample,
            pos=np.zeros((P, S, 3)),
            speed=np.zeros((P, S)),
            track_err=np.zeros((P, S)),
            roll=np.zeros((P, S)),
            pitch=np.zeros((P, S)),
            slot_end=np.full((S, 2), np.nan),
            target_pos=np.zeros((P, M, 2)),
            speed_pct=np.zeros((P, 3)),
            err_pct=np.full((P, 3), np.nan),
            tilt_pct=np.zeros((P, 2)),
            nn_min=np.full(P, np.inf),
            nn_p5=np.full(P, np.nan),
            frame_t=np.zeros(F),
            frame_pos=np.zeros((F, N, 2), np.float32),
            frame_nn=np.zeros((F, N), np.float32),
            frame_targets=np.zeros((F, M, 2)),
            start_pos=np.zeros((N, 2)),
            end_pos=np.zeros((N, 2)),
        )

    def update(self, r0: int, L: SimLog) -> None:
        d, s = self.d, self.sample
        S = len(L.t)
        rs = np.arange(r0, r0 + S)
        if r0 == 0:
            d.start_pos[:] = L.pos[0][:, :2]
        d.end_pos[:] = L.pos[-1][:, :2]
        d.slot_end[:] = L.slot[-1][s][:, :2]
        nnmin = np.asarray(L.nn_dist).min(axis=1) if self.m.n > 1 else np.full(S, np.inf)
        np.minimum.at(d.nn_min, rs // self.stride, nnmin)
        on = np.nonzero(rs % self.stride == 0)[0]
        for k in on:
            p = (r0 + k) // self.stride
            d.t[p] = L.t[k]
            d.pos[p] = L.pos[k][s]
            sp = np.linalg.norm(L.vel[k], axis=1)
            d.speed[p] = sp[s]
            d.track_err[p] = L.track_err[k][s]
            d.roll[p], d.pitch[p] = L.euler[k][s, 0], L.euler[k][s, 1]
            d.target_pos[p] = L.target_pos[k][:, :2]
            d.speed_pct[p] = np.percentile(sp, [50, 95, 100])
            if len(self.hunters):
                e = L.track_err[k][self.hunters]
                if np.isfinite(e).any():
                    d.err_pct[p] = np.nanpercentile(e, [50, 95, 100])
            tilt = np.maximum(np.abs(L.euler[k][:, 0]), np.abs(L.euler[k][:, 1]))
            d.tilt_pct[p] = np.percentile(tilt, [95, 100])
            if self.m.n > 1:
                d.nn_p5[p] = np.percentile(L.nn_dist[k], 5)
        for k in np.nonzero(rs % self.fstep == 0)[0]:
            f = (r0 + k) // self.fstep
            d.frame_t[f] = L.t[k]
            d.frame_pos[f] = L.pos[k][:, :2]
            d.frame_nn[f] = L.nn_dist[k]
            d.frame_targets[f] = L.target_pos[k][:, :2]

    def run(self, log: SimLog) -> FigureData:
        for r0, piece in log.pieces():
            self.update(r0, piece)
        return self.d

    def result(self) -> FigureData:
        return self.d
