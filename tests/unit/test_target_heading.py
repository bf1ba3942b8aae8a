"""The optional heading of a TARGET message (comms/messages.py, comms/validate.py) and its fusion by the
receivers (perception/fusion.py ``TrackFuser.heading_for_label``, swarm/recon.py ``EstimatedTrajectory``)
with ``perception.heading.source: message`` (docs/swarm.md "TARGET heading")."""

from __future__ import annotations

import math
import struct
import zlib

import numpy as np
import pytest

from encircle.comms import DecodeError, MessageValidator, Reason, TargetEstimateMessage, decode, encode, topic_for
from encircle.comms.messages import SIZES, MsgType
from encircle.perception.fusion import HeadingEstimator, SourceEstimate, TrackFuser
from encircle.perception.settings import HeadingConfig
from encircle.swarm.recon import EstimatedTrajectory

NOW = 1_700_000_000.0
COV = TargetEstimateMessage.pack_covariance([[0.01, 0, 0, 0], [0, 0.01, 0, 0], [0, 0, 0.001, 0], [0, 0, 0, 0.001]])
GOOD_HEADING = (0.3, 0.02, 1e-3, 1e-5, 1e-4)


def _target(heading=GOOD_HEADING, dt=-0.05):
    return TargetEstimateMessage(3, 1, 0, NOW + dt, (20.0, -4.0, 0.0), (0.6, 0.1, 0.0), COV, heading)


def test_heading_round_trip_and_layout():
    m = _target()
    data = encode(m)
    assert len(data) == SIZES[MsgType.TARGET] + 40 == 190
    assert struct.unpack_from("<5d", data, 16 + 130) == GOOD_HEADING
    assert struct.unpack_from("<I", data, 186)[0] == zlib.crc32(data[:186])
    back = decode(data)
    assert back == m and back.heading == GOOD_HEADING
    assert back.heading_covariance() == [[1e-3, 1e-5], [1e-5, 1e-4]]
    plain = decode(encode(_target(heading=None)))  # without: the 150-byte message, unchanged
    assert plain.heading is None and plain.heading_covariance() is None
    assert len(encode(_target(heading=None))) == 150


def test_heading_of_wrong_size_is_refused_by_encode():
    with pytest.raises(ValueError, match="5 values"):
        encode(_target(heading=(0.1, 0.0, 1e-3)))


def _reframe(data: bytes, body: bytes) -> bytes:
    raw = data[:-4][:16] + body
    return raw + struct.pack("<I", zlib.crc32(raw))


def test_decode_rejects_a_non_finite_heading_and_a_partial_tail():
    data = encode(_target())
    body = bytearray(data[16:-4])
    struct.pack_into("<d", body, 130, math.nan)  # ψ
    with pytest.raises(DecodeError) as e:
        decode(_reframe(data, bytes(body)))
    assert e.value.reason == "non_finite"
    with pytest.raises(DecodeError) as e:  # 24 of the 40 bytes: neither size
        decode(_reframe(data, bytes(body[:154])))
    assert e.value.reason == "wrong_length"


def _validator():
    return MessageValidator("s1", clock=lambda: NOW, max_range_m=5000.0)


def _send(v, m):
    return v.validate(topic_for("s1", m), encode(m))


def test_validator_accepts_a_good_heading():
    v = _validator()
    r = _send(v, _target())
    assert r.ok and r.message.heading == GOOD_HEADING


@pytest.mark.parametrize(
    "heading",
    [
        (3.3, 0.0, 1e-3, 0.0, 1e-4),  # |ψ| > π
        (-3.2, 0.0, 1e-3, 0.0, 1e-4),
        (0.1, 7.0, 1e-3, 0.0, 1e-4),  # turn rate over the 5 rad/s allowed
        (0.1, 0.0, -1e-3, 0.0, 1e-4),  # negative variance
        (0.1, 0.0, 1e-3, 0.0, -1e-4),
        (0.1, 0.0, 1e-3, 1e-3, 1e-4),  # |cov| > sqrt(var ψ var ψ̇): not a covariance
    ],
)
def test_validator_rejects_a_bad_heading(heading):
    v = _validator()
    r = _send(v, _target(heading=heading))
    assert not r.ok and r.reason == Reason.OUT_OF_RANGE, r


def _src(src, t, psi, rate, var=1e-3, p=(0.0, 0.0), trk=0):
    v = 0.6 * np.array([math.cos(psi), math.sin(psi)])
    P = np.diag([0.01, 0.01, 1e-3, 1e-3])
    return SourceEstimate(src, trk, t, np.array([*p, *v]), P, t, np.array([psi, rate]), np.diag([var, 1e-5]))


def test_one_source_heading_is_predicted_at_its_rate():
    f = TrackFuser(cues=np.zeros((1, 2)))
    f.add(_src(1, 10.0, 0.5, 0.04))
    h, P = f.heading_for_label(0, 10.5, 2e-3)
    assert h[0] == pytest.approx(0.5 + 0.04 * 0.5) and h[1] == pytest.approx(0.04)
    assert P[0, 0] > 1e-3  # grown by the prediction
    assert f.heading_for_label(0, 10.0 + f.cfg.lost_after_s + 0.1, 2e-3) is None  # lost: no heading
    g = TrackFuser(cues=np.zeros((1, 2)))
    e = _src(1, 10.0, 0.5, 0.04)
    g.add(SourceEstimate(e.source, e.source_track, e.t, e.x, e.P, e.t_received))  # sent without a heading
    assert g.heading_for_label(0, 10.0, 2e-3) is None


def test_two_sources_fuse_across_the_wrap():
    f = TrackFuser(cues=np.zeros((1, 2)))
    f.add(_src(1, 10.0, math.pi - 0.02, 0.0))
    f.add(_src(2, 10.0, -math.pi + 0.02, 0.0))  # 0.04 rad apart across ±π, not 2π − 0.04
    h, P = f.heading_for_label(0, 10.0, 2e-3)
    assert abs(abs(h[0]) - math.pi) < 0.021
    assert P[0, 0] <= 1e-3 + 1e-12  # covariance intersection: never worse than the best source


def test_message_heading_removes_the_latency_lag_of_the_velocity_heading():
    """A car turning at a constant rate, its estimates arriving 0.3 s after capture: the receiver's
    heading from the source's heading (predicted by ψ̇ to the law's time) has no lag; the heading re-derived
    from the fused velocity (the old and default behaviour) lags by about ψ̇ · 0.3 s."""
    w, lat, T = 0.1, 0.3, 0.05
    errs = {}
    for source in ("velocity", "message"):
        cfg = HeadingConfig(source=source)
        fuser = TrackFuser(cues=np.zeros((1, 2)))
        onboard = HeadingEstimator(cfg)
        traj = EstimatedTrajectory(fuser, 0, (0.0, 0.0), lambda: 0.0, cfg)
        e = []
        for k in range(400):
            t = k * T
            tc = t - lat  # the capture time of the newest estimate that has arrived by t
            if tc >= 0.0:
                psi_c = w * tc
                v = 0.6 * np.array([math.cos(psi_c), math.sin(psi_c)])
                Pv = np.eye(2) * 1e-4
                onboard.update(tc, v, Pv)
                h, Ph = onboard.state()
                x = np.array([0.0, 0.0, *v])
                fuser.add(SourceEstimate(1, 0, tc, x, np.diag([0.01, 0.01, 1e-4, 1e-4]), t, h, Ph))
            traj.state(t)
            psi, _ = traj.heading(t)
            if t >= 10.0:
                e.append((psi - w * t + math.pi) % (2 * math.pi) - math.pi)
        errs[source] = float(np.mean(e))
    assert errs["velocity"] == pytest.approx(-w * lat, abs=0.01)
    assert abs(errs["message"]) < 0.003


def test_recon_sends_no_heading_the_receivers_would_reject():
    """A wild turn rate (a track's first frames) or a broken covariance: the message goes without its
    heading instead of being rejected as a whole (its position and velocity still count)."""
    from encircle.swarm.recon import _heading_payload

    good = (np.array([0.2, 0.01]), np.array([[1e-3, 1e-5], [1e-5, 1e-4]]))
    assert _heading_payload(good) == pytest.approx((0.2, 0.01, 1e-3, 1e-5, 1e-4))
    assert _heading_payload(None) is None
    assert _heading_payload((np.array([0.2, 6.0]), good[1])) is None
    assert _heading_payload((np.array([math.nan, 0.0]), good[1])) is None
    assert _heading_payload((good[0], np.array([[1e-3, 1e-2], [1e-2, 1e-4]]))) is None
    v = _validator()
    assert _send(v, _target(heading=_heading_payload(good))).ok
