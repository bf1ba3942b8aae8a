"""The simulated vehicle of the simulator behind the :class:`~encircle.flight.link.VehicleLink` interface:
the scenario's vehicle model (``sim.mission.make_vehicle``, N = 1) advanced one period per command, measured
by ``sim.sensors.OwnStateSensor``. It is airborne at its start point from the start (no takeoff), and it
does not fly modes by itself: the agent flies landing, return and hold with the law."""

from __future__ import annotations

import numpy as np

from encircle.config.scenario import Scenario
from encircle.control.law import Command
from encircle.dynamics.base import SwarmState
from encircle.flight.link import OwnFix, VehicleEvent, VehicleStatus
from encircle.sim.mission import make_vehicle
from encircle.sim.sensors import OwnStateSensor

#: a landing vehicle below this height (m) has touched down
TOUCHDOWN_HEIGHT_M = 0.05


class SimulatedVehicle:
    kind = "sim"
    flies_modes = False

    def __init__(self, scn: Scenario, start_pos: np.ndarray, yaw: float, rng: np.random.Generator):
        self.T = scn.control.period_s
        self.model = make_vehicle(scn)
        self.model.reset()
        self.state = SwarmState.at_rest(np.asarray(start_pos, float).reshape(1, 3), np.array([yaw], float))
        self.sensor = OwnStateSensor(scn.noise, 1, rng, self.T)
        self.max_attitude_step = np.zeros(2)
        self._events: list[VehicleEvent] = []
        self._landing = False
        self._landed = False
        self._t = 0.0

    def connect(self, timeout_s: float = 60.0) -> None:
        pass

    def prepare(self, timeout_s: float = 120.0) -> None:
        pass

    def takeoff(self, pos_ned: np.ndarray, yaw: float, timeout_s: float = 60.0) -> None:
        pass  # starts airborne at its start point

    def hand_over(self) -> None:
        pass

    def own_state(self, now: float) -> OwnFix:
        s = self.state
        p, v, e = self.sensor.measure(s.pos, s.vel, s.euler)
        self._t = now
        return OwnFix(now, p[0].copy(), v[0].copy(), e[0].copy())

    def true_state(self) -> OwnFix:
        s = self.state
        return OwnFix(self._t, s.pos[0], s.vel[0], s.euler[0])

    def send(self, cmd: Command, now: float) -> None:
        """The model flies the set-point for one period; a landing vehicle touches down at z = 0."""
        if self._landed:
            return
        self.state, info = self.model.step(self.state, cmd.setpoint, self.T)
        self.max_attitude_step = np.maximum(self.max_attitude_step, info.max_attitude_step)
        if self._landing and self.state.pos[0, 2] > -TOUCHDOWN_HEIGHT_M:
            pos = self.state.pos.copy()
            pos[0, 2] = 0.0
            self.state = SwarmState(pos, np.zeros((1, 3)), self.state.euler, np.zeros((1, 3)))
            self._landed = True
            self._events.append(VehicleEvent("touchdown"))

    def land(self) -> None:
        self._landing = True

    def return_home(self) -> None:
        self._landing = False

    def hold(self) -> None:
        self._landing = False

    def landed(self) -> bool:
        return self._landed

    def events(self) -> list[VehicleEvent]:
        ev, self._events = self._events, []
        return ev

    def status(self) -> VehicleStatus:
        return VehicleStatus("sim", mode="LANDED" if self._landed else "SIM", armed=not self._landed)

    def close(self) -> None:
        pass
