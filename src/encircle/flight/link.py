"""The vehicle-link interface of an agent.

An agent's control code is the same whatever flies: every period it asks its vehicle for the own state
(:meth:`VehicleLink.own_state`, NED about the scenario origin, with the time of validity) and hands it the
law's :class:`~encircle.control.law.Command` (:meth:`VehicleLink.send`: Eq. 36's attitude + thrust, whose
``accel`` is the limited acceleration U). Around the periods the vehicle has a lifecycle:

``connect`` → ``prepare`` (health, parameters) → ``takeoff`` (to the agent's start point) → ``hand_over``
(the law commands from now on) → periods → ``land`` / ``return_home`` / ``hold`` → ``close`` (disarm,
restore parameters, close the link).

A vehicle that ``flies_modes`` (a flight controller) lands, returns and holds with its own modes: the agent
then stops sending set-points in those modes. A simulated vehicle does not: the agent flies the descent,
the return and the hold with the law, as the simulator does. Anything the vehicle decides by itself
(pilot override, autopilot failsafe, lost link, touchdown) comes back from :meth:`VehicleLink.events`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from encircle.control.law import Command


@dataclass(frozen=True)
class OwnFix:
    """The agent's own state: ``pos``/``vel`` (3,) NED about the scenario origin (m, m/s), ``euler`` (3,)
    ZYX roll/pitch/yaw (rad), valid at ``t`` (the agent's clock, s; already latency-compensated to the time
    it was asked for where the vehicle reports older data)."""

    t: float
    pos: np.ndarray
    vel: np.ndarray
    euler: np.ndarray


@dataclass
class VehicleStatus:
    """What the ground station shows per agent: the vehicle's own mode name, armed state, estimator
    health, link quality (fraction of the expected messages received in the last second, 1 for a
    simulated vehicle) and the age of the newest state (s)."""

    kind: str
    mode: str = "SIM"
    armed: bool = True
    ekf_ok: bool = True
    link_quality: float = 1.0
    state_age_s: float = 0.0
    commanding: bool = True


@dataclass(frozen=True)
class VehicleEvent:
    """Something the vehicle did or saw by itself: ``kind`` one of ``touchdown``, ``override`` (the mode was
    changed by someone else: the agent stops commanding), ``failsafe`` (the autopilot's own failsafe
    engaged), ``link_lost`` / ``link_back``, ``disarmed``, ``statustext``; ``detail`` says what."""

    kind: str
    detail: dict = field(default_factory=dict)


@runtime_checkable
class VehicleLink(Protocol):
    """One agent's vehicle (see the module docstring). Implementations: ``SimulatedVehicle``,
    ``ArduPilotLink`` / ``PX4Link`` (:mod:`encircle.flight.mavlink`)."""

    kind: str
    flies_modes: bool

    def connect(self, timeout_s: float = 60.0) -> None:
        """Open the link and wait for the vehicle (a heartbeat); ``TimeoutError`` with a clear message."""
        ...

    def prepare(self, timeout_s: float = 120.0) -> None:
        """Health checks (estimator, GPS, pre-arm) and the parameters the link needs."""
        ...

    def takeoff(self, pos_ned: np.ndarray, yaw: float, timeout_s: float = 60.0) -> None:
        """Arm and climb to ``pos_ned`` (the agent's start point); returns when it is there."""
        ...

    def hand_over(self) -> None:
        """From now on :meth:`send` commands the vehicle."""
        ...

    def own_state(self, now: float) -> OwnFix:
        """The own state for the control period at ``now`` (measured: noisy for a simulated sensor)."""
        ...

    def true_state(self) -> OwnFix:
        """The best state the vehicle knows (the model's truth; the autopilot's estimate) for logs/metrics."""
        ...

    def send(self, cmd: Command, now: float) -> None:
        """The law's command of this period (M = 1)."""
        ...

    def land(self) -> None: ...

    def return_home(self) -> None: ...

    def hold(self) -> None: ...

    def landed(self) -> bool:
        """On the ground (a simulated vehicle: touched down and put at rest on z = 0)."""
        ...

    def events(self) -> list[VehicleEvent]:
        """Events since the last call."""
        ...

    def status(self) -> VehicleStatus: ...

    def close(self) -> None:
        """Disarm (when on the ground), restore parameters, close the link. Safe to call twice."""
        ...


def parse_vehicle_spec(spec: str) -> tuple[str, str | None]:
    """``sim`` → ("sim", None); ``mavlink:<url>`` / ``ardupilot:<url>`` → ("ardupilot", url);
    ``px4:<url>`` → ("px4", url). URLs are pymavlink's: ``tcp:HOST:PORT``, ``udp:HOST:PORT`` (listen),
    ``udpout:HOST:PORT``, ``serial:/dev/ttyX:BAUD`` (or a device path with ``,BAUD``)."""
    s = spec.strip()
    if s in ("", "sim"):
        return "sim", None
    head, sep, url = s.partition(":")
    if not sep or not url:
        raise ValueError(f"--vehicle {spec!r}: expected sim, mavlink:<url>, ardupilot:<url> or px4:<url>")
    if head in ("mavlink", "ardupilot"):
        return "ardupilot", url
    if head == "px4":
        return "px4", url
    raise ValueError(f"--vehicle {spec!r}: unknown kind {head!r} (sim | mavlink | ardupilot | px4)")
