"""Scenario files: YAML validated by pydantic (every field documented; unknown keys are errors).

Positions are given as ``[north, east]`` in metres in the local NED frame of the ground station plus an
``altitude_m`` (positive up); angles at this user-facing edge are in degrees and named ``_deg``.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Annotated, Literal, Union

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from encircle.control.gains import GainDesignError, design_gains
from encircle.control.graph import TopologyError, check_spanning_tree, pinned_laplacian, topology_adjacency
from encircle.perception.noise import LocalizationNoiseProfile
from encircle.perception.target_filter import TargetFilterConfig

NE = tuple[float, float]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# --------------------------------------------------------------------------------------------- vehicle
class VehicleConfig(Strict):
    """Vehicle model and its limits (DESIGN §3.1)."""

    model: Literal["rigid_body", "point_mass"] = Field("rigid_body", description="rigid_body (Eqs. 1-3) or point_mass (Eq. 4)")
    mass_kg: float = Field(1.5, gt=0, description="vehicle mass")
    inertia_kgm2: tuple[float, float, float] = Field((0.029, 0.029, 0.055), description="diag(J)")
    max_tilt_deg: float = Field(35.0, gt=0, lt=80, description="tilt limit of the thrust vector")
    thrust_to_weight: float = Field(2.0, gt=1.0, description="maximum thrust / weight")
    max_accel_mps2: float = Field(6.0, gt=0, description="norm limit on the combined acceleration command")
    max_speed_mps: float = Field(15.0, gt=0, description="physical speed limit, also used to validate messages")
    attitude_hz: float = Field(250.0, gt=0, description="attitude controller rate")
    physics_dt_s: float = Field(0.004, gt=0, le=0.01, description="RK4 step of the rigid-body model (divides the attitude period; a control period may end between two steps)")
    attitude_omega_rad_s: float = Field(18.0, gt=0, description="attitude loop natural frequency")
    attitude_zeta: float = Field(0.9, gt=0, description="attitude loop damping ratio")
    motor_tau_s: float = Field(0.02, gt=0, description="first-order thrust lag")
    backend: Literal["numpy", "numba"] = Field("numpy", description="numpy (reference) or numba (compiled kernels, same numbers)")

    @field_validator("inertia_kgm2")
    @classmethod
    def _pos_inertia(cls, v):
        if min(v) <= 0:
            raise ValueError("inertia entries must be > 0")
        return v


# ------------------------------------------------------------------------------------------- avoidance
class AvoidanceConfig(Strict):
    """Collision avoidance between every pair of quadrotors (Eq. 5, DESIGN §3.2)."""

    method: Literal["hooke", "none"] = Field("hooke", description="hooke (the paper's) or none")
    form: Literal["paper", "continuous"] = Field("paper", description="paper: Eq. 5; continuous: spring zero at Rc")
    Rc_m: float = Field(2.2, gt=0, description="avoidance range")
    Rs_m: float = Field(1.3, gt=0, description="safety distance")
    alpha: float = Field(10.0, ge=0, description="spring coefficient α (m³/s²)")
    beta: float = Field(2.0, ge=0, description="damping coefficient β (1/s)")
    min_gap_m: float = Field(0.02, gt=0, description="lower bound on d − Rs (keeps the spring finite)")
    backend: Literal["numpy", "numba"] = Field("numpy", description="numpy (reference) or numba kernels for Eq. 5 and the control law")

    @model_validator(mode="after")
    def _rs_lt_rc(self):
        if self.Rs_m >= self.Rc_m:
            raise ValueError(f"Rs_m ({self.Rs_m}) must be smaller than Rc_m ({self.Rc_m})")
        return self


# ------------------------------------------------------------------------------------------- control
class GainsConfig(Strict):
    """Consensus gains μ = [k_p, k_v]: given, or designed from η (and τ) per group (Theorem 2)."""

    kp: float | None = Field(None, lt=0, description="position gain (negative)")
    kv: float | None = Field(None, lt=0, description="velocity gain (negative)")
    eta: float = Field(1.0, gt=0, description="decay rate for the design: modes ≤ -η/2")
    tau: float | None = Field(None, gt=0, description="τ > 1/(2φ); default 1.2/(2φ)")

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

    period_s: float = Field(0.05, gt=0, description="control period (20 Hz in the paper)")
    gamma1: float = Field(1.0, ge=0, description="weight γ1 of the formation-tracking term")
    gamma2: float = Field(1.0, ge=0, description="weight γ2 of the collision-avoidance term")
    altitude_kp: float = Field(-2.0, lt=0, description="altitude-hold position gain")
    altitude_kv: float = Field(-2.5, lt=0, description="altitude-hold velocity gain")
    target_accel_feedforward: bool = Field(False, description="feed the target's acceleration forward")
    gains: GainsConfig = Field(default_factory=GainsConfig, description="consensus gains, or `auto`")

    @field_validator("gains", mode="before")
    @classmethod
    def _auto(cls, v):
        if v == "auto" or v is None:
            return {}
        return v


# --------------------------------------------------------------------------------------------- noise
class NoiseConfig(Strict):
    """Sensor noise on what each agent knows of itself (and publishes)."""

    position_sigma_m: tuple[float, float] = Field((0.02, 0.03), description="RTK-like σ, (horizontal, vertical)")
    position_rate_hz: float = Field(20.0, gt=0, description="position fix rate (sample and hold)")
    velocity_sigma_mps: float = Field(0.02, ge=0, description="σ per axis")
    attitude_sigma_deg: float = Field(0.0, ge=0, description="σ per axis on the attitude estimate")

    @field_validator("position_sigma_m")
    @classmethod
    def _nonneg(cls, v):
        if min(v) < 0:
            raise ValueError("sigmas must be >= 0")
        return v


# ------------------------------------------------------------------------------------------- targets
class StaticTraj(Strict):
    type: Literal["static"]
    position_m: NE = Field(description="[north, east]")
    heading_deg: float = 0.0


class ConstantVelocityTraj(Strict):
    type: Literal["constant_velocity"]
    start_m: NE
    velocity_mps: NE
    t0_s: float = Field(0.0, ge=0, description="time the target starts moving")


class CircleTraj(Strict):
    type: Literal["circle"]
    center_m: NE
    radius_m: float = Field(gt=0)
    speed_mps: float = Field(gt=0)
    phase_deg: float = 0.0
    clockwise: bool = False


class WaypointsTraj(Strict):
    type: Literal["waypoints"]
    points_m: list[NE] = Field(min_length=2)
    speed_mps: float = Field(gt=0)
    loop: bool = False
    t0_s: float = Field(0.0, ge=0)


class SmoothRandomTraj(Strict):
    type: Literal["smooth_random"]
    start_m: NE
    mean_velocity_mps: NE = (0.0, 0.0)
    wander_speed_mps: float = Field(0.5, ge=0)
    seed: int = 0
    min_period_s: float = Field(15.0, gt=0)
    max_period_s: float = Field(60.0, gt=0)


Trajectory = Annotated[
    Union[StaticTraj, ConstantVelocityTraj, CircleTraj, WaypointsTraj, SmoothRandomTraj], Field(discriminator="type")
]


class TargetConfig(Strict):
    id: str
    trajectory: Trajectory
    size_m: tuple[float, float, float] = Field((4.5, 1.8, 1.5), description="length, width, height (vehicle)")


# ------------------------------------------------------------------------------------- agents/groups
class ReconHover(Strict):
    """Hover at the start position."""

    type: Literal["hover"]


class ReconCircle(Strict):
    """Circle a point at constant speed (yaw stays fixed)."""

    type: Literal["circle"]
    center_m: NE
    radius_m: float = Field(gt=0)
    speed_mps: float = Field(gt=0)
    clockwise: bool = False


class ReconFollow(Strict):
    """Keep a target in the middle of the image: stand off behind the (estimated) target along the
    quadrotor's fixed yaw, at ``standoff_m`` (default: (altitude − target centre height) / tan(tilt))."""

    type: Literal["follow"]
    target: str
    standoff_m: float | None = Field(None, gt=0)


ReconPath = Annotated[Union[ReconHover, ReconCircle, ReconFollow], Field(discriminator="type")]


class AgentConfig(Strict):
    id: str
    role: Literal["hunter", "recon"] = "hunter"
    start_m: NE = Field(description="start [north, east]")
    altitude_m: float = Field(gt=0, description="start altitude and altitude set-point (m above ground)")
    yaw_deg: float = Field(0.0, description="yaw, held fixed (the paper fixes it)")
    path: ReconPath | None = Field(None, description="reconnaissance path: hover (default), circle or follow")


class TopologyConfig(Strict):
    """Communication graph inside a group. ``edges`` are ``[receiver, sender, weight]`` by agent id."""

    type: Literal["complete", "ring", "directed_ring", "chain", "star", "edges", "none"] = "ring"
    edges: list[tuple[str, str, float]] = Field(default_factory=list)


class GroupConfig(Strict):
    id: str
    target: str = Field(description="id of the target this group tracks")
    agents: list[str] = Field(min_length=1)
    topology: TopologyConfig = Field(default_factory=TopologyConfig)
    pinning: Union[Literal["all"], list[str], dict[str, float]] = Field(
        "all", description="who receives the target state: all, a list of ids, or {id: weight}"
    )

    @field_validator("topology", mode="before")
    @classmethod
    def _short(cls, v):
        return {"type": v} if isinstance(v, str) else v


class CircleFormation(Strict):
    type: Literal["circle"]
    radius_m: float = Field(gt=0)
    phase_deg: float = Field(0.0, description="angle of slot 0 from north, towards east")
    rotation_deg_s: float = Field(0.0, description="rotation rate of the circle")


class ArcBehindFormation(Strict):
    type: Literal["arc_behind"]
    radius_m: float = Field(gt=0)
    span_deg: float = Field(120.0, gt=0, le=360)


class LineBehindFormation(Strict):
    type: Literal["line_behind"]
    distance_m: float = Field(gt=0)
    spacing_m: float = Field(gt=0)
    orientation: Literal["abreast", "column"] = "abreast"


class OffsetsFormation(Strict):
    type: Literal["offsets"]
    offsets_m: list[NE]
    frame: Literal["world", "target"] = Field("world", description="world: [north, east]; target: [forward, right]")


Formation = Annotated[
    Union[CircleFormation, ArcBehindFormation, LineBehindFormation, OffsetsFormation], Field(discriminator="type")
]


class PhaseConfig(Strict):
    t_start_s: float = Field(ge=0)
    speed_cap_mps: float | None = Field(None, gt=0, description="horizontal speed cap (None lifts it)")
    assignment: Literal["given", "optimal"] = Field("given", description="slot assignment at the phase start")
    formations: dict[str, Formation] = Field(description="formation per group id")


class MetricsConfig(Strict):
    encirclement_threshold_m: float = Field(0.5, gt=0, description="tracking error threshold (DESIGN §5)")
    contact_distance_m: float = Field(0.4, gt=0, description="physical contact distance between quadrotors")
    localization_warmup_s: float = Field(2.0, ge=0, description="localization errors are reported after this settling time")


class BaselinesConfig(Strict):
    """Parameters of the comparison methods (defaults: see README "Method comparison")."""

    apf_k_rep: float = Field(60.0, ge=0, description="APF repulsive gain (m³/s²)")
    apf_d0_m: float = Field(2.2, gt=0, description="APF influence distance (= Rc)")
    orca_radius_m: float = Field(0.65, gt=0, description="ORCA agent radius (Rs/2: radii sum = Rs)")
    orca_time_horizon_s: float = Field(2.0, gt=0, description="ORCA time horizon τ")
    orca_v_max_mps: float = Field(3.0, gt=0, description="ORCA maximum speed")
    cbf_gamma: float = Field(1.0, gt=0, description="CBF class-K gain (cubic)")
    cbf_a_brake_mps2: float = Field(3.0, gt=0, description="braking acceleration assumed by the barrier")
    cbf_a_max_mps2: float | None = Field(None, gt=0, description="per-axis box on the CBF command (None: none)")


class YoloPathConfig(Strict):
    """The full render -> YOLOv5s path (small runs): which reconnaissance agents use it and how often."""

    model: str | None = Field(None, description="ONNX file; None = the shipped default model")
    sources: list[str] | None = Field(None, description="recon ids that render + run YOLO (None = all)")
    every_n: int = Field(1, ge=1, description="run the detector every n control periods")
    conf_threshold: float = Field(0.25, gt=0, lt=1)
    association_px: float = Field(40.0, gt=0, description="a detection is labelled with the target whose true centre projects within this many px (simulation only, for metrics)")
    localize: Literal["box_fit", "centre"] = Field(
        "box_fit", description="box_fit: fit a class-sized 3-D box to the detected box (perception/boxfit.py); centre: the box "
        "centre pixel through Eqs. 37-41")


class PerceptionConfig(Strict):
    """Reconnaissance: detect -> localize (Eqs. 37-41) -> filter; hunters use the estimate (DESIGN §3.6-3.7)."""

    detector: Literal["camera_model", "yolo"] = Field("camera_model", description="camera_model (swarm scale) or yolo (render -> YOLOv5s)")
    profile: LocalizationNoiseProfile = Field(default_factory=LocalizationNoiseProfile, description="camera, detection and pose errors")
    filter: TargetFilterConfig = Field(default_factory=TargetFilterConfig, description="target Kalman filter and tracker")
    iota_ht: float = Field(0.5, gt=0, le=1, description="target-centre height fraction ι_ht (Eq. 40)")
    hunters_use_estimate: bool = Field(True, description="False: hunters get the true target state (perception still runs)")
    yolo: YoloPathConfig = Field(default_factory=YoloPathConfig)
    frames_to_save: int = Field(4, ge=0, description="rendered detection frames with boxes written to the output")


class LogConfig(Strict):
    decimation: int = Field(1, ge=1, description="keep one control period in this many in the time series")
    store: Literal["auto", "memory", "disk"] = Field(
        "auto", description="where the time series live during the run: memory (numpy arrays), disk (.npy files "
        "written as the run goes, memory-mapped; RAM stays O(N)), auto = disk when the in-memory log would exceed "
        "max_memory_mb")
    max_memory_mb: float = Field(512.0, gt=0, description="store=auto: in-memory log size above which the log goes to disk")
    dir: str | None = Field(None, description="store=disk: folder for the .npy files (default: a new temporary folder; "
                                              "`encircle run` moves them to OUT/log when the run is written)")
    animation: bool = Field(True, description="write an animation of the run")
    plots: bool = Field(True, description="write the figures")


# ------------------------------------------------------------------------------------------ scenario
class ScenarioError(ValueError):
    """A scenario that cannot be run; ``str()`` names the file, the field and the reason."""


class Scenario(Strict):
    """A complete experiment. Unknown keys are errors."""

    name: str
    description: str = ""
    seed: int = 0
    duration_s: float = Field(gt=0)
    vehicle: VehicleConfig = Field(default_factory=VehicleConfig)
    avoidance: AvoidanceConfig = Field(default_factory=AvoidanceConfig)
    control: ControlConfig = Field(default_factory=ControlConfig)
    noise: NoiseConfig = Field(default_factory=NoiseConfig)
    targets: list[TargetConfig] = Field(min_length=1)
    agents: list[AgentConfig] = Field(min_length=1)
    groups: list[GroupConfig] = Field(min_length=1)
    phases: list[PhaseConfig] = Field(min_length=1)
    metrics: MetricsConfig = Field(default_factory=MetricsConfig)
    log: LogConfig = Field(default_factory=LogConfig)
    perception: PerceptionConfig | None = Field(None, description="reconnaissance loop; None = hunters get the true target state")
    method: Literal["proposed", "hooke-continuous", "apf", "leader-follower", "orca", "cbf"] = Field(
        "proposed", description="formation law + avoidance (the paper's method is `proposed`)"
    )
    baselines: BaselinesConfig = Field(default_factory=BaselinesConfig)

    @model_validator(mode="after")
    def _cross_checks(self):
        def dup(ids, what):
            seen = set()
            for i in ids:
                if i in seen:
                    raise ValueError(f"{what}: duplicate id {i!r}")
                seen.add(i)

        dup([a.id for a in self.agents], "agents")
        dup([t.id for t in self.targets], "targets")
        dup([g.id for g in self.groups], "groups")
        agents = {a.id: a for a in self.agents}
        targets = {t.id for t in self.targets}
        member: dict[str, str] = {}
        for gi, g in enumerate(self.groups):
            if g.target not in targets:
                raise ValueError(f"groups[{gi}].target: unknown target {g.target!r} (known: {sorted(targets)})")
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
            if isinstance(g.pinning, dict) and any(w <= 0 for w in g.pinning.values()):
                raise ValueError(f"groups[{gi}].pinning: weights must be > 0")
            for e in g.topology.edges:
                for who in e[:2]:
                    if who not in names:
                        raise ValueError(f"groups[{gi}].topology.edges: {who!r} is not in group {g.id!r}")
            try:
                W, gvec = group_graph(g)
                check_spanning_tree(W, gvec, g.agents, target=g.target)
            except TopologyError as exc:
                raise ValueError(f"groups[{gi}].topology: {exc}") from None
            if self.control.gains.auto:
                try:
                    design_gains(pinned_laplacian(W, gvec), self.control.gains.eta, self.control.gains.tau)
                except GainDesignError as exc:
                    raise ValueError(f"control.gains (group {g.id!r}): {exc}") from None
        for ai, a in enumerate(self.agents):
            if a.path is not None and a.role != "recon":
                raise ValueError(f"agents[{ai}].path: only reconnaissance agents (role: recon) fly a path")
            if isinstance(a.path, ReconFollow) and a.path.target not in targets:
                raise ValueError(f"agents[{ai}].path.target: unknown target {a.path.target!r}")
        if self.perception is not None and not any(a.role == "recon" for a in self.agents):
            raise ValueError("perception: needs at least one agent with role: recon")
        if self.perception is not None and self.perception.yolo.sources:
            recon = {a.id for a in self.agents if a.role == "recon"}
            for s_ in self.perception.yolo.sources:
                if s_ not in recon:
                    raise ValueError(f"perception.yolo.sources: {s_!r} is not a reconnaissance agent")
        hunters = [a.id for a in self.agents if a.role == "hunter"]
        lost = [h for h in hunters if h not in member]
        if lost:
            raise ValueError(f"groups: hunter(s) {', '.join(lost)} belong to no group")
        # start positions: no pair closer than Rs
        P = np.array([[a.start_m[0], a.start_m[1], -a.altitude_m] for a in self.agents])
        if len(P) > 1:
            from scipy.spatial import cKDTree

            close = cKDTree(P).query_pairs(self.avoidance.Rs_m, output_type="ndarray")
            if len(close):
                i, j = close[0]
                d = float(np.linalg.norm(P[i] - P[j]))
                raise ValueError(
                    f"agents: start positions of {self.agents[i].id!r} and {self.agents[j].id!r} are {d:.3f} m apart, "
                    f"closer than Rs = {self.avoidance.Rs_m} m ({len(close)} such pair(s))"
                )
        # phases
        if self.phases[0].t_start_s != 0:
            raise ValueError("phases[0].t_start_s: the first phase must start at 0")
        for k, ph in enumerate(self.phases):
            if k and ph.t_start_s <= self.phases[k - 1].t_start_s:
                raise ValueError(f"phases[{k}].t_start_s: phases must start in increasing order")
            if ph.t_start_s >= self.duration_s:
                raise ValueError(f"phases[{k}].t_start_s: starts after the end of the run ({self.duration_s} s)")
            for gid in ph.formations:
                if gid not in {g.id for g in self.groups}:
                    raise ValueError(f"phases[{k}].formations: unknown group {gid!r}")
            for g in self.groups:
                if g.id not in ph.formations:
                    raise ValueError(f"phases[{k}].formations: no formation for group {g.id!r}")
                f = ph.formations[g.id]
                if isinstance(f, OffsetsFormation) and len(f.offsets_m) != len(g.agents):
                    raise ValueError(
                        f"phases[{k}].formations.{g.id}.offsets_m: {len(f.offsets_m)} offsets for {len(g.agents)} agents"
                    )
        if self.control.period_s > self.duration_s:
            raise ValueError("control.period_s: longer than the run")
        if self.vehicle.model == "rigid_body":
            n_att = 1.0 / (self.vehicle.attitude_hz * self.vehicle.physics_dt_s)
            if abs(n_att - round(n_att)) > 1e-9:
                raise ValueError(
                    f"vehicle.physics_dt_s: {self.vehicle.physics_dt_s} s does not divide the attitude period "
                    f"1/{self.vehicle.attitude_hz} s")
        return self


def group_graph(g: GroupConfig) -> tuple[np.ndarray, np.ndarray]:
    """Adjacency ``W`` and pinning vector ``g`` of a group, in the group's agent order."""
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


def _format_validation_error(source: str, exc: ValidationError) -> str:
    lines = [f"{source}: invalid scenario ({exc.error_count()} error(s))"]
    for err in exc.errors():
        loc = ".".join(str(x) for x in err["loc"]) or "(scenario)"
        msg = err["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        if err["type"] == "extra_forbidden":
            msg = "unknown field (typo?)"
        lines.append(f"  {loc}: {msg}")
    return "\n".join(lines)


def builtin_scenarios_dir() -> Path:
    return Path(str(resources.files("encircle") / "scenarios"))


def list_builtin_scenarios() -> list[str]:
    return sorted(p.stem for p in builtin_scenarios_dir().glob("*.yaml"))


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A path to a YAML file, or the name of a built-in scenario (``scenarios/NAME.yaml``)."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.exists():
            raise ScenarioError(f"{p}: no such file")
        return p
    cand = builtin_scenarios_dir() / f"{name_or_path}.yaml"
    if cand.exists():
        return cand
    raise ScenarioError(f"{name_or_path}: neither a file nor a built-in scenario (built-in: {', '.join(list_builtin_scenarios())})")


def load_scenario_dict(data: dict, source: str = "<dict>") -> Scenario:
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(_format_validation_error(source, exc)) from None


def load_scenario(name_or_path: str | Path, overrides: dict | None = None) -> Scenario:
    """Load and validate a scenario; raises :class:`ScenarioError` with file, field and reason."""
    path = resolve_scenario_path(name_or_path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: top level must be a mapping of fields")
    if overrides:
        data = apply_overrides(data, overrides)
    return load_scenario_dict(data, str(path))


def apply_overrides(data: dict, overrides: dict) -> dict:
    """Set dotted paths (``avoidance.form``, ``groups.0.topology``) in a copy of the raw scenario dict."""
    import copy

    out = copy.deepcopy(data)
    for path, value in overrides.items():
        keys = path.split(".")
        cur = out
        for k in keys[:-1]:
            if isinstance(cur, list):
                cur = cur[int(k)]
            else:
                cur = cur.setdefault(k, {})
        last = keys[-1]
        if isinstance(cur, list):
            cur[int(last)] = value
        else:
            cur[last] = value
    return out
