"""A ground-station recording (``comms.recording``) as the ``SimResult`` the simulator produces.

``build_result`` makes ``compute_metrics``, ``write_run`` and the replay page work unchanged on a swarm
run: agent i's row k is its STATE message with sequence number k (the state it had at t = kT, converted from
latitude/longitude/altitude to NED with pymap3d about the recorded origin). Gaps (messages the ground
station did not get, e.g. while the broker was down) are filled by linear interpolation; after an agent's
last message (killed, process gone) its position is held for the plots but it is out of the distance
metrics and its tracking error is NaN. With the agents' own logs (``agent-K.npz``, written by each agent
process) the rows are their true states, attitudes and commands, and the control-law times are theirs;
without them, states are what was published (the measured state) and attitude/commands are not known
(zero roll/pitch, zero commands).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from encircle.comms.recording import iter_states, read_record
from encircle.config.scenario import load_scenario_dict
from encircle.geodesy import DEFAULT_ORIGIN, GeodeticOrigin, geodetic_to_ned
from encircle.sim.distances import nearest_and_close_pairs
from encircle.sim.log import SimLog, SimResult
from encircle.sim.mission import build_mission
from encircle.sim.slots import SlotBook
from encircle.sim.targets import TargetSet


def _fill_gaps(x: np.ndarray, have: np.ndarray, last: int) -> None:
    """Linear interpolation over missing rows before ``last`` (in place); hold after it."""
    idx = np.nonzero(have)[0]
    if len(idx) == 0:
        return
    k = np.arange(len(x))
    for c in range(x.shape[1]):
        x[: last + 1, c] = np.interp(k[: last + 1], idx, x[idx, c])
        x[last + 1 :, c] = x[last, c]


def _recorded_states(recs, m, K: int, origin: GeodeticOrigin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The published states by (period, agent): positions NED ``(K, N, 3)`` (NaN where missing),
    velocities, and the mask of rows that arrived."""
    N = m.n
    lla = np.full((K, N, 3), np.nan)
    vel = np.zeros((K, N, 3))
    for _, msg in iter_states(recs):
        i, k = msg.agent_id, msg.seq
        if 0 <= i < N and 0 <= k < K and np.isnan(lla[k, i, 0]):
            lla[k, i] = (msg.lat_deg, msg.lon_deg, msg.alt_m)
            vel[k, i] = (msg.v_n, msg.v_e, msg.v_d)
    have = ~np.isnan(lla[:, :, 0])
    pos = np.full((K, N, 3), np.nan)
    pos[have] = geodetic_to_ned(lla[have], origin)
    return pos, vel, have


def _merge_agent_logs(
    agent_logs: str | Path, K: int, log: SimLog, have: np.ndarray, ctl: np.ndarray, true_state: bool = False
) -> tuple[list[int], np.ndarray]:
    """Overwrite the rows each agent computed with its own log (true state, attitude, command, control
    time); returns the agents whose logs were used and the largest attitude step among them. With
    ``true_state`` the states are the simulator's truth the agent logged beside the reported ones (``sim_*``:
    SITL's SIM_STATE); an agent or period without one keeps the recorded (reported) state."""
    used, max_att = [], np.zeros(2)
    for i in range(have.shape[1]):
        p = Path(agent_logs) / f"agent-{i}.npz"
        if not p.exists():  # a killed agent's file may be missing entirely
            continue
        z = np.load(p)
        kd = int(min(int(z["k_done"]), K))
        done = np.zeros(K, bool)
        done[:kd] = z["wall"][:kd] > 0
        key = ("sim_pos", "sim_vel", "sim_euler") if true_state else ("pos", "vel", "euler")
        if true_state:
            if "sim_pos" not in z:
                continue
            done &= np.isfinite(z["sim_pos"][:K]).all(axis=1)
        log.pos[done, i], log.vel[done, i], log.euler[done, i] = (z[k][:K][done] for k in key)
        log.cmd[done, i], log.limited[done, i], ctl[done, i] = z["cmd"][:K][done], z["limited"][:K][done], z["ctl_time"][:K][done]
        have[done, i] = True
        max_att = np.maximum(max_att, z["max_attitude_step"])
        used.append(i)
    return used, max_att


def _fill_rows(log: SimLog, have: np.ndarray, start_pos: np.ndarray) -> np.ndarray:
    """Interpolate gaps, hold after each agent's last row; returns that last row per agent (−1: none)."""
    last = np.full(have.shape[1], -1)
    for i in range(have.shape[1]):
        idx = np.nonzero(have[:, i])[0]
        if len(idx) == 0:
            log.pos[:, i] = start_pos[i]
            continue
        last[i] = idx[-1]
        _fill_gaps(log.pos[:, i], have[:, i], last[i])
        _fill_gaps(log.vel[:, i], have[:, i], last[i])
        log.vel[last[i] + 1 :, i] = 0.0
    return last


def _slots_and_distances(log: SimLog, m, alive: np.ndarray) -> tuple[float, tuple[int, int], int, int]:
    """Slots, tracking errors and nearest distances per row (the simulator's definitions, live agents
    only); returns the closest pair and the pair-periods below Rs and the contact distance. The targets
    are one :class:`~encircle.sim.targets.TargetSet` for the whole recording (not one per row) and the
    tracking errors one pass over all rows."""
    scn, book = m.scenario, SlotBook(m)
    targets = TargetSet(m.targets)
    tgt_idx = np.where(m.target_of >= 0, m.target_of, 0)
    Rs, contact = scn.avoidance.Rs_m, scn.metrics.contact_distance_m
    min_d, min_pair, n_rs, n_contact = np.inf, (-1, -1), 0, 0
    for k, t in enumerate(log.t):
        truth = targets.at(float(t))  # no remembered heading: what TargetTruth.at gave per row
        pos = log.pos[k]
        slot = truth.p[tgt_idx] + book.offsets(t, truth.p, m.start_pos if k == 0 else pos).p
        slot[~m.hunter] = np.nan
        log.slot[k], log.target_pos[k], log.target_vel[k], log.phase[k] = slot, truth.p, truth.v, book.phase
        live = np.flatnonzero(alive[k])
        if len(live) > 1:
            nn, nb, n1, n2 = nearest_and_close_pairs(pos[live], Rs, contact)
            log.nn_dist[k, live] = nn
            j = int(np.argmin(nn))
            if nn[j] < min_d:
                min_d, min_pair = float(nn[j]), (int(live[j]), int(live[nb[j]]))
            n_rs, n_contact = n_rs + n1, n_contact + n2
    err = np.hypot(log.pos[:, :, 0] - log.slot[:, :, 0], log.pos[:, :, 1] - log.slot[:, :, 1])
    err[~alive] = np.nan
    log.track_err[:] = err
    return min_d, min_pair, n_rs, n_contact


def build_result(record: str | Path, agent_logs: str | Path | None = None, scenario=None, true_state: bool = False) -> SimResult:
    """A recording (+ optional agent logs) -> ``SimResult`` (see the module docstring). ``scenario``: use
    this validated scenario instead of the one stored in the recording (the launcher passes its own).
    ``true_state``: the agents' logged simulator truth (SITL) instead of their reported states."""
    header, recs = read_record(record)
    scn = scenario if scenario is not None else load_scenario_dict(header["scenario"], str(record))
    m = build_mission(scn)
    o = header.get("origin", {})
    origin = GeodeticOrigin(
        o.get("lat0_deg", DEFAULT_ORIGIN.lat0_deg),
        o.get("lon0_deg", DEFAULT_ORIGIN.lon0_deg),
        o.get("alt0_m", DEFAULT_ORIGIN.alt0_m),
    )
    T = scn.control.period_s
    K = int(round(scn.duration_s / T))
    N, M = m.n, len(m.targets)
    pos, vel, have = _recorded_states(recs, m, K, origin)
    euler = np.zeros((K, N, 3))
    euler[:, :, 2] = m.yaw[None, :]
    log = SimLog(
        t=np.arange(K) * T,
        pos=pos,
        vel=vel,
        euler=euler,
        cmd=np.zeros((K, N, 3)),
        slot=np.full((K, N, 3), np.nan),
        target_pos=np.zeros((K, M, 3)),
        target_vel=np.zeros((K, M, 3)),
        track_err=np.full((K, N), np.nan),
        nn_dist=np.full((K, N), np.inf),
        phase=np.zeros(K, np.int32),
        limited=np.zeros((K, N), np.int8),
    )
    ctl = np.full((K, N), np.nan)
    logs_used, max_att = (
        _merge_agent_logs(agent_logs, K, log, have, ctl, true_state) if agent_logs is not None else ([], np.zeros(2))
    )
    last = _fill_rows(log, have, m.start_pos)
    alive = np.arange(K)[:, None] <= last[None, :]
    min_d, min_pair, n_rs, n_contact = _slots_and_distances(log, m, alive)
    ctl_period = np.nan_to_num(np.nanmean(ctl, axis=1), nan=0.0) if np.isfinite(ctl).any() else np.zeros(K)
    lost = [m.ids[i] for i in range(N) if last[i] < K - 1]
    extra = {
        "source": "replay",
        "record": str(record),
        "agent_logs": logs_used,
        "lost_agents": lost,
        "last_row": {m.ids[i]: int(last[i]) for i in range(N)},
        "header": {k: v for k, v in header.items() if k != "scenario"},
        "alive": alive,
    }
    return SimResult(
        mission=m,
        log=log,
        control_time_s=ctl_period,
        max_attitude_step=max_att,
        min_distance_m=min_d,
        collisions_rs=n_rs,
        collisions_contact=n_contact,
        min_pair=min_pair,
        extra=extra,
    )


def result_from_dir(folder: str | Path) -> SimResult:
    """A finished run's output folder (``scenario.json``, ``timeseries`` and ``targets`` in Parquet or CSV,
    ``metrics.json``) as a ``SimResult``: the logged rows as written (the Parquet grid, or the CSV's 6
    digits), the phase of each row from the scenario's phases; what the tables do not hold — the full-rate
    distance check, the control-law times, the largest attitude step — comes from ``metrics.json``. With
    ``compute_metrics`` and ``write_run`` it redraws a run's figures and re-derives its metrics from the files."""
    import json

    from encircle.sim.tables import read_table, table_path

    folder = Path(folder)
    scn = load_scenario_dict(json.loads((folder / "scenario.json").read_text()), str(folder / "scenario.json"))
    m = build_mission(scn)
    N, M = m.n, len(m.targets)
    ts = read_table(folder, "timeseries")
    lut = {a: i for i, a in enumerate(m.ids)}
    names, inv = np.unique(ts["agent"].astype(str), return_inverse=True)
    i = np.array([lut.get(str(x), -1) for x in names], np.intp)[inv]
    keep = i >= 0
    t, k = np.unique(np.round(ts["t_s"][keep], 9), return_inverse=True)
    i, K = i[keep], len(t)
    col = {c: v[keep] for c, v in ts.items()}
    log = SimLog(
        t=t,
        pos=np.full((K, N, 3), np.nan),
        vel=np.zeros((K, N, 3)),
        euler=np.zeros((K, N, 3)),
        cmd=np.zeros((K, N, 3)),
        slot=np.full((K, N, 3), np.nan),
        target_pos=np.zeros((K, M, 3)),
        target_vel=np.zeros((K, M, 3)),
        track_err=np.full((K, N), np.nan),
        nn_dist=np.full((K, N), np.inf),
        phase=SlotBook(m).phases_at(t),
        limited=np.zeros((K, N), np.int8),
    )
    for name, cols in (
        ("pos", ("n_m", "e_m", "d_m")),
        ("vel", ("vn_mps", "ve_mps", "vd_mps")),
        ("euler", ("roll_rad", "pitch_rad", "yaw_rad")),
        ("cmd", ("cmd_n_mps2", "cmd_e_mps2", "cmd_d_mps2")),
    ):
        getattr(log, name)[k, i] = np.column_stack([col[c] for c in cols])
    log.slot[k, i, 0], log.slot[k, i, 1] = col["slot_n_m"], col["slot_e_m"]
    log.track_err[k, i], log.nn_dist[k, i], log.limited[k, i] = col["track_err_m"], col["nn_dist_m"], col["limited_flags"]
    del ts, col
    if table_path(folder, "targets") is not None:
        tg = read_table(folder, "targets")
        tix = {x: j for j, x in enumerate(m.target_ids)}
        j = np.array([tix.get(str(x), -1) for x in tg["target"]], np.intp)
        kt = np.searchsorted(t, np.round(tg["t_s"], 9))
        ok = (j >= 0) & (kt < K)
        log.target_pos[kt[ok], j[ok], 0], log.target_pos[kt[ok], j[ok], 1] = tg["n_m"][ok], tg["e_m"][ok]
        log.target_vel[kt[ok], j[ok], 0], log.target_vel[kt[ok], j[ok], 1] = tg["vn_mps"][ok], tg["ve_mps"][ok]
    stored = json.loads((folder / "metrics.json").read_text()) if (folder / "metrics.json").is_file() else {}
    pair = stored.get("min_distance_pair") or []
    att = stored.get("max_attitude_step_deg", {})
    ct = stored.get("control_time_ms", {})
    return SimResult(
        mission=m,
        log=log,
        control_time_s=np.array([ct.get("median", 0.0)]) * 1e-3,
        max_attitude_step=np.deg2rad([att.get("roll", 0.0), att.get("pitch", 0.0)]),
        min_distance_m=float(stored["min_distance_m"])
        if stored.get("min_distance_m") is not None
        else float(np.nanmin(log.nn_dist)),
        collisions_rs=int(stored.get("collisions", 0)),
        collisions_contact=int(stored.get("contacts", 0)),
        min_pair=(lut.get(pair[0], -1), lut.get(pair[1], -1)) if len(pair) == 2 else (-1, -1),
        wall_time_s=float(stored.get("wall_time_s", 0.0)),
        extra={"source": "folder", "folder": str(folder), "stored_metrics": stored},
    )
