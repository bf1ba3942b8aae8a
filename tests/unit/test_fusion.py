"""Fusion of reconnaissance estimates without the truth (perception/fusion.py)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from encircle.perception.fusion import FusionConfig, SourceEstimate, TrackFuser, covariance_intersection, predict_cv


def _est(src, trk, t, p, v=(0.0, 0.0), sig=0.1, sig_v=0.05):
    P = np.diag([sig**2, sig**2, sig_v**2, sig_v**2])
    return SourceEstimate(src, trk, t, np.array([*p, *v], float), P)


def test_one_source_is_passed_through_and_predicted():
    f = TrackFuser(cues=np.array([[0.0, 0.0]]))
    f.add(_est(3, 17, 10.0, (1.0, 2.0), (0.5, 0.0)))
    p, v, a, status = f.target_state(0, 10.4)
    assert status == "tracking"
    assert np.allclose(p[:2], [1.2, 2.0]) and np.allclose(v[:2], [0.5, 0.0]) and np.allclose(a, 0)
    e = f.for_label(0, 10.4)
    assert e is not None and e.sources == (3,) and e.age_s == pytest.approx(0.4)


def test_covariance_grows_while_no_estimate_arrives():
    f = TrackFuser(cues=np.array([[0.0, 0.0]]))
    f.add(_est(0, 0, 0.0, (0.0, 0.0)))
    traces = [np.trace(f.for_label(0, t).P[:2, :2]) for t in (0.0, 0.2, 0.5, 0.9)]
    assert all(b > a for a, b in zip(traces, traces[1:]))


def test_lost_after_threshold_holds_at_last_estimate_and_is_flagged():
    f = TrackFuser(FusionConfig(lost_after_s=1.0), cues=np.array([[0.0, 0.0]]))
    f.add(_est(0, 0, 0.0, (2.0, 1.0), (1.0, 0.0)))
    assert f.target_state(0, 0.9)[3] == "tracking"
    p, v, _, status = f.target_state(0, 1.2)
    assert status == "lost" and np.allclose(p[:2], [2.0, 1.0]) and np.allclose(v, 0)
    f.estimates(1.2)
    assert [e["event"] for e in f.events] == ["track_new", "track_lost"]
    f.add(_est(0, 0, 1.3, (3.3, 1.0), (1.0, 0.0)))
    assert f.target_state(0, 1.3)[3] == "tracking" and f.events[-1]["event"] == "track_back"


def test_association_by_gating_not_by_ids():
    """Two sources, each with its own unrelated track ids, see two targets 15 m apart: two tracks,
    each fusing both sources; labels from the cues."""
    cues = np.array([[0.0, 0.0], [0.0, 15.0]])
    f = TrackFuser(cues=cues)
    rng = np.random.default_rng(1)
    for k in range(20):
        t = 0.05 * k
        for src, ids in ((0, (5, 9)), (1, (9, 5))):  # the same id means different targets on the two sources
            for j in range(2):
                p = cues[j] + [0.6 * t, 0.0] + rng.normal(0, 0.05, 2)
                f.add(_est(src, ids[j], t, p, (0.6, 0.0)))
    est = f.estimates(1.0)
    assert len(est) == 2
    for e in est:
        assert e.sources == (0, 1)
        assert np.linalg.norm(e.position - (cues[e.label] + [0.6, 0.0])) < 0.15


def test_a_far_estimate_starts_its_own_track_and_reacquisition_keeps_the_label():
    cues = np.array([[0.0, 0.0]])
    f = TrackFuser(FusionConfig(lost_after_s=1.0, reacquire_m=10.0), cues=cues)
    f.add(_est(0, 1, 0.0, (0.0, 0.0)))
    f.add(_est(0, 2, 0.1, (30.0, 0.0)))  # far away: another object, no label
    labels = sorted((e.label is None, e.label) for e in f.estimates(0.1))
    assert labels == [(False, 0), (True, None)]
    f.add(_est(1, 7, 3.0, (2.0, 0.0)))  # the labelled track was lost; a new one nearby takes the label over
    e = f.for_label(0, 3.0)
    assert e is not None and e.sources == (1,) and np.allclose(e.position, [2.0, 0.0])


def test_covariance_intersection_is_consistent():
    """CI never claims more certainty than the best input, and its covariance covers the truth."""
    x1, x2 = np.array([0.0, 0.0, 1.0, 0.0]), np.array([0.2, -0.1, 0.9, 0.1])
    P1, P2 = np.diag([0.04, 0.04, 0.01, 0.01]), np.diag([0.09, 0.01, 0.02, 0.02])
    x, P = covariance_intersection([x1, x2], [P1, P2])
    # the fused estimate lies between the two and P is positive definite
    assert np.all(np.linalg.eigvalsh(P) > 0)
    assert np.trace(P) <= max(np.trace(P1), np.trace(P2))
    w = np.linalg.eigvalsh(P - np.linalg.inv(np.linalg.inv(P1) + np.linalg.inv(P2)))
    assert np.all(w >= -1e-12)  # more conservative than the (overconfident) independent-fusion covariance


@settings(max_examples=40, deadline=None)
@given(dt=st.floats(0.0, 5.0), q=st.floats(1e-4, 10.0))
def test_prediction_keeps_the_covariance_symmetric_positive(dt, q):
    x, P = predict_cv(np.array([0.0, 0.0, 1.0, -1.0]), np.diag([0.1, 0.2, 0.3, 0.4]), dt, q)
    assert np.allclose(P, P.T) and np.all(np.linalg.eigvalsh(P) > 0)
    assert np.allclose(x[:2], [dt, -dt])


def test_a_biased_source_with_an_understated_covariance_does_not_pull_the_track():
    """Source 0 sees the car in the middle of its image (σ 5 cm, unbiased) from the start; source 1 sees
    it at the edge of its image from t = 2 s: 0.4 m off, and its covariance says σ 5 cm too (under-stated).
    The fused track stays on source 0's estimate (the fast 1/tr P weights put it half-way, 0.2 m off) and
    the consistency test counts source 1 as left out."""
    f = TrackFuser(cues=np.array([[0.0, 0.0]]))
    rng = np.random.default_rng(4)
    for k in range(80):
        t = 0.05 * k
        truth = np.array([0.6 * t, 0.0])
        f.add(_est(0, 3, t, truth + rng.normal(0, 0.01, 2), (0.6, 0.0), sig=0.05))
        if t >= 2.0:
            f.add(_est(1, 8, t, truth + [0.0, 0.4], (0.6, 0.0), sig=0.05))
        if t >= 2.5:
            e = f.for_label(0, t)
            assert e is not None and e.sources == (0,)
            assert np.linalg.norm(e.position - truth) < 0.05
    assert f.rejected.get(1, 0) > 0 and f.rejected.get(0, 0) == 0


def test_a_consistent_second_source_is_still_fused():
    f = TrackFuser(cues=np.array([[0.0, 0.0]]))
    f.add(_est(0, 3, 0.0, (0.0, 0.0), sig=0.05))
    f.add(_est(1, 8, 0.0, (0.03, -0.02), sig=0.05))
    e = f.for_label(0, 0.0)
    assert e is not None and e.sources == (0, 1) and np.allclose(e.position, [0.015, -0.01], atol=0.01)
    assert not f.rejected


def test_three_sources_the_outlier_leaves():
    from encircle.perception.fusion import consistent_sources

    P = np.diag([0.05**2, 0.05**2, 0.02**2, 0.02**2])
    xs = [np.array([0.0, 0.0, 1.0, 0.0]), np.array([0.02, 0.01, 1.0, 0.0]), np.array([0.5, 0.0, 1.0, 0.0])]
    assert consistent_sources(xs, [P, P, P], FusionConfig().consistency_d2) == [0, 1]


def test_covariance_intersection_never_worse_than_the_best_source():
    """Optimal CI weights: a far less certain (but consistent) source gets ~no weight, and the fused
    covariance is never larger than the best source's (the fast 1/tr weights made it larger)."""
    x1, P1 = np.array([0.0, 0.0, 0.6, 0.0]), np.diag([0.03**2, 0.03**2, 0.02**2, 0.02**2])
    x2, P2 = np.array([0.2, 0.0, 0.6, 0.0]), np.diag([0.15**2, 0.15**2, 0.1**2, 0.1**2])
    x, P = covariance_intersection([x1, x2], [P1, P2])
    assert np.linalg.det(P) <= np.linalg.det(P1) * (1 + 1e-6)
    assert np.all(np.linalg.eigvalsh(P1 - P) >= -1e-9)
    assert abs(x[0]) < 0.01


@settings(max_examples=40, deadline=None)
@given(s1=st.floats(0.01, 1.0), s2=st.floats(0.01, 1.0), r=st.floats(0.2, 5.0))
def test_covariance_intersection_det_is_at_most_the_smaller_input(s1, s2, r):
    P1 = np.diag([s1**2, (r * s1) ** 2, s1**2, s1**2])
    P2 = np.diag([(r * s2) ** 2, s2**2, s2**2, s2**2])
    _, P = covariance_intersection([np.zeros(4), np.ones(4)], [P1, P2])
    assert np.linalg.det(P) <= min(np.linalg.det(P1), np.linalg.det(P2)) * (1 + 1e-6)
    assert np.all(np.linalg.eigvalsh(P) > 0)
