"""Issue 12's two crossings with the paper's law (avoidance.safety: none) and the default safety layer:
pair-periods below Rs, minimum distance, encirclement time, interventions (rigid body, default noise).

    python scripts/safety_examples.py            # both examples (the 1,000-agent one takes minutes)
    python scripts/safety_examples.py --quick    # the 24-agent antipodal swap only
"""

from __future__ import annotations

import argparse
import os
import time

from encircle.config.scenario import load_scenario_dict
from encircle.experiments.metrics import compute_metrics
from encircle.experiments.safety_cases import antipodal, grid_groups
from encircle.sim.runner import simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="the antipodal swap only")
    ap.add_argument("--grid-duration", type=float, default=20.0, help="simulated seconds of the 1,000-agent run")
    a = ap.parse_args()
    cases = [("24 antipodal, 1.2 m/s", lambda s: antipodal(24, 12.0, 1.2, s))]
    if not a.quick:
        cases.append(("1000 = 50 × 20 on a 2.6 m grid, 3 m/s", lambda s: grid_groups(safety=s, duration_s=a.grid_duration)))
    print(f"# load {os.getloadavg()[0]:.1f}")
    print("| case | safety | pair-periods below Rs | min distance (m) | encirclement (s) | interventions | wall (s) |")
    print("|---|---|---|---|---|---|---|")
    for name, make in cases:
        for safety in ("none", "braking-barrier"):
            t = time.perf_counter()
            res = simulate(load_scenario_dict(make(safety)))
            m = compute_metrics(res)
            av = m["avoidance"]
            print(
                f"| {name} | {safety} | {res.collisions_rs} | {res.min_distance_m:.4f} | {m.get('encirclement_time_s')} | "
                f"{av.get('safety_interventions', '-')} | {time.perf_counter() - t:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
