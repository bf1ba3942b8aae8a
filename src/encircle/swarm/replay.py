"""Replay of a ground-station recording into a run's output folder.

The recording (``comms.recording``) becomes the simulator's ``SimResult`` (``sim.recorded.build_result``),
so ``compute_metrics`` and ``write_run`` (metrics.json, time series, figures, animation) work unchanged;
``swarm_metrics`` adds what only a distributed run has (lost agents, the survivors' encirclement, the
ground station's events).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from encircle.comms.recording import iter_events, read_record
from encircle.sim.log import SimResult
from encircle.sim.recorded import build_result


def replay(
    record: str | Path,
    out_dir: str | Path,
    agent_logs: str | Path | None = None,
    plots: bool = True,
    animation: bool = False,
    scenario=None,
) -> dict:
    """Recording -> metrics.json + time series + figures (``write_run``); returns the metrics."""
    from encircle.experiments.metrics import compute_metrics
    from encircle.sim.output import write_run
    from encircle.swarm.recon import attach_distributed_perception

    res = build_result(record, agent_logs, scenario)
    attach_distributed_perception(res, agent_logs)  # fused runs: Table 3's localization errors
    metrics = compute_metrics(res)
    metrics["swarm"] = swarm_metrics(res, record)
    write_run(res, metrics, Path(out_dir), plots=plots, animation=animation)
    return metrics


def swarm_metrics(res: SimResult, record: str | Path | None = None) -> dict:
    """What the distributed run adds to metrics.json: lost agents, survivors' encirclement, GS events."""
    from encircle.experiments.metrics import encirclement_time

    m, log = res.mission, res.log
    alive_end = np.isfinite(log.track_err[-1]) | ~m.hunter
    out: dict = {"lost_agents": res.extra.get("lost_agents", [])}
    surv = np.nonzero(m.hunter & alive_end)[0]
    if len(surv):
        ph = int(log.phase.max())
        sel = log.phase == ph
        te = encirclement_time(log.t[sel], log.track_err[sel][:, surv], m.scenario.metrics.encirclement_threshold_m)
        out["survivors_encirclement_time_s"] = te
        if te is not None:
            after = log.track_err[sel][:, surv][log.t[sel] >= te]
            out["survivors_max_tracking_error_m"] = float(after.max())
    if record is not None:
        _, recs = read_record(record)
        evs = list(iter_events(recs))
        out["ground_station_events"] = [
            e for e in evs if e.get("event") in ("lost", "back", "will", "command_acked", "command_failed", "command_sent")
        ]
    return out
