"""The rendering camera's view: world→pixel projection with near-plane clipping, per-pixel world rays, and
the ground points a camera sees."""

from __future__ import annotations

import numpy as np

from encircle.perception.camera import (
    CameraIntrinsics,
    CameraMount,
    camera_pose_world,
    distort_normalized,
    undistort_pixels,
)

NEAR = 0.1  # m, near clipping plane in camera z


class View:
    """Camera pose + intrinsics with fast world→pixel projection and near-plane clipping."""

    def __init__(self, pos_ned, euler, intr: CameraIntrinsics, mount: CameraMount):
        self.intr = intr
        self.centre, self.R_wc = camera_pose_world(np.asarray(pos_ned, float), np.asarray(euler, float), mount)
        self.centre = np.asarray(self.centre, float).reshape(3)
        self.R_wc = np.asarray(self.R_wc, float).reshape(3, 3)

    def to_cam(self, pts: np.ndarray) -> np.ndarray:
        return (np.asarray(pts, float) - self.centre) @ self.R_wc

    def cam_to_px(self, pc: np.ndarray) -> np.ndarray:
        xy = pc[:, :2] / pc[:, 2:3]
        if self.intr.has_distortion:
            xy = distort_normalized(xy, self.intr.dist)
        return np.stack([self.intr.fx * xy[:, 0] + self.intr.cx, self.intr.fy * xy[:, 1] + self.intr.cy], axis=1)

    def project(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pc = self.to_cam(np.atleast_2d(pts))
        depth = pc[:, 2]
        px = np.full((pc.shape[0], 2), np.nan)
        ok = depth > NEAR
        if np.any(ok):
            px[ok] = self.cam_to_px(pc[ok])
        return px, depth

    def poly_px(self, poly_world: np.ndarray) -> np.ndarray | None:
        """Project a planar polygon, clipped against the near plane; ``None`` when fully behind."""
        pc = self.to_cam(poly_world)
        z = pc[:, 2]
        if np.all(z > NEAR):
            return self.cam_to_px(pc)
        if np.all(z <= NEAR):
            return None
        out = []
        k = len(pc)
        for i in range(k):
            a, b = pc[i], pc[(i + 1) % k]
            ia, ib = a[2] > NEAR, b[2] > NEAR
            if ia:
                out.append(a)
            if ia != ib:
                t = (NEAR - a[2]) / (b[2] - a[2])
                out.append(a + t * (b - a))
        if len(out) < 3:
            return None
        return self.cam_to_px(np.array(out))

    def pixel_rays(self, width: int, height: int, step: int = 1) -> np.ndarray:
        """World-frame ray directions for the pixel grid ``(h, w, 3)`` (float64). The camera-frame rays
        depend on the intrinsics only: they are computed once per camera (:func:`_camera_rays`) and turned
        by this view's rotation (the same numbers as computing them every frame)."""
        rc, shape = _camera_rays(self.intr, int(width), int(height), int(step))
        rw = rc @ self.R_wc.T
        return rw.reshape(shape)


_RAYS: dict[tuple, tuple[np.ndarray, tuple[int, int, int]]] = {}


def _camera_rays(intr: CameraIntrinsics, width: int, height: int, step: int) -> tuple[np.ndarray, tuple[int, int, int]]:
    """Camera-frame rays ``(h·w, 3)`` of the pixel grid (undistorted, z = 1), cached per intrinsics and grid."""
    key = (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height, tuple(intr.dist), width, height, step)
    hit = _RAYS.get(key)
    if hit is None:
        us = np.arange(0, width, step, dtype=float) + 0.5 * step - 0.5
        vs = np.arange(0, height, step, dtype=float) + 0.5 * step - 0.5
        uu, vv = np.meshgrid(us, vs)
        px = np.stack([uu.ravel(), vv.ravel()], axis=1)
        xy = undistort_pixels(px, intr)
        rc = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
        rc.setflags(write=False)
        if len(_RAYS) >= 8:
            _RAYS.pop(next(iter(_RAYS)))
        hit = _RAYS[key] = (rc, (len(vs), len(us), 3))
    return hit


def visible_ground_points(
    view: View, intr: CameraIntrinsics, max_range: float, rng, n: int = 400, margin: float = 0.05
) -> np.ndarray:
    """Ground points (N, 2) seen by random pixels (slightly beyond the frame), within ``max_range``."""
    u = rng.uniform(-margin, 1 + margin, n) * intr.width
    v = rng.uniform(-margin, 1 + margin, n) * intr.height
    xy = (
        undistort_pixels(np.stack([u, v], 1), intr)
        if intr.has_distortion
        else np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy], 1)
    )
    rw = np.concatenate([xy, np.ones((n, 1))], 1) @ view.R_wc.T
    ok = rw[:, 2] > 1e-3
    t = -view.centre[2] / np.where(ok, rw[:, 2], 1.0)
    g = view.centre[:2] + t[:, None] * rw[:, :2]
    rng_h = np.linalg.norm(g - view.centre[:2], axis=1)
    keep = ok & (rng_h < max_range)
    return g[keep]
