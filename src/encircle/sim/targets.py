"""Ground-target trajectories with analytic position, velocity, acceleration and heading.

All targets move on the ground plane (z = 0 NED). ``state(t)`` returns ``(p (3,), v (3,), a (3,))``.
Heading ``ψ_T = atan2(v_e, v_n)`` with rate ``(v_n a_e − v_e a_n)/|v|²``; a target at rest keeps
its ``initial_heading``.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np


class Trajectory:
    initial_heading: float = 0.0

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - interface
        raise NotImplementedError

    def heading(self, t: float, last: float | None = None) -> tuple[float, float]:
        """(ψ_T, ψ̇_T) at t; falls back to ``last`` (or the initial heading) when at rest."""
        _, v, a = self.state(t)
        sp2 = v[0] ** 2 + v[1] ** 2
        if sp2 < 1e-6:
            return (self.initial_heading if last is None else last), 0.0
        return float(np.arctan2(v[1], v[0])), float((v[0] * a[1] - v[1] * a[0]) / sp2)


def _v3(x) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return np.array([x[0], x[1], 0.0])


@dataclass
class Static(Trajectory):
    position: np.ndarray
    initial_heading: float = 0.0

    def state(self, t):
        return _v3(self.position), np.zeros(3), np.zeros(3)


@dataclass
class ConstantVelocity(Trajectory):
    start: np.ndarray
    velocity: np.ndarray
    t0: float = 0.0

    def __post_init__(self):
        v = _v3(self.velocity)
        self.initial_heading = float(np.arctan2(v[1], v[0])) if np.hypot(v[0], v[1]) > 0 else 0.0

    def state(self, t):
        tt = max(t - self.t0, 0.0)
        v = _v3(self.velocity) if t >= self.t0 else np.zeros(3)
        return _v3(self.start) + _v3(self.velocity) * tt, v, np.zeros(3)


@dataclass
class Circle(Trajectory):
    center: np.ndarray
    radius: float
    speed: float
    phase: float = 0.0  # rad, angle of the start point seen from the centre
    clockwise: bool = False  # seen from above (north up, east right)

    def __post_init__(self):
        _, v, _ = self.state(0.0)
        self.initial_heading = float(np.arctan2(v[1], v[0]))

    def state(self, t):
        s = -1.0 if self.clockwise else 1.0
        # angle measured from north towards east; "counter-clockwise seen from above" means decreasing
        # that angle in NED (east is to the right of north), so the sign is flipped.
        w = -s * self.speed / self.radius
        ang = self.phase + w * t
        c = _v3(self.center)
        p = c + self.radius * np.array([np.cos(ang), np.sin(ang), 0.0])
        v = self.radius * w * np.array([-np.sin(ang), np.cos(ang), 0.0])
        a = -self.radius * w * w * np.array([np.cos(ang), np.sin(ang), 0.0])
        return p, v, a


@dataclass
class Waypoints(Trajectory):
    """Piecewise-straight path through points at constant speed (optionally looping, with a start wait)."""

    points: np.ndarray
    speed: float
    loop: bool = False
    t0: float = 0.0
    _cum: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        pts = np.asarray(self.points, dtype=float)[:, :2]
        if self.loop:
            pts = np.vstack([pts, pts[:1]])
        self._pts = pts
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        self._cum = np.concatenate([[0.0], np.cumsum(seg)])
        d = pts[1] - pts[0]
        self.initial_heading = float(np.arctan2(d[1], d[0]))

    def state(self, t):
        total = self._cum[-1]
        s = max(t - self.t0, 0.0) * self.speed
        moving = t >= self.t0
        if self.loop:
            s = s % total
        elif s >= total:
            return _v3(self._pts[-1]), np.zeros(3), np.zeros(3)
        k = int(np.clip(np.searchsorted(self._cum, s, side="right") - 1, 0, len(self._pts) - 2))
        d = self._pts[k + 1] - self._pts[k]
        L = np.linalg.norm(d)
        u = d / L
        p = self._pts[k] + u * (s - self._cum[k])
        v = u * self.speed if moving else np.zeros(2)
        return _v3(p), _v3(v), np.zeros(3)


@dataclass
class SmoothRandom(Trajectory):
    """Sum of seeded sinusoids per axis around a mean velocity: smooth, bounded speed and acceleration.

    ``p(t) = start + v_mean t + Σ_k A_k (sin(ω_k t + φ_k) − sin φ_k)`` per axis; amplitudes are scaled
    so that the sinusoidal speed stays ≤ ``wander_speed``.
    """

    start: np.ndarray
    mean_velocity: np.ndarray
    wander_speed: float = 0.5
    seed: int = 0
    n_modes: int = 3
    min_period_s: float = 15.0
    max_period_s: float = 60.0

    def __post_init__(self):
        rng = np.random.default_rng(self.seed)
        self._w = 2 * np.pi / rng.uniform(self.min_period_s, self.max_period_s, size=(self.n_modes, 2))
        self._ph = rng.uniform(0, 2 * np.pi, size=(self.n_modes, 2))
        raw = rng.uniform(0.5, 1.0, size=(self.n_modes, 2))
        # speed amplitude of mode k on an axis is A ω; make Σ_k A ω = wander_speed/√2 per axis
        self._A = raw / raw.sum(axis=0) * (self.wander_speed / np.sqrt(2)) / self._w
        _, v, _ = self.state(0.0)
        self.initial_heading = float(np.arctan2(v[1], v[0]))

    def state(self, t):
        arg = self._w * t + self._ph
        p = _v3(self.start)[:2] + _v3(self.mean_velocity)[:2] * t + (self._A * (np.sin(arg) - np.sin(self._ph))).sum(0)
        v = _v3(self.mean_velocity)[:2] + (self._A * self._w * np.cos(arg)).sum(0)
        a = (-self._A * self._w**2 * np.sin(arg)).sum(0)
        return _v3(p), _v3(v), _v3(a)


#: :meth:`TargetSet.prefetch` works for sets of this many targets and more (a 10,000-hunter swarm has 500:
#: ≈ 0.5 ms of numpy per period; below, the hand-over costs about what it saves)
PREFETCH_MIN_TARGETS = 200


class TargetSet:
    """The M trajectories of a mission evaluated together: :meth:`at` gives every target's state and
    heading at t as ``(M, 3)`` / ``(M,)`` arrays, each built-in kind (static, constant velocity, circle,
    waypoints, smooth random) computed for all its targets at once — no Python loop over targets per call.
    Same formulas, in the same order, as each trajectory's ``state`` / ``heading`` (tests hold them equal);
    a trajectory of another class is evaluated by its own ``state`` and ``heading`` (e.g. an agent's
    :class:`~encircle.swarm.recon.EstimatedTrajectory`, whose heading is estimated, not the direction of v)."""

    def __init__(self, targets: list[Trajectory]):
        self.targets = list(targets)
        self.m = len(self.targets)
        self.initial_heading = np.array([tr.initial_heading for tr in self.targets], dtype=float)
        kinds: dict[type, list[int]] = {}
        for i, tr in enumerate(self.targets):
            kinds.setdefault(type(tr) if type(tr) in _VECTORIZED else Trajectory, []).append(i)
        self._parts = [
            (np.array(idx, dtype=np.intp), _VECTORIZED.get(k, _Other)([self.targets[i] for i in idx])) for k, idx in kinds.items()
        ]
        self._pool: ThreadPoolExecutor | None = None
        self._ahead: tuple[float, Future] | None = None

    def prefetch(self, t: float) -> None:
        """Start computing :meth:`states` at t on a helper thread (numpy's loops release the GIL), for the next
        :meth:`states` / :meth:`at` call of that very t to take (the simulator: the next period's targets while
        this period runs). Only for sets of at least :data:`PREFETCH_MIN_TARGETS` targets, all of the built-in
        kinds (pure functions of t; another class's ``state`` may read what the period changes); otherwise
        nothing. The same numbers: the same function of t. :meth:`close` stops the helper."""
        if self.m < PREFETCH_MIN_TARGETS or any(isinstance(part, _Other) for _, part in self._parts):
            return
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="encircle-targets")
        self._ahead = (t, self._pool.submit(self._states, t))

    def close(self) -> None:
        """Stop :meth:`prefetch`'s helper thread (idempotent)."""
        self._ahead = None
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def states(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(p, v, a)``, each ``(M, 3)``, at t."""
        ahead, self._ahead = self._ahead, None
        if ahead is not None and ahead[0] == t:
            return ahead[1].result()
        return self._states(t)

    def _states(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p, v, a = np.zeros((self.m, 3)), np.zeros((self.m, 3)), np.zeros((self.m, 3))
        for idx, part in self._parts:  # one entry per kind of trajectory, not per target
            p[idx], v[idx], a[idx] = part.state(t)
        return p, v, a

    def at(self, t: float, last_heading: np.ndarray | None = None) -> TargetTruth:
        """The true states at t and the headings ``(ψ_T, ψ̇_T)`` (:meth:`Trajectory.heading`: a target at
        rest keeps ``last_heading``, or its initial heading)."""
        p, v, a = self.states(t)
        last = self.initial_heading if last_heading is None else np.asarray(last_heading, dtype=float)
        sp2 = v[:, 0] ** 2 + v[:, 1] ** 2
        moving = sp2 >= 1e-6
        with np.errstate(divide="ignore", invalid="ignore"):
            psi = np.where(moving, np.arctan2(v[:, 1], v[:, 0]), last)
            psi_dot = np.where(moving, (v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / sp2, 0.0)
        for idx, part in self._parts:  # another class's heading is its own (an estimated target's: estimated)
            if isinstance(part, _Other):
                for i, tr in zip(idx, part.trs):
                    psi[i], psi_dot[i] = tr.heading(t, float(last[i]))
        return TargetTruth(p, v, a, psi, psi_dot)


def _stack3(rows) -> np.ndarray:
    return np.array([_v3(r) for r in rows], dtype=float).reshape(-1, 3)


class _Static:
    def __init__(self, trs: list[Static]):
        self.p = _stack3([tr.position for tr in trs])

    def state(self, t):
        z = np.zeros_like(self.p)
        return self.p, z, z


class _ConstantVelocity:
    def __init__(self, trs: list[ConstantVelocity]):
        self.start = _stack3([tr.start for tr in trs])
        self.vel = _stack3([tr.velocity for tr in trs])
        self.t0 = np.array([tr.t0 for tr in trs], dtype=float)

    def state(self, t):
        tt = np.maximum(t - self.t0, 0.0)[:, None]
        v = np.where((t >= self.t0)[:, None], self.vel, 0.0)
        return self.start + self.vel * tt, v, np.zeros_like(v)


class _Circle:
    def __init__(self, trs: list[Circle]):
        self.c = _stack3([tr.center for tr in trs])
        self.r = np.array([tr.radius for tr in trs], dtype=float)
        s = np.array([-1.0 if tr.clockwise else 1.0 for tr in trs])
        self.w = -s * np.array([tr.speed for tr in trs], dtype=float) / self.r
        self.phase = np.array([tr.phase for tr in trs], dtype=float)

    def state(self, t):
        ang = self.phase + self.w * t
        cs, sn = np.cos(ang), np.sin(ang)
        z = np.zeros_like(ang)
        p = self.c + self.r[:, None] * np.stack([cs, sn, z], axis=1)
        v = (self.r * self.w)[:, None] * np.stack([-sn, cs, z], axis=1)
        a = (-self.r * self.w * self.w)[:, None] * np.stack([cs, sn, z], axis=1)
        return p, v, a


class _Waypoints:
    """Paths of different lengths padded to the longest (cumulative lengths padded with +inf)."""

    def __init__(self, trs: list[Waypoints]):
        n = max(len(tr._pts) for tr in trs)
        self.pts = np.zeros((len(trs), n, 2))
        self.cum = np.full((len(trs), n), np.inf)
        self.npts = np.array([len(tr._pts) for tr in trs])
        for k, tr in enumerate(trs):
            self.pts[k, : len(tr._pts)] = tr._pts
            self.cum[k, : len(tr._pts)] = tr._cum
        self.total = self.cum[np.arange(len(trs)), self.npts - 1]
        self.speed = np.array([tr.speed for tr in trs], dtype=float)
        self.loop = np.array([tr.loop for tr in trs], dtype=bool)
        self.t0 = np.array([tr.t0 for tr in trs], dtype=float)

    def state(self, t):
        rows = np.arange(len(self.speed))
        s = np.maximum(t - self.t0, 0.0) * self.speed
        moving = t >= self.t0
        s = np.where(self.loop, np.mod(s, self.total), s)
        done = ~self.loop & (s >= self.total)
        k = np.clip((self.cum <= s[:, None]).sum(axis=1) - 1, 0, self.npts - 2)
        p0, p1 = self.pts[rows, k], self.pts[rows, k + 1]
        d = p1 - p0
        L = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            u = d / L[:, None]
        p = p0 + u * (s - self.cum[rows, k])[:, None]
        v = np.where((moving & ~done)[:, None], u * self.speed[:, None], 0.0)
        last = self.pts[rows, self.npts - 1]
        p = np.where(done[:, None], last, p)
        z = np.zeros((len(rows), 1))
        return np.hstack([p, z]), np.hstack([v, z]), np.zeros((len(rows), 3))


class _SmoothRandom:
    """Modes padded to the largest ``n_modes`` with zero amplitude (a zero term adds exactly nothing)."""

    def __init__(self, trs: list[SmoothRandom]):
        K = max(tr.n_modes for tr in trs)
        M = len(trs)
        self.w, self.ph, self.A = np.ones((M, K, 2)), np.zeros((M, K, 2)), np.zeros((M, K, 2))
        for j, tr in enumerate(trs):
            n = tr.n_modes
            self.w[j, :n], self.ph[j, :n], self.A[j, :n] = tr._w, tr._ph, tr._A
        self.start = _stack3([tr.start for tr in trs])[:, :2]
        self.mean = _stack3([tr.mean_velocity for tr in trs])[:, :2]
        self.sin_ph = np.sin(self.ph)
        self.Aw, self.Aw2 = self.A * self.w, -self.A * self.w**2

    def state(self, t):
        arg = self.w * t + self.ph
        sn, cs = np.sin(arg), np.cos(arg)
        z = np.zeros((len(self.start), 1))
        p = self.start + self.mean * t + (self.A * (sn - self.sin_ph)).sum(1)
        v = self.mean + (self.Aw * cs).sum(1)
        a = (self.Aw2 * sn).sum(1)
        return np.hstack([p, z]), np.hstack([v, z]), np.hstack([a, z])


class _Other:
    """Any other :class:`Trajectory`: its own ``state``, target by target."""

    def __init__(self, trs: list[Trajectory]):
        self.trs = trs

    def state(self, t):
        states = [tr.state(t) for tr in self.trs]
        return tuple(np.array([s[i] for s in states], dtype=float).reshape(-1, 3) for i in range(3))


_VECTORIZED: dict[type, type] = {
    Static: _Static,
    ConstantVelocity: _ConstantVelocity,
    Circle: _Circle,
    Waypoints: _Waypoints,
    SmoothRandom: _SmoothRandom,
}


@dataclass(frozen=True)
class TargetTruth:
    """The true states of the M targets at one time, stacked as ``p``, ``v``, ``a`` ``(M, 3)``, with the
    headings ``psi``, ``psi_dot`` ``(M,)`` when they were computed (:meth:`TargetSet.at`); ``states`` gives
    the same as one ``(p, v, a)`` per target (the trajectories' ``state`` form)."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    psi: np.ndarray | None = None
    psi_dot: np.ndarray | None = None

    @property
    def states(self) -> list:
        return [(self.p[i], self.v[i], self.a[i]) for i in range(len(self.p))]

    @staticmethod
    def at(targets: list[Trajectory], t: float) -> TargetTruth:
        return TargetSet(targets).at(t)
