import numpy as np
import pytest

from encircle.perception.target_filter import (
    KalmanTargetFilter,
    Measurement,
    TargetFilterConfig,
    TargetTracker,
    process_noise,
    transition_matrix,
)

DT = 0.05  # 20 Hz


def cv_truth(t):
    p0, v = np.array([3.0, -2.0]), np.array([1.5, 0.8])
    return p0 + v * t, v


def circle_truth(t, r=15.0, w=0.2):
    p = r * np.array([np.cos(w * t), np.sin(w * t)])
    v = r * w * np.array([-np.sin(w * t), np.cos(w * t)])
    a = -(w**2) * p
    return p, v, a


TINY = (1e-3) ** 2 * np.eye(2)


def test_matrices():
    F = transition_matrix("cv", 0.5)
    np.testing.assert_allclose(F @ np.array([1, 2, 3, 4.0]), [2.5, 4.0, 3, 4])
    F = transition_matrix("ca", 2.0)
    np.testing.assert_allclose(F @ np.array([0, 0, 1, 0, 1, 2.0]), [4, 4, 3, 4, 1, 2])
    Q = process_noise("cv", 0.1, 2.0)
    assert np.allclose(Q, Q.T) and np.all(np.linalg.eigvalsh(Q) > 0)


def test_noiseless_cv_converges():
    tr = TargetTracker(TargetFilterConfig(model="cv", accel_psd=1e-3))
    for k in range(200):
        t = k * DT
        p, _ = cv_truth(t)
        tr.update(Measurement(t, p, TINY, source_id="r1", target_id=1))
    est = tr.estimate(1)
    p, v = cv_truth(est.t)
    np.testing.assert_allclose(est.position, p, atol=1e-3)
    np.testing.assert_allclose(est.velocity, v, atol=1e-3)
    assert est.acceleration is None and est.chi.shape == (4,)
    # prediction between detections: 1 s later
    est2 = tr.estimate(1, est.t + 1.0)
    np.testing.assert_allclose(est2.position, cv_truth(est.t + 1.0)[0], atol=1e-2)
    assert est2.covariance[0, 0] > est.covariance[0, 0]


def test_noiseless_turning_target_with_ca():
    cfg = TargetFilterConfig(model="ca", jerk_psd=0.05)
    tr = TargetTracker(cfg)
    for k in range(600):
        t = k * DT
        p, _, _ = circle_truth(t)
        tr.update(Measurement(t, p, TINY, target_id="car"))
    est = tr.estimate("car")
    p, v, a = circle_truth(est.t)
    np.testing.assert_allclose(est.position, p, atol=2e-3)
    np.testing.assert_allclose(est.velocity, v, atol=2e-2)
    np.testing.assert_allclose(est.acceleration, a, atol=5e-2)
    # the CV model lags on the turn more than CA does
    tr_cv = TargetTracker(TargetFilterConfig(model="cv", accel_psd=1e-3, gate_probability=None))
    for k in range(600):
        t = k * DT
        tr_cv.update(Measurement(t, circle_truth(t)[0], TINY, target_id="car"))
    e_cv = tr_cv.estimate("car")
    assert np.linalg.norm(e_cv.velocity - v) > 5 * np.linalg.norm(est.velocity - v)


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_filtered_error_below_raw_error(model):
    rng = np.random.default_rng(0)
    sigma = 0.5
    R = sigma**2 * np.eye(2)
    tr = TargetTracker(TargetFilterConfig(model=model, accel_psd=0.05, jerk_psd=0.05))
    raw, filt = [], []
    for k in range(1200):
        t = k * DT
        p, _ = cv_truth(t)
        z = p + sigma * rng.standard_normal(2)
        tr.update(Measurement(t, z, R, source_id="r1", target_id=1))
        if k > 100:
            raw.append(np.linalg.norm(z - p))
            filt.append(np.linalg.norm(tr.estimate(1).position - p))
    raw, filt = np.mean(raw), np.mean(filt)
    assert filt < 0.5 * raw, (raw, filt)
    # velocity recovered from positions only
    est = tr.estimate(1)
    assert np.linalg.norm(est.velocity - cv_truth(est.t)[1]) < 0.3


def test_outlier_rejected_and_counted():
    rng = np.random.default_rng(1)
    R = 0.1**2 * np.eye(2)
    tr = TargetTracker(TargetFilterConfig(accel_psd=0.1))
    for k in range(100):
        t = k * DT
        tr.update(Measurement(t, cv_truth(t)[0] + 0.1 * rng.standard_normal(2), R, source_id="r2", target_id=5))
    before = tr.estimate(5)
    t = 100 * DT
    tr.update(Measurement(t, cv_truth(t)[0] + np.array([15.0, -10.0]), R, source_id="r3", target_id=5))
    after = tr.estimate(5)
    assert tr.rejected_by_target[5] == 1
    assert tr.rejected_by_source["r3"] == 1 and tr.rejected_by_source.get("r2", 0) == 0
    assert tr.tracks[5].rejected_by_source["r3"] == 1
    # state is the prediction only: still close to truth, not pulled towards the outlier
    assert np.linalg.norm(after.position - cv_truth(t)[0]) < 0.2
    assert after.n_updates == before.n_updates
    c = tr.counters()
    assert c["rejected_by_source"] == {"r3": 1}


def test_consecutive_rejections_reinitialize():
    cfg = TargetFilterConfig(accel_psd=0.01, max_consecutive_rejections=3)
    tr = TargetTracker(cfg)
    R = 0.05**2 * np.eye(2)
    for k in range(50):
        tr.update(Measurement(k * DT, np.zeros(2), R, target_id=1))
    jump = np.array([30.0, 0.0])  # the target "teleports" (e.g. wrong association upstream)
    for k in range(50, 53):
        tr.update(Measurement(k * DT, jump, R, target_id=1))
    assert tr.reinit_by_target[1] == 1 and tr.rejected_by_target[1] == 3
    np.testing.assert_allclose(tr.estimate(1).position, jump)


def test_track_lost_after_timeout_and_restarted():
    cfg = TargetFilterConfig(loss_timeout_s=1.0)
    tr = TargetTracker(cfg)
    R = 0.1 * np.eye(2)
    for k in range(20):
        tr.update(Measurement(k * DT, cv_truth(k * DT)[0], R, target_id=1))
        tr.update(Measurement(k * DT, np.array([50.0, 50.0]), R, target_id=2))
    t_last = 19 * DT
    # target 1 keeps being seen, target 2 disappears
    for k in range(20, 60):
        t = k * DT
        tr.update(Measurement(t, cv_truth(t)[0], R, target_id=1))
        tr.step(t)
        if t - t_last <= 1.0:
            assert 2 in tr.tracks
    assert 2 not in tr.tracks and 1 in tr.tracks
    assert [tid for tid, _ in tr.lost] == [2]
    assert set(tr.estimates(60 * DT)) == {1}
    tr.update(Measurement(3.0, np.array([51.0, 50.0]), R, target_id=2))
    assert tr.tracks[2].n_updates == 1


def test_confirmation_after_k_hits_in_window():
    tr = TargetTracker(TargetFilterConfig(confirm_hits=3, confirm_window_s=0.5))
    R = 0.1 * np.eye(2)
    tr.update(Measurement(0.0, np.zeros(2), R, target_id=1))
    tr.update(Measurement(1.0, np.zeros(2), R, target_id=1))  # first hit falls out of the window
    assert tr.estimates() == {} and 1 in tr.estimates(include_tentative=True)
    tr.update(Measurement(1.1, np.zeros(2), R, target_id=1))
    assert tr.estimates() == {}
    tr.update(Measurement(1.2, np.zeros(2), R, target_id=1))
    assert set(tr.estimates()) == {1} and tr.estimates()[1].confirmed


def test_two_sources_fuse():
    """Source A is precise along north, B along east: fused covariance beats each alone in both axes."""
    rng = np.random.default_rng(2)
    RA = np.diag([0.05**2, 1.0**2])
    RB = np.diag([1.0**2, 0.05**2])

    def run(sources):
        tr = TargetTracker(TargetFilterConfig(accel_psd=0.05))
        errs = []
        for k in range(400):
            t = k * DT
            p, _ = cv_truth(t)
            for name, R in sources:
                # different sources see the target at slightly different times
                tm = t + (0.0 if name == "A" else 0.02)
                pm, _ = cv_truth(tm)
                z = rng.multivariate_normal(pm, R)
                tr.update(Measurement(tm, z, R, source_id=name, target_id=0))
            if k > 100:
                e = tr.estimate(0, t + 0.02)
                errs.append(e.position - cv_truth(e.t)[0])
        errs = np.array(errs)
        return tr.estimate(0, 400 * DT).covariance[:2, :2], np.sqrt((errs**2).mean(0)), tr

    PA, eA, _ = run([("A", RA)])
    PB, eB, _ = run([("B", RB)])
    PAB, eAB, tr = run([("A", RA), ("B", RB)])
    assert PAB[0, 0] < PB[0, 0] and PAB[1, 1] < PA[1, 1]
    assert PAB[0, 0] < PA[0, 0] and PAB[1, 1] < PB[1, 1]
    assert eAB[0] < eB[0] and eAB[1] < eA[1]
    assert tr.accepted_by_source["A"] > 350 and tr.accepted_by_source["B"] > 350


def test_out_of_order_buffer_and_stale_drop():
    R = 0.01 * np.eye(2)
    # no buffer: a late measurement is dropped and counted
    tr = TargetTracker(TargetFilterConfig())
    tr.update(Measurement(1.0, np.zeros(2), R, source_id="s", target_id=1))
    tr.update(Measurement(0.9, np.zeros(2), R, source_id="late", target_id=1))
    assert tr.stale_by_source == {"late": 1} and tr.tracks[1].n_updates == 1
    # with a 0.2 s buffer the same pair is sorted and both are used
    tr = TargetTracker(TargetFilterConfig(reorder_buffer_s=0.2))
    tr.add(Measurement(1.0, np.zeros(2), R, source_id="s", target_id=1))
    tr.add(Measurement(0.9, np.zeros(2), R, source_id="late", target_id=1))
    tr.step(1.05)
    assert 1 not in tr.tracks  # still in the buffer
    tr.step(1.25)
    assert tr.tracks[1].n_updates == 2 and not tr.stale_by_source
    assert tr.tracks[1].kf.t == pytest.approx(1.0)


def test_unlabelled_nearest_neighbour_association():
    rng = np.random.default_rng(3)
    R = 0.1**2 * np.eye(2)
    tr = TargetTracker(TargetFilterConfig(accel_psd=0.1))
    starts = {"a": np.array([0.0, 0.0]), "b": np.array([20.0, 5.0])}
    vel = {"a": np.array([1.0, 0.0]), "b": np.array([0.0, -1.0])}
    for tid in starts:  # labelled first hits
        tr.update(Measurement(0.0, starts[tid], R, target_id=tid))
    for k in range(1, 100):
        t = k * DT
        order = list(starts)
        rng.shuffle(order)
        for tid in order:
            z = starts[tid] + vel[tid] * t + 0.1 * rng.standard_normal(2)
            tr.update(Measurement(t, z, R, target_id=None))
    assert set(tr.tracks) == {"a", "b"}
    for tid in starts:
        est = tr.estimate(tid)
        np.testing.assert_allclose(est.velocity, vel[tid], atol=0.3)
    # a far-away unlabelled detection starts a new automatic track
    tr.update(Measurement(100 * DT, np.array([-80.0, 80.0]), R))
    assert any(isinstance(k, int) and k >= 1_000_000 for k in tr.tracks)


def test_filter_rejects_backward_prediction():
    kf = KalmanTargetFilter(TargetFilterConfig(), 1.0, np.zeros(2), np.eye(2))
    with pytest.raises(ValueError, match="backwards"):
        kf.predict(0.5)


def _one_car(tr, rng, label=None, n=1200, outlier_at=100, outlier=np.array([0.0, 0.9])):
    """One target at 0.6 m/s, measurements of σ 0.2 m at 20 Hz (labelled ``label``; ``None``: unlabelled,
    its track then has the automatic id 0); measurement ``outlier_at`` is displaced by ``outlier`` (outside
    the 99.73 % gate, within a car's width). Returns the position errors of track ``label or 0`` after 10 s."""
    R = 0.2**2 * np.eye(2)
    errs = []
    for k in range(n):
        t = k * DT
        p = np.array([0.6 * t, 0.0])
        z = p + 0.2 * rng.standard_normal(2) + (outlier if k == outlier_at else 0.0)
        tr.update(Measurement(t, z, R, source_id="r2", target_id=label))
        if k >= 200:
            e = tr.estimate(0 if label is None else label)
            errs.append(float(np.hypot(*(e.position - p))) if e is not None else np.inf)
    return np.array(errs)


def test_unlabelled_outlier_near_a_track_does_not_start_a_second_track():
    # The Table 3 regression (reconnaissance agent r2, issue 14): one measurement just outside the gate of
    # the car's track used to start a second track on the same car; the nearest-neighbour rule then split
    # the car's measurements between the two tracks by side and biased both. Now the unlabelled track is
    # as good as a labelled one fed the same measurements.
    cfg = TargetFilterConfig(accel_psd=0.05, auto_id_start=0)
    labelled = _one_car(TargetTracker(cfg), np.random.default_rng(8), label=0)
    tr = TargetTracker(cfg)
    errs = _one_car(tr, np.random.default_rng(8))
    assert set(tr.tracks) == {0}
    assert tr.rejected_by_target[0] >= 1  # the outlier counted as the track's rejection
    np.testing.assert_allclose(errs, labelled, atol=1e-9)
    # with the rule off the old behaviour comes back: two tracks share the car, the error grows
    tr_off = TargetTracker(cfg.model_copy(update={"min_separation_m": 0.0}))
    errs_off = _one_car(tr_off, np.random.default_rng(8))
    assert len(tr_off.tracks) >= 2
    assert errs_off.mean() > 1.5 * labelled.mean()


def test_duplicate_unlabelled_tracks_merge():
    # a split first detection (two boxes 1.6 m apart on one car) starts two tracks; the car's later
    # measurements pull both to it, and once within min_separation_m they are merged into one
    R = 0.1**2 * np.eye(2)
    tr = TargetTracker(TargetFilterConfig(accel_psd=0.05, auto_id_start=0))
    tr.add(Measurement(0.0, np.array([0.0, 0.0]), R))
    tr.add(Measurement(0.0, np.array([1.6, 0.0]), R))
    tr.step(0.0)
    assert len(tr.tracks) == 2
    rng = np.random.default_rng(1)
    for k in range(1, 60):
        tr.update(Measurement(k * DT, np.array([0.8, 0.0]) + 0.1 * rng.standard_normal(2), R))
        tr.step(k * DT)
    assert len(tr.tracks) == 1 and len(tr.counters()["merged"]) == 1
    np.testing.assert_allclose(next(iter(tr.tracks.values())).kf.x[:2], [0.8, 0.0], atol=0.15)


def test_labelled_tracks_never_merge_and_far_targets_still_spawn():
    R = 0.1**2 * np.eye(2)
    tr = TargetTracker(TargetFilterConfig(accel_psd=0.05))
    for k in range(20):
        tr.update(Measurement(k * DT, np.array([0.0, 0.0]), R, target_id="a"))
        tr.update(Measurement(k * DT, np.array([1.0, 0.0]), R, target_id="b"))
        tr.step(k * DT)
    assert set(tr.tracks) == {"a", "b"}
    tr.update(Measurement(1.0, np.array([4.0, 0.0]), R))  # a car 3 m from the nearest track: a new target
    assert len(tr.tracks) == 3


def test_ctrv_transition_jacobian_matches_finite_differences():
    from encircle.perception.target_filter import ctrv_transition

    for x in (np.array([1.0, -2.0, 0.7, 1.5, 0.2]), np.array([0.0, 0.0, -2.0, 0.6, 1e-6])):
        dt = 0.3
        _, F = ctrv_transition(x, dt)
        num = np.zeros((5, 5))
        for k in range(5):
            h = np.zeros(5)
            h[k] = 1e-6
            a, b = ctrv_transition(x + h, dt)[0], ctrv_transition(x - h, dt)[0]
            d = a - b
            d[2] = (d[2] + np.pi) % (2 * np.pi) - np.pi
            num[:, k] = d / 2e-6
        np.testing.assert_allclose(F, num, atol=1e-5)


def test_ctrv_estimates_heading_and_turn_rate_of_a_turning_target():
    # a car on a circle of 15 m at 3 m/s (ψ̇ = 0.2 rad/s), positions with σ 0.1 m at 20 Hz
    rng = np.random.default_rng(2)
    R = 0.1**2 * np.eye(2)
    cfg = TargetFilterConfig(model="ctrv", accel_psd=0.5, speed_accel_psd=0.01, turn_accel_psd=1e-3)
    tr = TargetTracker(cfg)
    errs = []
    for k in range(600):
        t = k * DT
        p, v, _ = circle_truth(t)
        tr.update(Measurement(t, p + 0.1 * rng.standard_normal(2), R, target_id=1))
        if t > 10.0:
            e = tr.estimate(1)
            psi = np.arctan2(v[1], v[0])
            errs.append(((e.heading - psi + np.pi) % (2 * np.pi) - np.pi, e.turn_rate - 0.2, *(e.velocity - v)))
    e = tr.estimate(1)
    assert tr.tracks[1].kf.turning and e.heading is not None and e.heading_cov.shape == (2, 2)
    errs = np.array(errs)
    assert np.degrees(np.abs(errs[:, 0]).mean()) < 1.0  # heading
    assert np.abs(errs[:, 1]).mean() < 0.02  # turn rate, rad/s
    assert np.abs(errs[:, 2:]).mean() < 0.05  # velocity s(cos ψ, sin ψ), m/s
    assert e.covariance.shape == (4, 4) and np.all(np.linalg.eigvalsh(e.covariance) > 0)
    # the velocity's covariance is the heading's across the velocity: v² σ_ψ²
    u = np.array([-np.sin(e.heading), np.cos(e.heading)])
    sp = float(np.hypot(*e.velocity))
    assert u @ e.covariance[2:4, 2:4] @ u == pytest.approx(sp**2 * e.heading_cov[0, 0], rel=1e-6)


def test_ctrv_starts_as_cv_and_a_cv_estimate_has_no_heading():
    R = 0.1**2 * np.eye(2)
    tr = TargetTracker(TargetFilterConfig(model="ctrv"))
    tr.update(Measurement(0.0, np.zeros(2), R, target_id=1))
    e = tr.estimate(1)
    assert not tr.tracks[1].kf.turning and e.heading is None and e.covariance.shape == (4, 4)
    tr2 = TargetTracker(TargetFilterConfig(model="cv"))
    tr2.update(Measurement(0.0, np.zeros(2), R, target_id=1))
    assert tr2.estimate(1).heading is None


def test_ctrv_reverses_heading_instead_of_negative_speed():
    # a target that comes to a stop and backs up: the speed stays ≥ 0, the heading flips
    R = 0.05**2 * np.eye(2)
    tr = TargetTracker(TargetFilterConfig(model="ctrv", accel_psd=1.0, speed_accel_psd=1.0, turn_accel_psd=1e-3))
    for k in range(400):
        t = k * DT
        x = 2.0 * t if t < 5.0 else 10.0 - 2.0 * (t - 5.0)
        tr.update(Measurement(t, np.array([x, 0.0]), R, target_id=1))
    e = tr.estimate(1)
    assert tr.tracks[1].kf.x[3] >= 0.0
    np.testing.assert_allclose(e.velocity, [-2.0, 0.0], atol=0.3)


def _straight_then_turn(cfg, seed, w=0.15, speed=2.0, sigma=0.1):
    """A car driving straight for 25 s, then turning at ``w`` rad/s for 10 s; positions with σ ``sigma`` at
    20 Hz. Returns the heading error of the estimated velocity's direction (°, signed) on the straight
    part (t in 10..25 s) and during the turn (t in 26..35 s), and the manoeuvre mode's probability there (IMM)."""
    rng = np.random.default_rng(seed)
    R = sigma**2 * np.eye(2)
    tr = TargetTracker(TargetFilterConfig(**cfg))
    p, psi, straight, turn, mu = np.zeros(2), 0.0, [], [], []
    for k in range(800):
        t = k * DT
        if k:  # moved along the previous period's heading
            p = p + speed * DT * np.array([np.cos(psi), np.sin(psi)])
        psi = w * min(max(t - 25.0, 0.0), 10.0)
        tr.update(Measurement(t, p + sigma * rng.standard_normal(2), R, target_id=1))
        v = tr.estimate(1).velocity
        err = np.degrees((np.arctan2(v[1], v[0]) - psi + np.pi) % (2 * np.pi) - np.pi)
        kf = tr.tracks[1].kf
        if 10.0 < t < 25.0:
            straight.append(err)
            mu.append((0, kf.mu[1]) if hasattr(kf, "mu") else (0, np.nan))
        elif 26.0 < t < 35.0:
            turn.append(err)
            mu.append((1, kf.mu[1]) if hasattr(kf, "mu") else (1, np.nan))
    return np.array(straight), np.array(turn), np.array(mu)


IMM = {"model": "imm", "accel_psd": 0.003, "imm_manoeuvre_accel_psd": 0.1}


def test_imm_follows_a_turn_with_less_lag_than_its_quiet_cv_and_straight_noise_close_to_it():
    cv = [_straight_then_turn({"model": "cv", "accel_psd": 0.003}, s) for s in range(3)]
    imm = [_straight_then_turn(IMM, s) for s in range(3)]
    fast = [_straight_then_turn({"model": "cv", "accel_psd": 0.1}, s) for s in range(3)]
    lag = {k: -np.mean([r[1].mean() for r in v]) for k, v in (("cv", cv), ("imm", imm), ("fast", fast))}
    noise = {k: np.mean([r[0].std() for r in v]) for k, v in (("cv", cv), ("imm", imm), ("fast", fast))}
    assert lag["cv"] > 5.0  # the quiet CV lags a 0.15 rad/s turn by several degrees ...
    assert lag["imm"] < 0.65 * lag["cv"], lag  # ... the IMM by much less
    assert noise["imm"] < 1.35 * noise["cv"], noise  # on the straight, about as smooth as the quiet CV
    assert noise["imm"] < 0.6 * noise["fast"], noise  # and far smoother than a CV of its manoeuvre noise


def test_imm_manoeuvre_probability_rises_in_the_turn():
    _, _, mu = _straight_then_turn(IMM, 0)
    assert mu[mu[:, 0] == 1, 1].mean() > 2.0 * mu[mu[:, 0] == 0, 1].mean()


def test_imm_with_equal_models_is_the_cv_filter():
    rng = np.random.default_rng(4)
    R = 0.2**2 * np.eye(2)
    a = TargetTracker(TargetFilterConfig(model="cv", accel_psd=0.02))
    b = TargetTracker(TargetFilterConfig(model="imm", accel_psd=0.02, imm_manoeuvre_accel_psd=0.02))
    for k in range(300):
        t = k * DT * (1.0 + 0.3 * (k % 3))  # uneven steps
        z = circle_truth(t)[0] + 0.2 * rng.standard_normal(2)
        a.update(Measurement(t, z, R, target_id=1))
        b.update(Measurement(t, z, R, target_id=1))
    ea, eb = a.estimate(1, t + 0.4), b.estimate(1, t + 0.4)
    np.testing.assert_allclose(eb.chi, ea.chi, atol=1e-9)
    np.testing.assert_allclose(eb.covariance, ea.covariance, atol=1e-9)


def test_imm_transition_is_a_markov_chain():
    from encircle.perception.target_filter import imm_transition

    P1, P2 = imm_transition(0.3, 10.0, 3.0), imm_transition(0.7, 10.0, 3.0)
    np.testing.assert_allclose(P1.sum(axis=1), 1.0)
    np.testing.assert_allclose(P1 @ P2, imm_transition(1.0, 10.0, 3.0), atol=1e-12)  # Chapman–Kolmogorov
    np.testing.assert_allclose(imm_transition(0.0, 10.0, 3.0), np.eye(2))
    pi = imm_transition(1e4, 10.0, 3.0)[0]
    np.testing.assert_allclose(pi, [10.0 / 13.0, 3.0 / 13.0])  # stationary: time shares of the sojourns
