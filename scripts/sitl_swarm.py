"""The full ``paper-encircle-5v1`` flown by five ArduCopter SITL instances over mosquitto, next to the
simulator's figures for the same scenario (docs/flight.md; the README's table comes from this script).

    python scripts/sitl_swarm.py [--out results/sitl-5v1] [--command attitude|acceleration] [--duration S]

Prints one table (simulator | SITL swarm) of encirclement time, minimum pair distance, tracking errors,
plus per agent the set-point stream (rate, p99 gap) and the command → attitude response (best correlation
and lag of commanded vs recorded roll/pitch); writes ``OUT/comparison.json``. Takes ≈ 2 min (SITL start
≈ 40 s, take-off, the mission, landing). Needs the SITL binary (../shared/sitl/arducopter,
$ENCIRCLE_SITL_BINARY or PATH) and mosquitto.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

KEYS = (
    "encirclement_time_s",
    "min_distance_m",
    "collisions",
    "max_tracking_error_m",
    "mean_tracking_error_m",
    "final_max_tracking_error_m",
    "max_roll_deg",
    "max_pitch_deg",
)


def _fmt(v) -> str:
    return "—" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v)


def _response(cmd: np.ndarray, att: np.ndarray, col: int) -> tuple[float, float]:
    best = (-1.0, 0.0)
    for lag in np.arange(0.0, 1.0, 0.02):
        meas = np.interp(cmd[:, 0] + lag, att[:, 0], att[:, col])
        c = float(np.corrcoef(cmd[:, col], meas)[0, 1])
        best = max(best, (c, float(lag)))
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="results/sitl-5v1")
    ap.add_argument("--scenario", default="paper-encircle-5v1")
    ap.add_argument("--command", choices=("attitude", "acceleration"), default="attitude")
    ap.add_argument("--duration", type=float, default=None)
    a = ap.parse_args()

    from encircle.config.scenario import load_scenario
    from encircle.experiments.metrics import compute_metrics
    from encircle.sim.runner import simulate
    from encircle.swarm.launcher import SwarmRun, run_swarm
    from encircle.swarm.sitl import SITL_MISSING, find_sitl_binary

    if find_sitl_binary() is None:
        print(SITL_MISSING, file=sys.stderr)
        return 3
    over: dict = {"vehicle.mavlink_command": a.command}
    if a.duration:
        over["duration_s"] = a.duration
    scn = load_scenario(a.scenario, over)
    out = Path(a.out)
    t = time.time()
    sim = compute_metrics(simulate(scn))
    t_sim = time.time() - t
    t = time.time()
    sw = run_swarm(SwarmRun(scn, out, vehicle="ardupilot-sitl", plots=True))
    t_sitl = time.time() - t
    load = os.getloadavg()

    rows = [(k, sim.get(k), sw.get(k)) for k in KEYS]
    print(f"{scn.name}, {scn.duration_s:g} s, command {a.command}; load average {load[0]:.1f} (2 cores)")
    print(f"{'metric':30s} {'simulator':>12s} {'SITL swarm':>12s}")
    for k, x, y in rows:
        print(f"{k:30s} {_fmt(x):>12s} {_fmt(y):>12s}")
    per_agent = {}
    logs = out / "swarm" / "logs"
    for name, s in sw["swarm"]["agents"].items():
        v = s.get("vehicle", {})
        st = v.get("setpoints", {})
        i = list(sw["swarm"]["agents"]).index(name)
        z = np.load(logs / f"agent-{i}-vehicle.npz")
        roll, pitch = _response(z["sent_att"], z["attitude"], 1), _response(z["sent_att"], z["attitude"], 2)
        per_agent[name] = {
            "stream_hz": st.get("stream", {}).get("rate_hz"),
            "stream_gap_p99_ms": 1e3 * st.get("stream", {}).get("gap_p99_s", float("nan")),
            "law_hz": st.get("law", {}).get("rate_hz"),
            "law_gap_p99_ms": 1e3 * st.get("law", {}).get("gap_p99_s", float("nan")),
            "roll_corr_lag": roll,
            "pitch_corr_lag": pitch,
            "hover_thrust": v.get("hover_thrust"),
            "landed_disarmed": any(e.get("event") == "vehicle_end" and e.get("landed") for e in s.get("events", [])),
        }
        p = per_agent[name]
        print(
            f"{name}: stream {p['stream_hz']:.1f} Hz (p99 gap {p['stream_gap_p99_ms']:.0f} ms), law {p['law_hz']:.2f} Hz "
            f"(p99 gap {p['law_gap_p99_ms']:.0f} ms); roll r={roll[0]:.2f} at {roll[1]:.2f} s, pitch r={pitch[0]:.2f} at "
            f"{pitch[1]:.2f} s; hover {p['hover_thrust']:.3f}; landed+disarmed {p['landed_disarmed']}"
        )
    doc = {
        "scenario": scn.name,
        "duration_s": scn.duration_s,
        "command": a.command,
        "load_average": load,
        "wall_s": {"simulator": t_sim, "sitl_swarm": t_sitl},
        "metrics": {k: {"simulator": x, "sitl": y} for k, x, y in rows},
        "agents": per_agent,
        "outcome": sw["swarm"].get("outcome"),
    }
    (out / "comparison.json").write_text(json.dumps(doc, indent=1, default=str))
    print(f"wall: simulator {t_sim:.1f} s, SITL swarm {t_sitl:.1f} s; {out / 'comparison.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
