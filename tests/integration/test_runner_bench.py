"""``encircle bench --runner`` end to end on tiny swarms: the scenario generator validates at any size, the
table's figures come from the runs (simulate's breakdown adds up, encircle run's child is measured), files
are written. Speed itself is shown by the benchmark, not asserted here."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from encircle.config.scenario import load_scenario_dict
from encircle.experiments import runner_bench as RB
from encircle.experiments.swarm_scenario import swarm_scenario


@pytest.mark.parametrize("n, groups", [(1, 1), (10, None), (41, 2), (2000, None)])
def test_swarm_scenario_validates(n, groups):
    scn = load_scenario_dict(swarm_scenario(n, groups, 5.0, two_phases=True))
    assert len(scn.agents) == n and len(scn.groups) == (groups or max(1, n // 20)) == len(scn.targets)
    sizes = [len(g.agents) for g in scn.groups]
    assert max(sizes) - min(sizes) <= 1 and len(scn.phases) == 2


def test_swarm_scenario_refuses_more_groups_than_hunters():
    with pytest.raises(ValueError, match="groups"):
        swarm_scenario(5, 6)


def test_runner_bench_rows_and_files(tmp_path):
    res = RB.run_runner_bench((10, 60), duration_s=0.5, cli=True, cli_max_n=10, work=tmp_path / "w", budget_s=0.05)
    a, b = res["rows"]
    for r in (a, b):
        assert r["periods"] == 10
        parts = r["in_run_kernels_per_sim_s"] + r["distance_per_sim_s"] + r["rest_per_sim_s"]
        assert parts == pytest.approx(r["simulate_per_sim_s"], rel=1e-9) and r["rest_per_sim_s"] > 0
        assert r["simulate_over_kernel"] == pytest.approx(r["simulate_s"] / (r["kernel_per_sim_s"] * r["duration_s"]))
        assert r["simulate_over_in_run_kernels"] == pytest.approx(r["simulate_s"] / (r["control_s"] + r["vehicle_s"]))
        # the default law's run is also set against the harness with the same law (the safety layer after it)
        assert r["simulate_over_same_law_kernel"] == pytest.approx(
            r["simulate_s"] / (r["same_law_kernel_per_sim_s"] * r["duration_s"])
        )
        # the simulator's thread is part of the process (the two clocks are read a few µs apart: a margin)
        assert 0 < r["simulate_main_cpu_s"] <= r["simulate_cpu_s"] + 1e-3
    assert a["cli_outputs"] and a["cli_s"] > a["cli_simulate_s"] > 0 and a["cli_peak_rss_mb"] > 50
    assert (
        {"timeseries.csv", "timeseries.parquet"} & set(a["cli_files"]) and "metrics.json" in a["cli_files"] and "cli_s" not in b
    )
    files = RB.write_runner_bench(res, tmp_path / "out")
    assert all(f.exists() for f in files) and (tmp_path / "out" / "runner.png").stat().st_size > 1000
    md = (tmp_path / "out" / "runner.md").read_text()
    assert "| 10 (1) |" in md and "| 60 (3) |" in md
    c = RB.time_cli_run(10, 0.2, tmp_path / "w2", outputs=False)
    assert not c["cli_outputs"] and c["cli_files"] == ["metrics.json"]


def test_cli_bench_runner_writes_the_table(tmp_path):
    from encircle.cli.main import app

    r = CliRunner().invoke(
        app, ["bench", "--runner", "--n", "20", "--runner-duration", "0.2", "--no-cli", "--out", str(tmp_path)]
    )
    assert r.exit_code == 0, r.output
    rows = json.loads((tmp_path / "runner.json").read_text())["rows"]
    assert [x["N"] for x in rows] == [20] and "cli_s" not in rows[0] and "| 20 (1) |" in r.output


def test_the_default_law_harness_runs_the_safety_layer():
    """``kernel_only(law="default")`` times the harness's law with the braking barrier after it: on the
    harness's swarm (close pairs at 1.5-2.1 m, random velocities) the layer changes some commands."""
    from encircle.config.scenario import load_scenario_dict
    from encircle.control.avoidance import HookeParams
    from encircle.experiments import bench as B
    from encircle.sim.avoidance import make_safety_filter

    sw = B.bench_swarm(400)
    safety = make_safety_filter(load_scenario_dict(swarm_scenario(20, duration_s=1.0, law="default")))
    assert safety is not None
    plain, safe = B.NumbaPath(sw, HookeParams()), B.NumbaPath(sw, HookeParams(), safety=safety)
    assert safe.control.safety is safety and safe.cfg.safety == "braking-barrier" and plain.cfg.safety == "none"
    a = plain.law(sw.state.pos, sw.state.vel)
    b = safe.law(sw.state.pos, sw.state.vel)
    changed = ~np.isclose(a.thrust, b.thrust) | ~np.isclose(a.roll, b.roll) | ~np.isclose(a.pitch, b.pitch)
    assert 0 < changed.sum() < len(changed)
    assert RB.kernel_only(60, 1, 0.05, law="default")[0] > 0
