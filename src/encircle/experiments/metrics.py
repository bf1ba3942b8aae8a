"""The metrics of docs/design.md §5, one definition used everywhere.

* tracking error of agent i at t: horizontal distance between ``p_i(t)`` and its slot
  ``p_T(t) + ϱ_ip(t)`` (true target position);
* encirclement time: the first time after which every agent's tracking error stays below the
  threshold for the rest of the phase (``None`` if never);
* max / mean tracking error: over all agents, after the encirclement time;
* minimum distance: over all pairs and all times (3-D); collisions: pair-time events below Rs and
  below the contact distance;
* computation time: wall time of the control law for all agents in one control step (median, p99).

The parts that come from the log are reduced piece by piece (:class:`encircle.sim.reduce.MetricsReducer`),
so a run of any length is measured in bounded memory; :func:`encirclement_time` is the definition it
implements, kept for callers with a whole table.
"""

from __future__ import annotations

import numpy as np

from encircle.sim.log import SimResult
from encircle.sim.reduce import MetricsReducer


def encirclement_time(t: np.ndarray, err: np.ndarray, threshold: float) -> float | None:
    """``err (K, n)`` over one phase sampled at ``t (K,)``: first time after which all stay < threshold."""
    if len(t) == 0:
        return None
    bad = np.any(~(err < threshold), axis=1)
    if not bad.any():
        return float(t[0])
    last = int(np.nonzero(bad)[0][-1])
    if last == len(t) - 1:
        return None
    return float(t[last + 1])


def _fin(x):
    return None if x is None or not np.isfinite(x) else float(x)


def log_metrics(res: SimResult) -> dict:
    """The log's part of the metrics (:class:`~encircle.sim.reduce.MetricsReducer`): reduced while the run
    went for a streamed log, else from the log's records in pieces."""
    reduced = getattr(res.log, "reduced", None)
    red = reduced["metrics"] if reduced else MetricsReducer(res.mission).run(res.log)
    return red.result()


def localization_metrics(res: SimResult) -> dict | None:
    """Raw (per detection) and filtered (per period) horizontal localization errors per target."""
    loop = res.extra.get("perception")
    if loop is None:
        return None
    a = loop.arrays()
    warm = res.mission.scenario.metrics.localization_warmup_s
    out = {}
    for j, tid in enumerate(res.mission.target_ids):
        raw = a["raw"]
        sel = (raw[:, 2] == j) & (raw[:, 0] >= warm)
        rerr = np.hypot(raw[sel, 3] - raw[sel, 5], raw[sel, 4] - raw[sel, 6])
        ok = (a["est_t"] >= warm) & np.isfinite(a["est_pos"][:, j, 0]) if len(a["est_t"]) else np.zeros(0, bool)
        ferr = np.hypot(*(a["est_pos"][ok, j] - a["true_pos"][ok, j]).T) if ok.any() else np.zeros(0)
        sources = sorted({res.mission.ids[loop.recon[int(r)]] for r in raw[(raw[:, 2] == j), 1]}) if len(raw) else []
        herr = _heading_errors(res, a, j, warm)
        out[tid] = {
            "raw_max_m": _fin(float(rerr.max())) if len(rerr) else None,
            "raw_mean_m": _fin(float(rerr.mean())) if len(rerr) else None,
            "filtered_max_m": _fin(float(ferr.max())) if len(ferr) else None,
            "filtered_mean_m": _fin(float(ferr.mean())) if len(ferr) else None,
            "n_measurements": int(sel.sum()),
            "tracked_fraction": float(ok.mean()) if len(ok) else 0.0,
            "sources": sources,
            "heading_mean_deg": _fin(float(np.degrees(herr.mean()))) if len(herr) else None,
            "heading_max_deg": _fin(float(np.degrees(herr.max()))) if len(herr) else None,
        }
    return out


def _heading_errors(res: SimResult, a: dict, j: int, warm: float) -> np.ndarray:
    """|ψ̂ − ψ_T| (rad) per period after the warm-up: the estimated heading target j's formation turned
    by (``est_heading``) against the true trajectory's heading (the evaluator's truth)."""
    from encircle.sim.targets import TargetSet

    h = a.get("est_heading")
    if h is None or not len(a["est_t"]):
        return np.zeros(0)
    ok = (a["est_t"] >= warm) & np.isfinite(h[:, j])
    if not ok.any():
        return np.zeros(0)
    ts = TargetSet([res.mission.targets[j]])
    last = None
    out = []
    for t, psi in zip(a["est_t"][ok], h[ok, j]):
        tr = ts.at(float(t), last)
        assert tr.psi is not None  # TargetSet.at gives the headings
        last = tr.psi
        out.append(abs((psi - float(tr.psi[0]) + np.pi) % (2 * np.pi) - np.pi))
    return np.array(out)


def compute_metrics(res: SimResult) -> dict:
    """The metrics dict written to ``metrics.json``."""
    m, scn = res.mission, res.mission.scenario
    lm = log_metrics(res)
    groups = lm["groups"]
    ct = res.control_time_s * 1e3
    loc = localization_metrics(res)
    if loc is not None:
        for g in groups:
            g["localization"] = loc[g["target"]]
    extra = {}
    if loc is not None:
        extra = {"localization": loc, "perception": res.extra["perception"].summary()}
    return extra | {
        "scenario": scn.name,
        "seed": scn.seed,
        "duration_s": scn.duration_s,
        "n_agents": m.n,
        "vehicle_model": scn.vehicle.model,
        "avoidance": {
            "method": scn.avoidance.method,
            "form": scn.avoidance.form,
            "safety": scn.avoidance.safety,
            **res.extra.get("avoidance", {}),
        },
        "deadlock": {"enabled": scn.avoidance.deadlock.enabled, **res.extra.get("deadlock", {})},
        "encirclement_threshold_m": scn.metrics.encirclement_threshold_m,
        "min_distance_m": _fin(res.min_distance_m),
        "min_distance_pair": [m.ids[i] for i in res.min_pair] if res.min_pair[0] >= 0 else None,
        "collisions": res.collisions_rs,
        "contacts": res.collisions_contact,
        "encirclement_time_s": lm["encirclement_time_s"],
        "max_tracking_error_m": lm["max_tracking_error_m"],
        "mean_tracking_error_m": lm["mean_tracking_error_m"],
        "final_max_speed_mps": lm["final_max_speed_mps"],
        "final_max_tracking_error_m": lm["final_max_tracking_error_m"],
        "max_attitude_step_deg": {
            "roll": float(np.rad2deg(res.max_attitude_step[0])),
            "pitch": float(np.rad2deg(res.max_attitude_step[1])),
        },
        "max_roll_deg": lm["max_roll_deg"],
        "max_pitch_deg": lm["max_pitch_deg"],
        "limited_fraction": lm["limited_fraction"],
        "control_time_ms": {
            "median": float(np.median(ct)),
            "p99": float(np.percentile(ct, 99)),
            "max": float(ct.max()),
        },
        "wall_time_s": res.wall_time_s,
        "timing_s": res.extra.get("timing_s", {}),  # wall time of the control law, vehicle model, distance check
        "groups": groups,
    }
