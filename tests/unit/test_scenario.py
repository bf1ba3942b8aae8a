"""Scenario validation: unknown keys and impossible values rejected with file, field and reason; exit 2; nothing written."""

from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from encircle.cli.main import app
from encircle.config.scenario import ScenarioError, builtin_scenarios_dir, list_builtin_scenarios, load_scenario

BASE = yaml.safe_load((builtin_scenarios_dir() / "paper-encircle-5v1.yaml").read_text())


def _write(tmp_path, data, name="s.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


def _mutate(path, value):
    import copy

    d = copy.deepcopy(BASE)
    cur = d
    for k in path[:-1]:
        cur = cur[k]
    if value is KeyError:
        del cur[path[-1]]
    else:
        cur[path[-1]] = value
    return d


CASES = [
    (("avoidance", "Rs_mm"), 1.3, "avoidance.Rs_mm", "unknown field"),
    (("avoidance", "Rs_m"), 2.5, "avoidance", "Rs_m (2.5) must be smaller than Rc_m"),
    (("control", "gains"), {"kp": 1.0, "kv": -1.0}, "control.gains.kp", "less than 0"),
    (("agents", 1, "start_m"), [-8.0, -4.5], "agents", "closer than Rs"),
    (("groups", 0, "topology"), "chain", None, None),  # valid: chain + pinned all
    (("groups", 0, "pinning"), ["h5"], "groups[0].topology", "h1, h2, h3, h4"),
    (("groups", 0, "target"), "T9", "groups[0].target", "unknown target"),
    (("phases", 0, "t_start_s"), 3.0, "phases[0].t_start_s", "must start at 0"),
    (("duration_s",), -1, "duration_s", "greater than 0"),
    (("targets",), KeyError, "targets", "Field required"),
    (("vehicle", "physics_dt_s"), 0.003, "vehicle.physics_dt_s", "does not divide the attitude period"),
    (("vehicle", "physics_dt_s"), 0.002, None, None),  # valid: 2 ms divides 4 ms
    (("log",), {"store": "tape"}, "log.store", "'auto', 'memory', 'stream' or 'disk'"),
    (("log",), {"format": "xlsx"}, "log.format", "'parquet' or 'csv'"),
]


@pytest.mark.parametrize("path,value,field,reason", CASES, ids=[".".join(map(str, c[0])) for c in CASES])
def test_validation_errors_name_file_field_reason(tmp_path, path, value, field, reason):
    d = _mutate(path, value)
    if path == ("groups", 0, "pinning"):
        d["groups"][0]["topology"] = "chain"  # h1->h2->...->h5: pinning only h5 cuts off h1..h4
    p = _write(tmp_path, d)
    if field is None:
        load_scenario(p)
        return
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    msg = str(ei.value)
    assert str(p) in msg
    assert field in msg
    assert reason in msg


def test_cli_exit_2_and_nothing_written(tmp_path):
    p = _write(tmp_path, _mutate(("avoidance", "alpha"), -3))
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["run", str(p), "--out", str(out)])
    assert r.exit_code == 2
    assert r.stderr.strip().splitlines() == [f"error: {p}: avoidance.alpha: Input should be greater than or equal to 0"]
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [p]
    r = CliRunner().invoke(app, ["validate", str(p)])
    assert r.exit_code == 2
    assert r.stderr.count("\n") == 1 and "avoidance.alpha" in r.stderr


def test_bad_yaml_and_missing_file(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("name: [unclosed\n")
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenario(p)
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "nope.yaml")
    with pytest.raises(ScenarioError, match="built-in"):
        load_scenario("no-such-scenario")


def test_builtin_scenarios_validate_and_repo_copy_is_the_package_copy():
    names = list_builtin_scenarios()
    assert {"paper-formation-change", "paper-encircle-5v1"} <= set(names)
    for n in names:
        load_scenario(n)
    repo = Path(__file__).resolve().parents[2] / "scenarios"
    assert sorted(x.stem for x in repo.glob("*.yaml")) == names


def test_overrides_apply_dotted_paths():
    s = load_scenario("paper-encircle-5v1", {"avoidance.form": "continuous", "groups.0.topology": "complete"})
    assert s.avoidance.form == "continuous"
    assert s.groups[0].topology.type == "complete"
    with pytest.raises(ScenarioError, match="unknown field"):
        load_scenario("paper-encircle-5v1", {"avoidance.frm": "continuous"})
