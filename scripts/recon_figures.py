"""Figures of the distributed reconnaissance loop (issue 14) next to the single-process simulator.

    python scripts/recon_figures.py [--duration 60] [--seed 3] [--processes] [--yolo SECONDS]

1. single process: ``simulate(paper-localize-track)`` (the perception loop of sim/perception_loop.py);
2. distributed, in process: every agent's own code (recon agents detect, localize and filter onboard,
   hunters fuse the TARGET messages; no agent holds the truth) on an InProcessBus with a virtual clock,
   the same seed; optionally with ``--target-loss``;
3. ``--processes``: the same as separate processes over a real mosquitto (``encircle swarm``), free-running
   at 20 Hz on the wall clock;
4. ``--yolo S``: one reconnaissance agent (r2) on the synthetic source with the int8 YOLO model, its
   perception thread running for S seconds of wall time: achieved detection rate, capture→publish
   latency p50 / p99 (the machine's load is printed: it is shared).

Per group: encirclement time, mean tracking error after encirclement, raw and filtered mean localization
error (Table 3), and the ratio distributed / single process.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np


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
            for key in ("track_mean_m", "loc_filtered_mean_m"):
                if r[key] is not None and b[key]:
                    line += f"  {key}/single {r[key] / b[key]:.2f}"
        print(line)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--target-loss", type=float, default=0.0)
    ap.add_argument("--processes", action="store_true")
    ap.add_argument("--yolo", type=float, default=0.0, help="seconds of wall time for the YOLO recon figure (0: skip)")
    ap.add_argument("--yolo-group", type=int, default=0, help="also: in process with YOLO on r2, every N periods (0: skip)")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()

    from encircle.config.scenario import load_scenario
    from encircle.experiments.metrics import compute_metrics
    from encircle.sim.runner import simulate
    from encircle.swarm.agent import AgentOptions
    from encircle.swarm.launcher import in_process_result, run_in_process

    over: dict = {"duration_s": a.duration}
    if a.seed is not None:
        over["seed"] = a.seed
    scn = load_scenario("paper-localize-track", over)
    print(f"load average {os.getloadavg()}, {os.cpu_count()} cores; paper-localize-track {a.duration} s, seed {scn.seed}")
    out: dict = {"load_start": os.getloadavg(), "duration_s": a.duration, "seed": scn.seed}
    t = time.perf_counter()
    single = compute_metrics(simulate(scn))
    print(f"single process: {time.perf_counter() - t:.1f} s wall")
    base = _print("single process (sim/perception_loop.py)", single)
    out["single"] = base
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        run = run_in_process(scn, options=AgentOptions(targets="fused", target_loss=a.target_loss), record=Path(d) / "r.encrec")
        dist = compute_metrics(in_process_result(run))
        print(f"distributed in process: {time.perf_counter() - t:.1f} s wall")
    out["distributed_in_process"] = _print(
        f"distributed, in process (no truth in any agent; {a.target_loss:.0%} of the estimates lost)", dist, base
    )
    if a.processes:
        from encircle.swarm.launcher import SwarmRun, run_swarm

        with tempfile.TemporaryDirectory() as d:
            cfg = SwarmRun(scn, Path(d) / "run", plots=False, agent_args=["--targets", "fused"])
            try:
                pm = run_swarm(cfg)
                out["distributed_processes"] = _print("distributed, processes over mosquitto", pm, base)
                rec = {k: v for k, v in pm.get("perception", {}).get("recon_agents", {}).items()}
                for name, s in rec.items():
                    print(
                        f"  {name}: rate {s['detection_rate_hz']} Hz, latency p50 {s['latency_p50_s']} s, p99 {s['latency_p99_s']} s"
                    )
            except RuntimeError as exc:
                print(f"distributed, processes: failed: {str(exc)[:400]}")
                out["distributed_processes"] = str(exc)[:400]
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
