"""What the simulator measures while it runs: the full-rate distance check (closest pair, pair-periods
below Rs and below the contact distance) and the log rows at the logging rate (docs/design.md §5)."""

from __future__ import annotations

import time

import numpy as np

from encircle.config.scenario import Scenario
from encircle.control.law import Command, FormationRef
from encircle.dynamics.base import StepInfo, SwarmState
from encircle.sim.compiled import compiled
from encircle.sim.distances import NearestCheck
from encircle.sim.log import SimResult
from encircle.sim.mission import Mission
from encircle.sim.stream import open_log
from encircle.sim.targets import TargetTruth


class Recorder:
    """Collects a run's time series and collision counts; :meth:`result` makes the :class:`SimResult`."""

    def __init__(self, scn: Scenario, mission: Mission, n_periods: int):
        self.m = mission
        self.dec = scn.log.decimation
        self.Rs = scn.avoidance.Rs_m
        self.contact = scn.metrics.contact_distance_m
        self.log = open_log(scn.log, (n_periods + self.dec - 1) // self.dec, mission)
        self.ctl_time = np.zeros(n_periods)
        self.vehicle_s = self.distance_s = 0.0  # wall time of the vehicle model and of the distance check
        self.max_att = np.zeros(2)
        self._counters0 = self._counters()
        self.min_d, self.min_pair = np.inf, (-1, -1)
        self.n_rs = self.n_contact = 0
        self._tgt = np.where(mission.target_of >= 0, mission.target_of, 0)
        self._check = NearestCheck(self.Rs, self.contact)

    def _distances(self, pos: np.ndarray) -> np.ndarray:
        """Nearest-neighbour distance per agent ``(N,)``; updates the closest pair and the counts."""
        if len(pos) < 2:
            return np.full(len(pos), np.inf)
        nn, nb, n1, n2 = self._check(pos)
        j = int(np.argmin(nn))
        if nn[j] < self.min_d:
            self.min_d, self.min_pair = float(nn[j]), (j, int(nb[j]))
        self.n_rs += n1
        self.n_contact += n2
        return nn

    def period(
        self,
        k: int,
        t: float,
        state: SwarmState,
        cmd: Command,
        truth: TargetTruth,
        formation: FormationRef,
        phase: int,
        control_time_s: float,
    ) -> None:
        """Period k: the distance check of the true state (every period) and a log row (every ``decimation``)."""
        self.ctl_time[k] = control_time_s
        d0 = time.perf_counter()
        nn = self._distances(state.pos)
        self.distance_s += time.perf_counter() - d0
        if k % self.dec:
            return
        fast = compiled(len(state.pos))
        if fast is not None:  # one pass (encircle.kernels.glue): the same numbers
            slot, track_err = fast.fast_slot_track(state.pos, truth.p, self._tgt, formation.p, self.m.hunter)
        else:
            slot = truth.p[self._tgt] + formation.p
            slot[~self.m.hunter] = np.nan
            track_err = np.hypot(state.pos[:, 0] - slot[:, 0], state.pos[:, 1] - slot[:, 1])
        self.log.write(  # one record (sim.log: the store decides where it goes)
            k // self.dec,
            t=t,
            pos=state.pos,
            vel=state.vel,
            euler=state.euler,
            cmd=cmd.setpoint.accel,
            slot=slot,
            target_pos=truth.p,
            target_vel=truth.v,
            track_err=track_err,
            nn_dist=nn,
            phase=phase,
            limited=cmd.limited,
        )

    def vehicle(self, info: StepInfo, wall_s: float = 0.0) -> None:
        self.vehicle_s += wall_s
        self.max_att = np.maximum(self.max_att, info.max_attitude_step)

    def _counters(self) -> dict[str, int]:
        """The event counts of the avoidance filter and of the safety layer (if any)."""
        safety = self.m.safety.counters() if self.m.safety is not None else {}
        return self.m.avoidance.counters() | safety

    def result(self, wall_time_s: float, extra: dict) -> SimResult:
        """The run's result; ``extra["avoidance"]`` holds the filter's (and the safety layer's) event counts
        during this run, ``extra["timing_s"]`` the wall time of the control law, the vehicle model and the
        distance check (and for a streamed log ``writer_cpu``, the CPU time of its writer thread)."""
        now = self._counters()
        extra = extra | {"avoidance": {k: v - self._counters0.get(k, 0) for k, v in now.items()}}
        extra["timing_s"] = {"control": float(self.ctl_time.sum()), "vehicle": self.vehicle_s, "distance": self.distance_s}
        self.log.close()
        if hasattr(self.log, "writer_cpu_s"):  # a streamed log: its writer thread's CPU time (beside the run)
            extra["timing_s"]["writer_cpu"] = float(self.log.writer_cpu_s)
        return SimResult(
            mission=self.m,
            log=self.log,
            control_time_s=self.ctl_time,
            max_attitude_step=self.max_att,
            min_distance_m=self.min_d,
            collisions_rs=self.n_rs,
            collisions_contact=self.n_contact,
            min_pair=self.min_pair,
            wall_time_s=wall_time_s,
            extra=extra,
        )
