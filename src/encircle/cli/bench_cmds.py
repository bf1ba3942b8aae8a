"""``encircle bench | sweep``: speed and scale. The commands only parse arguments and call
``encircle.experiments.bench`` / ``encircle.experiments.sweep``. ``register(app)`` adds them to the
main app (this module does not import it); ``python -m encircle.cli.bench_cmds COMMAND ...`` runs them
standalone."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from encircle.cli.common import fail as _fail
from encircle.cli.common import parse_sets as _sets
from encircle.cli.common import progress as _progress


def _ns(spec: str) -> tuple[int, ...]:
    try:
        return tuple(int(x.replace("_", "")) for x in spec.split(",") if x.strip())
    except ValueError:
        _fail(f"--n {spec!r}: expected a comma-separated list of integers")


def bench_cmd(
    out: Path = typer.Option(Path("runs/bench"), "--out", help="output folder (bench.csv, bench.md, bench.json, bench.png)"),
    quick: bool = typer.Option(False, "--quick", help="N ≤ 10,000 only (5, 100, 1000, 10000)"),
    n: str | None = typer.Option(None, "--n", help="comma-separated agent counts (default 5,100,1000,10000,100000)"),
    backends: str = typer.Option("numpy,numba", "--backends", help="numpy (reference), numba (kernels), or both"),
    budget: float = typer.Option(4.0, help="seconds of repetitions per N and backend (at least 3 repetitions)"),
    repeats: int = typer.Option(30, help="at most this many repetitions"),
    form: str = typer.Option("paper", help="Hooke form: paper | continuous"),
    long_run_n: int | None = typer.Option(
        None, "--long-run", help="also run a 60 s streamed-log run with this many agents (numba)"
    ),
    long_run_s: float = typer.Option(60.0, "--long-run-duration", help="duration of the --long-run run (s)"),
    peers: bool = typer.Option(
        False,
        "--peers",
        help="also time crazyflow and rotorpy (own venvs, created on first use "
        "from the package index) and write peers.csv/.md/.png with the ratios",
    ),
    peers_dir: Path = typer.Option(Path("build/peers"), "--peers-dir", help="where the peers' venvs live"),
    runner: bool = typer.Option(
        False,
        "--runner",
        help="instead: wall time per simulated second of a scenario (N hunters in groups of 20) through simulate() and "
        "encircle run (outputs written), next to the kernels alone (1 and all threads) and, with --peers, crazyflow; "
        "N = 10,100,1000,10000 (--n for others, --full for 100,000 too); runner.csv/.md/.json/.png",
    ),
    full: bool = typer.Option(False, "--full", help="--runner: N up to 100,000"),
    runner_s: float = typer.Option(10.0, "--runner-duration", min=0.05, help="--runner: simulated seconds per N"),
    cli_max_n: int | None = typer.Option(None, "--cli-max-n", help="--runner: time encircle run only up to this N"),
    no_cli: bool = typer.Option(False, "--no-cli", help="--runner: skip encircle run"),
    no_outputs: bool = typer.Option(
        False, "--no-outputs", help="--runner: the encircle run child stops before writing the time series (metrics.json only)"
    ),
    runner_law: str = typer.Option(
        "default",
        "--runner-law",
        help="--runner: default (safety layer and deadlock resolution on, as a user's scenario) or paper (both off: "
        "the law the kernels-alone figures time)",
    ),
):
    """Time one 20 Hz period (law + dynamics), the law alone and the pair force alone, numpy vs numba, single
    thread; with --runner, whole scenarios through simulate() and encircle run."""
    if runner:
        from encircle.experiments import runner_bench as RB

        if runner_law not in ("default", "paper"):
            raise typer.BadParameter("default or paper", param_hint="--runner-law")
        rns = _ns(n) if n else (RB.FULL_RUNNER_NS if full else RB.QUICK_RUNNER_NS)
        res = RB.run_runner_bench(
            rns,
            runner_s,
            cli=not no_cli,
            cli_max_n=cli_max_n,
            outputs=not no_outputs,
            peers=peers,
            peers_dir=peers_dir,
            work=out / "runs",
            log=lambda s: typer.echo(s, err=True),
            law=runner_law,
        )
        files = RB.write_runner_bench(res, out)
        typer.echo((out / "runner.md").read_text())
        typer.echo(f"results in {out} ({', '.join(f.name for f in files)})")
        return
    import numba

    numba.set_num_threads(1)  # the per-period figures are single-thread (--runner compares 1 and all threads)
    from encircle.experiments import bench as B

    bs = tuple(b.strip() for b in backends.split(",") if b.strip())
    for b in bs:
        if b not in B.PATHS:
            _fail(f"--backends: unknown backend {b!r} (numpy, numba)")
    if form not in ("paper", "continuous"):
        _fail(f"--form {form!r}: paper or continuous")
    ns = _ns(n) if n else (B.QUICK_NS if quick else B.DEFAULT_NS)
    if quick:
        ns = tuple(x for x in ns if x <= 10_000)
    if "numba" in bs:
        from encircle.kernels import warmup

        typer.echo(f"numba kernels ready in {warmup():.2f} s (compile, or load from the on-disk cache)", err=True)
    res = B.run_bench(ns, bs, repeats=repeats, budget_s=budget, form=form, log=lambda s: typer.echo(s, err=True))
    files = B.write_bench(res, out)
    typer.echo((out / "bench.md").read_text())
    if long_run_n:
        lr = B.long_run(long_run_n, long_run_s, out / f"long_run_{long_run_n}")
        (out / f"long_run_{long_run_n}.json").write_text(json.dumps(lr, indent=2))
        typer.echo(json.dumps(lr, indent=2))
    if peers:
        from encircle.experiments.peers import run_peers

        run_peers(out, max_n=10_000 if quick else None, peers_dir=peers_dir)
        if (out / "peers.md").exists():
            typer.echo((out / "peers.md").read_text())
    typer.echo(f"results in {out} ({', '.join(f.name for f in files)})")


def sweep_cmd(
    scenario: str = typer.Argument(..., help="scenario YAML file or built-in name"),
    param: list[str] = typer.Option(..., "--param", help="PATH=v1,v2,... (repeat for a grid)"),
    trials: int = typer.Option(5, "--trials", min=1, help="paired trials per value"),
    out: Path = typer.Option(Path("runs/sweep"), "--out", help="output folder"),
    workers: int | None = typer.Option(None, "--workers", help="local processes (default: one per CPU)"),
    ray: str | None = typer.Option(
        None,
        "--ray",
        help="Ray cluster address (host:port, or 'auto' / 'local'); needs the ray "
        "extra; a token-authenticated cluster's token is read from RAY_AUTH_TOKEN, the file "
        "RAY_AUTH_TOKEN_PATH names, or ~/.ray/auth_token",
    ),
    set_: list[str] = typer.Option([], "--set", help="override a scenario field for every point"),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="write metrics.png and value_<i>.png"),
):
    """Run K paired trials for every value of one or more scenario fields; table (CSV + markdown) and plots."""
    from encircle.config.scenario import ScenarioError, apply_overrides, read_scenario_file, resolve_scenario_path
    from encircle.experiments.sweep import RAY_HINT, grid, parse_param, sweep

    try:
        params = [parse_param(p) for p in param]
    except ValueError as exc:
        _fail(str(exc))
    if ray is not None:
        try:
            import ray as _ray  # noqa: F401
        except ImportError:
            _fail(RAY_HINT)
    total = len(grid(params)) * trials
    overrides = _sets(set_)
    try:  # the file (text, size, nesting) and the override paths, before any point starts; sweep validates each point
        apply_overrides(read_scenario_file(resolve_scenario_path(scenario)), overrides)
    except ScenarioError as exc:
        _fail(str(exc))
    try:
        with _progress() as prog:
            task = prog.add_task(f"{total // trials} values × {trials} trials", total=total)
            res = sweep(
                scenario,
                params,
                trials,
                out,
                workers,
                overrides,
                ray,
                progress=lambda k, n: prog.update(task, completed=k),
                plots=plots,
            )
    except (ScenarioError, RuntimeError) as exc:
        _fail(str(exc))
    typer.echo((out / "sweep.md").read_text())
    typer.echo(f"results in {out} ({', '.join(res['files'])})")


def register(app: typer.Typer) -> None:
    app.command("bench")(bench_cmd)
    app.command("sweep")(sweep_cmd)


if __name__ == "__main__":
    _app = typer.Typer(add_completion=False, no_args_is_help=True)
    register(_app)
    _app()
