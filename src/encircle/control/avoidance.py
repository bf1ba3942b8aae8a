"""Hooke's-law collision avoidance with damping (paper Eq. 5, sign corrected; DESIGN §3.2).

For agent i and a neighbour j: ``p_ji = p_j − p_i``, ``d = |p_ji|``, ``n = p_ji / d`` (unit vector
from i towards j), ``v_ji = v_j − v_i`` and the range rate ``ḋ = n · v_ji``::

    d > Rc:              u_ij = 0
    d ≤ Rc and ḋ ≤ 0:    u_ij = −α / (d − Rs)² · n + β v_ji     (approaching: spring + damper)
    d ≤ Rc and ḋ > 0:    u_ij = −α / (d − Rs)² · n              (moving apart: spring only)

The paper prints ``+α …``, which would pull i towards j; the force must push i away, hence ``−n``.
The paper's case split "p_ji ≤ 0" is the range rate ``ḋ``.

Forms
-----
``paper``
    Eq. 5 as printed (with the sign fix). The spring jumps from ``α/(Rc−Rs)²`` to 0 at ``d = Rc``
    (12.3 m/s² with the paper's values).
``continuous``
    The spring is shifted so it vanishes at ``Rc``: ``α [1/(d−Rs)² − 1/(Rc−Rs)²]``, and the damper is
    faded in linearly from 0 at ``Rc`` to full at ``Rs``. The command is continuous in ``d``.

Both are finite at ``d → Rs``: ``d − Rs`` is bounded below by ``min_gap``. The total command is
saturated later (:mod:`encircle.control.limits`).

Two entry points share one pairwise kernel:

* :func:`hooke_pair_accel` – the force on receivers from a list of (receiver, neighbour) edges. This
  is what an agent evaluates on the neighbour states it *received* (simulator or MQTT).
* :func:`hooke_swarm` – all agents at once from true/shared states, finding only the pairs within
  ``Rc`` with a k-d tree (``scipy.spatial.cKDTree.query_pairs``): O(N log N) time and O(pairs) memory.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

Form = Literal["paper", "continuous"]


@dataclass(frozen=True)
class HookeParams:
    """Parameters of Eq. 5. Defaults are the paper's (Section 4.2)."""

    Rc: float = 2.2  # m, range at which avoidance starts
    Rs: float = 1.3  # m, safety distance (singularity of the spring)
    alpha: float = 10.0  # m³/s², spring coefficient
    beta: float = 2.0  # 1/s, damping coefficient
    form: Form = "paper"
    min_gap: float = 0.02  # m, lower bound on d − Rs that keeps the spring finite

    def __post_init__(self) -> None:
        if not (self.Rs > 0 and self.Rc > self.Rs):
            raise ValueError(f"need 0 < Rs < Rc, got Rs={self.Rs}, Rc={self.Rc}")
        if self.alpha < 0 or self.beta < 0 or self.min_gap <= 0:
            raise ValueError("alpha, beta must be >= 0 and min_gap > 0")
        if self.form not in ("paper", "continuous"):
            raise ValueError(f"unknown Hooke form {self.form!r}")


def hooke_pair_terms(p_ji: np.ndarray, v_ji: np.ndarray, prm: HookeParams) -> np.ndarray:
    """Eq. 5 for E pairs: the acceleration ``u_ij`` on i given ``p_ji`` and ``v_ji`` (both ``(E, 3)``).

    Pairs with ``d > Rc`` (or coincident points, ``d = 0``) give 0.
    """
    p_ji = np.asarray(p_ji, dtype=float)
    v_ji = np.asarray(v_ji, dtype=float)
    d = np.sqrt(np.einsum("ij,ij->i", p_ji, p_ji))
    inside = (d <= prm.Rc) & (d > 0)
    safe_d = np.where(d > 0, d, 1.0)
    n = p_ji / safe_d[:, None]
    ddot = np.einsum("ij,ij->i", n, v_ji)
    gap = np.maximum(d - prm.Rs, prm.min_gap)
    spring = prm.alpha / gap**2
    if prm.form == "continuous":
        spring = spring - prm.alpha / (prm.Rc - prm.Rs) ** 2
        fade = np.clip((prm.Rc - d) / (prm.Rc - prm.Rs), 0.0, 1.0)
    else:
        fade = np.ones_like(d)
    u = -spring[:, None] * n
    approaching = inside & (ddot <= 0)
    u = u + np.where(approaching, prm.beta * fade, 0.0)[:, None] * v_ji
    u[~inside] = 0.0
    return u


def hooke_pair_accel(
    recv_index: np.ndarray,
    own_pos: np.ndarray,
    own_vel: np.ndarray,
    nb_pos: np.ndarray,
    nb_vel: np.ndarray,
    prm: HookeParams,
    n_receivers: int,
) -> np.ndarray:
    """``Σ_j u_ij`` per receiver from an edge list (Eq. 5 summed over received neighbours).

    ``recv_index (E,)`` says which receiver (row of ``own_pos (M, 3)``) each edge belongs to;
    ``nb_pos, nb_vel (E, 3)`` are the neighbour states as that receiver has them.
    Returns ``(M, 3)``.
    """
    recv_index = np.asarray(recv_index, dtype=np.intp)
    out = np.zeros((n_receivers, 3))
    if recv_index.size == 0:
        return out
    p_ji = nb_pos - own_pos[recv_index]
    v_ji = nb_vel - own_vel[recv_index]
    u = hooke_pair_terms(p_ji, v_ji, prm)
    np.add.at(out, recv_index, u)
    return out


def pairs_within(pos: np.ndarray, radius: float) -> np.ndarray:
    """All unordered pairs ``(i, j), i < j`` with ``|p_i − p_j| ≤ radius``, shape ``(P, 2)``."""
    if len(pos) < 2:
        return np.empty((0, 2), dtype=np.intp)
    return cKDTree(pos).query_pairs(radius, output_type="ndarray")


def hooke_swarm(pos: np.ndarray, vel: np.ndarray, prm: HookeParams, pairs: np.ndarray | None = None) -> np.ndarray:
    """``Σ_j u_ij`` for every agent of a swarm whose states everyone shares (Eq. 5).

    Only the pairs within ``Rc`` are evaluated. ``u_ji = −u_ij`` (both terms are odd in the pair),
    so each pair is computed once and applied to both agents.
    """
    N = len(pos)
    out = np.zeros((N, 3))
    if pairs is None:
        pairs = pairs_within(pos, prm.Rc)
    if len(pairs) == 0:
        return out
    i, j = pairs[:, 0], pairs[:, 1]
    u = hooke_pair_terms(pos[j] - pos[i], vel[j] - vel[i], prm)
    np.add.at(out, i, u)
    np.add.at(out, j, -u)
    return out
