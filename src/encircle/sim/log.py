"""The simulator's time series and result: :class:`SimLog` (in memory or as ``.npy`` memory maps on disk),
:class:`~encircle.sim.stream.StreamLog` (written to the run's tables as the run goes), :class:`SimResult`,
and :func:`make_log` / :func:`log_bytes` to allocate and size them (``log.store``;
:func:`encircle.sim.stream.open_log` opens any store).

The simulator hands the log one record at a time, ``log.write(r, t=..., pos=..., ...)`` with the fields of
:data:`LOG_FIELDS`, and calls ``log.close()`` at the end; whatever reads the log goes through
``log.pieces()`` (consecutive records in pieces of bounded size), so the same code reads every store."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from encircle.sim.mission import Mission


@dataclass
class SimLog:
    """Time series at the logging rate. Shapes: K records, N agents, M targets."""

    t: np.ndarray  # (K,)
    pos: np.ndarray  # (K, N, 3)
    vel: np.ndarray  # (K, N, 3)
    euler: np.ndarray  # (K, N, 3)
    cmd: np.ndarray  # (K, N, 3) limited acceleration command
    slot: np.ndarray  # (K, N, 3) absolute slot p_T + ϱ_ip (NaN for non-hunters)
    target_pos: np.ndarray  # (K, M, 3)
    target_vel: np.ndarray  # (K, M, 3)
    track_err: np.ndarray  # (K, N) horizontal tracking error (NaN for non-hunters)
    nn_dist: np.ndarray  # (K, N) 3-D distance to the nearest other quadrotor
    phase: np.ndarray  # (K,) phase index
    limited: np.ndarray  # (K, N) bit flags: 1 tilt, 2 thrust max, 4 thrust min, 8 accel/speed cap
    store_dir: str | None = None  # the .npy files when the log lives on disk (log.store)

    def write(self, r: int, **row) -> None:
        """Record r: one value per field of :data:`LOG_FIELDS` (arrays of the per-record shape)."""
        for k, v in row.items():
            getattr(self, k)[r] = v

    def close(self) -> None:
        if self.store_dir is not None:
            for k in LOG_FIELDS:
                a = getattr(self, k)
                if isinstance(a, np.memmap):
                    a.flush()

    def pieces(self, rows: int = 2**19):
        """``(r0, SimLog)`` views of consecutive records, about ``rows`` agent-records each."""
        K, N = len(self.t), max(1, self.pos.shape[1])
        B = max(1, rows // N)
        for r0 in range(0, K, B):
            yield r0, self.slice(r0, min(K, r0 + B))

    def slice(self, a: int, b: int) -> SimLog:
        return SimLog(**{k: getattr(self, k)[a:b] for k in LOG_FIELDS})

    @property
    def records(self) -> int:
        return len(self.t)


@dataclass
class SimResult:
    mission: Mission
    log: SimLog
    control_time_s: np.ndarray  # (n_periods,) wall time of the control law per period
    max_attitude_step: np.ndarray  # (2,) largest |Δroll|, |Δpitch| between attitude-loop samples (rad)
    min_distance_m: float  # over all pairs and all periods (3-D), full rate
    collisions_rs: int  # pair-period events below Rs
    collisions_contact: int  # pair-period events below the contact distance
    min_pair: tuple[int, int] = (-1, -1)
    wall_time_s: float = 0.0
    extra: dict = field(default_factory=dict)


LOG_FIELDS = {  # name: (per-record shape given N, M; dtype; fill)
    "t": (lambda N, M: (), np.float64, 0.0),
    "pos": (lambda N, M: (N, 3), np.float64, 0.0),
    "vel": (lambda N, M: (N, 3), np.float64, 0.0),
    "euler": (lambda N, M: (N, 3), np.float64, 0.0),
    "cmd": (lambda N, M: (N, 3), np.float64, 0.0),
    "slot": (lambda N, M: (N, 3), np.float64, np.nan),
    "target_pos": (lambda N, M: (M, 3), np.float64, 0.0),
    "target_vel": (lambda N, M: (M, 3), np.float64, 0.0),
    "track_err": (lambda N, M: (N,), np.float64, np.nan),
    "nn_dist": (lambda N, M: (N,), np.float64, 0.0),
    "phase": (lambda N, M: (), np.int32, 0),
    "limited": (lambda N, M: (N,), np.int8, 0),
}


def log_bytes(K: int, N: int, M: int) -> int:
    """Size of the in-memory log of K records."""
    return sum(K * int(np.prod(shape(N, M), dtype=np.int64)) * np.dtype(dt).itemsize for shape, dt, _ in LOG_FIELDS.values())


def alloc_log(K: int, N: int, M: int) -> SimLog:
    """An in-memory log of K records, filled as :data:`LOG_FIELDS` says."""
    arrays: dict[str, Any] = {k: np.full((K, *shape(N, M)), fill, dtype=dt) for k, (shape, dt, fill) in LOG_FIELDS.items()}
    return SimLog(**arrays)


def resolve_store(cfg, K: int, N: int, M: int) -> str:
    """``log.store`` with ``auto`` decided: in memory up to ``max_memory_mb``, else streamed to the tables."""
    if cfg.store != "auto":
        return cfg.store
    return "stream" if log_bytes(K, N, M) > cfg.max_memory_mb * 2**20 else "memory"


def make_log(cfg, K: int, N: int, M: int) -> SimLog:
    """The run's time series as arrays (``log.store`` memory or disk): numpy arrays, or ``.npy`` files
    memory-mapped from ``cfg.dir`` (each record is written through the map as the run goes; the pages are
    the kernel's to write back and drop). ``sim.stream.open_log`` also opens a streamed log."""
    store = resolve_store(cfg, K, N, M)
    if store == "stream":
        raise ValueError("log.store: stream is opened by encircle.sim.stream.open_log")
    if store == "memory":
        return alloc_log(K, N, M)
    import tempfile
    from pathlib import Path

    d = Path(cfg.dir) if cfg.dir else Path(tempfile.mkdtemp(prefix="encircle-log-"))
    d.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for k, (shape, dt, fill) in LOG_FIELDS.items():
        path = d / f"{k}.npy"
        a = np.lib.format.open_memmap(path, mode="w+", dtype=dt, shape=(K, *shape(N, M)))
        _reserve(path)
        if fill != 0:
            a[...] = fill
        arrays[k] = a
    return SimLog(**arrays, store_dir=str(d))


def _reserve(path) -> None:
    """Allocate the whole memory-mapped file now: a disk that is too small fails here with a clear
    ``OSError`` instead of a SIGBUS when a page is first written mid-run. Filesystems that cannot
    preallocate are left as they are."""
    import errno
    import os

    with open(path, "r+b") as f:
        size = os.fstat(f.fileno()).st_size
        try:
            os.posix_fallocate(f.fileno(), 0, size)
        except OSError as exc:
            if exc.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
                raise OSError(
                    exc.errno, f"cannot reserve {size / 2**20:.1f} MiB for the disk log {path}: {exc.strerror}"
                ) from None
