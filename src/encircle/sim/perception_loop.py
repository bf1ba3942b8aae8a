"""The reconnaissance loop in the simulator (docs/design.md §3.6–3.7; paper Section 3.3).

Every control period, for each reconnaissance quadrotor:

    true pose + true targets ─▶ detector (camera-model, or render → YOLOv5s)
        ─▶ believed pose (attitude / position / height noise, latency)
        ─▶ localize each detection's centre pixel (Eqs. 37–41, ray–plane intersection)
        ─▶ measurement with its first-order covariance ─▶ per-target Kalman filter (fusing every
           reconnaissance quadrotor that sees the target, gated)

and the hunters' χ is the filtered estimate predicted to the current time; the formations behind a target
turn by the heading estimated from that estimate's velocity (:class:`~encircle.perception.fusion.
HeadingEstimator`, the distributed hunters' estimator), never by the true heading. Reconnaissance quadrotors
fly their own paths: hover, circle, or *follow* a target (stand off behind its estimate along their
fixed yaw so it stays in the middle of the image).

Data association: the camera-model detector labels detections with the true target (perfect
association, the simulator's oracle); YOLOv5s detections are labelled with the target whose true centre
projects within ``association_px`` (else unlabelled → the tracker's nearest-neighbour gate).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from encircle.config.scenario import ReconCircle, ReconFollow, Scenario
from encircle.perception.camera import project_points
from encircle.perception.camera_detector import CameraModelDetector, CameraView, target_centers_from_ground
from encircle.perception.error_models import PoseErrorModel
from encircle.perception.fusion import HeadingEstimator, confident_acceleration
from encircle.perception.localize import localization_covariance, localize_pixels_nan
from encircle.perception.target_filter import Measurement, TargetTracker

CLASS_OF_SIZE = {"car": 0, "truck": 1, "bus": 2}


def vehicle_class(size_lwh) -> int:
    """Car / truck / bus from the vehicle length (used by the renderer and as the detector class)."""
    L = size_lwh[0]
    return 0 if L < 6.0 else (1 if L < 9.5 else 2)


@dataclass
class PerceptionLog:
    raw: list = field(default_factory=list)  # rows (t, recon index, target index, est n, est e, true n, true e)
    est_t: list = field(default_factory=list)
    est_pos: list = field(default_factory=list)  # (M, 2) NaN when no confirmed track
    est_vel: list = field(default_factory=list)
    est_heading: list = field(default_factory=list)  # (M,) the estimated headings the formations turned by
    true_pos: list = field(default_factory=list)
    frames: list = field(default_factory=list)  # (t, recon id, image BGR, detections, localized points)
    errors: dict = field(default_factory=dict)
    box_fits: int = 0  # image detections localized by the box fit (perception.yolo.localize = box_fit)


class PerceptionLoop:
    def __init__(self, scn: Scenario, mission, rng: np.random.Generator):
        self.scn = scn
        self.m = mission
        if scn.perception is None:
            raise ValueError("PerceptionLoop: the scenario has no perception section")
        self.cfg = scn.perception
        prof = self.cfg.profile
        self.intr = prof.camera.intrinsics()
        self.mount = prof.camera.mount()
        self.recon = np.nonzero(mission.roles == "recon")[0]
        self.recon_cfg = [scn.agents[i] for i in self.recon]
        self.n_t = len(mission.targets)
        self.sizes = np.array([t.size_m for t in scn.targets], dtype=float)
        self.classes = np.array([vehicle_class(s) for s in self.sizes])
        from encircle.perception.boxfit import class_sizes

        self.class_size = class_sizes(self.sizes, self.classes)  # the box fit's model sizes (swarm/recon.py: the same)
        self.tracker = TargetTracker(self.cfg.filter)
        # the target headings the formations behind the targets turn by: from the estimates only (the
        # distributed hunters' estimator and rule, swarm/recon.py EstimatedTrajectory; before any usable
        # velocity 0, as theirs); the operator's designation (the scenario's start positions) stands in
        # for a target never seen, for the slot assignment
        self.heading = [HeadingEstimator(self.cfg.heading) for _ in range(self.n_t)]
        self.est_psi, self.est_psi_dot = np.zeros(self.n_t), np.zeros(self.n_t)
        from encircle.sim.mission import target_cues

        cues = target_cues(scn)
        self.est_target_p = np.zeros((self.n_t, 3))
        self.est_target_p[:, :2] = cues
        self.detectors = [
            CameraModelDetector(
                self.intr,
                self.mount,
                prof.detection,
                np.random.default_rng(rng.integers(2**63)),
                class_names=("car", "truck", "bus"),
            )
            for _ in self.recon
        ]
        self.pose_err = PoseErrorModel(prof.pose, len(self.recon), np.random.default_rng(rng.integers(2**63)))
        self.period = scn.control.period_s
        self.det_every = max(1, int(round(1.0 / (prof.detection.rate_hz * self.period))))
        lat = prof.pose.latency_s
        self.lag_periods = int(round(abs(lat) / self.period))
        self.history: list = []  # recent (t, pos, euler, target states) for latency
        self.log = PerceptionLog()
        self.ref_hold = mission.start_pos.copy()
        self.tan_tilt = np.tan(np.deg2rad(prof.camera.tilt_deg))
        self._yolo = None
        self._cam = None
        if self.cfg.detector == "yolo":
            self._init_yolo(rng)
        self._saved_frames = 0

    # ------------------------------------------------------------------ YOLO path
    def _init_yolo(self, rng):
        from encircle.perception.render import SyntheticCamera
        from encircle.perception.yolo_onnx import YoloOnnxDetector, default_model_path

        path = self.cfg.yolo.model or str(default_model_path())
        self._yolo = YoloOnnxDetector(path, conf_thres=self.cfg.yolo.conf_threshold)
        self._cam = SyntheticCamera(self.intr, self.mount, seed=int(self.scn.seed))
        src = self.cfg.yolo.sources
        self._yolo_src = {i for i, a in zip(self.recon, self.recon_cfg) if src is None or a.id in src}

    def _yolo_detect(self, t, pos, euler, tp, headings):
        res = self._cam.render(pos, euler, self._vehicles(tp, headings), noise_seed=int(t * 1000) % (2**31))
        dets = self._yolo.detect(res.image)
        centres = target_centers_from_ground(tp, self.sizes[:, 2], 0.5)
        px, depth = project_points(centres, pos, euler, self.intr, self.mount)
        labelled = []
        for d in dets:
            uv = np.array(d.center_uv)
            dist = np.linalg.norm(px - uv, axis=1)
            dist[~(depth > 0)] = np.inf
            j = int(np.argmin(dist)) if len(dist) else -1
            tid = j if j >= 0 and dist[j] <= self.cfg.yolo.association_px else None
            labelled.append((d, tid))
        return labelled, res.image

    # ------------------------------------------------------------------ per period
    def step(self, k: int, t: float, state, tstates, headings):
        """Run detection/localization/filtering; returns (chi_p, chi_v, chi_a (N,3), have (N,) bool,
        ref_pos (N,3), ref_vel (N,3))."""
        tp = np.array([s[0] for s in tstates])
        self.history.append((t, state.pos[self.recon].copy(), state.euler[self.recon].copy(), tp.copy(), np.array(headings)))
        if len(self.history) > self.lag_periods + 2:
            self.history.pop(0)
        if k % self.det_every == 0:
            self._detect_and_localize(k, t)
        self.tracker.step(t)
        est = self.tracker.estimates(t)
        have_t = np.zeros(self.n_t, dtype=bool)
        ep = np.full((self.n_t, 3), np.nan)
        ev = np.zeros((self.n_t, 3))
        ea = np.zeros((self.n_t, 3))
        for j in range(self.n_t):
            e = est.get(j)
            if e is not None and e.confirmed:
                have_t[j] = True
                ep[j, :2] = e.position
                ep[j, 2] = 0.0
                ev[j, :2] = e.velocity
                if e.acceleration is not None:  # CA filter: only the part it is sure of (fed forward)
                    ea[j, :2] = confident_acceleration(e.acceleration, e.covariance[4:6, 4:6])
                self.est_psi[j], self.est_psi_dot[j] = self.heading[j].update(t, e.velocity, e.covariance[2:4, 2:4])
                self.est_target_p[j, :2] = e.position
            else:
                self.est_psi[j], self.est_psi_dot[j] = self.heading[j].update(t, None, None)
        self.log.est_t.append(t)
        self.log.est_pos.append(ep[:, :2].copy())
        self.log.est_vel.append(ev[:, :2].copy())
        self.log.est_heading.append(np.where(have_t, self.est_psi, np.nan))
        self.log.true_pos.append(tp[:, :2].copy())
        tgt = np.where(self.m.target_of >= 0, self.m.target_of, 0)
        chi_p = np.where(have_t[tgt][:, None], ep[tgt], tp[tgt])
        chi_v = np.where(have_t[tgt][:, None], ev[tgt], 0.0)
        chi_a = np.where(have_t[tgt][:, None], ea[tgt], 0.0)
        have = have_t[tgt] & (self.m.target_of >= 0)
        ref_p, ref_v = self._recon_refs(t, state, ep, ev, have_t)
        return chi_p, chi_v, chi_a, have, ref_p, ref_v

    def _recon_refs(self, t, state, ep, ev, have_t):
        ref_p = self.ref_hold.copy()
        ref_v = np.zeros_like(ref_p)
        for i, a in zip(self.recon, self.recon_cfg):
            path = a.path
            if isinstance(path, ReconCircle):
                s = -1.0 if path.clockwise else 1.0
                w = -s * path.speed_mps / path.radius_m
                th0 = np.arctan2(a.start_m[1] - path.center_m[1], a.start_m[0] - path.center_m[0])
                ang = th0 + w * t
                ref_p[i, :2] = np.array(path.center_m) + path.radius_m * np.array([np.cos(ang), np.sin(ang)])
                ref_v[i, :2] = path.radius_m * w * np.array([-np.sin(ang), np.cos(ang)])
            elif isinstance(path, ReconFollow):
                j = self.m.target_ids.index(path.target)
                if have_t[j]:
                    yaw = np.deg2rad(a.yaw_deg)
                    hc = a.altitude_m - 0.5 * self.sizes[j, 2]
                    d = path.standoff_m if path.standoff_m is not None else hc / self.tan_tilt
                    ref_p[i, :2] = ep[j, :2] - d * np.array([np.cos(yaw), np.sin(yaw)])
                    ref_v[i, :2] = ev[j, :2]
                    self.ref_hold[i, :2] = ref_p[i, :2]
        return ref_p, ref_v

    def _detect_and_localize(self, k: int, t: float):
        """Every reconnaissance agent: detect in the image taken ``lag`` periods ago (telemetry is the
        current pose, believed with its errors), localize each detection, feed the tracker, keep frames.
        A YOLO source detects only every ``perception.yolo.every_n`` periods (k a multiple of it, the
        distributed agent's rule, ``swarm/agent.py`` ``recon_step``)."""
        t_img, pos_img, eul_img, tp_img, head_img = self.history[max(0, len(self.history) - 1 - self.lag_periods)]
        _, pos_tel, eul_tel, _, _ = self.history[-1]
        believed = self.pose_err.believe(t_img, pos_tel, eul_tel)
        centres = target_centers_from_ground(tp_img, self.sizes[:, 2], self.cfg.iota_ht)
        for r, i in enumerate(self.recon):
            image = None
            if self._yolo is not None and i in self._yolo_src:
                if k % self.cfg.yolo.every_n:
                    continue
                labelled, image = self._yolo_detect(t_img, pos_img[r], eul_img[r], tp_img, head_img)
            else:
                view = CameraView(pos_img[r], eul_img[r], centres, self.sizes, np.arange(self.n_t), head_img, self.classes, t_img)
                labelled = [(d, d.target_id) for d in self.detectors[r].detect(view)]
            if not labelled:
                continue
            pts, reason, cov = self._localize_detections(labelled, believed, r, box_fit=image is not None)
            self._feed_tracker(t_img, int(i), r, labelled, pts, reason, cov, tp_img)
            want = (
                self._saved_frames < self.cfg.frames_to_save and self._want_frame(t) and r == self._saved_frames % len(self.recon)
            )
            if image is None and want:
                image = self._render_for_log(t_img, pos_img[r], eul_img[r], tp_img, head_img)
            if image is not None and want:
                self.log.frames.append((t_img, self.m.ids[i], image, [d for d, _ in labelled], pts.copy()))
                self._saved_frames += 1

    def _localize_detections(self, labelled, believed, r: int, box_fit: bool):
        """Eqs. 37–41 for agent r's detections from its believed pose (refined by the box fit for image
        detections when configured): points ``(D, 3)`` (NaN where invalid), reasons ``(D,)`` and the 2×2
        horizontal covariances ``(D, 2, 2)``."""
        prof = self.cfg.profile
        px = np.array([d.center_uv for d, _ in labelled])
        th = np.array([self.sizes[tid, 2] if tid is not None else 1.5 for _, tid in labelled])
        pts, reason = localize_pixels_nan(
            px,
            np.broadcast_to(believed.pos_ned[r], px.shape[:1] + (3,)),
            np.broadcast_to(believed.euler[r], px.shape[:1] + (3,)),
            self.intr,
            self.mount,
            target_height_m=th,
            iota_ht=self.cfg.iota_ht,
            height_agl_m=np.broadcast_to(believed.height_agl_m[r], px.shape[:1]),
        )
        if box_fit and self.cfg.yolo.localize == "box_fit":
            self._refine_by_box_fit(labelled, pts, believed, r)
        sig_att = np.deg2rad(np.asarray(prof.pose.attitude_sigma_deg, dtype=float))
        cov = np.concatenate(
            [
                localization_covariance(
                    px[q : q + 1],
                    believed.pos_ned[r],
                    believed.euler[r],
                    self.intr,
                    self.mount,
                    max(prof.detection.pixel_sigma_px, 0.5),
                    sig_att,
                    prof.pose.position_sigma_h_m,
                    prof.pose.height_sigma_m,
                    target_height_m=float(th[q]),
                    iota_ht=self.cfg.iota_ht,
                )
                for q in range(len(px))
            ]
        )
        return pts, reason, cov

    def _feed_tracker(self, t_img, source: int, r: int, labelled, pts, reason, cov, tp_img) -> None:
        """Valid localizations become tracker measurements (a non-finite covariance falls back to 0.5 m σ);
        failures are counted by reason; the raw errors against the truth are logged."""
        for q, (_d, tid) in enumerate(labelled):
            if not np.all(np.isfinite(pts[q])):
                self.log.errors[int(reason[q])] = self.log.errors.get(int(reason[q]), 0) + 1
                continue
            C = cov[q] if np.all(np.isfinite(cov[q])) else np.eye(2) * 0.25
            C = C + np.eye(2) * 1e-6
            self.tracker.add(Measurement(t_img, pts[q, :2].copy(), C, source_id=source, target_id=tid))
            if tid is not None:
                self.log.raw.append((t_img, r, tid, pts[q, 0], pts[q, 1], tp_img[tid, 0], tp_img[tid, 1]))

    def _refine_by_box_fit(self, labelled, pts, believed, r):
        """Box-fit localization of image detections (:func:`encircle.perception.boxfit.refine_by_box_fit`)."""
        from encircle.perception.boxfit import refine_by_box_fit

        ground_z = float(believed.pos_ned[r, 2] + believed.height_agl_m[r])
        done = refine_by_box_fit(
            [d for d, _ in labelled],
            pts,
            believed.pos_ned[r],
            believed.euler[r],
            self.intr,
            self.mount,
            ground_z,
            sizes=self.class_size,
        )
        self.log.box_fits += int(done.sum())

    def _want_frame(self, t: float) -> bool:
        # spread the saved frames over the run
        step = self.scn.duration_s / max(self.cfg.frames_to_save, 1)
        return t >= self._saved_frames * step + 1.0

    def _render_for_log(self, t, pos, euler, tp, headings):
        try:
            from encircle.perception.render import SyntheticCamera
        except Exception:  # pragma: no cover - renderer unavailable
            return None
        if self._cam is None:
            self._cam = SyntheticCamera(self.intr, self.mount, seed=int(self.scn.seed))
        return self._cam.render(pos, euler, self._vehicles(tp, headings), noise_seed=1).image

    def _vehicles(self, tp, headings):
        """The true targets as renderer vehicles (ground footprint centre, heading, size, class)."""
        from encircle.perception.render import VehicleTarget

        return [
            VehicleTarget(
                position_ned=(float(p[0]), float(p[1]), 0.0),
                heading=float(h),
                length=float(s[0]),
                width=float(s[1]),
                height=float(s[2]),
                class_id=int(c),
                target_id=j,
            )
            for j, (p, h, s, c) in enumerate(zip(tp, headings, self.sizes, self.classes))
        ]

    # ------------------------------------------------------------------ results
    def arrays(self) -> dict:
        raw = np.array(self.log.raw, dtype=float).reshape(-1, 7)
        return {
            "raw": raw,
            "est_t": np.array(self.log.est_t),
            "est_pos": np.array(self.log.est_pos),
            "est_vel": np.array(self.log.est_vel),
            "est_heading": np.array(self.log.est_heading).reshape(-1, self.n_t),
            "true_pos": np.array(self.log.true_pos),
        }

    def summary(self) -> dict:
        stats = {k: 0 for k in ("frames", "visible", "missed", "detected", "false_alarms")}
        for d in self.detectors:
            for k in stats:
                stats[k] += d.stats.get(k, 0)
        return {
            "detector": self.cfg.detector,
            "detections": stats,
            "localization_failures": {str(k): v for k, v in self.log.errors.items()},
            "tracker": {
                k: {str(a): b for a, b in v.items()} if isinstance(v, dict) else v for k, v in self.tracker.counters().items()
            },
        }
