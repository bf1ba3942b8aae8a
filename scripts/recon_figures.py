"""Figures of the distributed reconnaissance loop (issue 14) next to the single-process simulator.

    python scripts/recon_figures.py [--duration 60] [--seed 3] [--processes [--out DIR] [--kill-recon R@T]]
                                    [--target-loss P] [--yolo SECONDS] [--no-in-process] [--yolo-r2-processes]
                                    [--set KEY=VALUE ...]

1. single process: ``simulate(paper-localize-track)`` (the perception loop of sim/perception_loop.py);
2. distributed, in process: every agent's own code (recon agents detect, localize and filter onboard,
   hunters fuse the TARGET messages; no agent holds the truth) on an InProcessBus with a virtual clock,
   the same seed; optionally with ``--target-loss``;
3. ``--processes``: the same as separate processes over a real mosquitto (``encircle swarm``: 3 recon + 7
   hunters + ground station, recorded), free-running at 20 Hz on the wall clock; prints whether every
   agent kept real time (its period starts against the schedule: lag p50 / p99 / max, overruns), and
   with ``--kill-recon R@T`` (reconnaissance agent index R killed at mission time T) when the hunters
   and the ground station flagged the lost target; ``--target-loss P`` drops a share P of the estimate
   messages at every receiver (in process and as processes); ``--yolo-r2-processes``: r2 on the int8
   YOLO model (its group G2 encircled or not, r2's achieved rate and latency); ``--out DIR`` keeps the
   run folder;
4. ``--yolo S``: one reconnaissance agent (r2) on the synthetic source with the int8 YOLO model, its
   perception thread running for S seconds of wall time: achieved detection rate, capture→publish
   latency p50 / p99 (the machine's load is printed: it is shared).

Per group: encirclement time, mean tracking error after encirclement (and, as the metric is undefined
for a group never encircled, the mean over t ≥ 10 s and the share of those periods with every member
within the threshold), raw and filtered mean localization error (Table 3), the mean / max error of the
heading the group's formation turned by against the true heading, and the ratio distributed / single.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def _settled(res, m: dict, after_s: float = 10.0) -> dict:
    """Per group id: mean tracking error over t ≥ after_s (every member) and the share of those periods
    with every member within the encirclement threshold (defined where the metric is not)."""
    L, mi = res.log, res.mission
    thr = mi.scenario.metrics.encirclement_threshold_m
    ok = np.asarray(L.t) >= after_s
    out = {}
    for g in mi.groups:
        e = np.asarray(L.track_err)[ok][:, g.members]
        out[g.id] = {
            "track_mean_t10_m": float(np.nanmean(e)) if e.size else None,
            "inside_share_t10": float(np.mean(np.nanmax(e, axis=1) < thr)) if e.size else None,
        }
    for g in m["groups"]:
        g.update(out.get(g.get("id") or g.get("group"), {}))
    return m


def _groups(m: dict) -> list[dict]:
    out = []
    for g in m["groups"]:
        loc = g.get("localization") or {}
        out.append(
            {
                "group": g.get("id") or g.get("group"),
                "target": g["target"],
                "encircled_s": g["encirclement_time_s"],
                "track_mean_m": g.get("mean_tracking_error_m"),
                "loc_raw_mean_m": loc.get("raw_mean_m"),
                "loc_filtered_mean_m": loc.get("filtered_mean_m"),
                "heading_err_mean_deg": loc.get("heading_mean_deg"),
                "heading_err_max_deg": loc.get("heading_max_deg"),
                "track_mean_t10_m": g.get("track_mean_t10_m"),
                "inside_share_t10": g.get("inside_share_t10"),
            }
        )
    return out


def _print(name: str, m: dict, base: list[dict] | None = None) -> list[dict]:
    rows = _groups(m)
    print(
        f"\n{name}: encircled {m['encirclement_time_s']} s, mean tracking {m['mean_tracking_error_m']}, "
        f"collisions {m['collisions']}, min distance {m['min_distance_m']:.3f} m"
    )
    for k, r in enumerate(rows):
        line = "  " + "  ".join(f"{key} {val:.4f}" if isinstance(val, float) else f"{key} {val}" for key, val in r.items())
        if base is not None:
            b = base[k]
            for key in ("track_mean_m", "track_mean_t10_m", "loc_filtered_mean_m"):
                if r[key] is not None and b[key]:
                    line += f"  {key}/single {r[key] / b[key]:.2f}"
        print(line)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--target-loss", type=float, default=0.0)
    ap.add_argument("--processes", action="store_true", help="also as processes over mosquitto (encircle swarm)")
    ap.add_argument("--out", type=Path, default=None, help="--processes: keep the swarm run folder here")
    ap.add_argument("--kill-recon", default=None, help="--processes: R@T, kill reconnaissance agent index R at T s")
    ap.add_argument("--no-in-process", action="store_true", help="skip the distributed in-process run")
    ap.add_argument(
        "--yolo-r2-processes",
        action="store_true",
        help="--processes: reconnaissance agent r2 runs the int8 YOLO model on its synthetic source (the others camera_model)",
    )
    ap.add_argument("--yolo", type=float, default=0.0, help="seconds of wall time for the YOLO recon figure (0: skip)")
    ap.add_argument("--yolo-group", type=int, default=0, help="also: in process with YOLO on r2, every N periods (0: skip)")
    ap.add_argument("--profile", type=Path, default=None, help="--processes: cProfile every process into DIR (ENCIRCLE_PROFILE)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="scenario override (repeatable; VALUE parsed as JSON where it parses), e.g. perception.filter.model=imm",
    )
    a = ap.parse_args()

    from encircle.config.scenario import load_scenario
    from encircle.experiments.metrics import compute_metrics
    from encircle.sim.runner import simulate
    from encircle.swarm.agent import AgentOptions
    from encircle.swarm.launcher import in_process_result, run_in_process

    over: dict = {"duration_s": a.duration}
    if a.seed is not None:
        over["seed"] = a.seed
    for kv in a.set:
        k, v = kv.split("=", 1)
        try:
            over[k] = json.loads(v)
        except ValueError:
            over[k] = v
    scn = load_scenario("paper-localize-track", over)
    print(f"load average {os.getloadavg()}, {os.cpu_count()} cores; paper-localize-track {a.duration} s, seed {scn.seed}")
    out: dict = {"load_start": os.getloadavg(), "duration_s": a.duration, "seed": scn.seed}
    t = time.perf_counter()
    res = simulate(scn)
    single = _settled(res, compute_metrics(res))
    print(f"single process: {time.perf_counter() - t:.1f} s wall")
    base = _print("single process (sim/perception_loop.py)", single)
    out["single"] = base
    if not a.no_in_process:
        with tempfile.TemporaryDirectory() as d:
            t = time.perf_counter()
            run = run_in_process(
                scn, options=AgentOptions(targets="fused", target_loss=a.target_loss), record=Path(d) / "r.encrec"
            )
            res = in_process_result(run)
            dist = _settled(res, compute_metrics(res))
            print(f"distributed in process: {time.perf_counter() - t:.1f} s wall")
        out["distributed_in_process"] = _print(
            f"distributed, in process (no truth in any agent; {a.target_loss:.0%} of the estimates lost)", dist, base
        )
    if a.processes:
        if a.profile is not None:
            os.environ["ENCIRCLE_PROFILE"] = str(a.profile.resolve())
        out["distributed_processes"] = processes_figure(scn, a, base)
    if a.yolo > 0:
        out["yolo"] = yolo_figure(a.yolo, scn.seed)
    if a.yolo_group > 0:
        ys = load_scenario(
            "paper-localize-track",
            {**over, "perception.detector": "yolo", "perception.yolo.sources": ["r2"], "perception.yolo.every_n": a.yolo_group},
        )
        with tempfile.TemporaryDirectory() as d:
            t = time.perf_counter()
            run = run_in_process(ys, options=AgentOptions(targets="fused"), record=Path(d) / "r.encrec")
            ym = compute_metrics(in_process_result(run))
            print(f"YOLO on r2 in process: {time.perf_counter() - t:.1f} s wall")
        out["yolo_group"] = _print(f"distributed, in process, YOLO int8 on r2 every {a.yolo_group} periods", ym, base)
    out["load_end"] = os.getloadavg()
    print(f"\nload average at the end {out['load_end']}")
    if a.json:
        a.json.write_text(json.dumps(out, indent=1, default=str))


def processes_figure(scn, a, base) -> dict | str:
    """``encircle swarm`` on the scenario (3 recon + 7 hunters + ground station over mosquitto, recorded):
    per-group metrics from the recording and the agents' logs, real time, faults (module docstring)."""
    from encircle.experiments.metrics import compute_metrics
    from encircle.sim.recorded import build_result
    from encircle.swarm.faults import FaultPlan
    from encircle.swarm.launcher import SwarmRun, run_swarm
    from encircle.swarm.recon import attach_distributed_perception

    faults = FaultPlan()
    kill = None
    if a.kill_recon:
        r, tk = a.kill_recon.split("@")
        kill = (int(r), float(tk))
        faults = FaultPlan(kill={kill[0]: kill[1]})
    agent_args = ["--targets", "fused"] + (["--target-loss", repr(a.target_loss)] if a.target_loss else [])
    with tempfile.TemporaryDirectory() as d:
        out_dir = a.out or Path(d) / "run"
        if a.yolo_r2_processes:
            from encircle.config.scenario import load_scenario

            scn = load_scenario(
                "paper-localize-track",
                {
                    "duration_s": scn.duration_s,
                    "seed": scn.seed,
                    "perception.detector": "yolo",
                    "perception.yolo.sources": ["r2"],
                },
            )
        cfg = SwarmRun(scn, out_dir, plots=False, agent_args=agent_args, faults=faults)
        t = time.perf_counter()
        load0 = os.getloadavg()
        try:
            pm = run_swarm(cfg)
        except RuntimeError as exc:
            print(f"distributed, processes: failed: {str(exc)[:400]}")
            return str(exc)[:400]
        wall = time.perf_counter() - t
        sw = out_dir / "swarm"
        res = build_result(sw / "record.encrec", sw / "logs", scn)
        attach_distributed_perception(res, sw / "logs")
        pm = _settled(res, compute_metrics(res)) | {"swarm": pm.get("swarm", {})}
        loss = f"; {a.target_loss:.0%} of the estimates lost" if a.target_loss else ""
        loss += "; YOLO int8 on r2" if a.yolo_r2_processes else ""
        rows = _print(
            f"distributed, processes over mosquitto ({wall:.0f} s wall, load {load0} -> {os.getloadavg()}{loss})", pm, base
        )
        lag = _real_time(sw / "logs", scn, res.mission, res.extra.get("header", {}).get("t0"))
        s = pm.get("perception", {}).get("recon_agents", {})
        for name, st in s.items():
            print(
                f"  {name} ({st.get('detector')}): rate {st['detection_rate_hz']} Hz, latency p50 {st['latency_p50_s']} s, "
                f"p99 {st['latency_p99_s']} s, processing p50 {st.get('process_p50_s')} s"
            )
        flagged = _flag_times(sw / "logs", out_dir, res.mission, kill) if kill else None
        budget = _cpu_budget(pm["swarm"], res.mission, s)
        if a.out is None:
            print("  (run folder removed; --out DIR keeps it)")
        return {"groups": rows, "real_time": lag, "recon": s, "kill": flagged, "wall_s": wall, "cpu_budget": budget}


def _cpu_budget(sw: dict, mission, recon: dict) -> dict:
    """CPU seconds per simulated second of each process kind (each process's own ``getrusage`` over the
    mission, mosquitto's from ``/proc``): load-independent, so the sum says whether the run can keep real
    time on an idle machine of ``os.cpu_count()`` cores."""
    kinds: dict[str, list[float]] = {}
    threads: dict[str, dict[str, float]] = {}
    for i, name in enumerate(mission.ids):
        c = (sw.get("agents", {}).get(name) or {}).get("cpu")
        if not c or c.get("cpu_per_sim_s") is None:
            continue
        kind = "hunter" if mission.hunter[i] else f"recon ({(recon.get(name) or {}).get('detector', '?')})"
        kinds.setdefault(kind, []).append(c["cpu_per_sim_s"])
        if not mission.hunter[i]:
            threads[name] = {k: round(v / max(c["sim_s"], 1e-9), 4) for k, v in c.get("threads_cpu_s", {}).items()}
    g = (sw.get("ground_station") or {}).get("cpu")
    if g and g.get("cpu_per_sim_s") is not None:
        kinds["ground station"] = [g["cpu_per_sim_s"]]
    b = sw.get("broker_cpu")
    if b and b.get("cpu_per_sim_s") is not None:
        kinds["broker (mosquitto)"] = [b["cpu_per_sim_s"]]
    rows = {
        k: {"n": len(v), "mean": float(np.mean(v)), "max": float(np.max(v)), "sum": float(np.sum(v))} for k, v in kinds.items()
    }
    total = sum(r["sum"] for r in rows.values())
    print(f"  CPU budget (CPU s per simulated s; {os.cpu_count()} cores available):")
    for k, r in rows.items():
        print(f"    {k:24s} n={r['n']}  each {r['mean']:.3f} (max {r['max']:.3f})  sum {r['sum']:.3f}")
    print(f"    {'total':24s} {total:.3f} cores" + (f"  (recon threads per sim s: {threads})" if threads else ""))
    return {"kinds": rows, "total_cores": total, "recon_threads": threads}


def _real_time(logs: Path, scn, mission, t0: float | None) -> dict:
    """Every agent's period starts against the mission's schedule (``start[k] − (t0 + kT)``, ``start``
    the clock at the period's start, before its inbox and its 20 ms gather wait; t0 the recording's
    mission start; without it, the agent's first period) and its overruns. (Logs without ``start``: the
    clock at the control evaluation less the gather wait.)"""
    T = scn.control.period_s
    lags, ctl, over, n = [], [], 0, 0
    worst = ("", 0.0)
    for i in range(mission.n):
        p = logs / f"agent-{i}.npz"
        js = logs / f"agent-{i}.json"
        if not p.exists():
            continue
        with np.load(p) as z:
            kd = int(z["k_done"])
            wc = z["wall"][:kd]
            if "start" in z.files and (z["start"][:kd] > 0).any():
                w = z["start"][:kd]
            else:
                w = np.where(wc > 0, wc - 0.020, 0.0)
        ks = np.nonzero(w > 0)[0]
        if not len(ks):
            continue
        w = w[ks]
        sched = (w[0] - T * ks[0] if t0 is None else float(t0)) + T * ks
        lag = w - sched
        lags.append(lag)
        ctl.append(wc[ks] - sched)
        s = json.loads(js.read_text()) if js.exists() else {}
        over += int(s.get("overruns", 0))
        n += len(w)
        if lag.max() > worst[1]:
            worst = (mission.ids[i], float(lag.max()))
    if not lags:
        return {}
    al = np.concatenate(lags)
    kept = bool(np.percentile(al, 99) < T and over <= 0.01 * n)
    r = {
        "lag_p50_s": float(np.percentile(al, 50)),
        "lag_p99_s": float(np.percentile(al, 99)),
        "lag_max_s": float(al.max()),
        # the clock at the control evaluation against the schedule (gather wait included; the figure the
        # README quoted before 2026-12-15 18:00 UTC as "period-start lag")
        "control_lag_p50_s": float(np.percentile(np.concatenate(ctl), 50)),
        "control_lag_p99_s": float(np.percentile(np.concatenate(ctl), 99)),
        "worst_agent": worst[0],
        "overruns": over,
        "periods": n,
        "kept_real_time": kept,
    }
    print(
        f"  real time: {'kept' if kept else 'NOT kept'} (period start lag p50 {r['lag_p50_s']:.3f} s, p99 {r['lag_p99_s']:.3f} s, "
        f"max {r['lag_max_s']:.3f} s on {worst[0]}; {over} overruns in {n} agent-periods; kept = p99 < T and ≤ 1 % overruns; "
        f"control evaluation against the schedule p50 {r['control_lag_p50_s']:.3f} s, p99 {r['control_lag_p99_s']:.3f} s)"
    )
    return r


def _flag_times(logs: Path, out_dir: Path, mission, kill) -> dict:
    """After a reconnaissance agent is killed at T: when each hunter's own target went lost/back (its
    events) and the ground station's target_lost events (its summary), in mission time."""
    r, tk = kill
    ev = {}
    for i in np.nonzero(mission.hunter)[0]:
        js = logs / f"agent-{i}.json"
        if not js.exists():
            continue
        s = json.loads(js.read_text())
        es = [e for e in s.get("events", []) if e.get("event") in ("target_lost", "target_back")]
        ev[mission.ids[i]] = [(e["event"], None if e.get("t") is None else round(float(e["t"]), 2)) for e in es]
    print(f"  killed {mission.ids[r]} at {tk} s; hunters' target events: {ev}")
    gs = out_dir / "swarm" / "ground.json"
    if gs.exists():
        g = json.loads(gs.read_text())
        lost = [e for e in g.get("events", []) if str(e.get("event", "")) in ("target_lost", "target_back")]
        print(f"  ground station target events: {lost[:6]}")
        ev["ground"] = lost
    return ev


def yolo_figure(seconds: float, seed: int) -> dict:
    """r2 with the int8 YOLO model on its synthetic source, the perception in its own thread (as in the
    agent process), its vehicle fed by the agent's own 20 Hz loop on the wall clock."""
    from encircle.comms.transport import InProcessBus
    from encircle.config.scenario import load_scenario
    from encircle.swarm.agent import Agent, AgentOptions

    scn = load_scenario(
        "paper-localize-track",
        {"seed": seed, "duration_s": seconds + 1.0, "perception.detector": "yolo", "perception.yolo.sources": ["r2"]},
    )
    bus = InProcessBus(time.time)
    a = Agent(scn, 1, bus.endpoint("r2"), AgentOptions(targets="fused", recon_thread=True))
    a.start(time.time())
    a.start_recon_thread()
    T = scn.control.period_s
    k = 0
    end = a._start_time() + seconds
    while time.time() < end:
        ref = a._start_time() + k * T
        if time.time() < ref:
            time.sleep(ref - time.time())
        a.process()
        a.begin_period(k)
        a.control(k, a.table.view(ref))
        k += 1
    a.stop_recon()
    s = a.recon.summary() if a.recon is not None else {}
    print(
        f"\nYOLO (int8, synthetic source, r2, {seconds:.0f} s wall): {s['frames']} frames, detection rate "
        f"{s['detection_rate_hz']} Hz, latency p50 {s['latency_p50_s']} s, p99 {s['latency_p99_s']} s, "
        f"processing p50 {s['process_p50_s']} s; frames superseded (newest wins) {s['frames_source']['dropped']}; "
        f"load {os.getloadavg()}"
    )
    lat = np.array(a.recon.stats.latency_s) if a.recon is not None else np.zeros(0)
    s["latency_mean_s"] = float(lat.mean()) if len(lat) else None
    return s


if __name__ == "__main__":
    main()
