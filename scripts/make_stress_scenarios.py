#!/usr/bin/env python
"""Write the shipped stress scenarios (issue 12) into ``src/encircle/scenarios/``.

Each geometry is written twice, at the paper's speed cap (1.2 m/s, ``-v1.2``) and at 3 m/s (``-v3``):

* ``stress-antipodal-N``: N = 8, 16, 32, 64 hunters on a circle, each sent to the antipodal slot (every
  path through the centre; the symmetric swap and N-way jam at the centre);
* ``stress-head-on-lines``: two lines of 8 facing each other 20 m apart, each hunter to the mirror slot
  in the other line (8 exact head-on pairs side by side, 2.5 m apart);
* ``stress-grid-groups``: 160 hunters on a 2.6 m grid in 8 interleaved groups of 20 (neighbours belong
  to different groups), each group to a circle of 8 m about its own target 30 m from the grid centre,
  optimal assignment (neighbours fly off in different directions at once);
* ``stress-crossing-3d``: 4 streams of 4 from north, east, south and west at altitudes 0.7 m apart
  (less than Rs) converging on the centre and crossing to the opposite side.

and one tight formation (``tight-encircle-5v1``, issue 12 item 7): ``paper-encircle-5v1`` with the circle
radius 1.5 m, so adjacent slots sit 1.76 m apart, inside Rc = 2.2 m (the spring acts at the formation).

Everything else is the shipped default (rigid-body model, RTK-like noise, Eq. 5 with the paper's values).
Run it after changing a geometry: ``python scripts/make_stress_scenarios.py`` (``--check`` exits 1 if a
shipped file differs from what it would write).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import yaml

OUT = Path(__file__).resolve().parents[1] / "src" / "encircle" / "scenarios"
CAPS = {"v1.2": 1.2, "v3": 3.0}
ALT = 5.0


def _r(x: float) -> float:
    return round(float(x), 3)


def _agent(i: int, n: float, e: float, alt: float = ALT) -> dict:
    return {"id": f"h{i}", "start_m": [_r(n), _r(e)], "altitude_m": _r(alt)}


def _duration(path_m: float, cap: float) -> float:
    """Time to fly the longest path at the cap, plus room for the jam and the settling (whole seconds)."""
    return float(math.ceil(1.5 * path_m / cap + 20.0))


def _base(name: str, description: str, header: str, duration: float) -> dict:
    return {
        "_header": header,
        "name": name,
        "description": description,
        "seed": 1,
        "duration_s": duration,
        "targets": [{"id": "T", "trajectory": {"type": "static", "position_m": [0.0, 0.0]}}],
    }


def _swap_phase(cap: float, offsets: dict[str, list]) -> list:
    forms = {g: {"type": "offsets", "offsets_m": o, "frame": "world"} for g, o in offsets.items()}
    return [{"t_start_s": 0.0, "speed_cap_mps": cap, "assignment": "given", "formations": forms}]


def antipodal(n: int, tag: str, cap: float) -> dict:
    R = max(6.0, n * 3.0 / (2 * math.pi))  # start spacing about 3 m
    pts = [(R * math.cos(2 * math.pi * k / n), R * math.sin(2 * math.pi * k / n)) for k in range(n)]
    d = _base(
        f"stress-antipodal-{n}-{tag}",
        f"{n} hunters on a circle of {R:.1f} m, each to the antipodal slot, {cap} m/s cap",
        f"Stress scenario (issue 12): {n} hunters on a circle of radius {R:.2f} m (about 3 m apart), each sent to\n"
        f"the antipodal slot with the given assignment, so every path runs through the centre at once.\n"
        f"Speed cap {cap} m/s. Written by scripts/make_stress_scenarios.py.",
        _duration(2 * R, cap),
    )
    d["agents"] = [_agent(i, *pts[i]) for i in range(n)]
    d["groups"] = [{"id": "G", "target": "T", "agents": [a["id"] for a in d["agents"]], "topology": "ring"}]
    d["phases"] = _swap_phase(cap, {"G": [[_r(-p[0]), _r(-p[1])] for p in pts]})
    return d


def head_on_lines(tag: str, cap: float, n: int = 8, gap: float = 20.0, spacing: float = 2.5) -> dict:
    es = [spacing * (k - (n - 1) / 2) for k in range(n)]
    d = _base(
        f"stress-head-on-lines-{tag}",
        f"two lines of {n} pass through each other head-on, {cap} m/s cap",
        f"Stress scenario (issue 12): two lines of {n} hunters {gap:g} m apart (hunters {spacing:g} m apart in a\n"
        f"line) fly through each other: each to the mirror slot in the other line, {n} exact head-on pairs side\n"
        f"by side. Speed cap {cap} m/s. Written by scripts/make_stress_scenarios.py.",
        _duration(gap, cap),
    )
    south = [_agent(k, -gap / 2, e) for k, e in enumerate(es)]
    north = [_agent(n + k, gap / 2, e) for k, e in enumerate(es)]
    d["agents"] = south + north
    d["groups"] = [
        {"id": "S", "target": "T", "agents": [a["id"] for a in south], "topology": "ring"},
        {"id": "N", "target": "T", "agents": [a["id"] for a in north], "topology": "ring"},
    ]
    d["phases"] = _swap_phase(cap, {"S": [[_r(gap / 2), _r(e)] for e in es], "N": [[_r(-gap / 2), _r(e)] for e in es]})
    return d


def grid_groups(tag: str, cap: float, rows: int = 10, cols: int = 16, groups: int = 8, pitch: float = 2.6) -> dict:
    n = rows * cols
    R_t, r_f = 30.0, 8.0
    d = _base(
        f"stress-grid-groups-{tag}",
        f"{n} hunters on a {pitch} m grid in {groups} interleaved groups fly out to {groups} circles, {cap} m/s cap",
        f"Stress scenario (issue 12): {n} hunters start on a {rows} x {cols} grid with {pitch} m pitch; hunter k is in\n"
        f"group k mod {groups}, so grid neighbours belong to different groups and fly off in different directions.\n"
        f"Each group of {n // groups} encircles its own static target {R_t:g} m from the grid centre on a circle of\n"
        f"{r_f:g} m (slots 2.5 m apart), optimal assignment. Speed cap {cap} m/s. "
        f"Written by scripts/make_stress_scenarios.py.",
        _duration(R_t + r_f + pitch * cols / 2, cap),
    )
    agents = []
    for r in range(rows):
        for c in range(cols):
            agents.append(_agent(len(agents), pitch * (r - (rows - 1) / 2), pitch * (c - (cols - 1) / 2)))
    d["agents"] = agents
    d["targets"] = [
        {
            "id": f"T{g}",
            "trajectory": {
                "type": "static",
                "position_m": [_r(R_t * math.cos(2 * math.pi * g / groups)), _r(R_t * math.sin(2 * math.pi * g / groups))],
            },
        }
        for g in range(groups)
    ]
    d["groups"] = [
        {
            "id": f"G{g}",
            "target": f"T{g}",
            "agents": [a["id"] for k, a in enumerate(agents) if k % groups == g],
            "topology": "ring",
        }
        for g in range(groups)
    ]
    forms = {f"G{g}": {"type": "circle", "radius_m": r_f} for g in range(groups)}
    d["phases"] = [{"t_start_s": 0.0, "speed_cap_mps": cap, "assignment": "optimal", "formations": forms}]
    return d


def crossing_3d(tag: str, cap: float, per: int = 4, dist: float = 15.0, spacing: float = 2.5, dz: float = 0.7) -> dict:
    d = _base(
        f"stress-crossing-3d-{tag}",
        f"4 streams of {per} at altitudes {dz} m apart cross at the centre, {cap} m/s cap",
        f"Stress scenario (issue 12): 4 streams of {per} hunters start {dist:g} m north, east, south and west of the\n"
        f"centre at altitudes {ALT:g}, {ALT + dz:g}, {ALT + 2 * dz:g} and {ALT + 3 * dz:g} m ({dz} m apart, less than Rs)\n"
        f"and cross to the opposite side (hunters {spacing:g} m apart in a stream), so pairs meet in 3-D above the\n"
        f"centre. Speed cap {cap} m/s. Written by scripts/make_stress_scenarios.py.",
        _duration(2 * dist, cap),
    )
    agents, offs = [], []
    for s, ang in enumerate((0.0, 90.0, 180.0, 270.0)):
        a = math.radians(ang)
        u, v = (math.cos(a), math.sin(a)), (-math.sin(a), math.cos(a))
        for k in range(per):
            lat = spacing * (k - (per - 1) / 2)
            n_, e_ = dist * u[0] + lat * v[0], dist * u[1] + lat * v[1]
            agents.append(_agent(len(agents), n_, e_, ALT + s * dz))
            offs.append([_r(-dist * u[0] + lat * v[0]), _r(-dist * u[1] + lat * v[1])])
    d["agents"] = agents
    d["groups"] = [{"id": "G", "target": "T", "agents": [a["id"] for a in agents], "topology": "ring"}]
    d["phases"] = _swap_phase(cap, {"G": offs})
    return d


def tight_5v1() -> dict:
    src = yaml.safe_load((OUT / "paper-encircle-5v1.yaml").read_text())
    src["phases"][0]["formations"]["G1"]["radius_m"] = 1.5
    src["name"] = "tight-encircle-5v1"
    src["description"] = "paper-encircle-5v1 with a circle of 1.5 m: adjacent slots 1.76 m apart, inside Rc"
    src = {
        "_header": "Tight-formation comparison (issue 12 item 7): paper-encircle-5v1 with the circle radius 1.5 m, so\n"
        "adjacent slots sit 2 r sin 36° = 1.76 m apart, inside Rc = 2.2 m (above Rs = 1.3 m): the spring acts at\n"
        "the formation itself and avoidance and tracking interact as in the paper's Table 4. Everything else as in\n"
        "paper-encircle-5v1. Written by scripts/make_stress_scenarios.py.",
        **src,
    }
    return src


def scenarios() -> list[dict]:
    out = []
    for tag, cap in CAPS.items():
        out += [antipodal(n, tag, cap) for n in (8, 16, 32, 64)]
        out += [head_on_lines(tag, cap), grid_groups(tag, cap), crossing_3d(tag, cap)]
    return out + [tight_5v1()]


def render(d: dict) -> str:
    d = dict(d)
    header = d.pop("_header")
    body = yaml.safe_dump(d, sort_keys=False, default_flow_style=None, width=130)
    return "".join(f"# {line}\n" for line in header.splitlines()) + body


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if a shipped file differs from what would be written")
    ap.add_argument("--out", type=Path, default=OUT, help="folder to write to (default: the package's scenarios)")
    args = ap.parse_args(argv)
    differ = []
    for d in scenarios():
        path = args.out / f"{d['name']}.yaml"
        text = render(d)
        if args.check:
            if not path.exists() or path.read_text() != text:
                differ.append(path.name)
            continue
        path.write_text(text)
        print(f"wrote {path}")
    if differ:
        print(f"differ from the generator: {', '.join(differ)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
