"""Helpers shared by the command modules: the consoles, the one-line error exit, the progress bar,
``--set`` parsing and the metrics table. Nothing here imports a command module."""

from __future__ import annotations

import json
from pathlib import Path
from typing import NoReturn

import typer
import yaml
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table
from rich.text import Text

from encircle.config.scenario import ScenarioError, one_line

console = Console(stderr=True)  # progress, errors
out = Console()  # results

__all__ = [
    "console",
    "out",
    "fail",
    "progress",
    "parse_set_options",
    "parse_sets",
    "print_metrics",
    "print_summary_json",
    "escape",
    "warn_feasibility",
]


def warn_feasibility(scn, source: str) -> None:
    """One ``warning:`` line on stderr per phase whose speed the avoidance cannot stop within Rc − Rs
    (docs/design.md §3.2, Feasibility); ``--strict`` or ``avoidance.strict`` make it an error instead."""
    for f in scn.infeasible_phases():
        line = Text("warning:", style="bold yellow")
        line.append(" " + one_line(f"{source}: {f.message()}"))
        console.print(line, soft_wrap=True, highlight=False)


def fail(msg: str, code: int = 2) -> NoReturn:
    """Print ``error: MSG`` on stderr as one line (no markup, no wrapping) and exit with ``code``."""
    line = Text("error:", style="bold red")
    line.append(" " + one_line(msg))
    console.print(line, soft_wrap=True, highlight=False)
    raise typer.Exit(code)


def output_dir(out_dir: Path) -> list[Path]:
    """Fail (exit 2) unless ``out_dir`` can be written and replaced safely
    (:func:`encircle.staging.check_output_dir`) and no other run is writing it now: its lock
    (:func:`encircle.staging.acquire_output`) is taken here, the command gives it back with
    :func:`encircle.staging.release_output` at its end (or at exit). Returns its missing parent folders,
    outermost first."""
    from encircle.staging import OutputDirError, acquire_output, check_output_dir

    try:
        missing = check_output_dir(out_dir)
        acquire_output(out_dir)
    except OutputDirError as exc:
        fail(str(exc))
    return missing


def progress() -> Progress:
    """The progress bar of the long-running commands (on stderr)."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )


def parse_set_options(sets: list[str] | None) -> dict:
    """``--set a.b=value`` pairs → {dotted path: value}; values are parsed as YAML (numbers, lists, null...).
    Raises :class:`ScenarioError` for a malformed pair or value."""
    result = {}
    for s in sets or []:
        if "=" not in s:
            raise ScenarioError(one_line(f"--set {s!r}: expected PATH=VALUE"))
        k, v = s.split("=", 1)
        k = k.strip()
        if not k or not all(k.split(".")):
            raise ScenarioError(one_line(f"--set {s!r}: expected PATH=VALUE with a dotted PATH such as avoidance.form"))
        try:
            result[k] = yaml.load(v, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
        except yaml.YAMLError as exc:
            problem = getattr(exc, "problem", None) or str(exc)
            raise ScenarioError(
                one_line(f"--set {k}: the value {v!r} is not valid YAML ({' '.join(str(problem).split())})")
            ) from None
        except RecursionError:
            raise ScenarioError(one_line(f"--set {k}: the value is nested too deeply")) from None
    return result


def parse_sets(sets: list[str] | None) -> dict:
    """:func:`parse_set_options`, exiting with code 2 and a one-line message when a pair is malformed."""
    try:
        return parse_set_options(sets)
    except ScenarioError as exc:
        fail(str(exc))


def print_metrics(m: dict, out_dir: Path | None = None) -> None:
    """The metrics of a run as tables on stdout, and where the results are."""

    def f(x, fmt="{:.3f}"):
        return "—" if x is None else fmt.format(x)

    e = escape
    t = Table(title=e(f"{m['scenario']} (seed {m['seed']}, {m['vehicle_model']})"))
    for c in ["group", "target", "agents", "encirclement (s)", "max err (m)", "mean err (m)", "min dist (m)"]:
        t.add_column(c)
    for g in m["groups"]:
        t.add_row(
            e(g["group"]),
            e(g["target"]),
            e(",".join(g["agents"])),
            f(g["encirclement_time_s"], "{:.2f}"),
            f(g["max_tracking_error_m"], "{:.4f}"),
            f(g["mean_tracking_error_m"], "{:.4f}"),
            f(g["min_distance_m"]),
        )
    t.add_row(
        "all",
        "",
        str(m["n_agents"]),
        f(m["encirclement_time_s"], "{:.2f}"),
        f(m["max_tracking_error_m"], "{:.4f}"),
        f(m["mean_tracking_error_m"], "{:.4f}"),
        f(m["min_distance_m"], "{:.4f}"),
        style="bold",
    )
    out.print(t)
    if "localization" in m:
        lt = Table(title="localization (horizontal error after warm-up, m)")
        for c in ["group", "target", "raw max", "raw mean", "filtered max", "filtered mean", "measurements", "sources"]:
            lt.add_column(c)
        for g in m["groups"]:
            lo = g.get("localization") or {}
            lt.add_row(
                e(g["group"]),
                e(g["target"]),
                f(lo.get("raw_max_m"), "{:.4f}"),
                f(lo.get("raw_mean_m"), "{:.4f}"),
                f(lo.get("filtered_max_m"), "{:.4f}"),
                f(lo.get("filtered_mean_m"), "{:.4f}"),
                str(lo.get("n_measurements", 0)),
                e(",".join(lo.get("sources", []))),
            )
        out.print(lt)
    att = "largest 250 Hz attitude step" if m["vehicle_model"] == "rigid_body" else "largest commanded attitude step (20 Hz)"
    out.print(
        f"collisions (< Rs): {m['collisions']}   contacts: {m['contacts']}   final max speed: {m['final_max_speed_mps']:.3f} m/s   "
        f"control law: median {m['control_time_ms']['median']:.3f} ms, p99 {m['control_time_ms']['p99']:.3f} ms   "
        f"{att}: roll {m['max_attitude_step_deg']['roll']:.2f}°, pitch {m['max_attitude_step_deg']['pitch']:.2f}°"
    )
    if out_dir is not None:
        from encircle.sim.tables import table_path

        ts = table_path(out_dir, "timeseries")
        names = ["metrics.json", ts.name if ts is not None else "timeseries"]
        if any(Path(out_dir).glob("*.png")):
            names.append("*.png")
        if (Path(out_dir) / "animation.gif").exists():
            names.append("animation.gif")
        if (Path(out_dir) / "log").is_dir():
            names.append("log/*.npy")
        out.print(f"results in [bold]{e(str(out_dir))}[/] ({', '.join(names)})")


def print_summary_json(m: dict) -> None:
    """The headline numbers of a run as one JSON line (for runs whose metrics lack the table's fields)."""
    typer.echo(json.dumps({k: m.get(k) for k in ("encirclement_time_s", "min_distance_m", "collisions")}))
