"""``encircle bench --runner``: what a user's scenario costs end to end, next to the kernels alone and a
peer simulator, for N = 10 … 100,000 hunters in one run.

For each N (groups of 20, :func:`~encircle.experiments.swarm_scenario.swarm_scenario`: the compiled
kernels, rigid body, a moving target per group) it measures, in this order and in the same process:

* **kernels alone** — the bench harness's full period (law + rigid body, :func:`encircle.experiments.bench.time_path`)
  on the synthetic swarm of the same N, with 1 thread and with every thread numba has (medians; the mean
  with every thread × the run's periods is the floor a run could reach); the harness's law is the
  paper's, so with the default law (safety layer) the run is also set against the **same law's kernels
  alone**: the harness with the braking barrier after its law (``kernel_only(law="default")``);
* **simulate()** — the whole run through :func:`encircle.sim.runner.simulate` (scenario built and
  validated beforehand, kernels compiled), with its own breakdown (control law, vehicle model, distance
  check, the rest) from ``SimResult.extra["timing_s"]``;
* **encircle run** — the same scenario through the command line in a child process, outputs written
  (no figures or animation), optionally: its wall time, the simulation's share (``metrics.json``), the
  output's size and the child's peak RSS (``wait4``);
* **crazyflow** — its median 20 Hz period at the same N (dynamics only; ``peers.py``'s script and venv),
  where ``peers`` is on and it answers in time.

Every figure is seconds of wall time per simulated second; ratios are within this run.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

QUICK_RUNNER_NS = (10, 100, 1_000, 10_000)
FULL_RUNNER_NS = (10, 100, 1_000, 10_000, 100_000)
PERIOD_S = 0.05


def _threads() -> int:
    import numba

    return int(numba.get_num_threads())


def kernel_only(n: int, threads: int, budget_s: float = 3.0, law: str = "paper") -> tuple[float, float]:
    """Median and mean full period (law + rigid body) of the bench harness at N with ``threads`` numba threads (s).

    ``law="default"``: the harness's law with the scenarios' safety layer after it (the braking barrier of
    :func:`~encircle.experiments.swarm_scenario.swarm_scenario`'s default law, its numba row kernel and
    per-agent solver, the priority allocation) — the kernels of the law a default run flies."""
    import numba

    from encircle.control.avoidance import HookeParams
    from encircle.experiments import bench as B

    safety = None
    if law == "default":
        from encircle.config.scenario import load_scenario_dict
        from encircle.experiments.swarm_scenario import swarm_scenario
        from encircle.sim.avoidance import make_safety_filter

        safety = make_safety_filter(load_scenario_dict(swarm_scenario(min(n, 20), duration_s=1.0, law="default")))
    old = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        r = B.time_path(B.NumbaPath(B.bench_swarm(n), HookeParams(), safety=safety), 30, budget_s)
    finally:
        numba.set_num_threads(old)
    return float(r["full_s"]), float(r["full_mean_s"])


def time_simulate(n: int, duration_s: float, threads: int, law: str = "default") -> dict:
    """One ``simulate()`` of the N-hunter scenario: wall time, setup, and the in-run breakdown."""
    import numba

    from encircle.config.scenario import load_scenario_dict
    from encircle.experiments.swarm_scenario import swarm_scenario
    from encircle.sim.mission import build_mission
    from encircle.sim.runner import simulate

    t0 = time.perf_counter()
    scn = load_scenario_dict(swarm_scenario(n, duration_s=duration_s, law=law))
    m = build_mission(scn)
    setup = time.perf_counter() - t0
    old = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        c0, p0, t0 = time.perf_counter(), time.process_time(), time.thread_time()
        res = simulate(scn, mission=m)
        wall = time.perf_counter() - c0
        cpu, main_cpu = time.process_time() - p0, time.thread_time() - t0
    finally:
        numba.set_num_threads(old)
    tm = res.extra.get("timing_s", {})
    return {
        "setup_s": setup,
        "simulate_s": wall,
        "simulate_cpu_s": cpu,  # CPU time of the whole process (all threads) during simulate()
        "simulate_main_cpu_s": main_cpu,  # of the simulator's thread alone
        "periods": len(res.control_time_s),
        "control_s": tm.get("control", float("nan")),
        "vehicle_s": tm.get("vehicle", float("nan")),
        "distance_s": tm.get("distance", float("nan")),
        "writer_cpu_s": tm.get("writer_cpu", 0.0),  # a streamed log's writer thread (beside the run, not in it)
        "min_distance_m": res.min_distance_m,
    }


#: the child of ``outputs=False``: what ``encircle run`` does up to the outputs (read and validate the file,
#: simulate with the resource guard's log store, metrics), then ``metrics.json`` only
_NO_OUTPUTS = """import json, sys
from pathlib import Path
from encircle.cli.budget import plan_run
from encircle.config.scenario import load_scenario
from encircle.experiments.metrics import compute_metrics
from encircle.sim.runner import simulate
scn = load_scenario(sys.argv[1]); out = Path(sys.argv[2]); out.mkdir(parents=True, exist_ok=True)
if plan_run(scn, out).store == "disk":
    scn = scn.model_copy(update={"log": scn.log.model_copy(update={"store": "disk", "dir": str(out / "log")})})
(out / "metrics.json").write_text(json.dumps(compute_metrics(simulate(scn)), default=str))
"""


def time_cli_run(
    n: int, duration_s: float, work: Path, timeout_s: float = 3600.0, outputs: bool = True, law: str = "default"
) -> dict:
    """``encircle run`` of the N-hunter scenario (a YAML file) in a child process, outputs written without
    figures or animation: wall time, the simulation's wall time (``metrics.json``), output size, peak RSS
    (``wait4``). ``outputs=False``: the same child up to the outputs (:data:`_NO_OUTPUTS`), for sizes whose
    time series the writer cannot hold."""
    from encircle.experiments.swarm_scenario import swarm_scenario

    work.mkdir(parents=True, exist_ok=True)
    scn_path = work / f"swarm-{n}.yaml"
    scn_path.write_text(json.dumps(swarm_scenario(n, duration_s=duration_s, law=law), separators=(",", ":")))  # JSON is YAML
    out = work / f"run-{n}"
    if outputs:
        cmd = [sys.executable, "-m", "encircle.cli.main", "run", str(scn_path), "--out", str(out), "--no-plots", "--no-animation"]
    else:
        cmd = [sys.executable, "-c", _NO_OUTPUTS, str(scn_path), str(out)]
    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        deadline = t0 + timeout_s
        while True:
            pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() > deadline:
                proc.kill()
                pid, status, ru = os.wait4(proc.pid, 0)
                return {"cli_note": f"timed out after {timeout_s:.0f} s"}
            time.sleep(0.05)
        wall = time.perf_counter() - t0
        if os.waitstatus_to_exitcode(status) != 0:
            log.seek(0)
            tail = log.read().decode(errors="replace").strip().splitlines()[-1:]
            return {"cli_note": f"exit {os.waitstatus_to_exitcode(status)}: {' '.join(tail)[:200]}"}
    metrics = json.loads((out / "metrics.json").read_text())
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    return {
        "cli_outputs": outputs,
        "cli_s": wall,
        "cli_simulate_s": float(metrics.get("wall_time_s", float("nan"))),
        "cli_output_mb": size / 1e6,
        "cli_peak_rss_mb": ru.ru_maxrss / 1024.0,
        "cli_files": sorted(f.name for f in out.iterdir()),
    }


def crazyflow_period(n: int, peers_dir: Path, timeout_s: float = 240.0) -> tuple[float | None, str]:
    """The median 20 Hz period of crazyflow (s) at N (``peers.py``'s script) and, without one, why not."""
    from encircle.experiments.peers import CRAZYFLOW_SCRIPT, ensure_peer

    try:
        py = ensure_peer("crazyflow", peers_dir)
    except Exception as exc:  # noqa: BLE001
        return None, f"not installed ({exc})"
    script = Path(peers_dir) / "crazyflow_bench.py"
    script.write_text(CRAZYFLOW_SCRIPT)
    try:
        p = subprocess.run([str(py), str(script), str(n), "2"], capture_output=True, text=True, timeout=timeout_s, cwd=peers_dir)
    except subprocess.TimeoutExpired:
        return None, f"no result in {timeout_s:.0f} s"
    for line in p.stdout.splitlines():
        if line.startswith("{"):
            return float(json.loads(line)["period_ms"]) / 1e3, ""
    tail = (p.stderr.strip().splitlines() or ["no output"])[-1]
    return None, f"failed (exit {p.returncode}: {tail[:160]})"


def run_runner_bench(
    ns=QUICK_RUNNER_NS,
    duration_s: float = 10.0,
    cli: bool = True,
    cli_max_n: int | None = None,
    outputs: bool = True,
    peers: bool = False,
    peers_dir: Path = Path("build/peers"),
    work: Path | None = None,
    log: Callable[[str], None] | None = None,
    budget_s: float = 3.0,
    law: str = "default",
) -> dict:
    """The runner table (see the module docstring); ``cli_max_n``: ``encircle run`` only up to this N;
    ``outputs=False``: the child stops before the outputs; ``budget_s``: seconds per kernel-only timing;
    ``law``: the scenarios' law (:func:`~encircle.experiments.swarm_scenario.swarm_scenario`: ``default``
    with the safety layer and deadlock resolution, ``paper`` without them, as the harness's kernels)."""
    from encircle.experiments.bench import machine_info
    from encircle.kernels import warmup

    threads = _threads()
    warmup(parallel=threads > 1)
    work = Path(work or tempfile.mkdtemp(prefix="encircle-runner-bench-"))
    rows = []
    for n in ns:
        row: dict = {"N": n, "groups": max(1, n // 20), "duration_s": duration_s, "threads": threads}
        (k1, _), (kt, kt_mean) = kernel_only(n, 1, budget_s), kernel_only(n, threads, budget_s)
        row.update({"kernel_1t_ms": 1e3 * k1, f"kernel_{threads}t_ms": 1e3 * kt, "threads_speedup": k1 / kt})
        if law == "default":  # the same law's kernels: the harness with the safety layer (kernel_only)
            _, kl_mean = kernel_only(n, threads, budget_s, law="default")
        else:
            kl_mean = kt_mean
        s = time_simulate(n, duration_s, threads, law)
        K = s["periods"]
        rest = s["simulate_s"] - s["control_s"] - s["vehicle_s"] - s["distance_s"]
        row.update(s)
        row.update(
            {
                "simulate_per_sim_s": s["simulate_s"] / duration_s,
                "kernel_per_sim_s": kt_mean * K / duration_s,
                "simulate_over_kernel": s["simulate_s"] / (kt_mean * K),
                "same_law_kernel_per_sim_s": kl_mean * K / duration_s,
                "simulate_over_same_law_kernel": s["simulate_s"] / (kl_mean * K),
                "simulate_over_in_run_kernels": s["simulate_s"] / (s["control_s"] + s["vehicle_s"]),
                "in_run_kernels_per_sim_s": (s["control_s"] + s["vehicle_s"]) / duration_s,
                "distance_per_sim_s": s["distance_s"] / duration_s,
                "rest_per_sim_s": rest / duration_s,
            }
        )
        if cli and (cli_max_n is None or n <= cli_max_n):
            c = time_cli_run(n, duration_s, work, outputs=outputs, law=law)
            row.update(c)
            if "cli_s" in c:
                row["cli_per_sim_s"] = c["cli_s"] / duration_s
        if peers:
            cf, why = crazyflow_period(n, peers_dir)
            if cf is None:
                row["crazyflow_note"] = why
            else:
                row["crazyflow_per_sim_s"] = cf / PERIOD_S
                row["crazyflow_over_simulate"] = row["crazyflow_per_sim_s"] / row["simulate_per_sim_s"]
        rows.append(row)
        if log:
            log(format_runner_row(row))
    return {"rows": rows, "machine": machine_info(), "duration_s": duration_s, "threads": threads, "law": law}


def format_runner_row(r: dict) -> str:
    t = r["threads"]
    s = (
        f"N={r['N']:>7} groups={r['groups']:>5}: simulate {r['simulate_per_sim_s']:.4g} s/sim-s "
        f"(kernels {r['in_run_kernels_per_sim_s']:.3g}, distance {r['distance_per_sim_s']:.3g}, rest {r['rest_per_sim_s']:.3g}; "
        f"writer thread CPU {r.get('writer_cpu_s', 0.0) / r['duration_s']:.3g}; CPU "
        f"{r.get('simulate_cpu_s', float('nan')) / r['duration_s']:.3g} s/sim-s all threads, "
        f"{r.get('simulate_main_cpu_s', float('nan')) / r['duration_s']:.3g} the simulator's) | "
        f"kernels alone {r['kernel_per_sim_s']:.4g} s/sim-s → ×{r['simulate_over_kernel']:.2f} "
        f"(same law's kernels alone {r.get('same_law_kernel_per_sim_s', r['kernel_per_sim_s']):.4g} s/sim-s → "
        f"×{r.get('simulate_over_same_law_kernel', r['simulate_over_kernel']):.2f}) "
        f"(× its own kernel time {r['simulate_over_in_run_kernels']:.2f}) | "
        f"period {r['kernel_1t_ms']:.3g} ms 1 thread, {r[f'kernel_{t}t_ms']:.3g} ms {t} threads (×{r['threads_speedup']:.2f})"
    )
    if "cli_per_sim_s" in r:
        s += " | encircle run" + ("" if r["cli_outputs"] else " (no outputs)")
        s += f" {r['cli_per_sim_s']:.4g} s/sim-s, {r['cli_output_mb']:.1f} MB, peak RSS {r['cli_peak_rss_mb']:.0f} MB"
    elif "cli_note" in r:
        s += f" | encircle run: {r['cli_note']}"
    if "crazyflow_per_sim_s" in r:
        s += f" | crazyflow {r['crazyflow_per_sim_s']:.4g} s/sim-s"
    elif "crazyflow_note" in r:
        s += f" | crazyflow: {r['crazyflow_note']}"
    return s


def runner_markdown(res: dict) -> str:
    t = res["threads"]
    head = [
        "N (groups)",
        "simulate() s per sim-s",
        "of which kernels / distance check / rest",
        f"kernels alone ({t} threads)",
        "simulate ÷ kernels alone / ÷ its own kernel time",
        "same law's kernels alone (÷)",
        "period 1 thread / " + f"{t} threads (×)",
        "encircle run s per sim-s",
        "outputs, peak RSS",
        "crazyflow s per sim-s (dynamics only)",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in res["rows"]:
        cli = f"{r['cli_per_sim_s']:.3g}" if "cli_per_sim_s" in r else r.get("cli_note", "—")
        if "cli_per_sim_s" in r and not r["cli_outputs"]:
            cli += " (no outputs)"
        outs = f"{r['cli_output_mb']:.1f} MB, {r['cli_peak_rss_mb']:.0f} MB" if "cli_per_sim_s" in r else "—"
        cf = f"{r['crazyflow_per_sim_s']:.3g}" if "crazyflow_per_sim_s" in r else r.get("crazyflow_note", "—")
        lines.append(
            "| "
            + " | ".join(
                [
                    f"{r['N']:,} ({r['groups']:,})",
                    f"{r['simulate_per_sim_s']:.3g}",
                    f"{r['in_run_kernels_per_sim_s']:.3g} / {r['distance_per_sim_s']:.3g} / {r['rest_per_sim_s']:.3g}",
                    f"{r['kernel_per_sim_s']:.3g}",
                    f"{r['simulate_over_kernel']:.2f} / {r['simulate_over_in_run_kernels']:.2f}",
                    f"{r.get('same_law_kernel_per_sim_s', r['kernel_per_sim_s']):.3g} "
                    f"(×{r.get('simulate_over_same_law_kernel', r['simulate_over_kernel']):.2f})",
                    f"{r['kernel_1t_ms']:.3g} / {r[f'kernel_{t}t_ms']:.3g} ms (×{r['threads_speedup']:.2f})",
                    cli,
                    outs,
                    cf,
                ]
            )
            + " |"
        )
    return "\n".join(lines)


def write_runner_bench(res: dict, out_dir: Path) -> list[Path]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = res["rows"]
    keys = list(dict.fromkeys(k for r in rows for k in r if k != "cli_files"))
    with (out_dir / "runner.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    (out_dir / "runner.json").write_text(json.dumps(res, indent=2))
    m = res["machine"]
    md = [
        f"# encircle bench --runner ({res['duration_s']:g} s simulated per N, groups of 20 hunters, one moving target each; "
        f"law: {res.get('law', 'default')})",
        "",
        f"Machine: {m['cpu']}, {m['logical_cpus']} logical CPUs, load {m['loadavg_1m']}; numba threads {res['threads']}; {m['date_utc']}",
        "",
        "Seconds of wall time per simulated second (1 = real time). Kernels alone: the bench harness's mean full "
        "period (law + rigid body) at the same N × the run's periods; its own kernel time: the run's control law "
        "and vehicle model; period: the harness's median, 1 thread and all threads. Ratios within this run.",
        "",
        runner_markdown(res),
    ]
    (out_dir / "runner.md").write_text("\n".join(md) + "\n")
    plot_runner(res, out_dir / "runner.png")
    return [out_dir / f for f in ("runner.csv", "runner.json", "runner.md", "runner.png")]


def plot_runner(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = res["rows"]
    t = res["threads"]
    fig, ax = plt.subplots(figsize=(7.5, 5))
    series = [
        ("simulate_per_sim_s", "-o", "simulate()"),
        ("cli_per_sim_s", "-s", "encircle run (outputs written)"),
        ("kernel_per_sim_s", "--^", f"kernels alone ({t} threads)"),
        ("crazyflow_per_sim_s", ":d", "crazyflow (dynamics only)"),
    ]
    for key, style, label in series:
        pts = [(r["N"], r[key]) for r in rows if r.get(key) is not None and np.isfinite(r[key])]
        if pts:
            ax.loglog(*zip(*pts), style, label=label)
    k1 = [(r["N"], r["kernel_1t_ms"] / 1e3 / PERIOD_S) for r in rows]
    ax.loglog(*zip(*k1), "--v", label="kernels alone (1 thread)")
    ns = [r["N"] for r in rows]
    ax.loglog([min(ns), max(ns)], [1.0, 1.0], "k:", lw=0.8, label="real time")
    ax.set_xlabel("hunters N (groups of 20)")
    ax.set_ylabel("wall time per simulated second (s)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("encircle: a scenario end to end vs the kernels alone")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
