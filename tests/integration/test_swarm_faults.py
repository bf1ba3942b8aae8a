"""What the launcher sees, it reports: a real mosquitto, ground station and agents (``encircle swarm``),
faults from outside the fault plan (SIGKILL of the broker, of the ground station, of the launcher itself),
and a second run into the same output folder.

``paper-encircle-5v1`` shortened, point-mass vehicles, no figures (a shared 2-core machine).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from encircle.comms.broker import INSTALL_HINT, MosquittoNotFound, find_mosquitto
from encircle.config.scenario import load_scenario
from encircle.procs import proc_state
from encircle.swarm.launcher import EXIT_BROKER, EXIT_GROUND, SwarmRun, run_swarm


def _have_mosquitto() -> bool:
    try:
        find_mosquitto()
        return True
    except MosquittoNotFound:
        return False


pytestmark = [pytest.mark.broker, pytest.mark.skipif(not _have_mosquitto(), reason=INSTALL_HINT), pytest.mark.timeout(240)]

SRC = str(Path(__file__).resolve().parents[2] / "src")
FAST = ["--set", "vehicle.model=point_mass", "--no-plots"]


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _start_time(pid: int) -> str | None:
    try:
        data = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return data[data.rindex(")") + 2 :].split()[19]


def _ppid(pid: int) -> int | None:
    try:
        data = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(data[data.rindex(")") + 2 :].split()[1])


def _pids() -> list[int]:
    return [int(p) for p in os.listdir("/proc") if p.isdigit()]


def process_tree(root: int) -> dict[tuple[int, str | None], str]:
    """(pid, start time) -> command line of ``root`` and every descendant (from ``/proc``)."""
    kids: dict[int, list[int]] = {}
    for p in _pids():
        pp = _ppid(p)
        if pp is not None:
            kids.setdefault(pp, []).append(p)
    out, todo = {}, [root]
    while todo:
        p = todo.pop()
        out[(p, _start_time(p))] = _cmdline(p)
        todo += kids.get(p, [])
    return out


def still_running(tree: dict[tuple[int, str | None], str]) -> dict[int, str]:
    """Those of ``tree`` still alive (same pid and start time, not a zombie)."""
    return {pid: cmd for (pid, st), cmd in tree.items() if _start_time(pid) == st and proc_state(pid) not in (None, "Z")}


def _wait(cond, timeout: float, step: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step)
    return bool(cond())


def _swarm_cli(out: Path, duration: float, *more: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": SRC, "PATH": os.environ.get("PATH", "") + ":/usr/sbin"}
    args = [sys.executable, "-m", "encircle.cli.main", "swarm", "paper-encircle-5v1", "--out", str(out)]
    args += ["--set", f"duration_s={duration}", *FAST, *more]
    return subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _run_folder(parent: Path, name: str) -> Path | None:
    found = [p for p in parent.glob(f".{name}.swarm-*") if (p / "start.json").exists()]
    return found[0] if found else None


def _mission_start(parent: Path, name: str, timeout: float = 120.0) -> tuple[Path, float]:
    assert _wait(lambda: _run_folder(parent, name) is not None, timeout), "the swarm did not start"
    run = _run_folder(parent, name)
    assert run is not None
    return run, float(json.loads((run / "start.json").read_text())["t0"])


def test_broker_killed_is_a_fault_in_the_timeline_and_the_outcome(tmp_path):
    """mosquitto SIGKILLed from outside at t ≈ 2.5 s and never restarted: the timeline says so (time,
    process, what), the outcome is EXIT_BROKER, and everything else is still written."""
    scn = load_scenario("paper-encircle-5v1", {"duration_s": 6.0, "vehicle.model": "point_mass"})
    killed: dict = {}

    def kill_broker(setup, t0):
        time.sleep(max(0.0, t0 + 2.5 - time.time()))
        pid = next(p for p in _pids() if str(setup.conf_path) in _cmdline(p) and "mosquitto" in _cmdline(p))
        os.kill(pid, signal.SIGKILL)
        killed.update(pid=pid, t=time.time() - t0)

    out = tmp_path / "out"
    m = run_swarm(SwarmRun(scn, out, plots=False, on_start=kill_broker))
    tl = m["swarm"]["fault_timeline"]
    ev = [e for e in tl if e["process"] == "mosquitto" and e["event"] == "exited"]
    assert len(ev) == 1 and ev[0]["kind"] == "broker" and ev[0]["planned"] is False, tl
    assert ev[0]["detail"] == "killed by SIGKILL" and ev[0]["pid"] == killed["pid"]
    assert killed["t"] - 0.05 <= ev[0]["t"] <= killed["t"] + 1.5, (ev[0], killed)  # within a poll or so (a loaded machine)
    oc = m["swarm"]["outcome"]
    assert oc["exit_code"] == EXIT_BROKER and not oc["completed_as_planned"] and oc["first_fault"]["process"] == "mosquitto"
    on_disk = json.loads((out / "metrics.json").read_text())["swarm"]
    assert on_disk["fault_timeline"] == tl and on_disk["outcome"]["exit_code"] == EXIT_BROKER
    # the agents lost the broker and held: they say so, and so does the timeline (failsafe until the end)
    assert all(a["final_mode"] == "HOVER" for a in m["swarm"]["agents"].values()), m["swarm"]["agents"]
    assert {e["process"] for e in tl if e["event"] == "failsafe"} == {f"agent-{i}" for i in range(5)}
    assert list(out.glob("timeseries.*")) and (out / "swarm" / "record.encrec").exists()  # (log.format: csv or parquet)
    print(f"\nbroker SIGKILLed at {killed['t']:.2f} s, reported at {ev[0]['t']:.2f} s; exit code {oc['exit_code']}")


def test_ground_station_killed_is_reported_by_the_cli_and_its_exit_code(tmp_path):
    """`encircle swarm` with the ground station SIGKILLed at t ≈ 2 s: the timeline is printed, the exit
    code is EXIT_GROUND, and the station's counters are its last periodic summary, not null."""
    out = tmp_path / "out"
    cli = _swarm_cli(out, 6.0)
    try:
        run, t0 = _mission_start(tmp_path, "out")
        gpid = next(p for p in _pids() if "swarm_cmds ground" in _cmdline(p) and str(run) in _cmdline(p))
        time.sleep(max(0.0, t0 + 2.0 - time.time()))
        os.kill(gpid, signal.SIGKILL)
        t_kill = time.time() - t0
        stdout, stderr = cli.communicate(timeout=120)
    finally:
        if cli.poll() is None:
            cli.kill()
    assert cli.returncode == EXIT_GROUND, (cli.returncode, stdout[-2000:], stderr[-2000:])
    assert "FAULT" in stdout and "ground" in stdout and "killed by SIGKILL" in stdout
    assert f"exit code {EXIT_GROUND}" in stdout
    assert "FAULT" in stderr and "killed by SIGKILL" in stderr  # printed live as well
    sw = json.loads((out / "metrics.json").read_text())["swarm"]
    ev = next(e for e in sw["fault_timeline"] if e["process"] == "ground" and e["event"] == "exited")
    assert ev["planned"] is False and -0.1 < ev["t"] - t_kill < 1.5  # seen within a poll or so (a loaded machine)
    gs = sw["ground_station"]
    assert gs["complete"] is False and gs["messages"] and gs["messages"] > 0 and "ended early" in gs["note"]
    assert sw["outcome"]["first_fault"]["process"] == "ground"
    print(f"\nground station SIGKILLed at {t_kill:.2f} s; exit code {cli.returncode}; last counters: {gs['messages']} messages")


def test_second_run_refused_and_sigkill_of_the_launcher_leaves_nothing(tmp_path):
    """While `encircle swarm` runs into OUT, a second `encircle swarm` and an `encircle run` into OUT are
    refused (exit 2, one line). Then the launcher is SIGKILLed: no process of its tree and no file or
    folder of the run is left (listed before/after), and OUT can be written again at once."""
    out = tmp_path / "OUT"
    env = {**os.environ, "PYTHONPATH": SRC}
    cli = _swarm_cli(out, 60.0)
    try:
        _mission_start(tmp_path, "OUT")
        for args in (
            ["swarm", "paper-encircle-5v1", "--out", str(out), *FAST],
            ["run", "paper-encircle-5v1", "--out", str(out), "--set", "duration_s=1", "--no-plots", "--no-animation"],
        ):
            r = subprocess.run(
                [sys.executable, "-m", "encircle.cli.main", *args], env=env, capture_output=True, text=True, timeout=120
            )
            lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
            assert r.returncode == 2 and len(lines) == 1, (r.returncode, r.stderr)
            assert (
                lines[0].startswith("error: --out ")
                and f"another encircle run (pid {cli.pid}) is writing this folder now" in lines[0]
            )
        tree = process_tree(cli.pid)
        cmds = list(tree.values())
        assert sum("mosquitto" in c for c in cmds) == 1 and sum("swarm_cmds agent" in c for c in cmds) == 5
        assert sum("swarm_cmds ground" in c for c in cmds) == 1 and len(tree) >= 8, cmds
        before = sorted(p.name for p in tmp_path.iterdir())
        cli.send_signal(signal.SIGKILL)
        cli.wait(10)
        assert _wait(lambda: not still_running(tree), 10.0), still_running(tree)
        assert _wait(lambda: not list(tmp_path.iterdir()), 10.0), sorted(p.name for p in tmp_path.iterdir())
    finally:
        if cli.poll() is None:
            cli.kill()
    print("\nbefore the SIGKILL:")
    for (pid, _), c in sorted(tree.items()):
        print(f"  {pid:>7} {c[:110]}")
    print(
        f"  files: {before}\nafter: processes {still_running(tree) or 'none'}, files {sorted(p.name for p in tmp_path.iterdir())}"
    )
    r = subprocess.run(
        [sys.executable, "-m", "encircle.cli.main", "run", "paper-encircle-5v1", "--out", str(out), "--set", "duration_s=1"]
        + ["--no-plots", "--no-animation"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["OUT"]


def test_encircle_run_killed_leaves_a_folder_the_next_run_removes(tmp_path):
    """`encircle run` (log on disk) SIGKILLed while it simulates leaves its hidden working folder; the
    next run into the same parent removes it and says so; nothing hidden is left."""
    env = {**os.environ, "PYTHONPATH": SRC}
    args = [sys.executable, "-m", "encircle.cli.main", "run", "paper-encircle-5v1", "--no-plots", "--no-animation"]
    args += ["--set", "log.store=disk", "--set", "duration_s=400", "--out", str(tmp_path / "A")]
    p = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert _wait(lambda: any(x.name.startswith(".A.log-") for x in tmp_path.iterdir()), 120.0)
        time.sleep(0.5)
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    left = sorted(x.name for x in tmp_path.iterdir())
    assert any(n.startswith(".A.log-") for n in left) and ".A.lock" in left, left
    r = subprocess.run(
        [sys.executable, "-m", "encircle.cli.main", "run", "paper-encircle-5v1", "--out", str(tmp_path / "B")]
        + ["--set", "duration_s=1", "--no-plots", "--no-animation"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "removed" in r.stderr and ".A.log-" in r.stderr and "was killed" in r.stderr
    assert sorted(x.name for x in tmp_path.iterdir()) == ["B"]
    # killed before any working folder existed: only its lock file is left, and the next run removes it
    p = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    assert _wait(lambda: (tmp_path / ".A.lock").exists(), 120.0)
    p.send_signal(signal.SIGKILL)
    p.wait(10)
    r2 = subprocess.run(r.args, env=env, capture_output=True, text=True, timeout=120)
    assert r2.returncode == 0 and sorted(x.name for x in tmp_path.iterdir()) == ["B"], (r2.stderr, list(tmp_path.iterdir()))
    print(f"\nleft by the killed run: {left}; the next run: {[ln for ln in r.stderr.splitlines() if 'removed' in ln]}")
