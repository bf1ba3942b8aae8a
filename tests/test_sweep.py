"""Parameter sweeps (issue 7): process pool by default, Ray when asked; same seeds, same numbers."""

import json

import pytest
import typer
from typer.testing import CliRunner

from encircle.cli.bench_cmds import register
from encircle.experiments.sweep import grid, parse_param, sweep

SHORT = {"duration_s": 4.0, "vehicle.model": "point_mass", "log.animation": False}
DETERMINISTIC = ["encirclement_time_s", "min_distance_m", "max_tracking_error_m", "mean_tracking_error_m", "collisions"]


def _app():
    app = typer.Typer(add_completion=False)
    register(app)

    @app.command("noop", hidden=True)
    def _noop():  # a second command so typer keeps sub-command names
        pass

    return app


def test_parse_param_and_grid():
    assert parse_param("avoidance.beta=1,2.5") == ("avoidance.beta", [1, 2.5])
    assert parse_param("avoidance.form=paper,continuous")[1] == ["paper", "continuous"]
    assert parse_param("x.offsets=[[1,2],[3,4]],[[0,0]]")[1] == [[[1, 2], [3, 4]], [[0, 0]]]
    assert parse_param("x=[1,2];[3]")[1] == [[1, 2], [3]]
    with pytest.raises(ValueError):
        parse_param("novalues")
    g = grid([("a", [1, 2]), ("b", ["x", "y", "z"])])
    assert len(g) == 6 and g[0] == {"a": 1, "b": "x"}


def _det(rows):
    return [(r["point"], r["trial"], *[r[k] for k in DETERMINISTIC]) for r in rows]


def test_sweep_process_pool_matches_serial_and_writes_files(tmp_path):
    params = [("avoidance.beta", [0.5, 2.0])]
    a = sweep("paper-encircle-5v1", params, 2, tmp_path / "pool", workers=2, overrides=SHORT)
    b = sweep("paper-encircle-5v1", params, 2, tmp_path / "serial", workers=1, overrides=SHORT, plots=False)
    assert _det(a["rows"]) == _det(b["rows"])
    assert len(a["rows"]) == 4 and {r["avoidance.beta"] for r in a["rows"]} == {0.5, 2.0}
    for f in ["trials.csv", "sweep.csv", "sweep.md", "sweep.json", "metrics.png", "value_0.png", "value_1.png"]:
        assert (tmp_path / "pool" / f).exists(), f
    s = json.loads((tmp_path / "pool" / "sweep.json").read_text())
    assert s["n_trials"] == 2 and len(s["summary"]) == 2
    # paired: trial k has the same seed at every value, so beta changes the numbers only through the law
    assert "avoidance.beta=0.5" in (tmp_path / "pool" / "sweep.md").read_text()


def test_cli_sweep(tmp_path):
    out = tmp_path / "sw"
    args = ["sweep", "paper-encircle-5v1", "--param", "avoidance.form=paper,continuous", "--trials", "1", "--out", str(out),
            "--workers", "2", "--no-plots"] + sum((["--set", f"{k}={v}"] for k, v in SHORT.items()), [])
    r = CliRunner().invoke(_app(), args)
    assert r.exit_code == 0, r.output
    assert (out / "sweep.md").exists() and "avoidance.form=continuous" in r.output
    r = CliRunner().invoke(_app(), ["sweep", "paper-encircle-5v1", "--param", "avoidance.Rs_m=5.0", "--trials", "1", "--out", str(out)])
    assert r.exit_code == 2 and "Rs_m" in r.output  # invalid point refused before anything runs
    r = CliRunner().invoke(_app(), ["sweep", "paper-encircle-5v1", "--param", "nonsense", "--out", str(out)])
    assert r.exit_code == 2


def _free_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.ray
@pytest.mark.timeout(300)
def test_sweep_on_ray_cluster_gives_the_pool_numbers(tmp_path):
    """``ray start --head`` on 127.0.0.1 (a cluster of its own, stopped by its pid), then ``--ray ADDRESS``."""
    pytest.importorskip("ray")
    import os
    import shutil
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    ray_bin = Path(sys.executable).with_name("ray")
    if not ray_bin.exists():
        ray_bin = shutil.which("ray")
        if ray_bin is None:
            pytest.skip("no ray executable")
    import tempfile

    port = _free_port()
    tmp_ray = tempfile.mkdtemp(prefix="ry", dir="/tmp")  # AF_UNIX socket paths must stay < 108 bytes
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    head = subprocess.Popen(
        [str(ray_bin), "start", "--head", "--block", f"--port={port}", "--node-ip-address=127.0.0.1", "--num-cpus=2",
         "--include-dashboard=false", f"--temp-dir={tmp_ray}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, start_new_session=True,
    )
    try:
        import socket

        for _ in range(60):
            assert head.poll() is None, head.stdout.read().decode()[-2000:]
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.5)
        time.sleep(2)
        params = [("avoidance.beta", [0.5, 2.0])]
        on_ray = sweep("paper-encircle-5v1", params, 2, tmp_path / "ray", overrides=SHORT, ray_address=f"127.0.0.1:{port}",
                       plots=False)
        pool = sweep("paper-encircle-5v1", params, 2, tmp_path / "pool", workers=2, overrides=SHORT, plots=False)
        assert _det(pool["rows"]) == _det(on_ray["rows"])
        # encircle compare on the same cluster: the same paired trials as its process pool
        from encircle.experiments.compare import compare

        c_ray = compare("paper-encircle-5v1", ["proposed", "apf"], 2, tmp_path / "c-ray", overrides=SHORT,
                        ray_address=f"127.0.0.1:{port}")
        c_pool = compare("paper-encircle-5v1", ["proposed", "apf"], 2, tmp_path / "c-pool", workers=2, overrides=SHORT)

        def det_c(rows):
            return [(r["method"], r["trial"], *[r[k] for k in DETERMINISTIC if k in r]) for r in rows]

        assert det_c(c_ray["rows"]) == det_c(c_pool["rows"]) and len(c_ray["rows"]) == 4
    finally:
        try:
            os.killpg(head.pid, signal.SIGTERM)  # the head and the processes it started (its own session)
            head.wait(30)
        except ProcessLookupError:
            pass
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
        shutil.rmtree(tmp_ray, ignore_errors=True)


def test_ray_missing_gives_an_install_hint(monkeypatch, tmp_path):
    import builtins

    real = builtins.__import__

    def fake(name, *a, **k):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("no ray")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(RuntimeError, match="pip install"):
        sweep("paper-encircle-5v1", [("avoidance.beta", [2.0])], 1, tmp_path, overrides=SHORT, ray_address="127.0.0.1:1", plots=False)
