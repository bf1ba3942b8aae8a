"""Child processes that die with their parent, and a watch list of them that reports what happened.

Every process a launcher starts (``encircle swarm``: mosquitto, the ground station, the agents; a SITL
flight controller...) is started with :func:`child_popen_kwargs`:

* its own process group (``process_group=0``): a Ctrl-C in the terminal reaches the launcher only, which
  stops its children in order, and :meth:`Children.stop_all` signals a child's whole group (its own
  children too);
* the parent-death signal ``PR_SET_PDEATHSIG`` = SIGKILL (Linux ``prctl``), so the kernel kills the child
  when the launcher dies, however it dies (SIGKILL included), even a child that is stopped (SIGSTOP);
  a child whose parent died between ``fork`` and the ``prctl`` exits at once (the classic race).
  The signal is tied to the *thread* that started the child: start children from the thread that
  lives as long as they should (the launcher's main thread).

:class:`Children` is the list of watched children, each with a *kind* (``broker``, ``ground``,
``agent``, ``sitl``...) and a *name* (``mosquitto``, ``agent-2``). :meth:`Children.poll` turns what
it sees into events (time, process, what happened): a child that exited (exit code or signal), was
stopped (SIGSTOP, seen in ``/proc/PID/stat``) or continued. What the launcher does on purpose (a
fault plan's kill, a broker stop) is noted with :meth:`Children.planned` first, so its consequences
are marked ``planned`` and the rest are faults.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

_PR_SET_PDEATHSIG = 1
_libc: ctypes.CDLL | None = None


def _load_libc() -> ctypes.CDLL | None:
    """libc, loaded in the parent (loading a library in the child after ``fork`` is not safe)."""
    global _libc
    if _libc is None:
        try:
            _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        except OSError:  # pragma: no cover - not Linux/glibc: the children lack the death signal
            return None
    return _libc


def die_with_parent(sig: int = signal.SIGKILL) -> Callable[[], None]:
    """A ``preexec_fn``: the child gets ``sig`` when the process calling this dies (``PR_SET_PDEATHSIG``),
    and exits at once if that process is already gone."""
    libc = _load_libc()
    parent = os.getpid()
    prctl = libc.prctl if libc is not None and hasattr(libc, "prctl") else None

    def preexec() -> None:  # runs in the child between fork and exec: no imports, no allocation
        if prctl is not None:
            prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        if os.getppid() != parent:
            os._exit(1)

    return preexec


def child_popen_kwargs() -> dict:
    """``subprocess.Popen`` keyword arguments for a child that dies with this process (module docstring)."""
    return {"preexec_fn": die_with_parent(), "process_group": 0}


def describe_returncode(rc: int) -> str:
    """``-9`` -> ``killed by SIGKILL``, ``1`` -> ``exit code 1``."""
    if rc < 0:
        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    return f"exit code {rc}"


def proc_state(pid: int) -> str | None:
    """The state letter of ``/proc/PID/stat`` (``R``, ``S``, ``T`` stopped, ``Z`` zombie...), None if gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            data = f.read()
    except OSError:
        return None
    try:
        return data[data.rindex(b")") + 2 : data.rindex(b")") + 3].decode()
    except ValueError:
        return None


@dataclass
class Child:
    """One watched child: its kind, name and current process (``None`` while deliberately down)."""

    kind: str
    name: str
    proc: subprocess.Popen | None
    log: str | None = None
    state: str = "running"  # running | stopped | exited | down (stopped on purpose)
    planned_exit: bool = False  # the launcher ended it on purpose (fault plan)
    returncode: int | None = None
    seen_stopped_at: float | None = None


@dataclass
class Children:
    """The watch list of one launcher. ``clock()`` gives the event times (mission time)."""

    clock: Callable[[], float] = field(default=lambda: time.time())
    guardian: Guardian | None = None  # told every child's process group
    items: list[Child] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)
    _last_stat: float = 0.0

    def add(self, kind: str, name: str, proc: subprocess.Popen | None, log: str | None = None) -> Child:
        if any(c.name == name for c in self.items):
            raise ValueError(f"a child named {name!r} is already watched")
        c = Child(kind, name, proc, log)
        self.items.append(c)
        if proc is not None and self.guardian is not None:
            self.guardian.group(proc.pid)
        return c

    def __getitem__(self, name: str) -> Child:
        for c in self.items:
            if c.name == name:
                return c
        raise KeyError(name)

    def of_kind(self, kind: str) -> list[Child]:
        return [c for c in self.items if c.kind == kind]

    def _event(self, c: Child, event: str, detail: str, planned: bool, **more) -> dict:
        e = {"t": round(float(self.clock()), 3), "process": c.name, "kind": c.kind, "event": event, "detail": detail}
        e.update(more)
        e["planned"] = planned
        self.events.append(e)
        return e

    def planned(self, name: str, event: str, detail: str = "", *, down: bool = False, **more) -> dict:
        """Note something the launcher does on purpose to ``name`` (before doing it): the child's exit that
        follows is expected (``down``: it stays down until :meth:`replace`)."""
        c = self[name]
        c.planned_exit = True
        if down:
            c.state = "down"
        return self._event(c, event, detail, True, **more)

    def note(self, name: str, event: str, detail: str = "", planned: bool = True, **more) -> dict:
        """Add an event about ``name`` to the timeline (a restart, something seen elsewhere)."""
        return self._event(self[name], event, detail, planned, **more)

    def replace(self, name: str, proc: subprocess.Popen) -> None:
        """``name`` runs again as ``proc`` (a broker restarted on purpose)."""
        c = self[name]
        c.proc, c.state, c.planned_exit, c.returncode, c.seen_stopped_at = proc, "running", False, None, None
        if self.guardian is not None:
            self.guardian.group(proc.pid)

    def poll(self, early: Callable[[Child], bool] | None = None) -> list[dict]:
        """New events since the last call: exits (``planned`` when the launcher caused them), stops and
        continues (``/proc`` checked at most every 0.1 s). ``early(child)``: a clean exit (code 0) that
        is still a fault (a process that should still be running)."""
        new: list[dict] = []
        now = time.monotonic()
        check_stat = now - self._last_stat >= 0.1
        if check_stat:
            self._last_stat = now
        for c in self.items:
            if c.proc is None or c.state in ("exited", "down"):
                continue
            rc = c.proc.poll()
            if rc is not None:
                was_down = c.state == "down"
                c.state, c.returncode = "exited", rc
                if was_down:
                    continue
                planned = c.planned_exit
                if rc == 0 and not planned and not (early is not None and early(c)):
                    continue  # finished its work
                detail = describe_returncode(rc) if rc != 0 else "exit code 0 before the end of the mission"
                new.append(self._event(c, "exited", detail, planned, pid=c.proc.pid, returncode=rc))
                continue
            if not check_stat:
                continue
            st = proc_state(c.proc.pid)
            if st in ("T", "t") and c.state == "running":
                c.state, c.seen_stopped_at = "stopped", float(self.clock())
                new.append(self._event(c, "stopped", "stopped (SIGSTOP or a debugger); not running", False, pid=c.proc.pid))
            elif st not in ("T", "t", None) and c.state == "stopped":
                c.state = "running"
                dur = float(self.clock()) - (c.seen_stopped_at or 0.0)
                new.append(self._event(c, "continued", f"running again after about {dur:.1f} s", False, pid=c.proc.pid))
        return new

    def running(self, kinds: tuple[str, ...] | None = None) -> list[Child]:
        return [c for c in self.items if c.proc is not None and c.proc.poll() is None and (kinds is None or c.kind in kinds)]

    def hung(self, names: list[str]) -> list[dict]:
        """Events for children that had to be stopped because they did not finish in time."""
        out = []
        for n in names:
            c = self[n]
            out.append(self._event(c, "hung", "still running at the hard time limit; stopped by the launcher", False))
        return out

    def stop_all(self, grace_s: float = 3.0, order: tuple[str, ...] | None = None) -> None:
        """SIGTERM (+ SIGCONT, so a stopped child can act on it) to every running child's process group,
        kinds in ``order`` first; SIGKILL to the group of whoever is left after ``grace_s``."""
        kinds = list(order or ())
        groups: list[list[Child]] = [[c for c in self.items if c.kind == k] for k in kinds]
        groups.append([c for c in self.items if c.kind not in kinds])
        for group in groups:
            live = [c.proc for c in group if c.proc is not None and c.proc.poll() is None]
            for p in live:
                _signal_group(p, signal.SIGTERM)
                _signal_group(p, signal.SIGCONT)
            end = time.monotonic() + grace_s
            for p in live:
                try:
                    p.wait(max(0.05, end - time.monotonic()))
                except subprocess.TimeoutExpired:
                    _signal_group(p, signal.SIGKILL)
                    try:
                        p.wait(2.0)
                    except subprocess.TimeoutExpired:  # pragma: no cover - unkillable (D state)
                        pass
                # the leader is gone; what is left of its group (its own children) goes too
                _signal_group(p, signal.SIGKILL, leader_gone=True)


# A guardian outlives its launcher just long enough to clean up after it. It reads lines from its stdin
# pipe: "pg N" (a process group to kill), "dir PATH" (a working folder to remove; only while it still holds
# the SCRATCH file), "lock PATH" (a lock file to remove once it can take the lock), "done" (the launcher
# cleaned up itself). End of file without "done" means the launcher died: the guardian kills the groups,
# removes the folders and the lock files, and exits. It imports nothing of encircle (it starts in ~30 ms).
_GUARDIAN = r"""
import fcntl, os, shutil, signal, sys, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
signal.signal(signal.SIGHUP, signal.SIG_IGN)
groups, dirs, locks, done = [], [], [], False
for line in sys.stdin:
    kind, _, arg = line.rstrip("\n").partition(" ")
    if kind == "pg":
        groups.append(int(arg))
    elif kind == "dir":
        dirs.append(arg)
    elif kind == "lock":
        locks.append(arg)
    elif kind == "done":
        done = True
if not done:
    for g in groups:
        try:
            os.killpg(g, signal.SIGKILL)
        except OSError:
            pass
    time.sleep(0.2)
    for d in dirs:
        for _ in range(3):
            if not os.path.isfile(os.path.join(d, "%(scratch)s")):
                break
            shutil.rmtree(d, ignore_errors=True)
            time.sleep(0.05)
    for p in locks:
        try:
            fd = os.open(p, os.O_RDWR)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            if os.fstat(fd).st_ino == os.stat(p).st_ino:
                os.unlink(p)
        except OSError:
            pass
        os.close(fd)
"""


class Guardian:
    """A small process that cleans up after its launcher should the launcher die without doing so itself
    (SIGKILL, an unhandled signal): it kills the process groups and removes the working folders and lock
    files it was told about (see ``_GUARDIAN``). ``close()`` at the launcher's orderly end dismisses it.
    Where it cannot start, the launcher goes on without it (the children still have the death signal,
    the next run still removes stale folders)."""

    def __init__(self, scratch_marker: str = ".encircle-scratch"):
        self.proc: subprocess.Popen | None = None
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-I", "-S", "-c", _GUARDIAN % {"scratch": scratch_marker}],
                stdin=subprocess.PIPE,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                process_group=0,
                text=True,
            )
        except OSError:  # pragma: no cover - no fork left
            self.proc = None

    def _send(self, line: str) -> None:
        if self.proc is None or self.proc.stdin is None:
            return
        try:
            self.proc.stdin.write(line + "\n")
            self.proc.stdin.flush()
        except (OSError, ValueError):  # pragma: no cover - the guardian died
            pass

    def group(self, pgid: int) -> None:
        self._send(f"pg {int(pgid)}")

    def folder(self, path: str | os.PathLike) -> None:
        self._send(f"dir {os.path.abspath(path)}")

    def lock(self, path: str | os.PathLike) -> None:
        self._send(f"lock {os.path.abspath(path)}")

    def close(self) -> None:
        """The launcher cleaned up itself: the guardian exits without doing anything."""
        proc, self.proc = self.proc, None
        if proc is None:
            return
        try:
            if proc.stdin is not None:
                proc.stdin.write("done\n")
                proc.stdin.close()
        except (OSError, ValueError):  # pragma: no cover
            pass
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:  # pragma: no cover
            proc.kill()
            proc.wait(2.0)


def _signal_group(proc: subprocess.Popen, sig: int, leader_gone: bool = False) -> None:
    """``sig`` to the process group led by ``proc`` (started with ``process_group=0``)."""
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass
    except PermissionError:  # pragma: no cover - the pid was reused by a process we do not own
        if not leader_gone:
            proc.send_signal(sig)


# ------------------------------------------------------------------------------------------ CPU accounting

_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def pid_cpu_s(pid: int, task: int | None = None) -> float | None:
    """CPU seconds (user + system) a process (or one of its threads, ``task`` = its native id) has used,
    from ``/proc/PID[/task/TID]/stat``; None when it is gone. Counts what the process ran, not the wall
    time it waited: a load-independent measure of its work (up to cache and frequency effects)."""
    path = f"/proc/{pid}/stat" if task is None else f"/proc/{pid}/task/{task}/stat"
    try:
        with open(path, "rb") as f:
            data = f.read()
        fields = data[data.rindex(b")") + 2 :].split()
        return (int(fields[11]) + int(fields[12])) / _CLK_TCK  # utime, stime (fields 14, 15 of stat)
    except (OSError, ValueError, IndexError):
        return None


class CpuMeter:
    """This process's CPU time from a start mark: in total (``resource.getrusage``: every thread) and per
    Python thread by name (``/proc/self/task``, clock ticks), over the wall time between the marks and
    per second of simulated (mission) time — the work a process needs, whatever the machine's load."""

    def __init__(self) -> None:
        self.t_wall = time.time()
        self.cpu0 = self._cpu()
        self.threads0 = self._threads()

    @staticmethod
    def _cpu() -> float:
        import resource

        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime

    @staticmethod
    def _threads() -> dict[str, float]:
        import threading

        out: dict[str, float] = {}
        pid = os.getpid()
        for t in threading.enumerate():
            if t.native_id is None:
                continue
            c = pid_cpu_s(pid, t.native_id)
            if c is not None:
                name = "main" if t is threading.main_thread() else t.name.split("-")[0] if t.name.startswith("paho") else t.name
                out[name] = out.get(name, 0.0) + c
        return out

    def report(self, sim_s: float) -> dict:
        """CPU seconds since the mark, wall seconds, and both per simulated second ``sim_s``."""
        import resource

        cpu = self._cpu() - self.cpu0
        wall = time.time() - self.t_wall
        th = {k: round(v - self.threads0.get(k, 0.0), 3) for k, v in self._threads().items()}
        ru = resource.getrusage(resource.RUSAGE_SELF)
        return {
            "cpu_s": round(cpu, 4),
            "wall_s": round(wall, 3),
            "sim_s": round(float(sim_s), 3),
            "cpu_per_sim_s": None if sim_s <= 0 else round(cpu / sim_s, 4),
            "threads_cpu_s": th,
            "voluntary_switches": ru.ru_nvcsw,
            "involuntary_switches": ru.ru_nivcsw,
        }


def profile_path(name: str) -> str | None:
    """``ENCIRCLE_PROFILE=DIR``: where a process writes its cProfile statistics (``DIR/NAME.prof``)."""
    d = os.environ.get("ENCIRCLE_PROFILE")
    if not d:
        return None
    os.makedirs(d, exist_ok=True)
    return os.path.join(d, f"{name}.prof")
