"""The reconnaissance loop in the simulator: convergence without noise, filtering beats raw, Table 3 targets."""

import numpy as np
import pytest

from encircle.config.scenario import ScenarioError, load_scenario, load_scenario_dict
from encircle.experiments.metrics import compute_metrics
from encircle.sim.runner import simulate

NOISELESS = {
    "camera": {"width": 640, "height": 480, "hfov_deg": 70.0, "tilt_deg": 45.0},
    "detection": {"pixel_sigma_px": 0.0, "miss_probability": 0.0, "false_alarm_rate": 0.0},
    "pose": {"attitude_sigma_deg": [0, 0, 0], "position_sigma_h_m": 0.0, "position_sigma_v_m": 0.0, "height_sigma_m": 0.0},
}


def _one_target(profile, duration=25.0, traj=None):
    return load_scenario_dict(
        {
            "name": "loc-1",
            "seed": 4,
            "duration_s": duration,
            "vehicle": {"model": "point_mass"},
            "noise": {"position_sigma_m": [0, 0], "velocity_sigma_mps": 0},
            "perception": {"profile": profile, "filter": {"model": "cv", "accel_psd": 0.05}},
            "targets": [
                {"id": "V", "trajectory": traj or {"type": "constant_velocity", "start_m": [0, 0], "velocity_mps": [0.8, 0.3]}}
            ],
            "agents": [
                {
                    "id": "r",
                    "role": "recon",
                    "start_m": [-11.25, 0],
                    "altitude_m": 12.0,
                    "path": {"type": "follow", "target": "V"},
                },
                {"id": "a", "start_m": [-6, -2], "altitude_m": 6.0},
                {"id": "b", "start_m": [-6, 2], "altitude_m": 6.0},
            ],
            "groups": [{"id": "G", "target": "V", "agents": ["a", "b"], "topology": "ring"}],
            "phases": [{"t_start_s": 0, "formations": {"G": {"type": "arc_behind", "radius_m": 4.0, "span_deg": 90}}}],
            "log": {"animation": False, "plots": False},
        }
    )


def test_noise_off_estimate_converges_to_true_state():
    res = simulate(_one_target(NOISELESS))
    a = res.extra["perception"].arrays()
    ep, tp = a["est_pos"][:, 0], a["true_pos"][:, 0]
    assert np.isfinite(ep[-1]).all()
    assert np.linalg.norm(ep[-1] - tp[-1]) < 0.01
    np.testing.assert_allclose(a["est_vel"][-1, 0], [0.8, 0.3], atol=0.02)
    raw = a["raw"]
    late = raw[raw[:, 0] > 5]
    # without noise each localization is exact (the geometry is exact)
    assert np.hypot(late[:, 3] - late[:, 5], late[:, 4] - late[:, 6]).max() < 1e-6
    mt = compute_metrics(res)
    assert mt["encirclement_time_s"] is not None and mt["groups"][0]["mean_tracking_error_m"] < 0.05


def test_noise_on_filtered_error_below_raw():
    res = simulate(
        _one_target(
            {"camera": NOISELESS["camera"]},
            traj={"type": "smooth_random", "start_m": [0, 0], "mean_velocity_mps": [0.6, 0.2], "seed": 5},
        )
    )
    loc = compute_metrics(res)["localization"]["V"]
    assert loc["n_measurements"] > 300
    assert loc["filtered_mean_m"] < 0.7 * loc["raw_mean_m"]
    assert loc["filtered_max_m"] < loc["raw_max_m"]


def test_hunters_wait_for_a_track_and_hold():
    # target starts out of view of the recon (behind it): no track, hunters hold their start positions
    sc = _one_target(NOISELESS, duration=4.0, traj={"type": "static", "position_m": [-40.0, 0.0]})
    res = simulate(sc)
    assert np.all(np.isnan(res.extra["perception"].arrays()["est_pos"]))
    hunters = res.mission.hunter
    np.testing.assert_allclose(res.log.pos[-1, hunters, :2], res.mission.start_pos[hunters, :2], atol=0.02)


def test_validation_of_perception_fields():
    base = _one_target(NOISELESS).model_dump(mode="json")
    bad = {**base, "agents": [{**base["agents"][1], "path": {"type": "hover"}}] + base["agents"][:1] + base["agents"][2:]}
    with pytest.raises(ScenarioError, match="only reconnaissance agents"):
        load_scenario_dict(bad)
    bad2 = {**base, "agents": [{**base["agents"][0], "path": {"type": "follow", "target": "X"}}] + base["agents"][1:]}
    with pytest.raises(ScenarioError, match="unknown target"):
        load_scenario_dict(bad2)


@pytest.fixture(scope="module")
def paper_localize_track():
    """Default noise profile (640x480, 70°, 2 px, 0.3°, 2/3 cm, 5 cm height, 20 Hz, 5 % missed)."""
    scn = load_scenario("paper-localize-track")
    prof = scn.perception.profile
    assert prof.detection.pixel_sigma_px >= 2 and prof.detection.miss_probability >= 0.05
    assert min(prof.pose.attitude_sigma_deg) >= 0.3 and prof.pose.height_sigma_m >= 0.05
    return compute_metrics(simulate(scn))


@pytest.mark.slow
def test_paper_localize_track_meets_table_3_localization_targets(paper_localize_track):
    mt = paper_localize_track
    g = {x["group"]: x for x in mt["groups"]}
    assert g["G2"]["localization"]["filtered_mean_m"] <= 0.1354  # the group whose recon flies at 16 m
    for x in g.values():
        lo = x["localization"]
        assert lo["filtered_mean_m"] < lo["raw_mean_m"]
    assert mt["min_distance_m"] > 1.3 and mt["collisions"] == 0


@pytest.mark.slow
def test_paper_localize_track_meets_table_3_tracking_targets(paper_localize_track):
    # the scenario's seed (3): met since the target filter's process noise matches the cars' wander
    # (accel_psd 0.003, docs/design.md §7); not on every seed — seed 8's G1 is not encircled (README
    # "Reconnaissance distributed")
    for x in paper_localize_track["groups"]:
        assert x["mean_tracking_error_m"] is not None and x["mean_tracking_error_m"] <= 0.2960, x


@pytest.mark.slow
def test_paper_localize_track_seed_5_tracking_with_the_eta_2_gains():
    """Seed 5 (one of the seeds the hunters' η = 2 was chosen on, docs/design.md §7): every group encircled
    with a mean tracking error below the paper's best. With the former η = 1 G1 encircled only at 56.65 s
    with 0.3358 m and G2 at 33.25 s (measured 0.2451 m at 48.35 s and 3.55 s with η = 2)."""
    scn = load_scenario("paper-localize-track", {"seed": 5})
    assert scn.control.gains.eta == 2.0
    mt = compute_metrics(simulate(scn))
    for x in mt["groups"]:
        assert x["encirclement_time_s"] is not None and x["mean_tracking_error_m"] <= 0.2960, x
    g2 = next(x for x in mt["groups"] if x["group"] == "G2")
    assert g2["encirclement_time_s"] < 10.0, g2
    assert mt["collisions"] == 0


from encircle.perception.yolo_onnx import default_model_path  # noqa: E402


def _yolo_on_r2(duration_s: float, every_n: int):
    """paper-localize-track with r2 on the shipped YOLO model every ``every_n`` periods (point mass, no frames saved)."""
    over = {
        "duration_s": duration_s,
        "vehicle.model": "point_mass",
        "perception.detector": "yolo",
        "perception.yolo": {"sources": ["r2"], "every_n": every_n},
        "perception.frames_to_save": 0,
    }
    return load_scenario("paper-localize-track", over)


@pytest.fixture(scope="module")
def yolo_run():
    """The full path for group G2: the synthetic camera renders r2's frames, YOLOv5s detects, localize, filter;
    YOLO every period (20 Hz: the rate these tests' figures were measured at — until 2026-12-15 the loop
    ignored ``every_n``, so the ``every_n: 10`` this fixture asked for also ran at 20 Hz)."""
    if not default_model_path().exists():
        pytest.skip("shipped YOLOv5s model not built yet (scripts/train_detector.py)")
    res = simulate(_yolo_on_r2(8.0, every_n=1))
    return res, compute_metrics(res)


@pytest.mark.slow
def test_yolo_path_detects_and_localizes(yolo_run):
    res, mt = yolo_run
    g2 = next(g for g in mt["groups"] if g["group"] == "G2")
    raw = res.extra["perception"].arrays()["raw"]
    r2 = res.mission.ids.index("r2")
    r2_rows = raw[(raw[:, 1] == list(res.extra["perception"].recon).index(r2)) & (raw[:, 2] == 1)]
    assert len(r2_rows) >= 100  # r2's YOLOv5s detections of V2 (every period for 8 s)
    err = np.hypot(r2_rows[:, 3] - r2_rows[:, 5], r2_rows[:, 4] - r2_rows[:, 6])
    assert np.median(err) < 1.5
    assert "r2" in g2["localization"]["sources"]
    assert mt["collisions"] == 0


@pytest.mark.slow
def test_yolo_path_group_encircles(yolo_run):
    """Box-fit localization (the default for image detections) takes the box-centre bias out: on YOLOv5s
    detections from 16 m G2 is encircled and tracked (measured: filtered mean 0.14 m, mean tracking error
    0.14 m; with the box centre 0.61 m and no encirclement)."""
    res, mt = yolo_run
    g2 = next(g for g in mt["groups"] if g["group"] == "G2")
    assert res.extra["perception"].log.box_fits >= 10
    assert g2["localization"]["filtered_mean_m"] < 0.25
    assert g2["encirclement_time_s"] is not None
    assert g2["mean_tracking_error_m"] <= 0.2960  # the paper's best (Table 3)
    assert mt["collisions"] == 0


@pytest.mark.slow
def test_yolo_every_n_sets_the_simulated_detection_rate():
    """``perception.yolo.every_n`` is the YOLO source's rate in the simulator as in the distributed agent
    (``swarm/agent.py`` ``recon_step``: k a multiple of n). Before 2026-12-15 ``simulate()`` ignored it and
    ran YOLO every period, which made the in-process YOLO figure (20 Hz) look like one at the rate asked for."""
    if not default_model_path().exists():
        pytest.skip("shipped YOLOv5s model not built yet (scripts/train_detector.py)")
    scn = _yolo_on_r2(3.0, every_n=10)
    res = simulate(scn)
    pl = res.extra["perception"]
    raw = pl.arrays()["raw"]
    r2 = list(pl.recon).index(res.mission.ids.index("r2"))
    t_r2 = np.unique(raw[raw[:, 1] == r2, 0])  # the times of r2's frames with a localized detection
    T = scn.control.period_s
    assert 4 <= len(t_r2) <= 6  # 3 s at 2 Hz: periods 0, 10, ..., 50 (old: 60 frames)
    assert np.all(np.isclose(np.round(t_r2 / (10 * T)), t_r2 / (10 * T)))
    assert pl.log.box_fits <= 6 * 3  # at most 3 cars a frame
    # the camera-model sources still detect every period
    r1 = list(pl.recon).index(res.mission.ids.index("r1"))
    assert len(np.unique(raw[raw[:, 1] == r1, 0])) >= 50


def test_single_process_formation_turns_by_the_estimated_heading_only(monkeypatch):
    """Issue 14: with perception on, the law's formation behind a target turns by the heading estimated
    from the estimates (HeadingEstimator), never by the true heading; the metrics' slots keep the truth
    (true position + offsets turned by the true heading). Fails if the law is handed the true heading."""
    import encircle.sim.runner as R

    traj = {"type": "smooth_random", "start_m": [0, 0], "mean_velocity_mps": [0.6, 0], "wander_speed_mps": 0.25, "seed": 5}
    scn = _one_target(NOISELESS, duration=8.0, traj=traj).model_copy()
    rows: list = []
    refs_call, step = R.References.__call__, R.command_step

    def spy_refs(self, k, t, state, truth, p_meas):
        out = refs_call(self, k, t, state, truth, p_meas)
        rows.append([t, None if self.headings is None else float(self.headings[0][0]), float(truth.psi[0])])
        return out

    def spy_step(law, x, cap):
        rows[-1].append(x.formation.p.copy())
        return step(law, x, cap)

    monkeypatch.setattr(R.References, "__call__", spy_refs)
    monkeypatch.setattr(R, "command_step", spy_step)
    res = simulate(scn)
    h = res.mission.hunter
    used, est, true = [], [], []
    for t, psi_est, psi_true, p in rows:
        if psi_est is None or t < 2.0:
            continue
        mean = p[h, :2].mean(axis=0)  # the arc behind is symmetric: its mean points at ψ + π
        used.append(np.arctan2(mean[1], mean[0]) - np.pi)
        est.append(psi_est)
        true.append(psi_true)

    def wrap(a):
        return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi

    assert len(used) > 50
    assert np.abs(wrap(np.array(used) - np.array(est))).max() < 1e-6  # the law flies the estimated heading
    assert np.abs(wrap(np.array(used) - np.array(true))).max() > np.deg2rad(0.3)  # which is not the truth
    # the metrics' slots turn by the true heading
    k = np.nonzero(res.log.t >= 4.0)[0][0]
    off = res.log.slot[k, h, :2] - res.log.target_pos[k, 0, :2]
    mean = off.mean(axis=0)
    psi_true_k = np.arctan2(res.log.target_vel[k, 0, 1], res.log.target_vel[k, 0, 0])
    assert abs(wrap(np.arctan2(mean[1], mean[0]) - np.pi - psi_true_k)) < 1e-6
