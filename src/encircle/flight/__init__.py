"""The agent's vehicle: one interface (:class:`~encircle.flight.link.VehicleLink`) with the own state in and
the law's command out, plus the vehicle's lifecycle. Implementations: the simulated vehicle of the
simulator (:class:`~encircle.flight.simulated.SimulatedVehicle`, model + own-state sensor) and a flight
controller over MAVLink (:mod:`encircle.flight.mavlink`: ArduPilot, PX4)."""

from encircle.flight.link import OwnFix, VehicleEvent, VehicleLink, VehicleStatus, parse_vehicle_spec
from encircle.flight.simulated import SimulatedVehicle

__all__ = ["OwnFix", "SimulatedVehicle", "VehicleEvent", "VehicleLink", "VehicleStatus", "parse_vehicle_spec"]
