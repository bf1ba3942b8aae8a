"""The reconnaissance agent's onboard perception, and the target path of every agent that uses estimates.

A reconnaissance agent (``role: recon``) runs, at the detection rate (``perception.profile.detection.
rate_hz``; when detection is slower, as fast as it goes, always on the newest frame):

    frame source (perception/frames.py) ─▶ detector (camera_model on the synthetic source's view, or the
    YOLO ONNX model on the image) ─▶ localization of each detection from the frame's pose (Eqs. 37–41;
    box fit for image detections) with its first-order covariance ─▶ its own tracker (one Kalman filter
    per target, unlabelled measurements: nearest-neighbour gating, no ids from the truth) ─▶ one TARGET
    message per track updated by this frame: time of validity = the frame's capture time, position,
    velocity, the full 4×4 covariance of [p_n, p_e, v_n, v_e]; target id = the agent's own track id.

Achieved detection rate (frames processed per second) and capture→publish latency are logged
(:class:`ReconStats`, in the agent's summary and on the ground station).

Agents with ``targets="fused"`` (hunters, and the reconnaissance agents themselves for their own path)
never hold the target truth: their mission's target trajectories are :class:`EstimatedTrajectory`
objects reading a :class:`~encircle.perception.fusion.TrackFuser` fed by the TARGET messages; the
truth lives only in the synthetic frame source's :class:`~encircle.perception.frames.World`, guarded
(:func:`~encircle.perception.frames.guard_truth`: a read from anywhere else raises).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np

from encircle.comms.messages import TargetEstimateMessage
from encircle.config.scenario import ReconCircle, ReconFollow, Scenario
from encircle.perception.frames import Frame, FrameSource
from encircle.perception.fusion import HeadingEstimator, TrackFuser
from encircle.perception.localize import localization_covariance, localize_pixels_nan
from encircle.perception.settings import HeadingConfig
from encircle.perception.target_filter import Measurement, TargetTracker
from encircle.sim.mission import target_cues  # noqa: F401  (re-exported: the agents' cues)
from encircle.sim.targets import Trajectory
from encircle.swarm.recon_timing import CAMERA_MODEL_LATENCY_S, YOLO_LATENCY_S, latency_allowance  # noqa: F401

CLASS_NAMES = ("car", "truck", "bus")


def vehicle_class(size_lwh) -> int:
    """Car / truck / bus from the vehicle length (as the renderer and the simulator's loop)."""
    L = size_lwh[0]
    return 0 if L < 6.0 else (1 if L < 9.5 else 2)


class ReceptionWatch:
    """Loss by *silence*, prediction by *time of validity*: a designated target is lost when no estimate
    of its track has been received for ``lost_s`` (whatever the estimates' capture times), while each
    estimate is predicted from its capture time to the law's time; the fuser's own ``lost_after_s``
    (a limit on the capture-time age) is set to ``lost_s + latency_s``, the longest capture→reception
    latency the sources are expected to have. So a detector 1–2 s behind (YOLO on a loaded onboard
    computer) still feeds the law, predicted over its latency, and a source that falls silent (killed) is
    flagged ``lost_s`` after its last message arrived (docs/design.md §7). The silence allowed grows with
    the track's own pace: ``max(lost_s, k · median interval between its last receptions)`` (``k`` = 3, at
    most ``lost_s + latency_s``), so a track fed by one slow detector (0.4–1 Hz) is not lost between two of
    its frames while one fed at 20 Hz is flagged ``lost_s`` after its source went quiet.
    :meth:`fusion_config` makes the fuser's configuration."""

    def __init__(self, fuser: TrackFuser, lost_s: float, latency_s: float, k: float = 3.0):
        self.fuser, self.lost_s, self.latency_s, self.k = fuser, float(lost_s), float(latency_s), float(k)
        if abs(fuser.cfg.lost_after_s - (self.lost_s + self.latency_s)) > 1e-9:
            raise ValueError("the fuser's lost_after_s must be lost_s + latency_s (ReceptionWatch.fusion_config)")
        self.rx: dict[int, float] = {}  # fused track id -> clock time of its newest reception
        self._dt: dict[int, deque] = {}  # fused track id -> its last intervals between receptions

    def silence_s(self, tid: int) -> float:
        """How long track ``tid`` may be silent before it is lost (class docstring)."""
        d = self._dt.get(tid)
        if not d:
            return self.lost_s
        return min(max(self.lost_s, self.k * float(np.median(d))), self.lost_s + self.latency_s)

    @staticmethod
    def fusion_config(lost_s: float, latency_s: float, **kw):
        """A :class:`~encircle.perception.fusion.FusionConfig` whose capture-time limit is ``lost_s + latency_s``."""
        from encircle.perception.fusion import FusionConfig

        return FusionConfig(lost_after_s=float(lost_s) + float(latency_s), **kw)

    def add(self, e) -> int:
        """``fuser.add(e)`` (a :class:`~encircle.perception.fusion.SourceEstimate`), noting when it arrived."""
        tid = self.fuser.add(e)
        t = e.t_received if math.isfinite(e.t_received) else e.t
        last = self.rx.get(tid)
        if last is None or t > last:
            if last is not None and t - last > 1e-3:  # one frame's estimates arrive together: one interval
                self._dt.setdefault(tid, deque(maxlen=8)).append(t - last)
            self.rx[tid] = t
        return tid

    def _track(self, label: int):
        return next(((tid, tr) for tid, tr in self.fuser.tracks.items() if tr.label == label), (None, None))

    def target_state(self, label: int, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
        """:meth:`TrackFuser.target_state` with the silence rule: ``tracking`` only while an estimate of
        the track arrived within ``lost_s`` of t; else ``lost`` (the last estimate, at rest)."""
        p, v, a, status = self.fuser.target_state(label, t)
        if status != "tracking":
            return p, v, a, status
        tid, tr = self._track(label)
        if tid is not None and t - self.rx.get(tid, -math.inf) > self.silence_s(tid):
            z3 = np.zeros(3)
            return np.array([tr.last_x[0], tr.last_x[1], 0.0]), z3, z3.copy(), "lost"
        return p, v, a, status


#: accepted detections before a reconnaissance agent publishes a track (``ReconPerception.publish_min_updates``)
PUBLISH_MIN_UPDATES = 3
#: a reconnaissance agent on the YOLO path drops its own track after this long without a detection (the
#: scenario's ``perception.filter.loss_timeout_s``, 2 s, is 1-3 frames at the 0.5-1 Hz YOLO reaches on the
#: shared machine: every missed frame restarted the track under a new id, which the receivers must re-associate)
YOLO_TRACK_TIMEOUT_S = 6.0


#: the largest turn rate a reconnaissance agent sends (rad/s): the receivers' validators reject a TARGET
#: message above their ``max_target_turn_rate_rps`` (5 rad/s) as a whole, so a wild ψ̇ (a track's first
#: frames) must not cost the position estimate: the message then goes without its heading
SEND_MAX_TURN_RATE_RPS = 5.0


def _heading_payload(hs) -> tuple[float, float, float, float, float] | None:
    """``HeadingEstimator.state()`` as the TARGET message's heading field, or None (no heading yet, or one
    the receivers would reject: non-finite, |ψ̇| over :data:`SEND_MAX_TURN_RATE_RPS`, not a covariance)."""
    if hs is None:
        return None
    h, Ph = hs
    a, b, c = float(Ph[0, 0]), float(0.5 * (Ph[0, 1] + Ph[1, 0])), float(Ph[1, 1])
    out = (float(h[0]), float(h[1]), a, b, c)
    if not all(math.isfinite(x) for x in out) or abs(out[1]) > SEND_MAX_TURN_RATE_RPS:
        return None
    if a < 0.0 or c < 0.0 or b * b > a * c:
        return None
    return out


class EstimatedTrajectory(Trajectory):
    """A target as the agent knows it: the fused estimate of the track designated ``label``
    (:meth:`TrackFuser.target_state`), at mission time t (clock time ``t0 + t``). Before anything is
    known: the cue (the designated start position), at rest, status ``none``."""

    def __init__(
        self,
        fuser: TrackFuser,
        label: int,
        cue,
        clock_t0: Callable[[], float | None],
        heading: HeadingConfig | None = None,
        watch: ReceptionWatch | None = None,
    ):
        self.fuser, self.label, self._t0 = fuser, int(label), clock_t0
        self.watch = watch
        self.cue = np.array([cue[0], cue[1], 0.0], float)
        self.initial_heading = 0.0
        self.status = "none"
        self.heading_estimator = HeadingEstimator(heading)
        #: the agent flies by this target's heading (its own group's target, or the one a LOCK names);
        #: False: :meth:`heading` returns the last heading without running the filter — the formations of
        #: the other groups, which this agent computes but never flies, need no estimated heading, and each
        #: update costs a fusion of the track (the agent sets this every period, ``Agent._mark_targets``)
        self.active = True

    def heading(self, t: float, last: float | None = None) -> tuple[float, float]:
        """(ψ, ψ̇) of the target from its fused velocity and that velocity's covariance
        (:class:`~encircle.perception.fusion.HeadingEstimator`, the same estimator as the single-process
        loop's, sim/perception_loop.py); before any usable velocity: ``last`` (or 0), at rest. With
        ``perception.heading.source: message``: the headings the sources sent, fused and predicted to t
        (:meth:`~encircle.perception.fusion.TrackFuser.heading_for_label`), where any kept source sent one."""
        he = self.heading_estimator
        if not he.known and last is not None:
            he.psi = float(last)
        if not self.active:
            return float(he.psi), 0.0
        tc = (self._t0() or 0.0) + t
        f = self.fuser.for_label(self.label, tc)
        if f is None or f.lost or self.status == "lost":
            return he.update(t, None, None)
        psi, psi_dot = he.update(t, f.x[2:4], f.P[2:4, 2:4])
        if he.cfg.source == "message":  # the sources' own headings, fused and predicted to t
            hf = self.fuser.heading_for_label(self.label, tc, he.cfg.turn_accel_psd)
            if hf is not None:
                return float(hf[0][0]), float(hf[0][1])
        return psi, psi_dot

    def state(self, t: float):
        t0 = self._t0()
        src = self.watch if self.watch is not None else self.fuser
        p, v, a, status = src.target_state(self.label, (t0 or 0.0) + t)
        self.status = status
        if status == "none":
            return self.cue.copy(), np.zeros(3), np.zeros(3)
        return p, v, a


@dataclass
class ReconStats:
    frames: int = 0  # frames processed
    detections: int = 0
    localized: int = 0
    published: int = 0
    t_first: float = math.nan
    t_last: float = math.nan
    latency_s: list[float] = field(default_factory=list)  # capture -> publish, per processed frame
    process_s: list[float] = field(default_factory=list)  # detect + localize + filter, per frame

    def rate_hz(self) -> float | None:
        if self.frames < 2 or not self.t_last > self.t_first:
            return None
        return (self.frames - 1) / (self.t_last - self.t_first)

    def summary(self) -> dict:
        lat = np.array(self.latency_s) if self.latency_s else np.zeros(0)
        proc = np.array(self.process_s) if self.process_s else np.zeros(0)

        def q(a, p):
            return None if not len(a) else round(float(np.percentile(a, p)), 5)

        return {
            "frames": self.frames,
            "detections": self.detections,
            "localized": self.localized,
            "published": self.published,
            "detection_rate_hz": None if self.rate_hz() is None else round(float(self.rate_hz() or 0.0), 3),
            "latency_p50_s": q(lat, 50),
            "latency_p99_s": q(lat, 99),
            "latency_max_s": None if not len(lat) else round(float(lat.max()), 5),
            "process_p50_s": q(proc, 50),
            "process_p99_s": q(proc, 99),
        }


class ReconPerception:
    """Frame source → detector → localization → own tracker → TARGET messages (module docstring).

    ``publish(msg)`` sends one message; ``source_id`` is the agent's wire id; ``detector``:
    ``"camera_model"`` (needs frames with a ``view``: the synthetic source) or ``"yolo"``;
    ``yolo_threads``: onnxruntime's intra-op threads, without spinning (``None``: its default, one per core,
    spinning) — one, by default, on an onboard computer whose other cores fly the vehicle."""

    def __init__(
        self,
        scn: Scenario,
        source_id: int,
        source: FrameSource,
        publish: Callable[[TargetEstimateMessage], None],
        clock: Callable[[], float],
        rng: np.random.Generator,
        detector: str | None = None,
        yolo_model: str | None = None,
        yolo_threads: int | None = 1,
    ):
        if scn.perception is None:
            raise ValueError("reconnaissance agent: the scenario has no perception section")
        self.cfg = cfg = scn.perception
        self.id, self.source, self.publish, self.clock = int(source_id), source, publish, clock
        self.kind = detector or cfg.detector
        prof = cfg.profile
        self.detector: Any
        if self.kind == "camera_model":
            from encircle.perception.camera_detector import CameraModelDetector

            self.detector = CameraModelDetector(source.intrinsics, source.mount, prof.detection, rng, class_names=CLASS_NAMES)
        elif self.kind == "yolo":
            from encircle.perception.yolo_onnx import YoloOnnxDetector, default_model_path

            self.detector = YoloOnnxDetector(
                yolo_model or cfg.yolo.model or str(default_model_path()),
                conf_thres=cfg.yolo.conf_threshold,
                threads=yolo_threads,
            )
        else:
            raise ValueError(f"detector {self.kind!r}: camera_model | yolo")
        fcfg: dict[str, float] = {"auto_id_start": 0}
        if self.kind == "yolo":  # a frame every 1-2 s: the own tracks must outlive a few missed frames
            fcfg["loss_timeout_s"] = max(cfg.filter.loss_timeout_s, YOLO_TRACK_TIMEOUT_S)
        self.tracker = TargetTracker(cfg.filter.model_copy(update=fcfg))
        #: ``perception.heading.source: message``: one heading estimator per own track, run on the filter's
        #: velocity at every frame; its (ψ, ψ̇) and covariance ride in the TARGET messages
        self.send_heading = cfg.heading.source == "message"
        self.scn_heading = cfg.heading
        self._headings: dict[Any, HeadingEstimator] = {}
        from encircle.perception.boxfit import class_sizes

        #: class id → mean (L, W, H) of the scenario's designated targets of that class: the box fit's model
        #: size and the centre pixel's target height (the simulator's loop uses the same, sim/perception_loop.py)
        self.class_size = class_sizes([t.size_m for t in scn.targets], [vehicle_class(t.size_m) for t in scn.targets])
        self.class_height = {c: s[2] for c, s in self.class_size.items()}
        self.stats = ReconStats()
        #: a track is published from its n-th accepted detection on: a track of one detection (a car at
        #: the image edge) has no velocity yet (σ_v = the filter's 5 m/s), and with two its velocity is
        #: the difference of two detections that may be of two cars (measured: r1's one-detection track
        #: of V2 took a V1 detection 15 m away 1.5 s later, v = 9.9 m/s with σ_v 0.25, and became the
        #: receivers' V2 while r2's YOLO was slow)
        self.publish_min_updates = PUBLISH_MIN_UPDATES
        self.seq = 0
        self.raw: list[tuple[float, float, float]] = []  # (t_capture, n, e) of every localized detection
        self.published: list[tuple] = []  # (t, track, n, e, v_n, v_e, sigma_n, sigma_e)
        self.errors: dict[int, int] = {}

    def _update_headings(self, t: float, ests: dict) -> None:
        """The onboard heading of every own track from the filter's velocity at this frame (the estimator
        the single-process loop runs on its filter, perception/fusion.py ``HeadingEstimator``)."""
        assert self.scn_heading is not None
        for tid in [k for k in self._headings if k not in ests]:
            del self._headings[tid]  # the tracker dropped that track
        for tid, e in ests.items():
            he = self._headings.get(tid)
            if he is None:
                he = self._headings[tid] = HeadingEstimator(self.scn_heading)
            P = np.asarray(e.covariance)
            he.update(t, np.asarray(e.velocity, float)[:2], P[2:4, 2:4])

    def warm_up(self) -> None:
        """YOLO: one inference on a blank frame of the camera's size, so that the mission's first frame does
        not also pay for onnxruntime's first run (allocations, kernel selection: ~1 s measured)."""
        if self.kind == "yolo":
            intr = self.source.intrinsics
            self.detector.detect(np.full((intr.height, intr.width, 3), 114, np.uint8))

    # ------------------------------------------------------------------------------------------ one frame

    def step(self, now: float | None = None) -> list[TargetEstimateMessage]:
        """Process the newest frame (if any): returns the messages published."""
        now = self.clock() if now is None else now
        frame = self.source.grab(now)
        if frame is None:
            return []
        c0 = time.perf_counter()
        dets = self._detect(frame)
        st = self.stats
        st.frames += 1
        st.detections += len(dets)
        if math.isnan(st.t_first):
            st.t_first = now
        st.t_last = now
        t = frame.t_capture
        if dets:
            pts, cov = self._localize(frame, dets)
            for q in range(len(dets)):
                if not np.all(np.isfinite(pts[q, :2])):
                    continue
                C = cov[q] if np.all(np.isfinite(cov[q])) else np.eye(2) * 0.25
                self.tracker.add(Measurement(t, pts[q, :2].copy(), C + np.eye(2) * 1e-6, source_id=self.id, target_id=None))
                self.raw.append((t, float(pts[q, 0]), float(pts[q, 1])))
                st.localized += 1
        self.tracker.step(t)
        out = []
        ests = self.tracker.estimates(t)
        if self.send_heading:
            self._update_headings(t, ests)
        for tid, e in ests.items():
            if e.last_update_t < t - 1e-9:  # not seen in this frame: say nothing (the receivers' age grows)
                continue
            if e.n_updates < self.publish_min_updates:  # a track of one or two detections: not yet an estimate
                continue
            k_tr = int(tid)  # type: ignore[call-overload]  # the tracker's automatic ids are ints
            P = np.asarray(e.covariance)[:4, :4]
            P = 0.5 * (P + P.T)
            heading = _heading_payload(self._headings[tid].state() if tid in self._headings else None)
            msg = TargetEstimateMessage(
                self.id,
                k_tr % 0xFFFF,
                self._next_seq(),
                t,
                (float(e.position[0]), float(e.position[1]), 0.0),
                (float(e.velocity[0]), float(e.velocity[1]), 0.0),
                TargetEstimateMessage.pack_covariance(P),
                heading,
            )
            out.append(msg)
            self.published.append(
                (
                    t,
                    k_tr,
                    float(e.position[0]),
                    float(e.position[1]),
                    float(e.velocity[0]),
                    float(e.velocity[1]),
                    float(math.sqrt(P[0, 0])),
                    float(math.sqrt(P[1, 1])),
                )
            )
        st.process_s.append(time.perf_counter() - c0)
        for msg in out:
            self.publish(msg)
        st.published += len(out)
        st.latency_s.append(self.clock() - t)
        return out

    def _next_seq(self) -> int:
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        return self.seq

    def _detect(self, frame: Frame) -> list:
        if self.kind == "camera_model":
            if frame.view is None:
                raise ValueError(
                    f"{self.source.kind} frames carry no world view: the camera_model detector needs the synthetic source"
                )
            return self.detector.detect(frame.view)
        if frame.image is None:
            raise ValueError(f"{self.source.kind} frames carry no image: the yolo detector needs a rendered or real image")
        return self.detector.detect(frame.image)

    def _localize(self, frame: Frame, dets: list) -> tuple[np.ndarray, np.ndarray]:
        """Eqs. 37–41 from the frame's pose (box fit for image detections): points ``(D, 3)`` (NaN where
        invalid) and 2×2 horizontal covariances ``(D, 2, 2)``."""
        cfg, prof = self.cfg, self.cfg.profile
        intr, mount, pose = self.source.intrinsics, self.source.mount, frame.pose
        px = np.array([d.center_uv for d in dets], float)
        th = np.array([self.class_height.get(int(d.class_id), 1.5) for d in dets])
        D = len(dets)
        pts, reason = localize_pixels_nan(
            px,
            np.broadcast_to(pose.pos_ned, (D, 3)),
            np.broadcast_to(pose.euler, (D, 3)),
            intr,
            mount,
            target_height_m=th,
            iota_ht=cfg.iota_ht,
            height_agl_m=np.full(D, pose.height_agl_m),
        )
        for r in reason[~np.all(np.isfinite(pts), axis=1)]:
            self.errors[int(r)] = self.errors.get(int(r), 0) + 1
        if frame.image is not None and cfg.yolo.localize == "box_fit":
            from encircle.perception.boxfit import refine_by_box_fit

            ground_z = float(pose.pos_ned[2] + pose.height_agl_m)
            refine_by_box_fit(dets, pts, pose.pos_ned, pose.euler, intr, mount, ground_z, sizes=self.class_size)
        sig_att = np.deg2rad(np.asarray(prof.pose.attitude_sigma_deg, float))
        cov = np.full((D, 2, 2), np.nan)
        for h in np.unique(th):  # one (vectorized) Jacobian per target height, usually one class
            sel = th == h
            cov[sel] = localization_covariance(
                px[sel],
                pose.pos_ned,
                pose.euler,
                intr,
                mount,
                max(prof.detection.pixel_sigma_px, 0.5),
                sig_att,
                prof.pose.position_sigma_h_m,
                prof.pose.height_sigma_m,
                target_height_m=float(h),
                iota_ht=cfg.iota_ht,
            )
        return pts, cov

    def summary(self) -> dict:
        return {
            "detector": self.kind,
            "source": self.source.kind,
            **self.stats.summary(),
            "frames_source": self.source.stats.as_dict(),
            "localization_failures": {str(k): v for k, v in self.errors.items()},
        }


class ReconWorker:
    """Runs :meth:`ReconPerception.step` in its own thread at up to ``rate_hz`` (free-running agents),
    so that a slow detector never delays the agent's own 20 Hz control. It never takes more than
    ``max_duty`` of the time (after a frame that took p seconds it waits at least p·(1 − d)/d): the
    perception shares the interpreter with the control loop, and a detector slower than the frame rate
    must lower the detection rate, not starve the vehicle's control."""

    def __init__(self, perception: ReconPerception, rate_hz: float, max_duty: float = 0.5):
        self.p, self.period = perception, 1.0 / float(rate_hz)
        self.max_duty = float(max_duty)
        self.stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="recon", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        from encircle.procs import profile_path

        prof = None
        if (path := profile_path(f"recon-{self.p.id}")) is not None:  # ENCIRCLE_PROFILE: this thread's own profile
            import cProfile

            prof = cProfile.Profile(time.thread_time)
            prof.enable()
        try:
            self._loop()
        finally:
            if prof is not None and path is not None:
                prof.disable()
                prof.dump_stats(path)

    def _loop(self) -> None:
        nxt = self.p.clock()
        rest = (1.0 - self.max_duty) / self.max_duty
        try:
            while not self.stop.is_set():
                c0 = time.perf_counter()
                self.p.step()
                busy = time.perf_counter() - c0
                nxt += self.period
                wait = max(nxt - self.p.clock(), busy * rest, 0.002)
                if nxt < self.p.clock():
                    nxt = self.p.clock()
                self.stop.wait(wait)
        except BaseException as exc:  # surfaced by the agent's loop
            self.error = exc

    def close(self) -> None:
        self.stop.set()
        self._thread.join(timeout=5.0)


def recon_reference(
    scn: Scenario, index: int, t: float, est: tuple[np.ndarray, np.ndarray, str] | None, hold: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Where reconnaissance agent ``index`` flies at mission time t: ``(pos (3,), vel (3,))`` horizontal
    (the altitude is its set-point). hover: the start; circle: its circle; follow: stand off behind the
    estimate of its target along its fixed yaw (``est = (p, v, status)``; without one it holds ``hold``)."""
    a = scn.agents[index]
    path = a.path
    p, v = np.array(hold, float).copy(), np.zeros(3)
    if isinstance(path, ReconCircle):
        s = -1.0 if path.clockwise else 1.0
        w = -s * path.speed_mps / path.radius_m
        th0 = math.atan2(a.start_m[1] - path.center_m[1], a.start_m[0] - path.center_m[0])
        ang = th0 + w * t
        p[:2] = np.array(path.center_m) + path.radius_m * np.array([math.cos(ang), math.sin(ang)])
        v[:2] = path.radius_m * w * np.array([-math.sin(ang), math.cos(ang)])
    elif isinstance(path, ReconFollow) and est is not None and est[2] == "tracking":
        tgt = next(x for x in scn.targets if x.id == path.target)
        yaw = math.radians(a.yaw_deg)
        assert scn.perception is not None
        hc = a.altitude_m - 0.5 * tgt.size_m[2]
        d = (
            path.standoff_m
            if path.standoff_m is not None
            else hc / math.tan(math.radians(scn.perception.profile.camera.tilt_deg))
        )
        p[:2] = est[0][:2] - d * np.array([math.cos(yaw), math.sin(yaw)])
        v[:2] = est[1][:2]
    return p, v


# ------------------------------------------------------------------------------------------ evaluation


class DistributedPerception:
    """The evaluator's view of a distributed run's perception, for ``compute_metrics`` (Table 3): the
    same ``arrays()`` / ``recon`` / ``summary()`` as the simulator's loop, built from the agents' logs.

    The evaluator may read the truth (the agents never do): each raw localization of a reconnaissance
    agent is paired with the nearest true target at its capture time (within ``assoc_m``); the filtered
    estimate of target j at period k is the fused estimate the first hunter of j's group (lowest index
    with one) fed to its law."""

    def __init__(
        self, mission, logs: dict[int, dict], summaries: dict[int, dict], t0: float, t: np.ndarray, assoc_m: float = 5.0
    ):
        from encircle.sim.targets import TargetTruth

        m = mission
        self.recon = np.nonzero(~m.hunter)[0]
        self.log = SimpleNamespace(frames=[])  # no detection frames are kept in a distributed run
        M = len(m.targets)
        self._summaries = summaries
        raw = []
        for r, i in enumerate(self.recon):
            rows = logs.get(int(i), {}).get("recon_raw")
            if rows is None:
                continue
            for tc, n, e in np.asarray(rows).reshape(-1, 3):
                tm = float(tc - t0)
                tp = TargetTruth.at(m.targets, tm).p[:, :2]
                d = np.hypot(tp[:, 0] - n, tp[:, 1] - e)
                j = int(np.argmin(d))
                if d[j] <= assoc_m:
                    raw.append((tm, r, j, n, e, tp[j, 0], tp[j, 1]))
        self.raw = np.array(raw, float).reshape(-1, 7)
        K = len(t)
        self.t = np.asarray(t, float)
        self.est = np.full((K, M, 2), np.nan)
        self.est_v = np.full((K, M, 2), np.nan)
        self.est_h = np.full((K, M), np.nan)
        self.truth = np.zeros((K, M, 2))
        for k, tk in enumerate(self.t):
            self.truth[k] = TargetTruth.at(m.targets, float(tk)).p[:, :2]
        for j in range(M):
            hunters = [int(h) for h in np.nonzero(m.hunter & (m.target_of == j))[0] if "est" in logs.get(int(h), {})]
            for h in sorted(hunters, reverse=True):  # lowest index last: it wins where it has an estimate
                est = np.asarray(logs[h]["est"])[:K]
                ok = np.isfinite(est[:, 0])
                self.est[: len(est)][ok, j] = est[ok, :2]
                self.est_v[: len(est)][ok, j] = est[ok, 2:4]
                if "est_heading" in logs[h]:
                    hd = np.asarray(logs[h]["est_heading"])[: len(est)]
                    self.est_h[: len(hd)][ok[: len(hd)], j] = hd[ok[: len(hd)]]

    def arrays(self) -> dict:
        return {
            "raw": self.raw,
            "est_t": self.t,
            "est_pos": self.est,
            "est_vel": self.est_v,
            "est_heading": self.est_h,
            "true_pos": self.truth,
        }

    def summary(self) -> dict:
        return {"detector": "distributed", "recon_agents": self._summaries}


def attach_distributed_perception(res, agent_logs) -> None:
    """Where the agents' logs (``agent-<i>.npz`` / ``.json``) hold fused estimates, put a
    :class:`DistributedPerception` into ``res.extra["perception"]`` (so ``compute_metrics`` reports
    Table 3's localization errors per group)."""
    import json
    from pathlib import Path

    if agent_logs is None:
        return
    folder = Path(agent_logs)
    logs, summaries = {}, {}
    for i in range(res.mission.n):
        p = folder / f"agent-{i}.npz"
        if not p.exists():
            continue
        with np.load(p) as z:
            if "est" not in z.files:
                continue
            logs[i] = {k: z[k] for k in z.files if k in ("est", "est_status", "est_heading", "recon_raw", "recon_published")}
        js = folder / f"agent-{i}.json"
        if js.exists():
            s = json.loads(js.read_text())
            if "recon" in s:
                summaries[res.mission.ids[i]] = s["recon"]
    if not logs:
        return
    t0 = res.extra.get("header", {}).get("t0")
    if t0 is None:
        raise ValueError("the recording's header has no t0: cannot place the estimates on mission time")
    res.extra["perception"] = DistributedPerception(res.mission, logs, summaries, float(t0), res.log.t)
