"""``encircle agent | ground | swarm | replay``: the distributed swarm over MQTT.

The commands only parse arguments and call ``encircle.swarm``. ``register(app)`` adds them to the main
``encircle`` app (this module does not import it); ``python -m encircle.cli.swarm_cmds COMMAND ...`` runs
them standalone (the launcher starts its processes this way).
"""

from __future__ import annotations

import json
from pathlib import Path

import typer

from encircle.cli.common import fail as _fail
from encircle.cli.common import output_dir, print_metrics, print_summary_json
from encircle.cli.common import parse_sets as _sets


def _watch_launcher() -> None:
    """Started by ``encircle swarm`` (``ENCIRCLE_LAUNCHER_PID``): exit at once should the launcher be gone.
    A second guard next to the kernel's parent-death signal (``encircle.procs``)."""
    import os
    import threading
    import time

    pid = os.environ.get("ENCIRCLE_LAUNCHER_PID", "")
    if not pid.isdigit():
        return
    launcher = int(pid)

    def watch() -> None:
        while os.getppid() == launcher:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="watch-launcher", daemon=True).start()


def agent_cmd(
    id: int = typer.Option(..., "--id", help="agent index in the scenario (0-based, scenario order) = wire id"),
    scenario: str = typer.Option(..., "--scenario", help="scenario YAML file or built-in name"),
    broker: str = typer.Option("mqtt://127.0.0.1:1883", "--broker", help="mqtt://HOST:PORT or mqtts://HOST:PORT"),
    swarm: str = typer.Option("encircle", help="swarm name (topic prefix encircle/<swarm>/)"),
    set_: list[str] = typer.Option([], "--set", help="override a scenario field"),
    credentials: str | None = typer.Option(None, help="credentials.json of the swarm (secure broker)"),
    ca_cert: str | None = typer.Option(None, help="CA certificate (TLS)"),
    lockstep: bool = typer.Option(False, help="advance period k only with every neighbour's period-k state"),
    start_file: str | None = typer.Option(None, help='wait for {"t0": UNIX time} in this file'),
    t0: float | None = typer.Option(None, help="mission start (UNIX time); default: now"),
    log_dir: str | None = typer.Option(None, help="write agent-ID.npz/.json here at the end"),
    ready_file: str | None = typer.Option(None, help="touched once connected and subscribed"),
    loss: float = typer.Option(0.0, help="fault injection: received-message loss rate"),
    delay: float = typer.Option(0.0, help="fault injection: delay of every received message (s)"),
    jitter: float = typer.Option(0.0, help="fault injection: extra uniform delay in [0, jitter] (s)"),
    fault_seed: int = typer.Option(0, help="seed of the loss/jitter draws"),
    avoid_scope: str = typer.Option("swarm", help="swarm: subscribe to every other agent; group: own group only"),
    targets: str = typer.Option(
        "auto",
        help="auto (fused when the scenario has a perception section, else oracle) | oracle (scenario trajectory) | "
        "messages (recon agents echo the truth) | fused (onboard perception + fusion, no truth in any agent)",
    ),
    frames: str = typer.Option("synthetic", help="fused recon: frame source synthetic | video | camera"),
    video: str | None = typer.Option(None, help="video source: a video file (with --telemetry, --camera-file)"),
    frames_folder: str | None = typer.Option(None, help="video source: an image folder instead of a video file"),
    telemetry: str | None = typer.Option(None, help="video source: telemetry CSV (as encircle locate)"),
    camera_file: str | None = typer.Option(None, help="video source: camera YAML (as encircle locate)"),
    camera: str | None = typer.Option(None, help="camera source: device index, file, RTSP URL or GStreamer pipeline"),
    detector: str | None = typer.Option(None, help="fused recon: camera_model | yolo (default: the scenario's)"),
    yolo_model: str | None = typer.Option(None, help="fused recon: YOLO ONNX model (default: the shipped int8 one)"),
    yolo_threads: int = typer.Option(1, help="fused recon: onnxruntime intra-op threads, no spinning (0: its default)"),
    target_loss: float = typer.Option(0.0, help="fault injection: share of received TARGET messages dropped"),
    vehicle_kernel: str = typer.Option(
        "numba",
        help="own simulated rigid body: numba (the compiled kernel, the same model within 1e-9; in numpy it is about "
        "half of a hunter's CPU) | scenario (its vehicle.backend); numba only where it is installed",
    ),
    hold_after: float = typer.Option(0.5, help="failsafe: all silent this long -> hold position (s)"),
    land_after: float = typer.Option(10.0, help="failsafe: ground station silent this long -> land (s)"),
    geofence_radius: float = typer.Option(500.0, help="failsafe: horizontal radius about the origin (m)"),
    geofence_alt: float = typer.Option(60.0, help="failsafe: maximum altitude (m)"),
    stale: float = typer.Option(0.25, help="a neighbour older than this leaves consensus (s); it stays in avoidance 10 s"),
    vehicle: str = typer.Option(
        "sim",
        "--vehicle",
        help="sim (own simulated vehicle) | mavlink:URL (ArduPilot) | px4:URL; URL as pymavlink: tcp:HOST:PORT, "
        "udp:HOST:PORT, serial:/dev/ttyACM0:921600 (docs/flight.md)",
    ),
    vehicle_cut: str | None = typer.Option(
        None, help="fault injection: T:D closes the MAVLink connection at mission time T for D s"
    ),
):
    """One agent: its vehicle (own simulated model, or a flight controller over MAVLink) and the distributed law."""
    _watch_launcher()
    from encircle.config.scenario import ScenarioError
    from encircle.flight.mavlink import FlightError
    from encircle.swarm.agent import AgentOptions
    from encircle.swarm.process import agent_main

    opt = AgentOptions(
        swarm=swarm,
        lockstep=lockstep,
        avoid_scope=avoid_scope,
        targets=targets,
        frames=frames,
        frames_video=video,
        frames_folder=frames_folder,
        frames_telemetry=telemetry,
        frames_camera_file=camera_file,
        camera=camera,
        detector=detector,
        yolo_model=yolo_model,
        yolo_threads=yolo_threads or None,
        recon_thread=True,
        target_loss=target_loss,
        hold_after_s=hold_after,
        land_after_s=land_after,
        geofence_radius_m=geofence_radius,
        geofence_max_alt_m=geofence_alt,
        stale_s=stale,
    )
    try:
        rc = agent_main(
            scenario,
            id,
            broker,
            overrides=_sets(set_),
            credentials=credentials,
            ca_cert=ca_cert,
            start_file=start_file,
            t0=t0,
            log_dir=log_dir,
            ready_file=ready_file,
            loss=loss,
            delay_s=delay,
            jitter_s=jitter,
            fault_seed=fault_seed,
            options=opt,
            vehicle=vehicle,
            vehicle_cut=_cut(vehicle_cut),
            vehicle_kernel=vehicle_kernel,
        )
    except (ScenarioError, ValueError, KeyError) as exc:
        _fail(str(exc))
    except FlightError as exc:
        _fail(str(exc), 1)
    raise typer.Exit(rc)


def _cut(spec: str | None) -> tuple[float, float] | None:
    if not spec:
        return None
    try:
        t, d = (float(x) for x in spec.split(":"))
    except ValueError:
        raise ValueError(f"--vehicle-cut {spec!r}: expected T:D (seconds)") from None
    return t, d


def ground_cmd(
    scenario: str = typer.Option(..., "--scenario", help="scenario YAML file or built-in name"),
    broker: str = typer.Option("mqtt://127.0.0.1:1883", "--broker", help="mqtt://HOST:PORT or mqtts://HOST:PORT"),
    swarm: str = typer.Option("encircle", help="swarm name"),
    set_: list[str] = typer.Option([], "--set", help="override a scenario field"),
    credentials: str | None = typer.Option(None, help="credentials.json of the swarm (secure broker)"),
    ca_cert: str | None = typer.Option(None, help="CA certificate (TLS)"),
    record: str | None = typer.Option("swarm-record.encrec", help="record every message to this file"),
    summary: str | None = typer.Option(None, help="write the monitor summary (JSON) here at the end"),
    start_file: str | None = typer.Option(None, help='wait for {"t0": UNIX time} in this file'),
    t0: float | None = typer.Option(None, help="mission start (UNIX time); default: now"),
    ready_file: str | None = typer.Option(None, help="touched once connected"),
    duration: float | None = typer.Option(None, help="run this long (s); default: the scenario's duration"),
    command: list[str] = typer.Option([], "--command", help="T:KIND[:ADDRESS] e.g. 12:land:all, 8:return:agent=2"),
    lost_after: float = typer.Option(1.0, help="flag an agent lost after this much silence (s)"),
    lockstep: bool = typer.Option(False, help="the agents run in lockstep (record until every last state)"),
    faults: str | None = typer.Option(None, help="fault plan (JSON) to note in the recording"),
    web: bool = typer.Option(False, "--web", help="serve the live page (map, table, plots, commands)"),
    port: int = typer.Option(8765, "--port", help="port of the page (--web)"),
    web_host: str = typer.Option(
        "127.0.0.1", "--web-host", help="address of the page; another than the loopback only with --credentials (basic auth)"
    ),
):
    """The ground station: monitor, command (with acks and retries), record every message."""
    _watch_launcher()
    from encircle.config.scenario import ScenarioError
    from encircle.swarm.ground import ground_main

    try:
        rc = ground_main(
            scenario,
            broker,
            overrides=_sets(set_),
            swarm=swarm,
            credentials=credentials,
            ca_cert=ca_cert,
            record=record,
            summary=summary,
            start_file=start_file,
            t0=t0,
            ready_file=ready_file,
            duration_s=duration,
            commands=command,
            lost_after_s=lost_after,
            lockstep=lockstep,
            faults=json.loads(faults) if faults else None,
            web={"host": web_host, "port": port} if web else None,
        )
    except (ScenarioError, ValueError, KeyError, OSError) as exc:
        _fail(str(exc))
    raise typer.Exit(rc)


def swarm_cmd(
    scenario: str = typer.Argument(..., help="scenario YAML file or built-in name"),
    out_dir: Path = typer.Option(None, "--out", "-o", help="output folder (default results/NAME-swarm)"),
    set_: list[str] = typer.Option([], "--set", help="override a scenario field"),
    seed: int | None = typer.Option(None, help="override the scenario's seed"),
    secure: bool = typer.Option(False, "--secure", help="per-agent credentials, use_username_as_clientid, ACL"),
    tls: bool = typer.Option(False, "--tls", help="TLS listener (with --secure)"),
    lockstep: bool = typer.Option(False, "--lockstep", help="barrier on every neighbour's period-k state"),
    loss: float = typer.Option(0.0, help="fault: received-message loss rate"),
    delay: float = typer.Option(0.0, help="fault: message delay (s)"),
    jitter: float = typer.Option(0.0, help="fault: uniform jitter (s)"),
    kill: list[str] = typer.Option([], "--kill", help="fault: AGENT@T kills agent AGENT (index) at mission time T"),
    broker_outage: str | None = typer.Option(None, help="fault: T1:T2 stops the broker at T1, starts it at T2"),
    command: list[str] = typer.Option([], "--command", help="ground-station command T:KIND[:ADDRESS]"),
    targets: str = typer.Option("auto", help="auto | oracle | messages | fused (see encircle agent --targets)"),
    target_loss: float = typer.Option(0.0, help="fault: share of received TARGET (estimate) messages dropped"),
    no_plots: bool = typer.Option(False, "--no-plots", help="skip the PNG figures"),
    animation: bool = typer.Option(False, "--animation", help="also write the GIF"),
    web: bool = typer.Option(False, "--web", help="the ground station serves the live page"),
    port: int = typer.Option(8765, "--port", help="port of the page (--web)"),
    web_host: str = typer.Option(
        "127.0.0.1", "--web-host", help="address of the page; another than the loopback implies --secure (basic auth)"
    ),
    vehicle: str = typer.Option(
        "sim", "--vehicle", help="sim (each agent's own model) | ardupilot-sitl (one ArduCopter SITL per agent, docs/flight.md)"
    ),
    sitl_binary: Path | None = typer.Option(
        None, "--sitl-binary", help="ArduCopter SITL binary (default ../shared/sitl/arducopter, $ENCIRCLE_SITL_BINARY, PATH)"
    ),
):
    """A swarm over a real broker: mosquitto + ground station + one process per agent; same outputs as `run`."""
    from encircle.comms.broker import MosquittoNotFound, find_mosquitto
    from encircle.config.scenario import ScenarioError, load_scenario
    from encircle.swarm.faults import FaultPlan, parse_kill, parse_outage
    from encircle.swarm.launcher import SwarmRun, run_swarm

    try:
        find_mosquitto()
    except MosquittoNotFound as exc:
        _fail(str(exc), 3)
    overrides = _sets(set_)
    if seed is not None:
        overrides["seed"] = seed
    try:
        scn = load_scenario(scenario, overrides)
        faults = FaultPlan(loss, delay, jitter, parse_kill(kill), parse_outage(broker_outage), seed=scn.seed)
    except (ScenarioError, ValueError) as exc:
        _fail(str(exc))
    if vehicle not in ("sim", "ardupilot-sitl"):
        _fail(f"--vehicle {vehicle!r}: sim | ardupilot-sitl")
    if vehicle == "ardupilot-sitl":
        from encircle.swarm.sitl import SITL_MISSING, find_sitl_binary

        if sitl_binary is not None and not sitl_binary.is_file():
            _fail(f"--sitl-binary {sitl_binary}: no such file")
        if find_sitl_binary(sitl_binary) is None:
            _fail(SITL_MISSING, 3)
    if tls and not secure:
        secure = True
    ground_args = []
    if web:
        from encircle.web.server import is_loopback

        if not is_loopback(web_host):
            secure = True  # the page's basic auth uses the ground-station user's broker credentials
        ground_args = ["--web", "--port", str(port), "--web-host", web_host]
        typer.echo(f"ground station page: http://{web_host}:{port}/", err=True)
    out_dir = out_dir or Path("results") / f"{Path(scenario).stem}-swarm"
    output_dir(out_dir)
    cfg = SwarmRun(
        scn,
        out_dir,
        secure=secure,
        tls=tls,
        lockstep=lockstep,
        faults=faults,
        commands=command,
        plots=not no_plots,
        animation=animation,
        ground_args=ground_args,
        agent_args=["--targets", targets] + (["--target-loss", repr(target_loss)] if target_loss else []),
        vehicle=vehicle,
        sitl_binary=str(sitl_binary) if sitl_binary else None,
    )
    cfg.on_event = _print_event
    typer.echo(
        f"swarm {scn.name}: {len(scn.agents)} agents{' on ArduCopter SITL' if vehicle != 'sim' else ''} + ground station over mosquitto "
        f"({'lockstep' if lockstep else 'free-running 20 Hz'}{', secure' if secure else ''}{', TLS' if tls else ''})",
        err=True,
    )
    import signal

    from encircle.staging import release_output

    def terminated(signum, frame):
        raise _Terminated()

    try:
        prev = signal.signal(signal.SIGTERM, terminated)
    except ValueError:  # not the main thread
        prev = None
    try:
        m = run_swarm(cfg)
    except _Terminated:
        typer.echo("terminated (SIGTERM): every process and the broker were stopped", err=True)
        raise typer.Exit(128 + signal.SIGTERM) from None
    except KeyboardInterrupt:
        typer.echo("interrupted: every process and the broker were stopped", err=True)
        raise typer.Exit(130) from None
    except RuntimeError as exc:
        _fail(str(exc), 1)
    finally:
        release_output(out_dir)
        if prev is not None:
            signal.signal(signal.SIGTERM, prev)
    _print(m, out_dir)
    raise typer.Exit(_print_outcome(m))


class _Terminated(KeyboardInterrupt):
    """SIGTERM of ``encircle swarm``: unwinds like Ctrl-C (every child stopped, the run folder removed)."""


def _event_line(e: dict) -> str:
    t = "      —" if e.get("t") is None else f"{e['t']:7.2f}"
    tag = "planned" if e.get("planned") else "FAULT  "
    return f"{t} s  {tag}  {e.get('process', '?'):<10} {e['event']}: {e.get('detail', '')}"


def _print_event(e: dict) -> None:
    """A fault-timeline event as the launcher sees it (stderr, one line)."""
    from encircle.cli.common import console

    console.print(_event_line(e), soft_wrap=True, highlight=False, markup=False)


def _print_outcome(m: dict) -> int:
    """The fault timeline and the outcome after the results; returns the exit code (docs/cli.md)."""
    from encircle.cli.common import out

    sw = m.get("swarm", {})
    tl, oc = sw.get("fault_timeline", []), sw.get("outcome") or {}
    if tl:
        out.print("fault timeline (mission time):", highlight=False)
        for e in sorted(tl, key=lambda e: (e.get("t") is None, e.get("t") or 0.0)):
            out.print("  " + _event_line(e), soft_wrap=True, highlight=False, markup=False)
    gs = sw.get("ground_station") or {}
    if gs.get("note"):
        out.print(f"ground station: {gs['note']}", soft_wrap=True, highlight=False, markup=False)
    if sw.get("error"):
        out.print(f"error: {sw['error']}", soft_wrap=True, highlight=False, markup=False)
    code = int(oc.get("exit_code", 0))
    if code:
        first = oc.get("first_fault") or {}
        what = f"{first.get('process')} {first.get('event')} ({first.get('detail')})" if first else sw.get("error", "")
        out.print(
            f"the mission did not complete as planned: {oc.get('faults', 0)} fault(s), first: {what}; exit code {code}",
            soft_wrap=True,
            highlight=False,
            markup=False,
        )
    else:
        out.print("the mission completed as planned (every event in the timeline was planned)", highlight=False)
    return code


def replay_cmd(
    record: Path = typer.Argument(
        ...,
        help="a recording written by the ground station (*.encrec), or a finished run's output folder "
        "(timeseries.parquet or .csv): its metrics and figures again from its tables, or played with --web",
    ),
    out_dir: Path = typer.Option(None, "--out", "-o", help="output folder (default results/<record name>)"),
    agent_logs: Path | None = typer.Option(None, help="folder with agent-K.npz logs (true states, attitudes)"),
    no_plots: bool = typer.Option(False, "--no-plots"),
    animation: bool = typer.Option(False, "--animation"),
    web: bool = typer.Option(False, "--web", help="play it in the ground-station page instead (play, pause, speed, slider)"),
    port: int = typer.Option(8765, "--port", help="port of the page (--web)"),
    web_host: str = typer.Option(
        "127.0.0.1",
        "--web-host",
        help="address of the page (another than the loopback: --credentials, basic auth as the ground-station user)",
    ),
    credentials: str | None = typer.Option(None, help="credentials.json (basic auth of the page beyond the loopback)"),
    duration: float | None = typer.Option(None, help="--web: serve this long (s); default: until Ctrl-C"),
):
    """A recording (or a run folder) -> the same metrics.json, time series and figures as a simulation; --web: play it."""
    from encircle.swarm.replay import replay

    if not record.exists():
        _fail(f"{record}: no such file")
    if web:
        _replay_web(record, port, web_host, agent_logs, credentials, duration)
        return
    if record.is_dir():  # a finished run's folder: its metrics and figures again, from its tables
        _replay_dir(record, out_dir, plots=not no_plots, animation=animation)
        return
    from encircle.staging import release_output

    out_dir = out_dir or Path("results") / record.stem
    output_dir(out_dir)
    try:
        m = replay(record, out_dir, agent_logs=agent_logs, plots=not no_plots, animation=animation)
    finally:
        release_output(out_dir)
    _print(m, out_dir)


def _replay_dir(folder: Path, out_dir: Path | None, plots: bool, animation: bool) -> None:
    from encircle.experiments.metrics import compute_metrics
    from encircle.sim.output import write_run
    from encircle.sim.recorded import result_from_dir
    from encircle.sim.tables import table_path

    if table_path(folder, "timeseries") is None or not (folder / "scenario.json").is_file():
        _fail(f"{folder}: not a run folder (no timeseries.parquet / .csv and scenario.json)")
    out_dir = out_dir or Path("results") / f"{folder.name}-replay"
    if out_dir.resolve() == folder.resolve():
        _fail(f"--out {out_dir}: the run folder itself; pick another")
    from encircle.staging import release_output

    output_dir(out_dir)
    try:
        try:
            res = result_from_dir(folder)
        except (ValueError, KeyError, OSError) as exc:
            _fail(f"{folder}: {exc}")
        m = compute_metrics(res)
        stored = res.extra["stored_metrics"]
        for key in ("control_time_ms", "wall_time_s", "timing_s", "avoidance", "deadlock", "swarm", "localization", "perception"):
            if key in stored:  # what the tables do not hold: as the run measured it
                m[key] = stored[key]
        m["replayed_from"] = str(folder)
        write_run(res, m, out_dir, plots=plots, animation=animation)
    finally:
        release_output(out_dir)
    _print(m, out_dir)


def _replay_web(record: Path, port: int, web_host: str, agent_logs, credentials, duration) -> None:
    import signal

    from encircle.comms.broker import GROUND_STATION_USER
    from encircle.swarm.process import load_credentials
    from encircle.web.replay import serve_replay
    from encircle.web.server import is_loopback

    auth = None
    if not is_loopback(web_host):
        pw = load_credentials(credentials, GROUND_STATION_USER) if credentials else None
        if not pw:
            _fail(f"--web-host {web_host}: beyond the loopback the page needs basic auth: --credentials credentials.json")
        auth = (GROUND_STATION_USER, pw)
    stop = {"flag": False}
    signal.signal(signal.SIGTERM, lambda s, f: stop.__setitem__("flag", True))
    try:
        serve_replay(
            record,
            web_host,
            port,
            agent_logs=agent_logs,
            auth=auth,
            stop=lambda: stop["flag"],
            duration_s=duration,
            on_ready=lambda srv: typer.echo(f"replay page: {srv.url}", err=True),
        )
    except (ValueError, OSError, KeyError) as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        pass


def _print(m: dict, out_dir: Path) -> None:
    try:
        print_metrics(m, out_dir)
    except KeyError:  # pragma: no cover - a recording without some of the table's fields
        print_summary_json(m)
    sw = m.get("swarm", {})
    if sw.get("lost_agents"):
        typer.echo(f"lost agents: {', '.join(sw['lost_agents'])}")
    for a in (sw.get("ground_station") or {}).get("alarms") or []:  # session takeover, storm, sequence jump
        t = "" if a.get("t") is None else f" at t = {a['t']:.2f} s"
        who = f" {a['agent']}" if a.get("agent") else ""
        typer.echo(f"ALARM {a['kind']}{who}{t}: {a.get('detail', '')}".rstrip(": "), err=True)


def register(app: typer.Typer) -> None:
    """Add ``agent``, ``ground``, ``swarm``, ``replay`` to the ``encircle`` app."""
    app.command("agent")(agent_cmd)
    app.command("ground")(ground_cmd)
    app.command("swarm")(swarm_cmd)
    app.command("replay")(replay_cmd)


app = typer.Typer(add_completion=False, no_args_is_help=True, help="encircle swarm commands (standalone)")
register(app)

if __name__ == "__main__":
    app()
