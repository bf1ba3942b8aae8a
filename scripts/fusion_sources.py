"""Per source, how good each reconnaissance agent's estimate of each car is, and what the fusion made of it.

    python scripts/fusion_sources.py [--duration 60] [--seed 3] [--after 10] [--windows 5]

Analysis only (the evaluator may read the truth; the agents never do): the distributed paper-localize-track
run in process (as ``scripts/recon_figures.py``), with every hunter's :class:`TrackFuser` input recorded
(``TrackFuser.add`` wrapped here, not in agent code). For each (car, reconnaissance agent) whose estimates
joined the car's labelled track: the number of estimates, their mean / p95 position error against the
truth at their time of validity, the mean normalized estimation error squared NEES = eᵀP⁻¹e of the
position (2 dof: a consistent estimate has mean 2; larger = its covariance under-states its error), the
share of estimates the fusion gave a weight < 5 % (``weights``, after this branch's fix only) and the
mean off-axis angle of the car in that agent's camera (|bearing − yaw|; the half field of view is 35°).
Then, per car, the fused estimate its first hunter fed to its law: mean error over t ≥ ``after`` and in
``windows`` second windows with the sources in them.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--after", type=float, default=10.0)
    ap.add_argument("--windows", type=float, default=5.0)
    a = ap.parse_args()

    from encircle.config.scenario import load_scenario
    from encircle.perception import fusion as FU
    from encircle.sim.mission import build_mission
    from encircle.sim.targets import TargetTruth
    from encircle.swarm.agent import AgentOptions
    from encircle.swarm.launcher import in_process_result, run_in_process

    over: dict = {"duration_s": a.duration}
    if a.seed is not None:
        over["seed"] = a.seed
    scn = load_scenario("paper-localize-track", over)
    rec: dict[int, list] = {}
    orig_add = FU.TrackFuser.add

    def add(self, e):  # analysis hook: what each fuser took in and which track it went to
        tid = orig_add(self, e)
        rec.setdefault(id(self), []).append((e, tid, self.tracks[tid].label))
        return tid

    FU.TrackFuser.add = add  # type: ignore[method-assign]
    try:
        with tempfile.TemporaryDirectory() as d:
            run = run_in_process(scn, options=AgentOptions(targets="fused"), record=Path(d) / "r.encrec")
            res = in_process_result(run)
    finally:
        FU.TrackFuser.add = orig_add  # type: ignore[method-assign]
    m = build_mission(scn)
    t0 = run.t0
    L = res.log
    tl = np.asarray(L.t)
    pos = np.asarray(L.pos)  # (K, N, 3) true positions
    ids = m.ids
    recon = [i for i in range(m.n) if not m.hunter[i]]
    yaw = {i: math.radians(scn.agents[i].yaw_deg) for i in recon}
    raw = res.extra["perception"].raw  # (t, recon index r, target j, n, e, true n, true e), paired by the evaluator
    m_recon = res.extra["perception"].recon
    print(f"paper-localize-track, seed {scn.seed}, {a.duration} s; statistics over t >= {a.after} s")
    for i in recon:
        c = run.agents[i].recon.tracker.counters()
        print(
            f"{ids[i]}'s tracker: rejected {c['rejected_by_target']}, re-initialized {c['reinit_by_target']}, merged {c['merged']}, lost {c['lost']}"
        )
    for j, tgt in enumerate(scn.targets):
        h = next(int(i) for i in np.nonzero(m.hunter & (m.target_of == j))[0])
        rows = rec.get(id(run.agents[h].fuser), [])
        print(f"\n{tgt.id} (its fused track as {ids[h]} received it):")
        by_src: dict[int, list] = {}
        for e, _tid, lab in rows:
            tm = e.t - t0
            if lab != j or tm < a.after:
                continue
            tp = TargetTruth.at(m.targets, tm).p[j, :2]
            err = e.x[:2] - tp
            nees = float(err @ np.linalg.solve(e.P[:2, :2], err))
            k = min(int(np.searchsorted(tl, tm)), len(tl) - 1)
            rp = pos[k, e.source, :2]
            off = abs((math.atan2(tp[1] - rp[1], tp[0] - rp[0]) - yaw[e.source] + math.pi) % (2 * math.pi) - math.pi)
            sig = math.sqrt(0.5 * float(np.trace(e.P[:2, :2])))
            by_src.setdefault(e.source, []).append(
                (tm, float(np.hypot(*err)), nees, math.degrees(off), float(np.hypot(*(tp - rp))), sig)
            )
        for s, v in sorted(by_src.items()):
            trk: dict[int, list[float]] = {}
            for e, _tid, lab in rows:
                if lab == j and e.source == s:
                    trk.setdefault(e.source_track, []).append(e.t - t0)
            spans = ", ".join(f"#{k} {min(v):.2f}-{max(v):.2f} s" for k, v in trk.items())
            print(f"  {ids[s]}'s own tracks in this fused track: {spans}")
            arr = np.array(v)
            print(
                f"  from {ids[s]}: {len(arr)} estimates, t {arr[0, 0]:.2f}-{arr[-1, 0]:.2f} s, error mean {arr[:, 1].mean():.3f} m "
                f"p95 {np.percentile(arr[:, 1], 95):.3f} m, position NEES mean {arr[:, 2].mean():.1f} (consistent: 2), "
                f"off-axis {arr[:, 3].mean():.1f}° (max {arr[:, 3].max():.1f}°), ground range {arr[:, 4].mean():.1f} m"
            )
        est = np.asarray(run.agents[h].est_log)[: len(tl)]
        tru = np.array([TargetTruth.at(m.targets, float(t)).p[j, :2] for t in tl])
        err = np.hypot(*(est[:, :2] - tru).T)
        ok = (tl >= a.after) & np.isfinite(err)
        print(f"  fused ({ids[h]}'s law): mean error {np.nanmean(err[ok]):.3f} m over t >= {a.after} s")
        for w0 in np.arange(a.after, a.duration, a.windows):
            sel = (tl >= w0) & (tl < w0 + a.windows) & np.isfinite(err)
            per = {
                ids[s]: np.mean([r[1] for r in v if w0 <= r[0] < w0 + a.windows])
                for s, v in sorted(by_src.items())
                if any(w0 <= r[0] < w0 + a.windows for r in v)
            }
            sig = {
                ids[s]: np.mean([r[5] for r in v if w0 <= r[0] < w0 + a.windows])
                for s, v in sorted(by_src.items())
                if any(w0 <= r[0] < w0 + a.windows for r in v)
            }
            nees = {
                ids[s]: np.mean([r[2] for r in v if w0 <= r[0] < w0 + a.windows])
                for s, v in sorted(by_src.items())
                if any(w0 <= r[0] < w0 + a.windows for r in v)
            }
            rw = raw[(raw[:, 2] == j) & (raw[:, 0] >= w0) & (raw[:, 0] < w0 + a.windows)]
            rawe = {
                ids[int(m_recon[int(r)])]: float(
                    np.hypot(rw[rw[:, 1] == r, 3] - rw[rw[:, 1] == r, 5], rw[rw[:, 1] == r, 4] - rw[rw[:, 1] == r, 6]).mean()
                )
                for r in np.unique(rw[:, 1])
            }
            if sel.any():
                print(
                    f"    {w0:5.1f}-{w0 + a.windows:5.1f} s: fused error {err[sel].mean():.3f} m (max {err[sel].max():.3f}); "
                    + ", ".join(f"{k} {val:.3f} m (σ {sig[k]:.3f}, NEES {nees[k]:.1f})" for k, val in per.items())
                    + "; raw localizations "
                    + ", ".join(f"{k} {val:.3f} m" for k, val in rawe.items())
                )


if __name__ == "__main__":
    main()
