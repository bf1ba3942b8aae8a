"""Cost of the braking-barrier safety layer: one 20 Hz period (law + rigid body + recording) of N
hunters with ``avoidance.safety: braking-barrier`` against the same run with ``none``, numba path,
measured in one process, alternating the two (``scripts/bench_safety.py``; docs/performance.md).

The swarm is :func:`encircle.experiments.safety_cases.grid_groups` (issue 12's dense grid start: groups
of 20 on a 2.6 m grid, circles of 12 m, speed cap 3 m/s by default): the periods timed are those of the
first seconds, when every agent moves at the cap and the barrier has the most rows.
"""

from __future__ import annotations

import time

import numpy as np

from encircle.config.scenario import load_scenario_dict
from encircle.experiments.safety_cases import grid_groups


def time_periods(
    n_groups: int, cap: float, safety: str, duration_s: float, skip: int, clock=time.perf_counter
) -> tuple[np.ndarray, dict]:
    """Time of each period after the first ``skip`` (s; ``clock``: wall by default, ``time.process_time``
    for the process's CPU time) and the run's safety counters."""
    from encircle.sim.runner import simulate

    scn = load_scenario_dict(grid_groups(n_groups=n_groups, cap=cap, safety=safety, duration_s=duration_s, backend="numba"))
    stamps: list[float] = []
    res = simulate(scn, progress=lambda k, n: stamps.append(clock()))
    dt = np.diff(np.array(stamps))[skip:]
    counters = res.extra.get("avoidance", {})
    return dt, counters | {"pairs_below_Rs": res.collisions_rs, "min_distance_m": round(float(res.min_distance_m), 4)}


def bench_safety(
    n_groups: int = 50, cap: float = 3.0, duration_s: float = 4.0, skip: int = 10, repeats: int = 2, cpu: bool = False
) -> dict:
    """Median period (ms) with and without the safety layer, alternating ``repeats`` times; the ratio of
    the best medians. ``cpu``: the process's CPU time per period instead of the wall time (steadier on a
    shared machine, where the wall time also counts the waits for a core)."""
    from encircle.kernels import warmup

    warmup()
    clock = time.process_time if cpu else time.perf_counter
    med: dict[str, list[float]] = {"none": [], "braking-barrier": []}
    info: dict[str, dict] = {}
    for _ in range(repeats):
        for safety in med:
            dt, c = time_periods(n_groups, cap, safety, duration_s, skip, clock)
            med[safety].append(float(np.median(dt)) * 1e3)
            info[safety] = c
    best = {k: min(v) for k, v in med.items()}
    return {
        "n_agents": n_groups * 20,
        "speed_cap_mps": cap,
        "clock": "cpu" if cpu else "wall",
        "periods_timed": int(round(duration_s / 0.05)) - 1 - skip,
        "median_period_ms": best,
        "all_medians_ms": med,
        "ratio": best["braking-barrier"] / best["none"],
        "counters": info,
    }


def main(argv: list[str] | None = None) -> None:
    import argparse
    import json
    import os

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--groups", type=int, default=50, help="groups of 20 hunters (default 50: N = 1000)")
    ap.add_argument("--cap", type=float, default=3.0, help="speed cap, m/s")
    ap.add_argument("--duration", type=float, default=4.0, help="simulated seconds per run")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--cpu", action="store_true", help="CPU time per period (process_time) instead of wall time")
    a = ap.parse_args(argv)
    r = bench_safety(a.groups, a.cap, a.duration, repeats=a.repeats, cpu=a.cpu)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"# one 20 Hz period ({r['clock']} time), N = {r['n_agents']}, cap {r['speed_cap_mps']} m/s, numba path, load {load:.1f}"
    )
    for k, v in r["median_period_ms"].items():
        print(f"{k:>16}: {v:8.2f} ms (medians of the repeats: {', '.join(f'{x:.2f}' for x in r['all_medians_ms'][k])})")
    print(f"ratio safety/none: {r['ratio']:.2f}")
    print(json.dumps(r["counters"]))


if __name__ == "__main__":
    main()
