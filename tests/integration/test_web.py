"""The ground station in the browser.

Server-side pieces without a browser (latest-value slot, access checks, command checks), then the page in a
real browser: Debian's chromium driven by Playwright (no browser download), against a real
``encircle swarm --web`` run with its own mosquitto (``paper-encircle-5v1`` shortened, point-mass
vehicles to spare the 2 shared cores), then ``encircle replay RECORD --web`` and ``encircle replay DIR --web``.

Checks: the map shows every agent within 2 s of the mission start; a "land" click on one agent's row brings
its acknowledgement into the command log and the agent's mode changes to landing; killing an agent's
process (SIGKILL) turns it "lost" on the page within 2 s; the replay slider puts the agents at the recorded
positions of that time (the page's ``window.__encircle_state`` against the recording's STATE messages, and
against ``timeseries.parquet`` for an output folder).
"""

from __future__ import annotations

import asyncio
import base64
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from encircle.web.live import CommandError, check_command
from encircle.web.server import WebServer, is_loopback

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str, headers: dict | None = None) -> tuple[int, bytes]:
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


# ------------------------------------------------------------------------------------------ server, no browser


def test_loopback_only_without_auth():
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5")
    with pytest.raises(ValueError, match="basic auth"):
        WebServer("0.0.0.0", 0)


def test_static_host_check_and_basic_auth():
    srv = WebServer("127.0.0.1", 0).start()
    try:
        base = f"http://127.0.0.1:{srv.port}"
        code, body = _get(base + "/")
        assert code == 200 and b"app.js" in body
        assert _get(base + "/static/app.js")[0] == 200
        assert _get(base + "/static/../server.py")[0] == 404
        assert _get(base + "/", {"Host": f"evil.example:{srv.port}"})[0] == 421  # DNS rebinding
    finally:
        srv.close()
    srv = WebServer("127.0.0.1", 0, auth=("ground-station", "s3cret")).start()
    try:
        base = f"http://127.0.0.1:{srv.port}"
        assert _get(base + "/")[0] == 401
        bad = base64.b64encode(b"ground-station:nope").decode()
        assert _get(base + "/", {"Authorization": "Basic " + bad})[0] == 401
        good = base64.b64encode(b"ground-station:s3cret").decode()
        assert _get(base + "/", {"Authorization": "Basic " + good})[0] == 200
    finally:
        srv.close()


def test_latest_value_slot_drops_what_the_client_has_not_consumed():
    """A client that does not acknowledge gets ``window`` snapshots, then, once it acks, the newest one:
    nothing piles up."""
    from websockets.asyncio.client import connect

    srv = WebServer("127.0.0.1", 0, window=1).start()

    async def client():
        async with connect(f"ws://127.0.0.1:{srv.port}/ws", origin=f"http://127.0.0.1:{srv.port}") as ws:
            srv.publish({"type": "snap", "seq": 0})
            first = json.loads(await asyncio.wait_for(ws.recv(), 5))
            for k in range(1, 200):  # 199 more while the client has not acknowledged the first
                srv.publish({"type": "snap", "seq": k})
            await asyncio.sleep(0.3)
            with pytest.raises(asyncio.TimeoutError):
                await asyncio.wait_for(ws.recv(), 0.3)
            await ws.send('{"op":"ack"}')
            second = json.loads(await asyncio.wait_for(ws.recv(), 5))
            return first["seq"], second["seq"]

    try:
        assert asyncio.run(client()) == (0, 199)
        assert sum(s["dropped"] for s in srv.stats().values()) >= 190 or srv.n_clients == 0
    finally:
        srv.close()


def test_cross_origin_websocket_refused():
    from websockets.asyncio.client import connect
    from websockets.exceptions import InvalidStatus

    srv = WebServer("127.0.0.1", 0).start()

    async def client():
        async with connect(f"ws://127.0.0.1:{srv.port}/ws", origin="http://evil.example"):
            pass

    try:
        with pytest.raises(InvalidStatus):
            asyncio.run(client())
    finally:
        srv.close()


def test_command_checks():
    assert check_command({"kind": "land", "address": "agent=2"}, 5, 1, 1)["address"] == "agent=2"
    with pytest.raises(CommandError, match="confirmation"):
        check_command({"kind": "land", "address": "all"}, 5, 1, 1)
    assert check_command({"kind": "return", "address": "all", "confirm": True}, 5, 1, 1)["kind"] == "return"
    with pytest.raises(CommandError):
        check_command({"kind": "land", "address": "agent=9"}, 5, 1, 1)
    with pytest.raises(CommandError):
        check_command({"kind": "explode", "address": "all"}, 5, 1, 1)
    f = check_command(
        {"kind": "formation", "address": "group=0", "formation": {"name": "circle", "params": {"radius_m": 4}}}, 5, 1, 1
    )
    assert f["formation"].name == "circle" and f["formation"].params == {"radius_m": 4.0}


# ------------------------------------------------------------------------------------------ real browser


def _have_playwright() -> bool:
    try:
        import playwright.sync_api  # noqa: F401

        return True
    except ImportError:
        return False


def _have_mosquitto() -> bool:
    try:
        from encircle.comms.broker import find_mosquitto

        find_mosquitto()
        return True
    except Exception:
        return False


def in_browser(fn):
    """``@pytest.mark.browser`` + skip with the reason when playwright, chromium or mosquitto is missing."""
    for mark in (
        pytest.mark.browser,
        pytest.mark.broker,
        pytest.mark.skipif(
            not _have_playwright(),
            reason="playwright is not installed (pip install playwright; "
            "no `playwright install`: the tests use Debian's chromium)",
        ),
        pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"{CHROMIUM} missing (apt-get install -y chromium)"),
        pytest.mark.skipif(not _have_mosquitto(), reason="mosquitto missing (apt-get install -y mosquitto)"),
    ):
        fn = mark(fn)
    return fn


def _encircle() -> list[str]:
    exe = Path(sys.executable).parent / "encircle"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "encircle.cli.main"]


def _wait_http(url: str, proc: subprocess.Popen, timeout_s: float, log: Path) -> None:
    end = time.time() + timeout_s
    while time.time() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"exited with {proc.returncode}:\n{log.read_text()[-3000:]}")
        try:
            if _get(url)[0] == 200:
                return
        except OSError:
            pass
        time.sleep(0.1)
    raise TimeoutError(f"{url} not served after {timeout_s} s:\n{log.read_text()[-3000:]}")


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            out.append(int(d))
    return out


def _agent_pid(launcher_pid: int, index: int) -> int | None:
    for c in _children(launcher_pid):
        try:
            args = Path(f"/proc/{c}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"agent" in args and b"--id" in args and args[args.index(b"--id") + 1] == str(index).encode():
            return c
    return None


@pytest.fixture(scope="module")
def browser():
    if not (_have_playwright() and os.path.exists(CHROMIUM)):
        pytest.skip("chromium / playwright missing")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def live(tmp_path_factory, browser):
    """A real ``encircle swarm --web`` run (own mosquitto, 5 agent processes, ground station) and a page on it."""
    if not _have_mosquitto():
        pytest.skip("mosquitto missing (apt-get install -y mosquitto)")
    base = tmp_path_factory.mktemp("web")
    out = base / "run"
    port = _free_port()
    log = base / "swarm.log"
    cmd = [
        *_encircle(),
        "swarm",
        "paper-encircle-5v1",
        "--set",
        "duration_s=14",
        "--set",
        "vehicle.model=point_mass",
        "--no-plots",
        "--web",
        "--port",
        str(port),
        "-o",
        str(out),
    ]
    with open(log, "wb") as fh:
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    page = None
    try:
        url = f"http://127.0.0.1:{port}/"
        _wait_http(url, proc, 90, log)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        errors, requests = [], []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("request", lambda r: requests.append(r.url))
        page.on("websocket", lambda w: requests.append(w.url))
        page.goto(url)
        yield {"proc": proc, "page": page, "out": out, "base": base, "log": log, "errors": errors, "requests": requests}
    finally:
        if page is not None:
            page.close()
        if proc.poll() is None:
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGINT)
                proc.wait(10)


def _state(page) -> dict | None:
    return page.evaluate("window.__encircle_state")


def _start_time(out: Path, timeout_s: float = 90) -> float:
    end = time.time() + timeout_s
    while time.time() < end:
        for f in out.parent.glob(f".{out.name}.swarm-*/start.json"):
            try:
                return json.loads(f.read_text())["t0"]
            except (ValueError, OSError):
                pass
        time.sleep(0.02)
    raise TimeoutError("no start signal")


@in_browser
@pytest.mark.timeout(120)
def test_live_map_land_and_lost(live):
    """One swarm run, in order: every agent on the map within 2 s of the start; land one agent from its
    row (ack shown, mode landing); a formation change for the group (acks, slots follow); land-all asks
    first; kill another agent's process (lost within 2 s)."""
    page, proc = live["page"], live["proc"]
    t0 = _start_time(live["out"])
    # -- every agent drawn within 2 s of the start
    page.wait_for_function(
        "() => { const s = window.__encircle_state; return s && s.t !== null && s.t >= 0 && "
        "s.agents.length === 5 && s.agents.every(a => a.n !== null && a.e !== null); }",
        timeout=max(1000, int((t0 + 2.0 - time.time()) * 1000)),
        polling=20,
    )
    shown = time.time() - t0
    st = _state(page)
    assert shown < 2.0, shown
    assert [a["id"] for a in st["agents"]] == ["h1", "h2", "h3", "h4", "h5"]
    assert all(a["state"] == "flying" for a in st["agents"])
    assert page.locator("#agents tbody tr").count() == 5
    # -- land h2 from its row: acknowledgement in the command log, mode landing
    page.wait_for_function("() => window.__encircle_state.t > 2.5", timeout=10000)
    page.click('tr[data-agent="h2"] button.cmd-land')
    page.wait_for_selector('#cmdlog li[data-status="acked"]', timeout=5000)
    text = page.locator('#cmdlog li[data-status="acked"]').first.inner_text()
    assert "LAND" in text and "agent=1" in text and "h2:ACCEPTED" in text, text
    page.wait_for_selector('tr[data-agent="h2"][data-state="landing"], tr[data-agent="h2"][data-state="landed"]', timeout=3000)
    assert page.locator('tr[data-agent="h2"] td.mode').inner_text() in ("landing", "landed")
    # -- formation change for the group: acknowledged by all five, the page's slots follow (circle of 4 m)
    page.select_option("#address", "group=0")
    page.select_option("#formation", "circle")
    page.fill("#radius", "4")
    page.click('#controls button.cmd[data-kind="formation"]')
    page.wait_for_selector('#cmdlog li[data-status="acked"]:has-text("FORMATION")', timeout=5000)
    page.wait_for_function(
        "() => { const s = window.__encircle_state; return s.commands.some(c => c.kind === 'FORMATION' "
        "&& c.status === 'acked' && Object.keys(c.acks).length === 5); }",
        timeout=3000,
    )
    time.sleep(0.3)
    snap = json.loads(_get(page.url.rstrip("/") + "/api/snapshot")[1])
    tgt = snap["targets"][0]
    radii = [float(np.hypot(a["slot"][0] - tgt["n"], a["slot"][1] - tgt["e"])) for a in snap["agents"]]
    assert np.allclose(radii, 4.0, atol=0.05), radii
    # -- land all asks for a confirmation first (cancelled here)
    page.select_option("#address", "all")
    page.click('#controls button.cmd[data-kind="land"]')
    assert page.locator("#modal").is_visible()
    page.click("#modal-cancel")
    assert not page.locator("#modal").is_visible()
    # -- kill h4's process: lost on the page within 2 s
    pid = _agent_pid(proc.pid, 3)
    assert pid is not None, "agent-3 process not found"
    os.kill(pid, signal.SIGKILL)
    t_kill = time.time()
    page.wait_for_selector('tr[data-agent="h4"][data-state="lost"]', timeout=4000)
    lost_after = time.time() - t_kill
    assert lost_after < 2.0, lost_after
    st = _state(page)
    assert next(a for a in st["agents"] if a["id"] == "h4")["state"] == "lost"
    assert next(a for a in st["agents"] if a["id"] == "h1")["state"] == "flying"
    assert not live["errors"], live["errors"]
    # nothing but its own server: no CDN, no other host
    own = (f"http://127.0.0.1:{page.url.split(':')[2].split('/')[0]}/", f"ws://127.0.0.1:{page.url.split(':')[2].split('/')[0]}/")
    assert all(u.startswith(own) or u.startswith("data:") for u in live["requests"]), live["requests"]
    assert any(u.startswith(own[1]) for u in live["requests"])
    print(f"\nall agents on the map {shown:.2f} s after the start; h4 lost on the page {lost_after:.2f} s after SIGKILL")
    rc = proc.wait(90)
    # the SIGKILL above is a fault the launcher did not plan: reported in the timeline, exit code 12 (agent)
    assert rc == 12, live["log"].read_text()[-3000:]
    swarm = json.loads((live["out"] / "metrics.json").read_text())["swarm"]
    killed = [e for e in swarm["fault_timeline"] if e["kind"] == "agent" and e["event"] == "exited" and not e["planned"]]
    assert len(killed) == 1 and "SIGKILL" in killed[0]["detail"], swarm["fault_timeline"]
    assert swarm["outcome"]["exit_code"] == 12, swarm["outcome"]


def _serve_replay(target: Path, base: Path, name: str):
    port = _free_port()
    log = base / f"{name}.log"
    with open(log, "wb") as fh:
        p = subprocess.Popen(
            [*_encircle(), "replay", str(target), "--web", "--port", str(port), "--duration", "90"],
            stdout=fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
    _wait_http(f"http://127.0.0.1:{port}/", p, 60, log)
    return p, f"http://127.0.0.1:{port}/"


def _seek(page, t: float) -> dict:
    page.evaluate(
        "(t) => { const s = document.getElementById('slider'); s.value = t; "
        "s.dispatchEvent(new Event('input')); s.dispatchEvent(new Event('change')); }",
        t,
    )
    page.wait_for_function(
        "(t) => { const s = window.__encircle_state; return s && s.replay && Math.abs(s.t - t) < 0.051 && !s.replay.playing; }",
        arg=t,
        timeout=5000,
    )
    return _state(page)


@in_browser
@pytest.mark.timeout(90)
def test_replay_slider_moves_agents_to_recorded_positions(live, browser):
    from encircle.comms.recording import iter_states, read_record
    from encircle.geodesy import GeodeticOrigin, geodetic_to_ned

    if live["proc"].poll() is None:
        live["proc"].wait(90)
    record = live["out"] / "swarm" / "record.encrec"
    assert record.exists(), live["log"].read_text()[-3000:]
    header, recs = read_record(record)
    o = header["origin"]
    origin = GeodeticOrigin(o["lat0_deg"], o["lon0_deg"], o["alt0_m"])
    T = header["period_s"]
    states = {(m.agent_id, m.seq): m for _, m in iter_states(recs)}
    proc, url = _serve_replay(record, live["base"], "replay")
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    try:
        page.goto(url)
        page.wait_for_function("() => window.__encircle_state && window.__encircle_state.source === 'replay'", timeout=10000)
        assert page.locator("#replaybar").is_visible()
        checked = 0
        for t in (6.0, 1.5, 11.0):
            st = _seek(page, t)
            k = int(round(st["t"] / T))
            for a in st["agents"]:
                m = states.get((a["i"], k))
                if m is None:
                    continue  # not received (e.g. after h4 was killed)
                want = geodetic_to_ned(np.array([m.lat_deg, m.lon_deg, m.alt_m]), origin)
                assert abs(a["n"] - want[0]) < 2e-3 and abs(a["e"] - want[1]) < 2e-3, (t, a, want)
                checked += 1
            # the slider shows that time too
            assert abs(float(page.locator("#slider").input_value()) - st["t"]) < 0.051
        assert checked >= 12
        # the autopilot column in the browser: simulated vehicles here, so "–" (the SITL rows: test_sitl's ground.json)
        assert page.locator("#agents thead th", has_text="autopilot").count() == 1
        fc = page.locator("#agents tbody td.fc")
        assert fc.all_inner_texts() == ["–"] * 5 and fc.first.get_attribute("title") == "simulated vehicle"
        st = _seek(page, 13.5)  # after the kill: h4 is lost in the replay too, h2 landing
        modes = {a["id"]: a["state"] for a in st["agents"]}
        assert modes["h4"] == "lost" and modes["h2"] in ("landing", "landed"), modes
        # play runs the time forward, pause stops it
        _seek(page, 2.0)
        page.click("#play")
        page.wait_for_function("() => window.__encircle_state.t > 2.4 && window.__encircle_state.replay.playing", timeout=5000)
        page.click("#play")
        page.wait_for_function("() => !window.__encircle_state.replay.playing", timeout=5000)
    finally:
        page.close()
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)


@in_browser
@pytest.mark.timeout(90)
def test_replay_of_an_output_folder(live, browser):
    """``encircle replay DIR --web`` on the run's output folder (timeseries.parquet): positions from the table."""
    from encircle.sim.tables import read_table

    if live["proc"].poll() is None:
        live["proc"].wait(90)
    out = live["out"]
    assert (out / "timeseries.parquet").exists()
    ts = read_table(out, "timeseries", ["t_s", "agent", "n_m", "e_m"])
    rows = {(round(float(t), 3), a): (n, e) for t, a, n, e in zip(ts["t_s"], ts["agent"], ts["n_m"], ts["e_m"])}
    proc, url = _serve_replay(out, live["base"], "replay-dir")
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    try:
        page.goto(url)
        page.wait_for_function("() => window.__encircle_state && window.__encircle_state.source === 'replay'", timeout=10000)
        st = _seek(page, 7.0)
        for a in st["agents"]:
            want = rows[(round(st["t"], 3), a["id"])]
            assert abs(a["n"] - want[0]) < 2e-3 and abs(a["e"] - want[1]) < 2e-3, (a, want)
    finally:
        page.close()
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
