"""Contract of :class:`encircle.flight.link.VehicleLink` for the simulated vehicle (the MAVLink links are
checked against the same contract with a real ArduCopter SITL in tests/integration/test_sitl.py)."""

from __future__ import annotations

import numpy as np
import pytest

from encircle.config.scenario import load_scenario
from encircle.flight import SimulatedVehicle, VehicleLink, parse_vehicle_spec
from encircle.sim.law_setup import build_control_law
from encircle.sim.mission import build_mission


@pytest.fixture(scope="module")
def scn():
    return load_scenario("paper-encircle-5v1", {"duration_s": 2.0})


def test_simulated_vehicle_follows_the_contract(scn):
    m = build_mission(scn)
    v = SimulatedVehicle(scn, m.start_pos[0], float(m.yaw[0]), np.random.default_rng(0))
    assert isinstance(v, VehicleLink)
    v.connect()
    v.prepare()
    v.takeoff(m.start_pos[0], float(m.yaw[0]))
    v.hand_over()
    fix = v.own_state(10.0)
    assert fix.t == 10.0 and fix.pos.shape == fix.vel.shape == fix.euler.shape == (3,)
    np.testing.assert_allclose(v.true_state().pos, m.start_pos[0])
    assert v.status().kind == "sim" and v.status().armed and not v.landed()


def _descend_command(scn, m, z_now):
    """A law command (M = 1) pulling the vehicle down at its own x, y."""
    from encircle.control.attitude import accel_to_attitude
    from encircle.control.law import Command

    law = build_control_law(scn, m)
    sp = accel_to_attitude(np.array([[0.0, 0.0, 2.0]]), np.zeros(1), law.cfg.mass, law.cfg.max_tilt, law.cfg.max_thrust)
    return Command(sp, np.zeros(1, np.int8))


def test_simulated_vehicle_lands_and_reports_touchdown(scn):
    m = build_mission(scn)
    v = SimulatedVehicle(scn, m.start_pos[0], float(m.yaw[0]), np.random.default_rng(0))
    v.land()
    cmd = _descend_command(scn, m, m.start_pos[0, 2])
    for k in range(2000):
        v.send(cmd, k * 0.05)
        if v.landed():
            break
    assert v.landed()
    assert [e.kind for e in v.events()] == ["touchdown"]
    assert v.true_state().pos[2] == 0.0 and not v.status().armed
    z = v.true_state().pos.copy()
    v.send(cmd, 0.0)  # on the ground it stays there
    np.testing.assert_array_equal(v.true_state().pos, z)


@pytest.mark.parametrize(
    ("spec", "want"),
    [
        ("sim", ("sim", None)),
        ("mavlink:tcp:127.0.0.1:5760", ("ardupilot", "tcp:127.0.0.1:5760")),
        ("ardupilot:serial:/dev/ttyACM0:921600", ("ardupilot", "serial:/dev/ttyACM0:921600")),
        ("px4:udp:0.0.0.0:14540", ("px4", "udp:0.0.0.0:14540")),
    ],
)
def test_vehicle_spec(spec, want):
    assert parse_vehicle_spec(spec) == want


@pytest.mark.parametrize("bad", ["mavlink", "mavlink:", "betaflight:tcp:1:2"])
def test_vehicle_spec_errors_name_the_option(bad):
    with pytest.raises(ValueError, match="--vehicle"):
        parse_vehicle_spec(bad)
