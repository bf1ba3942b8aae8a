"""Frame sources (perception/frames.py): the contract every source passes, newest-frame-wins, the truth
guard, and the whole onboard chain (detector → localization → tracker → TARGET message) on a rendered
clip played as a video source and through OpenCV as a camera source."""

import csv
import time

import cv2
import numpy as np
import pytest
import yaml

from encircle.config.scenario import load_scenario
from encircle.geodesy import GeodeticOrigin, ned_to_geodetic
from encircle.perception.camera import CameraIntrinsics, CameraMount
from encircle.perception.frames import (
    CameraFrameSource,
    FrameSource,
    FrameSourceError,
    SyntheticFrameSource,
    TelemetryBuffer,
    TruthAccessError,
    VideoFrameSource,
    World,
    guard_truth,
)
from encircle.sim.targets import ConstantVelocity

ORG = GeodeticOrigin(39.0, 117.0, 0.0)
INTR = CameraIntrinsics.from_fov(640, 480, 70.0)
MOUNT = CameraMount(45.0)
FPS = 10.0
N_FRAMES = 12
SLOW = 4.0  # the camera-source copy of the clip plays 4x slower (clip_slow.avi)


def _car_at(t):
    return np.array([0.8 * t, 0.0, 0.0])


def _pose_at(t):
    return np.array([0.8 * t - 11.25, 0.0, -12.0]), np.deg2rad([1.0, -2.0, 0.0])


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """A rendered clip of a car driving north (video file + image folder), its telemetry and camera file."""
    from encircle.perception.render import SyntheticCamera, VehicleTarget

    d = tmp_path_factory.mktemp("clip")
    cam = SyntheticCamera(INTR, MOUNT, seed=5)
    (d / "frames").mkdir()
    vw = cv2.VideoWriter(str(d / "clip.avi"), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (640, 480))
    slow = cv2.VideoWriter(str(d / "clip_slow.avi"), cv2.VideoWriter_fourcc(*"MJPG"), FPS / SLOW, (640, 480))
    assert vw.isOpened() and slow.isOpened()
    times = np.arange(N_FRAMES) / FPS
    for t in times:
        pos, e = _pose_at(t)
        img = cam.render(
            pos, e, [VehicleTarget(position_ned=tuple(_car_at(t)), heading=0.0, target_id=0)], noise_seed=int(t * 10)
        ).image
        cv2.imwrite(str(d / "frames" / f"frame_{t:07.3f}.png"), img)
        vw.write(img)
        slow.write(img)
    vw.release()
    slow.release()
    tt = np.arange(-0.5, N_FRAMES / FPS + 0.5, 0.05)
    lla = ned_to_geodetic(np.array([_pose_at(t)[0] for t in tt]), ORG)
    with (d / "tel.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time_s", "lat_deg", "lon_deg", "alt_m", "roll_deg", "pitch_deg", "yaw_deg"])
        for t, g in zip(tt, lla):
            w.writerow([f"{t:.3f}", f"{g[0]:.10f}", f"{g[1]:.10f}", f"{g[2]:.4f}", 1.0, -2.0, 0.0])
    (d / "cam.yaml").write_text(yaml.safe_dump({"width": 640, "height": 480, "hfov_deg": 70.0, "tilt_deg": 45.0}))
    return d


def _synthetic(clip):
    tr = guard_truth([ConstantVelocity(np.array([0.0, 0.0]), np.array([0.8, 0.0]))])
    t0 = time.time()
    src = SyntheticFrameSource(World(tr, [[4.5, 1.8, 1.5]], [0], t0=t0), INTR, MOUNT, render=True)

    def feed(k):
        t = k / FPS
        src.observe(t0 + t, *_pose_at(t))

    return src, feed, t0


def _video(clip, kind, speed=1.0):
    kw = {"video": clip / "clip.avi"} if kind == "video" else {"frames": clip / "frames"}
    src = VideoFrameSource(clip / "tel.csv", clip / "cam.yaml", origin=ORG, speed=speed, **kw)
    t0 = time.time()
    src.start(t0)
    return src, (lambda k: None), t0


def _camera(clip, slow: float = 1.0):
    """The clip through OpenCV as a camera; ``slow``: the copy written at FPS / SLOW (the same frames, the
    world ``slow`` times slower: clip time = (capture time − t0) / slow)."""
    tel = TelemetryBuffer()
    t0 = time.time()
    for t in np.arange(-0.5, N_FRAMES / FPS + 1.0, 0.05):  # the agent's own telemetry, on its clock
        tel.push(t0 + t * slow, *_pose_at(t))
    src = CameraFrameSource(str(clip / ("clip.avi" if slow == 1.0 else "clip_slow.avi")), tel, INTR, MOUNT)
    return src, (lambda k: None), t0


SOURCES = ["synthetic", "video", "folder", "camera"]


def _make(kind, clip):
    if kind == "synthetic":
        return _synthetic(clip)
    if kind in ("video", "folder"):
        return _video(clip, kind)
    return _camera(clip)


@pytest.mark.parametrize("kind", SOURCES)
def test_contract(kind, clip):
    """Every source: a FrameSource; frames with increasing capture times, finite poses, images of the
    camera's size (or a world view); nothing twice; the newest frame wins; close is idempotent."""
    src, feed, t0 = _make(kind, clip)
    assert isinstance(src, FrameSource)
    got = []
    end = time.time() + 10.0
    k = 0
    while len(got) < 4 and time.time() < end:
        for _ in range(3):  # three frames before the grab: two of them are superseded
            feed(k)
            k += 1
        time.sleep(0.35)
        f = src.grab(time.time())
        if f is not None:
            got.append(f)
    assert len(got) >= 3, f"{kind}: {len(got)} frames"
    ts = [f.t_capture for f in got]
    assert all(b > a for a, b in zip(ts, ts[1:]))
    for f in got:
        assert np.all(np.isfinite(f.pose.pos_ned)) and np.all(np.isfinite(f.pose.euler)) and f.pose.height_agl_m > 0
        assert f.view is not None or f.image is not None
        if f.image is not None:
            assert f.image.shape == (INTR.height, INTR.width, 3) and f.image.dtype == np.uint8
    assert src.grab(time.time()) is None or kind == "camera"  # nothing new (a live camera may have one)
    s = src.stats
    assert s.dropped >= 2, s  # newest wins: superseded frames are counted, never queued
    assert s.delivered >= len(got)
    src.close()
    src.close()


def test_newest_wins_exactly_for_video_and_synthetic(clip):
    src, _, t0 = _video(clip, "video")
    f = src.grab(t0 + 0.35)  # frames 0..3 are due: the newest (3) comes, 0..2 are dropped
    assert f is not None and f.index == 3 and src.stats.dropped == 3
    assert f.t_capture == pytest.approx(t0 + 0.3)
    assert src.grab(t0 + 0.36) is None
    src.close()
    syn, feed, ts0 = _synthetic(clip)
    for k in range(5):
        feed(k)
    f = syn.grab(0.0)
    assert f is not None and f.t_capture == pytest.approx(ts0 + 4 / FPS)
    assert f.view is not None and np.allclose(f.view.target_centers_ned[0, :2], _car_at(4 / FPS)[:2])
    assert syn.stats.dropped == 4 and syn.stats.delivered == 1


def test_video_pose_matches_telemetry_and_bad_inputs(clip, tmp_path):
    src, _, t0 = _video(clip, "folder")
    f = src.grab(t0 + 0.55)
    assert f is not None
    pos, eul = _pose_at(0.5)
    assert np.allclose(f.pose.pos_ned, pos, atol=0.01) and np.allclose(f.pose.euler, eul, atol=1e-6)
    assert f.pose.height_agl_m == pytest.approx(12.0, abs=0.01)
    with pytest.raises(FrameSourceError, match="exactly one"):
        VideoFrameSource(clip / "tel.csv", clip / "cam.yaml")
    with pytest.raises(FrameSourceError, match="no such device or file"):
        CameraFrameSource(str(tmp_path / "nothing.avi"), TelemetryBuffer(), INTR, MOUNT)
    (tmp_path / "cam.yaml").write_text(yaml.safe_dump({"width": 320, "height": 240, "hfov_deg": 70.0}))
    v = VideoFrameSource(clip / "tel.csv", tmp_path / "cam.yaml", video=clip / "clip.avi", origin=ORG)
    v.start(0.0)
    with pytest.raises(FrameSourceError, match="640x480, the camera file says 320x240"):
        v.grab(1.0)


def test_camera_frames_without_telemetry_are_left_out(clip):
    src = CameraFrameSource(str(clip / "clip.avi"), TelemetryBuffer(), INTR, MOUNT)
    end = time.time() + 5
    while src.stats.captured < 2 and time.time() < end:
        time.sleep(0.05)
    assert src.grab(time.time()) is None and src.stats.no_pose == 1
    src.close()


def test_telemetry_buffer_interpolates_on_the_shortest_arc():
    b = TelemetryBuffer(max_gap_s=1.0)
    b.push(0.0, [0, 0, -10], [0, 0, np.pi - 0.1])
    b.push(1.0, [2, 0, -10], [0, 0, -np.pi + 0.1])
    p = b.at(0.5)
    assert p is not None and np.allclose(p.pos_ned, [1, 0, -10])
    assert abs(abs(p.euler[2]) - np.pi) < 1e-9
    assert b.at(-0.1) is None and b.at(1.05) is not None and b.at(1.5) is None


def test_truth_is_readable_only_by_the_synthetic_source():
    tr = guard_truth([ConstantVelocity(np.array([0.0, 0.0]), np.array([1.0, 0.0]))])
    with pytest.raises(TruthAccessError, match="test_frames"):
        tr[0].state(1.0)
    with pytest.raises(TruthAccessError):
        tr[0].heading(1.0)
    p, _ = World(tr, [[4.5, 1.8, 1.5]], [0]).targets_at(2.0)
    assert np.allclose(p[0], [2.0, 0.0, 0.0])


@pytest.mark.parametrize("kind", ["video", "camera"])
def test_onboard_chain_localizes_the_car(kind, clip):
    """The rendered clip through the video source (real time) or through OpenCV as a camera: YOLO
    (int8) → box fit → tracker → TARGET messages whose position is the car's, with a covariance."""
    from encircle.perception.yolo_onnx import default_model_path
    from encircle.swarm.recon import ReconPerception

    if not default_model_path().exists():
        pytest.skip("shipped YOLOv5s model missing")
    scn = load_scenario("paper-localize-track", {"perception.detector": "yolo"})
    speed = 0.25  # YOLO takes 0.1-0.4 s a frame on a loaded 2-core machine: play the clip slower
    src, _, t0 = _video(clip, "video", speed) if kind == "video" else _camera(clip, SLOW)
    sent = []
    rp = ReconPerception(scn, 0, src, sent.append, time.time, np.random.default_rng(0), detector="yolo")
    end = time.time() + 15
    while time.time() < end and not (getattr(src, "finished", False) and rp.step() == []):
        rp.step()
        time.sleep(0.01)
    src.close()
    # a track is published from its third detection: both sources play the clip slowly enough for three
    # frames at 0.4 s each (video at speed 0.25, the camera's copy at FPS / SLOW)
    assert rp.stats.frames >= 3 and len(sent) >= (3 if kind == "video" else 1), rp.summary()
    for m in sent:
        tc = (m.timestamp - t0) * (speed if kind == "video" else 1.0 / SLOW)  # time of validity on the clip's time base
        assert np.hypot(*(np.array(m.p_ned[:2]) - _car_at(tc)[:2])) < 1.0, (tc, m.p_ned)
        C = np.array(m.covariance())
        assert C[0, 0] > 0 and C[1, 1] > 0 and np.all(np.linalg.eigvalsh(C) > -1e-12)
    s = rp.summary()
    assert s["latency_p50_s"] is not None and s["latency_p50_s"] >= 0
