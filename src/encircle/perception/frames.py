"""Frame sources of a reconnaissance agent: where its images (and the pose they were taken from) come from.

One interface, :class:`FrameSource`, three implementations:

* :class:`SyntheticFrameSource` — the simulated world seen from the agent's *own* simulated pose and
  camera: the agent posts its true pose every period (:meth:`SyntheticFrameSource.observe`); a frame is
  that pose, the targets' true state at that time (a :class:`~encircle.perception.camera_detector.CameraView`
  for the camera-model detector) and, when ``render`` is on, the rendered image (for YOLO). This is the
  **only** place a reconnaissance agent's process touches the target truth: it stands for the real world
  in front of the lens (:class:`World`). The pose it hands to the localizer is the *believed* one
  (telemetry with the scenario's pose errors, :class:`~encircle.perception.error_models.PoseErrorModel`).
* :class:`VideoFrameSource` — a video file or an image folder with a telemetry CSV and a camera YAML, the
  inputs of ``encircle locate`` (:mod:`encircle.perception.footage`), played in real time from the moment
  the source is started: frame i is "captured" at ``start + (t_i − t_0)``; its pose is the telemetry at
  ``t_i`` (interpolated), converted to NED about the agent's origin.
* :class:`CameraFrameSource` — a live camera through OpenCV ``VideoCapture`` (a device index such as
  ``"0"``, a file, an RTSP URL, or a GStreamer pipeline string, recognised by ``!``), read by a thread.
  Time stamps come from the capture (``CAP_PROP_POS_MSEC`` when the backend gives one, else the clock when
  ``read`` returned); the pose is the agent's own telemetry at that time, interpolated
  (:class:`TelemetryBuffer`). A file given as a camera is paced to real time by its time stamps.

Newest frame wins: every source keeps only the newest undelivered frame; a frame superseded before
:meth:`FrameSource.grab` took it is counted in ``stats.dropped`` — when detection is slower than the frame
rate, nothing queues up and the detector always works on the newest image.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from encircle.perception.camera import CameraIntrinsics, CameraMount
from encircle.perception.camera_detector import CameraView, target_centers_from_ground

__all__ = [
    "CameraFrameSource",
    "Frame",
    "FramePose",
    "FrameSource",
    "FrameSourceError",
    "FrameStats",
    "LatestSlot",
    "SyntheticFrameSource",
    "TelemetryBuffer",
    "TruthAccessError",
    "VideoFrameSource",
    "World",
    "guard_truth",
]


class FrameSourceError(ValueError):
    """A frame source cannot be opened or delivers frames that do not fit its camera (one-line message)."""


class TruthAccessError(RuntimeError):
    """Target truth was read outside the synthetic frame source."""


@dataclass(frozen=True)
class FramePose:
    """The pose the localizer uses for a frame: NED position (m), ZYX Euler (rad), height above ground (m)."""

    pos_ned: np.ndarray
    euler: np.ndarray
    height_agl_m: float


@dataclass(frozen=True)
class Frame:
    """One image with its capture time (clock seconds: the estimate's time of validity) and pose.

    ``image`` is BGR ``(H, W, 3)`` uint8, or ``None`` where the source makes none (synthetic source
    without rendering: the camera-model detector works on ``view``). ``view`` is set by the synthetic
    source only."""

    t_capture: float
    pose: FramePose
    image: np.ndarray | None = None
    view: CameraView | None = None
    index: int = 0
    name: str = ""


@dataclass
class FrameStats:
    captured: int = 0  # frames the source produced
    delivered: int = 0  # frames grab() returned
    dropped: int = 0  # frames superseded by a newer one before grab() took them (newest wins)
    no_pose: int = 0  # frames left out: no telemetry at their capture time

    def as_dict(self) -> dict:
        return {"captured": self.captured, "delivered": self.delivered, "dropped": self.dropped, "no_pose": self.no_pose}


@runtime_checkable
class FrameSource(Protocol):
    """Where a reconnaissance agent's frames come from (module docstring)."""

    kind: str
    intrinsics: CameraIntrinsics
    mount: CameraMount
    stats: FrameStats

    def grab(self, now: float) -> Frame | None:
        """The newest frame captured by clock time ``now`` and not returned before, or ``None``."""
        ...

    def close(self) -> None:
        """Release the device / files (idempotent)."""
        ...


class LatestSlot:
    """A one-place mailbox: ``put`` overwrites (the overwritten item counts as dropped), ``take`` empties."""

    def __init__(self, stats: FrameStats):
        self._lock = threading.Lock()
        self._item: Any = None
        self.stats = stats

    def put(self, item: Any) -> None:
        with self._lock:
            if self._item is not None:
                self.stats.dropped += 1
            self._item = item
            self.stats.captured += 1

    def take(self) -> Any:
        with self._lock:
            item, self._item = self._item, None
            return item


# ------------------------------------------------------------------------------------------ telemetry


class TelemetryBuffer:
    """The agent's own recent poses (clock time, NED position, ZYX Euler, height above ground), for
    pairing a camera frame with the pose at its capture time: linear interpolation (Euler angles on the
    shortest arc), at most ``max_extrapolate_s`` beyond the newest sample (held constant), ``None``
    outside that or before the first sample; a gap wider than ``max_gap_s`` between the neighbouring
    samples is ``None`` too."""

    def __init__(self, horizon_s: float = 10.0, max_gap_s: float = 0.5, max_extrapolate_s: float = 0.1):
        self.horizon_s, self.max_gap_s, self.max_extrapolate_s = float(horizon_s), float(max_gap_s), float(max_extrapolate_s)
        self._lock = threading.Lock()
        self._t: list[float] = []
        self._x: list[np.ndarray] = []  # (7,): n, e, d, roll, pitch, yaw, height

    def push(self, t: float, pos_ned, euler, height_agl_m: float | None = None) -> None:
        p = np.asarray(pos_ned, float).reshape(3)
        h = -p[2] if height_agl_m is None else float(height_agl_m)
        with self._lock:
            if self._t and t <= self._t[-1]:
                return
            self._t.append(float(t))
            self._x.append(np.concatenate([p, np.asarray(euler, float).reshape(3), [h]]))
            while self._t and self._t[0] < t - self.horizon_s:
                self._t.pop(0)
                self._x.pop(0)

    def at(self, t: float) -> FramePose | None:
        with self._lock:
            if not self._t or t < self._t[0] - 1e-9:
                return None
            if t >= self._t[-1]:
                if t - self._t[-1] > self.max_extrapolate_s:
                    return None
                x = self._x[-1]
            else:
                k = int(np.searchsorted(self._t, t, side="right"))
                t0, t1, x0, x1 = self._t[k - 1], self._t[k], self._x[k - 1], self._x[k]
                if t1 - t0 > self.max_gap_s:
                    return None
                w = (t - t0) / (t1 - t0)
                x = x0 + w * (x1 - x0)
                d = (x1[3:6] - x0[3:6] + np.pi) % (2 * np.pi) - np.pi
                x = x.copy()
                x[3:6] = x0[3:6] + w * d
        return FramePose(x[:3].copy(), x[3:6].copy(), float(x[6]))


# ------------------------------------------------------------------------------------------ synthetic


class _GuardedTrajectory:
    """A target trajectory that may be read only from this module (the synthetic frame source)."""

    def __init__(self, inner, owner: str):
        self._inner, self._owner = inner, owner
        self.initial_heading = inner.initial_heading

    def _check(self) -> None:
        caller = sys._getframe(2).f_globals.get("__name__", "?")
        if caller != __name__:
            raise TruthAccessError(f"{self._owner}: target truth read by {caller} (only the synthetic frame source may)")

    def state(self, t: float):
        self._check()
        return self._inner.state(t)

    def heading(self, t: float, last: float | None = None):
        self._check()
        return self._inner.heading(t, last)


def guard_truth(trajectories: Sequence, owner: str = "agent") -> list:
    """Wrap the true target trajectories so that reading them anywhere but here raises TruthAccessError."""
    return [_GuardedTrajectory(tr, owner) for tr in trajectories]


class World:
    """The simulated world in front of a reconnaissance camera: the true target trajectories (guarded),
    their sizes and classes, and the clock time of mission time 0 (``t0``)."""

    def __init__(self, trajectories: Sequence, sizes_m, classes, t0: float = 0.0, iota_ht: float = 0.5):
        self.trajectories = list(trajectories)
        self.sizes = np.asarray(sizes_m, float).reshape(-1, 3)
        self.classes = np.asarray(classes, int)
        self.t0 = float(t0)
        self.iota_ht = float(iota_ht)
        self._heading = [float(getattr(tr, "initial_heading", 0.0)) for tr in self.trajectories]

    def targets_at(self, t_clock: float) -> tuple[np.ndarray, np.ndarray]:
        """True ground positions ``(M, 3)`` and headings ``(M,)`` at clock time ``t_clock``."""
        t = t_clock - self.t0
        p = np.array([tr.state(t)[0] for tr in self.trajectories], float).reshape(-1, 3)
        for j, tr in enumerate(self.trajectories):
            self._heading[j] = float(tr.heading(t, self._heading[j])[0])
        return p, np.array(self._heading)

    def vehicles(self, p: np.ndarray, headings: np.ndarray) -> list:
        from encircle.perception.render import VehicleTarget

        return [
            VehicleTarget(
                position_ned=(float(q[0]), float(q[1]), 0.0),
                heading=float(h),
                length=float(s[0]),
                width=float(s[1]),
                height=float(s[2]),
                class_id=int(c),
                target_id=j,
            )
            for j, (q, h, s, c) in enumerate(zip(p, headings, self.sizes, self.classes))
        ]


class SyntheticFrameSource:
    """Frames of the simulated world from the agent's own pose (module docstring).

    ``pose_errors``: a :class:`~encircle.perception.error_models.PoseErrorModel` for one agent (the
    believed pose the localizer gets); ``None`` = the true pose. ``render``: also render the image
    (:class:`~encircle.perception.render.SyntheticCamera`, seeded by ``render_seed``)."""

    kind = "synthetic"

    def __init__(
        self,
        world: World,
        intrinsics: CameraIntrinsics,
        mount: CameraMount,
        pose_errors=None,
        render: bool = False,
        render_seed: int = 0,
    ):
        self.world, self.intrinsics, self.mount = world, intrinsics, mount
        self.pose_errors = pose_errors
        self.stats = FrameStats()
        self._slot = LatestSlot(self.stats)
        self._cam = None
        self._k = 0
        if render:
            from encircle.perception.render import SyntheticCamera

            self._cam = SyntheticCamera(intrinsics, mount, seed=int(render_seed))

    def observe(self, t: float, pos_ned, euler) -> None:
        """The camera's true pose at clock time ``t`` (posted by the agent every period)."""
        self._slot.put((float(t), np.asarray(pos_ned, float).reshape(3).copy(), np.asarray(euler, float).reshape(3).copy()))

    def grab(self, now: float) -> Frame | None:
        item = self._slot.take()
        if item is None:
            return None
        t, pos, eul = item
        p, headings = self.world.targets_at(t)
        w = self.world
        centres = target_centers_from_ground(p, w.sizes[:, 2], w.iota_ht)
        view = CameraView(pos, eul, centres, w.sizes, np.arange(len(p)), headings, w.classes, t)
        if self.pose_errors is not None:
            b = self.pose_errors.believe(t - w.t0, pos, eul)
            pose = FramePose(b.pos_ned[0].copy(), b.euler[0].copy(), float(np.asarray(b.height_agl_m).reshape(-1)[0]))
        else:
            pose = FramePose(pos, eul, float(-pos[2]))
        image = None
        if self._cam is not None:
            image = self._cam.render(pos, eul, w.vehicles(p, headings), noise_seed=int(t * 1000) % (2**31)).image
        self._k += 1
        self.stats.delivered += 1
        return Frame(t, pose, image, view, self._k - 1, f"synthetic_{self._k - 1:06d}")

    def close(self) -> None:
        self._cam = None


# ------------------------------------------------------------------------------------------ video


class VideoFrameSource:
    """A video file or image folder + telemetry CSV + camera YAML (``encircle locate``'s inputs), played
    in real time from ``start(t)`` (module docstring). ``origin``: the NED origin poses are expressed in
    (default: the first telemetry fix at ``ground_alt_m``)."""

    kind = "video"

    def __init__(
        self,
        telemetry: str | Path,
        camera: str | Path,
        *,
        video: str | Path | None = None,
        frames: str | Path | None = None,
        fps: float | None = None,
        origin=None,
        ground_alt_m: float = 0.0,
        max_gap_s: float = 0.5,
        speed: float = 1.0,
    ):
        from encircle.geodesy import GeodeticOrigin, geodetic_to_ned
        from encircle.perception import footage as F

        if (video is None) == (frames is None):
            raise FrameSourceError("video source: give exactly one of a video file or a frames folder")
        if not speed > 0:
            raise FrameSourceError(f"video source: speed must be > 0, got {speed}")
        try:
            cam = F.load_camera(Path(camera))
            tel = F.load_telemetry(Path(telemetry))
            notes: list[str] = []
            src = (
                F._video_source(Path(video), fps, 0.0, notes.append)
                if video is not None
                else F._frames_source(Path(frames), fps, 0.0)  # type: ignore[arg-type]
            )
            times = np.asarray(src.times, float)
            if video is not None or fps:  # timed by order: align the clip with the telemetry's start
                times = times + tel.t[0]
            lla, eul = tel.at(times, max_gap_s, src.label, src.names)
        except F.LocateError as exc:
            raise FrameSourceError(str(exc)) from exc
        org = origin or GeodeticOrigin(float(tel.lla[0, 0]), float(tel.lla[0, 1]), float(ground_alt_m))
        ground_z = float(geodetic_to_ned(np.array([org.lat0_deg, org.lon0_deg, ground_alt_m]), org)[2])
        self.label = src.label
        self.intrinsics, self.mount = cam.intrinsics(), cam.mount()
        self.target_height_m, self.iota_ht = cam.target_height_m, cam.iota_ht
        self.names = list(src.names)
        self.times = times
        self.pos = geodetic_to_ned(lla, org)
        self.euler = np.asarray(eul, float)
        self.height = ground_z - self.pos[:, 2]
        self.speed = float(speed)
        self.stats = FrameStats()
        self._images = src.images
        self._next = 0  # index of the next frame to read
        self._start: float | None = None
        self.notes = notes

    def start(self, t: float) -> None:
        """Clock time at which the first frame is captured."""
        self._start = float(t)

    @property
    def finished(self) -> bool:
        return self._next >= len(self.times)

    def capture_time(self, i: int) -> float:
        if self._start is None:
            raise RuntimeError("video source: start(t) before grab()")
        return self._start + (self.times[i] - self.times[0]) / self.speed

    def grab(self, now: float) -> Frame | None:
        if self._start is None:
            self.start(now)
        last = None
        while self._next < len(self.times) and self.capture_time(self._next) <= now + 1e-9:
            idx, img, _ = next(self._images, (self._next, None, "end"))
            self._next += 1
            if img is None:
                continue
            self.stats.captured += 1
            if last is not None:
                self.stats.dropped += 1
            last = (idx, img)
        if last is None:
            return None
        i, img = last
        H, W = img.shape[:2]
        if (W, H) != (self.intrinsics.width, self.intrinsics.height):
            raise FrameSourceError(
                f"{self.label}: frame {self.names[i]} is {W}x{H}, the camera file says {self.intrinsics.width}x{self.intrinsics.height}"
            )
        self.stats.delivered += 1
        pose = FramePose(self.pos[i].copy(), self.euler[i].copy(), float(self.height[i]))
        return Frame(self.capture_time(i), pose, img, None, i, self.names[i])

    def close(self) -> None:
        close = getattr(self._images, "close", None)
        if close is not None:
            close()
        self._next = len(self.times)


# ------------------------------------------------------------------------------------------ camera


def open_capture(spec: str):
    """``cv2.VideoCapture`` for a device index (``"0"``), a file, an RTSP URL or a GStreamer pipeline
    (a string with ``!``); :class:`FrameSourceError` when it does not open."""
    import cv2

    s = str(spec).strip()
    if s.isdigit():
        cap = cv2.VideoCapture(int(s))
    elif "!" in s:
        cap = cv2.VideoCapture(s, cv2.CAP_GSTREAMER)
    else:
        if "://" not in s and not Path(s).exists():
            raise FrameSourceError(f"camera {s!r}: no such device or file")
        cap = cv2.VideoCapture(s)
    if not cap.isOpened():
        cap.release()
        raise FrameSourceError(f"camera {s!r}: OpenCV cannot open it (device busy or missing, unsupported stream or pipeline)")
    return cap


@dataclass
class _CaptureThread:
    cap: Any
    slot: LatestSlot
    clock: Callable[[], float]
    paced: bool
    stop: threading.Event = field(default_factory=threading.Event)
    ended: threading.Event = field(default_factory=threading.Event)
    error: str | None = None

    def run(self) -> None:
        import cv2

        t_open = self.clock()
        last_t = -math.inf
        try:
            while not self.stop.is_set():
                ok, img = self.cap.read()
                t_read = self.clock()
                if not ok or img is None:
                    break
                ms = float(self.cap.get(cv2.CAP_PROP_POS_MSEC) or 0.0)
                t = t_open + ms / 1e3 if (self.paced and ms > 0) else t_read
                if self.paced and t > t_read:
                    self.stop.wait(t - t_read)
                if t <= last_t:
                    t = last_t + 1e-6
                last_t = t
                self.slot.put((t, img))
        except Exception as exc:  # pragma: no cover - driver failures
            self.error = f"{type(exc).__name__}: {exc}"
        finally:
            self.ended.set()


class CameraFrameSource:
    """A live camera via OpenCV (module docstring). ``telemetry``: the agent's own poses; ``paced``: play
    a file source at the rate of its time stamps (a live device is paced by itself)."""

    kind = "camera"

    def __init__(
        self,
        spec: str,
        telemetry: TelemetryBuffer,
        intrinsics: CameraIntrinsics,
        mount: CameraMount,
        clock: Callable[[], float] = time.time,
        paced: bool | None = None,
    ):
        self.spec = str(spec)
        self.intrinsics, self.mount, self.telemetry, self.clock = intrinsics, mount, telemetry, clock
        self.stats = FrameStats()
        self._slot = LatestSlot(self.stats)
        cap = open_capture(self.spec)
        is_file = not self.spec.isdigit() and "!" not in self.spec and "://" not in self.spec
        self._worker = _CaptureThread(cap, self._slot, clock, is_file if paced is None else bool(paced))
        self._thread = threading.Thread(target=self._worker.run, name=f"camera-{self.spec}", daemon=True)
        self._thread.start()
        self._k = 0

    @property
    def finished(self) -> bool:
        """The capture ended (end of a file, or the device went away)."""
        return self._worker.ended.is_set()

    def grab(self, now: float) -> Frame | None:
        item = self._slot.take()
        if item is None:
            return None
        t, img = item
        H, W = img.shape[:2]
        if (W, H) != (self.intrinsics.width, self.intrinsics.height):
            raise FrameSourceError(
                f"camera {self.spec!r}: frames are {W}x{H}, the camera profile says {self.intrinsics.width}x{self.intrinsics.height}"
            )
        pose = self.telemetry.at(t)
        if pose is None:
            self.stats.no_pose += 1
            return None
        self.stats.delivered += 1
        self._k += 1
        return Frame(t, pose, img, None, self._k - 1, f"camera_{self._k - 1:06d}")

    def close(self) -> None:
        self._worker.stop.set()
        self._thread.join(timeout=2.0)
        self._worker.cap.release()
