"""Bad scenario input never gives a traceback: ``encircle validate`` / ``encircle run`` exit 2 with one line
naming the file, the field and the reason, and write nothing. Also: the resource guard of ``encircle run``,
all-or-nothing output folders, and the shape of the CLI (every command in ``python -m encircle.cli.main``)."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import get_args

import pytest
import typer
import yaml
from typer.testing import CliRunner

from encircle.cli.budget import BudgetError, plan_run
from encircle.cli.main import app
from encircle.config.methods import METHODS
from encircle.config.scenario import Scenario, ScenarioError, builtin_scenarios_dir, load_scenario

SRC = Path(__file__).resolve().parents[2] / "src" / "encircle"
BASE_TEXT = (builtin_scenarios_dir() / "paper-encircle-5v1.yaml").read_text()
BASE = yaml.safe_load(BASE_TEXT)
_EXE = Path(sys.executable).with_name("encircle")
ENCIRCLE = [str(_EXE)] if _EXE.exists() else [sys.executable, "-m", "encircle.cli.main"]
FAST = ["--set", "duration_s=1", "--set", "vehicle.model=point_mass", "--no-animation", "--no-plots"]


def cli(*args, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*ENCIRCLE, *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=180,
        env={**os.environ, "COLUMNS": "80", **(env or {})},
    )


def assert_one_line_error(code: int, stderr: str, stdout: str, *words: str) -> str:
    assert code == 2, f"exit {code}\n{stderr}\n{stdout}"
    assert "Traceback" not in stderr + stdout
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert lines[0].startswith("error: ")
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def _write(tmp_path: Path, content: str | bytes, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    if isinstance(content, bytes):
        p.write_bytes(content)
    else:
        p.write_text(content, encoding="utf-8")
    return p


# the four files the outside testers found, each through both commands as the real CLI
REPORTED = {
    "binary": (bytes(range(256)) * 8, ["not UTF-8 text"]),
    "duration_inf": (BASE_TEXT.replace("duration_s: 40.0", "duration_s: .inf"), ["duration_s", "finite number"]),
    "duration_1e12": (BASE_TEXT.replace("duration_s: 40.0", "duration_s: 1e12"), ["duration_s", "less than or equal to 1000000"]),
    "positions_1e308": (
        BASE_TEXT.replace("start_m: [-8.0, -5.0]", "start_m: [1e308, -1e308]"),
        ["agents[0].start_m[0]", "less than or equal to 100000"],
    ),
}


@pytest.mark.parametrize("command", ["validate", "run"])
@pytest.mark.parametrize("case", list(REPORTED))
def test_reported_bad_files_exit_2_one_line_nothing_written(tmp_path, case, command):
    content, words = REPORTED[case]
    p = _write(tmp_path, content)
    args = [command, p.name] + (["-o", "OUT"] if command == "run" else [])
    r = cli(*args, cwd=tmp_path)
    line = assert_one_line_error(r.returncode, r.stderr, r.stdout, "s.yaml", *words)
    assert "p=np.inf" not in line and "floating point overflow" not in line
    assert sorted(x.name for x in tmp_path.iterdir()) == ["s.yaml"]  # no OUT, no hidden staging folder


def _mutated(path, value):
    import copy

    d = copy.deepcopy(BASE)
    cur = d
    for k in path[:-1]:
        cur = cur[k]
    cur[path[-1]] = value
    return yaml.safe_dump(d)


BAD = {
    "top-level list": ("- a\n- b\n", ["top level must be a mapping", "not a list"]),
    "top-level scalar": ("just text\n", ["top level must be a mapping", "not a string"]),
    "empty": ("", ["empty file"]),
    "deep nesting": ("name: " + "[" * 60 + "]" * 60 + "\n", ["nested more than 32 levels"]),
    "deep block nesting": ("".join(" " * i + f"k{i}:\n" for i in range(40)) + " " * 40 + "1\n", ["nested more than 32 levels"]),
    "alias bomb": (
        "a: &a [x, x, x, x, x, x, x, x, x, x]\n"
        + "".join(f"{n}: &{n} [{', '.join(['*' + p] * 10)}]\n" for p, n in zip("abcdef", "bcdefg")),
        ["more than 2000000 values"],
    ),
    "duplicate key": (BASE_TEXT + "seed: 3\n", ["duplicate key 'seed'", "line"]),
    "unknown key": (_mutated(("avoidance", "Rc"), 2.0), ["avoidance.Rc", "unknown field"]),
    "unknown key that is a line break": (_mutated(("\x85",), 1.0), ["s.yaml: \\x85: unknown field"]),
    "unknown key U+2028": (_mutated(("metrics", "a\u2028b"), 1.0), ["metrics.a\\u2028b: unknown field"]),
    "empty key": (_mutated(("",), 1.0), ["s.yaml: '': unknown field"]),
    "NEL in an id": (_mutated(("agents", 0, "id"), "h\x851"), ["agents[0].id", "pattern"]),
    "nan in a tuple": (_mutated(("noise", "position_sigma_m"), [float("nan"), 0.0]), ["noise.position_sigma_m[0]", "finite"]),
    "nan in a union": (
        _mutated(("targets", 0, "trajectory", "start_m"), [0.0, float("-inf")]),
        ["targets[0].trajectory.start_m[1]", "finite"],
    ),
    "huge speed": (_mutated(("phases", 0, "speed_cap_mps"), 1e9), ["phases[0].speed_cap_mps", "less than or equal to 1000"]),
    "tiny period": (_mutated(("control",), {"period_s": 1e-300}), ["control.period_s", "greater than or equal to 0.001"]),
    "physics step 1e-300": (_mutated(("vehicle", "physics_dt_s"), 1e-300), ["vehicle.physics_dt_s"]),
    "negative seed": (_mutated(("seed",), -1), ["seed", "greater than or equal to 0"]),
    "seed 2**70": (_mutated(("seed",), 2**70), ["seed"]),
    "control character in an id": (_mutated(("targets", 0, "id"), "T\n1"), ["targets[0].id", "pattern"]),
    "wrong type": (_mutated(("agents",), "five"), ["agents", "valid list"]),
    "pinning weight": (_mutated(("groups", 0, "pinning"), {"h1": float("inf")}), ["groups[0].pinning.h1", "finite"]),
    "latin-1 byte": (
        BASE_TEXT.replace("description: 5", "description: caf\xe9 5").encode("latin-1"),
        ["not UTF-8 text", "offset"],
    ),
    "NUL": ("name: a\x00b\n", ["not valid YAML"]),
    "python tag": ("name: !!python/object/apply:os.system [ls]\n", ["not valid YAML", "constructor"]),
    "two documents": (BASE_TEXT + "---\n" + BASE_TEXT, ["not valid YAML", "single document"]),
    "huge list": (
        _mutated(("targets", 0, "trajectory"), {"type": "waypoints", "points_m": [[0, 0]] * 100_001, "speed_mps": 1.0}),
        ["targets[0].trajectory.points_m", "at most 100000 items"],
    ),
    "big group": (_mutated(("groups", 0, "agents"), [f"h{i}" for i in range(1001)]), ["groups[0].agents", "at most 1000 items"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_inputs_one_line_with_file_field_reason(tmp_path, case):
    content, words = BAD[case]
    p = _write(tmp_path, content)
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith(str(p))
    for w in words:
        assert w in msg, (w, msg)
    r = CliRunner().invoke(app, ["run", str(p), "-o", str(tmp_path / "OUT"), *FAST])
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    assert_one_line_error(r.exit_code, r.stderr, r.stdout, str(p), *words)
    assert list(tmp_path.iterdir()) == [p]


def test_file_size_limit_and_special_files(tmp_path):
    big = _write(tmp_path, "#" * (8 * 2**20 + 10) + "\n", "big.yaml")
    with pytest.raises(ScenarioError, match="larger than 8 MiB"):
        load_scenario(big)
    for target in (tmp_path, Path("/dev/zero")):
        if target.exists():
            with pytest.raises(ScenarioError, match="not a regular file"):
                load_scenario(target)


def test_utf8_bom_and_markup_in_names_are_fine(tmp_path):
    text = BASE_TEXT.replace("name: paper-encircle-5v1", 'name: "[/bold] x [red]"').replace("h1", '"[/h1] ünï"')
    p = _write(tmp_path, ("\ufeff" + text).encode("utf-8"))
    assert load_scenario(p).name == "[/bold] x [red]"
    r = CliRunner().invoke(app, ["validate", str(p)])
    assert r.exit_code == 0, r.output
    assert "[/bold] x [red], 5 agents" in r.stdout
    out = tmp_path / "OUT"
    r = CliRunner().invoke(app, ["run", str(p), "-o", str(out), *FAST])
    assert r.exit_code == 0, r.output
    from encircle.sim.tables import read_table

    assert "[/h1] ünï" in set(read_table(out, "timeseries", ["agent"])["agent"])
    r = CliRunner().invoke(app, ["run", str(p), "-o", str(out), *FAST, "--format", "csv"])
    assert r.exit_code == 0, r.output
    assert "[/h1] ünï" in (out / "timeseries.csv").read_text(encoding="utf-8")


SETS = {
    "duration_s=[": ["--set duration_s", "not valid YAML"],
    "nonsense": ["--set 'nonsense'", "PATH=VALUE"],
    "a..b=1": ["PATH=VALUE"],
    "=3": ["PATH=VALUE"],
    "groups.x.topology=ring": ["--set groups.x.topology", "groups is a list"],
    "groups.7.topology=ring": ["index 7 out of range"],
    "duration_s.x=1": ["duration_s is a number"],
    "duration_s=.inf": ["duration_s", "finite"],
    "agents.0.altitude_m=1e400": ["agents[0].altitude_m", "finite"],
    "avoidance=[1, 2]": ["avoidance", "valid dictionary"],
    "control.gains.kp=-1e300": ["control.gains.kp", "greater than or equal to -10000"],
}


@pytest.mark.parametrize("pair", list(SETS))
def test_bad_set_overrides_exit_2(tmp_path, pair):
    r = CliRunner().invoke(
        app, ["run", "paper-encircle-5v1", "-o", str(tmp_path / "OUT"), "--set", pair, "--no-animation", "--no-plots"]
    )
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    assert_one_line_error(r.exit_code, r.stderr, r.stdout, *SETS[pair])
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------------- resource guard
def _scn(**over):
    return load_scenario("paper-encircle-5v1", over)


def test_estimates_scale_with_records_and_agents(tmp_path):
    big = 10 * 2**40
    a = plan_run(_scn(duration_s=100), tmp_path, big, big)
    b = plan_run(_scn(duration_s=200), tmp_path, big, big)
    c = plan_run(_scn(duration_s=200, **{"log.decimation": 10}), tmp_path, big, big)
    assert (a.K, b.K, c.K_log) == (2000, 4000, 400)
    assert b.log_bytes == 2 * a.log_bytes
    assert c.log_bytes * 10 == b.log_bytes
    assert a.disk_bytes < b.disk_bytes and c.disk_bytes < b.disk_bytes  # the tables grow with the logged records
    assert a.memory_bytes < b.memory_bytes and c.memory_bytes < b.memory_bytes
    from encircle.sim.log import log_bytes

    assert a.log_bytes == log_bytes(2000, 5, 1)


def test_auto_log_is_streamed_when_memory_is_short_and_explicit_memory_is_refused(tmp_path):
    scn = _scn(duration_s=5000)
    roomy = plan_run(scn, tmp_path, 10 * 2**40, 10 * 2**40)
    assert roomy.store == "memory" and not roomy.switched_to_disk
    from encircle.cli.budget import HEADROOM

    tight = int((roomy.memory_bytes - roomy.log_bytes // 2) / HEADROOM)  # enough for the outputs, not for the log too
    plan = plan_run(scn, tmp_path, tight, 10 * 2**40)
    assert plan.store == "stream" and plan.switched_to_disk
    assert plan.disk_bytes == roomy.disk_bytes  # streamed: the tables, nothing besides
    assert plan.memory_bytes == roomy.memory_bytes - roomy.log_bytes
    disk = plan_run(scn.model_copy(update={"log": scn.log.model_copy(update={"store": "disk"})}), tmp_path, tight, 10 * 2**40)
    assert disk.disk_bytes == roomy.disk_bytes + roomy.log_bytes
    with pytest.raises(BudgetError, match=r"needs ~.* of memory .*log .*only .* available.*log.store: stream"):
        plan_run(scn.model_copy(update={"log": scn.log.model_copy(update={"store": "memory"})}), tmp_path, tight, 10 * 2**40)
    with pytest.raises(BudgetError, match=r"writes ~.*only .* free"):
        plan_run(scn, tmp_path, 10 * 2**40, 2**20)
    with pytest.raises(BudgetError, match="of memory"):
        plan_run(scn, tmp_path, 2**20, 10 * 2**40)  # not even the outputs fit


def test_cli_refuses_a_run_that_does_not_fit_with_the_estimate(tmp_path):
    env = {"ENCIRCLE_MAX_MEMORY_MB": "300"}
    out = tmp_path / "OUT"
    r = CliRunner().invoke(app, ["run", "paper-encircle-5v1", "-o", str(out), "--set", "duration_s=1000000"], env=env)
    line = assert_one_line_error(
        r.exit_code,
        r.stderr,
        r.stdout,
        "paper-encircle-5v1",
        "20000000 records × 5 agents",
        "only 300.0 MiB available (a run plans on 90%)",
        "log.decimation",
    )
    assert "of memory" in line and "state, figure data and one piece of the tables" in line
    r = CliRunner().invoke(
        app, ["run", "paper-encircle-5v1", "-o", str(out), "--set", "duration_s=2000"], env={"ENCIRCLE_MAX_DISK_MB": "1"}
    )
    assert_one_line_error(r.exit_code, r.stderr, r.stdout, "writes ~", "only 1.0 MiB free")
    assert list(tmp_path.iterdir()) == []


def test_cli_streams_the_log_when_memory_is_short(tmp_path):
    over = {"duration_s": 40, "vehicle.model": "point_mass", "control.period_s": 0.1}
    scn = load_scenario("paper-encircle-5v1", over)
    roomy = plan_run(scn, tmp_path / "OUT", 10 * 2**40, 10 * 2**40)
    from encircle.cli.budget import HEADROOM

    cap_mb = (roomy.memory_bytes - roomy.log_bytes / 2) / HEADROOM / 2**20
    sets = [x for k, v in over.items() for x in ("--set", f"{k}={v}")]
    r = CliRunner().invoke(
        app,
        ["run", "paper-encircle-5v1", "-o", str(tmp_path / "OUT"), *sets, "--no-animation", "--no-plots"],
        env={"ENCIRCLE_MAX_MEMORY_MB": f"{cap_mb:.6f}"},
    )
    assert r.exit_code == 0, r.output
    assert "the log is streamed to the tables" in r.stderr
    import pyarrow.parquet as pq

    assert pq.ParquetFile(tmp_path / "OUT" / "timeseries.parquet").metadata.num_rows == roomy.K_log * roomy.N
    assert not (tmp_path / "OUT" / "log").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["OUT"]


# ---------------------------------------------------------------------------- all-or-nothing output
@pytest.mark.parametrize("store", ["memory", "disk", "stream"])
@pytest.mark.parametrize("error", [OSError(28, "No space left on device"), RuntimeError("boom")])
def test_a_run_that_fails_while_writing_leaves_nothing(tmp_path, monkeypatch, store, error):
    import encircle.sim.output as output

    def half_then_fail(res, folder):
        (folder / "timeseries.csv").write_text("t_s,agent\n0.0,")
        raise error

    monkeypatch.setattr(output, "write_timeseries", half_then_fail)
    out = tmp_path / "a" / "b" / "OUT"
    r = CliRunner().invoke(app, ["run", "paper-encircle-5v1", "-o", str(out), *FAST, "--set", f"log.store={store}"])
    assert r.exit_code == 1
    if isinstance(error, OSError):
        line = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
        assert line and "No space left on device" in line[0] and "nothing was written" in line[0]
    else:
        assert isinstance(r.exception, RuntimeError)
    assert list(tmp_path.iterdir()) == []  # not OUT, not its new parents, not a staged or log folder


def test_out_that_is_a_file_or_unwritable_is_refused_before_running(tmp_path):
    f = tmp_path / "file.txt"
    f.write_text("keep me")
    for out in (f, f / "sub"):
        r = CliRunner().invoke(app, ["run", "paper-encircle-5v1", "-o", str(out), *FAST])
        assert_one_line_error(r.exit_code, r.stderr, r.stdout, "--out", "not a folder")
    assert f.read_text() == "keep me" and list(tmp_path.iterdir()) == [f]


def test_a_good_run_replaces_an_earlier_output(tmp_path):
    out = tmp_path / "OUT"
    r = CliRunner().invoke(app, ["run", "paper-encircle-5v1", "-o", str(out), *FAST])
    assert r.exit_code == 0, r.output
    (out / "stale.txt").write_text("old")
    r = CliRunner().invoke(app, ["run", "paper-encircle-5v1", "-o", str(out), *FAST])
    assert r.exit_code == 0, r.output
    names = {p.name for p in out.iterdir()}
    assert {
        "metrics.json",
        "scenario.json",
        "timeseries.parquet",
        "targets.parquet",
        "distance.parquet",
        ".encircle-output",
    } <= names
    assert "stale.txt" not in names
    assert json.loads((out / "metrics.json").read_text())["scenario"] == "paper-encircle-5v1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["OUT"]


def test_out_that_is_not_an_encircle_output_or_holds_the_working_folder_is_never_replaced(tmp_path, monkeypatch):
    """The output folder is replaced as a whole: a user's folder, the working folder or one above it is refused."""
    mine = tmp_path / "thesis"
    mine.mkdir()
    (mine / "chapter1.tex").write_text("precious")
    work = tmp_path / "work" / "here"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    for out, why in (
        (mine, "not an earlier encircle output"),
        (work, "working folder"),
        (work.parent, "working folder"),
        (Path("."), "working folder"),
    ):
        r = CliRunner().invoke(app, ["run", "paper-encircle-5v1", "-o", str(out), *FAST])
        assert_one_line_error(r.exit_code, r.stderr, r.stdout, "--out", why)
    assert (mine / "chapter1.tex").read_text() == "precious" and [p.name for p in mine.iterdir()] == ["chapter1.tex"]
    assert list(work.iterdir()) == []


# ----------------------------------------------------------------------------------- the CLI's shape
def _help_commands(text: str) -> list[str]:
    """Names in the Commands panel of a --help page (a wrapped description line is indented further)."""
    import re

    return [m.group(1) for line in text.splitlines() if (m := re.match(r"^│ ([a-z][\w-]*)\s", line))]


def test_python_m_main_lists_every_command_of_the_entry_point(tmp_path):
    env = {"COLUMNS": "200"}
    via_entry = _help_commands(cli("--help", cwd=tmp_path, env=env).stdout)
    via_module = subprocess.run(
        [sys.executable, "-m", "encircle.cli.main", "--help"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, **env},
    )
    assert via_module.returncode == 0, via_module.stderr
    registered = sorted(typer.main.get_command(app).commands)
    assert sorted(_help_commands(via_module.stdout)) == sorted(via_entry) == registered
    assert len(registered) == 15 and {"run", "validate", "locate", "agent", "swarm", "replay", "bench", "sweep"} <= set(
        registered
    )
    swarm_only = subprocess.run(
        [sys.executable, "-m", "encircle.cli.swarm_cmds", "--help"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, **env},
    )
    assert sorted(_help_commands(swarm_only.stdout)) == ["agent", "ground", "replay", "swarm"]


def test_command_modules_do_not_import_the_app_and_share_one_fail_helper():
    for mod in ("swarm_cmds", "bench_cmds", "common", "budget"):
        src = (SRC / "cli" / f"{mod}.py").read_text()
        tree = ast.parse(src)
        imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)} | {
            a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names
        }
        assert "encircle.cli.main" not in imported, mod
    for path in (SRC / "cli").glob("*.py"):
        src = path.read_text()
        assert "noqa: E402" not in src, path.name
        defs = {n.name for n in ast.walk(ast.parse(src)) if isinstance(n, ast.FunctionDef)}
        if path.name != "common.py":
            assert not defs & {"_fail", "fail", "_progress", "progress"}, path.name


def test_config_imports_no_domain_code_at_module_level():
    code = (
        "import sys, encircle.config.scenario\n"
        "heavy = [m for m in sys.modules if m.startswith(('encircle.control', 'encircle.sim', 'cv2', 'scipy'))\n"
        "         or m in ('encircle.perception.error_models', 'encircle.perception.target_filter', 'encircle.perception.camera')]\n"
        "print(heavy)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_method_names_are_defined_once():
    assert get_args(Scenario.model_fields["method"].annotation) == METHODS
    r = CliRunner().invoke(app, ["compare", "--help"], env={"COLUMNS": "300"})
    for m in METHODS:
        assert m in r.stdout
    r = CliRunner().invoke(app, ["compare", "paper-encircle-5v1", "--methods", "proposed,magic"])
    assert r.exit_code == 2 and "magic" in r.stderr
    for path in SRC.rglob("*.py"):
        if path.parent.name != "config":
            assert '"hooke-continuous", "apf", "leader-follower"' not in path.read_text(), path


def test_field_descriptions_state_the_bounds():
    schema = Scenario.model_json_schema()
    props = schema["properties"]
    assert "range: 0 < x ≤ 1e+06 s" in props["duration_s"]["description"]
    assert props["duration_s"]["maximum"] == 1e6
    agent = schema["$defs"]["AgentConfig"]["properties"]
    assert "±100000 m" in agent["start_m"]["description"]
    assert agent["altitude_m"]["maximum"] == 1e4


def test_sigterm_during_a_run_leaves_nothing(tmp_path):
    import signal
    import time

    proc = subprocess.Popen(
        [
            *ENCIRCLE,
            "run",
            "paper-encircle-5v1",
            "-o",
            "OUT",
            "--set",
            "duration_s=5000",
            "--set",
            "vehicle.model=point_mass",
            "--set",
            "log.store=disk",
            "--no-animation",
            "--no-plots",
        ],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONFAULTHANDLER": "1"},  # SIGABRT dumps every thread's stack (a hang's diagnosis)
    )
    try:
        end = time.time() + 60
        while not any(p.name.startswith(".OUT.log-") for p in tmp_path.iterdir()):  # the disk log is being written
            assert proc.poll() is None and time.time() < end, proc.stderr.read() if proc.poll() is not None else "timeout"
            time.sleep(0.05)
        time.sleep(0.3)
        proc.send_signal(signal.SIGTERM)
        try:
            rc = proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)
            pytest.fail(f"no exit within 60 s of SIGTERM; the threads' stacks:\n{proc.communicate(timeout=30)[1][-8000:]}")
        assert rc == 128 + signal.SIGTERM
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert "Traceback" not in proc.stderr.read()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kind", ["garbage", "empty", "missing", "folder"])
def test_unusable_detector_model_is_one_line_exit_2_for_run_and_locate(tmp_path, kind):
    """A --model / perception.yolo.model that onnxruntime cannot load (or that is absent) is refused before
    anything starts: one line naming the file and the reason, no traceback, nothing written."""
    model = tmp_path / "model.onnx"
    if kind == "garbage":
        model.write_bytes(b"\x08\x07garbage, not a protobuf" * 10)
    elif kind == "empty":
        model.write_bytes(b"")
    elif kind == "folder":
        model.mkdir()
    out = tmp_path / "OUT"
    r = CliRunner().invoke(
        app,
        [
            "run",
            "paper-localize-track",
            "-o",
            str(out),
            *FAST,
            "--set",
            "perception.detector=yolo",
            "--set",
            f"perception.yolo.model={model}",
        ],
    )
    assert_one_line_error(r.exit_code, r.stderr, r.stdout, "perception.yolo.model", str(model))
    assert not out.exists()
    (tmp_path / "frames").mkdir()
    (tmp_path / "tel.csv").write_text(
        "time_s,lat_deg,lon_deg,alt_m,roll_deg,pitch_deg,yaw_deg\n0,39,117,10,0,0,0\n1,39,117,10,0,0,0\n"
    )
    (tmp_path / "cam.yaml").write_text("width: 640\nheight: 480\nhfov_deg: 70\ntilt_deg: 45\ntarget_height_m: 1.5\n")
    r = CliRunner().invoke(
        app,
        [
            "locate",
            "--frames",
            str(tmp_path / "frames"),
            "--telemetry",
            str(tmp_path / "tel.csv"),
            "--camera",
            str(tmp_path / "cam.yaml"),
            "--model",
            str(model),
            "--out",
            str(out),
        ],
    )
    assert_one_line_error(r.exit_code, r.stderr, r.stdout, "--model", str(model))
    assert not out.exists()


def test_a_disk_log_that_cannot_be_stored_fails_cleanly_before_the_run(tmp_path):
    """The disk log is allocated when it is created: a file-size limit (RLIMIT_FSIZE, as a full disk or a
    quota would) makes the run fail with one line and exit 1, leaving nothing, instead of a SIGBUS later."""
    import resource
    import signal

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (32 * 1024, 32 * 1024))

    out = tmp_path / "OUT"
    r = subprocess.run(
        [
            *ENCIRCLE,
            "run",
            "paper-encircle-5v1",
            "-o",
            str(out),
            "--set",
            "duration_s=30",
            "--set",
            "log.store=disk",
            "--set",
            "vehicle.model=point_mass",
            "--no-plots",
            "--no-animation",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        preexec_fn=limit,
    )
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr + r.stdout
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error: ")]
    assert len(errors) == 1 and "could not be written" in errors[0] and "File too large" in errors[0], r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_the_disk_log_is_allocated_up_front_on_a_full_filesystem(tmp_path):
    """On a real filesystem that is too small (a 256 KiB tmpfs), creating the disk log raises a clear
    OSError at once; without the allocation the sparse memmap would be created and the process killed by
    SIGBUS on a later write."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)]).returncode:
        pytest.skip("needs root to mount a small tmpfs")
    try:
        code = (
            "from types import SimpleNamespace\n"
            "from encircle.sim.log import make_log\n"
            f"log = make_log(SimpleNamespace(store='disk', dir={str(mnt / 'log')!r}, max_memory_mb=1), 20000, 50, 1)\n"
            "log.pos[:] = 1.0\n"
        )
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
        assert r.returncode == 1, (r.returncode, r.stderr[-2000:])  # an exception, not a signal (-7: SIGBUS)
        assert "cannot reserve" in r.stderr and "disk log" in r.stderr and "No space left" in r.stderr, r.stderr
    finally:
        subprocess.run(["umount", str(mnt)])
