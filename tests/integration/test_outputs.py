"""A run's tables (Parquet by default, CSV on request), the one reader of both, the streamed log and the
reducers that keep memory bounded, and the aggregated figures of large runs.

* both formats hold the same rows, and the Parquet numbers are the simulator's to the stated grid;
* ``log.store: stream`` (row groups written while the run goes) gives the same tables, metrics, pair
  minima and figure data as the in-memory log, with one row group per piece;
* the piecewise metrics match the whole-table definitions of docs/design.md §5 on random tables (any
  piece size, phases, NaNs, errors that settle or not);
* every reader of a run folder (the web replay, perception tables, the CLI's output list) reads both;
* above ``PER_AGENT_MAX`` agents the figures are drawn from aggregates, whose numbers are checked.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from encircle.cli.main import app
from encircle.config.scenario import load_scenario, load_scenario_dict
from encircle.experiments.metrics import compute_metrics, encirclement_time
from encircle.sim import stream as stream_mod
from encircle.sim.log import alloc_log
from encircle.sim.mission import build_mission
from encircle.sim.output import figure_data, write_run
from encircle.sim.reduce import PER_AGENT_MAX, FigureReducer, MetricsReducer, PairMinima
from encircle.sim.runner import simulate
from encircle.sim.tables import ANGLE_STEP, LENGTH_STEP, iter_table, read_table, table_path

FAST = {"duration_s": 4.0, "vehicle.model": "point_mass"}
TABLES = ("timeseries", "targets", "distance", "pair_min_distance")


def _run(tmp_path, name, **over):
    scn = load_scenario("paper-encircle-5v1", {**FAST, **over})
    res = simulate(scn)
    m = compute_metrics(res)
    write_run(res, m, tmp_path / name, plots=False, animation=False)
    return res, m, tmp_path / name


def _strip(m: dict) -> dict:
    return {k: v for k, v in m.items() if k not in ("wall_time_s", "control_time_ms", "timing_s")}  # measured times


def _close(a, b, path=""):
    """Equal, floats to 1e-12 relative (sums taken in pieces)."""
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-12, abs=1e-15), path
    else:
        assert a == b, path


def test_parquet_and_csv_hold_the_same_rows_and_parquet_keeps_the_simulated_numbers(tmp_path):
    res, m, pq_dir = _run(tmp_path, "pq")
    _, m_csv, csv_dir = _run(tmp_path, "csv", **{"log.format": "csv"})
    _close(_strip(m), _strip(m_csv))  # the format changes nothing but the files
    for t in TABLES:
        assert table_path(pq_dir, t).suffix == ".parquet" and table_path(csv_dir, t).suffix == ".csv"
        a, b = read_table(pq_dir, t), read_table(csv_dir, t)
        assert list(a) == list(b) and len(a["t_s"]) == len(b["t_s"]) > 0, t
        for c in a:
            if a[c].dtype == object:
                assert (a[c] == b[c]).all(), (t, c)
            else:  # CSV: 6 significant digits (4 decimals in pair_min_distance); Parquet: the 2^-12 grid
                np.testing.assert_allclose(a[c], b[c], rtol=1e-5, atol=2e-4, equal_nan=True, err_msg=f"{t}.{c}")
    L, N = res.log, res.mission.n
    ts = read_table(pq_dir, "timeseries")
    K = len(L.t)
    assert len(ts["t_s"]) == K * N and list(ts["agent"][:N]) == list(res.mission.ids)
    np.testing.assert_array_equal(ts["t_s"].reshape(K, N)[:, 0], L.t)
    for col, want, step in [
        ("n_m", L.pos[:, :, 0], LENGTH_STEP),
        ("vd_mps", L.vel[:, :, 2], LENGTH_STEP),
        ("pitch_rad", L.euler[:, :, 1], ANGLE_STEP),
        ("cmd_e_mps2", L.cmd[:, :, 1], LENGTH_STEP),
        ("track_err_m", L.track_err, LENGTH_STEP),
        ("nn_dist_m", L.nn_dist, LENGTH_STEP),
    ]:
        got = ts[col].reshape(K, N)
        err = np.abs(got - want)
        assert np.all(err <= step / 2 + np.abs(want) * 2**-24 + 1e-12), (col, err.max())
    np.testing.assert_array_equal(ts["limited_flags"].reshape(K, N), L.limited)
    dist = read_table(pq_dir, "distance")
    np.testing.assert_array_equal(dist["min_pair_distance_m"], L.nn_dist.min(axis=1))  # float64, as computed


def test_streamed_log_gives_the_memory_logs_tables_metrics_and_figures(tmp_path, monkeypatch):
    monkeypatch.setattr(stream_mod, "PIECE_ROWS", 7 * 5)  # 7 records a piece: many row groups, a short last one
    res_m, m_mem, mem_dir = _run(tmp_path, "mem", **{"log.store": "memory"})
    scn = load_scenario("paper-encircle-5v1", {**FAST, "log.store": "stream", "log.dir": str(tmp_path / "live")})
    res_s = simulate(scn)
    assert res_s.log.store_dir == str(tmp_path / "live") and not hasattr(res_s.log, "pos")
    import pyarrow.parquet as pq

    K = len(res_m.log.t)
    assert pq.ParquetFile(tmp_path / "live" / "timeseries.parquet").metadata.num_row_groups == -(-K // 7)
    m_str = compute_metrics(res_s)
    _close(_strip(m_mem), _strip(m_str))
    fd_s, fd_m = figure_data(res_s), figure_data(res_m)
    for f in ("t", "pos", "speed_pct", "err_pct", "tilt_pct", "nn_min", "nn_p5", "frame_pos", "frame_targets"):
        np.testing.assert_array_equal(getattr(fd_s, f), getattr(fd_m, f), err_msg=f)
    write_run(res_s, m_str, tmp_path / "str", plots=False, animation=False)
    assert not list((tmp_path / "live").iterdir())  # the tables were moved into the output
    for t in TABLES:
        a, b = read_table(mem_dir, t), read_table(tmp_path / "str", t)
        for c in a:
            np.testing.assert_array_equal(a[c], b[c], err_msg=f"{t}.{c}")
    assert sum(len(p["t_s"]) for p in iter_table(tmp_path / "str", "timeseries")) == K * 5


def _reference_metrics(log, m) -> dict:
    """The metrics' definitions on whole tables (docs/design.md §5), as the code had them before pieces."""
    thr = m.scenario.metrics.encirclement_threshold_m
    ph = int(log.phase.max())
    sel = log.phase == ph
    t = log.t[sel]
    out = {"groups": []}
    for g in m.groups:
        err = log.track_err[sel][:, g.members]
        te = encirclement_time(t, err, thr)
        gm = {"te": te, "max": None, "mean": None}
        if te is not None:
            after = err[t >= te]
            gm["max"], gm["mean"] = float(after.max()), float(after.mean())
        gm["nn"] = float(np.min(log.nn_dist[:, g.members]))
        gm["final"] = float(log.track_err[-1, g.members].max())
        out["groups"].append(gm)
    tes = [g["te"] for g in out["groups"]]
    out["enc"] = None if any(x is None for x in tes) else max(tes)
    out["max"] = out["mean"] = None
    if out["enc"] is not None:
        err = log.track_err[sel][:, m.hunter][t >= out["enc"]]
        out["max"], out["mean"] = float(err.max()), float(err.mean())
    out["roll"] = float(np.rad2deg(np.abs(log.euler[:, :, 0]).max()))
    out["limited"] = float(np.mean(log.limited != 0))
    return out


MISSION = build_mission(load_scenario("paper-formation-change"))  # 7 hunters in 3 groups, threshold 0.5 m


@settings(max_examples=60, deadline=None)
@given(
    K=st.integers(1, 40),
    piece=st.integers(1, 45),
    switch=st.integers(0, 40),
    scale=st.sampled_from([0.3, 0.6, 1.2]),
    settle=st.integers(0, 40),
    nan_at=st.integers(-1, 40),
    seed=st.integers(0, 2**31),
)
def test_piecewise_metrics_match_the_whole_table_definitions(K, piece, switch, scale, settle, nan_at, seed):
    m = MISSION
    rng = np.random.default_rng(seed)
    N = m.n
    L = alloc_log(K, N, len(m.targets))
    L.t[:] = np.arange(K) * 0.05
    L.phase[:] = (np.arange(K) >= switch).astype(np.int32)
    err = rng.uniform(0, scale, (K, N))
    err[settle:] *= 0.5  # errors that settle part-way (or not, at scale 1.2)
    if 0 <= nan_at < K:
        err[nan_at, nan_at % N] = np.nan  # a lost agent's row: bad, like an error above the threshold
    L.track_err[:] = err
    L.nn_dist[:] = rng.uniform(1, 5, (K, N))
    L.euler[:] = rng.normal(0, 0.1, (K, N, 3))
    L.limited[:] = rng.integers(0, 2, (K, N))
    L.vel[:] = rng.normal(0, 1, (K, N, 3))
    red = MetricsReducer(m)
    for r0 in range(0, K, piece):
        red.update(r0, L.slice(r0, min(K, r0 + piece)))
    got, ref = red.result(), _reference_metrics(L, m)
    assert got["encirclement_time_s"] == ref["enc"]
    for key in ("max", "mean"):
        want = ref[key]
        assert (got[f"{key}_tracking_error_m"] is None) == (want is None)
        if want is not None:
            assert got[f"{key}_tracking_error_m"] == pytest.approx(want, rel=1e-12)
    for g, r in zip(got["groups"], ref["groups"]):
        assert g["encirclement_time_s"] == r["te"]
        for key in ("max", "mean"):
            if r[key] is None:
                assert g[f"{key}_tracking_error_m"] is None
            else:
                assert g[f"{key}_tracking_error_m"] == pytest.approx(r[key], rel=1e-12)
        assert g["min_distance_m"] == r["nn"] and g["final_tracking_error_m"] == pytest.approx(r["final"], nan_ok=True)
    assert got["max_roll_deg"] == ref["roll"] and got["limited_fraction"] == pytest.approx(ref["limited"], rel=1e-12)


def test_pair_minima_in_pieces_are_the_minima_over_every_record(monkeypatch):
    import encircle.sim.distances as distances

    res = simulate(load_scenario("paper-formation-change", {"duration_s": 6.0, "vehicle.model": "point_mass"}))
    m, L = res.mission, res.log
    whole = PairMinima(m)
    whole.update(0, L)
    pieces = PairMinima(m)
    for r0 in range(0, len(L.t), 13):
        pieces.update(r0, L.slice(r0, r0 + 13))
    monkeypatch.setattr(distances, "LARGE_SWARM", 0)  # the spatial hash of large swarms finds the same pairs
    hashed = PairMinima(m).run(L)
    a, b, c = whole.table(), pieces.table(), hashed.table()
    np.testing.assert_array_equal(a["min_distance_m"], b["min_distance_m"])
    np.testing.assert_array_equal(a["min_distance_m"], c["min_distance_m"])
    np.testing.assert_array_equal(a["t_s"], c["t_s"])
    i, j = a["agent_a"][0][0], a["agent_b"][0][0]  # (codes, ids)
    d = np.linalg.norm(L.pos[:, i] - L.pos[:, j], axis=1)
    assert a["min_distance_m"][0] == d.min() and a["t_s"][0] == L.t[np.argmin(d)]
    assert a["min_distance_m"][0] == pytest.approx(res.min_distance_m, abs=0.05)  # logged rate vs full rate


def test_the_web_replay_and_the_perception_tables_read_both_formats(tmp_path):
    from encircle.web.replay import frames_from_dir, load_frames

    over = {"duration_s": 3.0, "vehicle.model": "point_mass"}
    out = {}
    for fmt in ("parquet", "csv"):
        scn = load_scenario("paper-localize-track", {**over, "log.format": fmt})
        res = simulate(scn)
        write_run(res, compute_metrics(res), tmp_path / fmt, plots=False, animation=False)
        out[fmt] = tmp_path / fmt
        for t in ("detections", "estimates"):
            assert table_path(out[fmt], t).suffix == f".{fmt}"
    fa, fb = frames_from_dir(out["parquet"]), load_frames(out["csv"])
    np.testing.assert_array_equal(fa.t, fb.t)
    assert fa.pos.shape == (len(fa.t), res.mission.n, 3) and np.isfinite(fa.pos).all()
    np.testing.assert_allclose(fa.pos, fb.pos, atol=2e-4, rtol=1e-5)
    np.testing.assert_allclose(fa.tpos, fb.tpos, atol=2e-4, rtol=1e-5)
    np.testing.assert_allclose(fa.pos[:, :, 0], res.log.pos[:, :, 0], atol=LENGTH_STEP)
    for t in ("detections", "estimates"):
        a, b = read_table(out["parquet"], t), read_table(out["csv"], t)
        assert len(a["t_s"]) == len(b["t_s"]) > 0
        np.testing.assert_allclose(a["error_m"], b["error_m"], atol=6e-5, equal_nan=True)
    raw = res.extra["perception"].arrays()["raw"]
    det = read_table(out["parquet"], "detections")
    np.testing.assert_array_equal(det["est_n_m"], raw[:, 3])  # float64 as computed


def _swarm_scenario(groups: int, per: int, duration: float) -> dict:
    targets, agents, gs, forms = [], [], [], {}
    for g in range(groups):
        c = [0.0, 40.0 * g]
        targets.append({"id": f"T{g}", "trajectory": {"type": "constant_velocity", "start_m": c, "velocity_mps": [0.3, 0.0]}})
        ids = [f"h{g}_{a}" for a in range(per)]
        agents += [{"id": x, "start_m": [c[0] - 8.0, c[1] - 6.0 + 3.0 * a], "altitude_m": 5.0} for a, x in enumerate(ids)]
        gs.append({"id": f"G{g}", "target": f"T{g}", "agents": ids})
        forms[f"G{g}"] = {"type": "circle", "radius_m": 6.0}
    return {
        "name": "many",
        "duration_s": duration,
        "vehicle": {"model": "point_mass"},
        "targets": targets,
        "agents": agents,
        "groups": gs,
        "phases": [{"t_start_s": 0.0, "speed_cap_mps": 3.0, "formations": forms}],
    }


def test_large_runs_get_aggregated_figures_with_the_right_numbers(tmp_path):
    scn = load_scenario_dict(_swarm_scenario(14, 5, 3.0), "many")
    res = simulate(scn)
    assert res.mission.n == 70 > PER_AGENT_MAX
    write_run(res, compute_metrics(res), tmp_path / "OUT", plots=True, animation=True)
    for f in ("trajectories.png", "speeds.png", "tracking_error.png", "attitude.png", "min_distance.png"):
        assert (tmp_path / "OUT" / f).read_bytes()[:4] == b"\x89PNG", f
    assert (tmp_path / "OUT" / "animation.gif").read_bytes()[:3] == b"GIF"
    L = res.log
    d = FigureReducer(res.mission, len(L.t), max_points=7).run(L)  # every 7th record drawn, minima over stretches
    s = -(-len(L.t) // 7)
    np.testing.assert_array_equal(d.t, L.t[::s])
    np.testing.assert_array_equal(d.nn_min, [L.nn_dist[a : a + s].min() for a in range(0, len(L.t), s)])
    sp = np.linalg.norm(L.vel[s], axis=1)
    np.testing.assert_allclose(d.speed_pct[1], np.percentile(sp, [50, 95, 100]))
    np.testing.assert_array_equal(d.pos[:, :, 0], L.pos[::s][:, d.sample, 0])
    assert len(set(res.mission.group_of[d.sample])) == len(d.sample) - int((~res.mission.hunter[d.sample]).sum())  # spread
    assert len(d.frame_t) <= 160 and d.frame_pos.dtype == np.float32


def test_cli_format_option_and_bad_values(tmp_path):
    sets = ["--set", "duration_s=2", "--set", "vehicle.model=point_mass", "--no-plots", "--no-animation"]
    r = CliRunner().invoke(app, ["run", "paper-encircle-5v1", "-o", str(tmp_path / "c"), "--format", "csv", *sets])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "c" / "timeseries.csv").is_file() and not (tmp_path / "c" / "timeseries.parquet").exists()
    assert "timeseries.csv" in r.stdout and "footprint:" in r.stderr
    r = CliRunner().invoke(app, ["run", "paper-encircle-5v1", "-o", str(tmp_path / "x"), "--format", "xlsx", *sets])
    assert r.exit_code == 2 and "log.format" in r.stderr and "'parquet' or 'csv'" in r.stderr
    assert not (tmp_path / "x").exists()
    m = json.loads((tmp_path / "c" / "metrics.json").read_text())
    assert m["scenario"] == "paper-encircle-5v1"


def test_reader_errors_name_the_file(tmp_path):
    with pytest.raises(ValueError, match="no timeseries.parquet or timeseries.csv"):
        read_table(tmp_path, "timeseries")
    (tmp_path / "distance.csv").write_text("t_s,min_pair_distance_m\n0.000,nan\n0.050,inf\n")
    d = read_table(tmp_path, "distance")
    assert np.isnan(d["min_pair_distance_m"][0]) and np.isinf(d["min_pair_distance_m"][1])
    with pytest.raises(ValueError, match=r"distance.csv.*cannot read"):
        read_table(tmp_path, "distance", ["t_s", "nope"])


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_replay_of_a_run_folder_gives_its_metrics_and_figures_again(tmp_path, fmt):
    sets = ["--set", "duration_s=12", "--set", "vehicle.model=point_mass", "--no-animation", "--format", fmt]
    r = CliRunner().invoke(app, ["run", "paper-encircle-5v1", "-o", str(tmp_path / "run"), *sets])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(app, ["replay", str(tmp_path / "run"), "-o", str(tmp_path / "again")])
    assert r.exit_code == 0, r.output
    a = json.loads((tmp_path / "run" / "metrics.json").read_text())
    b = json.loads((tmp_path / "again" / "metrics.json").read_text())
    assert b["replayed_from"] == str(tmp_path / "run")
    for k in ("min_distance_m", "collisions", "contacts", "control_time_ms", "max_attitude_step_deg", "min_distance_pair"):
        assert a[k] == b[k], k  # the full-rate figures are the run's own
    assert a["encirclement_time_s"] is not None and b["encirclement_time_s"] == pytest.approx(a["encirclement_time_s"], abs=0.051)
    for k in ("max_tracking_error_m", "mean_tracking_error_m", "final_max_speed_mps", "max_roll_deg"):
        assert b[k] == pytest.approx(a[k], abs=2e-3), k  # from the tables: the Parquet grid / 6 digits
    assert (tmp_path / "again" / "trajectories.png").read_bytes()[:4] == b"\x89PNG"
    r = CliRunner().invoke(app, ["replay", str(tmp_path), "-o", str(tmp_path / "x")])
    assert r.exit_code == 2 and "not a run folder" in r.stderr


def test_a_failure_in_the_table_writer_thread_reaches_the_run(tmp_path, monkeypatch):
    from encircle.sim.tables import TableWriter

    monkeypatch.setattr(stream_mod, "PIECE_ROWS", 7 * 5)

    def full(self, tb):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(TableWriter, "write_arrow", full)
    scn = load_scenario("paper-encircle-5v1", {**FAST, "log.store": "stream", "log.dir": str(tmp_path / "live")})
    with pytest.raises(OSError, match="No space left"):
        simulate(scn)


def test_a_streamed_logs_own_temporary_folder_goes_with_it():
    import gc
    import os

    res = simulate(load_scenario("paper-encircle-5v1", {**FAST, "duration_s": 1.0, "log.store": "stream"}))
    d = res.log.store_dir
    assert sorted(os.listdir(d)) == ["distance.parquet", "targets.parquet", "timeseries.parquet"]
    del res
    gc.collect()
    assert not os.path.exists(d)


def test_pieces_the_writer_thread_cannot_allocate_fail_the_run(monkeypatch):
    """The streamed log's pieces are allocated by its writer thread (off the simulator's): a MemoryError
    there ends the run with that error, not with a simulator waiting for a piece forever."""
    monkeypatch.setattr(stream_mod, "PIECE_ROWS", 7 * 5)
    calls = []

    def alloc(*a):
        calls.append(a)
        if len(calls) == 2:  # the second piece: the first is already being filled
            raise MemoryError("no room for a piece")
        return alloc_log(*a)

    monkeypatch.setattr(stream_mod, "alloc_log", alloc)
    with pytest.raises(MemoryError, match="no room"):
        simulate(load_scenario("paper-encircle-5v1", {**FAST, "log.store": "stream"}))


def test_parquet_tables_keep_row_group_statistics_of_time_only(tmp_path):
    """Row-group min/max of the time column (what a reader skips row groups by); the other columns' would
    cost a quarter of the encoding."""
    import pyarrow.parquet as pq

    d = tmp_path / "run"
    res = simulate(load_scenario("paper-encircle-5v1", {**FAST, "duration_s": 1.0}))
    write_run(res, compute_metrics(res), d, plots=False, animation=False)
    meta = pq.ParquetFile(table_path(d, "timeseries")).metadata
    names = meta.schema.names
    rg = meta.row_group(0)
    t = rg.column(names.index("t_s")).statistics
    assert t is not None and t.has_min_max and t.min == 0.0 and t.max > 0.9
    assert all(
        not (rg.column(i).is_stats_set and rg.column(i).statistics.has_min_max) for i in range(len(names)) if names[i] != "t_s"
    )
