"""The full-rate distance check of the simulator: nearest neighbour per agent and pairs closer than
``Rs`` / the contact distance (collision metrics, docs/design.md §5)."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import cKDTree

LARGE_SWARM = 2000  # above this many agents the distance check uses the numba spatial hash (if numba is there)
NEAR_RADIUS_M = 4.0  # the first hash search radius (cells of this side: few candidates per agent)
NEAREST_RADIUS_M = 10.0  # the second, for the agents the first left alone; beyond it the k-d tree
PAIR_SKIN_M = 1.0  # the per-pair minima's Verlet skin: records 50 ms apart at ≤ 3 m/s rebuild every 3 or more


class PairCandidates:
    """The candidate pairs ``(i, j)``, i < j, ``(P, 2)`` in no particular order, of one swarm over its
    records: every pair within ``radius`` and perhaps some beyond (the caller keeps ``d ≤ radius``) —
    what :class:`~encircle.sim.reduce.PairMinima` looks at per logged record. Small swarms: the k-d
    tree's ``query_pairs``; large ones: a Verlet list (:class:`encircle.kernels.fast.VerletPairs`,
    rebuilt by the spatial hash only when an agent has moved half its skin), so most records cost
    no search at all."""

    def __init__(self, radius: float):
        self.radius = float(radius)
        self._verlet: Any = None  # encircle.kernels.fast.VerletPairs once used (numba is optional)

    @property
    def version(self) -> int | None:
        """Changes when the Verlet list is rebuilt (the same list, the same array, until then); None for the
        k-d tree, whose pairs are new every call."""
        return None if self._verlet is None else self._verlet.rebuilds

    def __call__(self, pos: np.ndarray) -> np.ndarray:
        if len(pos) > LARGE_SWARM:
            try:
                from encircle.kernels.fast import VerletPairs
            except ImportError:  # pragma: no cover - numba not installed
                pass
            else:
                if self._verlet is None:
                    self._verlet = VerletPairs(self.radius, PAIR_SKIN_M)
                return self._verlet.pairs(pos)
        return cKDTree(pos).query_pairs(self.radius, output_type="ndarray")


class NearestCheck:
    """:func:`nearest_and_close_pairs` of one swarm period after period (the simulator's distance check): for
    large swarms the first pass searches Verlet neighbour lists kept between calls
    (:class:`encircle.kernels.fast.NearestLists`, rebuilt by the hash only when an agent has moved half
    the skin) instead of the hash every period. The same numbers as the function, call for call."""

    def __init__(self, Rs: float, contact: float):
        self.Rs, self.contact = float(Rs), float(contact)
        self._lists: Any = None

    def __call__(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, int]:
        if len(pos) > LARGE_SWARM:
            try:
                from encircle.kernels.fast import NearestLists
            except ImportError:  # pragma: no cover - numba not installed
                pass
            else:
                r1 = max(NEAR_RADIUS_M, self.Rs, self.contact)
                if self._lists is None or self._lists.radius != r1:
                    self._lists = NearestLists(r1)
                return _close_pairs(pos, self.Rs, self.contact, r1, *self._lists(pos, self.Rs, self.contact))
        return nearest_and_close_pairs(pos, self.Rs, self.contact)


def _close_pairs(pos, Rs, contact, r1, nn, nb, c_rs, c_contact) -> tuple[np.ndarray, np.ndarray, int, int]:
    """The hash path of :func:`nearest_and_close_pairs` after its first pass ``(nn, nb, c_rs, c_contact)``
    within ``r1``: the wider search for the agents left alone, and the counts."""
    from encircle.kernels.fast import fast_nearest_of

    far = np.flatnonzero(nb < 0)
    if len(far):
        d, j = fast_nearest_of(pos, max(NEAREST_RADIUS_M, r1), far)
        nn[far], nb[far] = d, j
        far = far[j < 0]
        if len(far):
            dd, ii = cKDTree(pos).query(pos[far], k=2)
            nn[far], nb[far] = dd[:, 1], ii[:, 1]
    low = nn.min()
    n1 = c_rs if low < Rs else 0
    n2 = c_contact if low < Rs and low < contact else 0
    return nn, nb, n1, n2


def nearest_and_close_pairs(pos: np.ndarray, Rs: float, contact: float) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Per agent: distance to and index of the nearest other agent; and the numbers of pairs closer than
    ``Rs`` and ``contact``. k-d tree (scipy) for small swarms. For large ones the numba spatial hash
    (O(N) per period, no tree build, parallel on ``PARALLEL_MIN_N`` agents and more): one pass within
    ``max(NEAR_RADIUS_M, Rs, contact)`` finds every agent's nearest neighbour that close and counts the
    pairs, a second within ``NEAREST_RADIUS_M`` only for the agents left without one, and the k-d tree
    only for those with nobody within that either. The same distances and counts as the k-d tree
    (of equally near neighbours the hash reports the lowest index)."""
    N = len(pos)
    if N > LARGE_SWARM:
        try:
            from encircle.kernels.fast import fast_nearest_counts

            have_kernels = True
        except ImportError:  # pragma: no cover - numba not installed
            have_kernels = False
        if have_kernels:
            r1 = max(NEAR_RADIUS_M, Rs, contact)
            return _close_pairs(pos, Rs, contact, r1, *fast_nearest_counts(pos, r1, Rs, contact))
    tree = cKDTree(pos)
    dd, ii = tree.query(pos, k=2)
    nn, nb = dd[:, 1], ii[:, 1]
    n1 = n2 = 0
    if nn.min() < Rs:
        n1 = len(tree.query_pairs(Rs, output_type="ndarray"))
        if nn.min() < contact:
            n2 = len(tree.query_pairs(contact, output_type="ndarray"))
    return nn, nb, n1, n2
