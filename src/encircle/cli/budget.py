"""Resource guard of ``encircle run``: the memory and disk a run will need, estimated and printed before it
starts, and checked against what is available.

A run keeps ``K_log = ceil(K / log.decimation)`` records of ``N`` agents and ``M`` targets
(``K = duration_s / control.period_s``). Where the log lives (``log.store``) decides its memory:

* ``memory``: the whole log (:func:`encircle.sim.log.log_bytes`), plus one piece of the tables being written;
* ``stream``: one piece of records (``PIECE_ROWS`` agent-records) and the figure data — the animation's
  frames of every agent's position (at most 160) and a few agents' series — so memory grows with N, not
  with N × records; the tables are written while the run goes;
* ``disk``: the ``.npy`` memory maps (their pages are the kernel's) and one piece being written.

Its disk is the tables (Parquet: at most ``PARQUET_ROW_BYTES`` a timeseries row before compression,
typically a third of that; CSV: the width of the text), the figures and, for ``disk``, the ``.npy`` log.
:func:`plan_run` compares the estimates with 90 % of the memory available (``/proc/meminfo``
MemAvailable or ``os.sysconf``, and the cgroup limit) and of the free space of the output's file
system (``shutil.disk_usage``): a log that would not fit in memory is streamed (``log.store: auto``), a
run that cannot fit either way is refused with the estimate.

``ENCIRCLE_MAX_MEMORY_MB`` / ``ENCIRCLE_MAX_DISK_MB`` cap what the guard counts as available (a share
of a machine, or a test).
"""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

RESERVE_BYTES = 256 * 2**20  # the interpreter, numpy, matplotlib, pyarrow
STATE_AGENT_BYTES = 4096  # per agent: the simulator's state, the law's and the vehicle's arrays, the pair search
HEADROOM = 0.9  # a run may plan on 90 % of the memory / disk available: other processes, estimate error
FIGURES_BYTES = 64 * 2**20  # figures and the animation (at most 160 frames)
CSV_NUMBER_BYTES = 12  # "%.6g" of a negative number with an exponent: -1.23457e+06
PIECE_AGENT_RECORD_BYTES = 137 + 3 * 88  # one agent-record of a piece: the float64 log row, the Arrow/text temporaries
PARQUET_ROW_BYTES = 16 * 4 + 3 * 4 + 8 + 1  # a timeseries row before compression: float32 numbers, id codes, time, flags
PARQUET_TYPICAL = 0.35  # zstd on the 2^-12 grid: measured 28-33 bytes a row at N = 10,000 (scripts/bench_outputs.py)
FRAME_AGENT_BYTES = 160 * 12  # figure data per agent: 160 frames × (north, east, nearest distance) float32


class BudgetError(ValueError):
    """The run cannot fit in the memory or disk available; ``str()`` says how much it needs."""


@dataclass(frozen=True)
class RunBudget:
    K: int  # control periods
    K_log: int  # logged records
    N: int
    M: int
    store: str  # memory | stream | disk (resolved)
    log_bytes: int  # the whole log in memory (float64)
    memory_bytes: int  # peak memory the run needs
    disk_bytes: int  # disk the run writes (at most)
    memory_available: int  # what the run may use (HEADROOM of what is available)
    disk_available: int
    switched_to_disk: bool = False  # auto resolved to a log out of memory because memory is short
    fmt: str = "parquet"
    outputs_typical: int = 0  # the outputs' expected size (Parquet compresses to about PARQUET_TYPICAL)

    def describe(self) -> str:
        where = {"memory": "in memory", "stream": "streamed to the tables", "disk": "memory-mapped .npy"}.get(
            self.store, self.store
        )
        return (
            f"{self.K} periods × {self.N} agents, {self.K_log} records logged ({where}; whole it would be "
            f"{gib(self.log_bytes)}); needs ~{gib(self.memory_bytes)} of memory ({gib(self.memory_available)} usable); "
            f"writes ~{gib(self.outputs_typical)} of {self.fmt} (at most {gib(self.disk_bytes)}, "
            f"{gib(self.disk_available)} usable)"
        )


def gib(n: float) -> str:
    if n >= 2**30:
        return f"{n / 2**30:.1f} GiB"
    return f"{n / 2**20:.1f} MiB"


def _cap_mb(name: str) -> int | None:
    v = os.environ.get(name)
    if not v:
        return None
    try:
        return max(0, int(float(v) * 2**20))
    except ValueError:
        return None


def available_memory() -> int:
    """Bytes of memory this process may still use: MemAvailable (or free pages), bounded by the cgroup's limit."""
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            avail = 2**63
    for limit_f, usage_f in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
        ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "/sys/fs/cgroup/memory/memory.usage_in_bytes"),
    ):
        try:
            limit = Path(limit_f).read_text().strip()
            usage = int(Path(usage_f).read_text().strip())
        except (OSError, ValueError):
            continue
        if limit.isdigit() and int(limit) < 2**60:
            avail = min(avail, max(0, int(limit) - usage))
        break
    cap = _cap_mb("ENCIRCLE_MAX_MEMORY_MB")
    return avail if cap is None else min(avail, cap)


def existing_ancestor(path: Path) -> Path:
    p = Path(os.path.abspath(path))
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def available_disk(path: Path) -> int:
    """Free bytes on the file system that will hold ``path``."""
    try:
        free = shutil.disk_usage(existing_ancestor(path)).free
    except OSError:
        free = 0
    cap = _cap_mb("ENCIRCLE_MAX_DISK_MB")
    return free if cap is None else min(free, cap)


def _utf8(s: str) -> int:
    return len(s.encode("utf-8"))


def plan_run(scn, out_dir: Path, memory_available: int | None = None, disk_available: int | None = None) -> RunBudget:
    """Estimate the run of ``scn`` into ``out_dir``; resolve ``log.store: auto`` against the memory available.
    Raises :class:`BudgetError` when the run fits neither in memory nor on disk."""
    from encircle.sim.log import log_bytes
    from encircle.sim.tables import PIECE_ROWS

    T = scn.control.period_s
    K = max(1, round(scn.duration_s / T))
    K_log = (K + scn.log.decimation - 1) // scn.log.decimation
    N, M = len(scn.agents), len(scn.targets)
    rows = K_log * N
    lb = log_bytes(K_log, N, M)
    fmt = scn.log.format
    piece = min(rows, max(PIECE_ROWS, N)) * PIECE_AGENT_RECORD_BYTES
    fixed = RESERVE_BYTES + N * STATE_AGENT_BYTES + N * FRAME_AGENT_BYTES + min(K_log, 4000) * 400 + K * 8  # + control times
    id_bytes = max(_utf8(a.id) for a in scn.agents)
    gid_bytes = max([_utf8(g.id) for g in scn.groups] + [0])
    if fmt == "csv":
        ts_row = 17 * CSV_NUMBER_BYTES + 12 + 6 + 22 + id_bytes + gid_bytes
        num, typical = CSV_NUMBER_BYTES, 1.0
    else:
        ts_row, num, typical = PARQUET_ROW_BYTES, 4, PARQUET_TYPICAL
    tables = rows * ts_row + K_log * M * (6 * num + 8) + K_log * (2 * num)
    if scn.perception is not None:
        n_recon = sum(a.role == "recon" for a in scn.agents)
        det = scn.perception.profile.detection
        frames = math.ceil(scn.duration_s * min(det.rate_hz, 1.0 / T)) * n_recon
        tables += frames * (M + math.ceil(det.false_alarm_rate)) * 8 * num + K_log * M * 9 * num
    disk_fixed = tables + FIGURES_BYTES
    mem_raw = available_memory() if memory_available is None else memory_available
    disk_raw = available_disk(Path(out_dir)) if disk_available is None else disk_available
    log_disk_raw = disk_raw if not scn.log.dir else available_disk(Path(scn.log.dir))
    mem_avail, disk_avail, log_disk_avail = (int(HEADROOM * x) for x in (mem_raw, disk_raw, log_disk_raw))

    store = scn.log.store
    if store == "auto":
        store = "stream" if lb > scn.log.max_memory_mb * 2**20 else "memory"
    switched = False
    if store == "memory" and scn.log.store == "auto" and lb + piece + fixed > mem_avail:
        store, switched = "stream", True
    memory = fixed + piece + (lb if store == "memory" else 0)
    disk = disk_fixed + (lb if store == "disk" else 0)
    budget = RunBudget(
        K, K_log, N, M, store, lb, memory, disk, mem_avail, disk_avail, switched, fmt, int(tables * typical) + FIGURES_BYTES // 8
    )
    hint = "raise log.decimation, shorten duration_s or lengthen control.period_s"
    if memory > mem_avail:
        extra = "" if store != "memory" else "; log.store: stream keeps the log out of memory"
        raise BudgetError(
            f"the run needs ~{gib(memory)} of memory ({K_log} records × {N} agents: "
            f"{'log ' + gib(lb) + ' + ' if store == 'memory' else ''}state, figure data and one piece of the tables "
            f"{gib(fixed + piece)}), only {gib(mem_raw)} available (a run plans on {HEADROOM:.0%}); {hint}{extra}"
        )
    if store in ("disk", "stream") and scn.log.dir:
        need = lb if store == "disk" else tables
        if need > log_disk_avail:
            raise BudgetError(
                f"log.dir: the {'disk log' if store == 'disk' else 'tables'} need ~{gib(need)}, only {gib(log_disk_raw)} "
                f"free there (a run plans on {HEADROOM:.0%}); {hint}"
            )
    need_here = disk if not scn.log.dir else disk_fixed
    if need_here > disk_avail:
        raise BudgetError(
            f"the run writes ~{gib(need_here)} ({K_log} records × {N} agents: {fmt} {gib(tables)}"
            f"{', disk log ' + gib(lb) if store == 'disk' and not scn.log.dir else ''}), "
            f"only {gib(disk_raw)} free at {existing_ancestor(Path(out_dir))} (a run plans on {HEADROOM:.0%}); {hint}"
        )
    return budget
