"""Paired Monte Carlo comparison of methods (Table 4, Fig. 9).

K trials per method, *paired*: trial k uses the same scenario, target trajectories and noise seeds for
every method (:func:`~encircle.experiments.trials.trial_dict`). Trials run through
:func:`~encircle.experiments.trials.run_jobs`: a local process pool, or Ray tasks on a cluster; the
control law is timed inside each run (same process, same code path for every method). Statistics:
two-sided Wilcoxon signed-rank test of each baseline against ``proposed``.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.stats import wilcoxon

from encircle.config.scenario import apply_overrides, load_scenario_dict, resolve_scenario_path
from encircle.experiments.trials import METRICS, mean_std, plot_trial_logs, run_jobs, run_trial, trial_dict

__all__ = [
    "METRICS",
    "STRESS_METRICS",
    "TESTED",
    "arm_label",
    "compare",
    "run_arm",
    "statistics",
    "summarize",
    "trial_dict",
    "write_comparison",
]

TESTED = ["encirclement_time_s", "max_tracking_error_m", "min_distance_m", "control_ms"]


#: what a stress comparison adds to the rows and tables of :data:`METRICS` (docs/results.md, "Stress scenarios")
STRESS_METRICS = [
    ("final_max_tracking_error_m", "final max tracking error (m)"),
    ("contacts", "contact events"),
    ("deadlock_events", "deadlock events"),
    ("interventions", "interventions"),
]


def arm_label(method: str, safety: str | None) -> str:
    """The name of one arm of a comparison: the method, with ``/ safety`` where safety is a compared axis."""
    return method if safety is None else f"{method} / {safety}"


def run_arm(args) -> tuple[dict, dict | None]:
    """``(base, method, safety, k, keep_log)`` → the metrics row of :func:`~encircle.experiments.trials.run_trial`
    for that arm, with its ``safety``, ``arm`` label and the stress counts (contacts, deadlock events and the
    safety layer's interventions, where the run reports them)."""
    base, method, safety, k, keep_log = args
    d = base if safety is None else apply_overrides(base, {"avoidance.safety": safety})
    holder: dict = {}
    row, log = run_trial((d, method, k, keep_log), metrics_out=holder)
    m = holder["metrics"]
    row = {
        "arm": arm_label(method, safety),
        "method": method,
        "safety": safety or "",
        **{k2: v for k2, v in row.items() if k2 != "method"},
    }
    row["final_max_tracking_error_m"] = m.get("final_max_tracking_error_m")
    row["contacts"] = m.get("contacts")
    row["deadlock_events"] = m.get("deadlock", {}).get("events", 0)
    row["interventions"] = interventions(m)
    return row, log


def interventions(m: dict) -> int | None:
    """The safety layer's intervention count in a run's metrics (the avoidance section's
    ``safety_interventions``, or an ``interventions`` count in ``safety`` or ``avoidance``); None where the
    run has no safety layer that counts them."""
    for sec in ("avoidance", "safety"):
        v = m.get(sec)
        if not isinstance(v, dict):
            continue
        for key in ("safety_interventions", "interventions"):
            if isinstance(v.get(key), (int, float)) and not isinstance(v.get(key), bool):
                return int(v[key])
    return None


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
    safety: list[str] | None = None,
) -> dict:
    """Paired trials of every method (trial k has the same seed for all methods), and of every safety option
    in ``safety`` (``avoidance.safety``; None: as the scenario has it), in a local process pool (or
    ``executor``), or on the Ray cluster at ``ray_address``; tables, statistics and Fig. 9."""
    path = resolve_scenario_path(scenario)
    base = yaml.safe_load(path.read_text())
    if overrides:
        base = apply_overrides(base, overrides)
    load_scenario_dict(base, str(path))  # validate once up front
    safeties: list[str | None] = list(safety) if safety else [None]
    for s in safeties:
        d = base if s is None else apply_overrides(base, {"avoidance.safety": s}, "--safety")
        for mth in methods:
            load_scenario_dict({**d, "method": mth}, f"--methods {mth}" + ("" if s is None else f" --safety {s}"))
    arms = [(m, s) for s in safeties for m in methods]
    jobs = [(base, m, s, k, k == 0) for m, s in arms for k in range(trials)]
    results = run_jobs(jobs, workers, ray_address, progress, fn=run_arm, executor=executor)
    labels = [arm_label(m, s) for m, s in arms]
    rows, logs = [], {}
    for row, log in results:
        rows.append(row)
        if log is not None:
            logs[row["arm"]] = log
    rows.sort(key=lambda r: (labels.index(r["arm"]), r["trial"]))
    ref = arm_label("proposed", safeties[0]) if "proposed" in methods else None
    return write_comparison(rows, logs, labels, trials, Path(out_dir), base.get("name", path.stem), reference=ref)


def _arm(r: dict) -> str:
    return r.get("arm", r["method"])


def statistics(rows: list[dict], arms: list[str], reference: str | None = "proposed") -> dict:
    """Two-sided Wilcoxon signed-rank test of every arm against ``reference`` on :data:`TESTED`, paired by
    trial (an arm is a method, or ``method / safety``); empty when the reference is not among the arms."""
    by = {(_arm(r), r["trial"]): r for r in rows}
    trials = sorted({r["trial"] for r in rows})
    out: dict[str, dict[str, dict[str, Any]]] = {}  # arm -> metric -> test result
    if reference is None or reference not in arms:
        return out
    for m in arms:
        if m == reference:
            continue
        out[m] = {}
        for key in TESTED:
            a, b = [], []
            for k in trials:
                x, y = by[(reference, k)][key], by[(m, k)][key]
                if x is not None and y is not None:
                    a.append(x)
                    b.append(y)
            entry: dict[str, Any] = {"n_pairs": len(a)}
            if len(a) >= 2 and np.any(np.array(a) != np.array(b)):
                res = wilcoxon(a, b, alternative="two-sided")
                entry["p_value"] = float(res.pvalue)
                entry["statistic"] = float(res.statistic)
            else:
                entry["p_value"] = None
            entry["median_difference"] = float(np.median(np.array(b) - np.array(a))) if a else None
            out[m][key] = entry
    return out


def _table_metrics(rows: list[dict]) -> list[tuple[str, str]]:
    """:data:`METRICS`, and the stress counts where the rows carry them."""
    return METRICS + [(k, lbl) for k, lbl in STRESS_METRICS if rows and k in rows[0]]


def summarize(rows: list[dict], arms: list[str]) -> dict[str, dict[str, Any]]:
    """Per arm: mean, std and count of every table metric over its trials; the encircled trials; and, for
    the stress counts, the worst trial (the smallest minimum distance, the largest counts)."""
    metrics = _table_metrics(rows)
    summary: dict[str, dict[str, Any]] = {}
    for m in arms:
        rs = [r for r in rows if _arm(r) == m]
        summary[m] = {}
        for key, _ in metrics:
            mean, std, n = mean_std([r[key] for r in rs])
            summary[m][key] = {"mean": mean, "std": std, "n": n}
        summary[m]["encircled_trials"] = sum(r["encirclement_time_s"] is not None for r in rs)
        dist = [r["min_distance_m"] for r in rs if r["min_distance_m"] is not None]
        summary[m]["min_distance_m"]["min"] = min(dist) if dist else None
        for key in ("collisions", "contacts", "deadlock_events", "interventions"):
            vals = [r[key] for r in rs if r.get(key) is not None]
            if key in summary[m]:
                summary[m][key]["total"] = sum(vals) if vals else None
                summary[m][key]["trials_nonzero"] = sum(v > 0 for v in vals)
    return summary


def write_comparison(rows, logs, methods, trials, out_dir: Path, name: str, reference: str | None = "proposed") -> dict:
    """trials.csv, comparison.csv/.md, stats.json and fig9.png of a comparison; ``methods`` are the arms'
    labels in table order."""
    out_dir.mkdir(parents=True, exist_ok=True)
    with (out_dir / "trials.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)
    metrics = _table_metrics(rows)
    summary = summarize(rows, methods)
    with (out_dir / "comparison.csv").open("w", newline="") as f:
        cw = csv.writer(f)
        cw.writerow(["method", "trials", "encircled"] + [f"{k}_{s}" for k, _ in metrics for s in ("mean", "std")])
        for m in methods:
            cw.writerow(
                [m, trials, summary[m]["encircled_trials"]] + [summary[m][k][s] for k, _ in metrics for s in ("mean", "std")]
            )
    md = [
        f"# {name}: {trials} paired trials per {'arm' if any('arm' in r for r in rows) else 'method'}",
        "",
        "| method | encircled | " + " | ".join(lbl for _, lbl in metrics) + " |",
        "|---|---|" + "---|" * len(metrics),
    ]
    for m in methods:
        cells = []
        for k, _ in metrics:
            e = summary[m][k]
            cells.append("—" if e["mean"] is None else f"{e['mean']:.4g} ± {e['std']:.2g}")
        md.append(f"| {m} | {summary[m]['encircled_trials']}/{trials} | " + " | ".join(cells) + " |")
    stats = statistics(rows, methods, reference)
    if stats:
        md += [
            "",
            f"Wilcoxon signed-rank (two-sided) p-values against `{reference}`:",
            "",
            "| method | " + " | ".join(TESTED) + " |",
            "|---|" + "---|" * len(TESTED),
        ]
        for m, st in stats.items():
            md.append(
                f"| {m} | "
                + " | ".join(
                    "—" if st[k]["p_value"] is None else f"{st[k]['p_value']:.3g} (n={st[k]['n_pairs']})" for k in TESTED
                )
                + " |"
            )
    (out_dir / "comparison.md").write_text("\n".join(md) + "\n")
    (out_dir / "stats.json").write_text(
        json.dumps({"n_trials": trials, "reference": reference, "tests": stats, "summary": summary}, indent=2)
    )
    if logs:
        plot_trial_logs(logs, methods, out_dir / "fig9.png")
    return {"summary": summary, "stats": stats, "rows": rows}
