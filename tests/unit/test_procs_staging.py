"""Child processes that die with their parent, the watch list's events, the guardian, and one run per output
folder (``encircle.procs``, ``encircle.staging``). Real processes, real files, real ``flock``s."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from encircle.procs import Children, child_popen_kwargs, describe_returncode, proc_state
from encircle.staging import (
    SCRATCH,
    OutputBusyError,
    acquire_output,
    lock_path,
    output_lock,
    release_output,
    scratch_dir,
    staged_dir,
    sweep_stale,
)

SRC = str(Path(__file__).resolve().parents[2] / "src")


def _alive(pid: int) -> bool:
    st = proc_state(pid)
    return st is not None and st != "Z"


def _wait(cond, timeout=10.0, step=0.05) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step)
    return cond()


def _python(code: str, **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": SRC}
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], env=env, stdout=subprocess.PIPE, text=True, **kw)


def test_children_die_with_their_parent_even_when_stopped(tmp_path):
    """A middle process starts two children with ``child_popen_kwargs`` (one of them SIGSTOPped), then is
    SIGKILLed: the kernel kills both."""
    mid = _python(
        """
        import os, signal, subprocess, sys, time
        from encircle.procs import child_popen_kwargs
        a = subprocess.Popen(["sleep", "60"], **child_popen_kwargs())
        b = subprocess.Popen(["sleep", "60"], **child_popen_kwargs())
        os.kill(b.pid, signal.SIGSTOP)
        print(a.pid, b.pid, flush=True)
        time.sleep(60)
        """
    )
    assert mid.stdout is not None
    pids = [int(x) for x in mid.stdout.readline().split()]
    assert len(pids) == 2 and all(_alive(p) for p in pids)
    assert all(os.getpgid(p) == p for p in pids)  # each leads its own process group
    mid.send_signal(signal.SIGKILL)
    mid.wait(5)
    assert _wait(lambda: not any(_alive(p) for p in pids)), [proc_state(p) for p in pids]


def test_watch_list_reports_exits_stops_and_planned_kills():
    t0 = time.time()
    ch = Children(clock=lambda: time.time() - t0)
    a = subprocess.Popen(["sleep", "30"], **child_popen_kwargs())
    b = subprocess.Popen(["sleep", "30"], **child_popen_kwargs())
    c = subprocess.Popen([sys.executable, "-c", "import sys; sys.exit(3)"], **child_popen_kwargs())
    ch.add("agent", "a", a)
    ch.add("agent", "b", b)
    ch.add("sitl", "c", c)
    try:
        os.kill(a.pid, signal.SIGSTOP)
        assert _wait(lambda: any(e["event"] == "stopped" for e in (ch.poll() and ch.events)))
        os.kill(a.pid, signal.SIGCONT)
        assert _wait(lambda: any(e["event"] == "continued" for e in (ch.poll() and ch.events)))
        ch.planned("b", "kill", "SIGKILL (plan)")
        b.kill()
        assert _wait(lambda: (ch.poll() or True) and sum(e["event"] == "exited" for e in ch.events) == 2)
    finally:
        ch.stop_all(grace_s=1.0)
    by = {(e["process"], e["event"]): e for e in ch.events}
    assert by[("a", "stopped")]["planned"] is False and by[("a", "continued")]["planned"] is False
    assert by[("b", "kill")]["planned"] and by[("b", "exited")]["planned"]
    assert by[("b", "exited")]["detail"] == "killed by SIGKILL"
    assert by[("c", "exited")] == {**by[("c", "exited")], "kind": "sitl", "detail": "exit code 3", "planned": False}
    assert a.poll() is not None  # stop_all ended the rest
    assert describe_returncode(-signal.SIGTERM) == "killed by SIGTERM"


def test_guardian_cleans_up_after_a_killed_launcher(tmp_path):
    """A launcher with a guardian, a child, a working folder and a lock is SIGKILLed: child, folder, lock
    file and guardian are all gone."""
    out = tmp_path / "out"
    code = f"""
        import subprocess, time
        from encircle.procs import Children, Guardian, child_popen_kwargs
        from encircle.staging import SCRATCH, acquire_output, lock_path, scratch_dir
        acquire_output({str(out)!r})
        d = scratch_dir({str(out)!r}, "swarm")
        g = Guardian(SCRATCH)
        g.folder(d)
        g.lock(lock_path({str(out)!r}))
        ch = Children(guardian=g)
        p = subprocess.Popen(["sleep", "60"], **child_popen_kwargs())
        ch.add("agent", "x", p)
        print(p.pid, g.proc.pid, d, flush=True)
        time.sleep(60)
    """
    launcher = _python(code)
    assert launcher.stdout is not None
    child, guardian, folder = launcher.stdout.readline().split()
    assert Path(folder).is_dir() and lock_path(out).exists() and _alive(int(guardian))
    launcher.send_signal(signal.SIGKILL)
    launcher.wait(5)
    assert _wait(lambda: not _alive(int(child)) and not _alive(int(guardian)))
    assert sorted(p.name for p in tmp_path.iterdir()) == []


HOLD = """
    import sys, time
    from encircle.staging import acquire_output
    acquire_output(sys.argv[1])
    print("held", flush=True)
    time.sleep(60)
"""


def test_second_writer_of_an_output_folder_is_refused(tmp_path):
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": SRC}
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(HOLD), str(out)], env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        with pytest.raises(OutputBusyError, match=rf"another encircle run \(pid {holder.pid}\) is writing this folder now"):
            acquire_output(out)
        with pytest.raises(OutputBusyError), staged_dir(out):
            pass
        assert not out.exists()
    finally:
        holder.kill()
        holder.wait(5)
    # the kernel dropped the lock of the killed holder: the folder can be written, the stale lock file goes
    with staged_dir(out) as tmp:
        (tmp / "metrics.json").write_text("{}")
    assert (out / "metrics.json").exists() and not lock_path(out).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_lock_is_reentrant_in_one_process(tmp_path):
    out = tmp_path / "o"
    with output_lock(out):
        with staged_dir(out) as tmp:  # staged_dir takes the same lock again
            (tmp / "x").write_text("1")
        assert lock_path(out).exists()
    assert not lock_path(out).exists() and (out / "x").exists()
    release_output(out)  # one release too many is harmless


def test_stale_working_folders_are_removed_live_ones_kept(tmp_path):
    """Folders of killed runs (marker, lock free) go; a live run's folder and folders not ours stay."""
    env = {**os.environ, "PYTHONPATH": SRC}
    holder = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(HOLD), str(tmp_path / "b")], env=env, stdout=subprocess.PIPE, text=True
    )
    assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
    dead = scratch_dir(tmp_path / "a", "swarm")  # its 'run' (this test) holds no lock: stale
    (dead / "record.encrec").write_text("x")
    other_users = tmp_path / ".a.mine"
    other_users.mkdir()
    (other_users / SCRATCH).write_text(json.dumps({"out": "zzz"}))  # names another output: not under .zzz.
    plain = tmp_path / ".a.keep"
    plain.mkdir()  # no marker: not ours
    try:
        live = scratch_dir(tmp_path / "b", "swarm")
        removed = sweep_stale(tmp_path)
        assert removed == [dead]
        assert live.is_dir() and other_users.is_dir() and plain.is_dir() and not dead.exists()
    finally:
        holder.kill()
        holder.wait(5)
    # the next run into c sweeps b's folder now that its run is dead
    with output_lock(tmp_path / "c"):
        assert not live.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".a.keep", ".a.mine"]


def test_outcome_is_the_code_of_the_first_unplanned_event():
    from encircle.swarm import launcher as L

    def ev(t, kind, event, planned=False, process="p"):
        return {"t": t, "kind": kind, "event": event, "planned": planned, "process": process}

    assert L.outcome([ev(1.0, "agent", "kill", True), ev(1.1, "agent", "exited", True)])["exit_code"] == L.EXIT_OK
    cases = {
        ("broker", "exited"): L.EXIT_BROKER,
        ("ground", "exited"): L.EXIT_GROUND,
        ("agent", "exited"): L.EXIT_AGENT,
        ("sitl", "exited"): L.EXIT_OTHER,
        ("agent", "stopped"): L.EXIT_STALLED,
        ("ground", "hung"): L.EXIT_STALLED,
        ("agent", "failsafe"): L.EXIT_FAILSAFE,
    }
    assert len(set(cases.values())) == len(cases) - 1  # one code per kind (stopped and hung share "stalled")
    for (kind, event), code in cases.items():
        oc = L.outcome([ev(0.5, "broker", "broker_stop", True), ev(3.0, kind, event), ev(9.0, "agent", "failsafe")])
        assert oc["exit_code"] == code and oc["faults"] == 2 and not oc["completed_as_planned"]
    # the first in mission time decides, whatever the order of the list; an event without a time comes last
    oc = L.outcome([ev(None, "agent", "failsafe"), ev(7.0, "broker", "exited"), ev(2.0, "ground", "exited")])
    assert oc["exit_code"] == L.EXIT_GROUND and oc["first_fault"]["t"] == 2.0
