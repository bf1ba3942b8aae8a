"""A scenario of any size for the runner benchmarks (``encircle bench --runner``): N hunters in G groups,
one moving target per group — what a user at scale runs, through the scenario format and ``simulate()``.

Layout (chosen here, the paper has no such experiment): the targets on a square grid ``target_spacing_m``
apart (60 m), each a ``smooth_random`` wander (seed = its index) around the same mean velocity
(0.3, 0.2) m/s, so the grid drifts as a whole and no two groups meet; each group's hunters start on a
3 m grid centred on their target at 10 m altitude (nobody within Rc at the start) and fly out to a circle
of radius ``max(4, 3 n_g / 2π)`` m around it (adjacent slots ≥ 3 m apart, outside Rc = 2.2 m); ring
topology, every hunter pinned, gains designed for η = 1, optimal slot assignment at the phase start,
speed cap 3 m/s; the compiled kernels (``vehicle.backend`` and ``avoidance.backend`` numba), rigid body,
no figures or animation. A second phase from ``duration_s / 2`` on (``two_phases``) switches every group to
an arc behind its target with a new optimal assignment.
"""

from __future__ import annotations

import math

import numpy as np


def swarm_scenario(
    n: int,
    groups: int | None = None,
    duration_s: float = 10.0,
    seed: int = 0,
    target_spacing_m: float = 60.0,
    backend: str = "numba",
    two_phases: bool = False,
    law: str = "default",
) -> dict:
    """The raw scenario mapping (``load_scenario_dict`` validates it) of ``n`` hunters in ``groups``
    groups (default: groups of 20, at least one); groups differ in size by at most one. ``law``: ``default``
    (the scenario format's defaults: safety layer and deadlock resolution on) or ``paper`` (``avoidance.safety:
    none``, deadlock resolution off: the paper's law, which the bench harness's kernels time)."""
    if law not in ("default", "paper"):
        raise ValueError(f"swarm_scenario: law must be default or paper, not {law!r}")
    G = max(1, n // 20) if groups is None else int(groups)
    if not 1 <= G <= n:
        raise ValueError(f"swarm_scenario: groups must be 1 .. n ({G} for n = {n})")
    sizes = np.full(G, n // G)
    sizes[: n % G] += 1
    side = math.ceil(math.sqrt(G))
    agents, grps, targets, form0, form1 = [], [], [], {}, {}
    k = 0
    for g in range(G):
        tn, te = target_spacing_m * (g // side), target_spacing_m * (g % side)
        tid, gid = f"T{g}", f"G{g}"
        targets.append(
            {
                "id": tid,
                "trajectory": {
                    "type": "smooth_random",
                    "start_m": [tn, te],
                    "mean_velocity_mps": [0.3, 0.2],
                    "wander_speed_mps": 0.2,
                    "seed": g,
                },
            }
        )
        m = int(sizes[g])
        cols = math.ceil(math.sqrt(m))
        rows = math.ceil(m / cols)
        ids = []
        for j in range(m):
            r, c = divmod(j, cols)
            ids.append(f"h{k}")
            agents.append(
                {"id": f"h{k}", "start_m": [tn + 3.0 * (r - (rows - 1) / 2), te + 3.0 * (c - (cols - 1) / 2)], "altitude_m": 10.0}
            )
            k += 1
        grps.append({"id": gid, "target": tid, "agents": ids, "topology": "ring" if m > 1 else "none", "pinning": "all"})
        radius = max(4.0, 3.0 * m / (2 * math.pi))
        form0[gid] = {"type": "circle", "radius_m": round(radius, 3), "phase_deg": 0.0}
        form1[gid] = {"type": "arc_behind", "radius_m": round(radius, 3), "span_deg": 300.0}
    phases = [{"t_start_s": 0.0, "speed_cap_mps": 3.0, "assignment": "optimal", "formations": form0}]
    if two_phases:
        phases.append({"t_start_s": duration_s / 2, "speed_cap_mps": 3.0, "assignment": "optimal", "formations": form1})
    return {
        "name": f"swarm-{n}-hunters-{G}-groups",
        "description": f"{n} hunters in {G} groups, one moving target each (encircle bench --runner)",
        "seed": seed,
        "duration_s": float(duration_s),
        "vehicle": {"model": "rigid_body", "backend": backend},
        "avoidance": {"method": "hooke", "form": "paper", "Rc_m": 2.2, "Rs_m": 1.3, "backend": backend}
        | ({"safety": "none", "deadlock": {"enabled": False}} if law == "paper" else {}),
        "control": {"gains": {"eta": 1.0}},
        "targets": targets,
        "agents": agents,
        "groups": grps,
        "phases": phases,
        "log": {"plots": False, "animation": False},
    }
