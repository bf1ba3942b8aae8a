"""Where ``simulate()``'s main thread spends its CPU time: cProfile with ``time.thread_time`` as its clock
(CPU time of the simulator's thread only, steadier than wall time on a shared machine; numba's other
threads and the streamed log's writer thread are not in it — the writer's CPU time is printed from
``SimResult.extra["timing_s"]["writer_cpu"]``). py-spy is not installed here; this is what
docs/performance.md's "streamed outputs" profile used.

    python scripts/profile_simulate.py                         # 10,000 hunters / 500 groups, 5 s, streamed log
    PYTHONPATH=/path/to/other/checkout/src python scripts/profile_simulate.py   # the same for another version

The scenario is :func:`~encircle.experiments.swarm_scenario.swarm_scenario` (numba kernels, rigid body);
the kernels are compiled and a 0.5 s run done first, so that neither is in the profile.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import time


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--threads", type=int, default=None, help="numba threads (default: all)")
    ap.add_argument("--store", default="stream", choices=("stream", "memory", "auto"), help="log.store")
    ap.add_argument("--law", default="default", choices=("default", "paper"))
    ap.add_argument("--top", type=int, default=40, help="functions listed (by cumulative CPU time)")
    a = ap.parse_args(argv)
    import numba

    from encircle.config.scenario import load_scenario_dict
    from encircle.experiments.swarm_scenario import swarm_scenario
    from encircle.kernels import warmup
    from encircle.sim.mission import build_mission
    from encircle.sim.runner import simulate

    warmup(parallel=True)
    if a.threads:
        numba.set_num_threads(a.threads)
    raw = swarm_scenario(a.n, duration_s=a.duration, **({"law": a.law} if a.law != "default" else {}))  # older versions: no law
    raw["log"] = {**raw.get("log", {}), "store": a.store}
    scn = load_scenario_dict(raw)
    m = build_mission(scn)
    simulate(load_scenario_dict({**raw, "duration_s": 0.5}))
    pr = cProfile.Profile(time.thread_time)
    c0, t0 = time.process_time(), time.perf_counter()
    pr.enable()
    res = simulate(scn, mission=m)
    pr.disable()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    K = len(res.control_time_s)
    tm = res.extra["timing_s"]
    st = pstats.Stats(pr)
    main_cpu = st.total_tt
    print(
        f"N = {a.n}, {K} periods, {numba.get_num_threads()} numba threads, log.store {a.store}, law {a.law}: wall "
        f"{1e3 * wall / K:.2f} ms/period, process CPU {1e3 * cpu / K:.2f} ms/period, main thread CPU "
        f"{1e3 * main_cpu / K:.2f} ms/period, writer thread CPU {1e3 * tm.get('writer_cpu', 0.0) / K:.2f} ms/period; "
        f"load {os.getloadavg()[0]:.2f}"
    )
    out = io.StringIO()
    pstats.Stats(pr, stream=out).sort_stats("cumulative").print_stats(a.top)
    print(out.getvalue())


if __name__ == "__main__":
    main()
