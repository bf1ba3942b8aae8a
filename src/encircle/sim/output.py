"""Writing a run to disk: ``metrics.json``, time series CSVs (units in the column names), figures.

Everything is written into a temporary folder beside ``out_dir`` and moved into place at the end, so
a failed run leaves nothing half-written.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from encircle.sim.log import SimResult
from encircle.staging import staged_dir

#: columns of ``timeseries.csv``: one row per logged period and agent
TIMESERIES_COLUMNS = [
    "t_s",
    "agent",
    "role",
    "group",
    "n_m",
    "e_m",
    "d_m",
    "vn_mps",
    "ve_mps",
    "vd_mps",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "cmd_n_mps2",
    "cmd_e_mps2",
    "cmd_d_mps2",
    "slot_n_m",
    "slot_e_m",
    "track_err_m",
    "nn_dist_m",
    "limited_flags",
]


def _write_agent_rows(res: SimResult, path: Path) -> None:
    """``timeseries.csv``: per logged period and agent, the state, attitude, command, slot, tracking
    error, nearest distance and limit flags."""
    log, m = res.log, res.mission
    K, N = log.pos.shape[:2]
    group_name = np.array([m.groups[g].id if g >= 0 else "" for g in m.group_of])
    t = np.repeat(log.t, N)
    agent = np.tile(np.array(m.ids), K)
    role = np.tile(m.roles, K)
    grp = np.tile(group_name, K)
    num = np.column_stack(
        [
            log.pos.reshape(-1, 3),
            log.vel.reshape(-1, 3),
            log.euler.reshape(-1, 3),
            log.cmd.reshape(-1, 3),
            log.slot.reshape(-1, 3)[:, :2],
            log.track_err.reshape(-1),
            log.nn_dist.reshape(-1),
        ]
    )
    lim = log.limited.reshape(-1)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TIMESERIES_COLUMNS)
        for r in range(len(t)):
            w.writerow([f"{t[r]:.3f}", agent[r], role[r], grp[r], *(f"{x:.6g}" for x in num[r]), int(lim[r])])


def write_timeseries(res: SimResult, folder: Path) -> list[Path]:
    """The run's tables: ``timeseries.csv`` (agents), ``targets.csv``, ``distance.csv`` (closest pair per
    period) and ``pair_min_distance.csv``."""
    log, m = res.log, res.mission
    K, N = log.pos.shape[:2]
    p1 = folder / "timeseries.csv"
    _write_agent_rows(res, p1)
    p2 = folder / "targets.csv"
    with p2.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "target", "n_m", "e_m", "vn_mps", "ve_mps"])
        for k in range(K):
            for j, tid in enumerate(m.target_ids):
                tp, tv = log.target_pos[k, j], log.target_vel[k, j]
                w.writerow([f"{log.t[k]:.3f}", tid, f"{tp[0]:.6g}", f"{tp[1]:.6g}", f"{tv[0]:.6g}", f"{tv[1]:.6g}"])
    p3 = folder / "distance.csv"
    with p3.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "min_pair_distance_m"])
        mins = log.nn_dist.min(axis=1) if N > 1 else np.full(K, np.nan)
        for k in range(K):
            w.writerow([f"{log.t[k]:.3f}", f"{mins[k]:.6g}"])
    p4 = folder / "pair_min_distance.csv"
    write_pair_minima(res, p4)
    return [p1, p2, p3, p4]


def write_pair_minima(res: SimResult, path: Path, radius: float | None = None) -> None:
    """Per pair of quadrotors that ever came within ``radius`` (default 2 Rc): the minimum 3-D distance
    and when it happened (pairs found with a k-d tree per logged period, not all N² pairs)."""
    from scipy.spatial import cKDTree

    log, m = res.log, res.mission
    radius = radius or 2 * m.scenario.max_Rc_m
    best: dict[tuple[int, int], tuple[float, float]] = {}
    for k in range(len(log.t)):
        P = log.pos[k]
        pairs = cKDTree(P).query_pairs(radius, output_type="ndarray")
        if len(pairs) == 0:
            continue
        d = np.linalg.norm(P[pairs[:, 0]] - P[pairs[:, 1]], axis=1)
        for (i, j), dd in zip(pairs, d):
            key = (int(i), int(j))
            if key not in best or dd < best[key][0]:
                best[key] = (float(dd), float(log.t[k]))
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["agent_a", "agent_b", "min_distance_m", "t_s"])
        for (i, j), (dd, t) in sorted(best.items(), key=lambda kv: kv[1][0]):
            w.writerow([m.ids[i], m.ids[j], f"{dd:.4f}", f"{t:.3f}"])


def write_perception_csv(res: SimResult, folder: Path) -> list[Path]:
    """``detections.csv`` (raw localizations) and ``estimates.csv`` (filtered target states)."""
    loop = res.extra["perception"]
    a = loop.arrays()
    m = res.mission
    p1 = folder / "detections.csv"
    with p1.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "source", "target", "est_n_m", "est_e_m", "true_n_m", "true_e_m", "error_m"])
        for r in a["raw"]:
            err = np.hypot(r[3] - r[5], r[4] - r[6])
            w.writerow(
                [
                    f"{r[0]:.3f}",
                    m.ids[loop.recon[int(r[1])]],
                    m.target_ids[int(r[2])],
                    *(f"{x:.4f}" for x in r[3:7]),
                    f"{err:.4f}",
                ]
            )
    p2 = folder / "estimates.csv"
    with p2.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "target", "est_n_m", "est_e_m", "est_vn_mps", "est_ve_mps", "true_n_m", "true_e_m", "error_m"])
        for k, t in enumerate(a["est_t"]):
            for j, tid in enumerate(m.target_ids):
                ep, ev, tp = a["est_pos"][k, j], a["est_vel"][k, j], a["true_pos"][k, j]
                err = np.hypot(*(ep - tp))
                w.writerow([f"{t:.3f}", tid, *(f"{x:.4f}" for x in (*ep, *ev, *tp, err))])
    return [p1, p2]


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
        if plots:
            from encircle.viz.plots import write_figures

            write_figures(res, tmp)
            if "perception" in res.extra:
                from encircle.viz.perception_plots import write_perception_figures

                write_perception_figures(res, tmp)
        if animation:
            from encircle.viz.animate import write_animation

            write_animation(res, tmp / "animation.gif", progress=progress)
    return sorted(out_dir.iterdir())
