"""A run's tables on disk: their columns, a writer that appends them piece by piece, and the one reader.

Every table of a run folder (``timeseries``, ``targets``, ``distance``, ``pair_min_distance``,
``detections``, ``estimates``) is written in the scenario's ``log.format``:

* ``parquet`` (default): ``NAME.parquet``, zstd-compressed, one row group per piece written (the
  simulator appends a piece every few logged periods while it runs, so no table is ever held whole).
  In ``timeseries`` and ``targets`` (the tables that grow with agents × periods) the numbers are float32
  on a fixed grid of 2⁻¹² (≈ 0.24 mm, mm/s, mm/s²; angles 2⁻¹⁶ rad ≈ 0.0009°), far below the simulated
  sensor noise (2 cm), which lets zstd compress the low bits away; times and the other tables' numbers
  are float64; ids are dictionary-encoded strings; ``limited_flags`` is int8.
* ``csv``: ``NAME.csv`` with the same columns (units in the names), numbers as text (``%.6g``; times
  ``%.3f``), for small runs and for tools that only read text.

:func:`table_path` finds a table in either format, :func:`read_table` reads it whole (or some of its
columns) and :func:`iter_table` in pieces of bounded size, always as numpy arrays: float64 numbers,
ids as ``str`` objects, ``limited_flags`` as integers. The web replay, ``encircle replay DIR`` and the
tests read run folders through them.
"""

from __future__ import annotations

import csv
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

Format = Literal["parquet", "csv"]
FORMATS: tuple[str, ...] = ("parquet", "csv")
ZSTD_LEVEL = 3
LENGTH_STEP = 2.0**-12  # m, m/s, m/s²: the grid of the float32 columns in Parquet
ANGLE_STEP = 2.0**-16  # rad
PIECE_ROWS = 2**19  # rows per piece the simulator hands over, and per piece iter_table yields


@dataclass(frozen=True)
class Column:
    name: str
    kind: Literal["time", "id", "num", "f64", "flags", "int"]
    step: float = LENGTH_STEP  # num: Parquet grid (0: plain float32); f64: float64 as computed
    fmt: str = "{:.6g}"  # CSV text of a number


def _num(name: str, step: float = LENGTH_STEP, fmt: str = "{:.6g}") -> Column:
    return Column(name, "num", step, fmt)


def _f64(name: str, fmt: str = "{:.4f}") -> Column:
    return Column(name, "f64", 0.0, fmt)


def _time(name: str = "t_s") -> Column:
    return Column(name, "time", 0.0, "{:.3f}")


def _id(name: str) -> Column:
    return Column(name, "id", 0.0, "{}")


#: the tables of a run folder and their columns, in order
TABLES: dict[str, list[Column]] = {
    "timeseries": [
        _time(),
        _id("agent"),
        _id("role"),
        _id("group"),
        *(_num(c) for c in ("n_m", "e_m", "d_m", "vn_mps", "ve_mps", "vd_mps")),
        *(_num(c, ANGLE_STEP) for c in ("roll_rad", "pitch_rad", "yaw_rad")),
        *(_num(c) for c in ("cmd_n_mps2", "cmd_e_mps2", "cmd_d_mps2", "slot_n_m", "slot_e_m", "track_err_m", "nn_dist_m")),
        Column("limited_flags", "flags", 0.0, "{:d}"),
    ],
    "targets": [_time(), _id("target"), *(_num(c) for c in ("n_m", "e_m", "vn_mps", "ve_mps"))],
    "distance": [_time(), _f64("min_pair_distance_m", "{:.6g}")],
    "pair_min_distance": [_id("agent_a"), _id("agent_b"), _f64("min_distance_m"), _time()],
    "detections": [
        _time(),
        _id("source"),
        _id("target"),
        *(_f64(c) for c in ("est_n_m", "est_e_m", "true_n_m", "true_e_m", "error_m")),
    ],
    "estimates": [
        _time(),
        _id("target"),
        *(_f64(c) for c in ("est_n_m", "est_e_m", "est_vn_mps", "est_ve_mps", "true_n_m", "true_e_m", "error_m")),
    ],
}


def columns(table: str) -> list[str]:
    return [c.name for c in TABLES[table]]


def table_path(folder: str | Path, table: str) -> Path | None:
    """``folder/TABLE.parquet`` or ``folder/TABLE.csv``, whichever exists (Parquet first); None if neither."""
    for ext in FORMATS:
        p = Path(folder) / f"{table}.{ext}"
        if p.is_file():
            return p
    return None


def _schema(cols: list[Column]):
    import pyarrow as pa

    types = {"time": pa.float64(), "id": pa.dictionary(pa.int32(), pa.string()), "num": pa.float32(), "f64": pa.float64()}
    types["flags"] = pa.int8()
    types["int"] = pa.int64()
    return pa.schema([(c.name, types[c.kind]) for c in cols])


def _on_grid(x: np.ndarray, step: float) -> np.ndarray:
    """``round(x / step) · step`` as float32 (``step`` a power of two: ``x · (1/step)`` is ``x / step``
    to the bit), in one scratch array."""
    x = np.asarray(x, dtype=np.float64)
    if step > 0:
        exact = np.log2(step).is_integer()
        if exact and x.ndim == 1 and len(x) >= 4096:
            try:
                from encircle.kernels.outputs import grid_f32
            except ImportError:  # pragma: no cover - numba not installed
                pass
            else:
                return grid_f32(x, 1.0 / step, step)  # one pass (the writer thread's work per record)
        with np.errstate(invalid="ignore", over="ignore"):
            y = np.multiply(x, 1.0 / step) if exact else np.divide(x, step)
            np.rint(y, out=y)
            y *= step
        x = y
    with np.errstate(over="ignore"):
        return x.astype(np.float32)


class TableWriter:
    """Appends pieces of one table to ``folder/TABLE.FORMAT`` (Parquet: one row group per piece).

    A piece is ``{column: array}`` of equal lengths; an ``id`` column is either an array of strings or
    ``(codes, names)`` with integer codes into the list ``names`` (cheap for the per-agent columns)."""

    def __init__(self, folder: str | Path, table: str, fmt: Format = "parquet"):
        if fmt not in FORMATS:
            raise ValueError(f"log.format: {fmt!r} is not one of {', '.join(FORMATS)}")
        self.cols = TABLES[table]
        self.fmt = fmt
        self.path = Path(folder) / f"{table}.{fmt}"
        self.rows = 0
        self._fh: Any = None
        self._pq: Any = None
        self._dicts: dict[int, Any] = {}
        if fmt == "csv":
            self._fh = self.path.open("w", newline="", encoding="utf-8")
            self._csv = csv.writer(self._fh)
            self._csv.writerow([c.name for c in self.cols])
        else:
            import pyarrow.parquet as pq

            self._schema = _schema(self.cols)
            self._pq = pq.ParquetWriter(
                self.path,
                self._schema,
                compression="zstd",
                compression_level=ZSTD_LEVEL,
                use_dictionary=[c.name for c in self.cols if c.kind == "id"],  # times, flags: plain + zstd, as small
                use_byte_stream_split=[c.name for c in self.cols if c.kind == "num"] or False,
                # min/max of the time column only (what a reader skips row groups by); those of every
                # column cost a quarter of the timeseries' encoding (10,000 agents: 3.1 → 2.3 ms per record)
                write_statistics=[c.name for c in self.cols if c.kind == "time"] or False,
            )

    def write(self, piece: dict[str, Any]) -> None:
        if self.fmt == "csv":
            self._write_csv(piece)
        else:
            self._write_parquet(piece)

    def _ids_as_text(self, v) -> np.ndarray:
        if isinstance(v, tuple):
            codes, names = v
            return np.asarray(names, dtype=object)[np.asarray(codes)]
        return np.asarray(v, dtype=object)

    def _write_csv(self, piece: dict[str, Any]) -> None:
        cols = []
        for c in self.cols:
            v = piece[c.name]
            if c.kind == "id":
                cols.append(self._ids_as_text(v))
            elif c.kind in ("flags", "int"):
                cols.append(np.asarray(v).astype(np.int64).tolist())
            else:
                cols.append(np.asarray(v, dtype=np.float64).tolist())
        n = len(cols[0]) if cols else 0
        fmts = [c.fmt for c in self.cols]
        w = self._csv.writerow
        for r in range(n):
            w([f.format(col[r]) for f, col in zip(fmts, cols)])
        self.rows += n

    def _write_parquet(self, piece: dict[str, Any]) -> None:
        tb = self.table(piece)
        if tb is not None:
            self.write_arrow(tb)

    def table(self, piece: dict[str, Any]):
        """A piece as the Arrow table of one row group (Parquet; None when empty). It holds copies: the
        piece's arrays may be reused as soon as this returns."""
        import pyarrow as pa

        arrays = []
        for c in self.cols:
            v = piece[c.name]
            if c.kind == "id":
                if isinstance(v, tuple):
                    codes, names = v
                    key = id(names)
                    if key not in self._dicts:
                        self._dicts[key] = (names, pa.array([str(s) for s in names], pa.string()))
                    arrays.append(pa.DictionaryArray.from_arrays(pa.array(np.array(codes, np.int32)), self._dicts[key][1]))
                else:
                    arrays.append(pa.array([str(s) for s in v], pa.string()).dictionary_encode())
            elif c.kind in ("time", "f64"):
                arrays.append(pa.array(np.array(v, dtype=np.float64)))
            elif c.kind == "flags":
                arrays.append(pa.array(np.asarray(v).astype(np.int8)))
            elif c.kind == "int":
                arrays.append(pa.array(np.asarray(v).astype(np.int64)))
            else:
                arrays.append(pa.array(_on_grid(v, c.step)))
        if not arrays or len(arrays[0]) == 0:
            return None
        return pa.Table.from_arrays(arrays, schema=self._schema)

    def write_arrow(self, tb) -> None:
        """Append a table from :meth:`table` as one row group (releases the GIL while it encodes)."""
        self._pq.write_table(tb, row_group_size=len(tb))
        self.rows += len(tb)

    def close(self) -> Path:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if self._pq is not None:
            self._pq.close()
            self._pq = None
        return self.path

    def abort(self) -> None:
        """Close and remove the file (a failed run)."""
        try:
            self.close()
        finally:
            self.path.unlink(missing_ok=True)


def write_table(folder: str | Path, table: str, fmt: Format, piece: dict[str, Any]) -> Path:
    """A whole (small) table in one piece."""
    w = TableWriter(folder, table, fmt)
    try:
        w.write(piece)
    except BaseException:
        w.abort()
        raise
    return w.close()


# ------------------------------------------------------------------------------------------- reading
def _kinds(table: str | None) -> dict[str, str]:
    return {c.name: c.kind for c in TABLES.get(table or "", [])}


def _to_numpy(batch, kinds: dict[str, str]) -> dict[str, np.ndarray]:
    import pyarrow as pa
    import pyarrow.compute as pc

    out: dict[str, np.ndarray] = {}
    for name, col in zip(batch.schema.names, batch.columns):
        if isinstance(col, pa.ChunkedArray):
            col = col.combine_chunks()
        t = col.type
        if pa.types.is_dictionary(t):
            col = col.dictionary_decode()
            t = col.type
        if pa.types.is_string(t) or pa.types.is_large_string(t) or kinds.get(name) == "id":
            out[name] = np.asarray(col.cast(pa.string()).to_pylist(), dtype=object)
        elif pa.types.is_integer(t):
            out[name] = col.fill_null(0).to_numpy()
        elif pa.types.is_null(t):
            out[name] = np.full(len(col), np.nan)
        else:
            out[name] = pc.cast(col, pa.float64()).to_numpy(zero_copy_only=False)
    return out


def _csv_options(path: Path, table: str | None, columns: list[str] | None):
    import pyarrow as pa
    import pyarrow.csv as pcsv

    kinds = _kinds(table)
    types: dict[str, Any] = {}
    for name, kind in kinds.items():
        types[name] = pa.string() if kind == "id" else pa.int64() if kind in ("flags", "int") else pa.float64()
    conv = pcsv.ConvertOptions(
        column_types=types,
        include_columns=columns,
        null_values=["", "nan", "NaN", "-nan"],
        strings_can_be_null=False,
    )
    return pcsv.ReadOptions(block_size=1 << 24), conv


def _missing(path: Path, table: str | None, columns: list[str] | None, have: list[str]) -> None:
    if columns:
        lack = [c for c in columns if c not in have]
        if lack:
            raise ValueError(f"{path}: no column {', '.join(lack)} (has {', '.join(have)})")


def _resolve(path_or_folder: str | Path, table: str | None) -> tuple[Path, str | None]:
    p = Path(path_or_folder)
    if p.is_dir():
        if table is None:
            raise ValueError(f"{p}: a folder; name the table to read")
        found = table_path(p, table)
        if found is None:
            raise ValueError(f"{p}: no {table}.parquet or {table}.csv (not a run folder?)")
        return found, table
    if not p.is_file():
        raise ValueError(f"{p}: no such file")
    return p, table or p.stem


def read_table(path_or_folder: str | Path, table: str | None = None, columns: list[str] | None = None) -> dict[str, np.ndarray]:
    """A table as ``{column: numpy array}``: a file (``.parquet`` or ``.csv``) or ``folder`` + ``table`` name.
    Raises ``ValueError`` naming the file when it is missing or lacks a column."""
    path, table = _resolve(path_or_folder, table)
    kinds = _kinds(table)
    try:
        if path.suffix == ".parquet":
            import pyarrow.parquet as pq

            have = pq.read_schema(path).names
            _missing(path, table, columns, have)
            tb = pq.read_table(path, columns=columns)
        else:
            import pyarrow.csv as pcsv

            ro, co = _csv_options(path, table, columns)
            tb = pcsv.read_csv(path, read_options=ro, convert_options=co)
    except (OSError, ValueError, KeyError) as exc:  # pyarrow's errors are ValueError / KeyError / OSError
        if isinstance(exc, ValueError) and str(exc).startswith(str(path)):
            raise
        raise ValueError(f"{path}: cannot read the table ({str(exc).strip(chr(34))})") from None
    return _to_numpy(tb, kinds)


def iter_table(
    path_or_folder: str | Path, table: str | None = None, columns: list[str] | None = None, rows: int = PIECE_ROWS
) -> Iterator[dict[str, np.ndarray]]:
    """The table in pieces of at most about ``rows`` rows (Parquet: whole row groups), as :func:`read_table`."""
    path, table = _resolve(path_or_folder, table)
    kinds = _kinds(table)
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        f = pq.ParquetFile(path)
        _missing(path, table, columns, f.schema_arrow.names)
        for rg in range(f.num_row_groups):
            yield _to_numpy(f.read_row_group(rg, columns=columns), kinds)
        return
    import pyarrow.csv as pcsv

    ro, co = _csv_options(path, table, columns)
    for batch in pcsv.open_csv(path, read_options=ro, convert_options=co):
        if batch.num_rows:
            yield _to_numpy(batch, kinds)


def table_rows(path: str | Path) -> int:
    """Rows of a Parquet table from its footer (CSV: counted)."""
    p = Path(path)
    if p.suffix == ".parquet":
        import pyarrow.parquet as pq

        return pq.ParquetFile(p).metadata.num_rows
    with p.open("rb") as fh:
        return max(0, sum(1 for _ in fh) - 1)
