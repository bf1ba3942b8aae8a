#!/usr/bin/env python
"""Benchmark of one 20 Hz period for N = 5 … 100,000 agents, numpy reference vs numba kernels (issue 7).

    NUMBA_NUM_THREADS=1 python benchmarks/bench_swarm.py [--quick] [--out runs/bench] [--n 5,100] [--peers | --peers-only]

Same options as ``encircle bench`` (this script sets the single-thread environment before numpy/numba
load). ``--peers`` also times two peer simulators on the same machine in the same run, each in its own
venv under ``build/peers/<name>`` (created with ``python -m venv`` + ``pip install`` from the package
index on first use) and writes ``peers.csv`` / ``peers.md`` next to ``bench.csv``:

* crazyflow 0.4 (JAX on CPU, float32, single-threaded XLA): ``Sim(n_drones=N, control=attitude,
  integrator=rk4, freq=500, attitude_freq=250)``, one period = ``step(25)`` (the same 25 RK4 steps of
  2 ms and 250 Hz attitude loop as ours; dynamics only, no swarm law);
* rotorpy 3.0 ``Multirotor`` (numpy/scipy ``solve_ivp``, one object per drone, ``cmd_ctatt``), one
  period = 12.5 steps of 4 ms (its attitude loop runs once per step, 250 Hz), N ≤ 10 only.
  TODO: rotorpy's ``BatchedMultirotor`` needs PyTorch; the only torch on the package index pulls the
  CUDA wheels (several GB), so the batched variant is not timed here.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

for _v in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

ROOT = Path(__file__).resolve().parents[1]
PEERS_DIR = ROOT / "build" / "peers"
PEERS = {
    "crazyflow": {"pip": "crazyflow==0.4.0", "ns": (5, 10, 100, 1000, 10000)},
    "rotorpy": {"pip": "rotorpy==3.0.0", "ns": (5, 10)},
}

CRAZYFLOW_SCRIPT = 'import os, sys, time, json\nos.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")\nos.environ.setdefault("JAX_PLATFORMS", "cpu")\nimport jax, jax.numpy as jnp\nimport numpy as np\nfrom crazyflow.sim import Sim\nfrom crazyflow.control import Control\nfrom crazyflow.sim.integration import Integrator\nns = [int(x) for x in sys.argv[1].split(",")]\nbudget = float(sys.argv[2]) if len(sys.argv) > 2 else 3.0\nrows = []\nfor n in ns:\n    sim = Sim(n_worlds=1, n_drones=n, control=Control.attitude, integrator=Integrator.rk4, freq=500, attitude_freq=250)\n    sim.reset()\n    cmd = np.zeros((1, n, 4)); cmd[..., 3] = 0.3  # roll, pitch, yaw, collective thrust (N), ~hover for a 30 g Crazyflie\n    cmd = jnp.asarray(cmd, dtype=jnp.float32)\n    t0 = time.perf_counter(); sim.attitude_control(cmd); sim.step(25); jax.block_until_ready(sim.data); tc = time.perf_counter() - t0\n    ts = []; end = time.perf_counter() + budget\n    while len(ts) < 3 or (time.perf_counter() < end and len(ts) < 30):\n        c0 = time.perf_counter(); sim.attitude_control(cmd); sim.step(25); jax.block_until_ready(sim.data); ts.append(time.perf_counter() - c0)\n    rows.append({"peer": "crazyflow", "N": n, "period_ms": 1e3 * float(np.median(ts)), "first_call_s": tc, "repeats": len(ts)})\n    print(json.dumps(rows[-1]), flush=True)\n'

ROTORPY_SCRIPT = 'import os, sys, time, json\nfor v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):\n    os.environ.setdefault(v, "1")\nimport numpy as np\nfrom rotorpy.vehicles.multirotor import Multirotor\nfrom rotorpy.vehicles.crazyflie_params import quad_params\nns = [int(x) for x in sys.argv[1].split(",")]\nbudget = float(sys.argv[2]) if len(sys.argv) > 2 else 3.0\n# one 20 Hz period = 12.5 steps of 4 ms (their attitude loop runs once per step: 250 Hz); we do 12 + 13 alternately -> 12.5 mean\nfor n in ns:\n    vs = [Multirotor(quad_params, control_abstraction="cmd_ctatt", aero=False) for _ in range(n)]\n    states = [v.initial_state for v in vs]\n    hover = quad_params["mass"] * 9.81\n    ctrl = {"cmd_thrust": hover, "cmd_q": np.array([0, 0, 0, 1.0]), "cmd_motor_speeds": None, "cmd_moment": None,\n            "cmd_w": None, "cmd_v": None, "cmd_acc": None, "cmd_motor_thrusts": None}\n    def period(k):\n        for i, v in enumerate(vs):\n            for _ in range(12 + (k % 2)):\n                states[i] = v.step(states[i], ctrl, 0.004)\n    period(0)\n    ts, end, k = [], time.perf_counter() + budget, 0\n    while len(ts) < 4 or (time.perf_counter() < end and len(ts) < 30):\n        c0 = time.perf_counter(); period(k); ts.append(time.perf_counter() - c0); k += 1\n    print(json.dumps({"peer": "rotorpy (Multirotor, numpy/scipy solve_ivp, loop over drones)", "N": n,\n                      "period_ms": 1e3 * float(np.median(ts)), "repeats": len(ts)}), flush=True)\n'


def ensure_peer(name: str) -> Path:
    venv = PEERS_DIR / name
    py = venv / "bin" / "python"
    if not py.exists():
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    probe = subprocess.run([str(py), "-c", f"import {name}"], capture_output=True)
    if probe.returncode != 0:
        subprocess.run([str(py), "-m", "pip", "install", "-q", PEERS[name]["pip"]], check=True, timeout=900)
    return py


def run_peers(out_dir: Path, budget: float = 3.0, max_n: int | None = None, per_n_timeout: float = 240.0) -> list[dict]:
    rows = []
    scripts = {"crazyflow": CRAZYFLOW_SCRIPT, "rotorpy": ROTORPY_SCRIPT}
    for name in PEERS:
        try:
            py = ensure_peer(name)
        except Exception as exc:  # noqa: BLE001
            print(f"peer {name}: could not be installed ({exc}); skipped", file=sys.stderr)
            continue
        script = PEERS_DIR / f"{name}_bench.py"
        script.write_text(scripts[name])
        ns = [n for n in PEERS[name]["ns"] if max_n is None or n <= max_n]
        for n in ns:  # one process per N, so a slow N (JAX compile) cannot take the others with it
            try:
                proc = subprocess.run([str(py), str(script), str(n), str(budget)], capture_output=True, text=True, cwd=PEERS_DIR,
                                      timeout=per_n_timeout)
            except subprocess.TimeoutExpired:
                print(f"peer {name} N={n}: no result within {per_n_timeout} s; skipped (and larger N)", file=sys.stderr)
                rows.append({"peer": name, "N": n, "period_ms": None, "note": f"timed out after {per_n_timeout} s"})
                break
            for line in proc.stdout.splitlines():
                if line.startswith("{"):
                    r = json.loads(line)
                    r["agent_steps_per_s"] = r["N"] / (r["period_ms"] / 1e3)
                    rows.append(r)
                    print(f"peer {r['peer']} N={r['N']}: {r['period_ms']:.3f} ms per 20 Hz period", file=sys.stderr)
            if proc.returncode != 0:
                print(f"peer {name} N={n} failed: {proc.stderr[-2000:]}", file=sys.stderr)
                break
    out_dir.mkdir(parents=True, exist_ok=True)
    if rows:
        keys = list(dict.fromkeys(k for r in rows for k in r))
        with (out_dir / "peers.csv").open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(rows)
        md = ["| peer | N | ms per 20 Hz period (median) | agent-steps/s |", "|---|---|---|---|"]
        md += [f"| {r['peer']} | {r['N']:,} | " + ("—" if r["period_ms"] is None else f"{r['period_ms']:.4g} | {r['agent_steps_per_s']:.3g}")
               + (f" ({r['note']})" if r.get("note") else "") + " |" for r in rows]
        (out_dir / "peers.md").write_text("\n".join(md) + "\n")
    return rows


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    peers = "--peers" in argv
    peers_only = "--peers-only" in argv
    if peers_only:
        argv.remove("--peers-only")
        peers = True
    if peers:
        argv.remove("--peers") if "--peers" in argv else None
    import typer

    from encircle.cli.bench_cmds import bench_cmd

    app = typer.Typer(add_completion=False)
    app.command()(bench_cmd)
    rc = 0 if peers_only else (app(argv, standalone_mode=False) or 0)
    if peers:
        out = Path("runs/bench")
        if "--out" in argv:
            out = Path(argv[argv.index("--out") + 1])
        run_peers(out, max_n=10_000 if "--quick" in argv else None)
    return rc


if __name__ == "__main__":
    sys.exit(main())
