"""The log written as the run goes (``log.store: stream``): every few records become one row group of the
run's ``timeseries`` / ``targets`` / ``distance`` tables (:mod:`encircle.sim.tables`, ``log.format``) and are
fed to the reducers (metrics, pair minima, figures, :mod:`encircle.sim.reduce`); only one such piece and
what the reducers keep is ever in memory. :func:`record_pieces` is also
what writes an in-memory log's tables, piece by piece, so both stores write the same rows."""

from __future__ import annotations

import queue
import shutil
import tempfile
import threading
import time
import weakref
from pathlib import Path
from typing import Any

import numpy as np

from encircle.sim.log import SimLog, alloc_log, make_log, resolve_store
from encircle.sim.mission import Mission
from encircle.sim.reduce import FigureReducer, MetricsReducer, PairMinima
from encircle.sim.tables import PIECE_ROWS, TableWriter

#: the tables that come from the time series, one row group per piece
LOG_TABLES = ("timeseries", "targets", "distance")
#: pieces of a streamed log: one being filled by the simulator while the writer thread works on another
BUFFERS = 2


class Labels:
    """The id columns' names and each agent's codes into them (built once per mission)."""

    def __init__(self, m: Mission):
        self.ids = list(m.ids)
        self.roles = sorted({str(r) for r in m.roles})
        self.role_code = np.array([self.roles.index(str(r)) for r in m.roles], np.int32)
        self.groups = [g.id for g in m.groups] + [""]
        self.group_code = np.where(m.group_of >= 0, m.group_of, len(m.groups)).astype(np.int32)
        self.targets = list(m.target_ids)


def record_pieces(L: SimLog, m: Mission, labels: Labels) -> dict[str, dict]:
    """The rows of ``timeseries`` (per record and agent), ``targets`` (per record and target) and
    ``distance`` (per record) for the records of ``L``."""
    S, N = L.pos.shape[:2]
    M = L.target_pos.shape[1]
    agent = np.tile(np.arange(N, dtype=np.int32), S)
    pos, vel, eu, cmd = (np.asarray(getattr(L, k)).reshape(-1, 3) for k in ("pos", "vel", "euler", "cmd"))
    slot = np.asarray(L.slot).reshape(-1, 3)
    ts = {
        "t_s": np.repeat(L.t, N),
        "agent": (agent, labels.ids),
        "role": (labels.role_code[agent], labels.roles),
        "group": (labels.group_code[agent], labels.groups),
        "n_m": pos[:, 0],
        "e_m": pos[:, 1],
        "d_m": pos[:, 2],
        "vn_mps": vel[:, 0],
        "ve_mps": vel[:, 1],
        "vd_mps": vel[:, 2],
        "roll_rad": eu[:, 0],
        "pitch_rad": eu[:, 1],
        "yaw_rad": eu[:, 2],
        "cmd_n_mps2": cmd[:, 0],
        "cmd_e_mps2": cmd[:, 1],
        "cmd_d_mps2": cmd[:, 2],
        "slot_n_m": slot[:, 0],
        "slot_e_m": slot[:, 1],
        "track_err_m": np.asarray(L.track_err).reshape(-1),
        "nn_dist_m": np.asarray(L.nn_dist).reshape(-1),
        "limited_flags": np.asarray(L.limited).reshape(-1),
    }
    tp, tv = np.asarray(L.target_pos), np.asarray(L.target_vel)
    tg = {
        "t_s": np.repeat(L.t, M),
        "target": (np.tile(np.arange(M, dtype=np.int32), S), labels.targets),
        "n_m": tp[:, :, 0].reshape(-1),
        "e_m": tp[:, :, 1].reshape(-1),
        "vn_mps": tv[:, :, 0].reshape(-1),
        "ve_mps": tv[:, :, 1].reshape(-1),
    }
    dist = {"t_s": np.asarray(L.t), "min_pair_distance_m": np.asarray(L.nn_dist).min(axis=1) if N > 1 else np.full(S, np.nan)}
    return {"timeseries": ts, "targets": tg, "distance": dist}


def write_log_tables(log: SimLog, m: Mission, folder: Path, fmt: str) -> list[Path]:
    """An in-memory (or memory-mapped) log's tables, written piece by piece."""
    labels = Labels(m)
    writers = {name: TableWriter(folder, name, fmt) for name in LOG_TABLES}  # type: ignore[arg-type]
    try:
        for _, piece in log.pieces():
            for name, cols in record_pieces(piece, m, labels).items():
                writers[name].write(cols)
    except BaseException:
        for w in writers.values():
            w.abort()
        raise
    return [w.close() for w in writers.values()]


def open_log(cfg, K: int, m: Mission):
    """The log of a run of K records (``log.store``): a :class:`StreamLog` for ``stream``, else
    :func:`~encircle.sim.log.make_log`'s arrays."""
    N, M = m.n, len(m.targets)
    if resolve_store(cfg, K, N, M) == "stream":
        return StreamLog(cfg, K, m)
    return make_log(cfg, K, N, M)


class StreamLog:
    """A log that lives in the run's tables (see the module docstring): ``reduced`` holds the reducers, whose
    results the metrics, ``pair_min_distance`` and the figures use; ``files`` are the tables, in
    ``store_dir`` (``log.dir``; without it a temporary folder, removed when the log is — ``write_run``
    moves the tables out). Nothing it keeps grows with the number of records.

    The simulator's thread only copies each record into a preallocated piece (one of :data:`BUFFERS`);
    a full piece goes to the writer thread, which builds its rows (:func:`record_pieces`), encodes and
    compresses them (pyarrow releases the GIL there) and feeds the reducers, piece after piece in record
    order, then hands the piece back. With every piece in use the simulator waits for one: memory stays
    bounded."""

    def __init__(self, cfg, K: int, m: Mission):
        folder = Path(cfg.dir) if cfg.dir else Path(tempfile.mkdtemp(prefix="encircle-log-"))
        folder.mkdir(parents=True, exist_ok=True)
        if not cfg.dir:  # a folder of our own: removed with this log (write_run moves the tables out first)
            weakref.finalize(self, shutil.rmtree, str(folder), True)
        self.store_dir = str(folder)
        self.m, self.K, self.fmt = m, K, cfg.format
        N = m.n
        self.B = max(1, min(K, PIECE_ROWS // max(1, N)))
        self.labels = Labels(m)
        self.writers = {name: TableWriter(folder, name, self.fmt) for name in LOG_TABLES}
        self.reduced: dict[str, Any] = {"metrics": MetricsReducer(m), "pairs": PairMinima(m)}
        if getattr(cfg, "plots", True) or getattr(cfg, "animation", True):
            self.reduced["figures"] = FigureReducer(m, K)
        self.r0 = 0  # first record in the current piece
        self.n = 0  # records written so far
        self.closed = False
        self.writer_cpu_s = 0.0  # CPU time of the writer thread (rows, encoding, reducers)
        self._error: BaseException | None = None
        self._free: queue.Queue = queue.Queue()
        self._n_buffers = min(BUFFERS, -(-K // self.B) if K else 1)  # allocated by the writer thread as it starts
        self._buf: SimLog | None = None
        self._jobs: queue.Queue = queue.Queue()
        self._thread: threading.Thread | None = threading.Thread(target=self._work, name="encircle-tables", daemon=True)
        self._thread.start()

    def _work(self) -> None:
        c0 = time.thread_time()
        try:  # the pieces (tens of MB each, their pages touched by the fill) off the simulator's thread
            for _ in range(self._n_buffers):
                self._free.put(alloc_log(self.B, self.m.n, len(self.m.targets)))
        except BaseException as exc:  # e.g. MemoryError: raised again in the simulator's thread
            self._error = exc
            self._free.put(None)
            return
        finally:
            self.writer_cpu_s += time.thread_time() - c0
        while True:
            job = self._jobs.get()
            if job is None:
                return
            r0, n, buf = job
            c0 = time.thread_time()
            if self._error is None:
                try:
                    piece = buf.slice(0, n)
                    for name, cols in record_pieces(piece, self.m, self.labels).items():
                        self.writers[name].write(cols)
                    for red in self.reduced.values():
                        red.update(r0, piece)
                except BaseException as exc:  # raised again in the simulator's thread
                    self._error = exc
            self.writer_cpu_s += time.thread_time() - c0
            self._free.put(buf)

    def _raise(self) -> None:
        if self._error is not None:
            raise self._error

    @property
    def records(self) -> int:
        return self.n

    @property
    def files(self) -> list[Path]:
        return [w.path for w in self.writers.values()]

    def write(self, r: int, **row) -> None:
        """Record r (records come in order)."""
        b = r - self.r0
        if not 0 <= b < self.B:
            raise IndexError(f"record {r}: the stream log takes records in order (next {self.r0 + self.B})")
        if self._buf is None:
            self._raise()
            self._buf = self._free.get()
            if self._buf is None:  # the writer thread could not allocate the pieces
                self._raise()
        self._buf.write(b, **row)
        self.n = max(self.n, r + 1)
        if b + 1 == self.B:
            self._flush(self.B)

    def _flush(self, n: int) -> None:
        if n <= 0 or self._buf is None:
            return
        self._raise()
        self._jobs.put((self.r0, n, self._buf))
        self._buf = None
        self.r0 += n

    def _stop(self) -> None:
        if self._thread is not None:
            self._jobs.put(None)
            self._thread.join()
            self._thread = None

    def close(self) -> None:
        if self.closed:
            return
        try:
            self._flush(self.n - self.r0)
        finally:
            self._stop()
        self._raise()
        for w in self.writers.values():
            w.close()
        self.closed = True

    def abort(self) -> None:
        self._stop()
        for w in self.writers.values():
            w.abort()
        self.closed = True
