"""The ground station's target panel in a real browser (Debian's chromium via Playwright): fused tracks
with status, age and σ from the real covariances, per-recon detection rate and latency, and the lost flag
— fed by TARGET messages on the bus, as reconnaissance agents publish them."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from encircle.comms.messages import TargetEstimateMessage, encode
from encircle.comms.topics import target_topic
from encircle.comms.transport import InProcessBus
from encircle.config.scenario import load_scenario
from encircle.swarm.ground import GroundStation
from encircle.swarm.launcher import VirtualClock

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run"]


def _have_playwright() -> bool:
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.browser
@pytest.mark.skipif(not _have_playwright() or not os.path.exists(CHROMIUM), reason="playwright / chromium missing")
@pytest.mark.timeout(120)
def test_target_panel_shows_tracks_rates_and_the_lost_flag():
    from playwright.sync_api import sync_playwright

    from encircle.web.live import LiveWeb
    from encircle.web.server import WebServer

    scn = load_scenario("paper-localize-track")
    clock = VirtualClock()
    bus = InProcessBus(clock)
    gs = GroundStation(scn, bus.endpoint("ground"), swarm="encircle")
    r1 = bus.endpoint("agent-0")
    server = WebServer("127.0.0.1", 0).start()
    live = LiveWeb(gs, server)
    t0 = clock.t
    gs.start(t0)
    P = np.diag([0.04**2, 0.03**2, 0.02**2, 0.02**2])

    def publish(k: int) -> None:
        t = 0.05 * k
        msg = TargetEstimateMessage(
            0, 7, k + 1, t0 + t, (0.6 * t, 0.0, 0.0), (0.6, 0.0, 0.0), TargetEstimateMessage.pack_covariance(P)
        )
        r1.publish(target_topic("encircle", 0), encode(msg))

    def advance(k0: int, k1: int, send: bool) -> None:
        for k in range(k0, k1):
            clock.t = t0 + 0.05 * k
            if send:
                publish(k)
            gs.step()
        live.tick(force=True)

    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
            page = b.new_page(viewport={"width": 1280, "height": 800})
            page.goto(server.url)
            page.wait_for_selector("#conn[data-conn='open']", timeout=20000)
            time.sleep(0.5)  # hello -> meta + history
            advance(0, 40, send=True)
            page.wait_for_selector("#tracks tbody tr[data-key='V1']", timeout=10000)
            cells = page.eval_on_selector_all("#tracks tbody tr[data-key='V1'] td", "els => els.map(e => e.textContent)")
            assert cells[1] == "tracking" and float(cells[3]) == pytest.approx(0.05, abs=0.01) and cells[4] == "r1", cells
            rc = page.eval_on_selector_all("#recon tbody tr[data-key='r1'] td", "els => els.map(e => e.textContent)")
            assert float(rc[1]) == pytest.approx(20.0, abs=1.0), rc  # one estimate per 50 ms frame
            advance(40, 65, send=False)  # 1.25 s of silence: lost
            page.wait_for_selector("#tracks tbody tr.lost[data-key='V1']", timeout=10000)
            assert any(e["event"] == "target_lost" and e["target"] == "V1" for e in gs.events)
            b.close()
    finally:
        server.close()
        time.sleep(0.1)
