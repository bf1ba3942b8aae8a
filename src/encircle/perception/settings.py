"""Settings of the reconnaissance loop, as pydantic models: the localization error profile (camera,
detector errors, pose errors) and the target filter/tracker.

They are pure configuration with no heavy imports, so the scenario files' validation
(:mod:`encircle.config.scenario`) uses them without loading the perception code;
:mod:`encircle.perception.error_models` and :mod:`encircle.perception.target_filter` re-export them. All
fields are SI except those named ``_deg`` / ``_px``; every float is finite and bounded (the ranges are in
the descriptions).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

Px = Annotated[float, Field(ge=0.0, le=1e5)]
Deg180 = Annotated[float, Field(ge=-180.0, le=180.0)]
Sigma180 = Annotated[float, Field(ge=0.0, le=180.0)]
LeverArm = Annotated[float, Field(ge=-100.0, le=100.0)]
DistCoeff = Annotated[float, Field(ge=-1e6, le=1e6)]
MAX_RATE_HZ = 1e4
MAX_TIME_S = 1e6


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class CameraProfile(_Model):
    """The reconnaissance camera."""

    width: int = Field(640, ge=1, le=16384, description="image width in pixels (1..16384)")
    height: int = Field(480, ge=1, le=16384, description="image height in pixels (1..16384)")
    hfov_deg: float = Field(70.0, gt=0.0, lt=180.0, description="horizontal field of view, degrees (0 < x < 180)")
    tilt_deg: float = Field(45.0, ge=-90.0, le=90.0, description="optical axis pitched down from body forward (-90..90°)")
    lever_arm_m: tuple[LeverArm, LeverArm, LeverArm] = Field(
        (0.0, 0.0, 0.0), description="camera centre in body FRD, metres (paper: zero; each within ±100 m)"
    )
    dist: tuple[DistCoeff, ...] = Field(
        (), max_length=14, description="OpenCV distortion coefficients (at most 14, each within ±1e6); empty = none"
    )

    def intrinsics(self):
        """The pinhole intrinsics (:class:`encircle.perception.camera.CameraIntrinsics`) of this camera."""
        from encircle.perception.camera import CameraIntrinsics

        base = CameraIntrinsics.from_fov(self.width, self.height, self.hfov_deg)
        return CameraIntrinsics(base.fx, base.fy, base.cx, base.cy, base.width, base.height, tuple(self.dist))

    def mount(self):
        """The camera mount (:class:`encircle.perception.camera.CameraMount`): tilt and lever arm."""
        from encircle.perception.camera import CameraMount

        return CameraMount(tilt_deg=self.tilt_deg, lever_arm_m=tuple(self.lever_arm_m))


class DetectionNoise(_Model):
    """Errors of the (camera-model) detector, per frame."""

    pixel_sigma_px: float = Field(2.0, ge=0.0, le=1e4, description="std. dev. of the box-centre pixel, per axis (0..1e4 px)")
    miss_probability: float = Field(0.05, ge=0.0, le=1.0, description="probability a visible target is missed (0..1)")
    false_alarm_rate: float = Field(
        0.0, ge=0.0, le=1e3, description="mean number of false detections per frame (Poisson, 0..1000), uniform over the image"
    )
    rate_hz: float = Field(20.0, gt=0.0, le=MAX_RATE_HZ, description="detection (frame) rate (0 < x ≤ 1e4 Hz)")
    min_box_px: float = Field(
        2.0,
        ge=0.0,
        le=1e5,
        description="a target whose projected box is smaller than this (either side, 0..1e5 px) is not detected",
    )
    false_alarm_box_px: tuple[Px, Px] = Field(
        (10.0, 60.0), description="side length range (uniform) of false-alarm boxes, pixels (each 0..1e5)"
    )


class PoseNoise(_Model):
    """Errors in the pose the localizer believes (the telemetry paired with an image)."""

    attitude_sigma_deg: tuple[Sigma180, Sigma180, Sigma180] = Field(
        (0.3, 0.3, 0.3), description="white attitude noise std. dev. per axis (roll, pitch, yaw), per frame (each 0..180°)"
    )
    attitude_bias_deg: tuple[Deg180, Deg180, Deg180] = Field(
        (0.0, 0.0, 0.0), description="constant attitude bias (roll, pitch, yaw; each within ±180°)"
    )
    position_sigma_h_m: float = Field(
        0.02, ge=0.0, le=1e3, description="horizontal position noise std. dev. per axis (0..1000 m)"
    )
    position_sigma_v_m: float = Field(0.03, ge=0.0, le=1e3, description="vertical position noise std. dev. (0..1000 m)")
    position_update_hz: float | None = Field(
        None,
        gt=0.0,
        le=MAX_RATE_HZ,
        description="position error is resampled at this rate (0 < x ≤ 1e4 Hz) and held in between (sample-and-hold); "
        "None = resampled every frame",
    )
    height_sigma_m: float = Field(
        0.05, ge=0.0, le=1e3, description="height-above-ground error std. dev. (Eq. 40 depth; 0..1000 m)"
    )
    height_bias_m: float = Field(0.0, ge=-1e3, le=1e3, description="constant height-above-ground bias (within ±1000 m)")
    latency_s: float = Field(
        0.0,
        ge=-60.0,
        le=60.0,
        description="telemetry paired with an image taken at t is the pose at t + latency_s (within ±60 s; positive: "
        "the image is older than the telemetry, as when detection takes time)",
    )


class LocalizationNoiseProfile(_Model):
    """A complete error profile for reconnaissance: camera, detector errors, pose errors."""

    camera: CameraProfile = Field(default_factory=CameraProfile)
    detection: DetectionNoise = Field(default_factory=DetectionNoise)
    pose: PoseNoise = Field(default_factory=PoseNoise)

    @classmethod
    def noiseless(cls, camera: CameraProfile | None = None) -> LocalizationNoiseProfile:
        """Every error source off (for tests and ideal-localization runs)."""
        return cls(
            camera=camera or CameraProfile(),
            detection=DetectionNoise(pixel_sigma_px=0.0, miss_probability=0.0, false_alarm_rate=0.0),
            pose=PoseNoise(
                attitude_sigma_deg=(0.0, 0.0, 0.0),
                position_sigma_h_m=0.0,
                position_sigma_v_m=0.0,
                height_sigma_m=0.0,
            ),
        )


class TargetFilterConfig(_Model):
    """Settings of the per-target Kalman filter and of the tracker (policies: :mod:`encircle.perception.target_filter`)."""

    model: Literal["cv", "ca", "ctrv", "imm"] = Field(
        "cv",
        description="motion model: constant velocity, constant acceleration, constant turn rate and velocity "
        "(ctrv: state [n, e, ψ, speed, ψ̇], an extended Kalman filter; it starts as cv until the speed is known), or "
        "imm: interacting multiple models, a quiet cv (accel_psd) and a manoeuvre cv (imm_manoeuvre_accel_psd) mixed "
        "by their likelihoods",
    )
    accel_psd: float = Field(1.0, gt=0.0, le=1e6, description="CV: white-acceleration spectral density, m²/s³ (0 < x ≤ 1e6)")
    jerk_psd: float = Field(1.0, gt=0.0, le=1e6, description="CA: white-jerk spectral density, m²/s⁵ (0 < x ≤ 1e6)")
    speed_accel_psd: float = Field(
        0.01, gt=0.0, le=1e6, description="CTRV: white along-track acceleration spectral density, m²/s³ (0 < x ≤ 1e6)"
    )
    turn_accel_psd: float = Field(
        1e-3, gt=0.0, le=1e6, description="CTRV: white turn-rate acceleration spectral density, rad²/s³ (0 < x ≤ 1e6)"
    )
    imm_manoeuvre_accel_psd: float = Field(
        0.1, gt=0.0, le=1e6, description="IMM: the manoeuvre model's white-acceleration spectral density, m²/s³ (0 < x ≤ 1e6)"
    )
    imm_quiet_sojourn_s: float = Field(
        10.0, gt=0.0, le=MAX_TIME_S, description="IMM: mean time the target stays in the quiet model, s (0 < x ≤ 1e6)"
    )
    imm_manoeuvre_sojourn_s: float = Field(
        3.0, gt=0.0, le=MAX_TIME_S, description="IMM: mean time the target stays in the manoeuvre model, s (0 < x ≤ 1e6)"
    )
    ctrv_start_sigmas: float = Field(
        4.0,
        gt=0.0,
        le=1e3,
        description="CTRV: the cv start phase ends once the speed exceeds this many standard deviations of the "
        "velocity across it (0 < x ≤ 1000): the heading is then known well enough to linearize around",
    )
    init_vel_sigma: float = Field(5.0, gt=0.0, le=1e4, description="initial velocity std. dev. at track start, m/s (0 < x ≤ 1e4)")
    init_acc_sigma: float = Field(2.0, gt=0.0, le=1e4, description="CA: initial acceleration std. dev., m/s² (0 < x ≤ 1e4)")
    gate_probability: float | None = Field(
        0.9973, gt=0.0, lt=1.0, description="chi-square (2 dof) gate probability (0 < x < 1); None disables gating"
    )
    max_consecutive_rejections: int = Field(
        10, ge=0, le=10**6, description="re-initialize a track after this many rejections in a row (0 = never; at most 1e6)"
    )
    confirm_hits: int = Field(1, ge=1, le=10**6, description="accepted measurements needed to confirm a track (1..1e6) ...")
    confirm_window_s: float = Field(1.0, gt=0.0, le=MAX_TIME_S, description="... within this time window, s (0 < x ≤ 1e6)")
    loss_timeout_s: float = Field(
        2.0, gt=0.0, le=MAX_TIME_S, description="drop a track after this long without accepted updates (0 < x ≤ 1e6 s)"
    )
    reorder_buffer_s: float = Field(
        0.0, ge=0.0, le=1e3, description="hold measurements this long to sort them by time (0..1000 s)"
    )
    spawn_unassociated: bool = Field(True, description="unlabelled measurements that gate nowhere start tracks")
    min_separation_m: float = Field(
        1.5,
        ge=0.0,
        le=1e3,
        description="two targets' centres are never closer than this, m (0..1000; below a vehicle's width; 0 = off): an "
        "unlabelled measurement that gates nowhere but lies this close to a live track's prediction is that track's "
        "rejected measurement, not a new track; two tracks this close are one target and are merged",
    )
    auto_id_start: int = Field(
        1_000_000, ge=0, le=2**62, description="first automatic id for tracks of unlabelled measurements (0..2**62)"
    )

    @property
    def gate_threshold(self) -> float:
        """Squared-Mahalanobis gate: ``chi2.ppf(gate_probability, 2)`` (``inf`` when gating is off)."""
        if self.gate_probability is None:
            return float("inf")
        from scipy.stats import chi2

        return float(chi2.ppf(self.gate_probability, 2))

    @property
    def state_dim(self) -> int:
        return {"cv": 4, "ca": 6, "ctrv": 5, "imm": 4}[self.model]


class HeadingConfig(_Model):
    """How an agent that knows its target only by estimates takes the target's heading ψ_T, ψ̇_T (the
    formations behind it: arc / line / offsets in the target frame) from the estimated velocity
    (:class:`encircle.perception.fusion.HeadingEstimator`; docs/design.md "Deviations from the paper")."""

    method: Literal["kalman", "lowpass"] = Field(
        "kalman",
        description="kalman: a (ψ, ψ̇) Kalman filter on the direction of the estimated velocity, weighted by its "
        "covariance (no steady lag while the target turns at a constant rate); lowpass: the velocity low-passed as "
        "a vector with time constant tau_s (lags by about tau_s·ψ̇)",
    )
    turn_accel_psd: float = Field(
        2e-3, gt=0.0, le=1e3, description="kalman: white heading-acceleration spectral density, rad²/s³ (0 < x ≤ 1e3)"
    )
    correlation_s: float = Field(
        0.3,
        ge=0.0,
        le=1e3,
        description="kalman: correlation time of the velocity estimate's error, s (0..1000): consecutive estimates of one "
        "filter are not independent, so each one counts as T/correlation_s of a measurement (its variance × correlation_s/T)",
    )
    tau_s: float = Field(2.0, gt=0.0, le=1e3, description="lowpass: time constant, s (0 < x ≤ 1000)")
    source: Literal["velocity", "message"] = Field(
        "velocity",
        description="distributed runs: velocity: each receiver runs this estimator on its fused velocity; message: each "
        "reconnaissance agent runs it onboard on its own filter's velocity at every frame and sends (ψ, ψ̇) and their "
        "covariance in its TARGET messages, the receivers fuse the sources' headings (covariance intersection) predicted "
        "to the law's time by ψ̇ (falling back to velocity where no source sends one; docs/swarm.md)",
    )
    min_speed_mps: float = Field(
        0.2, ge=0.0, le=1e3, description="slower than this (or σ_v ≥ |v|): the heading coasts, m/s (0..1000)"
    )


__all__ = ["CameraProfile", "DetectionNoise", "PoseNoise", "LocalizationNoiseProfile", "TargetFilterConfig", "HeadingConfig"]
