"""The MAVLink messages the bridge sends, encoded and decoded with pymavlink, against ArduPilot's and PX4's
documented expectations (PX4 has no SITL here: this is its test, at the message level; ArduCopter's
behaviour on these messages is tested with the real SITL in tests/integration/test_sitl.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from encircle.comms.messages import StateMessage
from encircle.control.attitude import accel_to_attitude
from encircle.control.law import Command
from encircle.flight.mavlink import (
    ACCEL_TYPE_MASK,
    ATTITUDE_TYPE_MASK,
    COPTER_MODES,
    MAV_FRAME_LOCAL_NED,
    ArduPilotLink,
    FlightError,
    PX4Link,
    _Sample,
    accel_target_fields,
    attitude_target_fields,
    euler_to_quaternion,
    normalized_thrust,
    px4_custom_mode,
    quaternion_to_euler,
)
from encircle.geodesy import DEFAULT_ORIGIN, geodetic_to_ned, ned_to_geodetic

G = 9.80665


class _Wire:
    """A pymavlink encoder writing into a byte buffer, and a decoder for what it wrote."""

    def __init__(self):
        self.buf = bytearray()
        self.tx = mavlink2.MAVLink(self, srcSystem=245, srcComponent=191)
        self.rx = mavlink2.MAVLink(None)

    def write(self, b):
        self.buf += b

    def decode(self):
        msgs = self.rx.parse_buffer(bytes(self.buf)) or []
        self.buf.clear()
        return msgs


def _command(U, yaw=0.3, mass=1.5):
    sp = accel_to_attitude(np.asarray(U, float).reshape(1, 3), np.array([yaw]), mass, np.deg2rad(35.0))
    return Command(sp, np.zeros(1, np.int8))


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-1.2, 1.2),
    st.floats(-1.2, 1.2),
    st.floats(-math.pi + 1e-3, math.pi - 1e-3),
)
def test_quaternion_is_the_zyx_attitude(roll, pitch, yaw):
    q = euler_to_quaternion(roll, pitch, yaw)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    np.testing.assert_allclose(quaternion_to_euler(q), (roll, pitch, yaw), atol=1e-9)
    # the quaternion's rotation is the ZYX rotation matrix of the frames module (body -> NED)
    from encircle.frames import rotation_body_to_world

    w, x, y, z = q
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    np.testing.assert_allclose(R, rotation_body_to_world(np.array([[roll, pitch, yaw]]))[0], atol=1e-9)


def test_thrust_normalized_by_hover():
    assert normalized_thrust(1.5 * G, 1.5, 0.37) == pytest.approx(0.37)  # hover thrust holds altitude
    assert normalized_thrust(2 * 1.5 * G, 1.5, 0.37) == pytest.approx(0.74)
    assert normalized_thrust(1e6, 1.5, 0.37) == 1.0 and normalized_thrust(-1.0, 1.5, 0.37) == 0.0


@pytest.mark.parametrize("U", [[0.0, 0.0, 0.0], [2.0, -1.0, 0.5], [-3.0, 2.0, -1.0]])
def test_set_attitude_target_encodes_eq36(U):
    """ArduCopter (GUIDED, GUID_OPTIONS bit 3) and PX4 (OFFBOARD) read the same fields: the quaternion of
    Eq. 36's roll/pitch/yaw, body rates ignored (type mask bits 0-2), thrust normalized to [0, 1]."""
    cmd = _command(U)
    f = attitude_target_fields(cmd, 1.5, 0.37)
    w = _Wire()
    w.tx.set_attitude_target_send(1234, 1, 1, f["type_mask"], f["q"], 0, 0, 0, f["thrust"])
    (m,) = w.decode()
    assert m.get_type() == "SET_ATTITUDE_TARGET" and m.type_mask == ATTITUDE_TYPE_MASK == 7
    sp = cmd.setpoint
    np.testing.assert_allclose(quaternion_to_euler(m.q), (sp.roll[0], sp.pitch[0], sp.yaw[0]), atol=1e-6)
    assert m.thrust == pytest.approx(sp.thrust[0] / (1.5 * G) * 0.37, rel=1e-6)
    assert 0.0 <= m.thrust <= 1.0
    if U == [0.0, 0.0, 0.0]:
        assert m.thrust == pytest.approx(0.37, rel=1e-6) and abs(quaternion_to_euler(m.q)[0]) < 1e-9


def test_tilt_compensated_thrust_keeps_the_vertical_acceleration():
    """With the measured tilt equal to the commanded one the thrust is Eq. 36's; with a lagging (smaller)
    tilt it is smaller, so that its vertical component stays m (g − U_d)."""
    cmd = _command([3.0, -2.0, 0.5])
    sp = cmd.setpoint
    reached = math.cos(sp.roll[0]) * math.cos(sp.pitch[0])
    assert attitude_target_fields(cmd, 1.5, 0.37, reached)["thrust"] == pytest.approx(
        attitude_target_fields(cmd, 1.5, 0.37)["thrust"]
    )
    level = attitude_target_fields(cmd, 1.5, 0.37, 1.0)["thrust"]
    assert level == pytest.approx((G - sp.accel[0, 2]) / G * 0.37)
    assert level < attitude_target_fields(cmd, 1.5, 0.37)["thrust"]
    assert attitude_target_fields(cmd, 1.5, 0.37, 0.01, min_cos=0.5)["thrust"] == pytest.approx(2 * level)  # bounded


def test_set_position_target_carries_the_limited_acceleration():
    """Acceleration set-point: LOCAL_NED frame, position/velocity/yaw-rate ignored (ArduCopter GUIDED and
    PX4 OFFBOARD both accept acceleration-only targets), the limited U in afx/afy/afz (NED), yaw held."""
    cmd = _command([2.0, -1.0, 0.5], yaw=0.7)
    f = accel_target_fields(cmd)
    w = _Wire()
    w.tx.set_position_target_local_ned_send(
        99, 1, 1, f["coordinate_frame"], f["type_mask"], 0, 0, 0, 0, 0, 0, f["afx"], f["afy"], f["afz"], f["yaw"], 0
    )
    (m,) = w.decode()
    assert m.coordinate_frame == MAV_FRAME_LOCAL_NED == 1
    assert m.type_mask == ACCEL_TYPE_MASK == 0x83F
    assert m.type_mask & 0b111 == 0b111 and m.type_mask & 0b111000 == 0b111000  # position, velocity ignored
    assert not m.type_mask & 0b111000000 and not m.type_mask & 0x200  # acceleration used, not as force
    assert not m.type_mask & 0x400 and m.type_mask & 0x800  # yaw used, yaw rate ignored
    np.testing.assert_allclose([m.afx, m.afy, m.afz], cmd.setpoint.accel[0], rtol=1e-6)
    assert m.yaw == pytest.approx(0.7)


def test_px4_custom_modes():
    """PX4 custom_mode = main_mode << 16 | sub_mode << 24 (px4_custom_mode.h)."""
    assert px4_custom_mode("OFFBOARD") == 6 << 16 == 393216
    assert px4_custom_mode("AUTO.LAND") == (4 << 16) | (6 << 24)
    assert px4_custom_mode("AUTO.RTL") == (4 << 16) | (5 << 24)
    assert px4_custom_mode("AUTO.LOITER") == (4 << 16) | (3 << 24)
    link = PX4Link("udp:127.0.0.1:1", DEFAULT_ORIGIN)
    assert (link.guided_mode, link.land_mode, link.rtl_mode, link.hold_mode) == (
        "OFFBOARD",
        "AUTO.LAND",
        "AUTO.RTL",
        "AUTO.LOITER",
    )
    assert link.mode_name(393216) == "OFFBOARD" and link.bridge_params() == {"COM_OF_LOSS_T": 1.0}
    w = _Wire()
    w.tx.set_mode_send(1, 1, link.mode_number("OFFBOARD"))  # base_mode MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    (m,) = w.decode()
    assert m.base_mode == 1 and m.custom_mode >> 16 & 0xFF == 6


def test_mode_tables_per_autopilot_and_unknown_modes():
    """Each autopilot names its own custom modes; an unknown number prints as such, an unknown name is an error."""
    ap = ArduPilotLink("udp:127.0.0.1:1", DEFAULT_ORIGIN)
    px = PX4Link("udp:127.0.0.1:1", DEFAULT_ORIGIN)
    assert ap.mode_name(ap.mode_number("GUIDED")) == "GUIDED" and ap.mode_number("GUIDED") == 4
    assert px.mode_name(px.mode_number("AUTO.LAND")) == "AUTO.LAND"
    assert ap.mode_name(99) == "MODE99" and px.mode_name(0x7) == "MODE0x7" and ap.mode_name(None) == "?"
    assert (ap.hover_param, px.hover_param) == ("MOT_THST_HOVER", "MPC_THR_HOVER")
    with pytest.raises(FlightError, match="no mode 'OFFBOARD' on ardupilot"):
        ap.mode_number("OFFBOARD")
    with pytest.raises(FlightError, match="no mode 'GUIDED' on px4"):
        px.mode_number("GUIDED")


def test_ardupilot_modes_and_bridge_parameters():
    assert COPTER_MODES["GUIDED"] == 4 and COPTER_MODES["LAND"] == 9 and COPTER_MODES["RTL"] == 6 and COPTER_MODES["BRAKE"] == 17
    att = ArduPilotLink("tcp:127.0.0.1:1", DEFAULT_ORIGIN, command="attitude")
    acc = ArduPilotLink("tcp:127.0.0.1:1", DEFAULT_ORIGIN, command="acceleration")
    assert att.bridge_params()["GUID_OPTIONS"] == 8.0 and "GUID_OPTIONS" not in acc.bridge_params()
    assert att.bridge_params()["FS_GCS_ENABLE"] == 5  # the GCS failsafe lands where it is
    with pytest.raises(ValueError, match="attitude | acceleration"):
        ArduPilotLink("tcp:127.0.0.1:1", DEFAULT_ORIGIN, command="velocity")


def test_own_state_uses_the_mqtt_geodesy_and_compensates_latency():
    """GLOBAL_POSITION_INT -> NED about the scenario origin with the same pymap3d conversion as the STATE
    messages; the newest sample is extrapolated by its velocity to the time asked for."""
    link = ArduPilotLink("tcp:127.0.0.1:1", DEFAULT_ORIGIN)
    p = np.array([3.0, -4.0, -5.0])
    msg = StateMessage.from_ned(
        0, 0, 0.0, p, (1.0, 0.0, 0.0), (DEFAULT_ORIGIN.lat0_deg, DEFAULT_ORIGIN.lon0_deg, DEFAULT_ORIGIN.alt0_m)
    )
    w = _Wire()
    w.tx.global_position_int_send(
        10_000, round(msg.lat_deg * 1e7), round(msg.lon_deg * 1e7), round(msg.alt_m * 1e3), 5000, 100, 0, 0, 0
    )
    (g,) = w.decode()
    ned = geodetic_to_ned(np.array([g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3]), DEFAULT_ORIGIN)
    np.testing.assert_allclose(ned, p, atol=0.02)  # 1e-7 deg ~ 1 cm
    link._offset = 1000.0  # agent clock = boot time + 1000 s
    link._pos = _Sample(10.0, 1010.05, ned, np.array([1.0, 0.0, 0.0]))
    fix = link.own_state(1010.2)
    np.testing.assert_allclose(fix.pos, p + [0.2, 0, 0], atol=0.02)
    assert link.state_age(1010.2) == pytest.approx(0.2)
    assert np.allclose(link.own_state(1020.0).pos, p + [link.max_extrapolate_s, 0, 0], atol=0.02)  # capped


def test_sim_state_is_the_simulators_truth_in_ned():
    """SITL's SIM_STATE (lat_int/lon_int degE7, alt AMSL m, NED velocity) -> NED about the origin, extrapolated
    by its velocity from its receipt; none before one arrives or once it is older than max_extrapolate_s."""
    now = [500.0]
    link = ArduPilotLink("tcp:127.0.0.1:1", DEFAULT_ORIGIN, clock=lambda: now[0])
    assert link.sim_state(500.0) is None  # a real flight controller sends none
    p = np.array([12.0, -7.0, -9.0])
    lla = ned_to_geodetic(p[None], DEFAULT_ORIGIN)[0]
    w = _Wire()
    w.tx.srcComponent = 1  # the autopilot
    q = euler_to_quaternion(0.1, -0.2, 0.3)
    w.tx.sim_state_send(
        *q,
        0.1,
        -0.2,
        0.3,
        0,
        0,
        -9.8,
        0,
        0,
        0,
        lla[0] * 1e7,
        lla[1] * 1e7,
        lla[2],
        0,
        0,
        2.0,
        0.0,
        -1.0,
        round(lla[0] * 1e7),
        round(lla[1] * 1e7),
    )
    (m,) = w.decode()
    link._on_message(m)
    f = link.sim_state(500.1)
    assert f is not None
    np.testing.assert_allclose(f.pos, p + 0.1 * np.array([2.0, 0.0, -1.0]), atol=0.02)  # degE7 ~ 1 cm
    np.testing.assert_allclose(f.vel, [2.0, 0.0, -1.0])
    np.testing.assert_allclose(f.euler, [0.1, -0.2, 0.3], atol=1e-6)
    assert link.sim_state(500.0 + link.max_extrapolate_s + 0.01) is None  # stale: no truth


def test_vehicle_status_message_round_trip_topic_and_validation():
    """VEHICLE (an agent's flight controller, for the ground station): encoded, on its own topic, decoded and
    accepted by the validator; flags out of range are rejected."""
    from encircle.comms.messages import VehicleStatusMessage, decode, encode
    from encircle.comms.topics import parse_topic, topic_for
    from encircle.comms.validate import MessageValidator

    msg = VehicleStatusMessage(3, 7, 1000.0, 1, COPTER_MODES["GUIDED"], True, True, False, 0.96, 0.04)
    data = encode(msg)
    assert len(data) == 36
    back = decode(data)
    assert back.custom_mode == 4 and back.armed and back.ekf_ok and not back.commanding
    assert back.link_quality == pytest.approx(0.96) and back.state_age_s == pytest.approx(0.04)
    topic = topic_for("sw", msg)
    assert topic == "encircle/sw/vehicle/3" and parse_topic(topic).sender_id == 3
    v = MessageValidator("sw", clock=lambda: 1000.1)
    assert v.validate(topic, data).ok
    assert not v.validate("encircle/sw/vehicle/2", data).ok  # sender not the topic's
    bad = bytearray(data)
    bad[16] = 9  # autopilot 9
    from encircle.comms.messages import _finish

    with pytest.raises(ValueError, match="vehicle status"):
        decode(_finish(bytes(bad[:-4])))
    never = decode(encode(VehicleStatusMessage(0, 0, 1.0, 2, 0, False, False, False, 0.0, math.inf)))
    assert never.state_age_s >= 1e8  # "never heard" travels as a very large age


class _OffboardRulePeer:
    """A scripted MAVLink peer on UDP enforcing PX4's documented OFFBOARD entry rule (PX4 user guide,
    "Offboard mode": the vehicle must already receive a stream of set-points at > 2 Hz before the switch,
    else the switch is refused). It is not PX4; it checks, message by message, what the bridge sends."""

    def __init__(self):
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=1)
        self.port = self.conn.port.getsockname()[1]
        self.mode = px4_custom_mode("POSCTL")
        self.log: list[tuple[float, str, int]] = []  # (time, type, type_mask / custom_mode)
        self.refused = 0
        self._stop = False
        import threading

        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        import time as _t

        last_hb = 0.0
        while not self._stop:
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            now = _t.time()
            if m is not None:
                t = m.get_type()
                if t in ("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED"):
                    self.log.append((now, t, m.type_mask))
                elif t == "SET_MODE":
                    self.log.append((now, t, m.custom_mode))
                    recent = [x for x in self.log if x[1].startswith("SET_") and x[1] != "SET_MODE" and now - x[0] <= 1.0]
                    if m.custom_mode == px4_custom_mode("OFFBOARD") and len(recent) < 2:
                        self.refused += 1  # no set-point stream: PX4 stays where it is
                    else:
                        self.mode = m.custom_mode
            if now - last_hb > 0.2:  # (nothing goes out before the bridge's first message gives its address)
                last_hb = now
                try:
                    self.conn.mav.heartbeat_send(2, 12, 1 | 128, self.mode, 4)  # quadrotor, MAV_AUTOPILOT_PX4, armed
                except OSError:
                    pass

    def close(self):
        self._stop = True
        self.thread.join(2)
        self.conn.close()


@pytest.mark.parametrize("command", ["attitude", "acceleration"])
def test_px4_offboard_hand_over_streams_before_the_switch(command):
    peer = _OffboardRulePeer()
    link = PX4Link(f"udpout:127.0.0.1:{peer.port}", DEFAULT_ORIGIN, command=command)
    try:
        link.connect(10.0)
        assert link.mode_name(link.custom_mode) == "POSCTL"
        link.hand_over()
        assert link.mode_name(link.custom_mode) == "OFFBOARD" and link.commanding and peer.refused == 0
        sp = [x for x in peer.log if x[1] != "SET_MODE"]
        (switch,) = [x for x in peer.log if x[1] == "SET_MODE"][:1]
        before = [x for x in sp if x[0] < switch[0]]
        assert before and switch[0] - before[0][0] >= 0.9  # the stream ran ~1 s (PRESTREAM_S) before the request
        rate = (len(before) - 1) / (before[-1][0] - before[0][0])
        assert rate > 2.0, rate
        want = (
            ("SET_ATTITUDE_TARGET", ATTITUDE_TYPE_MASK)
            if command == "attitude"
            else ("SET_POSITION_TARGET_LOCAL_NED", ACCEL_TYPE_MASK)
        )
        assert {(t, mask) for _, t, mask in sp} == {want}
    finally:
        link.close()
        peer.close()


def test_px4_offboard_without_a_stream_is_refused_and_reported():
    peer = _OffboardRulePeer()
    link = PX4Link(f"udpout:127.0.0.1:{peer.port}", DEFAULT_ORIGIN)
    try:
        link.connect(10.0)
        from encircle.flight.mavlink import FlightError

        with pytest.raises(FlightError, match="did not enter OFFBOARD"):
            link.hand_over(prestream=False)
        assert peer.refused >= 1 and link.mode_name(link.custom_mode) == "POSCTL"
    finally:
        link.close()
        peer.close()


def test_ground_station_and_web_snapshot_show_the_autopilot():
    """A VEHICLE message through a bus reaches the ground station's row, its alarm, and the web page's data."""
    from encircle.comms.messages import VehicleStatusMessage, encode
    from encircle.comms.topics import vehicle_topic
    from encircle.comms.transport import InProcessBus
    from encircle.config.scenario import load_scenario
    from encircle.swarm.ground import GroundStation
    from encircle.web.live import LiveWeb

    clock = [1000.0]
    bus = InProcessBus(lambda: clock[0])
    gs = GroundStation(load_scenario("paper-encircle-5v1", {"duration_s": 2.0}), bus.endpoint("gs"), swarm="sw")
    gs.start(clock[0])
    ep = bus.endpoint("agent-2")
    for k, (mode, cmdg) in enumerate(((COPTER_MODES["GUIDED"], True), (COPTER_MODES["BRAKE"], False))):
        clock[0] += 1.0
        ep.publish(vehicle_topic("sw", 2), encode(VehicleStatusMessage(2, k, clock[0], 1, mode, True, True, cmdg, 0.97, 0.05)))
        gs.step()
    row = next(r for r in gs.monitor() if r["id"] == 2)
    assert row["vehicle"] == {
        "autopilot": "ardupilot",
        "mode": "BRAKE",
        "armed": True,
        "ekf_ok": True,
        "commanding": False,
        "link_quality": 0.97,
        "state_age_s": 0.05,
    }
    assert next(r for r in gs.monitor() if r["id"] == 0)["vehicle"] is None  # a simulated vehicle
    assert [a["kind"] for a in gs.alarms if a.get("id") == 2] == ["vehicle_not_commanded"]
    from encircle.web.server import WebServer

    snap = LiveWeb(gs, server=WebServer(port=0)).snapshot()  # the page's data (the server is not started)
    assert snap["agents"][2]["vehicle"]["mode"] == "BRAKE" and snap["agents"][0]["vehicle"] is None
