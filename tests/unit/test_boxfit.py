"""Box-fit localization (perception/boxfit.py): exact on synthetic boxes, and better than the box centre
on the synthetic camera's frames."""

import dataclasses

import numpy as np
import pytest

from encircle.perception.boxfit import _BoxModel, fit_box, projected_box
from encircle.perception.camera import CameraIntrinsics, CameraMount
from encircle.perception.localize import localize_pixels_nan

INTR = CameraIntrinsics.from_fov(640, 480, 70.0)
MOUNT = CameraMount()


def _view(rng, alt_range=(6.0, 18.0)):
    alt = rng.uniform(*alt_range)
    yaw = rng.uniform(-np.pi, np.pi)
    pos = np.array([rng.normal(0, 5), rng.normal(0, 5), -alt])
    eul = np.array([rng.normal(0, 0.03), rng.normal(0, 0.03), yaw])
    gp = pos[:2] + np.array([np.cos(yaw), np.sin(yaw)]) * alt * rng.uniform(0.8, 1.2) + rng.normal(0, 1.0, 2)
    return pos, eul, gp


def _clear_label_box(cam, pos, eul, v, noise_seed):
    """The rendered label box of vehicle ``v`` if it is labelled and clear of the image border, else None."""
    labs = [lb for lb in cam.render(pos, eul, [v], noise_seed=noise_seed).labels if lb.labelled]
    if not labs:
        return None
    box = labs[0].box_xyxy
    return None if box[0] <= 2 or box[1] <= 2 or box[2] >= 638 or box[3] >= 478 else box


def test_fit_recovers_an_exact_box():
    rng = np.random.default_rng(1)
    done = 0
    for _ in range(20):
        pos, eul, gp = _view(rng)
        size, heading = (4.4, 1.8, 1.5), rng.uniform(0, np.pi)
        box = projected_box(gp, heading, size, pos, eul, INTR, MOUNT, class_id=0)
        if not np.all(np.isfinite(box)) or box[0] <= 2 or box[1] <= 2 or box[2] >= 638 or box[3] >= 478:
            continue
        f = fit_box(box, 0, pos, eul, INTR, MOUNT, gp + rng.normal(0, 0.7, 2), size_lwh=size)
        assert f.ok and f.rms_px < 1e-3
        assert np.hypot(*(f.position_ned[:2] - gp)) < 1e-3
        done += 1
    assert done >= 10


@pytest.mark.parametrize("dist", [(), (-0.12, 0.03, 0.001, -0.0005)])
def test_the_fits_box_model_is_projected_box(dist):
    """The fit's residual model (corners rotated and shifted in the plane, the pose computed once) gives
    projected_box's rectangle for every class, with and without lens distortion, clipped boxes included."""
    intr = dataclasses.replace(INTR, dist=dist)
    rng = np.random.default_rng(4)
    for _ in range(40):
        pos, eul, gp = _view(rng)
        gp = gp + rng.normal(0, 6.0, 2)  # some boxes run off the image (clipped) or behind the camera (NaN)
        heading, cid = rng.uniform(-np.pi, np.pi), int(rng.integers(0, 3))
        size = (rng.uniform(3.5, 11.0), rng.uniform(1.6, 2.6), rng.uniform(1.3, 3.3))
        want = projected_box(gp, heading, size, pos, eul, intr, MOUNT, ground_z=0.4, class_id=cid)
        got = _BoxModel(size, cid, 0.4, pos, eul, intr, MOUNT)(gp[0], gp[1], heading)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


@pytest.mark.slow
def test_fit_beats_the_box_centre_on_rendered_frames():
    from encircle.perception.render import SyntheticCamera, random_vehicle

    cam = SyntheticCamera(INTR, MOUNT, seed=3)
    rng = np.random.default_rng(5)
    e_centre, e_fit = [], []
    for trial in range(40):
        pos, eul, gp = _view(rng)
        v = random_vehicle(rng, gp, rng.uniform(-np.pi, np.pi), target_id=0)
        box = _clear_label_box(cam, pos, eul, v, trial)
        if box is None:
            continue
        c = np.array([[(box[0] + box[2]) / 2, (box[1] + box[3]) / 2]])
        p0, _ = localize_pixels_nan(c, pos[None], eul[None], INTR, MOUNT, target_height_m=v.height, iota_ht=0.5)
        f = fit_box(box, v.class_id, pos, eul, INTR, MOUNT, p0[0, :2], size_lwh=(v.length, v.width, v.height))
        e_centre.append(np.hypot(*(p0[0, :2] - gp)))
        e_fit.append(np.hypot(*(f.position_ned[:2] - gp)))
    assert len(e_fit) >= 20
    # measured: mean 0.64 m from the box centre, 0.07 m from the fit (the class shapes of vehicle_corners)
    assert np.mean(e_fit) < 0.25 * np.mean(e_centre)


@pytest.mark.slow
def test_image_boxes_in_pixel_centre_coordinates_localize_without_range_bias():
    """Issue 14 (YOLO on r2): image boxes are in pixel-edge coordinates (the synthetic camera's labels, which
    the shipped YOLO model was trained on, and so its outputs: the image spans [0, W]), the camera model and
    the renderer in pixel-centre ones (pixel i's centre at i). Unconverted, a car seen from 16 m is
    box-fitted half a pixel too low in the image, too near the camera (measured here: mean -0.056 m along
    the line of sight, sd 0.046); converted by ``Detection.from_box(pixel_edges=True)`` (what
    ``YoloOnnxDetector`` does) the half pixel (~3.5 cm) is gone; what remains (-0.021 m) is the id buffer's
    inclusive polygon edges (the visible box a fraction of a pixel larger)."""
    from encircle.perception.detector_base import Detection
    from encircle.perception.render import SyntheticCamera, VehicleTarget

    cam = SyntheticCamera(INTR, MOUNT, seed=3)
    rng = np.random.default_rng(11)
    along_edge, along_centre = [], []
    for trial in range(24):
        yaw = rng.uniform(-np.pi, np.pi)
        pos = np.array([rng.normal(0, 3), rng.normal(0, 3), -16.0])
        eul = np.array([rng.normal(0, 0.01), rng.normal(0, 0.01), yaw])
        u = np.array([np.cos(yaw), np.sin(yaw)])
        gp = pos[:2] + u * rng.uniform(14.0, 17.0) + rng.normal(0, 1.0, 2)
        size = (4.5, 1.8, 1.5)
        v = VehicleTarget(
            (float(gp[0]), float(gp[1]), 0.0), float(rng.uniform(-np.pi, np.pi)), *size, class_id=0, colour=None, target_id=0
        )
        box = _clear_label_box(cam, pos, eul, v, trial)
        if box is None:
            continue
        for edges, out in ((False, along_edge), (True, along_centre)):
            d = Detection.from_box(0, "car", 1.0, box, pixel_edges=edges)
            c = np.array([d.center_uv])
            p0, _ = localize_pixels_nan(c, pos[None], eul[None], INTR, MOUNT, target_height_m=1.5, iota_ht=0.5)
            f = fit_box(d.box_xyxy, 0, pos, eul, INTR, MOUNT, p0[0, :2], size_lwh=size)
            assert f.ok
            los = gp - pos[:2]
            out.append(float((f.position_ned[:2] - gp) @ (los / np.linalg.norm(los))))
    assert len(along_centre) >= 16
    assert np.mean(along_edge) < -0.04  # unconverted: towards the camera
    assert 0.025 < np.mean(along_centre) - np.mean(along_edge) < 0.045  # the half pixel
    assert abs(np.mean(along_centre)) < 0.03
