"""Scenario files: YAML validated by pydantic (every field documented; unknown keys are errors).

Positions are given as ``[north, east]`` in metres in the local NED frame of the ground station plus an
``altitude_m`` (positive up); angles at this user-facing edge are in degrees and named ``_deg``.

Every float is finite and lies in a physically meaningful range (stated in each field's description; the
ranges and the file-size limits are explained in :mod:`encircle.config.bounds`). A file that cannot be
run raises :class:`ScenarioError` with a one-line message naming the file, the field and the reason.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from encircle.config.bounds import (
    MAX_ACCEL_MPS2,
    MAX_AGENTS,
    MAX_ALTITUDE_M,
    MAX_ANGLE_DEG,
    MAX_ANGULAR_RATE_DEG_S,
    MAX_DEPTH,
    MAX_EDGES,
    MAX_FILE_BYTES,
    MAX_GAIN,
    MAX_GROUP_AGENTS,
    MAX_LENGTH_M,
    MAX_NODES,
    MAX_PERIOD_S,
    MAX_PHASES,
    MAX_POINTS,
    MAX_RATE_HZ,
    MAX_SPEED_MPS,
    MAX_TARGETS,
    MAX_TIME_S,
    MIN_PERIOD_S,
    MIN_RATE_HZ,
    NE,
    NE_DESC,
    Id,
    Name,
    NEVelocity,
    PathText,
    Seed,
    Text,
    Weight,
    bounded,
)
from encircle.config.methods import METHODS, Method
from encircle.perception.settings import HeadingConfig, LocalizationNoiseProfile, TargetFilterConfig

if TYPE_CHECKING:
    import numpy as np

__all__ = [
    "METHODS",
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "load_scenario_dict",
    "read_scenario_file",
    "apply_overrides",
    "group_graph",
    "resolve_scenario_path",
    "list_builtin_scenarios",
    "builtin_scenarios_dir",
]

Angle = Annotated[float, Field(ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG)]
Inertia = Annotated[float, Field(gt=0, le=1e3)]
Sigma = Annotated[float, Field(ge=0, le=1e3)]
Size = Annotated[float, Field(gt=0, le=1e3)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


# --------------------------------------------------------------------------------------------- vehicle
class VehicleConfig(Strict):
    """Vehicle model and its limits (docs/design.md §3.1)."""

    model: Literal["rigid_body", "point_mass"] = Field("rigid_body", description="rigid_body (Eqs. 1-3) or point_mass (Eq. 4)")
    mass_kg: float = bounded(1.5, gt=0, le=1e3, unit="kg", description="vehicle mass")
    inertia_kgm2: tuple[Inertia, Inertia, Inertia] = Field((0.029, 0.029, 0.055), description="diag(J) (each 0 < x ≤ 1000 kg·m²)")
    max_tilt_deg: float = bounded(35.0, gt=0, lt=80, unit="°", description="tilt limit of the thrust vector")
    thrust_to_weight: float = bounded(2.0, gt=1.0, le=100.0, description="maximum thrust / weight")
    max_accel_mps2: float = bounded(
        6.0, gt=0, le=MAX_ACCEL_MPS2, unit="m/s²", description="norm limit on the combined acceleration command"
    )
    max_speed_mps: float = bounded(
        15.0, gt=0, le=MAX_SPEED_MPS, unit="m/s", description="physical speed limit, also used to validate messages"
    )
    attitude_hz: float = bounded(250.0, ge=1.0, le=MAX_RATE_HZ, unit="Hz", description="attitude controller rate")
    physics_dt_s: float = bounded(
        0.004,
        ge=1e-5,
        le=0.01,
        unit="s",
        description="RK4 step of the rigid-body model (divides the attitude period; a control period may end between two steps)",
    )
    attitude_omega_rad_s: float = bounded(18.0, gt=0, le=1e3, unit="rad/s", description="attitude loop natural frequency")
    attitude_zeta: float = bounded(0.9, gt=0, le=100.0, description="attitude loop damping ratio")
    motor_tau_s: float = bounded(0.02, gt=0, le=10.0, unit="s", description="first-order thrust lag")
    backend: Literal["numpy", "numba"] = Field("numpy", description="numpy (reference) or numba (compiled kernels, same numbers)")
    mavlink_command: Literal["attitude", "acceleration"] = Field(
        "attitude",
        description="set-point to a flight controller (--vehicle mavlink:URL, docs/flight.md): attitude = Eq. 36's "
        "roll/pitch/yaw + normalized thrust (SET_ATTITUDE_TARGET), acceleration = the limited U (SET_POSITION_TARGET_LOCAL_NED)",
    )


# ------------------------------------------------------------------------------------------- avoidance
class DeadlockConfig(Strict):
    """Deadlock detection and resolution (control/deadlock.py): a hunter farther than ``err_min_m`` from
    its slot that has not come ``progress_m`` closer within ``window_s`` while another agent is within Rc
    adds a tangential bias of ``bias_mps2`` (to the right of its slot direction) for ``hold_s``."""

    enabled: bool = Field(True, description="detect and resolve deadlocks (False: the paper's law as printed)")
    err_min_m: float = bounded(
        0.5, gt=0, le=MAX_LENGTH_M, unit="m", description="distance to the slot below which no agent is stuck"
    )
    window_s: float = bounded(2.0, gt=0, le=MAX_TIME_S, unit="s", description="time without progress before the bias fires")
    progress_m: float = bounded(
        0.25, gt=0, le=MAX_LENGTH_M, unit="m", description="progress towards the slot that resets the window"
    )
    bias_mps2: float = bounded(1.5, gt=0, le=MAX_ACCEL_MPS2, unit="m/s²", description="size of the tangential bias")
    hold_s: float = bounded(2.0, gt=0, le=MAX_TIME_S, unit="s", description="how long a fired bias lasts")


class AvoidanceConfig(Strict):
    """Collision avoidance between every pair of quadrotors (Eq. 5, docs/design.md §3.2)."""

    method: Literal["hooke", "none"] = Field("hooke", description="hooke (the paper's) or none")
    form: Literal["paper", "continuous"] = Field("paper", description="paper: Eq. 5; continuous: spring zero at Rc")
    Rc_m: Annotated[float, Field(gt=0, le=MAX_LENGTH_M)] | Literal["auto"] = Field(
        2.2,
        description=(
            f"avoidance range (0 < x ≤ {MAX_LENGTH_M:g} m), or auto: per phase, the smallest range in which a head-on pair "
            "at the phase's speed can stop before Rs (docs/design.md §3.2, Feasibility)"
        ),
    )
    Rs_m: float = bounded(1.3, gt=0, le=MAX_LENGTH_M, unit="m", description="safety distance")
    alpha: float = bounded(10.0, ge=0, le=1e6, unit="m³/s²", description="spring coefficient α")
    beta: float = bounded(2.0, ge=0, le=1e3, unit="1/s", description="damping coefficient β")
    min_gap_m: float = bounded(0.02, gt=0, le=10.0, unit="m", description="lower bound on d − Rs (keeps the spring finite)")
    backend: Literal["numpy", "numba"] = Field(
        "numpy", description="numpy (reference) or numba kernels for Eq. 5 and the control law"
    )
    safety: Literal["none", "priority", "braking-barrier"] = Field(
        "braking-barrier",
        description=(
            "none: the paper's law (the sum is clipped to max_accel_mps2); priority: avoidance gets the acceleration "
            "budget first and the speed cap never cancels it; braking-barrier: priority plus a minimal-intervention "
            "filter keeping every pair able to brake before Rs (docs/design.md §3.2)"
        ),
    )
    strict: bool = Field(
        False, description="a phase whose speed the avoidance cannot stop within Rc − Rs is an error, not a warning"
    )
    deadlock: DeadlockConfig = Field(default_factory=DeadlockConfig, description="deadlock detection and resolution")

    @model_validator(mode="after")
    def _rs_lt_rc(self):
        if self.Rc_m != "auto" and self.Rs_m >= self.Rc_m:
            raise ValueError(f"Rs_m ({self.Rs_m}) must be smaller than Rc_m ({self.Rc_m})")
        return self


# ------------------------------------------------------------------------------------------- control
class GainsConfig(Strict):
    """Consensus gains μ = [k_p, k_v]: given, or designed from η (and τ) per group (Theorem 2)."""

    kp: float | None = bounded(None, ge=-MAX_GAIN, lt=0, description="position gain (negative)")
    kv: float | None = bounded(None, ge=-MAX_GAIN, lt=0, description="velocity gain (negative)")
    eta: float = bounded(1.0, gt=0, le=1e3, unit="1/s", description="decay rate for the design: modes ≤ -η/2")
    tau: float | None = bounded(None, gt=0, le=1e3, description="τ > 1/(2φ); default 1.2/(2φ)")

    @model_validator(mode="after")
    def _both_or_none(self):
        if (self.kp is None) != (self.kv is None):
            raise ValueError("give both kp and kv, or neither (then they are designed from eta)")
        return self

    @property
    def auto(self) -> bool:
        return self.kp is None


class ControlConfig(Strict):
    """Outer loop (Eq. 35) and altitude hold."""

    period_s: float = bounded(0.05, ge=MIN_PERIOD_S, le=MAX_PERIOD_S, unit="s", description="control period (20 Hz in the paper)")
    gamma1: float = bounded(1.0, ge=0, le=1e3, description="weight γ1 of the formation-tracking term")
    gamma2: float = bounded(1.0, ge=0, le=1e3, description="weight γ2 of the collision-avoidance term")
    altitude_kp: float = bounded(-2.0, ge=-MAX_GAIN, lt=0, description="altitude-hold position gain")
    altitude_kv: float = bounded(-2.5, ge=-MAX_GAIN, lt=0, description="altitude-hold velocity gain")
    target_accel_feedforward: bool = Field(
        True,
        description="feed the target's acceleration forward (an estimated one: only the part its filter is sure of, "
        "perception/fusion.py confident_acceleration)",
    )
    gains: GainsConfig = Field(default_factory=GainsConfig, description="consensus gains, or `auto`")

    @field_validator("gains", mode="before")
    @classmethod
    def _auto(cls, v):
        if v is None or (isinstance(v, str) and v == "auto"):
            return {}
        return v


# --------------------------------------------------------------------------------------------- noise
class NoiseConfig(Strict):
    """Sensor noise on what each agent knows of itself (and publishes)."""

    position_sigma_m: tuple[Sigma, Sigma] = Field(
        (0.02, 0.03), description="RTK-like σ, (horizontal, vertical) (each 0 ≤ x ≤ 1000 m)"
    )
    position_rate_hz: float = bounded(
        20.0, ge=MIN_RATE_HZ, le=MAX_RATE_HZ, unit="Hz", description="position fix rate (sample and hold)"
    )
    velocity_sigma_mps: float = bounded(0.02, ge=0, le=1e3, unit="m/s", description="σ per axis")
    attitude_sigma_deg: float = bounded(0.0, ge=0, le=180.0, unit="°", description="σ per axis on the attitude estimate")


# ------------------------------------------------------------------------------------------- targets
class StaticTraj(Strict):
    type: Literal["static"]
    position_m: NE = Field(description=NE_DESC)
    heading_deg: float = bounded(0.0, ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG, unit="°", description="heading from north")


class ConstantVelocityTraj(Strict):
    type: Literal["constant_velocity"]
    start_m: NE = Field(description=NE_DESC)
    velocity_mps: NEVelocity = Field(description=f"[north, east] m/s, each within ±{MAX_SPEED_MPS:g}")
    t0_s: float = bounded(0.0, ge=0, le=MAX_TIME_S, unit="s", description="time the target starts moving")


class CircleTraj(Strict):
    type: Literal["circle"]
    center_m: NE = Field(description=NE_DESC)
    radius_m: float = bounded(gt=0, le=MAX_LENGTH_M, unit="m", description="circle radius")
    speed_mps: float = bounded(gt=0, le=MAX_SPEED_MPS, unit="m/s", description="speed along the circle")
    phase_deg: float = bounded(0.0, ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG, unit="°", description="start angle from north")
    clockwise: bool = False


class WaypointsTraj(Strict):
    type: Literal["waypoints"]
    points_m: list[NE] = Field(min_length=2, max_length=MAX_POINTS, description=f"{NE_DESC}; 2 to {MAX_POINTS} points")
    speed_mps: float = bounded(gt=0, le=MAX_SPEED_MPS, unit="m/s", description="speed along the path")
    loop: bool = False
    t0_s: float = bounded(0.0, ge=0, le=MAX_TIME_S, unit="s", description="time the target starts moving")


class SmoothRandomTraj(Strict):
    type: Literal["smooth_random"]
    start_m: NE = Field(description=NE_DESC)
    mean_velocity_mps: NEVelocity = Field((0.0, 0.0), description=f"[north, east] m/s, each within ±{MAX_SPEED_MPS:g}")
    wander_speed_mps: float = bounded(0.5, ge=0, le=MAX_SPEED_MPS, unit="m/s", description="size of the random wander")
    seed: Seed = Field(0, description="seed of the wander (0 ≤ seed < 2**64)")
    min_period_s: float = bounded(15.0, gt=0, le=MAX_TIME_S, unit="s", description="shortest period of the wander")
    max_period_s: float = bounded(60.0, gt=0, le=MAX_TIME_S, unit="s", description="longest period of the wander")


Trajectory = Annotated[
    StaticTraj | ConstantVelocityTraj | CircleTraj | WaypointsTraj | SmoothRandomTraj, Field(discriminator="type")
]


class TargetConfig(Strict):
    id: Id
    trajectory: Trajectory
    size_m: tuple[Size, Size, Size] = Field((4.5, 1.8, 1.5), description="length, width, height (vehicle; each 0 < x ≤ 1000 m)")


# ------------------------------------------------------------------------------------- agents/groups
class ReconHover(Strict):
    """Hover at the start position."""

    type: Literal["hover"]


class ReconCircle(Strict):
    """Circle a point at constant speed (yaw stays fixed)."""

    type: Literal["circle"]
    center_m: NE = Field(description=NE_DESC)
    radius_m: float = bounded(gt=0, le=MAX_LENGTH_M, unit="m", description="circle radius")
    speed_mps: float = bounded(gt=0, le=MAX_SPEED_MPS, unit="m/s", description="speed along the circle")
    clockwise: bool = False


class ReconFollow(Strict):
    """Keep a target in the middle of the image: stand off behind the (estimated) target along the
    quadrotor's fixed yaw, at ``standoff_m`` (default: (altitude − target centre height) / tan(tilt))."""

    type: Literal["follow"]
    target: Id
    standoff_m: float | None = bounded(None, gt=0, le=MAX_LENGTH_M, unit="m", description="horizontal stand-off")


ReconPath = Annotated[ReconHover | ReconCircle | ReconFollow, Field(discriminator="type")]


class AgentConfig(Strict):
    id: Id
    role: Literal["hunter", "recon"] = "hunter"
    start_m: NE = Field(description=f"start {NE_DESC}")
    altitude_m: float = bounded(
        gt=0, le=MAX_ALTITUDE_M, unit="m", description="start altitude and altitude set-point (above ground)"
    )
    yaw_deg: float = bounded(
        0.0, ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG, unit="°", description="yaw, held fixed (the paper fixes it)"
    )
    path: ReconPath | None = Field(None, description="reconnaissance path: hover (default), circle or follow")


class TopologyConfig(Strict):
    """Communication graph inside a group. ``edges`` are ``[receiver, sender, weight]`` by agent id."""

    type: Literal["complete", "ring", "directed_ring", "chain", "star", "edges", "none"] = "ring"
    edges: list[tuple[Id, Id, Weight]] = Field(
        default_factory=list, max_length=MAX_EDGES, description=f"weights 0 < w ≤ 1e6; at most {MAX_EDGES} edges"
    )


class GroupConfig(Strict):
    id: Id
    target: Id = Field(description="id of the target this group tracks")
    agents: list[Id] = Field(min_length=1, max_length=MAX_GROUP_AGENTS, description=f"1 to {MAX_GROUP_AGENTS} hunter ids")
    topology: TopologyConfig = Field(default_factory=TopologyConfig)
    pinning: Literal["all"] | list[Id] | dict[Id, Weight] = Field(
        "all", description="who receives the target state: all, a list of ids, or {id: weight} (0 < weight ≤ 1e6)"
    )

    @field_validator("topology", mode="before")
    @classmethod
    def _short(cls, v):
        return {"type": v} if isinstance(v, str) else v


class CircleFormation(Strict):
    type: Literal["circle"]
    radius_m: float = bounded(gt=0, le=MAX_LENGTH_M, unit="m", description="circle radius")
    phase_deg: float = bounded(
        0.0, ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG, unit="°", description="angle of slot 0 from north, towards east"
    )
    rotation_deg_s: float = bounded(
        0.0, ge=-MAX_ANGULAR_RATE_DEG_S, le=MAX_ANGULAR_RATE_DEG_S, unit="°/s", description="rotation rate of the circle"
    )


class ArcBehindFormation(Strict):
    type: Literal["arc_behind"]
    radius_m: float = bounded(gt=0, le=MAX_LENGTH_M, unit="m", description="arc radius")
    span_deg: float = bounded(120.0, gt=0, le=360, unit="°", description="angle the arc spans")


class LineBehindFormation(Strict):
    type: Literal["line_behind"]
    distance_m: float = bounded(gt=0, le=MAX_LENGTH_M, unit="m", description="distance of the line behind the target")
    spacing_m: float = bounded(gt=0, le=MAX_LENGTH_M, unit="m", description="spacing of the slots")
    orientation: Literal["abreast", "column"] = "abreast"


class OffsetsFormation(Strict):
    type: Literal["offsets"]
    offsets_m: list[NE] = Field(max_length=MAX_GROUP_AGENTS, description=f"one per agent, {NE_DESC}")
    frame: Literal["world", "target"] = Field("world", description="world: [north, east]; target: [forward, right]")


Formation = Annotated[CircleFormation | ArcBehindFormation | LineBehindFormation | OffsetsFormation, Field(discriminator="type")]


class PhaseConfig(Strict):
    t_start_s: float = bounded(ge=0, le=MAX_TIME_S, unit="s", description="start time of the phase")
    speed_cap_mps: float | None = bounded(
        None, gt=0, le=MAX_SPEED_MPS, unit="m/s", description="horizontal speed cap (None lifts it)"
    )
    assignment: Literal["given", "optimal"] = Field("given", description="slot assignment at the phase start")
    formations: dict[Id, Formation] = Field(max_length=MAX_TARGETS, description="formation per group id")


class MetricsConfig(Strict):
    encirclement_threshold_m: float = bounded(
        0.5, gt=0, le=MAX_LENGTH_M, unit="m", description="tracking error threshold (docs/design.md §5)"
    )
    contact_distance_m: float = bounded(
        0.4, gt=0, le=MAX_LENGTH_M, unit="m", description="physical contact distance between quadrotors"
    )
    localization_warmup_s: float = bounded(
        2.0, ge=0, le=MAX_TIME_S, unit="s", description="localization errors are reported after this settling time"
    )


class BaselinesConfig(Strict):
    """Parameters of the comparison methods (defaults and their reasons: docs/results.md, "Method comparison")."""

    apf_k_rep: float = bounded(60.0, ge=0, le=1e6, unit="m³/s²", description="APF repulsive gain")
    apf_d0_m: float = bounded(2.2, gt=0, le=MAX_LENGTH_M, unit="m", description="APF influence distance (= Rc)")
    orca_radius_m: float = bounded(0.65, gt=0, le=1e3, unit="m", description="ORCA agent radius (Rs/2: radii sum = Rs)")
    orca_time_horizon_s: float = bounded(2.0, gt=0, le=1e3, unit="s", description="ORCA time horizon τ")
    orca_v_max_mps: float = bounded(3.0, gt=0, le=MAX_SPEED_MPS, unit="m/s", description="ORCA maximum speed")
    cbf_gamma: float = bounded(1.0, gt=0, le=1e6, description="CBF class-K gain (cubic)")
    cbf_a_brake_mps2: float = bounded(
        3.0, gt=0, le=MAX_ACCEL_MPS2, unit="m/s²", description="braking acceleration assumed by the barrier"
    )
    cbf_a_max_mps2: float | None = bounded(
        None, gt=0, le=MAX_ACCEL_MPS2, unit="m/s²", description="per-axis box on the CBF command (None: none)"
    )


class YoloPathConfig(Strict):
    """The full render -> YOLOv5s path (small runs): which reconnaissance agents use it and how often."""

    model: PathText | None = Field(None, description="ONNX file; None = the shipped default model")
    sources: list[Id] | None = Field(None, max_length=MAX_AGENTS, description="recon ids that render + run YOLO (None = all)")
    every_n: int = bounded(1, ge=1, le=10**6, description="run the detector every n control periods")
    conf_threshold: float = bounded(0.25, gt=0, lt=1, description="detector confidence threshold")
    association_px: float = bounded(
        40.0,
        gt=0,
        le=1e5,
        unit="px",
        description="a detection is labelled with the target whose true centre "
        "projects within this many px (simulation only, for metrics)",
    )
    localize: Literal["box_fit", "centre"] = Field(
        "box_fit",
        description="box_fit: fit a class-sized 3-D box to the detected box (perception/boxfit.py); centre: the box "
        "centre pixel through Eqs. 37-41",
    )


class PerceptionConfig(Strict):
    """Reconnaissance: detect -> localize (Eqs. 37-41) -> filter; hunters use the estimate (docs/design.md §3.6-3.7)."""

    detector: Literal["camera_model", "yolo"] = Field(
        "camera_model", description="camera_model (swarm scale) or yolo (render -> YOLOv5s)"
    )
    profile: LocalizationNoiseProfile = Field(
        default_factory=LocalizationNoiseProfile, description="camera, detection and pose errors"
    )
    filter: TargetFilterConfig = Field(default_factory=TargetFilterConfig, description="target Kalman filter and tracker")
    heading: HeadingConfig = Field(
        default_factory=HeadingConfig, description="the target heading from the estimated velocity (formations behind it)"
    )
    iota_ht: float = bounded(0.5, gt=0, le=1, description="target-centre height fraction ι_ht (Eq. 40)")
    hunters_use_estimate: bool = Field(True, description="False: hunters get the true target state (perception still runs)")
    yolo: YoloPathConfig = Field(default_factory=YoloPathConfig)
    frames_to_save: int = bounded(4, ge=0, le=1000, description="rendered detection frames with boxes written to the output")


class LogConfig(Strict):
    decimation: int = bounded(1, ge=1, le=10**9, description="keep one control period in this many in the time series")
    format: Literal["parquet", "csv"] = Field(
        "parquet",
        description="the run's tables (timeseries, targets, distance, pair_min_distance, detections, estimates): "
        "parquet (zstd, float32 on a 2^-12 grid, written in row groups while the run goes) or csv (text, 6 significant digits)",
    )
    store: Literal["auto", "memory", "stream", "disk"] = Field(
        "auto",
        description="where the time series live during the run: memory (numpy arrays), stream (appended to the run's "
        "tables in row groups as the run goes; only metrics and figure data stay in memory, RAM stays O(N)), disk (.npy "
        "files, memory-mapped); auto = stream when the in-memory log would exceed max_memory_mb (or the memory "
        "available; `encircle run` checks memory and disk before it starts)",
    )
    max_memory_mb: float = bounded(
        256.0, gt=0, le=1e7, unit="MiB", description="store=auto: in-memory log size above which the log is streamed"
    )
    dir: PathText | None = Field(
        None,
        description="store=stream or disk: folder for the tables / .npy files while the run goes (default: a new temporary "
        "folder; `encircle run` moves them into OUT when the run is written)",
    )
    animation: bool = Field(True, description="write an animation of the run")
    plots: bool = Field(True, description="write the figures")


# ------------------------------------------------------------------------------------------ scenario
class ScenarioError(ValueError):
    """A scenario that cannot be run; ``str()`` is one line naming the file, the field and the reason."""


class Scenario(Strict):
    """A complete experiment. Unknown keys are errors."""

    name: Name = Field(description="name of the experiment (1-256 printable characters)")
    description: Text = ""
    seed: Seed = Field(0, description="seed of every random draw (0 ≤ seed < 2**64)")
    duration_s: float = bounded(gt=0, le=MAX_TIME_S, unit="s", description="simulated time")
    vehicle: VehicleConfig = Field(default_factory=VehicleConfig)
    avoidance: AvoidanceConfig = Field(default_factory=AvoidanceConfig)
    control: ControlConfig = Field(default_factory=ControlConfig)
    noise: NoiseConfig = Field(default_factory=NoiseConfig)
    targets: list[TargetConfig] = Field(min_length=1, max_length=MAX_TARGETS, description=f"1 to {MAX_TARGETS} ground targets")
    agents: list[AgentConfig] = Field(min_length=1, max_length=MAX_AGENTS, description=f"1 to {MAX_AGENTS} quadrotors")
    groups: list[GroupConfig] = Field(min_length=1, max_length=MAX_TARGETS, description=f"1 to {MAX_TARGETS} groups of hunters")
    phases: list[PhaseConfig] = Field(min_length=1, max_length=MAX_PHASES, description=f"1 to {MAX_PHASES} phases")
    metrics: MetricsConfig = Field(default_factory=MetricsConfig)
    log: LogConfig = Field(default_factory=LogConfig)
    perception: PerceptionConfig | None = Field(None, description="reconnaissance loop; None = hunters get the true target state")
    method: Method = Field(
        "proposed", description=f"formation law + avoidance: {', '.join(METHODS)} (the paper's method is `proposed`)"
    )
    baselines: BaselinesConfig = Field(default_factory=BaselinesConfig)

    @model_validator(mode="after")
    def _cross_checks(self) -> Scenario:
        """The checks across sections, in this order: unique ids, the groups, the reconnaissance agents,
        every hunter in a group, the start positions, the phases, the control and physics periods."""
        self._check_unique_ids()
        member = self._check_groups()
        self._check_recon()
        lost = [a.id for a in self.agents if a.role == "hunter" and a.id not in member]
        if lost:
            raise ValueError(f"groups: hunter(s) {_some(lost)} belong to no group")
        self._check_start_positions()
        self._check_phases()
        self._check_periods()
        if self.avoidance.strict:
            bad = self.infeasible_phases()
            if bad:
                raise ValueError(f"avoidance.strict: {bad[0].message()}")
        return self

    # ------------------------------------------------------------------ feasibility (docs/design.md §3.2)
    def braking_and_lag(self) -> tuple[float, float]:
        """The braking acceleration (m/s²) and the response lag (s) of the feasibility formula."""
        import math

        from encircle.control.safety.feasibility import braking_accel, response_lag

        v = self.vehicle
        brake = braking_accel(v.max_accel_mps2, math.radians(v.max_tilt_deg), v.thrust_to_weight)
        lag = response_lag(
            self.control.period_s,
            rigid_body=v.model == "rigid_body",
            attitude_omega=v.attitude_omega_rad_s,
            attitude_zeta=v.attitude_zeta,
            motor_tau=v.motor_tau_s,
        )
        return brake, lag

    def phase_speed(self, k: int) -> tuple[float, bool]:
        """Phase ``k``'s speed: its cap, or the vehicle's physical limit where the cap is lifted; and whether it is a cap."""
        cap = self.phases[k].speed_cap_mps
        return (cap, True) if cap is not None else (self.vehicle.max_speed_mps, False)

    def auto_Rc_m(self, speed_mps: float) -> float:
        """The range ``Rc_m: auto`` gives at a speed: ``Rs + s(2 v)`` of (F1), at least 5 cm beyond Rs."""
        from encircle.control.safety.feasibility import stopping_distance

        brake, lag = self.braking_and_lag()
        return self.avoidance.Rs_m + max(stopping_distance(2.0 * speed_mps, brake, lag), 0.05)

    def avoidance_Rc_m(self, k: int = 0) -> float:
        """The avoidance range in phase ``k`` (``Rc_m`` or its ``auto`` value)."""
        if self.avoidance.Rc_m == "auto":
            return self.auto_Rc_m(self.phase_speed(k)[0])
        return float(self.avoidance.Rc_m)

    @property
    def max_Rc_m(self) -> float:
        """The largest avoidance range over the phases (what a display or a neighbour search needs)."""
        return max(self.avoidance_Rc_m(k) for k in range(len(self.phases)))

    def feasibility(self) -> list:
        """(F1)/(F2) for every phase: a list of :class:`~encircle.control.safety.feasibility.PhaseFeasibility`."""
        from encircle.control.safety.feasibility import phase_feasibility

        brake, lag = self.braking_and_lag()
        out = []
        for k, ph in enumerate(self.phases):
            v, capped = self.phase_speed(k)
            out.append(phase_feasibility(k, ph.t_start_s, v, capped, self.avoidance_Rc_m(k), self.avoidance.Rs_m, brake, lag))
        return out

    def infeasible_phases(self) -> list:
        """The phases the avoidance cannot keep outside Rs by (F2), unless the braking barrier guards them
        (its range follows the speed, so it is feasible by construction); none with a single agent."""
        if len(self.agents) < 2 or self.avoidance.safety == "braking-barrier":
            return []
        return [f for f in self.feasibility() if not f.ok]

    def _check_unique_ids(self) -> None:
        """No two agents, targets or groups with one id."""
        for ids, what in (
            ([a.id for a in self.agents], "agents"),
            ([t.id for t in self.targets], "targets"),
            ([g.id for g in self.groups], "groups"),
        ):
            seen = set()
            for i in ids:
                if i in seen:
                    raise ValueError(f"{what}: duplicate id {i!r}")
                seen.add(i)

    def _check_groups(self) -> dict[str, str]:
        """Each group in turn (:meth:`_check_group`); returns the group id of every hunter in one."""
        agents = {a.id: a for a in self.agents}
        targets = {t.id for t in self.targets}
        member: dict[str, str] = {}
        for gi, g in enumerate(self.groups):
            self._check_group(gi, g, agents, targets, member)
        return member

    def _check_group(self, gi: int, g: GroupConfig, agents: dict, targets: set[str], member: dict[str, str]) -> None:
        """One group: a known target; known hunters, each in no other group (recorded in ``member``);
        pinned agents and topology edges within the group; a spanning tree rooted at the target; and,
        with automatic gains, a gain design that succeeds for its graph."""
        from encircle.control.gains import design_gains
        from encircle.control.graph import check_spanning_tree, pinned_laplacian

        if g.target not in targets:
            raise ValueError(f"groups[{gi}].target: unknown target {g.target!r} (known: {_some(targets)})")
        for a in g.agents:
            if a not in agents:
                raise ValueError(f"groups[{gi}].agents: unknown agent {a!r}")
            if agents[a].role != "hunter":
                raise ValueError(f"groups[{gi}].agents: {a!r} is a {agents[a].role}, only hunters join groups")
            if a in member:
                raise ValueError(f"groups[{gi}].agents: {a!r} is already in group {member[a]!r}")
            member[a] = g.id
        names = set(g.agents)
        pins = g.pinning if isinstance(g.pinning, (list, dict)) else []
        for p in pins:
            if p not in names:
                raise ValueError(f"groups[{gi}].pinning: {p!r} is not in group {g.id!r}")
        for e in g.topology.edges:
            for who in e[:2]:
                if who not in names:
                    raise ValueError(f"groups[{gi}].topology.edges: {who!r} is not in group {g.id!r}")
        try:
            W, gvec = group_graph(g)
            check_spanning_tree(W, gvec, g.agents, target=g.target)
        except ValueError as exc:  # TopologyError
            raise ValueError(f"groups[{gi}].topology: {exc}") from None
        if self.control.gains.auto:
            try:
                design_gains(pinned_laplacian(W, gvec), self.control.gains.eta, self.control.gains.tau)
            except ValueError as exc:  # GainDesignError, numpy's LinAlgError
                raise ValueError(f"control.gains (group {g.id!r}): {exc}") from None

    def _check_recon(self) -> None:
        """Only reconnaissance agents fly a path (a followed target must exist); perception needs a
        reconnaissance agent, and its YOLO sources must be reconnaissance agents."""
        targets = {t.id for t in self.targets}
        for ai, ag in enumerate(self.agents):
            if ag.path is not None and ag.role != "recon":
                raise ValueError(f"agents[{ai}].path: only reconnaissance agents (role: recon) fly a path")
            if isinstance(ag.path, ReconFollow) and ag.path.target not in targets:
                raise ValueError(f"agents[{ai}].path.target: unknown target {ag.path.target!r}")
        if self.perception is not None and not any(a.role == "recon" for a in self.agents):
            raise ValueError("perception: needs at least one agent with role: recon")
        if self.perception is not None and self.perception.yolo.sources:
            recon = {a.id for a in self.agents if a.role == "recon"}
            for s_ in self.perception.yolo.sources:
                if s_ not in recon:
                    raise ValueError(f"perception.yolo.sources: {s_!r} is not a reconnaissance agent")

    def _check_phases(self) -> None:
        """Phases start at 0, in increasing order, before the end of the run; each gives a formation for
        exactly the known groups, with one offset per agent where it lists offsets."""
        if self.phases[0].t_start_s != 0:
            raise ValueError("phases[0].t_start_s: the first phase must start at 0")
        group_ids = {g.id for g in self.groups}
        for k, ph in enumerate(self.phases):
            if k and ph.t_start_s <= self.phases[k - 1].t_start_s:
                raise ValueError(f"phases[{k}].t_start_s: phases must start in increasing order")
            if ph.t_start_s >= self.duration_s:
                raise ValueError(f"phases[{k}].t_start_s: starts after the end of the run ({self.duration_s} s)")
            for gid in ph.formations:
                if gid not in group_ids:
                    raise ValueError(f"phases[{k}].formations: unknown group {gid!r}")
            for g in self.groups:
                if g.id not in ph.formations:
                    raise ValueError(f"phases[{k}].formations: no formation for group {g.id!r}")
                f = ph.formations[g.id]
                if isinstance(f, OffsetsFormation) and len(f.offsets_m) != len(g.agents):
                    raise ValueError(
                        f"phases[{k}].formations.{g.id}.offsets_m: {len(f.offsets_m)} offsets for {len(g.agents)} agents"
                    )

    def _check_periods(self) -> None:
        """The control period fits in the run; for the rigid body, the physics step divides the attitude
        period."""
        if self.control.period_s > self.duration_s:
            raise ValueError("control.period_s: longer than the run")
        if self.vehicle.model == "rigid_body":
            n_att = 1.0 / (self.vehicle.attitude_hz * self.vehicle.physics_dt_s)  # bounded: 1e-2 .. 1e5
            if abs(n_att - round(n_att)) > 1e-9:
                raise ValueError(
                    f"vehicle.physics_dt_s: {self.vehicle.physics_dt_s} s does not divide the attitude period "
                    f"1/{self.vehicle.attitude_hz} s"
                )

    def _check_start_positions(self) -> None:
        """No pair of start positions closer than Rs."""
        if len(self.agents) < 2:
            return
        import numpy as np
        from scipy.spatial import cKDTree

        P = np.array([[a.start_m[0], a.start_m[1], -a.altitude_m] for a in self.agents])
        close = cKDTree(P).query_pairs(self.avoidance.Rs_m, output_type="ndarray")
        if len(close):
            i, j = close[0]
            d = float(np.linalg.norm(P[i] - P[j]))
            raise ValueError(
                f"agents: start positions of {self.agents[i].id!r} and {self.agents[j].id!r} are {d:.3f} m apart, "
                f"closer than Rs = {self.avoidance.Rs_m} m ({len(close)} such pair(s))"
            )


def _some(names, n: int = 10) -> str:
    """At most ``n`` names, sorted, for a message."""
    names = sorted(names)
    more = f" and {len(names) - n} more" if len(names) > n else ""
    return ", ".join(names[:n]) + more


def group_graph(g: GroupConfig) -> tuple[np.ndarray, np.ndarray]:
    """Adjacency ``W`` and pinning vector ``g`` of a group, in the group's agent order."""
    import numpy as np

    from encircle.control.graph import topology_adjacency

    idx = {a: k for k, a in enumerate(g.agents)}
    edges = [(idx[r], idx[s], w) for r, s, w in g.topology.edges]
    W = topology_adjacency(g.topology.type, len(g.agents), edges)
    if g.pinning == "all":
        gvec = np.ones(len(g.agents))
    elif isinstance(g.pinning, list):
        gvec = np.array([1.0 if a in g.pinning else 0.0 for a in g.agents])
    else:
        gvec = np.array([float(g.pinning.get(a, 0.0)) for a in g.agents])
    return W, gvec


# ------------------------------------------------------------------------------------------ messages
# C0 and C1 control characters and the Unicode line/paragraph separators: every character at which
# str.splitlines() or a terminal could break a line
_CTRL = {i: (f"\\x{i:02x}" if i < 0x100 else f"\\u{i:04x}") for i in (*range(0x20), *range(0x7F, 0xA0), 0x2028, 0x2029)}


def one_line(text: str) -> str:
    """``text`` with line breaks and other control characters escaped, so that it prints as one line."""
    return str(text).translate(_CTRL)


def _is_label(part) -> bool:
    # pydantic adds union members and validator kinds to an error's location: "list[str]", "literal['all']",
    # "function-after[...]"; they are not keys of the file
    return isinstance(part, str) and "[" in part


def _field_path(loc: tuple, data: Any) -> str:
    """The error's location as a path into the file (``agents[1].start_m[0]``): the union tags and member
    labels pydantic adds to a location are dropped by walking the input along it."""
    out: list[str] = []
    cur, known = data, data is not None
    for k, part in enumerate(loc):
        nxt = loc[k + 1] if k + 1 < len(loc) else None
        if known and isinstance(cur, dict):
            if part in cur:
                cur = cur[part]
            elif _is_label(part) or part == cur.get("type") or (nxt is not None and nxt in cur):
                continue  # a member of a discriminated or plain union
            else:
                known = False  # a missing field
        elif known and isinstance(cur, (list, tuple)) and isinstance(part, int) and 0 <= part < len(cur):
            cur = cur[part]
        elif known and isinstance(part, str):
            continue  # a union member's label under a list or a scalar (no field has that name there)
        else:
            known = False
        name = str(part) if part != "" else "''"
        out.append(f"[{part}]" if isinstance(part, int) else ("." if out else "") + name)
    return "".join(out)


def format_validation_error(source: str, exc: ValidationError, data: Any = None, max_fields: int = 3) -> str:
    """One line: ``SOURCE: FIELD: REASON; FIELD: REASON (and N more)``."""
    by_field: dict[str, list[str]] = {}
    for err in exc.errors(include_url=False, include_input=False, include_context=False):
        msg = err["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        if err["type"] == "extra_forbidden":
            msg = "unknown field (typo?)"
        path = _field_path(tuple(err["loc"]), data)
        reasons = by_field.setdefault(path, [])
        if msg not in reasons:
            reasons.append(msg)
    parts = []
    for path, reasons in list(by_field.items())[:max_fields]:
        reason = " | ".join(reasons)
        parts.append(f"{path}: {reason}" if path else reason)  # model-level messages start with their field
    more = len(by_field) - max_fields
    text = "; ".join(parts) + (f" (and {more} more field(s))" if more > 0 else "")
    return one_line(f"{source}: {text}")


# -------------------------------------------------------------------------------------------- loading
def builtin_scenarios_dir() -> Path:
    return Path(str(resources.files("encircle") / "scenarios"))


def list_builtin_scenarios() -> list[str]:
    return sorted(p.stem for p in builtin_scenarios_dir().glob("*.yaml"))


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A path to a YAML file, or the name of a built-in scenario (``scenarios/NAME.yaml``)."""
    p = Path(name_or_path)
    try:
        exists = p.exists()
    except (OSError, ValueError) as exc:  # a name too long, an embedded NUL
        raise ScenarioError(one_line(f"{name_or_path}: not a usable path ({exc})")) from None
    if p.suffix in (".yaml", ".yml") or exists:
        if not exists:
            raise ScenarioError(one_line(f"{p}: no such file"))
        if not p.is_file():
            raise ScenarioError(one_line(f"{p}: not a regular file"))
        return p
    cand = builtin_scenarios_dir() / f"{name_or_path}.yaml"
    if str(name_or_path) in list_builtin_scenarios():
        return cand
    raise ScenarioError(
        one_line(f"{name_or_path}: neither a file nor a built-in scenario (built-in: {', '.join(list_builtin_scenarios())})")
    )


def _yaml_error(path, exc: yaml.YAMLError) -> ScenarioError:
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc)
    where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
    context = getattr(exc, "context", None)
    reason = f"{context}: {problem}" if context else problem
    return ScenarioError(one_line(f"{path}: not valid YAML: {' '.join(str(reason).split())}{where}"))


def _event_line(ev: yaml.Event) -> str:
    """The 1-based line of a parser event (the parser always sets ``start_mark``; ``?`` if not)."""
    return str(ev.start_mark.line + 1) if ev.start_mark is not None else "?"


def _check_events(path, text: str) -> None:
    """Nesting depth and duplicate keys of the YAML document, from the parser's event stream (no
    recursion), before the document is built."""
    starts = (yaml.MappingStartEvent, yaml.SequenceStartEvent)
    ends = (yaml.MappingEndEvent, yaml.SequenceEndEvent)
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    stack: list[dict | None] = []  # per open collection: a mapping's keys so far and whether a key comes next
    for ev in yaml.parse(text, Loader=loader):
        if isinstance(ev, ends):
            stack.pop()
            continue
        if not isinstance(ev, (*starts, yaml.ScalarEvent, yaml.AliasEvent)):
            continue
        top = stack[-1] if stack else None
        if top is not None:
            if top["key_next"] and isinstance(ev, yaml.ScalarEvent):
                if ev.value in top["keys"]:
                    raise ScenarioError(
                        one_line(f"{path}: duplicate key {ev.value!r} (line {_event_line(ev)}); each field may appear once")
                    )
                top["keys"].add(ev.value)
            top["key_next"] = not top["key_next"]
        if isinstance(ev, starts):
            if len(stack) >= MAX_DEPTH:
                raise ScenarioError(f"{one_line(path)}: nested more than {MAX_DEPTH} levels deep (line {_event_line(ev)})")
            stack.append({"keys": set(), "key_next": True} if isinstance(ev, yaml.MappingStartEvent) else None)


def check_structure(data: Any, source: str) -> None:
    """Raise :class:`ScenarioError` if ``data`` is nested deeper than ``MAX_DEPTH`` or holds more than
    ``MAX_NODES`` values (shared sub-trees, as YAML aliases make them, count at every use)."""
    stack = [(data, 0)]
    n = 0
    while stack:
        node, d = stack.pop()
        n += 1
        if n > MAX_NODES:
            raise ScenarioError(one_line(f"{source}: more than {MAX_NODES} values (aliases count at every use)"))
        children: list[Any] | tuple[Any, ...]
        if isinstance(node, dict):
            children = list(node.keys()) + list(node.values())
        elif isinstance(node, (list, tuple)):
            children = node
        else:
            continue
        if d + 1 > MAX_DEPTH and children:
            raise ScenarioError(one_line(f"{source}: nested more than {MAX_DEPTH} levels deep"))
        stack.extend((c, d + 1) for c in children)


def read_scenario_file(path: str | Path) -> dict:
    """The raw mapping of a scenario file: at most ``MAX_FILE_BYTES`` of UTF-8 YAML, not nested deeper than
    ``MAX_DEPTH``, at most ``MAX_NODES`` values, a mapping at the top. Raises :class:`ScenarioError`."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(one_line(f"{path}: cannot read: {exc.strerror or exc}")) from None
    if len(raw) > MAX_FILE_BYTES:
        raise ScenarioError(one_line(f"{path}: larger than {MAX_FILE_BYTES // 2**20} MiB, not a scenario file"))
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            one_line(
                f"{path}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}); a scenario is a YAML text file"
            )
        ) from None
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    try:
        _check_events(path, text)
        data = yaml.load(text, Loader=loader)
    except yaml.YAMLError as exc:
        raise _yaml_error(path, exc) from None
    except RecursionError:
        raise ScenarioError(one_line(f"{path}: nested too deeply")) from None
    if data is None:
        raise ScenarioError(one_line(f"{path}: empty file: top level must be a mapping of fields"))
    if not isinstance(data, dict):
        raise ScenarioError(one_line(f"{path}: top level must be a mapping of fields, not a {_kind(data)}"))
    check_structure(data, str(path))
    return data


def _kind(x: Any) -> str:
    return {list: "list", str: "string", int: "number", float: "number", bool: "boolean"}.get(type(x), type(x).__name__)


def load_scenario_dict(data: dict, source: str = "<dict>") -> Scenario:
    """Validate a raw scenario mapping; raises :class:`ScenarioError` (one line: source, field, reason)."""
    if not isinstance(data, dict):
        raise ScenarioError(one_line(f"{source}: top level must be a mapping of fields, not a {_kind(data)}"))
    check_structure(data, source)
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(format_validation_error(source, exc, data)) from None
    except RecursionError:
        raise ScenarioError(one_line(f"{source}: nested too deeply")) from None


def load_scenario(name_or_path: str | Path, overrides: dict | None = None) -> Scenario:
    """Load and validate a scenario; raises :class:`ScenarioError` with file, field and reason."""
    path = resolve_scenario_path(name_or_path)
    data = read_scenario_file(path)
    if overrides:
        data = apply_overrides(data, overrides, str(path))
    return load_scenario_dict(data, str(path))


def apply_overrides(data: dict, overrides: dict, source: str = "--set") -> dict:
    """Set dotted paths (``avoidance.form``, ``groups.0.topology``) in a copy of the raw scenario dict.
    A path that does not fit the data (an index into a mapping, past a list's end, through a number)
    raises :class:`ScenarioError`."""
    import copy

    check_structure(data, source)
    out = copy.deepcopy(data)
    for path, value in overrides.items():
        keys = str(path).split(".")
        if not all(keys):
            raise ScenarioError(one_line(f"--set {path}: empty field name in the path"))
        cur = out
        for depth, k in enumerate(keys):
            last = depth == len(keys) - 1
            where = ".".join(keys[: depth + 1])
            if isinstance(cur, list):
                try:
                    i = int(k)
                except ValueError:
                    raise ScenarioError(
                        one_line(
                            f"--set {path}: {where!r}: {'.'.join(keys[:depth]) or 'the scenario'} is a list, "
                            f"expected an index 0..{len(cur) - 1}"
                        )
                    ) from None
                if not -len(cur) <= i < len(cur):
                    raise ScenarioError(one_line(f"--set {path}: index {i} out of range (the list has {len(cur)} items)"))
                if last:
                    cur[i] = value
                else:
                    cur = cur[i]
            elif isinstance(cur, dict):
                if last:
                    cur[k] = value
                else:
                    nxt = cur.setdefault(k, {})
                    if nxt is None:
                        nxt = cur[k] = {}
                    cur = nxt
            else:
                prev = ".".join(keys[:depth])
                raise ScenarioError(one_line(f"--set {path}: {prev} is a {_kind(cur)}, it has no field {k!r}"))
    return out
