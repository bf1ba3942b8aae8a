"""Writing a run to disk: ``metrics.json``, the tables (Parquet or CSV, ``log.format``; units in the
column names; :mod:`encircle.sim.tables`), figures.

Everything is written into a temporary folder beside ``out_dir`` and moved into place at the end, so
a failed run leaves nothing half-written.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any, cast

import numpy as np

from encircle.sim.log import SimResult
from encircle.sim.reduce import MAX_POINTS, PER_AGENT_MAX, FigureReducer, PairMinima
from encircle.sim.stream import write_log_tables
from encircle.sim.tables import Format, columns, write_table
from encircle.staging import staged_dir

#: columns of ``timeseries``: one row per logged period and agent
TIMESERIES_COLUMNS = columns("timeseries")


def _fmt(res: SimResult) -> Format:
    return res.mission.scenario.log.format


def write_timeseries(res: SimResult, folder: Path) -> list[Path]:
    """The run's tables in ``log.format``: ``timeseries`` (per logged period and agent: state, attitude,
    command, slot, tracking error, nearest distance, limit flags), ``targets``, ``distance`` (closest
    pair per period) and ``pair_min_distance``. A streamed log's tables were written while the run went
    and are moved here."""
    log, m, fmt = res.log, res.mission, _fmt(res)
    reduced = getattr(log, "reduced", None)
    if reduced is not None:
        out = []
        for p in cast(Any, log).files:  # a StreamLog
            dst = Path(folder) / p.name
            shutil.move(str(p), dst)
            out.append(dst)
        pairs = reduced["pairs"]
    else:
        out = write_log_tables(log, m, Path(folder), fmt)
        pairs = PairMinima(m).run(log)
    out.append(write_table(folder, "pair_min_distance", fmt, pairs.table()))
    return out


def write_pair_minima(res: SimResult, path: Path, radius: float | None = None) -> None:
    """``pair_min_distance`` (format from the file name's suffix) for pairs that came within ``radius``
    (default 2 Rc): the minimum 3-D distance and when."""
    path = Path(path)
    fmt: Format = "parquet" if path.suffix == ".parquet" else "csv"
    write_table(path.parent, "pair_min_distance", fmt, PairMinima(res.mission, radius).run(res.log).table())


def write_perception_csv(res: SimResult, folder: Path) -> list[Path]:
    """``detections`` (raw localizations) and ``estimates`` (filtered target states), in ``log.format``."""
    loop = res.extra["perception"]
    a = loop.arrays()
    m, fmt = res.mission, _fmt(res)
    raw = a["raw"]
    det = {
        "t_s": raw[:, 0],
        "source": (np.asarray([loop.recon[int(i)] for i in raw[:, 1]], np.int64), m.ids),
        "target": (raw[:, 2].astype(np.int64), m.target_ids),
        "est_n_m": raw[:, 3],
        "est_e_m": raw[:, 4],
        "true_n_m": raw[:, 5],
        "true_e_m": raw[:, 6],
        "error_m": np.hypot(raw[:, 3] - raw[:, 5], raw[:, 4] - raw[:, 6]),
    }
    et = np.asarray(a["est_t"], dtype=float)
    M = len(m.target_ids)
    K = len(et)
    ep = np.asarray(a["est_pos"]).reshape(K, M, 2)
    ev = np.asarray(a["est_vel"]).reshape(K, M, 2)
    tp = np.asarray(a["true_pos"]).reshape(K, M, 2)
    est = {
        "t_s": np.repeat(et, M),
        "target": (np.tile(np.arange(M), K), m.target_ids),
        "est_n_m": ep[:, :, 0].reshape(-1),
        "est_e_m": ep[:, :, 1].reshape(-1),
        "est_vn_mps": ev[:, :, 0].reshape(-1),
        "est_ve_mps": ev[:, :, 1].reshape(-1),
        "true_n_m": tp[:, :, 0].reshape(-1),
        "true_e_m": tp[:, :, 1].reshape(-1),
        "error_m": np.hypot(ep[:, :, 0] - tp[:, :, 0], ep[:, :, 1] - tp[:, :, 1]).reshape(-1),
    }
    return [write_table(folder, "detections", fmt, det), write_table(folder, "estimates", fmt, est)]


def figure_data(res: SimResult):
    """What the figures draw (:class:`~encircle.sim.reduce.FigureData`): reduced while a streamed run went,
    else from the log in pieces."""
    reduced = getattr(res.log, "reduced", None)
    if reduced is not None:
        if "figures" not in reduced:
            raise ValueError("the figures of a streamed run need log.plots or log.animation on while it runs")
        return reduced["figures"].result()
    return FigureReducer(res.mission, res.log.records).run(res.log)


def per_agent_figures(res: SimResult) -> bool:
    """The paper's figures (every agent drawn) for small runs held whole; aggregated figures otherwise."""
    return getattr(res.log, "reduced", None) is None and res.mission.n <= PER_AGENT_MAX and res.log.records <= MAX_POINTS


def write_run(
    res: SimResult, metrics: dict, out_dir: Path, plots: bool = True, animation: bool = True, progress=None
) -> list[Path]:
    """Write everything for one run into ``out_dir`` atomically; returns the written paths."""
    out_dir = Path(out_dir)
    with staged_dir(out_dir) as tmp:
        (tmp / "metrics.json").write_text(json.dumps(metrics, indent=2))
        (tmp / "scenario.json").write_text(res.mission.scenario.model_dump_json(indent=2))
        write_timeseries(res, tmp)
        if "perception" in res.extra:
            write_perception_csv(res, tmp)
        per_agent = per_agent_figures(res)
        data = None if per_agent or not (plots or animation) else figure_data(res)
        if plots:
            if per_agent:
                from encircle.viz.plots import write_figures

                write_figures(res, tmp)
            else:
                from encircle.viz.scale import write_scale_figures

                assert data is not None
                write_scale_figures(res, data, tmp)
            if "perception" in res.extra:
                from encircle.viz.perception_plots import write_perception_figures

                write_perception_figures(res, tmp)
        if animation:
            if per_agent:
                from encircle.viz.animate import write_animation

                write_animation(res, tmp / "animation.gif", progress=progress)
            else:
                from encircle.viz.scale import write_scale_animation

                assert data is not None
                write_scale_animation(res, data, tmp / "animation.gif", progress=progress)
    return sorted(out_dir.iterdir())
