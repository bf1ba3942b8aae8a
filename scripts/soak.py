"""Soak test of the distributed swarm: ``encircle swarm`` on repeat for a while, with random faults, and
what it did to every process (not part of CI; the figures are in the README).

Each mission is the real command line (``python -m encircle.cli.main swarm SCENARIO``: mosquitto, the
ground station, one process per agent) with faults drawn at random per mission:

* message loss / delay / jitter on every agent's incoming link (``--loss --delay --jitter``),
* a broker restart (``--broker-outage T1:T2``: mosquitto stopped, started again),
* agents frozen from outside with SIGSTOP and thawed with SIGCONT after 0.3–2.5 s (the launcher is not
  told: it must see and report them, exit code 14),
* sometimes nothing (a clean mission).

While a mission runs, the resident memory (``VmRSS``) of every process of the launcher's tree is sampled
every second. Reported per mission and in total: memory per process kind at warm-up (5 s after the
start) and at the end of the mission (before the replay), its growth (MiB and MiB/min), message counters (ground station and agents:
received, accepted, rejected by reason), collisions and the minimum distance, encirclement, the exit code
against the one the injected faults call for, and the events of the fault timeline.

    python scripts/soak.py --minutes 30                        # the README run
    python scripts/soak.py --minutes 5 --mission-s 60 --set vehicle.model=point_mass

Writes ``OUT/soak.json`` (every figure) and one folder per mission (``OUT/mission-NNN``, the swarm's
usual outputs).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

KINDS = ("launcher", "mosquitto", "ground", "agent", "guardian")


def _stat(pid: int) -> list[str] | None:
    try:
        data = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return data[data.rindex(")") + 2 :].split()


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _rss_mib(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def tree(root: int) -> list[int]:
    kids: dict[int, list[int]] = {}
    for p in os.listdir("/proc"):
        if p.isdigit():
            st = _stat(int(p))
            if st is not None:
                kids.setdefault(int(st[1]), []).append(int(p))
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += kids.get(p, [])
    return out


def role(pid: int, root: int) -> str:
    c = _cmdline(pid)
    if pid == root:
        return "launcher"
    if "mosquitto" in c:
        return "mosquitto"
    if "swarm_cmds ground" in c:
        return "ground"
    if "swarm_cmds agent" in c:
        i = c.split("--id", 1)[1].split()[0] if "--id" in c else "?"
        return f"agent-{i}"
    if " -I -S -c" in c or "fcntl, os, shutil" in c:
        return "guardian"
    return "other"


class Sampler(threading.Thread):
    """VmRSS of every process of the launcher's tree, every ``period_s``: {role: [(t, MiB), ...]}."""

    def __init__(self, root: int, period_s: float = 1.0):
        super().__init__(daemon=True)
        self.root, self.period_s = root, period_s
        self.samples: dict[str, list[tuple[float, float]]] = {}
        self.pids: dict[str, int] = {}
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            now = time.time()
            for p in tree(self.root):
                r = role(p, self.root)
                mib = _rss_mib(p)
                if mib is not None:
                    self.samples.setdefault(r, []).append((now, mib))
                    self.pids[r] = p
            self.stop.wait(self.period_s)


def _start_time(run_parent: Path, name: str, timeout_s: float = 180.0) -> float | None:
    end = time.time() + timeout_s
    while time.time() < end:
        for d in run_parent.glob(f".{name}.swarm-*"):
            f = d / "start.json"
            if f.exists():
                try:
                    return float(json.loads(f.read_text())["t0"])
                except (OSError, ValueError):
                    pass
        time.sleep(0.1)
    return None


def draw_faults(rng: random.Random, mission_s: float) -> dict:
    """The faults of one mission (the plan the launcher is told, and the SIGSTOPs it is not)."""
    f: dict = {"loss": 0.0, "delay_s": 0.0, "jitter_s": 0.0, "broker_outage": None, "sigstop": []}
    kind = rng.choice(["clean", "link", "broker", "sigstop", "mixed", "mixed"])
    if kind in ("link", "mixed"):
        f["loss"] = round(rng.uniform(0.02, 0.2), 3)
        f["delay_s"] = round(rng.uniform(0.0, 0.08), 3)
        f["jitter_s"] = round(rng.uniform(0.0, 0.03), 3)
    if kind in ("broker", "mixed"):
        t1 = round(rng.uniform(0.2, 0.7) * mission_s, 1)
        f["broker_outage"] = (t1, round(t1 + rng.uniform(0.5, 4.0), 1))
    if kind in ("sigstop", "mixed"):
        for _ in range(rng.randint(1, 3)):
            f["sigstop"].append(
                {
                    "agent": rng.randrange(5),
                    "t": round(rng.uniform(0.1, 0.85) * mission_s, 1),
                    "s": round(rng.uniform(0.3, 2.5), 2),
                }
            )
    f["kind"] = kind
    return f


def freezer(t0: float, stops: list[dict], run_parent: Path, name: str, done: list[dict]) -> None:
    """SIGSTOP agent ``a`` at mission time ``t`` for ``s`` seconds, SIGCONT after (from outside)."""
    for s in sorted(stops, key=lambda s: s["t"]):
        time.sleep(max(0.0, t0 + s["t"] - time.time()))
        pid = next(
            (
                int(p)
                for p in os.listdir("/proc")
                if p.isdigit() and "swarm_cmds agent" in (c := _cmdline(int(p))) and f"--id {s['agent']} " in c and name in c
            ),
            None,
        )
        if pid is None:
            continue
        try:
            os.kill(pid, signal.SIGSTOP)
            time.sleep(s["s"])
            os.kill(pid, signal.SIGCONT)
            done.append({**s, "pid": pid, "t_done": round(time.time() - t0, 2)})
        except ProcessLookupError:
            pass


def growth(samples: list[tuple[float, float]], t0: float, t_end: float, warm_s: float = 5.0) -> dict:
    """RSS from warm-up (``t0 + warm_s``) to the end of the mission (``t_end``; the replay and the writing
    of the outputs after it are not flying)."""
    after = [(t, m) for t, m in samples if t0 + warm_s <= t <= t_end]
    if len(after) < 2:
        return {"warm_mib": None, "end_mib": None, "peak_mib": None, "growth_mib": None, "growth_mib_per_min": None}
    (ta, ma), (tb, mb) = after[0], after[-1]
    return {
        "warm_mib": round(ma, 1),
        "end_mib": round(mb, 1),
        "peak_mib": round(max(m for _, m in after), 1),
        "growth_mib": round(mb - ma, 2),
        "growth_mib_per_min": round((mb - ma) / max(tb - ta, 1e-9) * 60.0, 3),
    }


def expected_codes(f: dict) -> set[int]:
    """Exit codes the faults call for: 14 when an agent was frozen; 15 (failsafe) may follow from any
    fault; 0 otherwise."""
    return ({14} if f["sigstop"] else {0}) | {15}


def one_mission(k: int, args, rng: random.Random, out: Path) -> dict:
    name = f"mission-{k:03d}"
    f = draw_faults(rng, args.mission_s)
    cmd = [sys.executable, "-m", "encircle.cli.main", "swarm", args.scenario, "--out", str(out / name), "--no-plots"]
    cmd += ["--set", f"duration_s={args.mission_s}", "--seed", str(rng.randrange(1_000_000))]
    for s in args.set:
        cmd += ["--set", s]
    if f["loss"]:
        cmd += ["--loss", str(f["loss"]), "--delay", str(f["delay_s"]), "--jitter", str(f["jitter_s"])]
    if f["broker_outage"]:
        cmd += ["--broker-outage", f"{f['broker_outage'][0]}:{f['broker_outage'][1]}"]
    t_begin = time.time()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sampler = Sampler(proc.pid)
    sampler.start()
    t0 = _start_time(out, name)
    frozen: list[dict] = []
    th = None
    if t0 is not None and f["sigstop"]:
        th = threading.Thread(target=freezer, args=(t0, f["sigstop"], out, name, frozen), daemon=True)
        th.start()
    try:
        stdout, stderr = proc.communicate(timeout=args.mission_s * 3 + 240)
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, stderr = proc.communicate()
    sampler.stop.set()
    sampler.join(5)
    if th is not None:
        th.join(5)
    rec: dict = {
        "mission": name,
        "faults": f,
        "frozen": frozen,
        "exit_code": proc.returncode,
        "wall_s": round(time.time() - t_begin, 1),
    }
    rec["exit_expected"] = proc.returncode in expected_codes(f)
    mem = {}
    for r, samples in sampler.samples.items():
        mem[r] = growth(samples, t0 or t_begin, (t0 or t_begin) + args.mission_s)
    rec["memory"] = mem
    try:
        m = json.loads((out / name / "metrics.json").read_text())
    except (OSError, ValueError):
        rec["error"] = (stderr or "")[-800:]
        return rec
    sw = m.get("swarm", {})
    gs = sw.get("ground_station") or {}
    rec.update(
        collisions=m.get("collisions"),
        min_distance_m=m.get("min_distance_m"),
        encirclement_time_s=m.get("encirclement_time_s"),
        ground_station={k: gs.get(k) for k in ("messages", "accepted", "rejected")},
        agents_accepted=sum((a.get("accepted") or 0) for a in (sw.get("agents") or {}).values()),
        agents_rejected=_sum_rejections(a.get("rejected") for a in (sw.get("agents") or {}).values()),
        timeline=[{k: e.get(k) for k in ("t", "process", "event", "detail", "planned")} for e in sw.get("fault_timeline", [])],
        outcome=sw.get("outcome"),
    )
    return rec


def _sum_rejections(items) -> dict:
    out: dict = {}
    for r in items:
        for k, v in (r or {}).items():
            out[k] = out.get(k, 0) + v
    return out


def summarize(recs: list[dict], wall_min: float) -> dict:
    by_kind: dict[str, list[dict]] = {}
    for r in recs:
        for role_, g in r.get("memory", {}).items():
            kind = "agent" if role_.startswith("agent-") else role_
            if g["growth_mib"] is not None:
                by_kind.setdefault(kind, []).append(g)
    mem = {
        k: {
            "warm_mib_mean": round(sum(g["warm_mib"] for g in v) / len(v), 1),
            "peak_mib_max": max(g["peak_mib"] for g in v),
            "growth_mib_mean": round(sum(g["growth_mib"] for g in v) / len(v), 2),
            "growth_mib_max": max(g["growth_mib"] for g in v),
            "growth_mib_per_min_mean": round(sum(g["growth_mib_per_min"] for g in v) / len(v), 3),
            "n": len(v),
        }
        for k, v in sorted(by_kind.items())
    }
    codes: dict[str, int] = {}
    for r in recs:
        codes[str(r["exit_code"])] = codes.get(str(r["exit_code"]), 0) + 1
    gs_msgs = sum((r.get("ground_station") or {}).get("messages") or 0 for r in recs)
    return {
        "missions": len(recs),
        "wall_min": round(wall_min, 1),
        "exit_codes": codes,
        "unexpected_exit_codes": [r["mission"] for r in recs if not r["exit_expected"]],
        "collisions": sum(r.get("collisions") or 0 for r in recs),
        "min_distance_m": min((r["min_distance_m"] for r in recs if r.get("min_distance_m") is not None), default=None),
        "ground_station_messages": gs_msgs,
        "ground_station_rejected": _sum_rejections((r.get("ground_station") or {}).get("rejected") for r in recs),
        "agents_accepted": sum(r.get("agents_accepted") or 0 for r in recs),
        "agents_rejected": _sum_rejections(r.get("agents_rejected") for r in recs),
        "sigstops": sum(len(r["frozen"]) for r in recs),
        "sigstops_reported": sum(
            sum(1 for e in r.get("timeline", []) if e["event"] == "stopped" and not e["planned"]) for r in recs
        ),
        "broker_restarts": sum(1 for r in recs if r["faults"]["broker_outage"]),
        "memory": mem,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30.0, help="keep starting missions this long (default 30)")
    ap.add_argument("--mission-s", type=float, default=120.0, help="mission length (s of mission time, default 120)")
    ap.add_argument("--scenario", default="paper-encircle-5v1")
    ap.add_argument("--set", action="append", default=[], help="scenario override for every mission")
    ap.add_argument("--seed", type=int, default=1, help="seed of the fault draws")
    ap.add_argument("--out", type=Path, default=Path("results/soak"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rng = random.Random(args.seed)
    recs: list[dict] = []
    t_start = time.time()
    k = 0
    while (time.time() - t_start) / 60.0 < args.minutes:
        r = one_mission(k, args, rng, args.out)
        recs.append(r)
        k += 1
        mem = r.get("memory", {})
        ag = [g["growth_mib"] for n, g in mem.items() if n.startswith("agent-") and g["growth_mib"] is not None]
        print(
            f"{r['mission']}: {r['faults']['kind']:<7} exit {r['exit_code']}{'' if r['exit_expected'] else ' (UNEXPECTED)'}  "
            f"collisions {r.get('collisions')}  min dist {r.get('min_distance_m')}  gs msgs "
            f"{(r.get('ground_station') or {}).get('messages')}  RSS growth: agents max {max(ag) if ag else None} MiB, "
            f"mosquitto {mem.get('mosquitto', {}).get('growth_mib')}, ground {mem.get('ground', {}).get('growth_mib')}, "
            f"launcher {mem.get('launcher', {}).get('growth_mib')}  ({r['wall_s']} s)",
            flush=True,
        )
        (args.out / "soak.json").write_text(
            json.dumps({"summary": summarize(recs, (time.time() - t_start) / 60), "missions": recs}, indent=1)
        )
    s = summarize(recs, (time.time() - t_start) / 60)
    print(json.dumps(s, indent=1))
    return 0 if not s["unexpected_exit_codes"] and not s["collisions"] else 1


if __name__ == "__main__":
    sys.exit(main())
