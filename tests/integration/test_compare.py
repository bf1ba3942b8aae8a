"""Method comparison: every method runs through the same interfaces; paired trials; statistics files."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from encircle.cli.main import app
from encircle.config.scenario import load_scenario
from encircle.experiments.compare import statistics, trial_dict
from encircle.experiments.metrics import compute_metrics
from encircle.sim.runner import simulate

SHORT = {"duration_s": 12.0, "vehicle.model": "point_mass"}


@pytest.mark.parametrize("method", ["proposed", "hooke-continuous", "apf", "leader-follower", "orca", "cbf"])
def test_every_method_encircles_the_5v1_target(method):
    mt = compute_metrics(simulate(load_scenario("paper-encircle-5v1", {**SHORT, "method": method})))
    assert mt["encirclement_time_s"] is not None, method
    assert mt["final_max_tracking_error_m"] < 0.3


def test_trials_are_paired_and_vary_the_target():
    base = {"seed": 7, "targets": [{"id": "T", "trajectory": {"type": "smooth_random", "start_m": [0, 0], "seed": 11}}]}
    t0, t1, t2 = (trial_dict(base, k) for k in range(3))
    assert t0 == base
    assert t1["seed"] != t0["seed"] and t1["targets"][0]["trajectory"]["seed"] != 11
    assert t1["targets"][0]["trajectory"]["seed"] != t2["targets"][0]["trajectory"]["seed"]
    assert trial_dict(base, 1) == t1  # same k, same trial for every method


def test_wilcoxon_statistics_against_proposed():
    rows = []
    rng = np.random.default_rng(0)
    for k in range(8):
        rows.append(
            {
                "method": "proposed",
                "trial": k,
                "encirclement_time_s": 5 + rng.normal(0, 0.1),
                "max_tracking_error_m": 0.2,
                "min_distance_m": 1.9,
                "control_ms": 0.2,
            }
        )
        rows.append(
            {
                "method": "apf",
                "trial": k,
                "encirclement_time_s": 7 + rng.normal(0, 0.1),
                "max_tracking_error_m": 0.2 + 0.01 * k,
                "min_distance_m": 1.9,
                "control_ms": 0.3,
            }
        )
    st = statistics(rows, ["proposed", "apf"])["apf"]
    assert st["encirclement_time_s"]["p_value"] < 0.01  # always slower: significant
    assert st["encirclement_time_s"]["n_pairs"] == 8
    assert st["min_distance_m"]["p_value"] is None  # identical: no test


def test_cli_compare_writes_files(tmp_path):
    out = tmp_path / "cmp"
    r = CliRunner().invoke(
        app,
        [
            "compare",
            "paper-encircle-5v1",
            "--methods",
            "proposed,apf",
            "--trials",
            "2",
            "--out",
            str(out),
            "--workers",
            "2",
            "--set",
            "duration_s=8",
            "--set",
            "vehicle.model=point_mass",
        ],
    )
    assert r.exit_code == 0, r.output
    for f in ["comparison.csv", "comparison.md", "stats.json", "trials.csv", "fig9.png"]:
        assert (out / f).exists(), f
    st = json.loads((out / "stats.json").read_text())
    assert st["n_trials"] == 2 and "apf" in st["tests"]
    assert st["tests"]["apf"]["encirclement_time_s"]["n_pairs"] <= 2
    r = CliRunner().invoke(app, ["compare", "paper-encircle-5v1", "--methods", "proposed,magic"])
    assert r.exit_code == 2 and "magic" in r.output


def _head_on(method: str | None, avoidance: str = "hooke"):
    from encircle.config.scenario import load_scenario_dict

    d = {
        "name": "head-on",
        "seed": 0,
        "duration_s": 14.0,
        "vehicle": {"model": "point_mass"},
        "avoidance": {"method": avoidance, "safety": "none"},  # the method's own avoidance, without the safety layer
        "noise": {"position_sigma_m": [0, 0], "velocity_sigma_mps": 0},
        "targets": [{"id": "T", "trajectory": {"type": "static", "position_m": [0, 0]}}],
        "agents": [{"id": "a", "start_m": [-5, 0], "altitude_m": 5}, {"id": "b", "start_m": [5, 0.2], "altitude_m": 5}],
        "groups": [{"id": "G", "target": "T", "agents": ["a", "b"], "topology": "ring"}],
        "phases": [
            {"t_start_s": 0, "speed_cap_mps": 1.2, "formations": {"G": {"type": "offsets", "offsets_m": [[5, 0], [-5, 0]]}}}
        ],
    }
    if method:
        d["method"] = method
    return simulate(load_scenario_dict(d))


@pytest.mark.parametrize("method", ["proposed", "hooke-continuous", "orca", "cbf", "apf"])
def test_paired_avoid_crash_head_on(method):
    """Same head-on crossing: with the method's avoidance the pair stays apart; with avoidance off it crashes."""
    on = _head_on(method)
    off = _head_on("proposed", avoidance="none")
    assert off.min_distance_m < 1.3
    limit = 1.0 if method == "apf" else 1.3 - 0.01  # APF has no guarantee; ORCA/CBF: radii sum / d_safe
    assert on.min_distance_m > limit, f"{method}: {on.min_distance_m:.3f}"
