"""Numba kernels of the streamed outputs (``sim/tables.py``, ``sim/reduce.py``): the work the writer thread
does per logged record, in one pass over memory instead of a numpy temporary per operation. Each gives
the numpy expression it replaces to the bit (tests hold them equal)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def grid_f32(x, scale, step):
    """``(np.rint(x * scale) * step).astype(np.float32)`` for a 1-D float64 array (any stride): a Parquet
    column on its grid (``sim/tables.py`` ``_on_grid``, ``scale = 1/step``, both powers of two)."""
    n = x.shape[0]
    out = np.empty(n, dtype=np.float32)
    for k in range(n):
        out[k] = np.float32(np.rint(x[k] * scale) * step)
    return out


@njit(cache=True, nogil=True)
def pair_minima_update(P, pairs, at, D, T, radius, t):
    """One record of :class:`~encircle.sim.reduce.PairMinima` over a registered candidate list: for listed
    pair r = (i, j), ``d = |P_i − P_j|`` (the sum of squares in x, y, z order, as ``np.linalg.norm(...,
    axis=1)``); where ``d ≤ radius`` and ``d < D[at[r]]`` (strictly: the earliest time of a minimum stays),
    ``D[at[r]] = d`` and ``T[at[r]] = t``. In place."""
    for r in range(pairs.shape[0]):
        i = pairs[r, 0]
        j = pairs[r, 1]
        dx = P[i, 0] - P[j, 0]
        dy = P[i, 1] - P[j, 1]
        dz = P[i, 2] - P[j, 2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        q = at[r]
        if d <= radius and d < D[q]:
            D[q] = d
            T[q] = t
