"""Wire format, topic scheme and MessageValidator (no broker needed)."""

from __future__ import annotations

import math
import random
import struct
import time
import zlib
from collections import Counter

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from encircle.comms import (
    GROUND_STATION_ID,
    NO_TARGET,
    AckMessage,
    AckStatus,
    AddressKind,
    CommandKind,
    CommandMessage,
    DecodeError,
    FormationSpec,
    LinkStatus,
    MessageValidator,
    Mode,
    MsgType,
    Reason,
    StateMessage,
    StatusMessage,
    TargetEstimateMessage,
    decode,
    encode,
    parse_topic,
    subscriptions,
    topic_for,
)
from encircle.comms.messages import HEADER, SIZES

SWARM = "s1"
NOW = 1_700_000_000.0
ORIGIN = (31.0, 121.0, 10.0)

f64 = st.floats(allow_nan=False, allow_infinity=False, width=64)
u16 = st.integers(0, 0xFFFE)
u32 = st.integers(0, 0xFFFFFFFF)

states = st.builds(StateMessage, u16, u32, f64, f64, f64, f64, f64, f64, f64, st.sampled_from(Mode))
targets = st.builds(
    TargetEstimateMessage, u16, u16, u32, f64, st.tuples(f64, f64, f64), st.tuples(f64, f64, f64), st.tuples(*[f64] * 10)
)
names = st.from_regex(r"[A-Za-z0-9_.\-]{1,32}", fullmatch=True)
formations = st.builds(
    FormationSpec, names, st.dictionaries(names, st.one_of(f64, st.lists(f64, max_size=8).map(tuple)), max_size=4)
)
commands = st.one_of(
    st.builds(
        CommandMessage, u32, u32, f64, st.sampled_from([CommandKind.LAND, CommandKind.RETURN]), st.sampled_from(AddressKind), u16
    ),
    st.builds(
        CommandMessage, u32, u32, f64, st.just(CommandKind.LOCK), st.sampled_from(AddressKind), u16, st.integers(0, NO_TARGET - 1)
    ),
    st.builds(
        CommandMessage,
        u32,
        u32,
        f64,
        st.just(CommandKind.FORMATION),
        st.sampled_from(AddressKind),
        u16,
        st.just(NO_TARGET),
        formations,
    ),
)
acks = st.builds(AckMessage, u16, u32, st.sampled_from(AckStatus), u32, f64)
statuses = st.builds(StatusMessage, u16, u32, f64, st.sampled_from(LinkStatus), st.sampled_from(Mode))


@settings(max_examples=300, deadline=None)
@given(st.one_of(states, targets, commands, acks, statuses))
def test_round_trip(msg):
    data = encode(msg)
    back = decode(data)
    assert back == msg
    assert type(back) is type(msg)
    if msg.msg_type != MsgType.COMMAND:
        assert len(data) == SIZES[msg.msg_type]


def test_sizes_and_layout():
    assert SIZES == {
        MsgType.STATE: 69,
        MsgType.TARGET: 150,
        MsgType.COMMAND: 32,
        MsgType.ACK: 25,
        MsgType.STATUS: 22,
        MsgType.VEHICLE: 36,
    }
    m = StateMessage(7, 42, NOW, 31.5, 121.25, 20.0, 1.0, -2.0, 0.5, Mode.TRACKING)
    data = encode(m)
    assert struct.unpack_from("<BBHId", data) == (1, MsgType.STATE, 7, 42, NOW)
    assert struct.unpack_from("<6dB", data, 16) == (31.5, 121.25, 20.0, 1.0, -2.0, 0.5, Mode.TRACKING)
    assert struct.unpack_from("<I", data, 65)[0] == zlib.crc32(data[:65])


def test_state_ned_helpers():
    m = StateMessage.from_ned(1, 0, NOW, (10.0, -20.0, -15.0), (1.0, 2.0, 0.0), ORIGIN, Mode.HOVER)
    n, e, d = m.position_ned(ORIGIN)
    assert (n, e, d) == pytest.approx((10.0, -20.0, -15.0), abs=1e-6)
    assert decode(encode(m)) == m


def test_covariance_pack():
    c = [[4.0, 1.0], [1.0, 9.0]]
    up = TargetEstimateMessage.pack_covariance(c)
    m = TargetEstimateMessage(3, 1, 0, NOW, (1.0, 2.0, 0.0), (0.0, 0.0, 0.0), up)
    full = m.covariance()
    assert full[0][:2] == [4.0, 1.0] and full[1][:2] == [1.0, 9.0] and full[2][2] == 0.0


@given(u16, u16)
def test_topics_round_trip(agent, group):
    for msg in (
        StateMessage(agent, 0, 0, 0, 0, 0, 0, 0, 0),
        AckMessage(agent, 1, AckStatus.ACCEPTED),
        StatusMessage(agent, 0, 0.0),
        TargetEstimateMessage(agent, 0, 0, 0.0, (0, 0, 0), (0, 0, 0)),
    ):
        info = parse_topic(topic_for(SWARM, msg))
        assert info.swarm == SWARM and info.msg_type == msg.msg_type and info.sender_id == agent
    info = parse_topic(topic_for(SWARM, CommandMessage(1, 0, 0.0, CommandKind.LAND, AddressKind.GROUP, group)))
    assert info.address_kind == AddressKind.GROUP and info.address_id == group
    assert parse_topic(f"encircle/{SWARM}/cmd/all").address_kind == AddressKind.ALL
    assert subscriptions(SWARM) == [f"encircle/{SWARM}/#"]
    assert f"encircle/{SWARM}/cmd/group/{group}" in subscriptions(SWARM, agent, group)


@pytest.mark.parametrize(
    "topic",
    [
        "",
        "encircle",
        "encircle/s1/state",
        "encircle/s1/state/01",
        "encircle/s1/state/65535",
        "encircle/s1/state/-1",
        "encircle/s1/state/1/x",
        "encircle/s 1/state/1",
        "other/s1/state/1",
        "encircle/s1/cmd/agent",
        "encircle/s1/cmd/foo/1",
        "encircle/s1/bogus/1",
        "encircle/s1/state/١",
    ],
)
def test_bad_topics(topic):
    assert parse_topic(topic) is None


# --------------------------------------------------------------------------------------------- validator


def make_validator(**kw):
    return MessageValidator(SWARM, max_speed_mps=15.0, clock=lambda: NOW, origin=ORIGIN, max_range_m=5000.0, **kw)


def good_state(agent=1, seq=0, dt=-0.05, **over):
    base = StateMessage.from_ned(agent, seq, NOW + dt, (5.0, 5.0, -10.0), (1.0, 0.0, 0.0), ORIGIN, Mode.FORMATION)
    vals = {f: getattr(base, f) for f in base.__dataclass_fields__}
    vals.update(over)
    return StateMessage(**vals)


def good_target(source=3, seq=0, dt=-0.05, **over):
    vals = dict(
        source_id=source,
        target_id=1,
        seq=seq,
        timestamp=NOW + dt,
        p_ned=(20.0, -4.0, 0.0),
        v_ned=(2.0, 0.5, 0.0),
        cov_upper=TargetEstimateMessage.pack_covariance([[1.0, 0.1, 0, 0], [0.1, 1.0, 0, 0], [0, 0, 0.5, 0], [0, 0, 0, 0.5]]),
    )
    vals.update(over)
    return TargetEstimateMessage(**vals)


def good_command(seq=0, dt=-0.05, **over):
    vals = dict(
        command_id=9,
        seq=seq,
        timestamp=NOW + dt,
        kind=CommandKind.FORMATION,
        address_kind=AddressKind.GROUP,
        address_id=2,
        formation=FormationSpec("circle", {"radius_m": 5.0}),
    )
    vals.update(over)
    return CommandMessage(**vals)


def good_ack(agent=1, seq=0, dt=-0.05):
    return AckMessage(agent, 9, AckStatus.ACCEPTED, seq, NOW + dt)


def good_status(agent=1, seq=0, dt=-0.05):
    return StatusMessage(agent, seq, NOW + dt, LinkStatus.ONLINE, Mode.HOVER)


def send(v, msg, topic=None, **kw):
    return v.validate(topic or topic_for(SWARM, msg), encode(msg), **kw)


def test_accepts_good_messages():
    v = make_validator()
    for m in (good_state(), good_target(), good_command(), good_ack(), good_status()):
        r = send(v, m)
        assert r.ok, r
        assert r.message == m
    assert v.accepted == 5 and v.rejected == 0


@pytest.mark.parametrize(
    "msg, topic, reason",
    [
        (good_state(lat_deg=91.0), None, Reason.OUT_OF_RANGE),
        (good_state(lon_deg=-180.5), None, Reason.OUT_OF_RANGE),
        (good_state(alt_m=50_000.0), None, Reason.OUT_OF_RANGE),
        (good_state(v_n=15.1), None, Reason.OUT_OF_RANGE),
        (good_state(lat_deg=31.2), None, Reason.OUT_OF_RANGE),  # 22 km from the origin
        (good_state(lat_deg=math.nan), None, Reason.NON_FINITE),
        (good_state(v_d=math.inf), None, Reason.NON_FINITE),
        (good_state(timestamp=math.nan), None, Reason.NON_FINITE),
        (good_state(dt=+1.0), None, Reason.FUTURE),
        (good_state(dt=-1.5), None, Reason.STALE),
        (good_state(agent=2), f"encircle/{SWARM}/state/1", Reason.SENDER_MISMATCH),
        (good_state(), "encircle/other/state/1", Reason.BAD_TOPIC),
        (good_state(), f"encircle/{SWARM}/target/1", Reason.BAD_TOPIC),
        (good_target(p_ned=(9000.0, 0.0, 0.0)), None, Reason.OUT_OF_RANGE),
        (good_target(v_ned=(50.0, 0.0, 0.0)), None, Reason.OUT_OF_RANGE),
        (good_target(cov_upper=(-1.0,) + (0.0,) * 9), None, Reason.OUT_OF_RANGE),
        (good_target(cov_upper=(1.0, 2.0, 0, 0, 1.0, 0, 0, 1.0, 0, 1.0)), None, Reason.OUT_OF_RANGE),
        (good_target(cov_upper=(1.0, 0.9, 0.9, 0, 1.0, -0.9, 0, 1.0, 0, 1.0)), None, Reason.OUT_OF_RANGE),  # not PSD
        (good_target(source=1), f"encircle/{SWARM}/target/3", Reason.SENDER_MISMATCH),
        (good_command(issuer_id=4), None, Reason.SENDER_MISMATCH),
        (good_command(), f"encircle/{SWARM}/cmd/group/3", Reason.SENDER_MISMATCH),
        (good_command(), f"encircle/{SWARM}/cmd/all", Reason.SENDER_MISMATCH),
        (good_command(address_kind=AddressKind.ALL, address_id=5), f"encircle/{SWARM}/cmd/all", Reason.OUT_OF_RANGE),
        (good_ack(dt=-2.0), None, Reason.STALE),
    ],
)
def test_rejections(msg, topic, reason):
    v = make_validator()
    r = send(v, msg, topic)
    assert not r.ok and r.reason == reason, r
    assert v.rejections == Counter({reason: 1}) and v.accepted == 0


@pytest.mark.parametrize(
    "payload, reason",
    [
        (b'{"name":"circle","params":{"radius_m":1e400}}', Reason.NON_FINITE),
        (b'{"name":"circle","params":{"radius_m":-Infinity}}', Reason.NON_FINITE),
        (b'{"name":"circle","params":{"offsets":[1.0,NaN]}}', Reason.NON_FINITE),
        (b'{"name":"circle","params":{"radius_m":"5"}}', Reason.MALFORMED),
        (b'{"name":"circ le","params":{}}', Reason.MALFORMED),
    ],
)
def test_formation_payload_rejections(payload, reason):
    good = encode(good_command())
    head = bytearray(good[: HEADER.size + 12])
    struct.pack_into("<H", head, HEADER.size + 10, len(payload))
    v = make_validator()
    r = v.validate(topic_for(SWARM, good_command()), _with_crc(bytes(head) + payload))
    assert r.reason == reason, r
    with pytest.raises(ValueError):
        encode(good_command(formation=FormationSpec("circle", {"radius_m": math.inf})))


def test_authenticated_client_mismatch():
    v = make_validator()
    assert send(v, good_state(agent=1), authenticated_id=2).reason == Reason.SENDER_MISMATCH
    assert send(v, good_command(), authenticated_id=5).reason == Reason.SENDER_MISMATCH
    assert send(v, good_state(agent=1), authenticated_id=1).ok
    assert send(v, good_command(), authenticated_id=GROUND_STATION_ID).ok


def test_replay_and_duplicates():
    v = make_validator()
    m0, m1 = good_state(seq=10), good_state(seq=11)
    assert send(v, m0).ok and send(v, m1).ok
    assert send(v, m1).reason == Reason.REPLAY  # QoS 1 re-delivery / overlapping subscription
    assert send(v, m0).reason == Reason.REPLAY  # older
    # sequence numbers are per (sender, type): the first ack from agent 1 is new
    assert send(v, good_ack(seq=0)).ok
    # a different sender has its own counter
    assert send(v, good_state(agent=2, seq=0)).ok


def test_restart_of_sender_accepted_after_max_age():
    t = [NOW]
    v = MessageValidator(SWARM, clock=lambda: t[0], max_age_s=1.0)
    assert send(v, good_state(seq=500)).ok
    t[0] = NOW + 0.5
    assert send(v, good_state(seq=0, dt=0.45)).reason == Reason.REPLAY  # too soon: could be a replay
    t[0] = NOW + 1.2
    assert send(v, good_state(seq=0, dt=1.15)).ok  # sender restarted and counts from 0


def test_validator_never_raises_on_odd_input():
    v = make_validator()
    for topic, payload in [
        (None, b""),
        (b"x", b""),
        ("encircle/s1/state/1", None),
        ("encircle/s1/state/1", 12),
        ("encircle/s1/state/1", "text"),
        ("encircle/s1/state/1", bytearray(69)),
        ("encircle/s1/state/1", memoryview(b"\x01\x01")),
    ]:
        r = v.validate(topic, payload)
        assert not r.ok
    assert v.rejected == 7


def test_decode_errors_are_decode_error():
    for data in (b"", b"\x01", b"\x02\x01" + bytes(67), b"\x01\x09" + bytes(67), bytes(69)):
        with pytest.raises(DecodeError):
            decode(data)


# --------------------------------------------------------------------------------------------- fuzz


def _reencode_with_float(msg_bytes: bytes, float_offset: int, value: float) -> bytes:
    """Put ``value`` into the f64 at ``float_offset`` and fix the CRC (so only the value is bad)."""
    b = bytearray(msg_bytes[:-4])
    struct.pack_into("<d", b, float_offset, value)
    return bytes(b) + struct.pack("<I", zlib.crc32(bytes(b)))


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


def test_fuzz_malformed_never_accepted():
    rng = random.Random(20240613)
    v = make_validator()
    # originals, accepted first (so that their copies are replays)
    originals = []
    for i in range(40):
        for m in (
            good_state(agent=1 + i % 4, seq=i),
            good_target(seq=i),
            good_command(seq=i),
            good_ack(agent=1 + i % 4, seq=i),
            good_status(agent=1 + i % 4, seq=i),
        ):
            r = send(v, m)
            assert r.ok, r
            originals.append((topic_for(SWARM, m), m, encode(m)))
    accepted_before, rejected_before = v.accepted, v.rejected
    float_offsets = {  # offsets of f64 fields past the header's timestamp (8)
        MsgType.STATE: [8] + [16 + 8 * k for k in range(6)],
        MsgType.TARGET: [8] + [18 + 8 * k for k in range(16)],
    }
    cases: list[tuple[str, str, bytes]] = []

    def add(kind, topic, data):
        cases.append((kind, topic, data))

    while len(cases) < 12_000:
        topic, m, data = rng.choice(originals)
        k = rng.randrange(11)
        if k == 0:  # random bytes, any length
            add("random", topic, rng.randbytes(rng.randrange(0, 200)))
        elif k == 1:  # random bytes that look like the right type and length
            n = SIZES[m.msg_type] if m.msg_type != MsgType.COMMAND else len(data)
            add("random_shaped", topic, bytes([1, m.msg_type]) + rng.randbytes(n - 2))
        elif k == 2:  # truncated / extended
            cut = rng.randrange(0, len(data))
            add("truncated", topic, data[:cut] if rng.random() < 0.7 else data + rng.randbytes(rng.randrange(1, 9)))
        elif k == 3:  # 1..3 bit flips
            b = bytearray(data)
            for bit in rng.sample(range(len(b) * 8), rng.randrange(1, 4)):
                b[bit // 8] ^= 1 << (bit % 8)
            add("bitflip", topic, bytes(b))
        elif k == 4 and m.msg_type in float_offsets:  # NaN / inf in a float field, CRC fixed up
            off = rng.choice(float_offsets[m.msg_type])
            add("nonfinite", topic, _reencode_with_float(data, off, rng.choice([math.nan, math.inf, -math.inf])))
        elif k == 5:  # wrong version, CRC fixed up
            b = bytearray(data[:-4])
            b[0] = rng.choice([0, 2, 3, 255])
            add("version", topic, _with_crc(bytes(b)))
        elif k == 6 and m.msg_type != MsgType.COMMAND:  # forged sender id (valid CRC), fresh seq
            b = bytearray(data[:-4])
            struct.pack_into("<HI", b, 2, rng.choice([x for x in range(0, 10) if x != m.sender]), 10_000 + len(cases))
            add("forged", topic, _with_crc(bytes(b)))
        elif k == 6:  # forged command issuer
            b = bytearray(data[:-4])
            struct.pack_into("<HI", b, 2, rng.randrange(0, 0xFFFF), 10_000 + len(cases))
            add("forged", topic, _with_crc(bytes(b)))
        elif k == 7:  # replay of an accepted original
            add("replay", topic, data)
        elif k == 8:  # stale or future timestamp, fresh seq
            b = bytearray(data[:-4])
            ts = NOW + rng.choice([-1, 1]) * rng.uniform(1.01, 1e6)
            struct.pack_into("<Id", b, 4, 10_000 + len(cases), ts)
            add("time", topic, _with_crc(bytes(b)))
        elif k == 9:  # right bytes on the wrong topic
            other = rng.choice([t for t, mm, _ in originals if mm.msg_type != m.msg_type])
            add("wrong_topic", other, data)
        elif k == 10 and m.msg_type == MsgType.STATE:  # out of range (lat, lon, alt, speed), fresh seq
            b = bytearray(data[:-4])
            struct.pack_into("<I", b, 4, 10_000 + len(cases))
            field, val = rng.choice(
                [
                    (16, rng.uniform(90.0001, 1e300)),
                    (24, -rng.uniform(180.0001, 1e300)),
                    (32, rng.uniform(10_001, 1e9)),
                    (40, rng.uniform(15.01, 1e5)),
                ]
            )
            struct.pack_into("<d", b, field, val)
            add("range", topic, _with_crc(bytes(b)))
        elif k == 10 and m.msg_type == MsgType.COMMAND:  # bad formation payloads
            body = rng.choice(
                [
                    b"{",
                    b"[]",
                    b'{"name": 3}',
                    b'{"name": "c", "params": {"r": NaN}}',
                    b'{"name": "c", "params": {"r": true}}',
                    b"\xff\xfe",
                    b'{"name": "", "params": {}}',
                    b'{"name": "c", "params": {"r": [1, "x"]}}',
                    b'{"name": "c", "x": 1}',
                    b"[" * 5000,
                ]
            )[:1024]
            head = bytearray(data[: HEADER.size + 12])
            struct.pack_into("<I", head, 4, 10_000 + len(cases))
            struct.pack_into("<H", head, HEADER.size + 10, len(body))
            add("payload", topic, _with_crc(bytes(head) + body))

    t0 = time.perf_counter()
    reasons_by_kind: dict[str, Counter] = {}
    for kind, topic, data in cases:
        r = v.validate(topic, data)
        assert not r.ok, (kind, topic, data.hex(), r.message)
        reasons_by_kind.setdefault(kind, Counter())[r.reason] += 1
    per_msg_us = (time.perf_counter() - t0) / len(cases) * 1e6

    assert len(cases) >= 10_000
    assert v.accepted == accepted_before  # zero accepted
    assert v.rejected - rejected_before == len(cases)
    # the crafted ones are rejected for the expected reason
    assert set(reasons_by_kind["nonfinite"]) == {Reason.NON_FINITE}
    assert set(reasons_by_kind["version"]) == {Reason.WRONG_VERSION}
    assert set(reasons_by_kind["forged"]) == {Reason.SENDER_MISMATCH}
    assert set(reasons_by_kind["replay"]) == {Reason.REPLAY}
    assert set(reasons_by_kind["time"]) <= {Reason.STALE, Reason.FUTURE}
    assert set(reasons_by_kind["wrong_topic"]) == {Reason.BAD_TOPIC}
    assert set(reasons_by_kind["range"]) == {Reason.OUT_OF_RANGE}
    assert set(reasons_by_kind["payload"]) <= {Reason.MALFORMED, Reason.NON_FINITE}
    assert set(reasons_by_kind["bitflip"]) <= {Reason.MALFORMED, Reason.WRONG_VERSION, Reason.BAD_TOPIC, Reason.WRONG_LENGTH}
    print(f"fuzz: {len(cases)} malformed, {per_msg_us:.1f} us/message, {dict(sum(reasons_by_kind.values(), Counter()))}")


def test_codec_speed():
    m = good_state()
    data = encode(m)
    n = 20_000
    t0 = time.perf_counter()
    for _ in range(n):
        encode(m)
    t1 = time.perf_counter()
    for _ in range(n):
        decode(data)
    t2 = time.perf_counter()
    v2 = MessageValidator(SWARM, clock=lambda: NOW)
    topic = topic_for(SWARM, m)
    payloads = [encode(good_state(seq=i)) for i in range(n)]
    t3 = time.perf_counter()
    for p in payloads:
        v2.validate(topic, p)
    t4 = time.perf_counter()
    assert v2.accepted == n
    enc, dec, val = [(b - a) / n * 1e6 for a, b in ((t0, t1), (t1, t2), (t3, t4))]
    print(f"state: encode {enc:.2f} us, decode {dec:.2f} us, validate (no origin) {val:.2f} us")
    assert enc < 100 and dec < 100 and val < 300  # lax: shared CI cores
