"""The collision property on random dense starts and swaps at N = 8 … 32 with the default settings (issue 12):
whatever the start and the permutation, no pair-period below Rs, at the paper's 1.2 m/s and at 3 m/s."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from encircle.config.scenario import Scenario, load_scenario_dict
from encircle.sim.runner import simulate

RS = Scenario.model_fields["avoidance"].default_factory().Rs_m  # type: ignore[misc]


def _scenario(starts: np.ndarray, slots: np.ndarray, cap: float, duration: float) -> Scenario:
    """Hunters at ``starts (N, 2)`` sent to ``slots (N, 2)`` (given assignment) about a static target, every
    other setting the default (avoidance, safety, deadlock rule, noise); point-mass model to keep CI lean."""
    agents = [{"id": f"h{i}", "start_m": [float(p[0]), float(p[1])], "altitude_m": 5.0} for i, p in enumerate(starts)]
    return load_scenario_dict(
        {
            "name": "stress-property",
            "seed": 3,
            "duration_s": duration,
            "vehicle": {"model": "point_mass"},
            "targets": [{"id": "T", "trajectory": {"type": "static", "position_m": [0.0, 0.0]}}],
            "agents": agents,
            "groups": [{"id": "G", "target": "T", "agents": [a["id"] for a in agents], "topology": "ring"}],
            "phases": [
                {
                    "t_start_s": 0.0,
                    "speed_cap_mps": cap,
                    "formations": {"G": {"type": "offsets", "offsets_m": [[float(x), float(y)] for x, y in slots]}},
                }
            ],
            "log": {"animation": False, "plots": False},
        }
    )


@st.composite
def dense_starts_and_swaps(draw):
    """N = 8 … 32 hunters, either on a circle (about 3 m apart) sent to a random permutation of the circle's
    points, often the antipodal one (every path through the centre), or on a jittered grid with a pitch just
    above Rs, sent to a circle in random order; speed cap 1.2 or 3 m/s."""
    n = draw(st.integers(8, 32))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    cap = draw(st.sampled_from([1.2, 3.0]))
    R = max(6.0, n * 3.0 / (2 * np.pi))
    ring = R * np.column_stack([np.cos(2 * np.pi * np.arange(n) / n), np.sin(2 * np.pi * np.arange(n) / n)])
    if draw(st.booleans()):  # swaps on a circle
        starts = ring
        perm = (np.arange(n) + n // 2) % n if draw(st.booleans()) else rng.permutation(n)
        slots = ring[perm]
    else:  # dense grid start
        pitch = draw(st.floats(RS + 0.25, 2.6))
        cols = int(np.ceil(np.sqrt(n)))
        g = np.array([(r, c) for r in range(cols) for c in range(cols)][:n], dtype=float) * pitch
        g -= g.mean(axis=0)
        starts = g + rng.uniform(-0.1, 0.1, g.shape)  # stays > Rs apart: pitch − 0.2 ≥ Rs + 0.05
        slots = ring[rng.permutation(n)]
    return starts, slots, cap, float(np.ceil(1.5 * 2 * R / cap + 10.0))


@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(dense_starts_and_swaps())
def test_no_pair_below_rs_on_random_dense_starts_and_swaps(case):
    """With the default settings no pair-period below Rs, whatever the start and the permutation."""
    starts, slots, cap, duration = case
    res = simulate(_scenario(starts, slots, cap, duration))
    assert res.collisions_rs == 0, (
        f"N={len(starts)} cap={cap}: {res.collisions_rs} pair-periods < Rs, min {res.min_distance_m:.3f} m"
    )
    assert res.min_distance_m > RS
