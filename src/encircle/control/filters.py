"""The collision-avoidance filter interface and the Hooke filter (Eq. 35 with Eq. 5).

A filter turns the nominal (formation) command into the command that is flown,
``u = f(u_nominal, state)`` (Robotarium-style). It has two entry points with the same meaning:

* ``swarm(u_nom, pos, vel)`` — every agent, from states everyone shares (the simulator);
* ``edges(u_nom, own_pos, own_vel, recv, nb_pos, nb_vel)`` — M receivers, each from the neighbour
  states *it received* (one agent over MQTT, or a simulator with an imperfect transport).

With a perfect transport both give the same numbers (a contract test checks it for every filter).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from encircle.control.avoidance import HookeParams, hooke_pair_accel, hooke_swarm, pairs_within


@runtime_checkable
class AvoidanceFilter(Protocol):
    name: str
    sensing_range: float  # m, neighbours farther than this are ignored

    def swarm(self, u_nom: np.ndarray, pos: np.ndarray, vel: np.ndarray) -> np.ndarray: ...

    def edges(
        self, u_nom: np.ndarray, own_pos: np.ndarray, own_vel: np.ndarray, recv: np.ndarray, nb_pos: np.ndarray, nb_vel: np.ndarray
    ) -> np.ndarray: ...


class HookeFilter:
    """``U = u_nom + γ2 Σ_j u_ij`` (Eq. 35; ``u_nom`` already carries γ1)."""

    name = "hooke"

    def __init__(self, params: HookeParams, gamma2: float = 1.0):
        self.params = params
        self.gamma2 = gamma2
        self.sensing_range = params.Rc

    def swarm(self, u_nom, pos, vel):
        return u_nom + self.gamma2 * hooke_swarm(pos, vel, self.params, pairs_within(pos, self.params.Rc))

    def edges(self, u_nom, own_pos, own_vel, recv, nb_pos, nb_vel):
        return u_nom + self.gamma2 * hooke_pair_accel(recv, own_pos, own_vel, nb_pos, nb_vel, self.params, len(own_pos))


class NoAvoidance:
    """Pass-through: the nominal command is flown (used to show what avoidance prevents)."""

    name = "none"
    sensing_range = 0.0

    def swarm(self, u_nom, pos, vel):
        return u_nom.copy()

    def edges(self, u_nom, own_pos, own_vel, recv, nb_pos, nb_vel):
        return u_nom.copy()
