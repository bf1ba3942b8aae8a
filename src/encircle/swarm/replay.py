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


TRUE_STATE_KEYS = (
    "min_distance_m",
    "min_distance_pair",
    "collisions",
    "contacts",
    "encirclement_time_s",
    "max_tracking_error_m",
    "mean_tracking_error_m",
    "final_max_tracking_error_m",
    "max_roll_deg",
    "max_pitch_deg",
)


def true_state_metrics(record: str | Path, agent_logs: str | Path, scenario=None) -> dict | None:
    """The same metrics as ``compute_metrics`` (distances, tracking, encirclement, attitude) from the simulator's
    true states the agents logged (SITL's SIM_STATE) instead of the autopilots' reported ones; None when no
    agent logged one. ``periods_true`` / ``periods``: how many agent-periods had the truth (the others keep
    the reported state)."""
    from encircle.experiments.metrics import compute_metrics

    have = [p for p in sorted(Path(agent_logs).glob("agent-*.npz")) if "sim_pos" in np.load(p)]
    if not have:
        return None
    res = build_result(record, agent_logs, scenario, true_state=True)
    full = compute_metrics(res)
    out = {k: full[k] for k in TRUE_STATE_KEYS}
    n_true = sum(int(np.isfinite(np.load(p)["sim_pos"]).all(axis=1).sum()) for p in have)
    out.update(
        source="SITL SIM_STATE (the simulator's true state)",
        periods_true=n_true,
        periods=int(res.log.pos.shape[0] * res.mission.n),
    )
    return out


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
