"""A flight controller over MAVLink (pymavlink) behind :class:`~encircle.flight.link.VehicleLink`:
ArduPilot (ArduCopter, :class:`ArduPilotLink`) and PX4 (:class:`PX4Link`, offboard).

Own state. ``GLOBAL_POSITION_INT`` (latitude, longitude, altitude, NED velocity) converted to NED about
the scenario origin with pymap3d (:mod:`encircle.geodesy`, the same conversion as the MQTT STATE messages),
attitude from ``ATTITUDE`` (ZYX roll/pitch/yaw), estimator health from ``EKF_STATUS_REPORT`` (ArduPilot),
GPS fix from ``GPS_RAW_INT``, pre-arm state from ``SYS_STATUS``, landed state from ``EXTENDED_SYS_STATE``.
Each sample carries the autopilot's ``time_boot_ms``; the autopilot clock is mapped to the agent's clock by
the smallest (receive time − boot time) of the last second — the least-delayed recent sample, a window so that a
drifting autopilot clock is followed — and :meth:`MavlinkLink.own_state` extrapolates
the newest sample by its velocity to the time asked for (latency compensation, at most
``max_extrapolate_s``). The messages are requested with ``MAV_CMD_SET_MESSAGE_INTERVAL`` (all other
streams off) so the link carries what the agent uses.

Command, every control period, one of (``vehicle.mavlink_command`` in the scenario):

* ``attitude`` (the paper's path): Eq. 36's roll, pitch, held yaw as a quaternion and the thrust in
  ``SET_ATTITUDE_TARGET`` (type mask 7: body rates ignored). The thrust is normalized by the hover
  thrust: ``T / (m g) · hover``. ``hover`` starts at the autopilot's parameter (``MOT_THST_HOVER`` on
  ArduPilot, ``MPC_THR_HOVER`` on PX4) and is then estimated online from the vehicle's response
  (:meth:`MavlinkLink._estimate_hover`). ArduCopter reads ``thrust`` as a climb-rate demand unless
  ``GUID_OPTIONS`` bit 3 ("SetAttitudeTarget interprets thrust as thrust") is set: the link sets it and
  restores it at the end. PX4 reads it as normalized collective thrust in OFFBOARD.
* ``acceleration``: the limited U (NED, m/s²) in ``SET_POSITION_TARGET_LOCAL_NED`` (``MAV_FRAME_LOCAL_NED``,
  type mask 0x83F: position, velocity and yaw rate ignored; acceleration and yaw used). ArduCopter flies it
  in GUIDED, PX4 in OFFBOARD.

Set-point timeouts: ArduCopter's guided attitude target times out after ``GUID_TIMEOUT`` (s, default 3;
then level attitude, zero climb); PX4 leaves OFFBOARD after ``COM_OF_LOSS_T`` without set-points
(then ``COM_OBL_RC_ACT``). The GCS failsafe (ArduPilot ``FS_GCS_ENABLE``/``FS_GCS_TIMEOUT``, PX4
``NAV_DLL_ACT``/``COM_DL_LOSS_T``) acts on the agent's own HEARTBEAT (1 Hz) when the link is cut.

Flight procedure (:meth:`connect` → :meth:`prepare` → :meth:`takeoff` → :meth:`hand_over`): heartbeat;
estimator + GPS + pre-arm health (the autopilot's ``PreArm:`` texts are in the error when it refuses); the
parameters of :meth:`MavlinkLink.bridge_params` (old values restored by :meth:`close`); mode; arm
(retries); take off; then the law. Land / return / hold use the autopilot's modes. A mode change the
link did not ask for is a pilot override (or, when the autopilot announced a failsafe in a STATUSTEXT
or the link was down, the autopilot's failsafe): reported as an event, and the link stops sending
set-points — never switching back.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from encircle.control.law import Command
from encircle.flight.link import OwnFix, VehicleEvent, VehicleStatus
from encircle.geodesy import GeodeticOrigin, geodetic_to_ned

GRAVITY = 9.80665

# MAV_CMD / enums used (pymavlink's common dialect numbers, named here for readability)
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_DO_SET_MODE = 176
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_FRAME_LOCAL_NED = 1
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
MAV_LANDED_STATE_ON_GROUND = 1

#: SET_ATTITUDE_TARGET type mask: body roll, pitch and yaw rates ignored (quaternion + thrust used)
ATTITUDE_TYPE_MASK = 0b0000_0111
#: SET_POSITION_TARGET_LOCAL_NED type mask: position (0x7), velocity (0x38) and yaw rate (0x800) ignored
ACCEL_TYPE_MASK = 0x0007 | 0x0038 | 0x0800

#: message ids the link asks for, with their rates (Hz)
STREAMS = {
    "HEARTBEAT": (0, 1.0),
    "SYS_STATUS": (1, 2.0),
    "GPS_RAW_INT": (24, 2.0),
    "ATTITUDE": (30, 25.0),
    "GLOBAL_POSITION_INT": (33, 25.0),
    "EXTENDED_SYS_STATE": (245, 2.0),
    "EKF_STATUS_REPORT": (193, 2.0),
    # SITL only (a real autopilot refuses it): the simulator's true position, velocity, attitude, for the
    # true-state metrics next to the reported-state ones; ArduPilot sends SIMSTATE (164) with it
    "SIM_STATE": (108, 10.0),
}

#: ArduCopter flight modes (custom_mode)
COPTER_MODES = {
    "STABILIZE": 0,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "LAND": 9,
    "BRAKE": 17,
    "GUIDED_NOGPS": 20,
}
COPTER_MODE_NAMES = {v: k for k, v in COPTER_MODES.items()}

#: PX4 main/sub modes → custom_mode = (main << 16) | (sub << 24)
PX4_MODES = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "AUTO.TAKEOFF": (4, 2),
    "AUTO.LOITER": (4, 3),
    "AUTO.RTL": (4, 5),
    "AUTO.LAND": (4, 6),
    "OFFBOARD": (6, 0),
}


def px4_custom_mode(name: str) -> int:
    main, sub = PX4_MODES[name]
    return (main << 16) | (sub << 24)


PX4_MODE_NAMES = {px4_custom_mode(k): k for k in PX4_MODES}

# EKF_STATUS_REPORT flags (ArduPilot): attitude, horizontal/vertical velocity, absolute horizontal and vertical
# position must be good; ``uninitialized`` (1024) and ``gps_glitch`` (32768) must be clear
EKF_NEEDED = 1 | 2 | 4 | 16 | 32
EKF_BAD = 1024 | 32768


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles (rad) → unit quaternion (w, x, y, z), MAVLink's order (body → NED)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quaternion_to_euler(q) -> tuple[float, float, float]:
    """Unit quaternion (w, x, y, z) → ZYX roll, pitch, yaw (rad)."""
    w, x, y, z = (float(c) for c in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def normalized_thrust(thrust_n: float, mass_kg: float, hover: float) -> float:
    """Eq. 36's thrust (N) as the autopilot's normalized thrust: ``T / (m g) · hover`` in [0, 1]."""
    return float(min(1.0, max(0.0, thrust_n / (mass_kg * GRAVITY) * hover)))


def attitude_target_fields(
    cmd: Command, mass_kg: float, hover: float, tilt_cos: float | None = None, min_cos: float = 0.5
) -> dict:
    """The SET_ATTITUDE_TARGET fields of the law's command (M = 1): Eq. 36's attitude and thrust.

    ``tilt_cos`` (cos φ cos θ of the vehicle's *measured* attitude): the thrust is the one whose vertical
    component is the law's, ``m (g − U_d) / (cos φ cos θ)`` (``min_cos`` bounds the division) — equal to
    Eq. 36's ``T`` once the attitude is reached; while the autopilot's attitude loop lags a fast-changing
    command it keeps the vertical acceleration the law asked for instead of climbing or sinking."""
    sp = cmd.setpoint
    q = euler_to_quaternion(float(sp.roll[0]), float(sp.pitch[0]), float(sp.yaw[0]))
    thrust = float(sp.thrust[0])
    if tilt_cos is not None:
        thrust = mass_kg * (GRAVITY - float(sp.accel[0, 2])) / max(float(tilt_cos), min_cos)
    return {
        "type_mask": ATTITUDE_TYPE_MASK,
        "q": [float(c) for c in q],
        "body_roll_rate": 0.0,
        "body_pitch_rate": 0.0,
        "body_yaw_rate": 0.0,
        "thrust": normalized_thrust(thrust, mass_kg, hover),
    }


def accel_target_fields(cmd: Command) -> dict:
    """The SET_POSITION_TARGET_LOCAL_NED fields of the law's limited acceleration U (NED) and held yaw."""
    a = cmd.setpoint.accel[0]
    return {
        "coordinate_frame": MAV_FRAME_LOCAL_NED,
        "type_mask": ACCEL_TYPE_MASK,
        "x": 0.0,
        "y": 0.0,
        "z": 0.0,
        "vx": 0.0,
        "vy": 0.0,
        "vz": 0.0,
        "afx": float(a[0]),
        "afy": float(a[1]),
        "afz": float(a[2]),
        "yaw": float(cmd.setpoint.yaw[0]),
        "yaw_rate": 0.0,
    }


def _rate_stats(times) -> dict:
    t = np.asarray(times, float)
    if len(t) < 2:
        return {"n": int(len(t))}
    g = np.diff(t)
    return {
        "n": int(len(t)),
        "rate_hz": float((len(t) - 1) / (t[-1] - t[0])),
        "gap_p50_s": float(np.percentile(g, 50)),
        "gap_p99_s": float(np.percentile(g, 99)),
        "gap_max_s": float(g.max()),
    }


def _raise_closed() -> None:
    raise ConnectionError("MAVLink TCP connection closed by the autopilot")


class FlightError(RuntimeError):
    """A step of the flight procedure failed (message names the vehicle, the step and the reason)."""


@dataclass
class _Sample:
    t_boot: float
    t_recv: float
    pos: np.ndarray
    vel: np.ndarray


class MavlinkLink:
    """Shared MAVLink machinery; :class:`ArduPilotLink` / :class:`PX4Link` add the autopilot's semantics."""

    kind = "mavlink"
    autopilot = "generic"
    flies_modes = True
    guided_mode = "GUIDED"
    land_mode = "LAND"
    rtl_mode = "RTL"
    hold_mode = "BRAKE"

    def __init__(
        self,
        url: str,
        origin: GeodeticOrigin,
        *,
        name: str = "vehicle",
        command: str = "attitude",
        mass_kg: float = 1.0,
        max_tilt_deg: float = 35.0,
        tilt_compensation: bool = True,
        source_system: int = 245,
        clock=time.time,
        link_timeout_s: float = 1.5,
        max_extrapolate_s: float = 0.3,
        params: dict[str, float] | None = None,
        stream_hz: float = 50.0,
        setpoint_hold_s: float = 0.12,
        hover_tau_s: float = 4.0,
        log=None,
    ):
        if command not in ("attitude", "acceleration"):
            raise ValueError(f"mavlink command {command!r}: attitude | acceleration")
        self.url, self.origin, self.name, self.command = url, origin, name, command
        self.mass = float(mass_kg)
        self.max_tilt_deg = float(max_tilt_deg)
        self.tilt_compensation = bool(tilt_compensation)
        self.source_system = int(source_system)
        self.clock = clock
        self.link_timeout_s, self.max_extrapolate_s = link_timeout_s, max_extrapolate_s
        self.stream_hz, self.setpoint_hold_s, self.hover_tau_s = float(stream_hz), float(setpoint_hold_s), float(hover_tau_s)
        self._latest: tuple[float, str, tuple] | None = None  # (agent clock, pymavlink sender, args after time_boot_ms)
        self._streamer: threading.Thread | None = None
        self._vz_prev: tuple[float, float] | None = None
        self._a_up = 0.0
        self._thr_cos = math.nan
        self.hover_log: list[tuple[float, float]] = []
        self.extra_params = dict(params or {})
        self._log = log or (lambda s: None)
        self._o = (origin.lat0_deg, origin.lon0_deg, origin.alt0_m)
        self.conn = None
        self._lock = threading.RLock()
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._cut = threading.Event()
        self._thread: threading.Thread | None = None
        self._events: list[VehicleEvent] = []
        self.target_system = 1
        self.target_component = 1
        self.hb_time = -math.inf
        self.custom_mode: int | None = None
        self.armed = False
        self._was_armed = False
        self.landed_state = 0
        self.ekf_flags = 0
        self.gps_fix = 0
        self.sensors_health = 0
        self.texts: deque[tuple[float, int, str]] = deque(maxlen=200)
        self.params: dict[str, float] = {}
        self._param_evt = threading.Condition(self._lock)
        self._acks: dict[int, int] = {}
        self._ack_evt = threading.Condition(self._lock)
        self._pos: _Sample | None = None
        self._euler = np.zeros(3)
        self._att_log: list[tuple[float, float, float, float]] = []  # (t_boot, roll, pitch, yaw)
        self._sim: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None  # SIM_STATE: (agent clock, pos, vel, euler)
        self._offset = math.inf  # agent clock − autopilot boot clock: the smallest in the last offset_window_s
        self._offsets: deque[tuple[float, float]] = deque()
        self.offset_window_s = 1.0  # a window, not all time: the autopilot's clock may drift (SITL under load runs slow)
        self._mode_token: object | None = None
        self._rx_times: deque[float] = deque(maxlen=400)
        self.sent: list[float] = []  # agent clock of every set-point sent, streamed ones too (rate / gap statistics)
        self.law_sent: list[float] = []  # agent clock of every new set-point from the law (one per control period)
        self.sent_att: list[tuple[float, float, float, float]] = []  # (t, roll, pitch, thrust) commanded
        self.want_mode: str | None = None
        self._want_since = -math.inf
        self.commanding = False
        self._taken_over = False
        self._link_down = False
        self._link_was_down_at = -math.inf
        self._link_back_at = -math.inf
        self._saved: dict[str, float] = {}
        self.hover = 0.5
        self._closed = False
        self._last_hb_sent = -math.inf
        self._last_reopen = -math.inf

    # ------------------------------------------------------------------------------------------ wire

    def _open(self):
        from pymavlink import mavutil

        url = self.url
        if url.startswith("serial:"):
            rest = url[len("serial:") :]
            dev, _, baud = rest.rpartition(":")
            if not dev:
                dev, baud = rest, "921600"
            from encircle.flight.serial_port import TermiosSerial

            return TermiosSerial(dev, int(baud), source_system=self.source_system, source_component=191)
        conn = mavutil.mavlink_connection(url, source_system=self.source_system, source_component=191, retries=0)
        if url.startswith("tcp:"):  # a closed socket is an error here (the reader reopens), not a printed retry loop
            conn.handle_eof = conn.handle_disconnect = _raise_closed
        return conn

    def connect(self, timeout_s: float = 60.0) -> None:
        """Open the link and wait for the autopilot's HEARTBEAT; then request the streams the agent uses."""
        end = time.time() + timeout_s
        last: Exception | None = None
        while time.time() < end:
            try:
                self.conn = self._open()
                break
            except OSError as e:  # the port is not listening yet (SITL starting): retry
                last = e
                time.sleep(0.5)
        if self.conn is None:
            raise FlightError(f"{self.name}: cannot open MAVLink {self.url} in {timeout_s:.0f} s ({last})")
        self._thread = threading.Thread(target=self._reader, name=f"mavlink-{self.name}", daemon=True)
        self._thread.start()
        self._streamer = threading.Thread(target=self._stream, name=f"mavlink-stream-{self.name}", daemon=True)
        self._streamer.start()
        while time.time() < end:
            self._heartbeat_out()
            if math.isfinite(self.hb_time):
                break
            time.sleep(0.1)
        else:
            raise FlightError(f"{self.name}: no autopilot HEARTBEAT on {self.url} in {timeout_s:.0f} s")
        self._request_streams()

    def _send(self, fn: str, *args) -> None:
        conn = self.conn
        if conn is None or self._cut.is_set():
            return
        with self._send_lock:
            try:
                getattr(conn.mav, fn)(*args)
            except OSError:
                pass  # the link is down; the reader reconnects

    def _heartbeat_out(self) -> None:
        self._send("heartbeat_send", MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 0)
        self._last_hb_sent = time.time()

    def _request_streams(self) -> None:
        self._send("request_data_stream_send", self.target_system, self.target_component, 0, 0, 0)  # all streams off
        for mid, hz in STREAMS.values():
            self.command_long(MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz, wait=False)

    def command_long(self, cmd: int, *params: float, wait: bool = True, timeout_s: float = 3.0) -> int | None:
        """COMMAND_LONG; with ``wait`` the COMMAND_ACK result (None: no answer)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        with self._lock:
            self._acks.pop(cmd, None)
        self._send("command_long_send", self.target_system, self.target_component, cmd, 0, *p)
        if not wait:
            return None
        end = time.time() + timeout_s
        with self._ack_evt:
            while cmd not in self._acks:
                left = end - time.time()
                if left <= 0:
                    return None
                self._ack_evt.wait(left)
            return self._acks[cmd]

    def _reader(self) -> None:
        """Background thread: every message in, the GCS heartbeat out (1 Hz), reconnection after a cut."""
        while not self._stop.is_set():
            if self._cut.is_set():
                time.sleep(0.05)
                self._check_link()
                continue
            conn = self.conn
            try:
                msg = conn.recv_match(blocking=True, timeout=0.1) if conn is not None else None
            except (OSError, ValueError):
                msg = None
                self._reopen()
            if msg is not None:
                self._on_message(msg)
            elif self._link_down and time.time() - self._last_reopen > 2.0:
                self._last_reopen = time.time()
                self._reopen()
            if time.time() - self._last_hb_sent >= 1.0:
                self._heartbeat_out()
            self._check_link()

    def _reopen(self) -> None:
        self._last_reopen = time.time()  # the reader waits 2 s before trying again (no second connection racing this one)
        try:
            if self.conn is not None:
                self.conn.close()
        except OSError:
            pass
        self.conn = None
        time.sleep(0.5)
        try:
            self.conn = self._open()
            self._request_streams()
        except OSError:
            self.conn = None

    def cut(self) -> None:
        """Fault injection: close the MAVLink connection (as a cable pulled) until :meth:`restore`."""
        self._cut.set()
        with self._send_lock:
            if self.conn is not None:
                try:
                    self.conn.close()
                except OSError:
                    pass
                self.conn = None
        self._event("link_cut", url=self.url)

    def restore(self) -> None:
        self._cut.clear()
        self._reopen()

    def _check_link(self) -> None:
        down = time.time() - self.hb_time > self.link_timeout_s
        if down and not self._link_down and math.isfinite(self.hb_time):
            self._link_down = True
            self._link_was_down_at = time.time()
            self._event("link_lost", silent_s=round(time.time() - self.hb_time, 2))
        elif not down and self._link_down:
            self._link_down, self._link_back_at = False, time.time()
            self._request_streams()  # a new connection (or an autopilot that restarted) has the default streams
            self._event("link_back", mode=self.mode_name(self.custom_mode))

    def _event(self, kind: str, **detail) -> None:
        with self._lock:
            self._events.append(VehicleEvent(kind, detail))
        self._log(f"{self.name}: {kind} {detail}")

    def _on_message(self, msg) -> None:
        t = msg.get_type()
        if t == "BAD_DATA":
            return
        now = self.clock()
        if msg.get_srcComponent() != 1 and t != "COMMAND_ACK":
            return  # the autopilot is component 1 (MAV_COMP_ID_AUTOPILOT1)
        self._rx_times.append(now)
        if t == "HEARTBEAT":
            if msg.type == MAV_TYPE_GCS or msg.autopilot == MAV_AUTOPILOT_INVALID:
                return
            self.target_system = msg.get_srcSystem()
            self.hb_time = time.time()
            armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
            if self.armed and not armed:
                self._event("disarmed", mode=self.mode_name(msg.custom_mode))
            self.armed = armed
            self._was_armed = self._was_armed or armed
            old, self.custom_mode = self.custom_mode, int(msg.custom_mode)
            if old is not None and old != self.custom_mode:
                self._on_mode_change(old, self.custom_mode)
        elif t == "GLOBAL_POSITION_INT":
            ned = geodetic_to_ned(np.array([msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3]), self.origin)
            s = _Sample(
                msg.time_boot_ms * 1e-3, now, np.asarray(ned, float).reshape(3), np.array([msg.vx, msg.vy, msg.vz]) * 1e-2
            )
            self._offsets.append((now, now - s.t_boot))
            while self._offsets and now - self._offsets[0][0] > self.offset_window_s:
                self._offsets.popleft()
            self._offset = min(o for _, o in self._offsets)
            with self._lock:
                self._pos = s
            self._estimate_hover(s)
        elif t == "ATTITUDE":
            self._euler = np.array([msg.roll, msg.pitch, msg.yaw])
            self._att_log.append((msg.time_boot_ms * 1e-3, msg.roll, msg.pitch, msg.yaw))
        elif t == "SIM_STATE":  # the simulator's truth (SITL): lat/lon degE7 (lat_int/lon_int), alt AMSL m, NED m/s
            lat = msg.lat_int if getattr(msg, "lat_int", 0) else msg.lat
            lon = msg.lon_int if getattr(msg, "lon_int", 0) else msg.lon
            ned = geodetic_to_ned(np.array([lat * 1e-7, lon * 1e-7, msg.alt]), self.origin)
            sim = (
                now,
                np.asarray(ned, float).reshape(3),
                np.array([msg.vn, msg.ve, msg.vd], float),
                np.array([msg.roll, msg.pitch, msg.yaw]),
            )
            with self._lock:
                self._sim = sim
        elif t == "EKF_STATUS_REPORT":
            self.ekf_flags = int(msg.flags)
        elif t == "GPS_RAW_INT":
            self.gps_fix = int(msg.fix_type)
        elif t == "SYS_STATUS":
            self.sensors_health = int(msg.onboard_control_sensors_health)
        elif t == "EXTENDED_SYS_STATE":
            old_ls, self.landed_state = self.landed_state, int(msg.landed_state)
            if (
                old_ls != MAV_LANDED_STATE_ON_GROUND
                and self.landed_state == MAV_LANDED_STATE_ON_GROUND
                and self.want_mode
                in (
                    self.land_mode,
                    self.rtl_mode,
                )
            ):
                self._event("touchdown", mode=self.mode_name(self.custom_mode))
        elif t == "STATUSTEXT":
            self.texts.append((time.time(), int(msg.severity), str(msg.text)))
            if msg.severity <= 4 or "failsafe" in msg.text.lower():
                self._event("statustext", severity=int(msg.severity), text=str(msg.text))
        elif t == "PARAM_VALUE":
            with self._param_evt:
                self.params[str(msg.param_id)] = float(msg.param_value)
                self._param_evt.notify_all()
        elif t == "COMMAND_ACK":
            with self._ack_evt:
                self._acks[int(msg.command)] = int(msg.result)
                self._ack_evt.notify_all()

    # ------------------------------------------------------------------------------------------ modes

    #: the autopilot's custom-mode numbers by name and back; unknown numbers print as ``mode_format``
    mode_numbers: ClassVar[dict[str, int]] = {}
    mode_names: ClassVar[dict[int, str]] = {}
    mode_format: ClassVar[str] = "MODE{}"
    #: the parameter in which the autopilot keeps (and learns in flight) its hover thrust
    hover_param: ClassVar[str | None] = None

    def mode_name(self, custom_mode: int | None) -> str:
        if custom_mode is None:
            return "?"
        return self.mode_names.get(custom_mode, self.mode_format.format(custom_mode))

    def mode_number(self, name: str) -> int:
        try:
            return self.mode_numbers[name]
        except KeyError:
            raise FlightError(f"{self.name}: no mode {name!r} on {self.kind} ({', '.join(sorted(self.mode_numbers))})") from None

    def set_mode(self, name: str, timeout_s: float = 5.0, retries: int = 3) -> None:
        """Ask for mode ``name`` and wait until the HEARTBEAT shows it."""
        want = self.mode_number(name)
        self.want_mode, self._want_since = name, time.time()
        self._mode_token = None  # a background request in flight is superseded
        for _ in range(retries):
            self._send("set_mode_send", self.target_system, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, want)
            end = time.time() + timeout_s / retries
            while time.time() < end:
                if self.custom_mode == want:
                    return
                time.sleep(0.05)
        raise FlightError(f"{self.name}: the autopilot did not enter {name} in {timeout_s:.0f} s ({self._recent_texts()})")

    def _on_mode_change(self, old: int, new: int) -> None:
        name = self.mode_name(new)
        if self.want_mode is not None and new == self.mode_number(self.want_mode):
            return
        if self.want_mode is None or self._taken_over or time.time() - self._want_since < 0.5:
            return
        failsafe_text = [s for (tt, _, s) in self.texts if time.time() - tt < 3.0 and "failsafe" in s.lower()]
        # the first heartbeat after an outage (the reader sees the new mode before it marks the link back)
        link_down_recently = self._link_down or time.time() - self._link_back_at < 3.0
        self._taken_over = True
        self.commanding = False
        kind = "failsafe" if failsafe_text or link_down_recently else "override"
        self._event(kind, mode=name, previous=self.mode_name(old), texts=failsafe_text[-3:])

    # ------------------------------------------------------------------------------------------ params

    def get_param(self, name: str, timeout_s: float = 3.0) -> float | None:
        with self._lock:
            self.params.pop(name, None)
        for _ in range(3):
            self._send("param_request_read_send", self.target_system, self.target_component, name.encode(), -1)
            end = time.time() + timeout_s / 3
            with self._param_evt:
                while name not in self.params and time.time() < end:
                    self._param_evt.wait(max(0.01, end - time.time()))
                if name in self.params:
                    return self.params[name]
        return None

    def set_param(self, name: str, value: float, timeout_s: float = 3.0) -> None:
        from pymavlink import mavutil

        for _ in range(3):
            with self._lock:
                self.params.pop(name, None)
            self._send(
                "param_set_send",
                self.target_system,
                self.target_component,
                name.encode(),
                float(value),
                mavutil.mavlink.MAV_PARAM_TYPE_REAL32,
            )
            end = time.time() + timeout_s / 3
            with self._param_evt:
                while time.time() < end:
                    if name in self.params and abs(self.params[name] - value) < 1e-4:
                        return
                    self._param_evt.wait(max(0.01, end - time.time()))
        raise FlightError(f"{self.name}: parameter {name} = {value} not confirmed by the autopilot in {timeout_s:.0f} s")

    def bridge_params(self) -> dict[str, float]:
        return dict(self.extra_params)

    def _apply_params(self) -> None:
        for k, v in self.bridge_params().items():
            old = self.get_param(k)
            if old is None:
                raise FlightError(f"{self.name}: the autopilot has no parameter {k} (firmware too old or not {self.autopilot})")
            if abs(old - v) > 1e-6:
                self._saved.setdefault(k, old)
                self.set_param(k, v)

    def restore_params(self) -> None:
        for k, v in list(self._saved.items()):
            try:
                self.set_param(k, v)
                del self._saved[k]
            except FlightError as e:
                self._log(str(e))

    # ------------------------------------------------------------------------------------------ health

    def ekf_ok(self) -> bool:
        return (self.ekf_flags & EKF_NEEDED) == EKF_NEEDED and not (self.ekf_flags & EKF_BAD)

    def prearm_ok(self) -> bool:
        return bool(self.sensors_health & MAV_SYS_STATUS_PREARM_CHECK)

    def _recent_texts(self, n: int = 4) -> str:
        texts = [s for (_, _, s) in list(self.texts)[-20:]]
        pre = [s for s in texts if s.lower().startswith(("prearm", "arm"))]
        pick = (pre or texts)[-n:]
        return "autopilot says: " + " | ".join(pick) if pick else "no STATUSTEXT from the autopilot"

    def prepare(self, timeout_s: float = 120.0) -> None:
        """Wait for estimator, GPS (3D fix) and pre-arm health; set the bridge's parameters."""
        end = time.time() + timeout_s
        while time.time() < end:
            if self.ekf_ok() and self.gps_fix >= 3 and self.prearm_ok() and self._pos is not None:
                break
            time.sleep(0.2)
        else:
            raise FlightError(
                f"{self.name}: not ready to arm after {timeout_s:.0f} s (EKF flags {self.ekf_flags:#x}, GPS fix {self.gps_fix}, "
                f"pre-arm {'ok' if self.prearm_ok() else 'failing'}; {self._recent_texts()})"
            )
        self._apply_params()
        self.refresh_hover(force=True)

    def refresh_hover(self, force: bool = False) -> None:
        """The hover thrust from the autopilot's parameter ``hover_param`` (learned by it in flight)."""
        if self.hover_param is None:
            return
        h = self.get_param(self.hover_param)
        if h is not None and 0.05 < h < 0.95:
            self.hover = float(h)

    # ------------------------------------------------------------------------------------------ flight

    def arm(self, timeout_s: float = 10.0, retries: int = 3) -> None:
        for _ in range(retries):
            res = self.command_long(MAV_CMD_COMPONENT_ARM_DISARM, 1, wait=True, timeout_s=3.0)
            end = time.time() + timeout_s / retries
            while time.time() < end:
                if self.armed:
                    return
                if res not in (None, 0):
                    break
                time.sleep(0.05)
            time.sleep(1.0)
        raise FlightError(f"{self.name}: arming refused ({self._recent_texts()})")

    def disarm(self) -> None:
        self.command_long(MAV_CMD_COMPONENT_ARM_DISARM, 0, wait=True, timeout_s=3.0)

    def hand_over(self) -> None:
        """The law commands from now on: the guided mode (blocking before the mission, else in the background)."""
        if self._taken_over:
            return
        if self.custom_mode != self.mode_number(self.guided_mode):
            if self.commanding or self.sent:
                self.request_mode(self.guided_mode)
            else:
                self.set_mode(self.guided_mode)
        self.commanding = True

    def land(self) -> None:
        self._autopilot_mode(self.land_mode)

    def return_home(self) -> None:
        self._autopilot_mode(self.rtl_mode)

    def hold(self) -> None:
        self._autopilot_mode(self.hold_mode)

    def _autopilot_mode(self, name: str) -> None:
        if self._taken_over:
            return
        self.commanding = False
        self.request_mode(name)

    def request_mode(self, name: str, timeout_s: float = 5.0) -> None:
        """In flight: ask for mode ``name`` without blocking the control loop; a background thread repeats the
        request until the HEARTBEAT shows it, a newer request replaces it, or ``timeout_s`` (``mode_refused``)."""
        want = self.mode_number(name)
        self.want_mode, self._want_since = name, time.time()
        token = object()
        self._mode_token = token

        def run() -> None:
            end = time.time() + timeout_s
            while time.time() < end and self._mode_token is token and not self._stop.is_set():
                if self.custom_mode == want:
                    return
                self._send("set_mode_send", self.target_system, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, want)
                self._stop.wait(0.5)
            if self._mode_token is token and self.custom_mode != want:
                self._event("mode_refused", mode=name, reason=f"not in {name} after {timeout_s:.0f} s ({self._recent_texts()})")

        threading.Thread(target=run, name=f"mode-{self.name}", daemon=True).start()

    def landed(self) -> bool:
        """On the ground (EXTENDED_SYS_STATE), or disarmed after having flown (a multicopter's autopilot
        disarms only on the ground, after landing)."""
        return self.landed_state == MAV_LANDED_STATE_ON_GROUND or (not self.armed and self._was_armed)

    def wait_landed(self, timeout_s: float = 90.0) -> bool:
        """Wait until on the ground and disarmed (the autopilot disarms after landing); disarm if it did not."""
        end = time.time() + timeout_s
        while time.time() < end:
            if self.landed() and not self.armed:
                return True
            if self.landed() and self.landed_state == MAV_LANDED_STATE_ON_GROUND and time.time() > end - timeout_s / 2:
                self.disarm()
            time.sleep(0.2)
        return False

    # ------------------------------------------------------------------------------------------ periods

    def _state_at(self, now: float) -> tuple[np.ndarray, np.ndarray, float]:
        with self._lock:
            s = self._pos
        if s is None:
            return np.full(3, np.nan), np.full(3, np.nan), math.inf
        t_valid = s.t_boot + self._offset if math.isfinite(self._offset) else s.t_recv
        dt = min(max(0.0, now - t_valid), self.max_extrapolate_s)
        return s.pos + s.vel * dt, s.vel.copy(), now - t_valid

    def own_state(self, now: float) -> OwnFix:
        p, v, _ = self._state_at(now)
        return OwnFix(now, p, v, self._euler.copy())

    def state_age(self, now: float) -> float:
        return self._state_at(now)[2]

    def true_state(self) -> OwnFix:
        now = self.clock()
        p, v, _ = self._state_at(now)
        return OwnFix(now, p, v, self._euler.copy())

    def sim_state(self, now: float) -> OwnFix | None:
        """The simulator's true state (SITL's SIM_STATE) at ``now`` (extrapolated from its receipt by its velocity,
        at most ``max_extrapolate_s``); None when the autopilot sends none (a real flight controller) or the last is
        older than that."""
        with self._lock:
            s = self._sim
        if s is None or now - s[0] > self.max_extrapolate_s:  # none, or stale (link cut, SITL gone): no truth
            return None
        dt = max(0.0, now - s[0])
        return OwnFix(now, s[1] + s[2] * dt, s[2].copy(), s[3].copy())

    def send(self, cmd: Command, now: float) -> None:
        if not self.commanding or self._taken_over:
            return
        fn, args = self.setpoint_message(cmd)
        if self.command == "attitude":
            self.sent_att.append((now, float(cmd.setpoint.roll[0]), float(cmd.setpoint.pitch[0]), float(args[-1])))
        self._send(fn, self._time_boot_ms(now), *args)
        self.sent.append(now)
        self.law_sent.append(now)
        self._latest = (now, fn, args)

    def setpoint_message(self, cmd: Command) -> tuple[str, tuple]:
        """The pymavlink sender and its arguments after ``time_boot_ms`` for the law's command."""
        ts, tc = self.target_system, self.target_component
        if self.command == "attitude":
            cos_tilt = math.cos(self._euler[0]) * math.cos(self._euler[1]) if self.tilt_compensation else None
            f = attitude_target_fields(cmd, self.mass, self.hover, cos_tilt, math.cos(math.radians(self.max_tilt_deg)))
            return "set_attitude_target_send", (ts, tc, f["type_mask"], f["q"], 0.0, 0.0, 0.0, f["thrust"])
        f = accel_target_fields(cmd)
        return "set_position_target_local_ned_send", (
            ts,
            tc,
            f["coordinate_frame"],
            f["type_mask"],
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            f["afx"],
            f["afy"],
            f["afz"],
            f["yaw"],
            0.0,
        )

    def _stream(self) -> None:
        """Re-send the newest set-point at ``stream_hz`` while it is younger than ``setpoint_hold_s``: the
        autopilot sees a steady stream (PX4 OFFBOARD needs > 2 Hz; a lost frame on a radio or UART is
        covered), and a stalled agent stops the stream at once so the autopilot's own timeout acts."""
        dt = 1.0 / self.stream_hz
        while not self._stop.wait(dt):
            latest = self._latest
            if latest is None or not self.commanding or self._taken_over:
                continue
            t, fn, args = latest
            now = self.clock()
            if dt * 0.8 <= now - self.sent[-1] and now - t <= self.setpoint_hold_s:
                self._send(fn, self._time_boot_ms(now), *args)
                self.sent.append(now)

    def _time_boot_ms(self, now: float) -> int:
        return int(max(0.0, (now - self._offset) * 1e3)) if math.isfinite(self._offset) else 0

    def _estimate_hover(self, s: _Sample) -> None:
        """Online hover thrust from the vehicle's response (attitude commands only): in flight the measured
        vertical acceleration ``a_up`` and the sent normalized thrust projected on the vertical ``τ cosφ cosθ``
        give ``hover = τ cosφ cosθ / (1 + a_up / g)``; both low-passed (1 s), the estimate low-passed with
        ``hover_tau_s`` and kept in [0.1, 0.9]. Starts from the autopilot's parameter."""
        prev, self._vz_prev = self._vz_prev, (s.t_boot, float(s.vel[2]))
        if prev is None or self.command != "attitude" or not self.commanding or self._latest is None or not self.sent_att:
            return
        dt = s.t_boot - prev[0]
        if not 0.0 < dt < 0.5:
            return
        a_up = -(float(s.vel[2]) - prev[1]) / dt
        k = min(1.0, dt / 1.0)
        self._a_up += k * (a_up - self._a_up)
        thr = self.sent_att[-1][3] * math.cos(self._euler[0]) * math.cos(self._euler[1])
        self._thr_cos = thr if not math.isfinite(self._thr_cos) else self._thr_cos + k * (thr - self._thr_cos)
        if abs(self._a_up) > 3.0 or self.landed_state == MAV_LANDED_STATE_ON_GROUND:
            return
        h = self._thr_cos / (1.0 + self._a_up / GRAVITY)
        self.hover = float(min(0.9, max(0.1, self.hover + min(1.0, dt / self.hover_tau_s) * (h - self.hover))))
        self.hover_log.append((s.t_boot, self.hover))

    def events(self) -> list[VehicleEvent]:
        with self._lock:
            ev, self._events = self._events, []
        return ev

    def link_quality(self) -> float:
        """Fraction of the expected messages (the requested streams) received in the last second."""
        now = self.clock()
        n = sum(1 for t in tuple(self._rx_times) if now - t <= 1.0)
        expected = sum(hz for _, hz in STREAMS.values())
        return float(min(1.0, n / expected))

    def status(self) -> VehicleStatus:
        return VehicleStatus(
            self.autopilot,
            mode=self.mode_name(self.custom_mode),
            armed=self.armed,
            ekf_ok=self.ekf_ok(),
            link_quality=0.0 if self._link_down else self.link_quality(),
            state_age_s=self.state_age(self.clock()),
            commanding=self.commanding and not self._taken_over,
        )

    def attitude_log(self) -> np.ndarray:
        """Recorded ATTITUDE (agent clock, roll, pitch, yaw), (n, 4)."""
        return self._on_agent_clock(self._att_log, 4)

    def _on_agent_clock(self, rows, width: int) -> np.ndarray:
        a = np.array(rows, float).reshape(-1, width)
        if len(a) and math.isfinite(self._offset):
            a[:, 0] += self._offset
        return a

    def setpoint_stats(self) -> dict:
        """Rate (Hz) and gaps (s) of the set-point stream as sent by the agent while it commanded (``stream``:
        every message; ``law``: the new set-points, one per control period)."""
        return {"stream": _rate_stats(self.sent), "law": _rate_stats(self.law_sent)}

    def summary(self) -> dict:
        return {
            "url": self.url,
            "command": self.command,
            "hover_thrust": self.hover,
            "setpoints": self.setpoint_stats(),
            "params_set": self.bridge_params(),
            "params_not_restored": dict(self._saved),
            "texts": [s for (_, _, s) in list(self.texts)[-30:]],
        }

    def log_arrays(self) -> dict[str, np.ndarray]:
        """``sent`` (agent clock), ``sent_att`` (t, roll, pitch, thrust) commanded, ``attitude`` (t, roll, pitch,
        yaw) from ATTITUDE on the agent's clock."""
        return {
            "sent": np.asarray(self.sent, float),
            "law_sent": np.asarray(self.law_sent, float),
            "hover": self._on_agent_clock(self.hover_log, 2),
            "sent_att": np.asarray(self.sent_att, float).reshape(-1, 4),
            "attitude": self.attitude_log(),
        }

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self.conn is not None and math.isfinite(self.hb_time):
                if self.armed and self.landed():
                    self.disarm()
                self.restore_params()
        finally:
            self._stop.set()
            if self._thread is not None:
                self._thread.join(2.0)
            if self.conn is not None:
                try:
                    self.conn.close()
                except OSError:
                    pass


class ArduPilotLink(MavlinkLink):
    """ArduCopter: GUIDED for takeoff and the law (attitude targets in GUIDED are ArduCopter's guided
    attitude sub-mode), LAND / RTL / BRAKE for landing, return and hold."""

    kind = "ardupilot"
    autopilot = "ardupilot"
    guided_mode = "GUIDED"
    land_mode = "LAND"
    rtl_mode = "RTL"
    hold_mode = "BRAKE"
    mode_numbers = COPTER_MODES
    mode_names = COPTER_MODE_NAMES
    hover_param = "MOT_THST_HOVER"  # ArduCopter learns it in flight

    #: GCS failsafe (the agent's HEARTBEAT missing FS_GCS_TIMEOUT s): 5 = land where it is (in a swarm a
    #: return-to-launch climbs and crosses the others' paths)
    FS_GCS_ENABLE = 5
    FS_GCS_TIMEOUT = 3.0

    def bridge_params(self) -> dict[str, float]:
        p: dict[str, float] = {"FS_GCS_ENABLE": self.FS_GCS_ENABLE, "FS_GCS_TIMEOUT": self.FS_GCS_TIMEOUT}
        if self.command == "attitude":
            p["GUID_OPTIONS"] = 8.0  # bit 3: SET_ATTITUDE_TARGET thrust is thrust, not a climb rate
        p.update(self.extra_params)
        return p

    def _apply_params(self) -> None:
        # the GCS failsafe watches the HEARTBEAT of the system id in MAV_GCS_SYSID (SYSID_MYGCS before 4.7): this link's
        for name in ("MAV_GCS_SYSID", "SYSID_MYGCS"):
            if self.get_param(name, timeout_s=1.5) is not None:
                self.extra_params.setdefault(name, float(self.source_system))
                break
        # the lean-angle limit must admit Eq. 36's tilt limit (ANGLE_MAX, centidegrees)
        amax = self.get_param("ANGLE_MAX", timeout_s=1.5)
        if amax is not None and amax < 100 * self.max_tilt_deg:
            self.extra_params.setdefault("ANGLE_MAX", round(100 * self.max_tilt_deg))
        if self.command == "attitude":
            old = self.get_param("GUID_OPTIONS")
            if old is not None:  # keep the user's other GUID_OPTIONS bits
                self.extra_params.setdefault("GUID_OPTIONS", float(int(old) | 8))
        super()._apply_params()

    def takeoff(self, pos_ned: np.ndarray, yaw: float, timeout_s: float = 60.0) -> None:
        """GUIDED, arm, MAV_CMD_NAV_TAKEOFF to the start point's height above home; wait until there."""
        alt = float(-pos_ned[2])
        self.set_mode("GUIDED")
        self.arm()
        res = self.command_long(MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, alt)
        if res not in (0, None):
            raise FlightError(f"{self.name}: takeoff refused (result {res}; {self._recent_texts()})")
        end = time.time() + timeout_s
        while time.time() < end:
            p, _, _ = self._state_at(self.clock())
            if np.isfinite(p).all() and -p[2] > alt - 0.3:
                return
            if not self.armed:
                raise FlightError(f"{self.name}: disarmed during takeoff ({self._recent_texts()})")
            time.sleep(0.1)
        raise FlightError(f"{self.name}: did not reach {alt:.1f} m in {timeout_s:.0f} s")


class PX4Link(MavlinkLink):
    """PX4 (multicopter): OFFBOARD for the law, entered only after a set-point stream (PX4 refuses OFFBOARD
    without one and leaves it after ``COM_OF_LOSS_T`` s without set-points), AUTO.TAKEOFF, AUTO.LAND,
    AUTO.RTL, AUTO.LOITER. Thrust: normalized collective thrust ``T/(m g) · MPC_THR_HOVER``."""

    kind = "px4"
    autopilot = "px4"
    guided_mode = "OFFBOARD"
    land_mode = "AUTO.LAND"
    rtl_mode = "AUTO.RTL"
    hold_mode = "AUTO.LOITER"
    mode_numbers = {k: px4_custom_mode(k) for k in PX4_MODES}
    mode_names = PX4_MODE_NAMES
    mode_format = "MODE{:#x}"
    hover_param = "MPC_THR_HOVER"
    #: set-points streamed before asking for OFFBOARD (PX4 needs > 2 Hz for a while first)
    PRESTREAM_S = 1.0
    COM_OF_LOSS_T = 1.0

    def bridge_params(self) -> dict[str, float]:
        p = {"COM_OF_LOSS_T": self.COM_OF_LOSS_T}
        p.update(self.extra_params)
        return p

    def ekf_ok(self) -> bool:
        return self._pos is not None  # PX4 publishes GLOBAL_POSITION_INT only with a valid global estimate

    def takeoff(self, pos_ned: np.ndarray, yaw: float, timeout_s: float = 60.0) -> None:
        alt = float(-pos_ned[2])
        self.arm()
        res = self.command_long(MAV_CMD_NAV_TAKEOFF, -1, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))
        if res not in (0, None):
            raise FlightError(f"{self.name}: takeoff refused (result {res}; {self._recent_texts()})")
        end = time.time() + timeout_s
        while time.time() < end:
            p, _, _ = self._state_at(self.clock())
            if np.isfinite(p).all() and -p[2] > alt - 0.3:
                return
            time.sleep(0.1)
        raise FlightError(f"{self.name}: did not reach {alt:.1f} m in {timeout_s:.0f} s")

    def hand_over(self, first: Command | None = None, prestream: bool = True) -> None:
        """Stream a set-point for ``PRESTREAM_S`` (PX4 refuses OFFBOARD without a stream: > 2 Hz), then ask for
        OFFBOARD. ``first``: the law's first command; default a neutral one (level, held yaw, hover thrust /
        zero acceleration), so the vehicle hovers until the law's set-points replace it."""
        if self._taken_over:
            return
        if self.custom_mode == self.mode_number("OFFBOARD"):
            self.commanding = True
            return
        if prestream:
            cmd = first if first is not None else self.neutral_command()
            self.commanding = True
            end = time.time() + self.PRESTREAM_S
            while time.time() < end:
                self.send(cmd, self.clock())
                time.sleep(0.05)
        self.set_mode("OFFBOARD")
        self.commanding = True

    def neutral_command(self) -> Command:
        """Level attitude at the current yaw with the hover thrust (zero acceleration): a hover set-point."""
        from encircle.control.attitude import accel_to_attitude

        sp = accel_to_attitude(np.zeros((1, 3)), np.array([float(self._euler[2])]), self.mass, math.radians(self.max_tilt_deg))
        return Command(sp, np.zeros(1, np.int8))


def make_mavlink_link(kind: str, url: str, origin: GeodeticOrigin, **kw) -> MavlinkLink:
    if kind == "px4":
        return PX4Link(url, origin, **kw)
    return ArduPilotLink(url, origin, **kw)
