"""Both cores (issue 16, docs/performance.md "Both cores"): 1 numba thread against 2 (or ``--threads``) in
one process, alternating, on the same scenario — the bench harness's full period (control law + rigid
body, :func:`encircle.experiments.runner_bench.kernel_only`) and a whole ``simulate()`` period (targets,
noise, formations, law with the safety layer, distance check, log, vehicle) — and whether the runs give
the same numbers.

Each alternation times 1 thread, then ``--threads``; the figures are the medians over the alternations, the
ratio is median(1 thread) / median(threads). The equality check compares the first 1-thread run with the
first multi-thread run: every logged array (positions, velocities, attitudes, commands, slots, tracking
errors, nearest distances) to ``--tol`` (default 1e-9, absolute), the full-rate minimum distance too, and
the collision counts exactly. Exit status 1 when they differ by more; the speed figure is printed, not
enforced (a shared machine's load decides it: run this on a quiet one and say the load).

    nice python scripts/bench_threads.py                   # N = 10,000 in 500 groups, 3 s, 3 alternations
    python scripts/bench_threads.py --n 100000 --duration 1
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

FIELDS = ("pos", "vel", "euler", "cmd", "slot", "track_err", "nn_dist")


def _run(scn, m, threads: int):
    import numba

    from encircle.sim.runner import simulate

    numba.set_num_threads(threads)
    t0 = time.perf_counter()
    res = simulate(scn, mission=m)
    return time.perf_counter() - t0, res


def _diff(a, b) -> dict[str, float]:
    out = {}
    for k in FIELDS:
        x, y = np.asarray(getattr(a.log, k)), np.asarray(getattr(b.log, k))
        both = np.isfinite(x) & np.isfinite(y)
        same_gaps = bool(np.array_equal(np.isfinite(x), np.isfinite(y)))
        out[k] = float(np.max(np.abs(x[both] - y[both]), initial=0.0)) if same_gaps else float("inf")
    out["min_distance_m"] = abs(a.min_distance_m - b.min_distance_m)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=10_000, help="hunters (groups of 20)")
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per simulate() run")
    ap.add_argument("--alternations", type=int, default=3, help="1-thread / multi-thread pairs (at least 3)")
    ap.add_argument("--threads", type=int, default=2, help="the multi-thread count")
    ap.add_argument("--budget", type=float, default=3.0, help="seconds per harness timing")
    ap.add_argument("--tol", type=float, default=1e-9, help="largest absolute difference allowed between the runs")
    ap.add_argument(
        "--law", choices=("default", "paper"), default="default", help="swarm_scenario's law (paper: no safety layer)"
    )
    a = ap.parse_args(argv)
    if a.alternations < 3:
        ap.error("--alternations: at least 3")
    import numba

    if numba.config.NUMBA_NUM_THREADS < a.threads:
        ap.error(f"numba has {numba.config.NUMBA_NUM_THREADS} threads (NUMBA_NUM_THREADS); --threads {a.threads} needs more")
    from encircle.config.scenario import load_scenario_dict
    from encircle.experiments.runner_bench import kernel_only
    from encircle.experiments.swarm_scenario import swarm_scenario
    from encircle.kernels import warmup
    from encircle.kernels.fast import PARALLEL_MIN_N
    from encircle.sim.mission import build_mission

    warmup(parallel=True)
    raw = swarm_scenario(a.n, duration_s=a.duration, law=a.law)
    raw["log"] = {**raw.get("log", {}), "store": "memory"}  # the arrays to compare
    scn = load_scenario_dict(raw)
    m = build_mission(scn)
    print(
        f"N = {a.n} ({m.n} agents, {len(m.groups)} groups), {a.duration:g} s = {round(a.duration / scn.control.period_s)} periods "
        f"per run, law {a.law}; 1 vs {a.threads} threads, {a.alternations} alternations; PARALLEL_MIN_N = {PARALLEL_MIN_N}; "
        f"load {os.getloadavg()[0]:.2f} at the start",
        flush=True,
    )
    _run(load_scenario_dict({**raw, "duration_s": 0.2}), None, a.threads)  # compile / warm both paths
    _run(load_scenario_dict({**raw, "duration_s": 0.2}), None, 1)
    K = round(a.duration / scn.control.period_s)
    harness: dict[int, list[float]] = {1: [], a.threads: []}
    period: dict[int, list[float]] = {1: [], a.threads: []}
    first: dict[int, object] = {}
    for alt in range(a.alternations):
        for thr in (1, a.threads):
            h, _ = kernel_only(a.n, thr, a.budget)
            wall, res = _run(scn, m, thr)
            harness[thr].append(h)
            period[thr].append(wall / K)
            if thr not in first:
                first[thr] = res
            del res
            print(
                f"  alternation {alt + 1}, {thr} thread(s): harness full period {1e3 * h:.3f} ms, "
                f"simulate() {1e3 * wall / K:.3f} ms per period (load {os.getloadavg()[0]:.2f})",
                flush=True,
            )
    T = a.threads
    hm = {t: statistics.median(v) for t, v in harness.items()}
    pm = {t: statistics.median(v) for t, v in period.items()}
    print(
        f"harness full period (law + rigid body): {1e3 * hm[1]:.3f} ms 1 thread, {1e3 * hm[T]:.3f} ms {T} threads: ×{hm[1] / hm[T]:.2f}"
    )
    print(
        f"simulate() period (whole run):          {1e3 * pm[1]:.3f} ms 1 thread, {1e3 * pm[T]:.3f} ms {T} threads: ×{pm[1] / pm[T]:.2f}"
    )
    print(
        f"≥ 1.6× asked (issue 16): harness {'met' if hm[1] / hm[T] >= 1.6 else 'NOT met'}, simulate() {'met' if pm[1] / pm[T] >= 1.6 else 'NOT met'}"
    )
    r1, rT = first[1], first[T]
    d = _diff(r1, rT)
    counts_same = (r1.collisions_rs, r1.collisions_contact) == (rT.collisions_rs, rT.collisions_contact)  # type: ignore[attr-defined]
    worst = max(d.values())
    print(
        "largest |1 thread − threads|: "
        + ", ".join(f"{k} {v:.3g}" for k, v in d.items())
        + f"; collision counts {'equal' if counts_same else 'DIFFER'}"
    )
    ok = worst <= a.tol and counts_same
    print(f"same results to {a.tol:g}: {'yes' if ok else 'NO'}; load {os.getloadavg()[0]:.2f} at the end")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
