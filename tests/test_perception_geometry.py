"""Camera projection and localization (Eqs. 37–41) against an independent implementation (OpenCV)."""

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from encircle.perception.camera import CameraIntrinsics, CameraMount, camera_pose_world, project_points
from encircle.perception.localize import (
    REASON_ABOVE_HORIZON,
    REASON_OK,
    REASON_OUTSIDE_IMAGE,
    REASON_PLANE_BEHIND,
    LocalizationError,
    localize_pixel,
    localize_pixels,
    localize_pixels_nan,
)

INTR = CameraIntrinsics.from_fov(640, 480, 70.0)
DIST = (-0.12, 0.03, 8e-4, -5e-4, -0.004)
INTR_D = CameraIntrinsics(INTR.fx, INTR.fy * 1.01, 322.5, 237.0, 640, 480, dist=DIST)


def opencv_pose(pos, euler, tilt_deg, lever=(0.0, 0.0, 0.0)):
    """World→camera rvec/tvec built without the module under test."""
    R_wb = Rotation.from_euler("ZYX", [euler[2], euler[1], euler[0]]).as_matrix()
    t = np.deg2rad(tilt_deg)
    z_c = np.array([np.cos(t), 0.0, np.sin(t)])  # optical axis: forward, pitched down by T
    x_c = np.array([0.0, 1.0, 0.0])  # image right = body right
    y_c = np.cross(z_c, x_c)  # image down
    R_bc = np.column_stack([x_c, y_c, z_c])
    R_cw = (R_wb @ R_bc).T
    centre = np.asarray(pos) + R_wb @ np.asarray(lever)
    rvec, _ = cv2.Rodrigues(R_cw)
    tvec = -R_cw @ centre
    return rvec, tvec, R_cw, centre


def cv_project(points, rvec, tvec, intr):
    px, _ = cv2.projectPoints(points.reshape(-1, 1, 3), rvec, tvec, intr.K, np.asarray(intr.dist, float))
    return px.reshape(-1, 2)


def random_pose(rng):
    pos = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), -rng.uniform(3.0, 20.0)])
    euler = np.array(
        [np.deg2rad(rng.uniform(-20, 20)), np.deg2rad(rng.uniform(-20, 20)), rng.uniform(-np.pi, np.pi)]
    )
    tilt = rng.uniform(0.0, 80.0)
    return pos, euler, tilt


def visible_plane_points(rng, pos, R_cw, centre, plane_z, intr, rvec, tvec, n=4000, margin=5.0):
    """Candidate points on the plane around the quadrotor, kept if in front and inside the image."""
    r = 200.0 * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(-np.pi, np.pi, n)
    pts = np.column_stack([pos[0] + r * np.cos(a), pos[1] + r * np.sin(a), np.full(n, plane_z)])
    depth = (pts - centre) @ R_cw[2]
    pts = pts[depth > 0.5]
    px = cv_project(pts, rvec, tvec, intr)
    ok = (px[:, 0] > margin) & (px[:, 0] < intr.width - margin)
    ok &= (px[:, 1] > margin) & (px[:, 1] < intr.height - margin)
    # with distortion, points far outside the field of view fold back into the image (the polynomial is
    # not monotonic there); keep points whose ideal pinhole projection lies near the image
    pc = (pts - centre) @ R_cw.T
    xn, yn = pc[:, 0] / pc[:, 2], pc[:, 1] / pc[:, 2]
    ok &= (np.abs(xn) < 1.2 * intr.width / 2 / intr.fx) & (np.abs(yn) < 1.2 * intr.height / 2 / intr.fy)
    # keep away from grazing rays (beyond ~200 m the plane is almost edge-on)
    return pts[ok][:40], px[ok][:40]


@pytest.mark.parametrize("intr", [INTR, INTR_D], ids=["pinhole", "distorted"])
def test_project_and_localize_roundtrip_vs_opencv(intr):
    rng = np.random.default_rng(12345)
    n_checked = 0
    for _ in range(150):
        pos, euler, tilt = random_pose(rng)
        mount = CameraMount(tilt_deg=tilt)
        rvec, tvec, R_cw, centre = opencv_pose(pos, euler, tilt)
        pts, px_cv = visible_plane_points(rng, pos, R_cw, centre, 0.0, intr, rvec, tvec)
        if len(pts) == 0:
            continue
        px_mine, depth = project_points(pts, pos, euler, intr, mount)
        assert np.all(depth > 0)
        np.testing.assert_allclose(px_mine, px_cv, atol=1e-6, rtol=0)
        back = localize_pixels(px_cv, pos, euler, intr, mount, target_height_m=0.0)
        np.testing.assert_allclose(back, pts, atol=1e-6, rtol=0)
        n_checked += len(pts)
    assert n_checked > 2000


def test_target_centre_plane_lever_arm_and_ground_height():
    """Plane at ground_z − ι_ht·H_target, camera offset by a lever arm: still exact."""
    rng = np.random.default_rng(7)
    H, iota, ground_z = 1.6, 0.5, 2.0  # ground 2 m below the NED origin
    plane_z = ground_z - iota * H
    lever = (0.1, -0.05, 0.08)
    for _ in range(60):
        pos, euler, tilt = random_pose(rng)
        pos[2] += ground_z
        mount = CameraMount(tilt_deg=tilt, lever_arm_m=lever)
        rvec, tvec, R_cw, centre = opencv_pose(pos, euler, tilt, lever)
        c2, R_wc = camera_pose_world(pos, euler, mount)
        np.testing.assert_allclose(c2, centre, atol=1e-12)
        np.testing.assert_allclose(R_wc.T, R_cw, atol=1e-12)
        pts, px_cv = visible_plane_points(rng, pos, R_cw, centre, plane_z, INTR, rvec, tvec)
        if len(pts) == 0:
            continue
        back = localize_pixels(px_cv, pos, euler, INTR, mount, target_height_m=H, iota_ht=iota, ground_z_ned=ground_z)
        np.testing.assert_allclose(back, pts, atol=1e-6, rtol=0)
        # the height above ground as depth source (Eq. 40) gives the same answer when it is the true one
        back2 = localize_pixels(
            px_cv, pos, euler, INTR, mount, target_height_m=H, ground_z_ned=ground_z, height_agl_m=ground_z - pos[2]
        )
        np.testing.assert_allclose(back2, pts, atol=1e-6, rtol=0)


@settings(max_examples=60, deadline=None)
@given(
    alt=st.floats(3.0, 20.0),
    roll=st.floats(-20.0, 20.0),
    pitch=st.floats(-20.0, 20.0),
    yaw=st.floats(-180.0, 180.0),
    tilt=st.floats(20.0, 80.0),
    fu=st.floats(0.05, 0.95),
    fv=st.floats(0.55, 0.95),
)
def test_hypothesis_pixel_roundtrip(alt, roll, pitch, yaw, tilt, fu, fv):
    """Pixel → ground point → OpenCV projection gives the pixel back (lower part of image, tilt ≥ 20°)."""
    pos = np.array([3.0, -4.0, -alt])
    euler = np.deg2rad([roll, pitch, 0.0])
    euler[2] = np.deg2rad(yaw)
    mount = CameraMount(tilt_deg=tilt)
    px = np.array([[fu * INTR.width, fv * INTR.height]])
    pts, reason = localize_pixels_nan(px, pos, euler, INTR, mount)
    if reason[0] != REASON_OK:
        assert reason[0] == REASON_ABOVE_HORIZON
        return
    assert pts[0, 2] == 0.0
    rvec, tvec, _, _ = opencv_pose(pos, euler, tilt)
    np.testing.assert_allclose(cv_project(pts, rvec, tvec, INTR), px, atol=1e-6)


def test_vectorized_over_poses_matches_loop():
    rng = np.random.default_rng(3)
    N, M = 8, 5
    pos = np.column_stack([rng.uniform(-5, 5, N), rng.uniform(-5, 5, N), -rng.uniform(5, 15, N)])
    euler = np.column_stack([rng.uniform(-0.2, 0.2, N), rng.uniform(-0.2, 0.2, N), rng.uniform(-3, 3, N)])
    mount = CameraMount(tilt_deg=60.0)
    px = np.column_stack([rng.uniform(50, 590, (N, M)).ravel(), rng.uniform(250, 470, (N, M)).ravel()]).reshape(N, M, 2)
    grid = localize_pixels(px, pos[:, None, :], euler[:, None, :], INTR, mount)
    assert grid.shape == (N, M, 3)
    paired = localize_pixels(px[:, 0], pos, euler, INTR, mount)
    for i in range(N):
        one = localize_pixels(px[i], pos[i], euler[i], INTR, mount)
        np.testing.assert_allclose(grid[i], one, atol=1e-12)
        np.testing.assert_allclose(paired[i], one[0], atol=1e-12)


def test_straight_down_and_tilt_zero_axes():
    # tilt 90°: optical axis straight down; image right = east when yaw = 0, image down = south
    mount = CameraMount(tilt_deg=90.0)
    pos = np.array([0.0, 0.0, -10.0])
    np.testing.assert_allclose(localize_pixel(INTR.cx, INTR.cy, pos, np.zeros(3), INTR, mount), [0, 0, 0], atol=1e-12)
    p = localize_pixel(INTR.cx + INTR.fx * 0.1, INTR.cy, pos, np.zeros(3), INTR, mount)
    np.testing.assert_allclose(p, [0.0, 1.0, 0.0], atol=1e-12)
    p = localize_pixel(INTR.cx, INTR.cy + INTR.fy * 0.1, pos, np.zeros(3), INTR, mount)
    np.testing.assert_allclose(p, [-1.0, 0.0, 0.0], atol=1e-12)
    # tilt 0: camera z = body x, camera x = body y, camera y = body z
    np.testing.assert_allclose(CameraMount(tilt_deg=0.0).R_body_camera(), [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-15)
    # a point straight ahead at the camera's height projects to the principal point
    px, d = project_points(np.array([[5.0, 0.0, -10.0], [-5.0, 0.0, -10.0]]), pos, np.zeros(3), INTR, CameraMount(0.0))
    np.testing.assert_allclose(px[0], [INTR.cx, INTR.cy], atol=1e-12)
    assert d[0] == pytest.approx(5.0) and d[1] <= 0 and np.all(np.isnan(px[1]))


def test_from_fov_and_K():
    assert INTR.fx == pytest.approx(320.0 / np.tan(np.deg2rad(35.0)))
    assert INTR.hfov_deg == pytest.approx(70.0)
    np.testing.assert_allclose(INTR.K, [[INTR.fx, 0, 320], [0, INTR.fy, 240], [0, 0, 1]])


def test_error_pixel_outside_image_names_pixel_and_size():
    mount = CameraMount(45.0)
    with pytest.raises(LocalizationError, match=r"u=700\.000, v=100\.000.*outside the image.*640x480") as ei:
        localize_pixel(700.0, 100.0, np.array([0, 0, -10.0]), np.zeros(3), INTR, mount)
    assert isinstance(ei.value, ValueError) and ei.value.reason == REASON_OUTSIDE_IMAGE
    with pytest.raises(LocalizationError, match="outside the image"):
        localize_pixel(10.0, -0.5, np.array([0, 0, -10.0]), np.zeros(3), INTR, mount)


def test_error_ray_above_horizon():
    # tilt 10°, level flight: the top of the image looks above the horizon
    with pytest.raises(LocalizationError, match="does not point below the horizon") as ei:
        localize_pixel(320.0, 20.0, np.array([0, 0, -10.0]), np.zeros(3), INTR, CameraMount(10.0))
    assert ei.value.reason == REASON_ABOVE_HORIZON
    # same pixel with the nose pitched 30° up
    with pytest.raises(LocalizationError, match="horizon"):
        nose_up = np.array([0.0, np.deg2rad(50.0), 0.0])
        localize_pixel(320.0, 240.0, np.array([0, 0, -10.0]), nose_up, INTR, CameraMount(45.0))


def test_error_plane_behind_camera_and_nan_variant():
    mount = CameraMount(45.0)
    with pytest.raises(LocalizationError, match="behind the camera"):
        localize_pixel(320.0, 240.0, np.array([0, 0, 0.5]), np.zeros(3), INTR, mount)  # camera under ground
    px = np.array([[320.0, 240.0], [320.0, 5.0], [-3.0, 240.0], [320.0, 400.0]])
    pts, reason = localize_pixels_nan(px, np.array([0, 0, -10.0]), np.zeros(3), INTR, CameraMount(10.0))
    assert list(reason) == [REASON_OK, REASON_ABOVE_HORIZON, REASON_OUTSIDE_IMAGE, REASON_OK]
    assert np.isnan(pts[1:3]).all() and np.isfinite(pts[[0, 3]]).all()
    _, r2 = localize_pixels_nan(px[:1], np.array([0, 0, 1.0]), np.zeros(3), INTR, mount)
    assert r2[0] == REASON_PLANE_BEHIND
