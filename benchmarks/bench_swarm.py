#!/usr/bin/env python
"""``encircle bench`` as a script: sets the single-thread environment before numpy/numba load.

    python benchmarks/bench_swarm.py [--runner [--full]] [--quick] [--out runs/bench] [--n 5,100] [--peers]
        [--peers-only] [--long-run 100000]

Same options as ``encircle bench``; ``--peers`` also times crazyflow and rotorpy in their own venvs
(:mod:`encircle.experiments.peers`), ``--peers-only`` skips our own figures (ratios then use the
``bench.json`` already in ``--out``).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # numba threads: the command sets them
    os.environ.setdefault(_v, "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--peers-only" in argv:
        argv.remove("--peers-only")
        from encircle.experiments.peers import run_peers

        out = Path(argv[argv.index("--out") + 1]) if "--out" in argv else Path("runs/bench")
        run_peers(out, max_n=10_000 if "--quick" in argv else None, peers_dir=ROOT / "build" / "peers")
        return 0
    import typer

    from encircle.cli.bench_cmds import bench_cmd

    if "--peers" in argv and "--peers-dir" not in argv:
        argv += ["--peers-dir", str(ROOT / "build" / "peers")]
    app = typer.Typer(add_completion=False)
    app.command()(bench_cmd)
    return app(argv, standalone_mode=False) or 0


if __name__ == "__main__":
    sys.exit(main())
