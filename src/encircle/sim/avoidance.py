"""The avoidance filter of a scenario's method (the table in ``control.methods``): none, Hooke (the
scenario's ``avoidance``, or the continuous spring), ORCA or CBF; ``avoidance.backend: numba`` picks the
compiled Hooke filter of ``kernels``. With ``avoidance.Rc_m: auto`` the range follows the phase
(:class:`RangeByPhase`)."""

from __future__ import annotations

from collections.abc import Callable

from encircle.control.avoidance import Form, HookeParams
from encircle.control.filters import AvoidanceFilter, CBFFilter, HookeFilter, NoAvoidance, ORCAFilter


def make_filter(scn) -> AvoidanceFilter:
    """The method's filter; with ``Rc_m: auto`` one per distinct phase speed, switched by the speed cap."""
    if scn.avoidance.Rc_m == "auto" and _uses_range(scn):
        return RangeByPhase(scn, lambda Rc: _make_filter(scn, Rc))
    return _make_filter(scn, scn.avoidance_Rc_m(0))


def _uses_range(scn) -> bool:
    return not (scn.method in ("apf", "leader-follower") or (scn.method == "proposed" and scn.avoidance.method == "none"))


def _make_filter(scn, Rc: float) -> AvoidanceFilter:
    a, b = scn.avoidance, scn.baselines
    method = scn.method
    if not _uses_range(scn):
        return NoAvoidance()
    if method == "orca":
        return ORCAFilter(b.orca_radius_m, b.orca_time_horizon_s, scn.control.period_s, b.orca_v_max_mps, Rc)
    if method == "cbf":
        return CBFFilter(a.Rs_m, b.cbf_gamma, b.cbf_a_brake_mps2, Rc, b.cbf_a_max_mps2)
    form: Form = "continuous" if method == "hooke-continuous" else a.form
    cls = HookeFilter
    if a.backend == "numba":
        from encircle.kernels import FastHookeFilter as cls
    return cls(HookeParams(Rc=Rc, Rs=a.Rs_m, alpha=a.alpha, beta=a.beta, form=form, min_gap=a.min_gap_m), scn.control.gamma2)


class RangeByPhase(AvoidanceFilter):
    """``Rc_m: auto``: one filter per distinct phase speed cap, each with the range of
    :meth:`~encircle.config.scenario.Scenario.auto_Rc_m` at that speed; the speed cap set before every
    call (:meth:`set_speed_cap`) picks it, so the simulator and an agent over MQTT switch at the same
    period. A cap no phase has (a failsafe hold) keeps the current filter. Counters add up."""

    def __init__(self, scn, make: Callable[[float], AvoidanceFilter]):
        self._by_cap: dict[float | None, AvoidanceFilter] = {}
        for k, ph in enumerate(scn.phases):
            if ph.speed_cap_mps not in self._by_cap:
                self._by_cap[ph.speed_cap_mps] = make(scn.avoidance_Rc_m(k))
        self.current = self._by_cap[scn.phases[0].speed_cap_mps]
        self.name = self.current.name
        self.sensing_range = max(f.sensing_range for f in self._by_cap.values())

    def set_speed_cap(self, v_cap: float | None) -> None:
        self.current = self._by_cap.get(v_cap, self.current)
        self.current.set_speed_cap(v_cap)

    def swarm(self, u_nom, pos, vel):
        return self.current.swarm(u_nom, pos, vel)

    def edges(self, u_nom, own_pos, own_vel, recv, nb_pos, nb_vel, own_ids=None, nb_ids=None):
        return self.current.edges(u_nom, own_pos, own_vel, recv, nb_pos, nb_vel, own_ids, nb_ids)

    def counters(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for f in self._by_cap.values():
            for k, v in f.counters().items():
                out[k] = out.get(k, 0) + v
        return out


#: the share of the braking acceleration the barrier assumes each agent keeps for braking (docs/design.md §7)
BARRIER_BRAKE_SHARE = 0.5


def barrier_noise_margin(scn) -> float:
    """The barrier keeps the *measured* distance above ``Rs`` plus three standard deviations of a pair
    distance's measurement error, ``3 √2 σ`` (σ the larger position σ): the true distance then stays above
    Rs although every agent knows the positions only to the sensor noise (docs/design.md §7). At least 2 cm
    (the discrete-time margin without noise)."""
    return max(0.02, 3.0 * 2.0**0.5 * max(scn.noise.position_sigma_m))


def make_safety_filter(scn) -> AvoidanceFilter | None:
    """The braking barrier of ``avoidance.safety: braking-barrier`` (None otherwise), with the scenario's
    safety distance, braking acceleration and response lag (:meth:`Scenario.braking_and_lag`)."""
    if scn.avoidance.safety != "braking-barrier":
        return None
    from encircle.control.safety.barrier import BarrierParams, BrakingBarrier

    brake, lag = scn.braking_and_lag()
    prm = BarrierParams(
        Rs=scn.avoidance.Rs_m + barrier_noise_margin(scn),
        a_brake=BARRIER_BRAKE_SHARE * brake,
        lag=lag,
        period=scn.control.period_s,
        a_max=scn.vehicle.max_accel_mps2,
    )
    if scn.avoidance.backend == "numba":
        from encircle.kernels.barrier import barrier_rows_kernel

        return BrakingBarrier(prm, rows_kernel=barrier_rows_kernel)
    return BrakingBarrier(prm)
