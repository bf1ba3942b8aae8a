"""Paired Monte Carlo comparison of methods (Table 4, Fig. 9).

K trials per method, *paired*: trial k uses the same scenario, target trajectories and noise seeds for
every method. Trial 0 is the scenario as written; trial k ≥ 1 re-seeds every ``smooth_random`` target
(a different path, as the paper's "five more groups") and the noise (scenario seed + 1000 k). Runs go
to a local process pool; the control law is timed inside each run (same process, same code path for
every method). Statistics: two-sided Wilcoxon signed-rank test of each baseline against ``proposed``.
"""

from __future__ import annotations

import copy
import csv
import json
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Callable

import numpy as np
import yaml
from scipy.stats import wilcoxon

from encircle.config.scenario import apply_overrides, load_scenario_dict, resolve_scenario_path

METRICS = [
    ("encirclement_time_s", "encirclement time (s)"),
    ("min_distance_m", "min distance (m)"),
    ("max_tracking_error_m", "max tracking error (m)"),
    ("mean_tracking_error_m", "mean tracking error (m)"),
    ("collisions", "collisions"),
    ("control_ms", "computation time (ms, median)"),
]
TESTED = ["encirclement_time_s", "max_tracking_error_m", "min_distance_m", "control_ms"]


def trial_dict(base: dict, k: int) -> dict:
    d = copy.deepcopy(base)
    if k == 0:
        return d
    d["seed"] = int(d.get("seed", 0)) + 1000 * k
    for t in d.get("targets", []):
        tr = t.get("trajectory", {})
        if tr.get("type") == "smooth_random":
            tr["seed"] = int(tr.get("seed", 0)) + 7919 * k
    return d


def _run(args):
    base, method, k, keep_log = args
    from encircle.experiments.metrics import compute_metrics
    from encircle.sim.runner import simulate

    d = trial_dict(base, k)
    d["method"] = method
    scn = load_scenario_dict(d, f"{d.get('name')}[trial {k}, {method}]")
    res = simulate(scn)
    m = compute_metrics(res)
    row = {
        "method": method, "trial": k,
        "encirclement_time_s": m["encirclement_time_s"], "min_distance_m": m["min_distance_m"],
        "max_tracking_error_m": m["max_tracking_error_m"], "mean_tracking_error_m": m["mean_tracking_error_m"],
        "collisions": m["collisions"], "control_ms": m["control_time_ms"]["median"],
    }
    log = None
    if keep_log:
        L = res.log
        log = {"t": L.t, "pos": L.pos, "vel": L.vel, "track_err": L.track_err, "nn_dist": L.nn_dist, "target_pos": L.target_pos,
               "group_of": res.mission.group_of, "ids": res.mission.ids, "Rs": scn.avoidance.Rs_m}
    return row, log


def _mean_std(vals):
    v = np.array([x for x in vals if x is not None], dtype=float)
    if len(v) == 0:
        return None, None, 0
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0, len(v)


def compare(
    scenario: str,
    methods: list[str],
    trials: int,
    out_dir: Path,
    workers: int | None = None,
    overrides: dict | None = None,
    progress: Callable[[int, int], None] | None = None,
    executor=None,
    ray_address: str | None = None,
) -> dict:
    """Paired trials of every method (trial k has the same seed for all methods) in a local process pool
    (or ``executor``), or on the Ray cluster at ``ray_address``; tables, statistics and Fig. 9."""
    path = resolve_scenario_path(scenario)
    base = yaml.safe_load(path.read_text())
    if overrides:
        base = apply_overrides(base, overrides)
    load_scenario_dict(base, str(path))  # validate once up front
    for mth in methods:
        load_scenario_dict({**base, "method": mth}, f"--methods {mth}")
    jobs = [(base, m, k, k == 0) for m in methods for k in range(trials)]
    rows, logs = [], {}
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    if ray_address is not None and executor is None:
        from encircle.experiments.sweep import run_jobs

        results = run_jobs(jobs, workers, ray_address, progress, fn=_run)
    else:
        results = []
        own = executor is None
        ex = executor or ProcessPoolExecutor(max_workers=workers)
        try:
            futs = [ex.submit(_run, j) for j in jobs]
            for n, f in enumerate(as_completed(futs), 1):
                results.append(f.result())
                if progress:
                    progress(n, len(jobs))
        finally:
            if own:
                ex.shutdown()
    for row, log in results:
        rows.append(row)
        if log is not None:
            logs[row["method"]] = log
    rows.sort(key=lambda r: (methods.index(r["method"]), r["trial"]))
    return write_comparison(rows, logs, methods, trials, Path(out_dir), base.get("name", path.stem))


def statistics(rows: list[dict], methods: list[str]) -> dict:
    by = {(r["method"], r["trial"]): r for r in rows}
    trials = sorted({r["trial"] for r in rows})
    out = {}
    if "proposed" not in methods:
        return out
    for m in methods:
        if m == "proposed":
            continue
        out[m] = {}
        for key in TESTED:
            a, b = [], []
            for k in trials:
                x, y = by[("proposed", k)][key], by[(m, k)][key]
                if x is not None and y is not None:
                    a.append(x)
                    b.append(y)
            entry = {"n_pairs": len(a)}
            if len(a) >= 2 and np.any(np.array(a) != np.array(b)):
                res = wilcoxon(a, b, alternative="two-sided")
                entry["p_value"] = float(res.pvalue)
                entry["statistic"] = float(res.statistic)
            else:
                entry["p_value"] = None
            entry["median_difference"] = float(np.median(np.array(b) - np.array(a))) if a else None
            out[m][key] = entry
    return out


def write_comparison(rows, logs, methods, trials, out_dir: Path, name: str) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    with (out_dir / "trials.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)
    summary = {}
    for m in methods:
        rs = [r for r in rows if r["method"] == m]
        summary[m] = {}
        for key, _ in METRICS:
            mean, std, n = _mean_std([r[key] for r in rs])
            summary[m][key] = {"mean": mean, "std": std, "n": n}
        summary[m]["encircled_trials"] = sum(r["encirclement_time_s"] is not None for r in rs)
    with (out_dir / "comparison.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "trials", "encircled"] + [f"{k}_{s}" for k, _ in METRICS for s in ("mean", "std")])
        for m in methods:
            w.writerow([m, trials, summary[m]["encircled_trials"]] + [summary[m][k][s] for k, _ in METRICS for s in ("mean", "std")])
    md = [f"# {name}: {trials} paired trials per method", "",
          "| method | encircled | " + " | ".join(lbl for _, lbl in METRICS) + " |", "|---|---|" + "---|" * len(METRICS)]
    for m in methods:
        cells = []
        for k, _ in METRICS:
            e = summary[m][k]
            cells.append("—" if e["mean"] is None else f"{e['mean']:.4g} ± {e['std']:.2g}")
        md.append(f"| {m} | {summary[m]['encircled_trials']}/{trials} | " + " | ".join(cells) + " |")
    stats = statistics(rows, methods)
    if stats:
        md += ["", "Wilcoxon signed-rank (two-sided) p-values against `proposed`:", "",
               "| method | " + " | ".join(TESTED) + " |", "|---|" + "---|" * len(TESTED)]
        for m, st in stats.items():
            md.append(f"| {m} | " + " | ".join("—" if st[k]["p_value"] is None else f"{st[k]['p_value']:.3g} (n={st[k]['n_pairs']})" for k in TESTED) + " |")
    (out_dir / "comparison.md").write_text("\n".join(md) + "\n")
    (out_dir / "stats.json").write_text(json.dumps({"n_trials": trials, "tests": stats, "summary": summary}, indent=2))
    if logs:
        plot_fig9(logs, methods, out_dir / "fig9.png")
    return {"summary": summary, "stats": stats, "rows": rows}


def plot_fig9(logs: dict, methods: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ms = [m for m in methods if m in logs]
    fig, axes = plt.subplots(len(ms), 4, figsize=(16, 3.0 * len(ms)), squeeze=False)
    for r, m in enumerate(ms):
        L = logs[m]
        ax = axes[r]
        for i in range(L["pos"].shape[1]):
            ax[0].plot(L["pos"][:, i, 1], L["pos"][:, i, 0], lw=1)
            ax[1].plot(L["t"], np.linalg.norm(L["vel"][:, i, :2], axis=1), lw=0.8)
            ax[2].plot(L["t"], L["track_err"][:, i], lw=0.8)
            ax[3].plot(L["t"], L["nn_dist"][:, i], lw=0.8)
        for j in range(L["target_pos"].shape[1]):
            ax[0].plot(L["target_pos"][:, j, 1], L["target_pos"][:, j, 0], "k--", lw=1)
        ax[3].axhline(L["Rs"], color="r", ls="--", lw=0.8)
        ax[0].set_aspect("equal", adjustable="datalim")
        ax[0].set_ylabel(f"{m}\nnorth (m)")
        ax[1].set_ylabel("speed (m/s)")
        ax[2].set_ylabel("tracking error (m)")
        ax[2].set_ylim(0, 3)
        ax[3].set_ylabel("distance to nearest (m)")
        ax[3].set_ylim(0, 5)
        for a in ax:
            a.grid(alpha=0.3)
    for a, lbl in zip(axes[-1], ["east (m)", "t (s)", "t (s)", "t (s)"]):
        a.set_xlabel(lbl)
    fig.suptitle("Fig. 9: trajectories, speeds, tracking error and distance between adjacent quadrotors (trial 1)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
