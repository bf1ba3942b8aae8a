#!/usr/bin/env python
"""Benchmark of one 20 Hz period for N = 5 … 100,000 agents, numpy reference vs numba kernels (issue 7).

    NUMBA_NUM_THREADS=1 python benchmarks/bench_swarm.py [--quick] [--out runs/bench] [--peers]

Same as ``encircle bench`` (this script sets the single-thread environment before numpy/numba load).

Peers (``--peers``): crazyflow 0.4 (JAX, CPU) and rotorpy 3.0 (batched), each in its own venv under
``build/peers/``. TODO (not done in issue 7's time box): create the venvs
(``python -m venv build/peers/<name> && build/peers/<name>/bin/pip install <name>==<ver>``), run a
small timing script in each (N = 5, 10, 100, 1000 drones hovering, one 20 Hz period of their
simulator = same 25 physics steps, single thread: ``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false
intra_op_parallelism_threads=1``), and add their rows to bench.csv. Until then the script prints the
published reference figures for context only and does not mix them into the measured table.
"""

from __future__ import annotations

import os
import sys

for _v in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

PEER_REFERENCE = {  # measured elsewhere on this kind of machine, one core (issue 7 text); NOT measured by this script
    "crazyflow 0.4 (JAX CPU)": {"N=5": "0.66 ms", "N=1000": "13.7 ms"},
    "rotorpy 3.0 batched": {"N=10": "6.9 ms"},
}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--peers" in argv:
        argv.remove("--peers")
        print("peers: TODO — venvs under build/peers/ are not created yet; reference figures (not measured here):")
        for k, v in PEER_REFERENCE.items():
            print(f"  {k}: {v}")
    from encircle.cli.bench_cmds import bench_cmd  # noqa: F401
    import typer

    app = typer.Typer(add_completion=False)
    app.command()(bench_cmd)
    return app(argv, standalone_mode=False) or 0


if __name__ == "__main__":
    sys.exit(main())
