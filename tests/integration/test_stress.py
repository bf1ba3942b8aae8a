"""Stress scenarios (issue 12): the shipped stress files, and ``encircle compare`` with safety as a compared
axis (the collision property on random dense starts and swaps: test_stress_property.py)."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from encircle.cli.main import app
from encircle.config.scenario import list_builtin_scenarios, load_scenario
from encircle.experiments.metrics import compute_metrics
from encircle.sim.runner import simulate

ROOT = Path(__file__).resolve().parents[2]


def test_shipped_stress_files_are_what_the_generator_writes():
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "make_stress_scenarios.py"), "--check"], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    names = [n for n in list_builtin_scenarios() if n.startswith("stress-")]
    kinds = {n.rsplit("-v", 1)[0] for n in names}
    assert kinds == {
        "stress-antipodal-8",
        "stress-antipodal-16",
        "stress-antipodal-32",
        "stress-antipodal-64",
        "stress-head-on-lines",
        "stress-grid-groups",
        "stress-crossing-3d",
    }
    for k in kinds:  # each at the paper's cap and at 3 m/s
        caps = {load_scenario(f"{k}-v{v}").phases[0].speed_cap_mps for v in ("1.2", "3")}
        assert caps == {1.2, 3.0}, k
    s = load_scenario("stress-crossing-3d-v3")
    alts = sorted({a.altitude_m for a in s.agents})
    assert len(alts) == 4 and max(np.diff(alts)) < s.avoidance.Rs_m  # streams closer in altitude than Rs
    t = load_scenario("tight-encircle-5v1")
    r_f = t.phases[0].formations["G1"].radius_m  # type: ignore[union-attr]
    assert s.avoidance.Rs_m < 2 * r_f * np.sin(np.pi / 5) < t.max_Rc_m  # adjacent slots inside Rc


def test_compare_with_safety_as_an_axis(tmp_path):
    """``encircle compare --safety a,b``: every method × safety option, paired trials, the stress counts in
    the tables; a safety option that does not exist is input (exit 2, one line)."""
    out = tmp_path / "cmp"
    args = [
        "compare",
        "stress-head-on-lines-v3",
        "--methods",
        "proposed,apf",
        "--trials",
        "2",
        "--out",
        str(out),
        "--workers",
        "2",
    ]
    short = ["--set", "duration_s=6", "--set", "vehicle.model=point_mass"]
    r = CliRunner().invoke(app, [*args, "--safety", "none,priority", *short])
    assert r.exit_code == 0, r.output
    with (out / "trials.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert sorted({(r["method"], r["safety"]) for r in rows}) == [
        ("apf", "none"),
        ("apf", "priority"),
        ("proposed", "none"),
        ("proposed", "priority"),
    ]
    assert all({"contacts", "deadlock_events", "interventions", "collisions"} <= set(r) for r in rows)
    assert len(rows) == 8
    st_ = json.loads((out / "stats.json").read_text())
    assert st_["reference"] == "proposed / none" and set(st_["tests"]) == {"apf / none", "proposed / priority", "apf / priority"}
    md = (out / "comparison.md").read_text()
    assert "| proposed / priority |" in md and "contact events" in md
    # the plain law at 3 m/s: this head-on crossing goes below Rs in the table (the stress table's point)
    plain = [r for r in rows if r["method"] == "proposed" and r["safety"] == "none"]
    assert all(int(r["collisions"]) > 0 for r in plain)
    bad = CliRunner().invoke(app, [*args, "--safety", "none,magic", *short])
    assert bad.exit_code == 2 and "magic" in bad.output and "Traceback" not in bad.output


def test_metrics_of_a_stress_run_report_the_deadlock_rule():
    m = compute_metrics(simulate(load_scenario("stress-antipodal-8-v1.2", {"vehicle.model": "point_mass", "duration_s": 20.0})))
    assert m["deadlock"]["enabled"] is True and {"events", "agents", "bias_agent_s"} <= set(m["deadlock"])
