"""What each agent knows of its own state: truth plus RTK-like position noise (sample and hold at the
fix rate), velocity noise and attitude noise, all seeded (docs/design.md §6, step 2 of a period)."""

from __future__ import annotations

import queue
import threading

import numpy as np

from encircle.config.scenario import NoiseConfig

#: swarms of at least this many agents draw the next period's noise on a helper thread (``prefetch``):
#: below it the draws (≈ 10 ns per number) cost less than handing them over
PREFETCH_MIN_N = 4000


class OwnStateSensor:
    """The measured own state of every agent, ``(N, 3)`` arrays: ``pos + e_p`` (``e_p`` drawn at the fix
    rate and held), ``vel + σ_v n``, ``euler + σ_att n`` with standard normal draws from ``rng`` in this
    order (position when due, velocity, attitude). The draws go into buffers kept between periods
    (``Generator.standard_normal(out=...)``: the same numbers as drawing new arrays); the returned
    arrays are new each period.

    ``prefetch`` (the simulator, N ≥ :data:`PREFETCH_MIN_N`): period k + 1's draws are made on a helper
    thread while period k runs (numpy's fills release the GIL), into the other of two buffer sets, in the
    same order from the same stream: the same numbers as without it. The helper starts at the first
    measurement (draws made from ``rng`` before it keep their place) and owns ``rng`` from then on:
    nobody else may draw from it until :meth:`close`, and every measurement must be of the same N."""

    def __init__(self, cfg: NoiseConfig, n: int, rng: np.random.Generator, period: float, prefetch: bool = False):
        self.cfg = cfg
        self.rng = rng
        self.sig_p = np.array([cfg.position_sigma_m[0]] * 2 + [cfg.position_sigma_m[1]])
        self.sig_v = float(cfg.velocity_sigma_mps)
        self.sig_e = float(np.deg2rad(cfg.attitude_sigma_deg))
        self.hold = max(1, int(round(1.0 / (cfg.position_rate_hz * period))))
        self._pos_err = np.zeros((n, 3))
        self._draw = np.empty((n, 3))
        self._k = 0
        self._pre = _Prefetch(self, n) if prefetch and n >= PREFETCH_MIN_N else None

    def measure(self, pos: np.ndarray, vel: np.ndarray, euler: np.ndarray):
        """``(pos + e_p, vel + σ_v n, euler + σ_att n)`` of this period."""
        if self._pre is not None:
            ep, zv, ze = self._pre.take(len(pos))
            out = pos + ep, vel + zv, euler + ze
            self._pre.release()
            return out
        n = len(pos)
        z = self._draw if self._draw.shape == (n, 3) else np.empty((n, 3))
        if self._k % self.hold == 0:
            if self._pos_err.shape != (n, 3):
                self._pos_err = np.empty((n, 3))
            self.rng.standard_normal(out=self._pos_err)
            self._pos_err *= self.sig_p
        self._k += 1
        self.rng.standard_normal(out=z)
        z *= self.sig_v
        v = vel + z
        self.rng.standard_normal(out=z)
        z *= self.sig_e
        e = euler + z
        return pos + self._pos_err, v, e

    def measure_pv(self, pos: np.ndarray, vel: np.ndarray):
        """``(pos + e_p, vel + σ_v n)``: :meth:`measure` without the attitude sum (the attitude noise is drawn
        all the same, so the stream stays in step; the same two arrays as :meth:`measure`'s)."""
        if self._pre is None:
            return self.measure(pos, vel, np.zeros_like(pos))[:2]
        ep, zv, _ = self._pre.take(len(pos))
        out = pos + ep, vel + zv
        self._pre.release()
        return out

    def close(self) -> None:
        """Stop the helper thread (``prefetch``); idempotent. Draws it made ahead are lost."""
        if self._pre is not None:
            self._pre.close()


class _Prefetch:
    """Two buffer sets; the helper thread fills set ``k % 2`` with period k's draws, one job per period in
    period order. :meth:`take` waits for the current period's set; :meth:`release` (the caller is done with
    it) queues period k + 2 into that set."""

    def __init__(self, sensor: OwnStateSensor, n: int):
        self.s, self.n = sensor, n
        self.pos = [np.empty((n, 3)), np.empty((n, 3))]
        self.zv = [np.empty((n, 3)), np.empty((n, 3))]
        self.ze = [np.empty((n, 3)), np.empty((n, 3))]
        self.ready = [threading.Event(), threading.Event()]
        self.k = 0  # the period handed out next
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None

    def _work(self) -> None:
        s = self.s
        while True:
            k = self._jobs.get()
            if k is None:
                return
            b = k % 2
            try:
                if self._error is None:
                    if k % s.hold == 0:
                        s.rng.standard_normal(out=self.pos[b])
                        self.pos[b] *= s.sig_p
                    else:  # held: period k − 1's error (its set is only being read meanwhile)
                        np.copyto(self.pos[b], self.pos[1 - b])
                    s.rng.standard_normal(out=self.zv[b])
                    self.zv[b] *= s.sig_v
                    s.rng.standard_normal(out=self.ze[b])
                    self.ze[b] *= s.sig_e
            except BaseException as exc:  # raised again in the simulator's thread
                self._error = exc
            self.ready[b].set()

    def take(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if n != self.n:
            raise ValueError(f"OwnStateSensor(prefetch): measured {n} agents, set up for {self.n}")
        if self._thread is None:  # the first measurement: the stream is the helper's from here on
            self._thread = threading.Thread(target=self._work, name="encircle-noise", daemon=True)
            self._thread.start()
            self._jobs.put(0)
            self._jobs.put(1)
        b = self.k % 2
        self.ready[b].wait()
        if self._error is not None:
            raise self._error
        return self.pos[b], self.zv[b], self.ze[b]

    def release(self) -> None:
        b = self.k % 2
        self.ready[b].clear()
        self._jobs.put(self.k + 2)
        self.k += 1
        self.s._k = self.k

    def close(self) -> None:
        if self._thread is not None:
            self._jobs.put(None)
            self._thread.join()
            self._thread = None
