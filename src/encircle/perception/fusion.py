"""Fusion of target estimates from several reconnaissance agents, without the truth (docs/design.md §7).

Input: estimates ``x = [p_n, p_e, v_n, v_e]`` with their full 4×4 covariance ``P`` and time of validity
(the capture time of the frame), each from one reconnaissance agent (``source``) labelled with that
agent's *own* track id (``source_track``) — an id with no meaning elsewhere. Output: one fused estimate
per track, predicted to the time the control law asks for, with its covariance, age and status.

Choices (the paper is silent; each is documented in docs/design.md §7):

* **Per source, the newest estimate only.** A reconnaissance agent's estimate is already the output of
  its own Kalman filter, so re-filtering the sequence of one source's estimates would count the same
  measurements many times over (overconfident). A track keeps each source's newest estimate.
* **Across sources: covariance intersection** (Julier & Uhlmann), because the estimates of two sources
  are correlated by an unknown amount (the same target manoeuvre enters both filters' process noise):
  ``P⁻¹ = Σ wᵢ Pᵢ⁻¹``, ``P⁻¹x = Σ wᵢ Pᵢ⁻¹ xᵢ``, Σ wᵢ = 1, with the weight that **minimizes det P**
  (Julier & Uhlmann's criterion; for two estimates a convex 1-D problem solved on the generalized
  eigenvalues, more estimates fused pairwise from the most certain). Since ω ∈ {0, 1} is allowed, the
  fused covariance is never larger than the best source's, and a source much less certain than another
  gets ≈ no weight (the fast weights ∝ 1/tr Pᵢ of Niehsen 2002, used until 2026-12-15, gave it
  tr P_best / Σ tr and made the fused covariance *larger* than the best source's). With one source the
  fused estimate *is* that source's estimate.
* **Consistency test before fusing**: with two or more sources, each source's position (predicted to
  the asked time) is tested against the fusion of the *others* with the χ² test (2 dof,
  ``consistency_probability``) on the sum of both position covariances; the worst failing source is
  left out and the test repeated. Two sources that contradict each other: the one in the track longest
  without a break (the incumbent) is kept. So an estimate inconsistent with the rest — or whose
  covariance under-states its error, e.g. a car at the image edge of another reconnaissance agent —
  does not pull the fused track (counted per source: :attr:`TrackFuser.rejected`).
* **Prediction (latency compensation) and covariance growth**: every source estimate is predicted from
  its time of validity to the asked time with the constant-velocity model and its white-acceleration
  process noise (``accel_psd``, m²/s³, :func:`encircle.perception.target_filter.process_noise`) — so
  the covariance grows while no estimate arrives. A source estimate older than ``source_timeout_s``
  leaves the fusion.
* **Association by gating, no ids from the truth**: a ``(source, source_track)`` pair that belongs to a
  live track stays with it; a new pair joins the live track whose fused position (predicted to the
  estimate's time) is within the chi-square gate (2 dof, ``gate_probability``) of the estimate's
  position under the sum of both position covariances (nearest first), else it starts a new track.
* **Labels (which scenario target a track is)**: the operator's designation — the scenario's target
  start positions (``cues``, from the scenario file, not the simulation) — labels a new track that
  starts within ``cue_gate_m`` of an unclaimed cue; a new track near a *lost* labelled track
  (``reacquire_m``) takes over its label. Labels never come from the detector.
* **Lost**: a track with no estimate for more than ``lost_after_s`` is *lost* (status ``lost``); its
  group holds at the last estimate (:meth:`TrackFuser.target_state`) and the ground station flags it.
  A track silent for ``drop_after_s`` is removed.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from encircle.perception.settings import HeadingConfig
from encircle.perception.target_filter import process_noise, transition_matrix

__all__ = [
    "FusedEstimate",
    "FusionConfig",
    "HeadingEstimator",
    "SourceEstimate",
    "TrackFuser",
    "covariance_intersection",
    "consistent_sources",
    "confident_acceleration",
    "heading_kf_step",
    "predict_cv",
]


@dataclass(frozen=True)
class FusionConfig:
    accel_psd: float = 0.05  # m²/s³, the prediction's process noise
    gate_probability: float = 0.9973
    consistency_probability: float | None = 0.99  # χ² test of each source against the others (None: off)
    min_gate_m: float = 1.0  # a gate never narrower than this (m), whatever the covariances say
    lost_after_s: float = 1.0
    source_timeout_s: float = 2.0
    drop_after_s: float = 60.0
    cue_gate_m: float = 8.0
    reacquire_m: float = 10.0

    @property
    def gate_d2(self) -> float:
        return float(-2.0 * math.log(1.0 - self.gate_probability))  # chi-square, 2 dof, closed form

    @property
    def consistency_d2(self) -> float:
        if self.consistency_probability is None:
            return math.inf
        return float(-2.0 * math.log(1.0 - self.consistency_probability))


@dataclass(frozen=True)
class SourceEstimate:
    """One reconnaissance agent's estimate: ``x (4,)`` [n, e, v_n, v_e], ``P (4, 4)``, valid at ``t``."""

    source: int
    source_track: int
    t: float
    x: np.ndarray
    P: np.ndarray
    t_received: float = math.nan
    #: the source's own heading estimate ``[ψ, ψ̇]`` and its 2×2 covariance, valid at ``t`` (or None)
    h: np.ndarray | None = None
    Ph: np.ndarray | None = None


@dataclass(frozen=True)
class FusedEstimate:
    track: int
    label: int | None  # scenario target index, or None (not designated)
    t: float  # the time it is predicted to
    x: np.ndarray
    P: np.ndarray
    age_s: float  # time since the newest estimate's time of validity
    sources: tuple[int, ...]
    lost: bool

    @property
    def position(self) -> np.ndarray:
        return self.x[:2]

    @property
    def velocity(self) -> np.ndarray:
        return self.x[2:4]


@dataclass
class _Track:
    id: int
    label: int | None
    born: float
    per_source: dict[int, SourceEstimate] = field(default_factory=dict)
    last_t: float = -math.inf  # newest time of validity
    last_x: np.ndarray = field(default_factory=lambda: np.zeros(4))
    lost_flagged: bool = False
    since: dict[int, float] = field(default_factory=dict)  # per source: since when its current pair feeds the track
    kept: tuple[int, ...] = ()  # the sources the newest fusion kept (after the consistency test)


def predict_cv(x: np.ndarray, P: np.ndarray, dt: float, accel_psd: float) -> tuple[np.ndarray, np.ndarray]:
    """Constant-velocity prediction of ``(x, P)`` by ``dt ≥ 0`` seconds (covariance grows by ``Q(dt)``)."""
    if dt <= 0:
        return x.copy(), P.copy()
    F = transition_matrix("cv", dt)
    return F @ x, F @ P @ F.T + process_noise("cv", dt, accel_psd)


def _ci_pair_weight(I1: np.ndarray, I2: np.ndarray) -> float:
    """The ω ∈ [0, 1] minimizing det of ``(ω I1 + (1 − ω) I2)⁻¹`` (I = information matrices): with λₖ the
    eigenvalues of ``I2⁻¹ (I1 − I2)``, ``f(ω) = −Σ log(1 + ω λₖ)`` is convex; its root of ``f′`` by bisection."""
    lam = np.linalg.eigvals(np.linalg.solve(I2, I1 - I2)).real
    if float(np.max(np.abs(lam))) < 1e-9:
        return 0.5  # the same covariance: every ω gives the same det; the mean of the two

    def df(w: float) -> float:
        return float(-np.sum(lam / (1.0 + w * lam)))

    if df(0.0) >= 0.0:
        return 0.0
    if df(1.0) <= 0.0:
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if df(mid) < 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _ci_pair(x1: np.ndarray, P1: np.ndarray, x2: np.ndarray, P2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = x1.size
    I1 = np.linalg.inv(P1 + np.eye(n) * 1e-12)
    I2 = np.linalg.inv(P2 + np.eye(n) * 1e-12)
    w = _ci_pair_weight(I1, I2)
    info = w * I1 + (1.0 - w) * I2
    Pf = np.linalg.inv(info)
    return Pf @ (w * I1 @ x1 + (1.0 - w) * I2 @ x2), 0.5 * (Pf + Pf.T)


def covariance_intersection(xs: list[np.ndarray], Ps: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Covariance intersection of estimates with unknown correlation, the weight minimizing det P (two
    estimates: exactly; more: pairwise, from the most certain, det P smallest, on)."""
    if len(xs) == 1:
        return xs[0].copy(), Ps[0].copy()
    order = sorted(range(len(xs)), key=lambda i: float(np.linalg.slogdet(Ps[i])[1]))
    x, P = xs[order[0]].copy(), Ps[order[0]].copy()
    for i in order[1:]:
        x, P = _ci_pair(x, P, xs[i], Ps[i])
    return x, P


def consistent_sources(xs: list[np.ndarray], Ps: list[np.ndarray], d2_max: float, since: list[float] | None = None) -> list[int]:
    """Indices of the estimates kept after the consistency test (module docstring): each position
    against the covariance intersection of the others, χ² on the sum of the two position covariances;
    the worst over ``d2_max`` leaves, then the test is repeated. Two that contradict each other: the one
    with the smallest ``since`` (the incumbent; without ``since``, the smaller det P) stays."""
    keep = list(range(len(xs)))
    while len(keep) >= 2:
        worst, worst_d2 = None, d2_max
        if len(keep) == 2:
            a, b = keep
            d = xs[a][:2] - xs[b][:2]
            d2 = float(d @ np.linalg.solve(Ps[a][:2, :2] + Ps[b][:2, :2], d))
            if d2 > d2_max:
                if since is not None and since[a] != since[b]:
                    worst = b if since[a] < since[b] else a
                else:
                    worst = b if np.linalg.slogdet(Ps[a])[1] <= np.linalg.slogdet(Ps[b])[1] else a
        else:
            for i in keep:
                others = [j for j in keep if j != i]
                xo, Po = covariance_intersection([xs[j] for j in others], [Ps[j] for j in others])
                d = xs[i][:2] - xo[:2]
                d2 = float(d @ np.linalg.solve(Ps[i][:2, :2] + Po[:2, :2], d))
                if d2 > worst_d2:
                    worst, worst_d2 = i, d2
        if worst is None:
            break
        keep.remove(worst)
    return keep


class TrackFuser:
    """Tracks of the targets from every reconnaissance agent's estimates (module docstring).

    ``cues``: ``(M, 2)`` designated start positions of the scenario's targets (labels), or ``None``."""

    def __init__(self, config: FusionConfig | None = None, cues: np.ndarray | None = None):
        self.cfg = config or FusionConfig()
        self.cues = None if cues is None else np.asarray(cues, float).reshape(-1, 2)
        self.tracks: dict[int, _Track] = {}
        self.pairs: dict[tuple[int, int], int] = {}
        self._ids = itertools.count()
        self.events: list[dict] = []
        self.received = 0
        self.rejected: dict[int, int] = {}  # per source: fusions that left its estimate out (consistency test)
        self.t_start: float | None = None
        self._cache: dict[tuple[int, float], tuple] = {}  # target_state per (label, t), cleared by add()

    # -------------------------------------------------------------------------------------- input

    def add(self, e: SourceEstimate) -> int:
        """Take in one estimate; returns the track it went to."""
        if self.t_start is None:
            self.t_start = e.t
        self.received += 1
        self._cache.clear()
        tid = self.pairs.get((e.source, e.source_track))
        if tid is not None and tid not in self.tracks:
            tid = None
        if tid is None:
            tid = self._gate(e)
        if tid is None:
            tid = self._new_track(e)
        tr = self.tracks[tid]
        self.pairs[(e.source, e.source_track)] = tid
        old = tr.per_source.get(e.source)
        if old is None or e.t >= old.t:
            if old is None or old.source_track != e.source_track or e.t - old.t > self.cfg.lost_after_s:
                tr.since[e.source] = e.t  # a new pair, or back after a break: not the incumbent any more
            tr.per_source[e.source] = e
        if e.t >= tr.last_t:
            tr.last_t, tr.last_x = e.t, e.x.copy()
        if tr.lost_flagged:
            tr.lost_flagged = False
            self.events.append({"event": "track_back", "track": tid, "label": tr.label, "t": e.t})
        return tid

    def _gate(self, e: SourceEstimate) -> int | None:
        best, best_d2 = None, self.cfg.gate_d2
        for tid, tr in self.tracks.items():
            if e.source in tr.per_source and (e.source, tr.per_source[e.source].source_track) in self.pairs:
                other = tr.per_source[e.source]
                if other.source_track != e.source_track and e.t - other.t < self.cfg.lost_after_s:
                    continue  # this source sees that target as another of its tracks right now
            f = self._fuse(tr, e.t, drop_old=True)
            if f is None:
                continue
            d = e.x[:2] - f[0][:2]
            S = e.P[:2, :2] + f[1][:2, :2] + np.eye(2) * (self.cfg.min_gate_m**2 / self.cfg.gate_d2)
            d2 = float(d @ np.linalg.solve(S, d))
            if d2 <= best_d2:
                best, best_d2 = tid, d2
        return best

    def _new_track(self, e: SourceEstimate) -> int:
        tid = next(self._ids)
        label = self._label_for(e)
        self.tracks[tid] = _Track(tid, label, e.t)
        self.events.append({"event": "track_new", "track": tid, "label": label, "t": e.t, "source": e.source})
        return tid

    def _label_for(self, e: SourceEstimate) -> int | None:
        p = e.x[:2]
        lost = [
            (float(np.linalg.norm(tr.last_x[:2] - p)), tid)
            for tid, tr in self.tracks.items()
            if tr.label is not None and e.t - tr.last_t > self.cfg.lost_after_s
        ]
        lost = [c for c in lost if c[0] <= self.cfg.reacquire_m]
        if lost:
            _, old = min(lost)
            label = self.tracks[old].label
            del self.tracks[old]  # the new track takes over
            return label
        if self.cues is None:
            return None
        claimed = {tr.label for tr in self.tracks.values() if tr.label is not None}
        d = np.linalg.norm(self.cues - p, axis=1)
        for j in np.argsort(d):
            if d[j] > self.cfg.cue_gate_m:
                break
            if int(j) not in claimed:
                return int(j)
        return None

    # -------------------------------------------------------------------------------------- output

    def _fuse(self, tr: _Track, t: float, drop_old: bool = True) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]] | None:
        xs, Ps, srcs = [], [], []
        for s, e in tr.per_source.items():
            if drop_old and t - e.t > self.cfg.source_timeout_s and len(tr.per_source) > 1:
                newest = max(o.t for o in tr.per_source.values())
                if newest - e.t > self.cfg.source_timeout_s:
                    continue
            x, P = predict_cv(e.x, e.P, t - e.t, self.cfg.accel_psd)
            xs.append(x)
            Ps.append(P)
            srcs.append(s)
        if not xs:
            return None
        if len(xs) >= 2 and self.cfg.consistency_probability is not None:
            keep = consistent_sources(xs, Ps, self.cfg.consistency_d2, [tr.since.get(s, tr.born) for s in srcs])
            if len(keep) < len(xs):
                for i in set(range(len(xs))) - set(keep):
                    self.rejected[srcs[i]] = self.rejected.get(srcs[i], 0) + 1
                xs, Ps, srcs = [xs[i] for i in keep], [Ps[i] for i in keep], [srcs[i] for i in keep]
        x, P = covariance_intersection(xs, Ps)
        tr.kept = tuple(sorted(srcs))
        return x, P, tr.kept

    def estimates(self, t: float) -> list[FusedEstimate]:
        """Every track predicted to ``t`` (lost ones too, flagged); drops tracks silent for ``drop_after_s``."""
        out = []
        for tid in list(self.tracks):
            tr = self.tracks[tid]
            age = t - tr.last_t
            if age > self.cfg.drop_after_s:
                del self.tracks[tid]
                self.events.append({"event": "track_dropped", "track": tid, "label": tr.label, "t": t})
                continue
            f = self._fuse(tr, t)
            if f is None:
                continue
            lost = age > self.cfg.lost_after_s
            if lost and not tr.lost_flagged:
                tr.lost_flagged = True
                self.events.append({"event": "track_lost", "track": tid, "label": tr.label, "t": t, "age_s": round(age, 3)})
            out.append(FusedEstimate(tid, tr.label, t, f[0], f[1], age, f[2], lost))
        return out

    def for_label(self, label: int, t: float) -> FusedEstimate | None:
        """The track designated as scenario target ``label`` (predicted to t), or None."""
        tr = self._labelled(label)
        if tr is None:
            return None
        f = self._fuse(tr, t)
        if f is None:  # pragma: no cover - a track always has a source
            return None
        age = t - tr.last_t
        return FusedEstimate(tr.id, tr.label, t, f[0], f[1], age, f[2], age > self.cfg.lost_after_s)

    def heading_for_label(self, label: int, t: float, turn_accel_psd: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The fused heading ``([ψ, ψ̇], P (2, 2))`` of the track designated ``label`` at ``t``, from the
        headings its sources sent (``SourceEstimate.h``): each predicted from its time of validity to ``t``
        at its own rate (white ψ̈ of density ``turn_accel_psd``, :func:`heading_kf_step`), the sources the
        position fusion keeps (consistency test) fused by covariance intersection (angles unwrapped about
        the most certain one). None: no track, lost, or no kept source sent a heading."""
        tr = self._labelled(label)
        if tr is None or t - tr.last_t > self.cfg.lost_after_s:
            return None
        if self._fuse(tr, t) is None:  # pragma: no cover - a track always has a source
            return None
        hs, Ps = [], []
        for s in tr.kept:
            e = tr.per_source.get(s)
            if e is None or e.h is None or e.Ph is None:
                continue
            h, P = heading_kf_step(
                np.asarray(e.h, float), np.asarray(e.Ph, float), max(t - e.t, 0.0), None, math.inf, turn_accel_psd
            )
            hs.append(h)
            Ps.append(P)
        if not hs:
            return None
        ref = hs[int(np.argmin([P[0, 0] for P in Ps]))][0]
        for h in hs:
            h[0] = ref + _wrap(float(h[0]) - float(ref))
        h, P = covariance_intersection(hs, Ps)
        h[0] = _wrap(float(h[0]))
        return h, P

    def _labelled(self, label: int) -> _Track | None:
        return next((tr for tr in self.tracks.values() if tr.label == label), None)

    def target_state(self, label: int, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
        """``(p (3,), v (3,), a (3,), status)`` of target ``label`` for the control law at t.

        ``status``: ``tracking`` (the fused estimate predicted to t), ``lost`` (no estimate for
        ``lost_after_s``: the last estimate, at rest — the group holds there) or ``none`` (never seen)."""
        key = (int(label), float(t))
        hit = self._cache.get(key)
        if hit is None:
            hit = self._cache[key] = self._target_state(label, t)
            if len(self._cache) > 64:
                self._cache.pop(next(iter(self._cache)))
        p, v, a, status = hit
        return p.copy(), v.copy(), a.copy(), status

    def _target_state(self, label: int, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
        z3 = np.zeros(3)
        tr = self._labelled(label)
        if tr is None:
            return z3, z3, z3, "none"
        if t - tr.last_t > self.cfg.lost_after_s:
            return np.array([tr.last_x[0], tr.last_x[1], 0.0]), z3, z3, "lost"
        f = self._fuse(tr, t)
        if f is None:  # pragma: no cover - a track always has a source
            return z3, z3, z3, "none"
        x = f[0]
        return np.array([x[0], x[1], 0.0]), np.array([x[2], x[3], 0.0]), z3, "tracking"


# ------------------------------------------------------------------------------------------ heading


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def heading_kf_step(
    h: np.ndarray, Ph: np.ndarray, dt: float, z: float | None, r: float, q: float
) -> tuple[np.ndarray, np.ndarray]:
    """One step of the heading filter: state ``h = [ψ, ψ̇]`` with covariance ``Ph (2, 2)`` predicted by
    ``dt`` with white heading acceleration of spectral density ``q`` (rad²/s³; the per-axis CV model of
    :func:`~encircle.perception.target_filter.process_noise`), then updated with the measured direction
    ``z`` (rad, innovation wrapped to (−π, π]) of variance ``r`` (rad²); ``z = None``: predict only."""
    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = q * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
    h, Ph = F @ h, F @ Ph @ F.T + Q
    h[0] = _wrap(float(h[0]))
    if z is None:
        return h, Ph
    S = Ph[0, 0] + r
    K = Ph[:, 0] / S
    h = h + K * _wrap(z - float(h[0]))
    h[0] = _wrap(float(h[0]))
    IKH = np.eye(2) - np.outer(K, [1.0, 0.0])
    Ph = IKH @ Ph @ IKH.T + r * np.outer(K, K)
    return h, 0.5 * (Ph + Ph.T)


class HeadingEstimator:
    """The heading ``(ψ_T, ψ̇_T)`` of a target known only by estimates (position, velocity, covariance),
    for the formations behind it (arc / line / target-frame offsets, docs/design.md §3.4). The paper
    takes ψ_T from the target's state without saying how; here it comes from the direction of the
    estimated velocity ``v`` (docs/design.md "Deviations from the paper"):

    * ``kalman`` (default): :func:`heading_kf_step` on ``z = atan2(v_e, v_n)`` with the variance of that
      direction from the velocity covariance, ``r = u⊥ᵀ P_v u⊥ / |v|²`` (u⊥ the unit vector across the
      velocity), inflated by ``correlation_s / dt`` because consecutive estimates of one filter share
      their errors. The ψ̇ state removes the steady lag of a low-pass while the target turns at a
      constant rate; a slow or uncertain velocity weighs little by itself.
    * ``lowpass``: the velocity low-passed as a vector with time constant ``tau_s`` (no angle wrap, a
      slow velocity weighs little); ψ̇ the rate of its direction. It lags the heading by ≈ ``tau_s·ψ̇``.

    Below ``min_speed_mps``, or while the velocity is not known to better than its own size
    (σ_v ≥ |v|), or without an estimate, the heading coasts (kalman: at its rate, growing uncertain)."""

    def __init__(self, cfg: HeadingConfig | None = None, initial: float = 0.0):
        self.cfg = cfg or HeadingConfig()
        self.t: float | None = None
        self.psi, self.psi_dot = float(initial), 0.0
        self._h: np.ndarray | None = None  # kalman state [ψ, ψ̇], None until the first usable velocity
        self._Ph = np.zeros((2, 2))
        self._vs = np.full(2, np.nan)  # lowpass: the low-passed velocity

    @property
    def known(self) -> bool:
        """Whether a usable velocity has been seen."""
        return self._h is not None or bool(np.isfinite(self._vs).all())

    def sigma(self) -> float:
        """Standard deviation of ψ (rad; kalman only, ``nan`` otherwise or before the first velocity)."""
        return math.sqrt(max(float(self._Ph[0, 0]), 0.0)) if self._h is not None else math.nan

    def state(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``([ψ, ψ̇], P (2, 2))`` of the kalman method (what a reconnaissance agent sends in its TARGET
        messages, ``perception.heading.source: message``); None before the first usable velocity or with
        the lowpass method (no covariance)."""
        if self._h is None:
            return None
        return self._h.copy(), self._Ph.copy()

    def update(self, t: float, v: np.ndarray | None, Pv: np.ndarray | None) -> tuple[float, float]:
        """Advance to ``t`` with the velocity estimate ``v (2,)`` and its covariance ``Pv (2, 2)`` valid
        at ``t`` (``None``: no estimate, coast); returns ``(ψ, ψ̇)``. Calls at the same t return the
        same answer."""
        if self.t is not None and t <= self.t:
            return self.psi, self.psi_dot
        dt = math.inf if self.t is None else t - self.t
        cfg = self.cfg
        z, r = None, math.inf
        if v is not None and Pv is not None:
            vn, ve = float(v[0]), float(v[1])
            sp = math.hypot(vn, ve)
            sig = math.sqrt(max(float(Pv[0, 0] + Pv[1, 1]), 0.0))
            if sp >= cfg.min_speed_mps and sig < sp and sp > 0.0:
                z = math.atan2(ve, vn)
                u = np.array([-math.sin(z), math.cos(z)])
                r = max(float(u @ Pv @ u), 1e-12) / (sp * sp)
        if cfg.method == "lowpass":
            self._lowpass(t, dt, v, z)
        else:
            self._kalman(dt, z, r)
        self.t = t
        return self.psi, self.psi_dot

    def _kalman(self, dt: float, z: float | None, r: float) -> None:
        cfg = self.cfg
        if self._h is None:
            if z is None:
                return
            self._h = np.array([z, 0.0])
            self._Ph = np.diag([r, 0.1**2])  # ψ̇ unknown: σ 0.1 rad/s (a ground vehicle's usual turn rates)
        else:
            infl = max(cfg.correlation_s / dt, 1.0) if np.isfinite(dt) and dt > 0 else 1.0
            self._h, self._Ph = heading_kf_step(self._h, self._Ph, dt, z, r * infl, cfg.turn_accel_psd)
        self.psi, self.psi_dot = float(self._h[0]), float(self._h[1])

    def _lowpass(self, t: float, dt: float, v, z: float | None) -> None:
        psi_old = self.psi
        if z is not None and v is not None:
            vv = np.asarray(v, float)[:2]
            g = 1.0 if not np.isfinite(self._vs).all() else 1.0 - math.exp(-max(dt, 0.0) / self.cfg.tau_s)
            self._vs = vv.copy() if g >= 1.0 else self._vs + g * (vv - self._vs)
        if np.isfinite(self._vs).all():
            self.psi = float(math.atan2(self._vs[1], self._vs[0]))
        if self.t is not None and np.isfinite(dt) and dt > 0:
            self.psi_dot = _wrap(self.psi - psi_old) / dt


def confident_acceleration(a: np.ndarray, Pa: np.ndarray) -> np.ndarray:
    """The part of an estimated acceleration ``a (2,)`` (covariance ``Pa (2, 2)``) worth feeding forward
    (``control.target_accel_feedforward``, docs/design.md "Deviations from the paper"): ``a`` shrunk along
    its own direction u by the Wiener factor ``|a|² / (|a|² + uᵀ Pa u)`` — kept where the filter is sure
    of it, ≈ 0 where it is about its own standard deviation or less (a noisy estimate fed forward
    unshrunk shakes the formation)."""
    a = np.asarray(a, float)[:2]
    n2 = float(a @ a)
    if n2 <= 0.0:
        return np.zeros(2)
    u = a / math.sqrt(n2)
    var = max(float(u @ np.asarray(Pa, float)[:2, :2] @ u), 0.0)
    return a * (n2 / (n2 + var))
