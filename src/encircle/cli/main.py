"""The ``encircle`` command. It only parses arguments and calls the library.

This module is the app: it defines the scenario commands (run, demo, validate, list, gains, forms,
schema, compare, locate) and registers the command modules :mod:`encircle.cli.swarm_cmds` (agent,
ground, swarm, replay) and :mod:`encircle.cli.bench_cmds` (bench, sweep), which do not import it.
"""

from __future__ import annotations

import json
import shutil
import signal
import sys
from pathlib import Path

import numpy as np
import typer
from rich.table import Table

from encircle.cli import bench_cmds, swarm_cmds
from encircle.cli.budget import BudgetError, plan_run
from encircle.cli.common import console, escape, out, output_dir, parse_sets, print_metrics, warn_feasibility
from encircle.cli.common import fail as _fail
from encircle.cli.common import progress as _progress
from encircle.config.methods import METHODS
from encircle.config.scenario import ScenarioError, list_builtin_scenarios, load_scenario, one_line

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Quadrotor swarms that encircle and track ground targets.")

__all__ = ["app", "main", "run_scenario", "print_metrics"]


def _remove_empty(folders: list[Path]) -> None:
    for d in reversed(folders):
        try:
            d.rmdir()
        except OSError:
            break


class _Termination:
    """SIGTERM as a request, honoured at the run's next check point (a simulated period, an output file
    written, the end of a phase) as ``SystemExit(128 + signum)``, which unwinds like Ctrl-C: the staged
    output and the disk log are removed. The handler itself does not raise: an exception raised wherever
    the main thread happens to be (inside an import, a numba compilation, a lock's acquire/release, a
    queue shared with a writer thread) can leave a module half-initialised or a lock held and hang the
    exit. A second SIGTERM before a check point is honoured at once."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self, signum, frame) -> None:
        if self.signum is not None:
            raise SystemExit(128 + signum)
        self.signum = signum

    def check(self) -> None:
        if self.signum is not None:
            raise SystemExit(128 + self.signum)


def run_scenario(
    scenario: str,
    out_dir: Path,
    sets: list[str] | None = None,
    seed: int | None = None,
    plots: bool | None = None,
    animation: bool | None = None,
    quiet: bool = False,
    strict: bool = False,
    fmt: str | None = None,
) -> dict:
    """Validate, check the memory and disk the run needs, simulate, and write ``out_dir`` whole or not at all.
    Input errors exit with code 2 and one line (file, field, reason) before anything is written; so does
    another run writing ``out_dir`` at the same time (its lock, ``encircle.staging.output_lock``). A phase
    the avoidance cannot keep safe is a warning (an error with ``strict``)."""
    from encircle.staging import release_output

    try:
        return _run_scenario(scenario, Path(out_dir), sets, seed, plots, animation, quiet, strict, fmt)
    finally:
        release_output(out_dir)


def _run_scenario(
    scenario: str, out_dir: Path, sets, seed, plots, animation, quiet: bool, strict: bool, fmt: str | None = None
) -> dict:
    overrides = parse_sets(sets or [])
    if seed is not None:
        overrides["seed"] = seed
    if strict:
        overrides["avoidance.strict"] = True
    if fmt is not None:
        overrides["log.format"] = fmt
    try:
        scn = load_scenario(scenario, overrides)
    except ScenarioError as exc:
        _fail(str(exc))
    out_dir = Path(out_dir)
    missing = output_dir(out_dir)
    try:
        budget = plan_run(scn, out_dir)
    except BudgetError as exc:
        _fail(f"{scenario}: {exc}")
    log_update: dict[str, object] = {"store": budget.store}  # and the figure switches: a streamed log draws only what is asked
    if plots is not None:
        log_update["plots"] = plots
    if animation is not None:
        log_update["animation"] = animation
    scn = scn.model_copy(update={"log": scn.log.model_copy(update=log_update)})

    from encircle.experiments.metrics import compute_metrics
    from encircle.perception.yolo_onnx import ModelLoadError, YoloOnnxDetector, default_model_path

    if scn.perception is not None and scn.perception.detector == "yolo":
        try:  # refuse an unusable detector model before anything starts
            YoloOnnxDetector(scn.perception.yolo.model or default_model_path())
        except ModelLoadError as exc:
            _fail(f"{scenario}: perception.yolo.model: {exc}")
    if budget.switched_to_disk:  # the input is good: say up front what the run will take
        console.print(
            escape(one_line(f"the log is streamed to the tables: {budget.describe()}")), soft_wrap=True, highlight=False
        )
    elif not quiet:
        console.print(escape(one_line(f"footprint: {budget.describe()}")), soft_wrap=True, highlight=False)
    if not quiet:  # after every input error: an error stays the only line
        warn_feasibility(scn, scenario)
    from encircle.sim.output import write_run
    from encircle.sim.runner import simulate
    from encircle.staging import SCRATCH, release_output, scratch_dir, staged_dir

    staging = None
    if budget.store in ("disk", "stream") and scn.log.dir is None:
        # a disk log (or a streamed log's tables) is written next to the output while the run goes and moved
        # into OUT (OUT/log for .npy files) before OUT appears, so a run that fails leaves no half-written
        # output folder (and one killed with SIGKILL leaves a marked folder that the next run removes)
        staging = scratch_dir(out_dir, "log")
        scn = scn.model_copy(update={"log": scn.log.model_copy(update={"dir": str(staging)})})
    ok = False
    term = _Termination()
    try:
        prev_term = signal.signal(signal.SIGTERM, term)
    except ValueError:  # not the main thread: the default SIGTERM
        prev_term = None

    def advance(task, k: int, n: int | None) -> None:
        term.check()
        prog.update(task, completed=k, total=n)

    try:
        with _progress() as prog:
            task = prog.add_task(escape(f"simulating {scn.name}"), total=budget.K)
            res = simulate(scn, progress=lambda k, n: advance(task, k, budget.K))
            term.check()
            metrics = compute_metrics(res)
            term.check()
            do_anim = scn.log.animation if animation is None else animation
            do_plots = scn.log.plots if plots is None else plots
            anim_task = prog.add_task("writing outputs", total=None)
            with staged_dir(out_dir) as tmp:
                write_run(
                    res,
                    metrics,
                    tmp,
                    plots=do_plots,
                    animation=do_anim,
                    progress=lambda k, n: advance(anim_task, k, n),
                )
                term.check()
                if budget.store == "disk" and staging is not None and staging.exists():
                    (staging / SCRATCH).unlink(missing_ok=True)
                    staging.rename(tmp / "log")
        ok = True
    except ModelLoadError as exc:
        _fail(f"{scenario}: perception.yolo.model: {exc}")
    except OSError as exc:
        _fail(f"{out_dir}: the run could not be written ({exc.strerror or exc}); nothing was written", code=1)
    finally:
        if prev_term is not None:
            signal.signal(signal.SIGTERM, prev_term)
        if staging is not None and staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
        if not ok:
            release_output(out_dir)  # its lock file goes before the parents it created
            _remove_empty(missing)
    if not quiet:
        print_metrics(metrics, out_dir)
    return metrics


@app.command()
def run(
    scenario: str = typer.Argument(..., help="scenario YAML file or built-in name"),
    out_dir: Path = typer.Option(None, "--out", "-o", help="output folder (default results/NAME)"),
    set_: list[str] = typer.Option([], "--set", help="override a field, e.g. --set avoidance.form=continuous"),
    seed: int | None = typer.Option(None, help="override the scenario's seed"),
    no_animation: bool = typer.Option(False, "--no-animation", help="skip the GIF"),
    no_plots: bool = typer.Option(False, "--no-plots", help="skip the PNG figures"),
    strict: bool = typer.Option(
        False, "--strict", help="a phase whose speed the avoidance cannot stop within Rc − Rs is an error (exit 2), not a warning"
    ),
    fmt: str | None = typer.Option(
        None, "--format", help="tables as parquet (default) or csv (same as --set log.format=...)", show_default=False
    ),
):
    """Simulate a scenario and write metrics.json, the tables (Parquet or CSV), figures and an animation."""
    name = Path(scenario).stem
    out_dir = out_dir or Path("results") / name
    run_scenario(
        scenario,
        out_dir,
        set_,
        seed,
        plots=False if no_plots else None,
        animation=False if no_animation else None,
        strict=strict,
        fmt=fmt,
    )


@app.command()
def demo(out_dir: Path = typer.Option(Path("results/demo"), "--out", "-o", help="output root")):
    """Run the paper's scenarios end to end on the defaults and say where the results are."""
    names = [n for n in ["paper-formation-change", "paper-encircle-5v1", "paper-localize-track"] if n in list_builtin_scenarios()]
    summary = {}
    for n in names:
        console.rule(n)
        summary[n] = run_scenario(n, out_dir / n)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    out.print(f"\n[bold green]demo done[/]: {', '.join(names)} → {escape(str(out_dir.resolve()))}")


@app.command()
def validate(
    scenario: list[str] = typer.Argument(..., help="scenario files or names"),
    strict: bool = typer.Option(
        False, "--strict", help="a phase whose speed the avoidance cannot stop within Rc − Rs is an error (exit 2), not a warning"
    ),
):
    """Validate scenario files (exit 2 with file, field and reason on the first invalid one); warn about
    phases faster than the avoidance can stop (docs/design.md §3.2)."""
    for s in scenario:
        try:
            scn = load_scenario(s, {"avoidance.strict": True} if strict else None)
        except ScenarioError as exc:
            _fail(str(exc))
        warn_feasibility(scn, s)
        out.print(
            f"[green]ok[/] {escape(one_line(s))}: {escape(scn.name)}, {len(scn.agents)} agents, {len(scn.groups)} groups, "
            f"{scn.duration_s} s",
            soft_wrap=True,
            highlight=False,
        )


@app.command("list")
def list_cmd():
    """List the built-in scenarios."""
    for n in list_builtin_scenarios():
        out.print(n)


@app.command()
def gains(
    eta: float = typer.Option(1.0, help="decay rate η: every closed-loop mode ≤ −η/2"),
    n: int = typer.Option(5, "--agents", "-n", help="number of agents (named topologies)"),
    topology: str = typer.Option("ring", help="complete | ring | directed_ring | chain | star | none"),
    edges: str | None = typer.Option(None, help="explicit edges 'recv:send:w,...' (0-based), overrides --topology"),
    pin: str = typer.Option("all", help="'all' or comma-separated 0-based indices (or i:w) of agents that receive the target"),
    tau: float | None = typer.Option(None, help="τ > 1/(2φ); default 1.2/(2φ)"),
    scenario: str | None = typer.Option(None, help="design for every group of this scenario instead"),
    json_out: bool = typer.Option(False, "--json", help="print JSON"),
):
    """Design the consensus gains (k_p, k_v) from the corrected Theorem-2 LMI (via Riccati) and verify the eigenvalues."""
    from encircle.config.scenario import group_graph
    from encircle.control.gains import GainDesignError, design_gains
    from encircle.control.graph import TopologyError, check_spanning_tree, pinned_laplacian, topology_adjacency

    cases = []
    try:
        if scenario:
            try:
                scn = load_scenario(scenario)
            except ScenarioError as exc:
                _fail(str(exc))
            for g in scn.groups:
                W, gv = group_graph(g)
                cases.append((g.id, W, gv, g.agents))
        else:
            if edges:
                trip = []
                for e in edges.split(","):
                    r, s, *w = e.split(":")
                    trip.append((int(r), int(s), float(w[0]) if w else 1.0))
                n = max(n, max(max(r, s) for r, s, _ in trip) + 1)
                W = topology_adjacency("edges", n, trip)
            else:
                W = topology_adjacency(topology, n)
            gv = np.zeros(n)
            if pin == "all":
                gv[:] = 1.0
            elif pin.strip():
                for p in pin.split(","):
                    i, *w = p.split(":")
                    if not 0 <= int(i) < n:
                        _fail(f"--pin: index {i} out of range 0..{n - 1}")
                    gv[int(i)] = float(w[0]) if w else 1.0
            cases.append((topology if not edges else "edges", W, gv, [str(i) for i in range(n)]))
        results = []
        for name, W, gv, names in cases:
            check_spanning_tree(W, gv, names)
            d = design_gains(pinned_laplacian(W, gv), eta, tau)
            results.append((name, d))
    except (TopologyError, GainDesignError, ValueError) as exc:
        _fail(f"infeasible: {exc}")
    if json_out:
        out.print_json(
            json.dumps(
                [
                    {
                        "name": nme,
                        "kp": d.kp,
                        "kv": d.kv,
                        "tau": d.tau,
                        "phi": d.phi,
                        "eta": d.eta,
                        "slowest_mode": d.slowest,
                        "method": d.method,
                        "eigenvalues": [[float(z.real), float(z.imag)] for z in d.eigenvalues],
                    }
                    for nme, d in results
                ]
            )
        )
        return
    for nme, d in results:
        out.print(
            f"[bold]{nme}[/]: μ = \\[k_p, k_v] = \\[{d.kp:.4f}, {d.kv:.4f}]   τ = {d.tau:.4f}   φ = {d.phi:.4f}   η = {d.eta}"
        )
        ev = sorted(d.eigenvalues, key=lambda z: -z.real)
        out.print("  closed-loop eigenvalues: " + ", ".join(f"{z.real:.3f}{z.imag:+.3f}j" for z in ev))
        out.print(
            f"  slowest mode {d.slowest:.4f} ≤ −η/2 = {-d.eta / 2:.4f}: verified ({'Theorem 2 LMI' if d.method == 'theorem2' else 'eigenvalue fallback, φ ≤ 0'})"
        )


@app.command()
def forms(
    scenario: str = typer.Argument("paper-formation-change", help="scenario file or name"),
    out_dir: Path = typer.Option(Path("results/hooke-forms"), "--out", "-o"),
):
    """Run a scenario with the paper's Hooke spring and the continuous variant and compare them."""
    from encircle.experiments.spring_forms import compare_hooke_forms, plot_forms

    try:
        table, runs = compare_hooke_forms(scenario)
    except ScenarioError as exc:
        _fail(str(exc))
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "forms.json").write_text(json.dumps(table, indent=2))
    plot_forms(runs, out_dir / "forms.png")
    t = Table(title=f"Hooke forms on {scenario}")
    for c in [
        "form",
        "min dist (m)",
        "collisions",
        "encirclement (s)",
        "speed TV (m/s)",
        "cmd rate RMS (m/s³)",
        "max att. step (°)",
    ]:
        t.add_column(c)
    for f, r in table.items():
        t.add_row(
            f,
            f"{r['min_distance_m']:.3f}",
            str(r["collisions"]),
            "—" if r["encirclement_time_s"] is None else f"{r['encirclement_time_s']:.2f}",
            f"{r['speed_total_variation_mps']:.2f}",
            f"{r['cmd_rate_rms_mps3']:.2f}",
            f"{max(r['max_attitude_step_deg'].values()):.2f}",
        )
    out.print(t)
    out.print(f"results in {out_dir}")


@app.command()
def schema():
    """Print the scenario file's JSON schema (every field with its description, type and bounds)."""
    from encircle.config.scenario import Scenario

    print(json.dumps(Scenario.model_json_schema(), indent=2))


@app.command()
def compare(
    scenario: str = typer.Argument(..., help="scenario file or name"),
    methods: str = typer.Option("proposed,apf,leader-follower,orca,cbf", help=f"comma-separated methods ({', '.join(METHODS)})"),
    trials: int = typer.Option(6, "--trials", "-k", min=1, help="paired trials per method"),
    out_dir: Path = typer.Option(None, "--out", "-o", help="output folder (default results/compare-NAME)"),
    workers: int | None = typer.Option(None, help="processes (default: all cores)"),
    set_: list[str] = typer.Option([], "--set", help="override a scenario field for every trial"),
    ray: str | None = typer.Option(
        None, "--ray", help="run the trials on this Ray cluster (host:port, or 'local'); needs the ray extra"
    ),
    safety: str | None = typer.Option(
        None, "--safety", help="comma-separated avoidance.safety options to compare as well (default: the scenario's)"
    ),
):
    """Paired Monte Carlo comparison of methods (and safety options): comparison.csv/.md, stats.json (Wilcoxon), fig9.png."""
    from encircle.experiments.compare import compare as run_compare

    ms = [m.strip() for m in methods.split(",") if m.strip()]
    bad = [m for m in ms if m not in METHODS]
    if bad:
        _fail(f"--methods: unknown method(s) {', '.join(bad)} (known: {', '.join(METHODS)})")
    ss = [x.strip() for x in safety.split(",") if x.strip()] if safety else None
    overrides = parse_sets(set_)
    try:  # the file and the overrides, checked before any trial starts
        load_scenario(scenario, overrides)
    except ScenarioError as exc:
        _fail(str(exc))
    out_dir = out_dir or Path("results") / f"compare-{Path(scenario).stem}"
    try:
        with _progress() as prog:
            n_arms = len(ms) * len(ss or [None])
            task = prog.add_task(f"{n_arms} arms × {trials} trials", total=n_arms * trials)
            run_compare(
                scenario,
                ms,
                trials,
                out_dir,
                workers,
                overrides,
                progress=lambda n, k: prog.update(task, completed=n),
                ray_address=ray,
                safety=ss,
            )
    except ScenarioError as exc:
        _fail(str(exc))
    except RuntimeError as exc:  # ray missing or unreachable
        _fail(str(exc))
    out.print((out_dir / "comparison.md").read_text())
    out.print(f"results in {out_dir} (comparison.csv, comparison.md, stats.json, trials.csv, fig9.png)")


@app.command()
def locate(
    telemetry: Path = typer.Option(..., "--telemetry", help="CSV: time_s, lat_deg, lon_deg, alt_m, roll_deg, pitch_deg, yaw_deg"),
    camera: Path = typer.Option(..., "--camera", help="camera YAML (size, intrinsics or hfov_deg, dist, tilt_deg, ...)"),
    frames: Path | None = typer.Option(None, "--frames", help="folder of frames named with their time stamp in seconds"),
    video: Path | None = typer.Option(None, "--video", help="video file"),
    model: Path | None = typer.Option(None, "--model", help="YOLOv5-format ONNX (default: the shipped model)"),
    out_dir: Path = typer.Option(Path("results/locate"), "--out", "-o"),
    fps: float | None = typer.Option(None, help="time frames by order at this rate instead of by file name"),
    t0: float = typer.Option(0.0, help="time of the first frame when timing by order"),
    origin: str | None = typer.Option(None, help="NED origin 'lat,lon,alt' (default: first telemetry fix at --ground-alt)"),
    ground_alt: float = typer.Option(0.0, "--ground-alt", help="ellipsoidal altitude of the ground plane (m)"),
    max_gap: float = typer.Option(0.1, "--max-gap", help="largest telemetry gap a frame may fall into (s)"),
    conf: float = typer.Option(0.25, help="detector confidence threshold"),
    localize: str = typer.Option(
        "box-fit", "--localize", help="box-fit: fit a class-sized 3-D box to each detected box; centre: the box centre pixel only"
    ),
):
    """Detect, localize (Eqs. 37-41) and track targets in real frames with telemetry: detections.csv, tracks.csv,
    skipped_frames.csv, frames/.

    Bad input (camera file, telemetry, frame times, frame size) exits 2 with a one-line reason and writes
    nothing. Frames that cannot be decoded (corrupt or truncated files, a video cut short) and telemetry rows
    with missing values are skipped with a warning; skipped frames are listed in skipped_frames.csv."""
    from rich.markup import escape as _esc

    from encircle.perception.footage import LocateError
    from encircle.perception.footage import locate as run_locate

    org = None
    if origin:
        try:
            org = tuple(float(x) for x in origin.split(","))
            assert len(org) == 3
        except (ValueError, AssertionError):
            _fail(f"--origin {origin!r}: expected 'lat,lon,alt'")
    try:
        from encircle.perception.footage import load_camera, load_telemetry

        load_camera(camera)
        load_telemetry(telemetry)
        from encircle.perception.yolo_onnx import ModelLoadError, YoloOnnxDetector, default_model_path

        mpath = model or default_model_path()
        try:
            det = YoloOnnxDetector(mpath, conf_thres=conf)
        except ModelLoadError as exc:
            _fail(f"--model {exc}")
        with _progress() as prog:
            task = prog.add_task("locating", total=None)
            res = run_locate(
                out_dir,
                telemetry,
                camera,
                det,
                frames=frames,
                video=video,
                fps=fps,
                t0=t0,
                origin=org,
                ground_alt_m=ground_alt,
                max_gap_s=max_gap,
                progress=lambda i, n: prog.update(task, completed=i, total=n),
                localize=localize.replace("-", "_"),
                warn=lambda m: console.print(f"[yellow]warning:[/] {_esc(m)}", soft_wrap=True, highlight=False),
            )
    except LocateError as exc:
        _fail(str(exc))
    skipped = f" ({res['skipped']} skipped)" if res["skipped"] else ""
    out.print(
        f"{res['frames']} frames{skipped}, {res['detections']} detections, {res['tracks']} track(s) → {_esc(str(out_dir))} "
        "(detections.csv, tracks.csv, skipped_frames.csv, frames/)",
        soft_wrap=True,
    )


# distributed swarm over MQTT: agent, ground, swarm, replay; speed and scale: bench, sweep
swarm_cmds.register(app)
bench_cmds.register(app)


def main():  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
