"""Outputs at scale: a run of many hunters through ``encircle run`` (Parquet tables streamed while the run
goes), measured in a fresh process each: simulation time, the time spent writing outputs (during the run
and after it), the outputs' size, peak RSS, and the figures and animation drawn from the aggregates.

    python scripts/bench_outputs.py                       # 10,000 hunters / 500 groups / 30 s, and 10 s (RSS vs length)
    python scripts/bench_outputs.py --groups 50 --durations 10,30 --figures
    python scripts/bench_outputs.py --format csv          # the same run writing CSV

A first short child compiles the numba kernels into their cache (not reported), so that no measured
run pays for compilation. Each run is a child process (``--child``) that writes the scenario as YAML and calls the CLI's
``run_scenario`` (footprint line, resource guard, staging, progress) with the writer's methods timed:
``StreamLog.write`` (copying a record into a piece, handing a full piece to the writer thread, waiting
for a free piece when the writer is behind), ``StreamLog.close`` (the last piece and the wait for the
writer thread) and ``write_run`` (moving the tables in, ``pair_min_distance``, ``metrics.json``,
figures): their sum is the outputs' time. The simulation time is ``simulate``'s wall time less
``write`` and ``close``. The writer thread's own CPU time (building the rows, encoding and compressing
the row groups, the reducers, while the simulation goes on) is reported apart (``writer_thread_s``). Peak RSS is the child's ``ru_maxrss``. Figures are
timed apart (``--figures``: one more run, of the shortest duration, with plots and animation on):
``write_scale_figures`` and ``write_scale_animation`` from the aggregates the run kept.

Scenario: G groups of 20 hunters (a 4 × 5 grid, 3 m apart) each around its own target on a 60 m grid,
targets at constant velocity (≤ 0.5 m/s per axis, seeded), circle of radius 8 m, ring topology, every
hunter pinned, speed cap 3 m/s; rigid body, numba vehicle and avoidance kernels; plots and animation off
in the timed run (as in issue 16's table).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def scale_scenario(n_groups: int, per_group: int = 20, duration_s: float = 30.0, seed: int = 0, fmt: str = "parquet") -> dict:
    side = int(np.ceil(np.sqrt(n_groups)))
    rng = np.random.default_rng(seed)
    targets, agents, groups, forms = [], [], [], {}
    for g in range(n_groups):
        r, c = divmod(g, side)
        cn, ce = r * 60.0, c * 60.0
        v = rng.uniform(-0.5, 0.5, 2)
        targets.append(
            {
                "id": f"T{g}",
                "trajectory": {"type": "constant_velocity", "start_m": [cn, ce], "velocity_mps": [float(v[0]), float(v[1])]},
            }
        )
        ids = []
        for a in range(per_group):
            i, j = divmod(a, 5)
            ids.append(f"h{g}_{a}")
            agents.append({"id": ids[-1], "start_m": [cn - 15.0 + 3.0 * i, ce - 6.0 + 3.0 * j], "altitude_m": 5.0})
        groups.append({"id": f"G{g}", "target": f"T{g}", "agents": ids, "topology": "ring", "pinning": "all"})
        forms[f"G{g}"] = {"type": "circle", "radius_m": 8.0}
    return {
        "name": f"scale-{n_groups * per_group}",
        "seed": seed,
        "duration_s": duration_s,
        "vehicle": {"model": "rigid_body", "backend": "numba"},
        "avoidance": {"backend": "numba"},
        "targets": targets,
        "agents": agents,
        "groups": groups,
        "phases": [{"t_start_s": 0.0, "speed_cap_mps": 3.0, "formations": forms}],
        "log": {"plots": False, "animation": False, "format": fmt},
    }


def _du(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def child(args) -> None:
    import yaml

    import encircle.sim.output as output
    import encircle.sim.runner as runner
    from encircle.cli.main import run_scenario
    from encircle.sim.stream import StreamLog

    work = Path(args.work)
    scn_path = work / "scenario.yaml"
    scn_path.write_text(
        yaml.safe_dump(scale_scenario(args.groups, args.per_group, args.duration, fmt=args.format), sort_keys=False)
    )

    timers = {"record_s": 0.0, "close_s": 0.0, "writer_thread_s": 0.0, "simulate_s": 0.0, "write_run_s": 0.0}
    write0, sim0, wr0 = StreamLog.write, runner.simulate, output.write_run
    close0 = StreamLog.close

    def close(self):  # the last piece, and the wait for the writer thread
        t0 = time.perf_counter()
        try:
            return close0(self)
        finally:
            timers["close_s"] += time.perf_counter() - t0
            timers["writer_thread_s"] = self.writer_cpu_s  # CPU time, beside the simulation

    StreamLog.close = close  # type: ignore[method-assign]

    def write(self, r, **row):  # the simulator's thread: copy, hand over, wait for a free piece
        t0 = time.perf_counter()
        try:
            return write0(self, r, **row)
        finally:
            timers["record_s"] += time.perf_counter() - t0

    def simulate(*a, **k):
        t0 = time.perf_counter()
        try:
            return sim0(*a, **k)
        finally:
            timers["simulate_s"] += time.perf_counter() - t0

    def write_run(*a, **k):
        t0 = time.perf_counter()
        try:
            return wr0(*a, **k)
        finally:
            timers["write_run_s"] += time.perf_counter() - t0

    StreamLog.write, runner.simulate, output.write_run = write, simulate, write_run
    if args.figures:  # the figures and the animation, drawn from the run's aggregates, timed apart
        import encircle.viz.scale as scale

        for name in ("write_scale_figures", "write_scale_animation"):
            timers[name + "_s"] = 0.0

            def timed(*a, _f=getattr(scale, name), _n=name, **k):
                t0 = time.perf_counter()
                try:
                    return _f(*a, **k)
                finally:
                    timers[_n + "_s"] += time.perf_counter() - t0

            setattr(scale, name, timed)
    out = work / "OUT"
    t0 = time.perf_counter()
    metrics = run_scenario(str(scn_path), out, quiet=True, plots=args.figures, animation=args.figures)
    total = time.perf_counter() - t0
    row = {
        "groups": args.groups,
        "agents": args.groups * args.per_group,
        "duration_s": args.duration,
        "format": args.format,
        "total_s": total,
        **timers,
        "sim_only_s": timers["simulate_s"] - timers["record_s"] - timers["close_s"],
        "outputs_s": timers["record_s"]
        + timers["close_s"]
        + timers["write_run_s"]
        - timers.get("write_scale_figures_s", 0)
        - timers.get("write_scale_animation_s", 0),
        "outputs_bytes": _du(out),
        "figures_bytes": sum(p.stat().st_size for p in [*out.glob("*.png"), *out.glob("*.gif")]),
        "timeseries_bytes": sum(p.stat().st_size for p in out.glob("timeseries.*")),
        "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
        "min_distance_m": metrics["min_distance_m"],
        "encirclement_time_s": metrics["encirclement_time_s"],
    }
    if args.keep_figures:
        import shutil

        Path(args.keep_figures).mkdir(parents=True, exist_ok=True)
        for p in [*out.glob("*.png"), *out.glob("*.gif")]:
            shutil.copy(p, Path(args.keep_figures) / p.name)
    print("BENCH " + json.dumps(row), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--groups", type=int, default=500)
    ap.add_argument("--per-group", type=int, default=20)
    ap.add_argument("--durations", default="30,10", help="comma-separated simulated seconds, one child each")
    ap.add_argument("--format", default="parquet", choices=["parquet", "csv"])
    ap.add_argument("--figures", action="store_true", help="also time the figures and the animation (another run)")
    ap.add_argument("--keep-figures", default=None, help="copy the figures here")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--duration", type=float, default=30.0, help=argparse.SUPPRESS)
    ap.add_argument("--work", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args)
        return
    print(
        f"load: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} (1/5/15 min), {os.cpu_count()} cores"
    )
    warm = [sys.executable, __file__, "--child", "--groups", str(args.groups), "--per-group", str(args.per_group)]
    with tempfile.TemporaryDirectory(prefix="bench-outputs-") as work:  # compiles (and caches) the kernels
        subprocess.run([*warm, "--duration", "0.5", "--format", args.format, "--work", work], capture_output=True, text=True)
    rows = []
    runs = [(float(x), False) for x in args.durations.split(",")]
    if args.figures:
        runs.append((min(d for d, _ in runs), True))
    for d, figs in runs:
        with tempfile.TemporaryDirectory(prefix="bench-outputs-") as work:
            cmd = [sys.executable, __file__, "--child", "--groups", str(args.groups), "--per-group", str(args.per_group)]
            cmd += ["--duration", str(d), "--format", args.format, "--work", work]
            if figs:
                cmd.append("--figures")
                if args.keep_figures:
                    cmd += ["--keep-figures", args.keep_figures]
            r = subprocess.run(cmd, capture_output=True, text=True)
            line = [ln for ln in r.stdout.splitlines() if ln.startswith("BENCH ")]
            if r.returncode != 0 or not line:
                sys.exit(f"child failed ({r.returncode}):\n{r.stderr[-3000:]}")
            rows.append(json.loads(line[0][6:]))
    mb = 1e6
    print(
        f"{'agents':>7} {'groups':>6} {'sim s':>6} {'periods':>7} {'simulate':>9} {'outputs':>8} {'ratio':>6} "
        f"{'in run':>7} {'after':>6} {'outputs MB':>10} {'timeseries MB':>13} {'peak RSS MB':>11} {'writer CPU':>10}"
    )
    for r in rows:
        print(
            f"{r['agents']:>7} {r['groups']:>6} {r['duration_s']:>6.0f} {int(round(r['duration_s'] / 0.05)):>7} "
            f"{r['sim_only_s']:>8.1f}s {r['outputs_s']:>7.1f}s {r['outputs_s'] / r['sim_only_s']:>6.2f} "
            f"{r['record_s'] + r['close_s']:>6.1f}s {r['write_run_s']:>5.1f}s {r['outputs_bytes'] / mb:>10.1f} "
            f"{r['timeseries_bytes'] / mb:>13.1f} {r['peak_rss_bytes'] / mb:>11.0f} {r['writer_thread_s']:>9.1f}s"
        )
    if len(rows) > 1:
        a, b = rows[0], rows[1]
        print(
            f"peak RSS {a['duration_s']:.0f} s vs {b['duration_s']:.0f} s of the same swarm: "
            f"{a['peak_rss_bytes'] / mb:.0f} MB vs {b['peak_rss_bytes'] / mb:.0f} MB "
            f"({(a['peak_rss_bytes'] - b['peak_rss_bytes']) / mb:+.0f} MB for {a['duration_s'] / b['duration_s']:.0f}× the records)"
        )
    for r in rows:
        if "write_scale_figures_s" in r:
            print(
                f"figures of the {r['agents']}-agent, {r['duration_s']:.0f} s run (plots and animation on): 5 PNGs in "
                f"{r['write_scale_figures_s']:.1f} s, the animation (≤ 160 frames) in {r['write_scale_animation_s']:.1f} s, "
                f"{r['figures_bytes'] / mb:.1f} MB; peak RSS {r['peak_rss_bytes'] / mb:.0f} MB"
            )
    print("rows: " + json.dumps(rows))


if __name__ == "__main__":
    main()
