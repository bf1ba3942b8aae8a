"""Build a run's :class:`~encircle.control.law.ControlLaw` from its scenario: the backend of the nominal
and finalize steps (numpy reference or numba twins), the mission's avoidance filter and, for the
baseline methods APF and leader–follower, their formation law (simulator only)."""

from __future__ import annotations

from encircle.config.scenario import Scenario
from encircle.control.deadlock import DeadlockParams, DeadlockResolver
from encircle.control.law import ControlLaw, LawConfig, LawInputs, finalize, nominal_command
from encircle.sim.mission import Mission

#: methods whose formation law replaces Eq. 12 (they run in the simulator only)
BASELINE_FORMATION_METHODS = ("apf", "leader-follower")


def build_control_law(scn: Scenario, mission: Mission) -> ControlLaw:
    """The chain of one period for this scenario (``avoidance.backend`` picks numpy or numba)."""
    nominal, fin = nominal_command, finalize
    if scn.avoidance.backend == "numba":
        from encircle.kernels import fast_finalize, fast_nominal_command

        nominal, fin = fast_nominal_command, fast_finalize
    cfg = LawConfig.from_scenario(scn)
    formation_law = None
    if scn.method in BASELINE_FORMATION_METHODS:
        from encircle.control.methods import baseline_formation

        def formation_law(u, x: LawInputs):
            slot_p, slot_v, slot_a = x.target.p + x.formation.p, x.target.v + x.formation.v, x.target.a + x.formation.a
            return baseline_formation(scn, mission, u, x.own.pos, x.own.vel, x.hold.tracking, slot_p, slot_v, slot_a, cfg.gamma1)

    return ControlLaw(
        cfg, mission.avoidance, nominal, fin, formation_law, deadlock=deadlock_resolver(scn, mission), safety=mission.safety
    )


def deadlock_resolver(scn: Scenario, mission: Mission) -> DeadlockResolver | None:
    """The scenario's deadlock rule (``avoidance.deadlock``); "another agent near" means within the
    avoidance filter's sensing range (Rc for Eq. 5), or Rc where the method has no filter (APF: its
    influence distance, which is Rc by default)."""
    d = scn.avoidance.deadlock
    if not d.enabled:
        return None
    near = float(mission.avoidance.sensing_range) or float(scn.max_Rc_m)
    p = DeadlockParams(near, d.err_min_m, d.window_s, d.progress_m, d.bias_mps2, d.hold_s)
    return DeadlockResolver(p, scn.control.period_s)
