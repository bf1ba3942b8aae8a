"""The two crossings of issue 12 as scenario mappings (for ``load_scenario_dict``), used by the safety
benchmark (:mod:`encircle.experiments.bench_safety`) and the safety tests:

* :func:`antipodal` — N hunters on a circle around a static target, each sent to the opposite slot
  (``assignment: given``): every path goes through the centre;
* :func:`grid_groups` — many groups of hunters starting on a square grid, each group encircling its own
  static target (optimal assignment), the targets on a grid of their own.
"""

from __future__ import annotations

import math


def _base(name: str, duration_s: float, cap: float, safety: str, backend: str) -> dict:
    return {
        "name": name,
        "seed": 1,
        "duration_s": duration_s,
        "vehicle": {"model": "rigid_body", "backend": backend},
        "avoidance": {"method": "hooke", "form": "paper", "Rc_m": 2.2, "Rs_m": 1.3, "safety": safety, "backend": backend},
        "noise": {"position_sigma_m": [0.02, 0.03], "velocity_sigma_mps": 0.02},
        "control": {"gains": {"eta": 1.0}},
        "log": {"animation": False, "plots": False},
    }


def antipodal(
    n: int = 24,
    radius_m: float = 12.0,
    cap: float = 1.2,
    safety: str = "braking-barrier",
    duration_s: float = 40.0,
    backend: str = "numpy",
) -> dict:
    """N hunters on a circle of ``radius_m``, hunter k starting opposite its slot k (issue 12's first example)."""
    d = _base(f"antipodal-{n}", duration_s, cap, safety, backend)
    agents = []
    for k in range(n):
        a = math.radians(180.0 + 360.0 * k / n)
        agents.append({"id": f"h{k}", "start_m": [radius_m * math.cos(a), radius_m * math.sin(a)], "altitude_m": 5.0})
    d |= {
        "targets": [{"id": "T1", "trajectory": {"type": "static", "position_m": [0.0, 0.0]}}],
        "agents": agents,
        "groups": [{"id": "G1", "target": "T1", "agents": [a["id"] for a in agents], "topology": "ring", "pinning": "all"}],
        "phases": [
            {
                "t_start_s": 0.0,
                "speed_cap_mps": cap,
                "assignment": "given",
                "formations": {"G1": {"type": "circle", "radius_m": radius_m}},
            }
        ],
    }
    return d


def grid_groups(
    n_groups: int = 50,
    per_group: int = 20,
    spacing_m: float = 2.6,
    radius_m: float = 12.0,
    cap: float = 3.0,
    safety: str = "braking-barrier",
    duration_s: float = 30.0,
    backend: str = "numba",
) -> dict:
    """``n_groups × per_group`` hunters on a square grid ``spacing_m`` apart (row-major, a group is
    ``per_group`` consecutive hunters), each group encircling its own static target on a circle of
    ``radius_m`` with optimal assignment; the targets lie on a grid ``2 radius_m + 2`` m apart centred
    on the start grid (issue 12's second example)."""
    d = _base(f"grid-{n_groups}x{per_group}", duration_s, cap, safety, backend)
    n = n_groups * per_group
    cols = math.ceil(math.sqrt(n))
    agents = []
    for k in range(n):
        r, c = divmod(k, cols)
        agents.append({"id": f"h{k}", "start_m": [r * spacing_m, c * spacing_m], "altitude_m": 5.0})
    rows = math.ceil(n / cols)
    tc = math.ceil(math.sqrt(n_groups))
    tr = math.ceil(n_groups / tc)
    step = 2 * radius_m + 2.0
    c0 = ((rows - 1) * spacing_m / 2 - (tr - 1) * step / 2, (cols - 1) * spacing_m / 2 - (tc - 1) * step / 2)
    targets, groups, forms = [], [], {}
    for g in range(n_groups):
        r, c = divmod(g, tc)
        targets.append({"id": f"T{g}", "trajectory": {"type": "static", "position_m": [c0[0] + r * step, c0[1] + c * step]}})
        members = [f"h{k}" for k in range(g * per_group, (g + 1) * per_group)]
        groups.append({"id": f"G{g}", "target": f"T{g}", "agents": members, "topology": "ring", "pinning": "all"})
        forms[f"G{g}"] = {"type": "circle", "radius_m": radius_m}
    d |= {
        "targets": targets,
        "agents": agents,
        "groups": groups,
        "phases": [{"t_start_s": 0.0, "speed_cap_mps": cap, "assignment": "optimal", "formations": forms}],
    }
    return d
