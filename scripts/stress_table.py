#!/usr/bin/env python
"""Run ``encircle compare`` on the shipped stress scenarios and write the stress table (issue 12 item 6).

For every stress scenario (``stress-*`` in the package's scenarios, both speed caps) the paired trials of
every method × safety option are run through :func:`encircle.experiments.compare.compare` (the code behind
``encircle compare SCENARIO --methods ... --safety ... --trials K``); each scenario's folder holds its
``comparison.md``, ``trials.csv`` and ``stats.json``. Then two tables go to ``OUT/stress_table.md``:

* per method × safety option, over all scenarios and trials: the smallest minimum distance, the
  pair-periods below Rs (total, and the scenarios with any), the contact events, the trials that encircled
  and their mean encirclement time, the safety layer's interventions and the deadlock events;
* per scenario and arm: the same figures.

``--readme`` also puts the first table into README.md between the ``stress-table`` markers.

Examples (CPU-heavy: one trial of every scenario takes about 1.5 CPU-minutes per arm):

    python scripts/stress_table.py --trials 10 --methods proposed --out results/stress-default    # the defaults
    python scripts/stress_table.py --trials 3 --safety none,priority,braking-barrier --readme     # the table
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MARK_BEGIN, MARK_END = "<!-- stress-table:begin -->", "<!-- stress-table:end -->"


def stress_names(pattern: str) -> list[str]:
    from fnmatch import fnmatch

    from encircle.config.scenario import list_builtin_scenarios

    return [n for n in list_builtin_scenarios() if n.startswith("stress-") and fnmatch(n, pattern)]


def _fmt(x, spec: str = ".3f") -> str:
    return "—" if x is None else format(x, spec)


def aggregate(per_scenario: dict[str, list[dict]], arms: list[str]) -> dict[str, dict]:
    """Per arm over every scenario's trial rows: the figures of the summary table."""
    out = {}
    for arm in arms:
        rows = [(s, r) for s, rs in per_scenario.items() for r in rs if r["arm"] == arm]
        dists = [r["min_distance_m"] for _, r in rows if r["min_distance_m"] is not None]
        enc = [r["encirclement_time_s"] for _, r in rows if r["encirclement_time_s"] is not None]
        inter = [r["interventions"] for _, r in rows if r.get("interventions") is not None]
        out[arm] = {
            "scenarios": len({s for s, _ in rows}),
            "trials": len(rows),
            "min_distance_m": min(dists) if dists else None,
            "below_rs": sum(int(r["collisions"]) for _, r in rows),
            "scenarios_below_rs": sorted({s for s, r in rows if int(r["collisions"]) > 0}),
            "contacts": sum(int(r["contacts"] or 0) for _, r in rows),
            "encircled": len(enc),
            "encirclement_s_mean": sum(enc) / len(enc) if enc else None,
            "interventions": sum(inter) if inter else None,
            "deadlock_events": sum(int(r["deadlock_events"] or 0) for _, r in rows),
        }
    return out


def summary_table(agg: dict[str, dict], n_scen: int, trials: int) -> list[str]:
    lines = [
        "| method / safety | min distance (m) | pair-periods < Rs | scenarios with any | contact events | encircled | "
        "mean encirclement (s) | interventions | deadlock events |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for arm, a in agg.items():
        lines.append(
            f"| {arm} | {_fmt(a['min_distance_m'])} | {a['below_rs']} | {len(a['scenarios_below_rs'])}/{a['scenarios']} | "
            f"{a['contacts']} | {a['encircled']}/{a['trials']} | {_fmt(a['encirclement_s_mean'], '.1f')} | "
            f"{'—' if a['interventions'] is None else a['interventions']} | {a['deadlock_events']} |"
        )
    return lines


def detail_table(per_scenario: dict[str, list[dict]], arms: list[str]) -> list[str]:
    lines = [
        "| scenario | method / safety | min distance (m) | pair-periods < Rs | contact events | encircled | "
        "mean encirclement (s) | interventions | deadlock events |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s, rows in per_scenario.items():
        agg = aggregate({s: rows}, arms)
        for arm in arms:
            a = agg[arm]
            lines.append(
                f"| {s} | {arm} | {_fmt(a['min_distance_m'])} | {a['below_rs']} | {a['contacts']} | {a['encircled']}/{a['trials']} | "
                f"{_fmt(a['encirclement_s_mean'], '.1f')} | {'—' if a['interventions'] is None else a['interventions']} | "
                f"{a['deadlock_events']} |"
            )
    return lines


def update_readme(table: list[str], note: str) -> None:
    path = ROOT / "README.md"
    text = path.read_text()
    if MARK_BEGIN not in text or MARK_END not in text:
        raise SystemExit(f"{path}: no {MARK_BEGIN} ... {MARK_END} block to replace")
    head, rest = text.split(MARK_BEGIN, 1)
    _, tail = rest.split(MARK_END, 1)
    path.write_text(head + MARK_BEGIN + "\n" + "\n".join([note, "", *table]) + "\n" + MARK_END + tail)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", "-k", type=int, default=3, help="paired trials (seeds) per scenario and arm")
    ap.add_argument("--methods", default="proposed,apf,leader-follower,orca,cbf", help="comma-separated methods")
    ap.add_argument("--safety", default=None, help="comma-separated avoidance.safety options (default: the scenarios')")
    ap.add_argument("--scenarios", default="stress-*", help="glob over the built-in stress scenarios")
    ap.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    ap.add_argument("--out", type=Path, default=Path("results/stress"), help="output folder")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="PATH=VALUE override for every trial")
    ap.add_argument("--readme", action="store_true", help="put the summary table into README.md")
    ap.add_argument("--no-run", action="store_true", help="run nothing: make the tables from the --also folders only")
    ap.add_argument(
        "--also",
        type=Path,
        action="append",
        default=[],
        help="the OUT folder of an earlier run whose arms join the tables (same scenarios and seeds; repeatable)",
    )
    args = ap.parse_args(argv)

    import yaml

    from encircle.experiments.compare import arm_label, compare

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    safety = [s.strip() for s in args.safety.split(",") if s.strip()] if args.safety else None
    overrides = {"log.animation": False, "log.plots": False}
    for s in args.sets:
        k, _, v = s.partition("=")
        overrides[k] = yaml.safe_load(v)
    names = stress_names(args.scenarios)
    if not names:
        print(f"no built-in stress scenario matches {args.scenarios!r}", file=sys.stderr)
        return 2
    arms = [] if args.no_run else [arm_label(m, s) for s in (safety or [None]) for m in methods]
    per_scenario: dict[str, list[dict]] = {name: [] for name in names}
    t0, c0 = time.time(), _cpu()
    for i, name in enumerate([] if args.no_run else names):
        t1 = time.time()
        res = compare(name, methods, args.trials, args.out / name, workers=args.workers, overrides=overrides, safety=safety)
        per_scenario[name] = res["rows"]
        agg = aggregate({name: res["rows"]}, arms)
        worst = ", ".join(f"{a}: {agg[a]['below_rs']}" for a in arms)
        print(f"[{i + 1}/{len(names)}] {name}: {time.time() - t1:.0f} s; pair-periods < Rs {worst}", flush=True)
    for folder in args.also:
        new_arms = []
        for name in names:
            if not (folder / name / "trials.csv").exists():
                print(f"{folder}: no trials of {name} (a run stopped early?)", file=sys.stderr)
                continue
            present = {r["arm"] for r in per_scenario[name]}  # an arm's trials of a scenario come from one run
            earlier = [r for r in read_rows(folder / name / "trials.csv") if r["arm"] not in present]
            per_scenario[name] = earlier + per_scenario[name]
            new_arms += [r["arm"] for r in earlier]
        arms = arms + [a for a in dict.fromkeys(new_arms) if a not in arms]
    arms = name_defaults(per_scenario, arms)
    agg = aggregate(per_scenario, arms)
    wall, cpu = time.time() - t0, _cpu() - c0
    load = os.getloadavg()
    note = (
        f"{len(names)} stress scenarios × {args.trials} seeds per arm ({', '.join(methods)}"
        f"{'; safety ' + ', '.join(safety) if safety else ''}), rigid-body model, default noise; "
        f"{wall / 60:.1f} min wall, {cpu / 60:.1f} CPU-min, load {load[0]:.1f} "
        f"(`python scripts/stress_table.py --trials {args.trials} --methods {','.join(methods)}"
        f"{' --safety ' + ','.join(safety) if safety else ''}`)"
        + "".join(f"; with the arms of an earlier run, {f}" for f in args.also)
        + "."
    )
    if args.no_run:
        note = " ".join(_run_note(f) for f in args.also)
    table = summary_table(agg, len(names), args.trials)
    md = [
        "# Stress scenarios: paired trials per scenario and arm",
        "",
        note,
        "",
        *table,
        "",
        *detail_table(per_scenario, arms),
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "stress_table.md").write_text("\n".join(md) + "\n")
    (args.out / "stress_table.json").write_text(json.dumps({"scenarios": names, "trials": args.trials, "arms": agg}, indent=2))
    print("\n".join(["", note, "", *table]))
    print(f"\nwrote {args.out / 'stress_table.md'}")
    if args.readme:
        update_readme(table, note)
        print("updated README.md")
    return 0


def name_defaults(per_scenario: dict[str, list[dict]], arms: list[str]) -> list[str]:
    """An arm run without ``--safety`` flew the scenario's own option: name it ``method / OPTION (default)``."""
    from encircle.config.scenario import load_scenario

    rename = {}
    for name, rows in per_scenario.items():
        option = load_scenario(name).avoidance.safety
        for r in rows:
            if not r["safety"]:
                r["arm"] = rename.setdefault(r["arm"], f"{r['method']} / {option} (default)")
    return [rename.get(a, a) for a in arms]


def _run_note(folder: Path) -> str:
    """What an earlier run said about itself (the third line of its ``stress_table.md``)."""
    path = folder / "stress_table.md"
    lines = path.read_text().splitlines() if path.exists() else []
    return lines[2] if len(lines) > 2 else f"(the scenarios {folder} holds; that run was stopped before its tables.)"


def read_rows(path: Path) -> list[dict]:
    """The rows of a comparison's ``trials.csv`` with their numbers (empty cells: None)."""
    import csv

    def value(v: str):
        if v == "":
            return None
        try:
            return float(v) if any(c in v for c in ".eE") or v in ("inf", "nan") else int(v)
        except ValueError:
            return v

    with path.open(newline="") as f:
        rows = [{k: value(v) for k, v in r.items()} for r in csv.DictReader(f)]
    for r in rows:
        r["arm"], r["method"], r["safety"] = str(r["arm"]), str(r["method"]), str(r["safety"] or "")
    return rows


def _cpu() -> float:
    """CPU seconds of this process and its finished children (the trial workers)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


if __name__ == "__main__":
    sys.exit(main())
