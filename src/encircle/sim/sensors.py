"""What each agent knows of its own state: truth plus RTK-like position noise (sample and hold at the
fix rate), velocity noise and attitude noise, all seeded (docs/design.md §6, step 2 of a period)."""

from __future__ import annotations

import numpy as np

from encircle.config.scenario import NoiseConfig


class OwnStateSensor:
    """The measured own state of every agent, ``(N, 3)`` arrays: ``pos + e_p`` (``e_p`` drawn at the fix
    rate and held), ``vel + σ_v n``, ``euler + σ_att n`` with standard normal draws from ``rng`` in this
    order (position when due, velocity, attitude). The draws go into buffers kept between periods
    (``Generator.standard_normal(out=...)``: the same numbers as drawing new arrays); the returned
    arrays are new each period."""

    def __init__(self, cfg: NoiseConfig, n: int, rng: np.random.Generator, period: float):
        self.cfg = cfg
        self.rng = rng
        self.sig_p = np.array([cfg.position_sigma_m[0]] * 2 + [cfg.position_sigma_m[1]])
        self.sig_v = float(cfg.velocity_sigma_mps)
        self.sig_e = float(np.deg2rad(cfg.attitude_sigma_deg))
        self.hold = max(1, int(round(1.0 / (cfg.position_rate_hz * period))))
        self._pos_err = np.zeros((n, 3))
        self._draw = np.empty((n, 3))
        self._k = 0

    def measure(self, pos: np.ndarray, vel: np.ndarray, euler: np.ndarray):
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
