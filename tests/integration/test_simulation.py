"""Closed-loop behaviour: the collision-avoidance guarantee (property test), per-agent law = vectorized law,
the paper's scenarios, determinism, and the run command's outputs."""

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from encircle.cli.main import app
from encircle.config.scenario import load_scenario, load_scenario_dict
from encircle.control.law import (
    ConsensusEdges,
    FormationRef,
    Gains,
    HoldRef,
    LawConfig,
    LawInputs,
    Neighbours,
    OwnState,
    SharedEdges,
    TargetRef,
    command_step,
    nominal_command,
)
from encircle.experiments.metrics import compute_metrics
from encircle.sim.law_setup import build_control_law
from encircle.sim.mission import build_mission
from encircle.sim.runner import simulate
from encircle.sim.slots import SlotBook
from encircle.sim.targets import TargetTruth

RS, RC, VCAP, AMAX = 1.3, 2.2, 1.2, 6.0


def _swap_scenario(starts, vels, slots_order, radius, duration=20.0, avoidance="hooke", form="paper"):
    n = len(starts)
    agents = [{"id": f"a{i}", "start_m": [float(starts[i][0]), float(starts[i][1])], "altitude_m": 5.0} for i in range(n)]
    offsets = [[radius * np.cos(2 * np.pi * k / n), radius * np.sin(2 * np.pi * k / n)] for k in slots_order]
    return load_scenario_dict(
        {
            "name": "prop",
            "seed": 0,
            "duration_s": duration,
            "vehicle": {"model": "point_mass", "max_accel_mps2": AMAX},
            # avoidance off means the safety layer off too (it would keep the pair apart on its own)
            "avoidance": {
                "method": avoidance,
                "form": form,
                "Rc_m": RC,
                "Rs_m": RS,
                **({"safety": "none"} if avoidance == "none" else {}),
            },
            "noise": {"position_sigma_m": [0, 0], "velocity_sigma_mps": 0},
            "targets": [{"id": "T", "trajectory": {"type": "static", "position_m": [0.0, 0.0]}}],
            "agents": agents,
            "groups": [{"id": "G", "target": "T", "agents": [a["id"] for a in agents], "topology": "ring"}],
            "phases": [{"t_start_s": 0, "speed_cap_mps": VCAP, "formations": {"G": {"type": "offsets", "offsets_m": offsets}}}],
            "log": {"animation": False, "plots": False},
        }
    )


@st.composite
def swarm_start(draw):
    n = draw(st.integers(2, 6))
    pts = draw(st.lists(st.tuples(st.floats(-6, 6), st.floats(-6, 6)), min_size=n, max_size=n))
    vel = draw(st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1)), min_size=n, max_size=n))
    order = draw(st.permutations(list(range(n))))
    return np.array(pts), np.array(vel) * VCAP / np.sqrt(2), order


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(swarm_start(), st.sampled_from(["paper", "continuous"]))
def test_avoidance_guarantee_no_pair_closer_than_rs(start, form):
    """Random starts (pairs > Rs apart, speeds within the cap) sent to slots in random order, so paths
    cross: no pair ever gets closer than Rs.

    Precondition (physics, not tuning): a pair that is already inside the braking distance of any
    bounded-acceleration vehicle cannot be saved, so each pair closer than Rc must be able to stop
    before Rs: gap > closing² / (2 a_max) + closing · T.
    """
    pos, vel, order = start
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    iu = np.triu_indices(len(pos), 1)
    assume(d[iu].min() > RS + 0.05)
    rel = (pos[:, None] - pos[None]) / np.where(d > 0, d, 1)[..., None]
    closing = -np.einsum("ijk,ijk->ij", rel, vel[:, None] - vel[None])  # > 0 when approaching
    gap = d - RS
    ok = (d >= RC) | (gap > np.maximum(closing, 0) ** 2 / (2 * AMAX) + np.maximum(closing, 0) * 0.05)
    assume(ok[iu].all())
    scn = _swap_scenario(pos, vel, order, radius=3.0)
    m = build_mission(scn)
    # start with the drawn velocities
    res = simulate(scn, mission=m, initial_velocity=np.column_stack([vel, np.zeros(len(vel))]))
    assert res.min_distance_m > RS, f"min distance {res.min_distance_m:.3f} m"
    assert res.collisions_rs == 0


def test_avoidance_off_crashes_same_crossing():
    """The paired control: the same head-on crossing with avoidance off gets closer than Rs."""
    pos = np.array([[-4.0, 0.0], [4.0, 0.3]])  # head-on, slightly offset
    on = simulate(_swap_scenario(pos, None, [0, 1], radius=4.0, duration=15))
    off = simulate(_swap_scenario(pos, None, [0, 1], radius=4.0, duration=15, avoidance="none"))
    assert on.min_distance_m > RS
    assert off.min_distance_m < RS and off.collisions_rs > 0


def test_per_agent_law_equals_vectorized_law():
    """The simulator is the vectorized special case of 'every agent runs the law on what it received':
    command_step for the swarm (shared edges, everyone sees everyone) equals command_step per agent on
    its own in-edges and neighbour list, as an agent process calls it."""
    scn = load_scenario("paper-formation-change")
    m = build_mission(scn)
    law = build_control_law(scn, m)
    g = np.random.default_rng(5)
    pos = m.start_pos + g.normal(scale=1.0, size=m.start_pos.shape)
    pos[3] = pos[2] + [1.5, 0.3, 0.0]  # a pair inside Rc
    vel = g.normal(scale=0.5, size=pos.shape)
    book = SlotBook(m)
    truth = TargetTruth.at(m.targets, 0.0)
    f = book.offsets(0.0, truth.states, pos)
    i_t = m.target_of
    target = TargetRef(truth.p[i_t], truth.v[i_t], truth.a[i_t])
    gains = Gains(m.kp, m.kv, m.pin)
    hold = HoldRef(m.hunter, m.start_pos, m.z_ref)
    e = m.edges
    x = LawInputs(OwnState(pos, vel), f, target, gains, SharedEdges(e.recv, e.src, e.w), hold, m.yaw)
    sp_all = command_step(law, x, 1.2).setpoint
    assert np.abs(sp_all.accel).max() > 0.1
    for i in range(m.n):
        sel = e.recv == i
        o = slice(i, i + 1)
        ed = ConsensusEdges(
            np.zeros(sel.sum(), dtype=np.intp), e.w[sel], pos[e.src[sel]], vel[e.src[sel]], f.p[e.src[sel]], f.v[e.src[sel]]
        )
        xi = LawInputs(
            OwnState(pos[o], vel[o]),
            FormationRef(f.p[o], f.v[o], f.a[o]),
            TargetRef(target.p[o], target.v[o], target.a[o]),
            Gains(m.kp[o], m.kv[o], m.pin[o]),
            ed,
            HoldRef(m.hunter[o], m.start_pos[o], m.z_ref[o]),
            m.yaw[o],
        )
        others = np.array([j for j in range(m.n) if j != i])
        nb = Neighbours(np.zeros(len(others), dtype=np.intp), pos[others], vel[others])
        sp_i = command_step(law, xi, 1.2, nb).setpoint
        np.testing.assert_allclose(sp_i.accel[0], sp_all.accel[i], atol=1e-12)
        np.testing.assert_allclose(
            [sp_i.roll[0], sp_i.pitch[0], sp_i.thrust[0]], [sp_all.roll[i], sp_all.pitch[i], sp_all.thrust[i]], atol=1e-12
        )


def test_law_arguments_are_named():
    """The law's arrays travel in named bundles: a positional call, or a missing bundle, is an error."""
    scn = load_scenario("paper-encircle-5v1")
    m = build_mission(scn)
    cfg = LawConfig.from_scenario(scn)
    z = np.zeros((m.n, 3))
    args = dict(
        own=OwnState(m.start_pos, z),
        formation=FormationRef(z, z, z),
        target=TargetRef(z, z, z),
        gains=Gains(m.kp, m.kv, m.pin),
        edges=SharedEdges(m.edges.recv, m.edges.src, m.edges.w),
        hold=HoldRef(m.hunter, m.start_pos, m.z_ref),
    )
    assert nominal_command(cfg, **args).shape == (m.n, 3)
    with pytest.raises(TypeError):
        nominal_command(cfg, *args.values())
    with pytest.raises(TypeError):
        nominal_command(cfg, **{k: v for k, v in args.items() if k != "formation"})
    with pytest.raises(dataclasses.FrozenInstanceError):
        args["own"].pos = z


@pytest.mark.slow
def test_paper_formation_change_reproduces_section_4_2():
    res = simulate(load_scenario("paper-formation-change"))
    mt = compute_metrics(res)
    assert mt["min_distance_m"] > 1.3 and mt["collisions"] == 0
    assert mt["encirclement_time_s"] is not None and mt["encirclement_time_s"] < 60
    assert mt["final_max_tracking_error_m"] < 0.5
    assert mt["final_max_speed_mps"] < 0.05
    sp = np.linalg.norm(res.log.vel[:, :, :2], axis=2)
    assert sp.max() < 1.2 * 1.05  # the cap holds (smooth limiter, small overshoot allowed)
    # no jumps: largest change between two 250 Hz attitude samples
    assert max(mt["max_attitude_step_deg"].values()) < 2.0


@pytest.mark.slow
def test_paper_encircle_5v1_meets_table_4_row():
    mt = compute_metrics(simulate(load_scenario("paper-encircle-5v1")))
    assert mt["encirclement_time_s"] is not None
    assert mt["max_tracking_error_m"] <= 0.3254
    assert mt["min_distance_m"] >= 1.3325
    assert mt["collisions"] == 0


def test_determinism_same_seed_same_metrics():
    over = {"duration_s": 8.0, "vehicle.model": "point_mass"}
    a = compute_metrics(simulate(load_scenario("paper-encircle-5v1", over)))
    b = compute_metrics(simulate(load_scenario("paper-encircle-5v1", over)))
    c = compute_metrics(simulate(load_scenario("paper-encircle-5v1", {**over, "seed": 99})))
    for k in ("min_distance_m", "mean_tracking_error_m", "final_max_tracking_error_m", "encirclement_time_s"):
        assert a[k] == b[k]
    assert a["final_max_tracking_error_m"] != c["final_max_tracking_error_m"]


def test_cli_run_writes_every_output(tmp_path):
    out = tmp_path / "run"
    r = CliRunner().invoke(
        app, ["run", "paper-encircle-5v1", "--out", str(out), "--set", "duration_s=6", "--set", "vehicle.model=point_mass"]
    )
    assert r.exit_code == 0, r.output
    names = {p.name for p in out.iterdir()}
    for f in [
        "metrics.json",
        "timeseries.parquet",
        "targets.parquet",
        "distance.parquet",
        "pair_min_distance.parquet",
        "trajectories.png",
        "speeds.png",
        "tracking_error.png",
        "attitude.png",
        "min_distance.png",
        "animation.gif",
    ]:
        assert f in names, f
    m = json.loads((out / "metrics.json").read_text())
    for k in [
        "scenario",
        "seed",
        "duration_s",
        "min_distance_m",
        "collisions",
        "encirclement_time_s",
        "max_tracking_error_m",
        "mean_tracking_error_m",
        "control_time_ms",
        "groups",
    ]:
        assert k in m
    assert set(m["control_time_ms"]) >= {"median", "p99"}
    assert m["groups"][0]["agents"] == ["h1", "h2", "h3", "h4", "h5"]
    import pyarrow.parquet as pq

    header = pq.read_schema(out / "timeseries.parquet").names
    assert "n_m" in header and "vn_mps" in header and "roll_rad" in header and "track_err_m" in header
    assert (out / "animation.gif").read_bytes()[:3] == b"GIF"


def test_formation_change_phases_and_rotating_circle():
    """Two phases: a rotating circle, then a line abreast behind the moving target (heading-relative),
    re-assigned optimally at the switch; the feed-forward keeps the rotating formation error small."""
    d = {
        "name": "phases",
        "seed": 2,
        "duration_s": 50.0,
        "vehicle": {"model": "point_mass"},
        "control": {"gains": "auto"},
        "noise": {"position_sigma_m": [0, 0], "velocity_sigma_mps": 0},
        "targets": [{"id": "T", "trajectory": {"type": "constant_velocity", "start_m": [0, 0], "velocity_mps": [0.0, 0.0]}}],
        "agents": [{"id": f"a{i}", "start_m": [-6.0, 3.0 * i - 4.5], "altitude_m": 5.0} for i in range(4)],
        "groups": [{"id": "G", "target": "T", "agents": [f"a{i}" for i in range(4)], "topology": "complete"}],
        "phases": [
            {
                "t_start_s": 0,
                "assignment": "optimal",
                "formations": {"G": {"type": "circle", "radius_m": 4.0, "rotation_deg_s": 6.0}},
            },
            {
                "t_start_s": 25,
                "assignment": "optimal",
                "formations": {"G": {"type": "line_behind", "distance_m": 4.0, "spacing_m": 3.0}},
            },
        ],
    }
    from encircle.config.scenario import load_scenario_dict

    res = simulate(load_scenario_dict(d))
    log = res.log
    p0 = (log.t > 18) & (log.t < 25)
    assert log.track_err[p0].max() < 0.05  # rotating circle tracked (feed-forward of ϱ̇_iv)
    assert log.phase[-1] == 1
    assert log.track_err[-1].max() < 0.05
    # line behind a target heading north (initial heading 0): every slot is south of the target
    assert np.all(log.slot[-1, :, 0] < log.target_pos[-1, 0, 0] - 3.9)
    assert res.min_distance_m > 1.3


def test_log_on_disk_gives_the_same_run_and_readable_files(tmp_path):
    over = {"duration_s": 4.0, "vehicle.model": "point_mass"}
    mem = simulate(load_scenario("paper-encircle-5v1", {**over, "log.store": "memory"}))
    disk = simulate(load_scenario("paper-encircle-5v1", {**over, "log.store": "disk", "log.dir": str(tmp_path / "log")}))
    assert mem.log.store_dir is None and disk.log.store_dir == str(tmp_path / "log")
    assert isinstance(disk.log.pos, np.memmap)
    for k in ("t", "pos", "vel", "cmd", "slot", "track_err", "nn_dist", "limited", "phase"):
        np.testing.assert_array_equal(getattr(mem.log, k), getattr(disk.log, k))
        np.testing.assert_array_equal(np.load(tmp_path / "log" / f"{k}.npy"), getattr(mem.log, k))
    assert compute_metrics(mem)["min_distance_m"] == compute_metrics(disk)["min_distance_m"]
    # auto: streamed to the tables once the in-memory log would pass the limit
    auto = simulate(load_scenario("paper-encircle-5v1", {**over, "log.max_memory_mb": 0.01, "log.dir": str(tmp_path / "a")}))
    assert auto.log.store_dir == str(tmp_path / "a") and (tmp_path / "a" / "timeseries.parquet").is_file()
    assert simulate(load_scenario("paper-encircle-5v1", over)).log.store_dir is None


def test_large_swarm_distance_check_matches_the_kd_tree():
    from encircle.sim import distances as runner

    rng = np.random.default_rng(4)
    n = runner.LARGE_SWARM + 500
    pos = rng.uniform(0, 400, (n, 3))
    pos[:, 2] *= 0.02
    pos[:40] = pos[40:80] + rng.normal(0, 0.6, (40, 3))  # some close pairs, some contacts
    pos[-1] = [5000.0, 5000.0, 0.0]  # nobody within the hash radius
    fast = runner.nearest_and_close_pairs(pos, 1.3, 0.3)
    old, runner.LARGE_SWARM = runner.LARGE_SWARM, 10**9
    try:
        ref = runner.nearest_and_close_pairs(pos, 1.3, 0.3)
    finally:
        runner.LARGE_SWARM = old
    np.testing.assert_allclose(fast[0], ref[0], rtol=0, atol=1e-12)
    assert fast[2] == ref[2] > 0 and fast[3] == ref[3]
    assert np.all(fast[0][fast[1] >= 0] > 0)


def test_cli_run_with_disk_log_puts_it_in_the_output(tmp_path):
    out = tmp_path / "run"
    r = CliRunner().invoke(
        app,
        [
            "run",
            "paper-encircle-5v1",
            "--out",
            str(out),
            "--set",
            "duration_s=3",
            "--set",
            "vehicle.model=point_mass",
            "--set",
            "log.store=disk",
            "--set",
            "log.animation=false",
            "--set",
            "log.plots=false",
        ],
    )
    assert r.exit_code == 0, r.output
    pos = np.load(out / "log" / "pos.npy")
    assert pos.shape == (60, 5, 3) and np.isfinite(pos).all()
    assert "log/*.npy" in r.output
    assert [p.name for p in tmp_path.iterdir()] == ["run"]  # the staging folder is gone


def test_coincident_agents_are_pushed_apart_and_counted_in_metrics():
    """Two agents at the same point: the Hooke filter splits them and the run reports the event."""
    scn = load_scenario(
        "paper-encircle-5v1", {"duration_s": 2.0, "noise.position_sigma_m": [0.0, 0.0], "noise.velocity_sigma_mps": 0.0}
    )
    m = build_mission(scn)
    m.start_pos[1] = m.start_pos[0]
    res = simulate(scn, mission=m)
    met = compute_metrics(res)
    assert met["avoidance"]["coincident_events"] >= 2
    assert met["avoidance"]["coincident_unresolved"] == 0
    d01 = np.linalg.norm(res.log.pos[-1, 0] - res.log.pos[-1, 1])
    assert d01 > 0.5
    clean = compute_metrics(simulate(load_scenario("paper-encircle-5v1", {"duration_s": 1.0})))
    assert clean["avoidance"]["coincident_events"] == 0


def test_turning_target_encircled_with_the_default_acceleration_feed_forward():
    """Issue 14: a target circling at 0.3 rad/s and 3 m/s (5 hunters, no speed cap) is encircled with the
    defaults (the target's acceleration fed forward); without the feed-forward a steady ≈ 0.63 m lag stays."""
    turn = {
        "duration_s": 20.0,
        "phases.0.speed_cap_mps": None,
        "targets.0.trajectory": {
            "type": "circle",
            "center_m": [0.0, 10.0],
            "radius_m": 10.0,
            "speed_mps": 3.0,
            "phase_deg": -90.0,
        },
    }
    on = compute_metrics(simulate(load_scenario("paper-encircle-5v1", turn)))
    off = compute_metrics(simulate(load_scenario("paper-encircle-5v1", {**turn, "control.target_accel_feedforward": False})))
    g_on, g_off = on["groups"][0], off["groups"][0]
    assert g_on["encirclement_time_s"] is not None and g_on["encirclement_time_s"] < 8.0, g_on
    assert g_on["mean_tracking_error_m"] < 0.06 and on["collisions"] == 0
    assert g_off["encirclement_time_s"] is None and g_off["final_tracking_error_m"] > 0.5, g_off
