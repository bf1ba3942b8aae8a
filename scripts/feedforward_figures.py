"""Target-acceleration feed-forward off / on (``control.target_accel_feedforward``, issue 14), single process.

    python scripts/feedforward_figures.py [CASE ...]

Cases: a target circling at 0.3 rad/s and 3 m/s (``paper-encircle-5v1``'s hunters, no speed cap, 30 s);
``paper-encircle-5v1``; ``paper-formation-change``; ``paper-localize-track`` (30 s) with its default
constant-velocity filter (which estimates no acceleration) and with the constant-acceleration filter
(whose estimate is fed forward by its confident part, perception/fusion.py ``confident_acceleration``).
Per case and setting: minimum distance, collisions, per group encirclement time and max / mean / final
tracking error.
"""

from __future__ import annotations

import os
import sys
import time

TURN = {
    "duration_s": 30.0,
    "phases.0.speed_cap_mps": None,
    "targets.0.trajectory": {"type": "circle", "center_m": [0.0, 10.0], "radius_m": 10.0, "speed_mps": 3.0, "phase_deg": -90.0},
}
CASES = {
    "turning": ("paper-encircle-5v1", TURN),
    "paper-encircle-5v1": ("paper-encircle-5v1", {}),
    "paper-formation-change": ("paper-formation-change", {}),
    "paper-localize-track-cv": ("paper-localize-track", {"duration_s": 30.0}),
    "paper-localize-track-ca": ("paper-localize-track", {"duration_s": 30.0, "perception.filter.model": "ca"}),
}


def _r(x):
    return None if x is None else round(x, 4)


def main() -> None:
    from encircle.config.scenario import load_scenario
    from encircle.experiments.metrics import compute_metrics
    from encircle.sim.runner import simulate

    print(f"load average {os.getloadavg()}")
    for name in sys.argv[1:] or list(CASES):
        scen, over = CASES[name]
        for ff in (False, True):
            scn = load_scenario(scen, {**over, "control.target_accel_feedforward": ff})
            t = time.perf_counter()
            m = compute_metrics(simulate(scn))
            gs = "; ".join(
                f"{g.get('id')}: enc {g['encirclement_time_s']} max {_r(g['max_tracking_error_m'])} "
                f"mean {_r(g['mean_tracking_error_m'])} final {_r(g.get('final_tracking_error_m'))}"
                for g in m["groups"]
            )
            print(
                f"{name:24s} feed-forward {'on ' if ff else 'off'} min distance {m['min_distance_m']:.4f} m, "
                f"collisions {m['collisions']} | {gs} ({time.perf_counter() - t:.0f} s wall)",
                flush=True,
            )


if __name__ == "__main__":
    main()
