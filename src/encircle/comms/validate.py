"""Validation of every received message (one ``MessageValidator`` per receiver).

``MessageValidator.validate(topic, payload)`` never raises: it returns a ``ValidationResult`` that holds
either the decoded message or a rejection ``Reason`` (with a human-readable detail), and counts
rejections per reason. Checks, in order:

1. topic: parses under the scheme, right swarm (``bad_topic``);
2. bytes: length, version, type (must match the topic), CRC, enums, finiteness (``wrong_length``,
   ``wrong_version``, ``bad_topic``, ``malformed``, ``non_finite``);
3. ranges: |lat| <= 90, |lon| <= 180, altitude within [min_alt_m, max_alt_m], speed <= max_speed_mps,
   optional horizontal distance from the geodetic origin, target position/speed, covariance
   (non-negative diagonal, |c_ij| <= sqrt(c_ii c_jj), positive semi-definite), a target's optional heading
   (|psi| <= pi, |psi_dot| <= max_target_turn_rate_rps, its 2x2 covariance as above), command address / kind
   (``out_of_range``);
4. identity: the sender id in the message equals the topic's, and the authenticated client's where the
   caller knows it; commands must come from the ground station and carry the topic's address
   (``sender_mismatch``);
5. freshness, from the message's own timestamp: not later than now + clock_skew_s (``future``), not
   older than max_age_s (``stale``);
6. sequence, per (sender, type), a sliding anti-replay window (``SequenceWindow``) tied to the
   message's timestamp and the receiver's clock:

   * a sequence number already accepted in the window (the ``seq_window`` numbers up to the highest
     one accepted) is a ``replay`` (replays, QoS 1 re-deliveries, duplicates from overlapping
     subscriptions), and so is one below the window; an unseen number inside the window (a late
     message) is accepted: who needs the newest orders by timestamp (``NeighbourTable``);
   * a number not above the highest with a timestamp more than ``restart_gap_s`` (0.5 s, more than the
     tolerated clock lead, so no one can fake it while the sender is talking) after the newest accepted
     one is a sender that restarted and counts from 0 again: accepted at once (``resets``);
   * a number above the highest must not jump further than the elapsed time allows:
     ``seq - highest <= seq_burst + max_seq_rate_hz * elapsed``, ``elapsed`` the message's timestamp
     minus the highest one's, but at most the receiver's own clock since it accepted that one plus
     ``seq_margin_s``; a bigger jump is rejected (``seq_jump``) and does not move the window, so one
     message with sequence 0xFFFFFFF5 cannot make the sender's next genuine messages look like replays;
   * a sender whose counter really jumped (restart with a counter that starts anywhere) is followed
     again after ``resync_after`` (3) consecutive rejected messages that agree with each other (each a
     plausible step from the one before, timestamps increasing and newer than the newest accepted):
     the window moves to them (``resyncs``).

   A last will (STATUS OFFLINE with the reserved sequence number ``MAX_SEQ``) is outside the window:
   the broker publishes the same will each time the client's connection is lost.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import Enum

from .messages import (
    GROUND_STATION_ID,
    MAX_SEQ,
    AddressKind,
    CommandKind,
    CommandMessage,
    DecodeError,
    LinkStatus,
    Message,
    MsgType,
    StateMessage,
    StatusMessage,
    TargetEstimateMessage,
    decode,
    peek_type,
)
from .topics import parse_topic


class Reason(str, Enum):
    BAD_TOPIC = "bad_topic"
    WRONG_VERSION = "wrong_version"
    WRONG_LENGTH = "wrong_length"
    MALFORMED = "malformed"
    NON_FINITE = "non_finite"
    OUT_OF_RANGE = "out_of_range"
    SENDER_MISMATCH = "sender_mismatch"
    FUTURE = "future"
    STALE = "stale"
    REPLAY = "replay"
    SEQ_JUMP = "seq_jump"


@dataclass(frozen=True, slots=True)
class ValidationResult:
    message: Message | None = None
    reason: Reason | None = None
    detail: str = ""

    @property
    def ok(self) -> bool:
        return self.reason is None

    def __bool__(self) -> bool:
        return self.ok


class SequenceWindow:
    """Anti-replay window of one (sender, type); see the module docstring (check 6).

    ``check(seq, ts, now)`` returns ``None`` (accepted, window updated) or the rejection ``Reason``.
    """

    __slots__ = (
        "rate",
        "burst",
        "margin",
        "width",
        "resync_after",
        "restart_gap",
        "hi",
        "hi_ts",
        "hi_rx",
        "seen",
        "cand",
        "resets",
        "resyncs",
    )

    def __init__(
        self,
        rate_hz: float,
        burst: int = 4,
        margin_s: float = 0.1,
        width: int = 256,
        resync_after: int = 3,
        restart_gap_s: float = 0.5,
    ):
        self.rate, self.burst, self.margin = float(rate_hz), int(burst), float(margin_s)
        self.width, self.resync_after, self.restart_gap = int(width), int(resync_after), float(restart_gap_s)
        self.hi = -1  # highest accepted sequence number
        self.hi_ts = -math.inf  # its timestamp (sender clock)
        self.hi_rx = -math.inf  # receiver clock when it was accepted
        self.seen: set[int] = set()  # accepted numbers in (hi - width, hi]
        self.cand: tuple[int, float, float, int] | None = None  # rejected jump track: seq, ts, rx, length
        self.resets = 0
        self.resyncs = 0

    def allowance(self, ts: float, now: float, ts_from: float, rx_from: float) -> float:
        elapsed = max(0.0, min(ts - ts_from, now - rx_from + self.margin))
        return self.burst + self.rate * elapsed

    def _restart(self, seq: int, ts: float, now: float) -> None:
        self.hi, self.hi_ts, self.hi_rx = seq, ts, now
        self.seen = {seq}
        self.cand = None

    def check(self, seq: int, ts: float, now: float) -> Reason | None:
        if self.hi < 0:
            self._restart(seq, ts, now)
            return None
        if seq > self.hi:
            if seq - self.hi <= self.allowance(ts, now, self.hi_ts, self.hi_rx):
                self.seen.add(seq)
                if len(self.seen) > 2 * self.width:
                    self.seen = {s for s in self.seen if s > seq - self.width}
                self.hi, self.hi_ts, self.hi_rx = seq, max(ts, self.hi_ts), now
                self.cand = None
                return None
            return self._candidate(seq, ts, now, Reason.SEQ_JUMP)
        if ts > self.hi_ts + self.restart_gap:  # a lower number, much later: the sender counts from 0 again
            self._restart(seq, ts, now)
            self.resets += 1
            return None
        if seq in self.seen:
            return Reason.REPLAY
        if seq > self.hi - self.width:  # unseen, inside the window: a late message
            self.seen.add(seq)
            return None
        return self._candidate(seq, ts, now, Reason.REPLAY)

    def _candidate(self, seq: int, ts: float, now: float, reason: Reason) -> Reason | None:
        """A rejected message; ``resync_after`` consistent ones in a row move the window to them."""
        c = self.cand
        if not ts > self.hi_ts:
            return reason
        if c is not None and seq > c[0] and ts > c[1] and seq - c[0] <= self.allowance(ts, now, c[1], c[2]):
            n = c[3] + 1
        else:
            n = 1
        if n >= self.resync_after:
            self._restart(seq, ts, now)
            self.resyncs += 1
            return None
        self.cand = (seq, ts, now, n)
        return reason


class MessageValidator:
    """Validates received messages for one receiver; see the module docstring for the checks.

    Parameters (SI): ``swarm`` the swarm name expected in topics; ``max_speed_mps`` the vehicles' max
    speed (state messages above it are out of range); ``max_target_speed_mps`` the same for target
    estimates; ``min_alt_m``/``max_alt_m`` the plausible WGS-84 height band; ``origin`` (lat_deg,
    lon_deg, h_m) with ``max_range_m``: the horizontal radius about the origin that states and target
    estimates must lie in (without an origin, only target estimates are range-checked, in NED);
    ``max_age_s`` (a number, or a mapping MsgType -> seconds, missing types use 1 s);
    ``clock_skew_s`` the tolerated sender-clock lead; ``clock`` returns now in UNIX seconds;
    ``max_seq_rate_hz`` (a number, or a mapping MsgType -> Hz, missing types 100 Hz), ``seq_burst``,
    ``seq_margin_s``, ``seq_window`` and ``resync_after``: the sequence window (check 6).
    """

    def __init__(
        self,
        swarm: str,
        *,
        max_speed_mps: float = 20.0,
        max_target_speed_mps: float = 40.0,
        max_target_turn_rate_rps: float = 5.0,
        min_alt_m: float = -500.0,
        max_alt_m: float = 10_000.0,
        origin: tuple[float, float, float] | None = None,
        max_range_m: float = 50_000.0,
        max_age_s: float | Mapping[MsgType, float] = 1.0,
        clock_skew_s: float = 0.25,
        clock: Callable[[], float] = time.time,
        max_id: int = 0xFFFE,
        max_seq_rate_hz: float | Mapping[MsgType, float] = 100.0,
        seq_burst: int = 4,
        seq_margin_s: float = 0.1,
        seq_window: int = 256,
        resync_after: int = 3,
    ):
        self.swarm = swarm
        self.max_speed_mps = float(max_speed_mps)
        self.max_target_speed_mps = float(max_target_speed_mps)
        self.max_target_turn_rate_rps = float(max_target_turn_rate_rps)
        self.min_alt_m = float(min_alt_m)
        self.max_alt_m = float(max_alt_m)
        self.origin = origin
        self.max_range_m = float(max_range_m)
        if isinstance(max_age_s, Mapping):
            self._max_age = {t: float(max_age_s.get(t, 1.0)) for t in MsgType}
        else:
            self._max_age = {t: float(max_age_s) for t in MsgType}
        self.clock_skew_s = float(clock_skew_s)
        self.clock = clock
        self.max_id = max_id
        if isinstance(max_seq_rate_hz, Mapping):
            self._seq_rate = {t: float(max_seq_rate_hz.get(t, 100.0)) for t in MsgType}
        else:
            self._seq_rate = {t: float(max_seq_rate_hz) for t in MsgType}
        self._seq_args = (int(seq_burst), float(seq_margin_s), int(seq_window), int(resync_after))
        self.rejections: Counter[Reason] = Counter()
        self.accepted = 0
        #: (msg_type, sender) -> its sequence window
        self._windows: dict[tuple[MsgType, int], SequenceWindow] = {}
        #: (msg_type, sender) -> sequence jumps rejected (the senders a poisoning attempt came from)
        self.seq_jumps: Counter[tuple[MsgType, int]] = Counter()

    # ---------------------------------------------------------------------------------------- API

    @property
    def rejected(self) -> int:
        return sum(self.rejections.values())

    def validate(self, topic: str, payload: bytes, authenticated_id: int | None = None) -> ValidationResult:
        """Validate one received message. Never raises."""
        try:
            return self._validate(topic, payload, authenticated_id)
        except Exception as exc:  # defensive: a bug must not turn bad input into an exception
            return self._reject(Reason.MALFORMED, f"validator error: {type(exc).__name__}: {exc}")

    def reset_sender(self, msg_type: MsgType, sender: int) -> None:
        """Forget the sequence window of a sender (e.g. after its last will: it restarts from anywhere)."""
        self._windows.pop((msg_type, sender), None)

    @property
    def resets(self) -> int:
        """Senders followed through a counter restart (sequence numbers from 0 again)."""
        return sum(w.resets for w in self._windows.values())

    @property
    def resyncs(self) -> int:
        """Windows moved to a sender whose counter jumped (``resync_after`` consistent messages)."""
        return sum(w.resyncs for w in self._windows.values())

    # ---------------------------------------------------------------------------------------- checks

    def _reject(self, reason: Reason, detail: str) -> ValidationResult:
        self.rejections[reason] += 1
        return ValidationResult(None, reason, detail)

    def _validate(self, topic, payload, authenticated_id) -> ValidationResult:
        info = parse_topic(topic)
        if info is None:
            return self._reject(Reason.BAD_TOPIC, f"topic {topic!r} is not of the scheme")
        if info.swarm != self.swarm:
            return self._reject(Reason.BAD_TOPIC, f"swarm {info.swarm!r}, expected {self.swarm!r}")
        t = peek_type(payload) if isinstance(payload, (bytes, bytearray, memoryview)) else None
        if t is not None and t != info.msg_type:
            return self._reject(Reason.BAD_TOPIC, f"{t.name} message on a {info.msg_type.name} topic")
        try:
            msg = decode(payload)
        except DecodeError as exc:
            return self._reject(Reason(exc.reason), exc.detail)

        problem = self._range_problem(msg)
        if problem:
            return self._reject(Reason.OUT_OF_RANGE, problem)

        # identity
        if msg.msg_type == MsgType.COMMAND:
            assert isinstance(msg, CommandMessage)
            if msg.issuer_id != GROUND_STATION_ID:
                return self._reject(Reason.SENDER_MISMATCH, f"command issued by {msg.issuer_id}, not the ground station")
            if msg.address_kind != info.address_kind or (
                msg.address_kind != AddressKind.ALL and msg.address_id != info.address_id
            ):
                return self._reject(Reason.SENDER_MISMATCH, "command address does not match its topic")
            if authenticated_id is not None and authenticated_id != GROUND_STATION_ID:
                return self._reject(Reason.SENDER_MISMATCH, f"command from authenticated client {authenticated_id}")
        else:
            if msg.sender != info.sender_id:
                return self._reject(Reason.SENDER_MISMATCH, f"sender {msg.sender} on the topic of {info.sender_id}")
            if authenticated_id is not None and msg.sender != authenticated_id:
                return self._reject(Reason.SENDER_MISMATCH, f"sender {msg.sender}, authenticated client {authenticated_id}")

        # freshness
        now = self.clock()
        age = now - msg.timestamp
        if -age > self.clock_skew_s:
            return self._reject(Reason.FUTURE, f"timestamp {-age:.3f} s in the future")
        max_age = self._max_age[msg.msg_type]
        if age > max_age:
            return self._reject(Reason.STALE, f"{age:.3f} s old (max {max_age} s)")

        # sequence window; a last will (STATUS OFFLINE with the reserved sequence number MAX_SEQ, made when
        # the client connects and published by the broker whenever the connection is lost) is outside it
        if isinstance(msg, StatusMessage) and msg.seq == MAX_SEQ and msg.link == LinkStatus.OFFLINE:
            self.accepted += 1
            return ValidationResult(msg)
        key = (msg.msg_type, msg.sender)
        w = self._windows.get(key)
        if w is None:
            w = self._windows[key] = SequenceWindow(self._seq_rate[msg.msg_type], *self._seq_args)
        hi = w.hi
        why = w.check(msg.seq, msg.timestamp, now)
        if why is Reason.SEQ_JUMP:
            self.seq_jumps[key] += 1
            return self._reject(why, f"seq {msg.seq} jumps {msg.seq - hi} past {hi}, more than the elapsed time allows")
        if why is not None:
            return self._reject(why, f"seq {msg.seq} already seen or older than the window (highest {hi})")
        self.accepted += 1
        return ValidationResult(msg)

    def _range_problem(self, msg: Message) -> str | None:
        if msg.sender != GROUND_STATION_ID and msg.sender > self.max_id:
            return f"sender id {msg.sender} > {self.max_id}"
        if isinstance(msg, StateMessage):
            if abs(msg.lat_deg) > 90.0:
                return f"latitude {msg.lat_deg}"
            if abs(msg.lon_deg) > 180.0:
                return f"longitude {msg.lon_deg}"
            if not self.min_alt_m <= msg.alt_m <= self.max_alt_m:
                return f"altitude {msg.alt_m} m outside [{self.min_alt_m}, {self.max_alt_m}]"
            if msg.speed > self.max_speed_mps:
                return f"speed {msg.speed:.3f} m/s > {self.max_speed_mps}"
            if self.origin is not None:
                n, e, _ = msg.position_ned(self.origin)
                r = math.hypot(n, e)
                if not r <= self.max_range_m:
                    return f"{r:.0f} m from the origin (max {self.max_range_m})"
            return None
        if isinstance(msg, TargetEstimateMessage):
            n, e, d = msg.p_ned
            r = math.hypot(n, e)
            if not r <= self.max_range_m:
                return f"target {r:.0f} m from the origin (max {self.max_range_m})"
            if not -self.max_alt_m <= d <= -self.min_alt_m:
                return f"target down {d} m"
            s = math.sqrt(sum(v * v for v in msg.v_ned))
            if s > self.max_target_speed_mps:
                return f"target speed {s:.3f} m/s > {self.max_target_speed_mps}"
            return _covariance_problem(msg.covariance()) or self._heading_problem(msg)
        if isinstance(msg, CommandMessage):
            if msg.address_kind == AddressKind.ALL and msg.address_id != 0:
                return "address id must be 0 for ALL"
            if msg.address_kind != AddressKind.ALL and msg.address_id > self.max_id:
                return f"address id {msg.address_id}"
            if msg.kind == CommandKind.FORMATION and msg.formation is None:
                return "formation command without a formation"
        return None

    def _heading_problem(self, msg: TargetEstimateMessage) -> str | None:
        """The optional heading of a TARGET message: ψ in [−π, π], |ψ̇| at most ``max_target_turn_rate_rps``,
        its 2x2 covariance positive semi-definite."""
        if msg.heading is None:
            return None
        psi, rate, a, b, c = msg.heading
        if not abs(psi) <= math.pi + 1e-9:
            return f"target heading {psi} rad outside [-pi, pi]"
        if not abs(rate) <= self.max_target_turn_rate_rps:
            return f"target turn rate {rate:.3f} rad/s > {self.max_target_turn_rate_rps}"
        if a < 0.0 or c < 0.0:
            return "heading covariance diagonal is negative"
        if b * b > a * c * (1 + 1e-9) + 1e-300:
            return "heading covariance |c01| > sqrt(c00 c11)"
        return None


def _covariance_problem(c: list[list[float]]) -> str | None:
    for i in range(4):
        if c[i][i] < 0.0:
            return f"covariance diagonal {i} is negative"
    for i in range(4):
        for j in range(i + 1, 4):
            if c[i][j] * c[i][j] > c[i][i] * c[j][j] * (1 + 1e-9) + 1e-300:
                return f"covariance |c{i}{j}| > sqrt(c{i}{i} c{j}{j})"
    import numpy as np

    w = np.linalg.eigvalsh(np.asarray(c))
    scale = max(float(np.trace(np.asarray(c))), 1e-300)
    if not (math.isfinite(float(w[0])) and w[0] >= -1e-9 * scale):
        return "covariance is not positive semi-definite"
    return None
