"""The target heading from estimates (perception/fusion.py HeadingEstimator) and the slot book turned by
given headings (sim/slots.py SlotBook.at_headings)."""

import math

import numpy as np
import pytest

from encircle.perception.fusion import HeadingEstimator, heading_kf_step
from encircle.perception.settings import HeadingConfig


def _turning(estimator: HeadingEstimator, w: float, speed: float, T: float = 0.05, dur: float = 30.0, sig_v: float = 0.0, seed=0):
    """Feed the velocity of a target turning at w rad/s (optionally noisy); returns the heading errors."""
    rng = np.random.default_rng(seed)
    errs = []
    for k in range(int(dur / T)):
        t = k * T
        psi = w * t
        v = speed * np.array([math.cos(psi), math.sin(psi)]) + rng.normal(0.0, sig_v, 2) * (sig_v > 0)
        Pv = np.eye(2) * max(sig_v, 0.01) ** 2
        est, _ = estimator.update(t, v, Pv)
        errs.append((est - psi + math.pi) % (2 * math.pi) - math.pi)
    return np.array(errs), estimator


def test_kalman_has_no_steady_lag_in_a_constant_turn_and_the_lowpass_does():
    w = 0.05  # rad/s
    e_kf, kf = _turning(HeadingEstimator(HeadingConfig(method="kalman")), w, 0.6)
    e_lp, _ = _turning(HeadingEstimator(HeadingConfig(method="lowpass", tau_s=2.0)), w, 0.6)
    late = slice(-100, None)
    assert np.abs(e_kf[late]).max() < math.radians(0.2)
    assert kf.psi_dot == pytest.approx(w, rel=0.05)
    assert np.abs(e_lp[late]).mean() == pytest.approx(2.0 * w, rel=0.1)  # lags by tau·ψ̇


def test_kalman_smooths_velocity_noise():
    e_raw, _ = _turning(HeadingEstimator(HeadingConfig(method="lowpass", tau_s=1e-3)), 0.02, 0.6, sig_v=0.08, seed=1)
    e_kf, _ = _turning(HeadingEstimator(HeadingConfig(method="kalman")), 0.02, 0.6, sig_v=0.08, seed=1)
    late = slice(200, None)
    assert np.sqrt(np.mean(e_kf[late] ** 2)) < 0.5 * np.sqrt(np.mean(e_raw[late] ** 2))


def test_heading_coasts_when_slow_uncertain_or_unknown():
    he = HeadingEstimator(HeadingConfig(min_speed_mps=0.2), initial=0.3)
    assert he.update(0.0, None, None) == (0.3, 0.0) and not he.known
    assert he.update(0.1, np.array([0.1, 0.0]), np.eye(2) * 1e-4)[0] == 0.3  # slower than min_speed
    assert he.update(0.2, np.array([0.5, 0.0]), np.eye(2) * 1.0)[0] == 0.3  # σ_v ≥ |v|
    psi, _ = he.update(0.3, np.array([0.0, 0.5]), np.eye(2) * 1e-4)
    assert psi == pytest.approx(math.pi / 2) and he.known
    assert he.update(0.3, np.array([0.5, 0.0]), np.eye(2) * 1e-4)[0] == psi  # the same t: the same answer
    s0 = he.sigma()
    he.update(2.0, None, None)
    assert he.sigma() > s0  # coasting: less certain


def test_heading_kf_step_wraps_the_innovation():
    h, P = np.array([math.pi - 0.01, 0.0]), np.diag([0.01, 0.01])
    h2, _ = heading_kf_step(h, P, 0.05, -math.pi + 0.01, 0.01, 1e-3)
    assert abs((h2[0] - math.pi + math.pi) % (2 * math.pi) - math.pi) < 0.02  # moved across ±π, not around


def test_slot_book_turns_by_given_headings_with_the_same_assignment():
    from encircle.config.scenario import load_scenario
    from encircle.sim.mission import build_mission
    from encircle.sim.slots import SlotBook
    from encircle.sim.targets import TargetSet

    m = build_mission(load_scenario("paper-localize-track"))
    book = SlotBook(m)
    truth = TargetSet(m.targets).at(0.0)
    est = (truth.psi + 0.1, np.zeros_like(truth.psi))
    f_est = book.offsets(0.0, truth.p, m.start_pos, headings=est)
    f_true = book.at_headings(0.0, truth.psi, truth.psi_dot)
    assert np.allclose(book.last_heading, est[0])
    h = m.hunter
    # the same slots, turned by 0.1 rad: same radius, angle differs by 0.1
    assert np.allclose(np.linalg.norm(f_est.p[h, :2], axis=1), np.linalg.norm(f_true.p[h, :2], axis=1))
    d = np.arctan2(f_est.p[h, 1], f_est.p[h, 0]) - np.arctan2(f_true.p[h, 1], f_true.p[h, 0])
    assert np.allclose((d + np.pi) % (2 * np.pi) - np.pi, 0.1)
