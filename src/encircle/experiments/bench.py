"""Speed and scale: time one full 20 Hz period, the control law alone and the pair force
alone, for the numpy reference and the numba kernels, from N = 5 to 100,000 agents.

The synthetic swarm for any N (``bench_swarm``): agents on a jittered horizontal grid with mean
spacing ``spacing`` (3 m), altitude 10 m ± 0.3 m, a fraction ``close_frac`` (5 %) of agents moved
to 1.5–2.1 m from a neighbour, inside Rc (so the pair force has work) but outside Rs, random velocities; groups of 10 consecutive agents,
each a bidirectional consensus ring with every agent pinned (g_i = 1), tracking a target at the
group's centroid with its slots at the agents' jittered grid positions (the moved agents start
out of their slots). One period is exactly the runner's
chain (``control/law.py``): nominal_command → Hooke filter (Eq. 5, Eq. 35) → finalize (caps, Eq. 36)
→ rigid body (12.5 RK4 steps of 4 ms per period on the model clock, attitude loop at 250 Hz).

Timings are medians over repetitions on an evolving state, single-threaded (``encircle bench`` sets
numba to one thread, so the single-thread kernels run; ``encircle bench --runner``,
:mod:`encircle.experiments.runner_bench`, compares one thread with all of them).

``long_run`` is the memory mode for big N: a streamed, decimated log (a subset of agents' time
series in ``.npy`` memmaps plus per-record swarm-wide summaries) instead of the runner's in-memory
``(K, N, 3)`` arrays.
"""

from __future__ import annotations

import csv
import json
import os
import platform
import statistics
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np

from encircle.control.avoidance import Form, HookeParams, candidate_pairs, hooke_swarm, pairs_within
from encircle.control.filters import HookeFilter
from encircle.control.law import (
    ControlLaw,
    FormationRef,
    Gains,
    HoldRef,
    LawConfig,
    LawInputs,
    OwnState,
    SharedEdges,
    TargetRef,
    command_step,
)
from encircle.dynamics.base import SwarmState
from encircle.dynamics.rigid_body import RigidBody, RigidBodyParams
from encircle.frames import GRAVITY

DEFAULT_NS = (5, 100, 1_000, 10_000, 100_000)
QUICK_NS = (5, 100, 1_000, 10_000)
KP, KV = -1.42, -1.77  # docs/design.md §3.4 worked example (5-ring, all pinned, η = 1)
PERIOD = 0.05


@dataclass
class BenchSwarm:
    n: int
    state: SwarmState
    yaw: np.ndarray
    z_ref: np.ndarray
    hunter: np.ndarray
    kp: np.ndarray
    kv: np.ndarray
    pin: np.ndarray
    rho_p: np.ndarray
    rho_v: np.ndarray
    rho_a: np.ndarray
    chi_p: np.ndarray
    chi_v: np.ndarray
    chi_a: np.ndarray
    recv: np.ndarray
    src: np.ndarray
    w: np.ndarray
    hold_pos: np.ndarray
    group_size: int


def bench_swarm(n: int, seed: int = 0, spacing: float = 3.0, close_frac: float = 0.05, group_size: int = 10) -> BenchSwarm:
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    ij = np.stack(np.divmod(np.arange(n), side), axis=1).astype(float)
    pos = np.zeros((n, 3))
    pos[:, :2] = spacing * ij + rng.uniform(-0.4, 0.4, (n, 2))
    pos[:, 2] = -10.0 + rng.uniform(-0.3, 0.3, n)
    # close pairs: agent who+1 (next in its row) is moved to distance d ∈ [1.5, 2.1] m from agent who,
    # towards its own grid point, so it comes close to who only (≥ 2.3 m from every other agent)
    grid_pos = pos.copy()  # the slots: close pairs start out of formation, not with conflicting slots
    cand = np.nonzero((np.arange(n - 1) % side) != side - 1)[0]  # not the last of a row
    n_close = min(max(1, int(round(close_frac * n))) if close_frac > 0 else 0, len(cand))
    if n_close:
        who = np.sort(rng.choice(cand, size=n_close, replace=False))
        who = who[np.r_[True, np.diff(who) > 1]]  # no chains (who+1 moved and also moved towards)
        d = rng.uniform(1.5, 2.1, len(who))
        pos[who + 1, 0] = pos[who, 0]
        pos[who + 1, 1] = pos[who, 1] + d
        pos[who + 1, 2] = pos[who, 2]
    state = SwarmState.at_rest(pos, 0.0)
    state.vel[:] = rng.normal(0, 0.5, (n, 3))
    state.vel[:, 2] *= 0.1
    # groups of group_size consecutive agents, bidirectional ring, all pinned
    gid = np.arange(n) // group_size
    recv_parts: list[np.ndarray] = []
    src_parts: list[np.ndarray] = []
    for g0 in range(0, n, group_size):
        m = min(group_size, n - g0)
        if m < 2:
            continue
        idx = np.arange(g0, g0 + m)
        nxt = np.roll(idx, -1)
        recv_parts += [idx, nxt] if m > 2 else [idx]
        src_parts += [nxt, idx] if m > 2 else [nxt]
    recv = np.concatenate(recv_parts) if recv_parts else np.empty(0, np.intp)
    src = np.concatenate(src_parts) if src_parts else np.empty(0, np.intp)
    cent = np.zeros((gid.max() + 1, 3))
    np.add.at(cent, gid, pos)
    cent /= np.bincount(gid)[:, None]
    chi_p = cent[gid]
    chi_v = np.zeros((n, 3))
    chi_v[:, 0] = 0.3
    rho_p = grid_pos - chi_p
    rho_p[:, 2] = 0.0
    return BenchSwarm(
        n=n,
        state=state,
        yaw=np.zeros(n),
        z_ref=pos[:, 2].copy(),
        hunter=np.ones(n, bool),
        kp=np.full(n, KP),
        kv=np.full(n, KV),
        pin=np.ones(n),
        rho_p=rho_p,
        rho_v=np.zeros((n, 3)),
        rho_a=np.zeros((n, 3)),
        chi_p=chi_p,
        chi_v=chi_v,
        chi_a=np.zeros((n, 3)),
        recv=recv.astype(np.intp),
        src=src.astype(np.intp),
        w=np.ones(len(recv)),
        hold_pos=pos.copy(),
        group_size=group_size,
    )


def law_config() -> LawConfig:
    return LawConfig(
        gamma1=1.0,
        alt_kp=-2.0,
        alt_kv=-2.5,
        accel_feedforward=False,
        a_max=6.0,
        period=PERIOD,
        mass=1.5,
        max_tilt=np.deg2rad(35.0),
        max_thrust=2.0 * 1.5 * GRAVITY,
    )


class NumpyPath:
    """The reference: exactly what ``sim/runner.py`` calls per period."""

    name = "numpy"

    def __init__(self, sw: BenchSwarm, prm: HookeParams, v_cap: float | None = 1.2):
        self.sw, self.prm, self.cfg, self.v_cap = sw, prm, law_config(), v_cap
        self.filter = HookeFilter(prm, 1.0)
        self.vehicle = RigidBody(RigidBodyParams())
        self.control = ControlLaw(self.cfg, self.filter)
        s = sw
        self._fixed = (
            FormationRef(s.rho_p, s.rho_v, s.rho_a),
            TargetRef(s.chi_p, s.chi_v, s.chi_a),
            Gains(s.kp, s.kv, s.pin),
            SharedEdges(s.recv, s.src, s.w),
            HoldRef(s.hunter, s.hold_pos, s.z_ref),
        )

    def pair_force(self, pos, vel):
        return hooke_swarm(pos, vel, self.prm, candidate_pairs(pos, self.prm))

    def law(self, pos, vel):
        """One period's :func:`~encircle.control.law.command_step`, as the simulator calls it."""
        f, target, gains, edges, hold = self._fixed
        x = LawInputs(OwnState(pos, vel), f, target, gains, edges, hold, self.sw.yaw)
        return command_step(self.control, x, self.v_cap).setpoint

    def dynamics(self, state, sp):
        return self.vehicle.step(state, sp, PERIOD)[0]


class NumbaPath(NumpyPath):
    """The compiled kernels (``encircle.kernels``), neighbour states read by index (perfect transport)."""

    name = "numba"

    def __init__(self, sw, prm, v_cap=1.2, safety=None):
        """``safety``: a safety filter (``sim/avoidance.py`` ``make_safety_filter``) run after the avoidance
        with the priority allocation, as ``command_step`` does with ``avoidance.safety: braking-barrier``."""
        from dataclasses import replace

        from encircle.kernels import FastHookeFilter, FastRigidBody, VerletPairs, fast_finalize, fast_nominal_command

        super().__init__(sw, prm, v_cap)
        self.filter = FastHookeFilter(prm, 1.0)
        self.vehicle = FastRigidBody(RigidBodyParams())
        if safety is not None:
            self.cfg = replace(self.cfg, safety="braking-barrier")
        self.control = ControlLaw(self.cfg, self.filter, fast_nominal_command, fast_finalize, safety=safety)
        self.pair_list = VerletPairs(prm.Rc)  # its own list: the pair timing pays its own rebuilds

    def pair_force(self, pos, vel):
        from encircle.kernels import fast_hooke_list

        return fast_hooke_list(pos, vel, self.prm, self.pair_list.pairs(pos))

    def pair_force_hash(self, pos, vel):
        """From scratch every call (spatial hash, no list): what a Verlet rebuild costs."""
        from encircle.kernels import fast_hooke_swarm

        return fast_hooke_swarm(pos, vel, self.prm)


PATHS = {"numpy": NumpyPath, "numba": NumbaPath}


def time_path(path: NumpyPath, repeats: int, budget_s: float) -> dict:
    """Medians over repetitions (at least 3, at most ``repeats``, stop after ``budget_s``) of one period on an evolving state."""
    state = path.sw.state.copy()
    sp = path.law(state.pos, state.vel)  # warm-up (compile / caches)
    path.dynamics(state, sp)
    path.pair_force(state.pos, state.vel)
    hash_fn = getattr(path, "pair_force_hash", None)
    if hash_fn is not None:
        hash_fn(state.pos, state.vel)
    t_pair, t_law, t_full, t_hash = [], [], [], []
    t_end = time.perf_counter() + budget_s
    for r in range(repeats):
        if hash_fn is not None:
            h0 = time.perf_counter()
            hash_fn(state.pos, state.vel)
            t_hash.append(time.perf_counter() - h0)
        c0 = time.perf_counter()
        path.pair_force(state.pos, state.vel)
        c1 = time.perf_counter()
        sp = path.law(state.pos, state.vel)
        c2 = time.perf_counter()
        state = path.dynamics(state, sp)
        c3 = time.perf_counter()
        t_pair.append(c1 - c0)
        t_law.append(c2 - c1)
        t_full.append(c3 - c1)
        if r >= 2 and c3 > t_end:
            break
    out = {
        "full_s": statistics.median(t_full),
        "law_s": statistics.median(t_law),
        "pair_s": statistics.median(t_pair),
        "full_mean_s": statistics.fmean(t_full),
        "law_mean_s": statistics.fmean(t_law),
        "pair_mean_s": statistics.fmean(t_pair),
        "repeats": len(t_full),
    }
    if t_hash:
        out["pair_hash_s"] = statistics.median(t_hash)
    lists = [x for x in (getattr(path, "pair_list", None), getattr(path.filter, "pair_list", None)) if x is not None]
    if lists:
        out["list_rebuilds"] = lists[-1].rebuilds  # the filter's list: rebuilds over warm-up + repetitions
    return out


def machine_info() -> dict:
    import numba
    import scipy

    model = platform.processor()
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=5).stdout
        for line in out.splitlines():
            if line.lower().startswith("model name"):
                model = line.split(":", 1)[1].strip()
    except Exception:  # noqa: BLE001
        pass
    return {
        "cpu": model,
        "logical_cpus": os.cpu_count(),
        "loadavg_1m": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
        "NUMBA_NUM_THREADS": os.environ.get("NUMBA_NUM_THREADS"),
        "numba_threads": numba.get_num_threads(),
        "platform": platform.platform(),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def run_bench(
    ns=DEFAULT_NS,
    backends=("numpy", "numba"),
    repeats: int = 30,
    budget_s: float = 4.0,
    form: str = "paper",
    seed: int = 0,
    log: Callable[[str], None] | None = None,
) -> dict:
    prm = HookeParams(form=cast(Form, form))  # a str from the CLI; HookeParams refuses any other value
    rows = []
    for n in ns:
        sw = bench_swarm(n, seed)
        npairs = len(pairs_within(sw.state.pos, prm.Rc))
        row = {"N": n, "pairs_within_Rc": npairs, "edges": len(sw.recv)}
        for b in backends:
            r = time_path(PATHS[b](sw, prm), repeats, budget_s)
            row.update(
                {
                    f"{b}_full_ms": 1e3 * r["full_s"],
                    f"{b}_law_ms": 1e3 * r["law_s"],
                    f"{b}_pair_ms": 1e3 * r["pair_s"],
                    f"{b}_full_mean_ms": 1e3 * r["full_mean_s"],
                    f"{b}_law_mean_ms": 1e3 * r["law_mean_s"],
                    f"{b}_pair_mean_ms": 1e3 * r["pair_mean_s"],
                    f"{b}_pair_ns_per_agent": 1e9 * r["pair_s"] / n,
                    f"{b}_agent_steps_per_s": n / r["full_s"],
                    f"{b}_repeats": r["repeats"],
                }
            )
            if "pair_hash_s" in r:
                row[f"{b}_pair_hash_ms"] = 1e3 * r["pair_hash_s"]
                row[f"{b}_pair_hash_ns_per_agent"] = 1e9 * r["pair_hash_s"] / n
            if "list_rebuilds" in r:
                row[f"{b}_list_rebuilds"] = r["list_rebuilds"]
        if "numpy" in backends and "numba" in backends:
            for k in ("full", "law", "pair"):
                row[f"speedup_{k}"] = row[f"numpy_{k}_ms"] / row[f"numba_{k}_ms"]
        rows.append(row)
        if log:
            log(format_row(row, backends))
    return {"rows": rows, "machine": machine_info(), "form": form, "backends": list(backends)}


def format_row(row: dict, backends) -> str:
    s = f"N={row['N']:>7}"
    for b in backends:
        s += (
            f" | {b}: full {row[f'{b}_full_ms']:9.3f} ms (mean {row[f'{b}_full_mean_ms']:9.3f}) law {row[f'{b}_law_ms']:8.3f} ms pair {row[f'{b}_pair_ms']:8.3f} ms"
            f" ({row[f'{b}_pair_ns_per_agent']:6.0f} ns/agent) {row[f'{b}_agent_steps_per_s']:.3g} agent-steps/s"
        )
    if "speedup_full" in row:
        s += f" | speedup full ×{row['speedup_full']:.1f} law ×{row['speedup_law']:.1f} pair ×{row['speedup_pair']:.1f}"
    return s


def markdown_table(res: dict) -> str:
    b = res["backends"]
    head = ["N"]
    for x in b:
        head += [
            f"{x} full (ms) median / mean",
            f"{x} law (ms)",
            f"{x} pair (ms) median / mean",
            f"{x} pair ns/agent",
            f"{x} agent-steps/s",
        ]
        if any(f"{x}_pair_hash_ms" in r for r in res["rows"]):
            head += [f"{x} pair from scratch ns/agent", f"{x} list rebuilds"]
    if len(b) == 2:
        head += ["×full", "×law", "×pair"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in res["rows"]:
        c = [f"{r['N']:,}"]
        for x in b:
            c += [
                f"{r[f'{x}_full_ms']:.4g} / {r.get(f'{x}_full_mean_ms', float('nan')):.4g}",
                f"{r[f'{x}_law_ms']:.4g}",
                f"{r[f'{x}_pair_ms']:.4g} / {r.get(f'{x}_pair_mean_ms', float('nan')):.4g}",
                f"{r[f'{x}_pair_ns_per_agent']:.0f}",
                f"{r[f'{x}_agent_steps_per_s']:.3g}",
            ]
            if f"{x}_pair_hash_ms" in r:
                c += [f"{r[f'{x}_pair_hash_ns_per_agent']:.0f}", f"{r.get(f'{x}_list_rebuilds', '')} / {r[f'{x}_repeats']}"]
        if len(b) == 2:
            c += [f"{r['speedup_full']:.1f}", f"{r['speedup_law']:.1f}", f"{r['speedup_pair']:.1f}"]
        lines.append("| " + " | ".join(c) + " |")
    return "\n".join(lines)


def write_bench(res: dict, out_dir: Path) -> list[Path]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = res["rows"]
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with (out_dir / "bench.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    (out_dir / "bench.json").write_text(json.dumps(res, indent=2))
    m = res["machine"]
    md = [
        f"# encircle bench ({res['form']} Hooke form, one 20 Hz period: law + rigid body, 12.5 RK4 steps of 4 ms, attitude loop 250 Hz)",
        "",
        f"Machine: {m['cpu']}, {m['logical_cpus']} logical CPUs, load {m['loadavg_1m']}; python {m['python']}, numpy {m['numpy']}, "
        f"scipy {m['scipy']}, numba {m['numba']}; NUMBA_NUM_THREADS={m['NUMBA_NUM_THREADS']}; {m['date_utc']}",
        "",
        "Medians (and means, which include the Verlet-list rebuilds) of repeated periods on an evolving state; ×: numpy time / numba time (medians), measured in the same run.",
        "",
        markdown_table(res),
    ]
    (out_dir / "bench.md").write_text("\n".join(md) + "\n")
    plot_bench(res, out_dir / "bench.png")
    return [out_dir / f for f in ("bench.csv", "bench.json", "bench.md", "bench.png")]


def plot_bench(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = res["rows"]
    N = np.array([r["N"] for r in rows])
    fig, ax = plt.subplots(figsize=(7.5, 5))
    styles = {"numpy": "--", "numba": "-"}
    for b in res["backends"]:
        for k, mk, lbl in (("full", "o", "full period"), ("law", "s", "control law"), ("pair", "^", "pair force")):
            ax.loglog(N, [r[f"{b}_{k}_ms"] for r in rows], styles.get(b, "-"), marker=mk, label=f"{b}: {lbl}")
    ax.loglog(N, 50.0 * np.ones_like(N, dtype=float), "k:", lw=0.8, label="20 Hz budget (50 ms)")
    ax.set_xlabel("agents N")
    ax.set_ylabel("time per 20 Hz period (ms, median)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("encircle: time per period, single thread")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ------------------------------------------------------------------------------------------ memory mode
class StreamingLog:
    """Decimated log for big swarms that never holds the full time series in memory.

    Per record: the full state of ``agents`` (a subset, default the first 100) goes to ``.npy``
    memmaps on disk (float32), and swarm-wide summaries (min pair distance, collisions below Rs,
    max/mean tracking error, max speed) go to a small table. Memory: O(N) for the current state
    plus O(K · n_logged), instead of the runner's 8 arrays of K × N (14 bytes·N·(5·3+3)·K).
    """

    def __init__(self, out_dir: Path, n_records: int, agents: np.ndarray):
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.agents = np.asarray(agents, dtype=np.intp)
        na = len(self.agents)
        mm = np.lib.format.open_memmap
        self.t = np.zeros(n_records)
        self.pos = mm(self.out / "pos.npy", mode="w+", dtype=np.float32, shape=(n_records, na, 3))
        self.vel = mm(self.out / "vel.npy", mode="w+", dtype=np.float32, shape=(n_records, na, 3))
        self.euler = mm(self.out / "euler.npy", mode="w+", dtype=np.float32, shape=(n_records, na, 3))
        self.summary = np.zeros(
            n_records,
            dtype=[
                ("t", "f8"),
                ("min_dist", "f8"),
                ("n_below_rs", "i8"),
                ("max_track_err", "f8"),
                ("mean_track_err", "f8"),
                ("max_speed", "f8"),
            ],
        )
        self.n = 0

    def record(self, t: float, state: SwarmState, slot: np.ndarray, Rs: float, radius: float) -> None:
        from encircle.kernels import fast_nearest_within

        r = self.n
        a = self.agents
        self.t[r] = t
        self.pos[r], self.vel[r], self.euler[r] = state.pos[a], state.vel[a], state.euler[a]
        nn, _ = fast_nearest_within(state.pos, radius)
        err = np.hypot(state.pos[:, 0] - slot[:, 0], state.pos[:, 1] - slot[:, 1])
        below = int(np.count_nonzero(nn < Rs) // 2) if np.isfinite(nn).any() else 0  # pairs (approx.: mutual nearest)
        self.summary[r] = (
            t,
            float(nn.min()) if len(nn) else np.inf,
            below,
            float(err.max()),
            float(err.mean()),
            float(np.linalg.norm(state.vel, axis=1).max()),
        )
        self.n += 1

    def close(self) -> dict:
        for a in (self.pos, self.vel, self.euler):
            a.flush()
        np.save(self.out / "t.npy", self.t[: self.n])
        np.save(self.out / "agents.npy", self.agents)
        np.save(self.out / "summary.npy", self.summary[: self.n])
        s = self.summary[: self.n]
        return {
            "records": self.n,
            "min_distance_m": float(s["min_dist"].min()) if self.n else None,
            "max_tracking_error_m": float(s["max_track_err"].max()) if self.n else None,
        }


def long_run(
    n: int,
    duration_s: float,
    out_dir: Path,
    backend: str = "numba",
    decimation: int = 20,
    n_logged: int = 100,
    seed: int = 0,
    v_cap: float | None = 1.2,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """A ``duration_s`` run of the bench swarm (targets moving at 0.3 m/s north, speed cap ``v_cap`` as in the
    paper's avoidance phase) with :class:`StreamingLog`.
    Returns timings, peak RSS and the summary."""
    import resource

    prm = HookeParams()
    sw = bench_swarm(n, seed)
    path = PATHS[backend](sw, prm, v_cap=v_cap)
    K = int(round(duration_s / PERIOD))
    log = StreamingLog(out_dir, (K + decimation - 1) // decimation, np.linspace(0, n - 1, min(n_logged, n)).astype(np.intp))
    state = sw.state.copy()
    chi0 = sw.chi_p.copy()
    t_law, t_dyn = [], []
    wall0 = time.perf_counter()
    for k in range(K):
        t = k * PERIOD
        sw.chi_p = chi0 + t * sw.chi_v
        c0 = time.perf_counter()
        sp = path.law(state.pos, state.vel)
        c1 = time.perf_counter()
        if k % decimation == 0:
            log.record(t, state, sw.chi_p + sw.rho_p, prm.Rs, prm.Rc)
        c2 = time.perf_counter()
        state = path.dynamics(state, sp)
        t_law.append(c1 - c0)
        t_dyn.append(time.perf_counter() - c2)
        if progress:
            progress(k + 1, K)
    summ = log.close()
    return {
        "N": n,
        "duration_s": duration_s,
        "periods": K,
        "backend": backend,
        "decimation": decimation,
        "wall_s": time.perf_counter() - wall0,
        "law_ms_median": 1e3 * float(np.median(t_law)),
        "dynamics_ms_median": 1e3 * float(np.median(t_dyn)),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        **summ,
        "runner_in_memory_log_mb": 8 * n * (5 * 3 + 2) * ((K + decimation - 1) // decimation) / 2**20,
    }
