"""Can the avoidance stop a closing pair inside its margin? (docs/design.md §3.2, "Feasibility").

A pair enters the avoidance range ``Rc`` closing at ``w`` (two agents head-on at the speed cap
``v``: ``w = 2 v``). Nothing happens for the *response lag* ``t_lag``: up to one control period ``T``
until the next command (the pair may enter range just after a sample), then the attitude loop and the
motors turning the thrust vector (rigid body: ``2ζ/ω + τ_motor``, the lag of a second-order loop
following a ramp, plus the motor's time constant; point mass: none). Then each agent brakes at ``a``
(relative deceleration ``2a``). The pair stops after

    s(w) = w · t_lag + w² / (4 a)                                                         (F1)

so it stays outside ``Rs`` iff ``s(w) ≤ Rc − Rs``. Solving (F1) for ``w``, the largest closing speed
the avoidance can stop within the margin ``M = Rc − Rs`` is

    w_max(M) = 2a · (√(t_lag² + M / a) − t_lag)                                          (F2)

and the smallest safe range for a closing speed ``w`` is ``Rc = Rs + s(w)`` (``Rc_m: auto``). ``a`` is
the braking acceleration the vehicle can give horizontally: ``min(a_max, g·tan(tilt_max),
√(T_max² / m² − g²))``. (F1) assumes full braking from the first command, which the priority allocation
of the law gives (avoidance first); it is a *necessary* condition for Eq. 5, whose spring also depends
on α and β — the braking-barrier safety layer enforces the braking condition itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from encircle.frames import GRAVITY


def response_lag(period_s: float, *, rigid_body: bool, attitude_omega: float, attitude_zeta: float, motor_tau: float) -> float:
    """``t_lag``: one control period, plus (rigid body) the attitude loop's ramp lag ``2ζ/ω`` and the motor lag."""
    lag = period_s
    if rigid_body:
        lag += 2.0 * attitude_zeta / attitude_omega + motor_tau
    return lag


def braking_accel(a_max: float, max_tilt_rad: float, thrust_to_weight: float) -> float:
    """The horizontal acceleration available for braking (m/s²): the command cap, the tilt limit and the thrust."""
    a_thrust = GRAVITY * math.sqrt(max(thrust_to_weight**2 - 1.0, 0.0))
    return min(a_max, GRAVITY * math.tan(max_tilt_rad), a_thrust)


def stopping_distance(w: float, a: float, lag: float) -> float:
    """(F1): the distance a pair closing at ``w`` (m/s) covers before it stops, each agent braking at ``a`` after ``lag``."""
    w = max(w, 0.0)
    return w * lag + w * w / (4.0 * a)


def stoppable_closing_speed(margin: float, a: float, lag: float) -> float:
    """(F2): the largest closing speed (m/s) stopped within ``margin`` (m)."""
    if margin <= 0:
        return 0.0
    return 2.0 * a * (math.sqrt(lag * lag + margin / a) - lag)


@dataclass(frozen=True)
class PhaseFeasibility:
    """The check of one phase: its speed (the cap or the vehicle's physical limit when the cap is lifted),
    the closing speed ``2 v``, the one the margin ``Rc − Rs`` can stop, the Rc and the speed cap that
    would be safe."""

    phase: int
    t_start_s: float
    speed_mps: float
    capped: bool
    closing_mps: float
    stoppable_mps: float
    Rc_m: float
    Rs_m: float
    safe_Rc_m: float
    safe_cap_mps: float
    lag_s: float
    brake_mps2: float

    @property
    def ok(self) -> bool:
        return self.closing_mps <= self.stoppable_mps * (1.0 + 1e-12)

    def message(self) -> str:
        """One line with the numbers and the remedy."""
        what = f"speed cap {self.speed_mps:g} m/s" if self.capped else f"no speed cap (vehicle limit {self.speed_mps:g} m/s)"
        return (
            f"phases[{self.phase}] (t = {self.t_start_s:g} s): {what} gives head-on closing speeds up to "
            f"{self.closing_mps:.2f} m/s, but avoidance can stop only {self.stoppable_mps:.2f} m/s within Rc − Rs = "
            f"{self.Rc_m - self.Rs_m:.2f} m (brake {self.brake_mps2:.2f} m/s², lag {self.lag_s:.3f} s); "
            f"safe: avoidance.Rc_m ≥ {self.safe_Rc_m:.2f} m (or Rc_m: auto) or speed_cap_mps ≤ {self.safe_cap_mps:.2f} m/s"
        )


def phase_feasibility(
    phase: int,
    t_start_s: float,
    speed_mps: float,
    capped: bool,
    Rc_m: float,
    Rs_m: float,
    brake_mps2: float,
    lag_s: float,
) -> PhaseFeasibility:
    """(F1)/(F2) for one phase."""
    w = 2.0 * speed_mps
    stop = stoppable_closing_speed(Rc_m - Rs_m, brake_mps2, lag_s)
    return PhaseFeasibility(
        phase=phase,
        t_start_s=t_start_s,
        speed_mps=speed_mps,
        capped=capped,
        closing_mps=w,
        stoppable_mps=stop,
        Rc_m=Rc_m,
        Rs_m=Rs_m,
        safe_Rc_m=Rs_m + stopping_distance(w, brake_mps2, lag_s),
        safe_cap_mps=stop / 2.0,
        lag_s=lag_s,
        brake_mps2=brake_mps2,
    )
