"""The paper's loop distributed (issue 14): reconnaissance agents detect and localize onboard, publish
estimates with covariance, hunters fuse them — and no agent reads the target truth.

In process (the agents' code on an InProcessBus with a virtual clock, the same code as the processes);
the launcher/evaluator reads the truth for the metrics only."""

import numpy as np
import pytest

from encircle.comms import Reason
from encircle.comms.transport import InProcessBus
from encircle.config.scenario import load_scenario
from encircle.experiments.metrics import compute_metrics
from encircle.perception.frames import TruthAccessError, _GuardedTrajectory
from encircle.swarm.agent import Agent, AgentOptions
from encircle.swarm.faults import FaultPlan
from encircle.swarm.launcher import VirtualClock, in_process_result, run_in_process
from encircle.swarm.recon import EstimatedTrajectory

PAPER_BEST_LOC_M = 0.1354
PAPER_BEST_TRACK_M = 0.2960


@pytest.fixture(scope="module")
def lossy_run(tmp_path_factory):
    """paper-localize-track, 16 s, with 20 % of the TARGET messages lost at every receiver."""
    scn = load_scenario("paper-localize-track", {"duration_s": 16.0})
    rec = tmp_path_factory.mktemp("recon") / "rec.encrec"
    run = run_in_process(scn, options=AgentOptions(targets="auto", target_loss=0.2), record=rec)
    return run, compute_metrics(in_process_result(run))


def test_no_agent_holds_the_truth(lossy_run):
    run, _ = lossy_run
    for a in run.agents:
        assert a.opt.targets == "fused"  # the oracle is off in this mode ("auto" with a perception section)
        assert all(isinstance(tr, EstimatedTrajectory) for tr in a.m.targets)
        assert all(isinstance(tr, _GuardedTrajectory) for tr in a._truth)
        assert (a.recon is not None) == (not a.m.hunter[a.i])
        if a.m.hunter[a.i]:  # the formation behind its target turned by the estimated heading, updated to the end
            he = a.m.targets[a.m.target_of[a.i]].heading_estimator
            assert he.known and he.t is not None and he.t > 15.0


def test_estimates_lost_20_percent_still_encircled_and_localized(lossy_run):
    run, m = lossy_run
    dropped = sum(a.targets_dropped for a in run.agents)
    received = sum(a.fuser.received for a in run.agents)
    assert 0.15 < dropped / (dropped + received) < 0.25  # the fault really dropped a fifth
    assert m["collisions"] == 0
    for g in m["groups"]:
        loc = g["localization"]
        assert loc["filtered_mean_m"] is not None and loc["filtered_mean_m"] <= PAPER_BEST_LOC_M, (g["id"], loc)
        assert g["encirclement_time_s"] is not None, g
        assert g["mean_tracking_error_m"] <= PAPER_BEST_TRACK_M, g
    summ = [a.summary()["recon"] for a in run.agents if a.recon is not None]
    assert all(s["published"] > 0 and s["detection_rate_hz"] > 15 for s in summ), summ
    # every TARGET on the wire carried a real, positive-definite covariance
    est = [e for a in run.agents for e in ([] if a.recon is None else a.recon.published)]
    assert est and all(e[6] > 0 and e[7] > 0 for e in est)


def test_reading_the_truth_outside_the_frame_source_fails():
    """The guard is live: a fused agent whose mission were handed a true trajectory raises at once."""
    scn = load_scenario("paper-localize-track", {"duration_s": 1.0})
    clock = VirtualClock()
    bus = InProcessBus(clock)
    a = Agent(scn, 3, bus.endpoint("h1"), AgentOptions(targets="fused"))
    a.start(clock.t)
    a.process()
    a.begin_period(0)
    a.control(0, a.table.view(clock.t))  # fine: estimates only
    a.m.targets[0] = a._truth[0]  # a code path that reads the truth ...
    a.begin_period(1)
    with pytest.raises(TruthAccessError, match="agent 3: target truth read by encircle"):
        a.control(1, a.table.view(clock.t))


def test_recon_killed_hunters_hold_or_keep_tracking_and_the_ground_flags_it(tmp_path):
    """r1 (V1's observer) killed at 4 s: within 1 s every hunter of a target nobody else sees is told
    (target lost: its group holds at the last estimate), and the ground station flags it; a target
    another recon still sees stays tracked on that recon's estimates."""
    scn = load_scenario("paper-localize-track", {"duration_s": 7.0})
    run = run_in_process(
        scn, options=AgentOptions(targets="fused"), faults=FaultPlan(kill={0: 4.0}), record=tmp_path / "r.encrec"
    )
    t_kill = 4.0
    gs_lost = {e["target"]: e["t"] for e in run.ground.events if e["event"] == "target_lost"}
    for a in run.agents[3:]:
        ti = a._own_target()
        lost = [e["t"] for e in a.events if e["event"] == "target_lost" and e["target"] == ti]
        f = a.fuser.for_label(ti, run.t0 + 6.9)
        if f is not None and not f.lost:  # still tracked: on another recon's estimates
            assert 0 not in f.sources and f.sources, (a.name, f.sources)
            continue
        assert lost and t_kill < lost[0] <= t_kill + 1.0, (a.name, lost)  # flagged within 1 s of the kill
        assert scn.targets[ti].id in gs_lost and t_kill < gs_lost[scn.targets[ti].id] <= t_kill + 1.0
        # holding at the last estimate: the target reference stands still
        p1, v1, _ = a.m.targets[ti].state(6.0)
        p2, _, _ = a.m.targets[ti].state(6.9)
        assert np.allclose(p1, p2) and np.allclose(v1, 0)
    assert "V1" in gs_lost or all(a.fuser.for_label(0, run.t0 + 6.9) is not None for a in run.agents[3:6])


def test_heading_from_the_messages_rides_on_the_wire_and_steers_the_formations(tmp_path):
    """``perception.heading.source: message``: every reconnaissance agent's TARGET messages carry its
    onboard heading (the 190-byte form, through the validators), every hunter's fusion has it from its
    target's source and flies it (docs/swarm.md "TARGET heading")."""
    scn = load_scenario("paper-localize-track", {"duration_s": 8.0, "perception.heading.source": "message"})
    run = run_in_process(scn, options=AgentOptions(targets="auto"), record=tmp_path / "rec.encrec")
    m = compute_metrics(in_process_result(run))
    for a in run.agents:
        bad = {
            r: n for r, n in a.validator.rejections.items() if r in (Reason.OUT_OF_RANGE, Reason.WRONG_LENGTH, Reason.NON_FINITE)
        }
        assert not bad, bad
        t_end = a.t0 + 8.0 - 0.05
        if not a.m.hunter[a.i]:
            continue
        j = int(a.m.target_of[a.i])
        tr = a.fuser._labelled(j)
        assert tr is not None and any(e.h is not None for e in tr.per_source.values())
        hf = a.fuser.heading_for_label(j, t_end, scn.perception.heading.turn_accel_psd)
        assert hf is not None
        psi, _ = a.m.targets[j].heading(8.0 - 0.05)
        assert abs((psi - hf[0][0] + np.pi) % (2 * np.pi) - np.pi) < 1e-9  # the formation flies the sources' heading
    for g in m["groups"]:
        assert g["localization"]["heading_mean_deg"] < 6.0, g
