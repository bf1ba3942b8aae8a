"""Versioned binary wire format of the swarm's messages (``docs/design.md`` §3.8).

Every message is little-endian ``struct`` data: a 16-byte common header, a body whose layout is fixed by
``(version, msg_type)``, and a 4-byte CRC-32 (``zlib.crc32``) of everything before it::

    header  <BBHId   version u8 | msg_type u8 | sender u16 | seq u32 | timestamp f64 (s, UNIX epoch)
    body    (per type, below)
    trailer <I       crc32 of header + body

``sender`` is the agent id (0..65534) of the publisher; the ground station is ``GROUND_STATION_ID``
(65535). Sequence numbers count per (sender, message type) and start anywhere; timestamps are the
sender's wall clock (``time.time()``) at the moment the data is valid.

Bodies (version 1), total sizes with header and CRC:

    STATE   (69 B)  lat_deg f64, lon_deg f64, alt_m f64 (WGS-84 ellipsoidal height, pymap3d's ``h``),
                    v_n f64, v_e f64, v_d f64 (m/s, NED), mode u8 (``Mode``)
    TARGET  (150 B) target_id u16, p_n p_e p_d f64 (m, NED about the swarm's geodetic origin, the
                    ground station), v_n v_e v_d f64 (m/s), covariance of [p_n, p_e, v_n, v_e]
                    as its upper triangle row by row, 10 f64 (c00 c01 c02 c03 c11 c12 c13 c22 c23 c33)
            (190 B) the same, then the sender's own heading estimate (optional, ``heading`` set):
                    psi f64 (rad, from north towards east, (−π, π]), psi_dot f64 (rad/s), covariance
                    of [psi, psi_dot] as var_psi, cov, var_psi_dot f64 (docs/swarm.md "TARGET heading")
    COMMAND (32 B + payload) command_id u32, kind u8 (``CommandKind``), address_kind u8
                    (``AddressKind``), address_id u16 (agent id / group id / 0 for all),
                    target_id u16 (LOCK: the target to lock onto; otherwise NO_TARGET),
                    payload_len u16, payload (FORMATION: UTF-8 JSON ``{"name": str, "params":
                    {str: float | [float, ...]}}``, at most ``MAX_PAYLOAD`` bytes; otherwise empty)
    ACK     (25 B)  command_id u32, status u8 (``AckStatus``)
    STATUS  (22 B)  link u8 (``LinkStatus``), mode u8 (``Mode``)
    VEHICLE (36 B)  autopilot u8 (0 sim, 1 ArduPilot, 2 PX4), custom_mode u32 (the autopilot's flight mode), armed u8,
                    ekf_ok u8, commanding u8, link_quality f32 (0–1), state_age f32 (s): an agent's flight controller

The CRC catches corruption (any single-bit flip, bursts up to 32 bits); it is not authentication: who may
publish what is enforced by the broker (credentials + ACL, optional TLS, see ``broker.py``).

The MQTT topics the messages are published on are defined in ``topics``.
"""

from __future__ import annotations

import functools
import json
import math
import re
import struct
import zlib
from dataclasses import dataclass, field
from enum import IntEnum

PROTOCOL_VERSION = 1
GROUND_STATION_ID = 0xFFFF
MAX_AGENT_ID = 0xFFFE
NO_TARGET = 0xFFFF
MAX_PAYLOAD = 1024
MAX_SEQ = 0xFFFFFFFF


class MsgType(IntEnum):
    STATE = 1
    TARGET = 2
    COMMAND = 3
    ACK = 4
    STATUS = 5
    VEHICLE = 6


class Mode(IntEnum):
    IDLE = 0
    TAKEOFF = 1
    HOVER = 2
    FORMATION = 3
    TRACKING = 4
    LANDING = 5
    RETURNING = 6
    LANDED = 7
    EMERGENCY = 8


class CommandKind(IntEnum):
    LOCK = 1
    LAND = 2
    RETURN = 3
    FORMATION = 4


class AddressKind(IntEnum):
    AGENT = 0
    GROUP = 1
    ALL = 2


class AckStatus(IntEnum):
    RECEIVED = 0
    ACCEPTED = 1
    COMPLETED = 2
    REJECTED = 3
    FAILED = 4


class LinkStatus(IntEnum):
    OFFLINE = 0
    ONLINE = 1
    DEGRADED = 2
    VEHICLE_LOST = 3  # the agent runs, its flight controller is gone (no state from it): the agent is lost


HEADER = struct.Struct("<BBHId")
CRC = struct.Struct("<I")
_STATE_BODY = struct.Struct("<6dB")
_TARGET_BODY = struct.Struct("<H6d10d")
_TARGET_HEADING = struct.Struct("<5d")  # optional tail of a TARGET body: psi, psi_dot, var_psi, cov, var_psi_dot
_COMMAND_BODY = struct.Struct("<IBBHHH")
_ACK_BODY = struct.Struct("<IB")
_STATUS_BODY = struct.Struct("<BB")
_VEHICLE_BODY = struct.Struct("<BIBBBff")

#: exact encoded size per type (COMMAND: size without payload)
SIZES = {
    MsgType.STATE: HEADER.size + _STATE_BODY.size + CRC.size,
    MsgType.TARGET: HEADER.size + _TARGET_BODY.size + CRC.size,
    MsgType.COMMAND: HEADER.size + _COMMAND_BODY.size + CRC.size,
    MsgType.ACK: HEADER.size + _ACK_BODY.size + CRC.size,
    MsgType.STATUS: HEADER.size + _STATUS_BODY.size + CRC.size,
    MsgType.VEHICLE: HEADER.size + _VEHICLE_BODY.size + CRC.size,
}


class DecodeError(ValueError):
    """Raised by ``decode`` on bytes that are not a valid message; ``reason`` is a ``Reason`` value."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


# --------------------------------------------------------------------------------------------- messages


@dataclass(frozen=True, slots=True)
class StateMessage:
    agent_id: int
    seq: int
    timestamp: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    v_n: float
    v_e: float
    v_d: float
    mode: Mode = Mode.IDLE
    msg_type = MsgType.STATE

    @property
    def sender(self) -> int:
        return self.agent_id

    @property
    def speed(self) -> float:
        return math.sqrt(self.v_n * self.v_n + self.v_e * self.v_e + self.v_d * self.v_d)

    @classmethod
    def from_ned(
        cls, agent_id: int, seq: int, timestamp: float, p_ned, v_ned, origin: tuple[float, float, float], mode: Mode = Mode.IDLE
    ) -> StateMessage:
        """Build from a NED position/velocity about ``origin`` = (lat_deg, lon_deg, h_m) (pymap3d)."""
        import pymap3d

        lat, lon, h = pymap3d.ned2geodetic(float(p_ned[0]), float(p_ned[1]), float(p_ned[2]), *origin)
        return cls(
            agent_id,
            seq,
            timestamp,
            float(lat),
            float(lon),
            float(h),
            float(v_ned[0]),
            float(v_ned[1]),
            float(v_ned[2]),
            Mode(mode),
        )

    def position_ned(self, origin: tuple[float, float, float]) -> tuple[float, float, float]:
        """Position in NED (m) about ``origin`` = (lat_deg, lon_deg, h_m) (pymap3d, WGS-84; memoized: a
        receiver's validator and its neighbour table convert the same state)."""
        return _geodetic2ned(self.lat_deg, self.lon_deg, self.alt_m, *origin)

    def velocity_ned(self) -> tuple[float, float, float]:
        return self.v_n, self.v_e, self.v_d


@functools.lru_cache(maxsize=256)
def _geodetic2ned(lat: float, lon: float, alt: float, lat0: float, lon0: float, h0: float) -> tuple[float, float, float]:
    import pymap3d

    n, e, d = pymap3d.geodetic2ned(lat, lon, alt, lat0, lon0, h0)
    return float(n), float(e), float(d)


@dataclass(frozen=True, slots=True)
class TargetEstimateMessage:
    source_id: int
    target_id: int
    seq: int
    timestamp: float
    p_ned: tuple[float, float, float]
    v_ned: tuple[float, float, float]
    #: covariance of [p_n, p_e, v_n, v_e], upper triangle row by row (10 values)
    cov_upper: tuple[float, ...] = (0.0,) * 10
    #: the sender's own heading estimate of the target, or None (not sent): (ψ rad, ψ̇ rad/s, var ψ,
    #: cov ψψ̇, var ψ̇), valid at ``timestamp`` like the rest (docs/swarm.md "TARGET heading")
    heading: tuple[float, float, float, float, float] | None = None
    msg_type = MsgType.TARGET

    @property
    def sender(self) -> int:
        return self.source_id

    @staticmethod
    def pack_covariance(cov) -> tuple[float, ...]:
        """4x4 (or 2x2 position-only, velocity block left zero) covariance -> 10-value upper triangle."""
        rows = [list(map(float, r)) for r in cov]
        n = len(rows)
        if n not in (2, 4) or any(len(r) != n for r in rows):
            raise ValueError("covariance must be 2x2 or 4x4")
        full = [[0.0] * 4 for _ in range(4)]
        for i in range(n):
            for j in range(n):
                full[i][j] = rows[i][j]
        return tuple(full[i][j] for i in range(4) for j in range(i, 4))

    def covariance(self) -> list[list[float]]:
        """The full symmetric 4x4 covariance of [p_n, p_e, v_n, v_e]."""
        full = [[0.0] * 4 for _ in range(4)]
        k = 0
        for i in range(4):
            for j in range(i, 4):
                full[i][j] = full[j][i] = self.cov_upper[k]
                k += 1
        return full

    def heading_covariance(self) -> list[list[float]] | None:
        """The 2x2 covariance of [ψ, ψ̇] (None without a heading)."""
        if self.heading is None:
            return None
        _, _, a, b, c = self.heading
        return [[a, b], [b, c]]


@dataclass(frozen=True, slots=True)
class FormationSpec:
    """Payload of a FORMATION command: a formation name and numeric parameters (SI units)."""

    name: str
    params: dict[str, float | tuple[float, ...]] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class CommandMessage:
    command_id: int
    seq: int
    timestamp: float
    kind: CommandKind
    address_kind: AddressKind = AddressKind.ALL
    address_id: int = 0
    target_id: int = NO_TARGET
    formation: FormationSpec | None = None
    issuer_id: int = GROUND_STATION_ID
    msg_type = MsgType.COMMAND

    @property
    def sender(self) -> int:
        return self.issuer_id

    def addresses(self, agent_id: int, group_id: int | None) -> bool:
        """Whether this command is meant for ``agent_id`` (member of ``group_id``)."""
        if self.address_kind == AddressKind.ALL:
            return True
        if self.address_kind == AddressKind.AGENT:
            return self.address_id == agent_id
        return group_id is not None and self.address_id == group_id


@dataclass(frozen=True, slots=True)
class AckMessage:
    agent_id: int
    command_id: int
    status: AckStatus
    seq: int = 0
    timestamp: float = 0.0
    msg_type = MsgType.ACK

    @property
    def sender(self) -> int:
        return self.agent_id


@dataclass(frozen=True, slots=True)
class StatusMessage:
    agent_id: int
    seq: int
    timestamp: float
    link: LinkStatus = LinkStatus.ONLINE
    mode: Mode = Mode.IDLE
    msg_type = MsgType.STATUS

    @property
    def sender(self) -> int:
        return self.agent_id


@dataclass(frozen=True, slots=True)
class VehicleStatusMessage:
    """An agent's flight controller as its agent sees it (1 Hz, only for agents on a flight controller):
    ``autopilot`` 0 sim / 1 ArduPilot / 2 PX4, its flight mode number (``custom_mode``), armed, estimator
    healthy, the agent commanding it (False after a pilot override or an autopilot failsafe), link quality
    (fraction of the expected MAVLink messages received in the last second) and the age of its state."""

    agent_id: int
    seq: int
    timestamp: float
    autopilot: int
    custom_mode: int
    armed: bool
    ekf_ok: bool
    commanding: bool
    link_quality: float
    state_age_s: float
    msg_type = MsgType.VEHICLE

    @property
    def sender(self) -> int:
        return self.agent_id


Message = StateMessage | TargetEstimateMessage | CommandMessage | AckMessage | StatusMessage | VehicleStatusMessage


# --------------------------------------------------------------------------------------------- encoding


def _finish(header_body: bytes) -> bytes:
    return header_body + CRC.pack(zlib.crc32(header_body))


def _header(msg_type: MsgType, sender: int, seq: int, timestamp: float) -> bytes:
    return HEADER.pack(PROTOCOL_VERSION, int(msg_type), sender, seq, timestamp)


def _payload_to_json(spec: FormationSpec) -> bytes:
    params: dict[str, object] = {}
    for k, v in spec.params.items():
        params[str(k)] = [float(x) for x in v] if isinstance(v, (list, tuple)) else float(v)
    data = json.dumps({"name": spec.name, "params": params}, separators=(",", ":"), allow_nan=False).encode("utf-8")
    if len(data) > MAX_PAYLOAD:
        raise ValueError(f"formation payload is {len(data)} bytes, at most {MAX_PAYLOAD}")
    return data


def encode(msg: Message) -> bytes:
    """Encode a message. Raises ``struct.error``/``ValueError`` on values that do not fit the layout."""
    if isinstance(msg, VehicleStatusMessage):
        age = float(msg.state_age_s) if math.isfinite(msg.state_age_s) else 1e9  # never heard: "very old"
        return _finish(
            _header(MsgType.VEHICLE, msg.agent_id, msg.seq, msg.timestamp)
            + _VEHICLE_BODY.pack(
                int(msg.autopilot),
                int(msg.custom_mode) & 0xFFFFFFFF,
                int(msg.armed),
                int(msg.ekf_ok),
                int(msg.commanding),
                float(msg.link_quality),
                min(age, 1e9),
            )
        )
    if isinstance(msg, StateMessage):
        return _finish(
            _header(MsgType.STATE, msg.agent_id, msg.seq, msg.timestamp)
            + _STATE_BODY.pack(msg.lat_deg, msg.lon_deg, msg.alt_m, msg.v_n, msg.v_e, msg.v_d, int(msg.mode))
        )
    if isinstance(msg, TargetEstimateMessage):
        if len(msg.cov_upper) != 10:
            raise ValueError("cov_upper must have 10 values")
        tail = b""
        if msg.heading is not None:
            if len(msg.heading) != 5:
                raise ValueError("heading must have 5 values (psi, psi_dot, var_psi, cov, var_psi_dot)")
            tail = _TARGET_HEADING.pack(*map(float, msg.heading))
        return _finish(
            _header(MsgType.TARGET, msg.source_id, msg.seq, msg.timestamp)
            + _TARGET_BODY.pack(msg.target_id, *msg.p_ned, *msg.v_ned, *msg.cov_upper)
            + tail
        )
    if isinstance(msg, CommandMessage):
        payload = b""
        if msg.kind == CommandKind.FORMATION:
            if msg.formation is None:
                raise ValueError("a FORMATION command needs a FormationSpec")
            payload = _payload_to_json(msg.formation)
        return _finish(
            _header(MsgType.COMMAND, msg.issuer_id, msg.seq, msg.timestamp)
            + _COMMAND_BODY.pack(
                msg.command_id, int(msg.kind), int(msg.address_kind), msg.address_id, msg.target_id, len(payload)
            )
            + payload
        )
    if isinstance(msg, AckMessage):
        return _finish(
            _header(MsgType.ACK, msg.agent_id, msg.seq, msg.timestamp) + _ACK_BODY.pack(msg.command_id, int(msg.status))
        )
    if isinstance(msg, StatusMessage):
        return _finish(
            _header(MsgType.STATUS, msg.agent_id, msg.seq, msg.timestamp) + _STATUS_BODY.pack(int(msg.link), int(msg.mode))
        )
    raise TypeError(f"not a message: {type(msg).__name__}")


# --------------------------------------------------------------------------------------------- decoding

_NAME_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,32}$")


_ENUM_TABLES: dict[type, dict[int, IntEnum]] = {}


def _enum(cls, value: int, what: str):
    table = _ENUM_TABLES.get(cls)
    if table is None:
        table = _ENUM_TABLES[cls] = {int(m): m for m in cls}
    member = table.get(value)
    if member is None:
        raise DecodeError("malformed", f"unknown {what} {value}")
    return member


def _finite(values, what: str) -> None:
    if not all(map(math.isfinite, values)):
        bad = next(v for v in values if not math.isfinite(v))
        raise DecodeError("non_finite", f"{what} is {bad}")


def _parse_formation(payload: bytes) -> FormationSpec:
    def no_constants(c: str):
        raise DecodeError("non_finite", f"formation payload contains {c}")

    try:
        obj = json.loads(payload.decode("utf-8"), parse_constant=no_constants)
    except DecodeError:
        raise
    except Exception as exc:  # UnicodeDecodeError, JSONDecodeError, RecursionError ...
        raise DecodeError("malformed", f"formation payload is not JSON: {type(exc).__name__}") from None
    if not isinstance(obj, dict) or set(obj) - {"name", "params"} or not isinstance(obj.get("name"), str):
        raise DecodeError("malformed", "formation payload must be {'name': str, 'params': {...}}")
    name = obj["name"]
    if not _NAME_RE.match(name):
        raise DecodeError("malformed", "formation name must match [A-Za-z0-9_.-]{1,32}")
    raw = obj.get("params", {})
    if not isinstance(raw, dict):
        raise DecodeError("malformed", "formation params must be an object")
    params: dict[str, float | tuple[float, ...]] = {}
    for k, v in raw.items():
        if not _NAME_RE.match(k):
            raise DecodeError("malformed", "formation parameter names must match [A-Za-z0-9_.-]{1,32}")
        if isinstance(v, bool):
            raise DecodeError("malformed", f"formation parameter {k} is a bool")
        if isinstance(v, (int, float)):
            v = float(v)
            _finite([v], f"formation parameter {k}")
            params[k] = v
        elif isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            vals = tuple(float(x) for x in v)
            _finite(vals, f"formation parameter {k}")
            params[k] = vals
        else:
            raise DecodeError("malformed", f"formation parameter {k} must be a number or a list of numbers")
    return FormationSpec(name, params)


def peek_type(data: bytes | bytearray | memoryview) -> MsgType | None:
    """The message type byte, if the data has a known version and type; else ``None``."""
    if len(data) < 2 or data[0] != PROTOCOL_VERSION:
        return None
    try:
        return MsgType(data[1])
    except ValueError:
        return None


def decode(data: bytes) -> Message:
    """Decode one message; raises ``DecodeError`` (with a ``Reason`` string) on anything invalid.

    Checks, in this order: length of the header, version, type, exact length, CRC, enum values and
    finiteness of every float. Range, freshness, topic and replay checks are ``MessageValidator``'s job.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise DecodeError("malformed", f"payload is {type(data).__name__}, not bytes")
    data = bytes(data)
    n = len(data)
    if n < 2:
        raise DecodeError("wrong_length", f"{n} bytes")
    if data[0] != PROTOCOL_VERSION:
        raise DecodeError("wrong_version", f"version {data[0]}, expected {PROTOCOL_VERSION}")
    mtype = _enum(MsgType, data[1], "message type")
    size = SIZES[mtype]
    if mtype == MsgType.COMMAND:
        if n < size:
            raise DecodeError("wrong_length", f"{n} bytes, a command has at least {size}")
        plen = struct.unpack_from("<H", data, HEADER.size + _COMMAND_BODY.size - 2)[0]
        if plen > MAX_PAYLOAD:
            raise DecodeError("malformed", f"payload length {plen} > {MAX_PAYLOAD}")
        size += plen
    if mtype == MsgType.TARGET and n == size + _TARGET_HEADING.size:
        size = n  # the optional heading tail
    if n != size:
        raise DecodeError("wrong_length", f"{n} bytes, a {mtype.name} message has {size}")
    (crc,) = CRC.unpack_from(data, n - CRC.size)
    if zlib.crc32(data[: n - CRC.size]) != crc:
        raise DecodeError("malformed", "CRC mismatch")
    _, _, sender, seq, ts = HEADER.unpack_from(data, 0)
    _finite([ts], "timestamp")
    off = HEADER.size
    if mtype == MsgType.STATE:
        lat, lon, alt, vn, ve, vd, mode = _STATE_BODY.unpack_from(data, off)
        _finite([lat, lon, alt, vn, ve, vd], "state field")
        return StateMessage(sender, seq, ts, lat, lon, alt, vn, ve, vd, _enum(Mode, mode, "mode"))
    if mtype == MsgType.TARGET:
        vals = _TARGET_BODY.unpack_from(data, off)
        _finite(vals[1:], "target estimate field")
        heading = None
        if n == SIZES[MsgType.TARGET] + _TARGET_HEADING.size:
            heading = _TARGET_HEADING.unpack_from(data, off + _TARGET_BODY.size)
            _finite(heading, "target heading field")
        return TargetEstimateMessage(sender, vals[0], seq, ts, tuple(vals[1:4]), tuple(vals[4:7]), tuple(vals[7:17]), heading)
    if mtype == MsgType.COMMAND:
        cid, kind, akind, aid, tid, plen = _COMMAND_BODY.unpack_from(data, off)
        kind = _enum(CommandKind, kind, "command kind")
        akind = _enum(AddressKind, akind, "address kind")
        payload = data[off + _COMMAND_BODY.size : off + _COMMAND_BODY.size + plen]
        formation = None
        if kind == CommandKind.FORMATION:
            formation = _parse_formation(payload)
        elif plen:
            raise DecodeError("malformed", f"{kind.name} command carries a payload")
        if kind == CommandKind.LOCK and tid == NO_TARGET:
            raise DecodeError("malformed", "LOCK command without a target id")
        return CommandMessage(cid, seq, ts, kind, akind, aid, tid, formation, sender)
    if mtype == MsgType.ACK:
        cid, status = _ACK_BODY.unpack_from(data, off)
        return AckMessage(sender, cid, _enum(AckStatus, status, "ack status"), seq, ts)
    if mtype == MsgType.VEHICLE:
        ap, cmode, armed, ekf, cmdg, lq, age = _VEHICLE_BODY.unpack_from(data, off)
        _finite([lq], "vehicle link quality")
        if ap > 2 or armed > 1 or ekf > 1 or cmdg > 1:
            raise DecodeError("malformed", "vehicle status flag out of range")
        return VehicleStatusMessage(sender, seq, ts, ap, cmode, bool(armed), bool(ekf), bool(cmdg), lq, age)
    link, mode = _STATUS_BODY.unpack_from(data, off)
    return StatusMessage(sender, seq, ts, _enum(LinkStatus, link, "link status"), _enum(Mode, mode, "mode"))


class SequenceCounter:
    """Per-(sender, type) sequence numbers for a publisher: ``next()`` returns 0, 1, 2, ..."""

    def __init__(self, start: int = 0):
        self._next = start

    def next(self) -> int:
        v = self._next
        if v > MAX_SEQ:
            raise OverflowError("sequence number exhausted (u32)")
        self._next += 1
        return v
