"""The issue-13 attack against a real swarm, measured: clean runs against attacked runs of the same seeds.

Each trial flies ``paper-encircle-5v1`` over its own mosquitto (``encircle swarm``'s launcher, one process
per agent) twice with the same seed: once clean, once while an anonymous client publishes 100 MB on
``state/1`` at t = 2 s and again at t = 6 s (the issue's "second large burst"), 1 MB publishes at 20 per
second from t = 3 s to 5 s, and an insider re-publishes agent 1's newest state with sequence 0xFFFFFFF5 at
t = 2.5 s. It prints the metrics of every run, the clean runs' spread (min-max) and whether each
attacked run's metric lies in it (widened by the tolerance the clean free-running run meets against the
simulation: 0.5 s, 5 cm, 10 cm), plus the cut-off attacks and the ``seq_jump`` rejections.

Usage: ``python benchmarks/bench_broker_attack.py --trials 3 --duration 12 [--point-mass] [--json out.json]``
(each run takes the duration + ~10 s in real time). Before the limits (issue 13) the same attack moved the
encirclement from 5.2 s to 16.6 s and a second burst grounded all five agents.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import struct
import sys
import tempfile
import time
from pathlib import Path

MB = 1 << 20
TOL = {"encirclement_time_s": 0.5, "max_tracking_error_m": 0.05, "min_distance_m": 0.1}


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b, n = n % 128, n // 128
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def raw_publish(host: str, port: int, topic: str, size: int, chunk: int = 1 << 20) -> bool:
    """An anonymous MQTT 3.1.1 client streaming one PUBLISH of ``size`` bytes; True if the broker cut it off."""
    s = socket.create_connection((host, port), timeout=5)
    try:
        cid = b"attacker-%d" % time.monotonic_ns()
        var = b"\x00\x04MQTT\x04\x02\x00\x3c" + struct.pack("!H", len(cid)) + cid
        s.sendall(b"\x10" + _varint(len(var)) + var)
        s.recv(4)
        t = topic.encode()
        s.sendall(b"\x30" + _varint(2 + len(t) + size) + struct.pack("!H", len(t)) + t)
        sent, block = 0, b"\0" * chunk
        try:
            while sent < size:
                n = min(chunk, size - sent)
                s.sendall(block[:n])
                sent += n
        except OSError:
            return True
        s.settimeout(2.0)
        try:
            return s.recv(1) == b""
        except OSError:
            return True
    finally:
        s.close()


def make_attacker(report: dict):
    from encircle.comms import StateMessage, decode, encode, state_topic
    from encircle.comms.mqtt_client import MqttClient

    def at(t0: float, t: float) -> None:
        time.sleep(max(0.0, t0 + t - time.time()))

    def attacker(setup, t0):
        topic = state_topic("encircle", 1)
        newest: list[bytes] = []
        spy = MqttClient("spy", setup.host, setup.port, on_message=lambda t, p: newest.append(p))
        spy.subscribe(topic)
        spy.start()
        at(t0, 2.0)
        report["cut"] = [raw_publish(setup.host, setup.port, topic, 100 * MB)]
        at(t0, 2.5)
        if newest:
            m = decode(newest[-1])
            assert isinstance(m, StateMessage)
            bad = StateMessage(1, 0xFFFFFFF5, time.time(), m.lat_deg, m.lon_deg, m.alt_m, m.v_n, m.v_e, m.v_d, m.mode)
            spy.publish(topic, encode(bad))
            report["poisoned"] = True
        at(t0, 3.0)
        while time.time() < t0 + 5.0:
            report["cut"].append(raw_publish(setup.host, setup.port, topic, MB, chunk=64 << 10))
            time.sleep(0.05)
        at(t0, 6.0)
        report["cut"].append(raw_publish(setup.host, setup.port, topic, 100 * MB))
        spy.stop()

    return attacker


def one_run(scn, out: Path, attack: bool) -> dict:
    from encircle.swarm.launcher import SwarmRun, run_swarm

    report: dict = {}
    m = run_swarm(SwarmRun(scn, out, plots=False, on_start=make_attacker(report) if attack else None))
    agents = m["swarm"]["agents"]
    return {
        "encirclement_time_s": m["encirclement_time_s"],
        "max_tracking_error_m": m["max_tracking_error_m"],
        "min_distance_m": m["min_distance_m"],
        "collisions": m["collisions"],
        "final_modes": sorted({a.get("final_mode") for a in agents.values()}),
        "seq_jump_rejections": sum((a.get("rejected") or {}).get("seq_jump", 0) for a in agents.values()),
        "attacks_cut_off": f"{sum(report.get('cut', []))}/{len(report.get('cut', []))}" if attack else None,
        "poisoned_state_sent": report.get("poisoned", False) if attack else None,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--duration", type=float, default=12.0)
    ap.add_argument("--point-mass", action="store_true", help="point-mass vehicles (less CPU) instead of the rigid body")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    from encircle.config.scenario import load_scenario

    print(f"load before: {os.getloadavg()[0]:.2f} (1 min), {os.cpu_count()} cores", flush=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="encircle-attack-") as d:
        for k in range(a.trials):
            over = {"duration_s": a.duration, "seed": 100 + k}
            if a.point_mass:
                over["vehicle.model"] = "point_mass"
            scn = load_scenario("paper-encircle-5v1", over)
            for attack in (False, True):
                r = one_run(scn, Path(d) / f"{k}-{int(attack)}", attack)
                r.update(trial=k, attacked=attack)
                rows.append(r)
                print(json.dumps(r), flush=True)
    clean = [r for r in rows if not r["attacked"]]
    ok = True
    print("\nmetric                 clean spread          attacked values       within spread ± tolerance")
    for key, tol in TOL.items():
        vals = [r[key] for r in clean if r[key] is not None]
        lo, hi = (min(vals), max(vals)) if vals else (float("nan"), float("nan"))
        att = [r[key] for r in rows if r["attacked"]]
        inside = all(v is not None and lo - tol <= v <= hi + tol for v in att)
        ok &= inside
        print(f"{key:22s} {lo:8.4f} – {hi:8.4f}    {' '.join('-' if v is None else f'{v:.4f}' for v in att):20s}  {inside}")
    print(f"collisions: {[r['collisions'] for r in rows]}; load after: {os.getloadavg()[0]:.2f}")
    if a.json:
        a.json.write_text(json.dumps({"runs": rows, "within_spread": ok}, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
