"""Target-filter models compared offline on the measurements of the Table 3 run (issue 14).

    python scripts/heading_models.py [--seeds 3 5 7] [--target-seeds 21,22,23] [--collect-accel-psd 0.05]
                                     [--cache DIR] [--models NAME ...]

Analysis only (the evaluator reads the truth; the agents never do). For each scenario seed: one
single-process ``paper-localize-track`` run (60 s) records every localized measurement fed to the
tracker (time, position, covariance, source, label) with the filter ``--collect-accel-psd`` flies by;
then each model below is replayed on those measurements, predicted to every 50 ms period, and its
heading is taken as the law takes it (``HeadingEstimator`` on the estimated velocity and its covariance,
with the scenario's or the named ``HeadingConfig``; ``direct`` / "velocity direction": the CTRV filter's
own heading, else the direction of the estimated velocity). Models: CV at several q, the IMM (quiet CV +
manoeuvre CV), CA at several jerk densities, CTRV. ``--cache DIR`` keeps each seed's collected
measurements (a 60 s run each) so that further models replay in seconds; ``--models`` picks some. Printed per car over t ≥ 10 s: mean position error (m), mean
heading error (°) and the mean error of a slot 4 m behind the car (m, the arc's centre slot: position
and heading error together), and their mean over the cars and seeds. Open loop: the hunters and the
reconnaissance paths are those of the collected run, so this compares estimators, not closed-loop
tracking (``scripts/recon_figures.py`` measures that).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

MODELS: dict[str, tuple[dict, bool | dict]] = {
    "cv q=0.05": ({"model": "cv", "accel_psd": 0.05}, False),
    "cv q=0.01": ({"model": "cv", "accel_psd": 0.01}, False),
    "cv q=0.003": ({"model": "cv", "accel_psd": 0.003}, False),
    "cv q=0.001": ({"model": "cv", "accel_psd": 0.001}, False),
    **{
        f"imm q=0.003/{qm:g} {a:g}/{b:g} s": (
            {
                "model": "imm",
                "accel_psd": 0.003,
                "imm_manoeuvre_accel_psd": qm,
                "imm_quiet_sojourn_s": a,
                "imm_manoeuvre_sojourn_s": b,
            },
            False,
        )
        for qm in (0.03, 0.1, 0.3)
        for a, b in ((10.0, 3.0), (20.0, 2.0))
    },
    **{
        f"imm q={q0:g}/{qm:g} 20/2 s": (
            {
                "model": "imm",
                "accel_psd": q0,
                "imm_manoeuvre_accel_psd": qm,
                "imm_quiet_sojourn_s": 20.0,
                "imm_manoeuvre_sojourn_s": 2.0,
            },
            False,
        )
        for q0, qm in ((0.001, 0.01), (0.001, 0.03))
    },
    "cv q=0.003 velocity direction": ({"model": "cv", "accel_psd": 0.003}, True),
    **{
        f"cv q=0.003 + heading kf q={hq:g} corr={c:g}": (
            {"model": "cv", "accel_psd": 0.003},
            {"turn_accel_psd": hq, "correlation_s": c},
        )
        for hq, c in ((2e-3, 0.0), (2e-2, 0.3), (2e-4, 0.3), (2e-2, 1.0))
    },
    **{f"ca j={j:g}": ({"model": "ca", "jerk_psd": j, "init_acc_sigma": 0.1}, False) for j in (1e-5, 1e-4, 1e-3)},
    **{
        f"ca j={j:g} velocity direction": ({"model": "ca", "jerk_psd": j, "init_acc_sigma": 0.1}, True)
        for j in (1e-5, 3e-5, 1e-4, 3e-4, 1e-3)
    },
    **{
        f"ca j=0.0001 + heading kf q={hq:g} corr={c:g}": (
            {"model": "ca", "jerk_psd": 1e-4, "init_acc_sigma": 0.1},
            {"turn_accel_psd": hq, "correlation_s": c},
        )
        for hq, c in ((2e-2, 0.3), (2e-1, 0.3), (2e-2, 0.0), (2e-3, 0.0), (2.0, 0.0))
    },
    "ctrv (1e-3, 2e-4) + HeadingEstimator": (
        {"model": "ctrv", "accel_psd": 0.05, "ctrv_start_sigmas": 2.0, "speed_accel_psd": 1e-3, "turn_accel_psd": 2e-4},
        False,
    ),
    "ctrv (1e-3, 2e-4) direct heading": (
        {"model": "ctrv", "accel_psd": 0.05, "ctrv_start_sigmas": 2.0, "speed_accel_psd": 1e-3, "turn_accel_psd": 2e-4},
        True,
    ),
}


def collect(seed: int, target_seeds: list[int] | None, accel_psd: float) -> dict:
    from encircle.config.scenario import load_scenario
    from encircle.perception import target_filter as TF
    from encircle.sim.mission import build_mission
    from encircle.sim.runner import simulate
    from encircle.sim.targets import TargetTruth

    over: dict = {"duration_s": 60.0, "seed": seed, "perception.filter.accel_psd": accel_psd}
    for j, s in enumerate(target_seeds or []):
        over[f"targets.{j}.trajectory.seed"] = s
    scn = load_scenario("paper-localize-track", over)
    rec: list = []
    orig = TF.TargetTracker.add

    def add(self, m):  # analysis hook: every measurement the single-process tracker takes in
        rec.append(m)
        return orig(self, m)

    TF.TargetTracker.add = add  # type: ignore[method-assign]
    try:
        simulate(scn)
    finally:
        TF.TargetTracker.add = orig  # type: ignore[method-assign]
    m = build_mission(scn)
    ts = np.arange(0.0, 60.0, 0.05)
    tru = [TargetTruth.at(m.targets, float(t)) for t in ts]
    return {
        "meas": sorted(rec, key=lambda x: x.t),
        "ts": ts,
        "P": np.array([x.p[:, :2] for x in tru]),
        "V": np.array([x.v[:, :2] for x in tru]),
    }


def cached_collect(cache: str | None, seed: int, target_seeds: list[int] | None, accel_psd: float) -> dict:
    """:func:`collect`, kept in ``cache/`` (one pickle per seed, car seeds and collecting filter) when given."""
    if cache is None:
        return collect(seed, target_seeds, accel_psd)
    import pickle
    from pathlib import Path

    tag = ",".join(map(str, target_seeds)) if target_seeds else "scenario"
    f = Path(cache) / f"seed{seed}_cars{tag}_q{accel_psd:g}.pkl"
    if f.exists():
        with f.open("rb") as fh:
            return pickle.load(fh)
    d = collect(seed, target_seeds, accel_psd)
    f.parent.mkdir(parents=True, exist_ok=True)
    with f.open("wb") as fh:
        pickle.dump(d, fh)
    return d


def replay(d: dict, fcfg: dict, direct: bool | dict, after: float = 10.0) -> np.ndarray:
    from encircle.perception.fusion import HeadingEstimator
    from encircle.perception.settings import HeadingConfig
    from encircle.perception.target_filter import TargetFilterConfig, TargetTracker

    tr = TargetTracker(TargetFilterConfig(**fcfg))
    M = d["P"].shape[1]
    hcfg = HeadingConfig(**direct) if isinstance(direct, dict) else None
    he = [HeadingEstimator(hcfg) for _ in range(M)]
    out: list[list] = [[] for _ in range(M)]
    i, meas = 0, d["meas"]
    for k, t in enumerate(d["ts"]):
        while i < len(meas) and meas[i].t <= t + 1e-9:
            tr.add(meas[i])
            i += 1
        tr.step(t)
        est = tr.estimates(t)
        for j in range(M):
            e = est.get(j)
            if e is None:
                he[j].update(t, None, None)
                continue
            psi, _ = he[j].update(t, e.velocity, e.covariance[2:4, 2:4])
            if direct is True:  # the filter's own heading (CTRV), else its velocity's direction
                psi = e.heading if e.heading is not None else math.atan2(e.velocity[1], e.velocity[0])
            if t < after:
                continue
            pt, vt = d["P"][k, j], d["V"][k, j]
            psit = math.atan2(vt[1], vt[0])
            slot_err = (e.position - 4.0 * np.array([math.cos(psi), math.sin(psi)])) - (
                pt - 4.0 * np.array([math.cos(psit), math.sin(psit)])
            )
            dpsi = (psi - psit + math.pi) % (2 * math.pi) - math.pi
            out[j].append((float(np.hypot(*(e.position - pt))), abs(math.degrees(dpsi)), float(np.hypot(*slot_err))))
    return np.array([np.mean(v, axis=0) for v in out])  # (M, 3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[3, 5, 7])
    ap.add_argument("--target-seeds", default=None, help="per seed, comma-separated car seeds; ';' between seeds")
    ap.add_argument("--collect-accel-psd", type=float, default=0.05)
    ap.add_argument("--cache", default=None, help="folder: keep each seed's collected measurements there (pickle) and reuse them")
    ap.add_argument("--models", nargs="*", default=None, help="only these models (names as printed; default all)")
    a = ap.parse_args()
    tsd = [[int(x) for x in s.split(",")] for s in a.target_seeds.split(";")] if a.target_seeds else [None] * len(a.seeds)
    data = [cached_collect(a.cache, s, t, a.collect_accel_psd) for s, t in zip(a.seeds, tsd)]
    print(f"seeds {a.seeds}, car seeds {a.target_seeds or 'scenario'}; per car: position m / heading ° / slot 4 m behind m")
    for name, (fcfg, direct) in MODELS.items():
        if a.models and name not in a.models:
            continue
        rows = [replay(d, fcfg, direct) for d in data]
        per = " || ".join(" ".join(f"V{j + 1} {r[j, 0]:.3f}/{r[j, 1]:.2f}/{r[j, 2]:.3f}" for j in range(len(r))) for r in rows)
        print(f"{name:38s} mean slot {np.mean([r[:, 2].mean() for r in rows]):.4f} | {per}")


if __name__ == "__main__":
    main()
