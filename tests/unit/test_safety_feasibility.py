"""The feasibility check (docs/design.md §3.2, Feasibility): formulas F1/F2, the per-phase report,
``Rc_m: auto``, ``avoidance.strict`` and the CLI's warning / ``--strict`` (exit 2)."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from encircle.cli.main import app
from encircle.config.scenario import ScenarioError, load_scenario
from encircle.control.safety.feasibility import stoppable_closing_speed, stopping_distance


@settings(deadline=None)
@given(
    st.floats(0.01, 10.0),  # margin
    st.floats(0.5, 20.0),  # brake
    st.floats(0.0, 0.5),  # lag
)
def test_f2_inverts_f1(margin, a, lag):
    w = stoppable_closing_speed(margin, a, lag)
    assert w > 0
    assert stopping_distance(w, a, lag) == pytest.approx(margin, rel=1e-9, abs=1e-12)
    assert stopping_distance(w * 1.01, a, lag) > margin  # faster is not stoppable


def test_f1_by_hand_the_issue_numbers():
    # the issue's 3 m/s head-on pair, a_max 6: (2v)²/(4a) = 1.5 m before the lag
    assert stopping_distance(6.0, 6.0, 0.0) == pytest.approx(1.5)
    assert stopping_distance(6.0, 6.0, 0.17) == pytest.approx(1.5 + 6 * 0.17)


def test_shipped_scenarios():
    fc = load_scenario("paper-formation-change", {"avoidance.safety": "none"})
    f = fc.feasibility()[0]
    brake, lag = fc.braking_and_lag()
    assert brake == pytest.approx(6.0)  # a_max binds (tilt 35° allows 6.87, thrust 17)
    assert lag == pytest.approx(0.05 + 2 * 0.9 / 18.0 + 0.02)
    assert f.ok and f.closing_mps == pytest.approx(2.4)
    assert fc.infeasible_phases() == []
    e = load_scenario("paper-encircle-5v1", {"avoidance.safety": "none"})
    (bad,) = e.infeasible_phases()
    assert bad.closing_mps == pytest.approx(6.0)
    assert bad.safe_Rc_m == pytest.approx(1.3 + 6 * lag + 36 / 24)
    assert bad.safe_cap_mps == pytest.approx(stoppable_closing_speed(0.9, 6.0, lag) / 2)
    msg = bad.message()
    assert "3.82 m" in msg and "1.52 m/s" in msg and "\n" not in msg
    # the braking barrier's range follows the speed: no warning with it
    assert load_scenario("paper-encircle-5v1", {"avoidance.safety": "braking-barrier"}).infeasible_phases() == []


def test_lifted_cap_uses_the_vehicle_limit_and_auto_rc_per_phase():
    phases = [
        {"t_start_s": 0.0, "speed_cap_mps": 1.2, "formations": {"G1": {"type": "circle", "radius_m": 3.5}}},
        {"t_start_s": 10.0, "speed_cap_mps": 3.0, "formations": {"G1": {"type": "circle", "radius_m": 3.5}}},
        {"t_start_s": 20.0, "speed_cap_mps": None, "formations": {"G1": {"type": "circle", "radius_m": 3.5}}},
    ]
    s = load_scenario("paper-encircle-5v1", {"phases": phases, "avoidance.Rc_m": "auto", "avoidance.safety": "none"})
    rcs = [s.avoidance_Rc_m(k) for k in range(3)]
    assert rcs[0] < rcs[1] < rcs[2] and s.max_Rc_m == rcs[2]
    assert [f.ok for f in s.feasibility()] == [True, True, True]  # auto is feasible by construction
    assert s.feasibility()[2].speed_mps == s.vehicle.max_speed_mps and not s.feasibility()[2].capped
    from encircle.sim.avoidance import make_filter

    f = make_filter(s)
    for k, ph in enumerate(phases):
        f.set_speed_cap(ph["speed_cap_mps"])
        assert f.current.params.Rc == pytest.approx(rcs[k])  # type: ignore[attr-defined]
    assert f.sensing_range == pytest.approx(max(rcs))


def test_strict_flag_is_an_input_error():
    with pytest.raises(ScenarioError, match=r"avoidance\.strict: phases\[0\].*speed_cap_mps ≤ 1\.52 m/s"):
        load_scenario("paper-encircle-5v1", {"avoidance.strict": True, "avoidance.safety": "none"})
    with pytest.raises(ScenarioError, match="auto"):
        load_scenario("paper-encircle-5v1", {"avoidance.Rc_m": "autox"})


def _unguarded(tmp_path):
    """paper-encircle-5v1 (3 m/s cap) with the safety layer off, as a file."""
    import yaml

    from encircle.config.scenario import builtin_scenarios_dir

    data = yaml.safe_load((builtin_scenarios_dir() / "paper-encircle-5v1.yaml").read_text())
    data["avoidance"]["safety"] = "none"
    data["duration_s"] = 0.1
    p = tmp_path / "fast.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.mark.parametrize("command", ["validate", "run"])
def test_cli_warns_and_strict_exits_2(tmp_path, command):
    p = _unguarded(tmp_path)
    out = tmp_path / "OUT"
    extra = ["-o", str(out), "--no-animation", "--no-plots"] if command == "run" else []
    r = CliRunner().invoke(app, [command, str(p), *extra])
    assert r.exit_code == 0, r.output
    assert "warning:" in r.output and "3.82 m" in r.output
    if command == "run":
        assert (out / "metrics.json").exists()
        extra[1] = str(tmp_path / "OUT2")
    r = CliRunner().invoke(app, [command, str(p), "--strict", *extra])
    assert r.exit_code == 2 and "error:" in r.output and "avoidance.strict" in r.output
    assert not (tmp_path / "OUT2").exists()  # nothing written
