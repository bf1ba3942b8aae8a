"""Box-fit localization: the ground position of a vehicle from its detection *box*, not its box centre.

Why: Eqs. 37–41 localize one pixel, the projection of the target's centre at height ``ι_ht · H``. An
image detector gives a bounding box, and seen obliquely (45° tilt) a vehicle's box spans its roof and
the side facing the camera, so the box centre is not the projection of the 3-D centre: at 16 m the
ray through the box centre meets the plane ``z = −ι_ht H`` about 0.8 m from the vehicle (towards or
away from the camera, depending on the heading), a bias no filter removes.

Model: the vehicle has its class's size ``(L, W, H)`` (the expected vehicles' — a scenario's designated
targets, :func:`class_sizes` — or :data:`NOMINAL_SIZE_LWH`, the means of the synthetic camera's ranges) and shape (:func:`vehicle_corners`:
car = body + cabin, truck = cab + cargo box, bus = box), stands on the ground plane, centred at
``(n, e)`` with heading ``ψ``. Its corners are projected with the camera model
(:func:`encircle.perception.camera.project_points`), and the axis-aligned rectangle around them,
clipped to the image like a detector's box, is compared with the detected box. ``(n, e, ψ)`` minimize
the squared differences of the four box edges (``scipy.optimize.least_squares``, started from the
centre-pixel localization and eight headings, four for the front-back symmetric bus). The result is the
horizontal position of the vehicle's centre; its height is the plane's.

Edges on the image border carry no information (the detector clips there, so does the model); a box
seen nearly from above constrains the heading weakly, but then the box centre is nearly unbiased anyway.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from encircle.perception.camera import (
    CameraIntrinsics,
    CameraMount,
    camera_pose_world,
    distort_normalized,
    project_points_from_pose,
)

# class id -> nominal (length, width, height) m: means of encircle.perception.render.random_vehicle's
# ranges (car: 70 % saloon 3.7–4.9 × 1.65–1.9 × 1.35–1.6, 30 % SUV 4.5–5.3 × 1.8–2.0 × 1.7–2.0)
NOMINAL_SIZE_LWH: dict[int, tuple[float, float, float]] = {
    0: (0.7 * 4.3 + 0.3 * 4.9, 0.7 * 1.775 + 0.3 * 1.9, 0.7 * 1.475 + 0.3 * 1.85),
    1: (8.0, 2.425, 3.15),
    2: (11.25, 2.5, 3.1),
}

_UNIT_CORNERS = np.array([[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (0.0, 1.0)])


@dataclass(frozen=True)
class BoxFit:
    position_ned: np.ndarray  # (3,) the vehicle centre's ground position, z = the ground's
    heading: float  # rad (modulo π for a bus)
    rms_px: float  # RMS of the four edge residuals at the solution
    ok: bool  # the solver converged and the fit explains the box (rms_px below the caller's bound)


def box_corners(ne: np.ndarray, heading: float, size_lwh, ground_z: float = 0.0) -> np.ndarray:
    """The 8 corners (NED) of a box of ``size_lwh`` on the plane ``z = ground_z`` (up is −z)."""
    L, W, H = size_lwh
    c, s = np.cos(heading), np.sin(heading)
    local = _UNIT_CORNERS * np.array([L, W, H])
    out = np.empty((8, 3))
    out[:, 0] = ne[0] + c * local[:, 0] - s * local[:, 1]
    out[:, 1] = ne[1] + s * local[:, 0] + c * local[:, 1]
    out[:, 2] = ground_z - local[:, 2]
    return out


def _part(ne, heading, along, length, width, z_bottom_up, height):
    """Corners of a box part: centre ``along`` m ahead of ``ne`` on the heading, bottom ``z_bottom_up`` above
    the ground plane (returned relative to ground z = 0; the caller shifts)."""
    f = np.array([np.cos(heading), np.sin(heading)])
    c = box_corners(np.asarray(ne, float) + along * f, heading, (length, width, height))
    c[:, 2] -= z_bottom_up
    return c


def vehicle_corners(ne, heading: float, size_lwh, class_id: int | None = None, ground_z: float = 0.0) -> np.ndarray:
    """Corner points (NED) of a vehicle of the class's shape, the one the synthetic camera draws and a
    fair sketch of real ones: car = body (L × W × 0.55 H) + cabin (0.5 L × 0.9 W, the upper 0.45 H,
    0.06 L behind the middle); truck = cab at the front (min(2.2, 0.3 L) long, 0.8 H high) + cargo box
    (full H); bus and unknown classes = one box. ``heading`` points at the front."""
    L, W, H = (float(x) for x in size_lwh)
    if class_id == 0:
        pts = np.vstack(
            [_part(ne, heading, 0.0, L, W, 0.0, 0.55 * H), _part(ne, heading, -0.06 * L, 0.5 * L, 0.9 * W, 0.55 * H, 0.45 * H)]
        )
    elif class_id == 1:
        cl = min(2.2, 0.3 * L)
        gl = L - cl - 0.2
        pts = np.vstack(
            [_part(ne, heading, L / 2 - cl / 2, cl, W, 0.0, 0.8 * H), _part(ne, heading, -(L / 2 - gl / 2), gl, W, 0.0, H)]
        )
    else:
        pts = box_corners(np.asarray(ne, float), heading, (L, W, H))
    pts[:, 2] += ground_z
    return pts


def projected_box(
    ne,
    heading,
    size_lwh,
    pos_ned,
    euler,
    intr: CameraIntrinsics,
    mount: CameraMount,
    ground_z: float = 0.0,
    class_id: int | None = None,
    pose=None,
) -> np.ndarray:
    """The clipped image rectangle ``(x1, y1, x2, y2)`` of the vehicle (:func:`vehicle_corners`; a plain
    box for ``class_id=None``), NaN if a corner is behind the camera. ``pose``: ``camera_pose_world(pos_ned,
    euler, mount)`` if the caller has it already."""
    centre, R_wc = camera_pose_world(pos_ned, euler, mount) if pose is None else pose
    px, depth = project_points_from_pose(vehicle_corners(ne, float(heading), size_lwh, class_id, ground_z), centre, R_wc, intr)
    if not np.all(depth > 0):
        return np.full(4, np.nan)
    x1, y1 = px.min(axis=0)
    x2, y2 = px.max(axis=0)
    return np.array(
        [np.clip(x1, 0, intr.width), np.clip(y1, 0, intr.height), np.clip(x2, 0, intr.width), np.clip(y2, 0, intr.height)]
    )


class _BoxModel:
    """:func:`projected_box` for one vehicle shape seen from one camera pose, as a function of ``(n, e, ψ)``
    alone (the box fit's residual, evaluated a few hundred times per fit): the shape's corners at the origin
    and heading 0 and the camera pose are computed once; a call rotates and shifts the corners in the
    plane (what :func:`vehicle_corners` does for any ``(n, e, ψ)``: its parts sit along the heading) and
    projects them. The same numbers as :func:`projected_box` to rounding (``tests/unit/test_boxfit.py``)."""

    def __init__(self, size_lwh, class_id, ground_z, pos_ned, euler, intr: CameraIntrinsics, mount: CameraMount):
        local = vehicle_corners(np.zeros(2), 0.0, size_lwh, class_id, ground_z)
        self.lx, self.ly = local[:, 0].copy(), local[:, 1].copy()
        self.centre, self.R_wc = camera_pose_world(pos_ned, euler, mount)
        self.intr = intr
        # the corners' camera-frame coordinates: pc = R_wcᵀ (p − c), with p = (n + c lx − s ly, e + s lx + c ly, z)
        self.z_part = (local[:, 2] - self.centre[2])[:, None] * self.R_wc[2][None, :]  # (M, 3)
        self.W, self.H = float(intr.width), float(intr.height)

    def __call__(self, n: float, e: float, heading: float) -> np.ndarray:
        c, s = np.cos(heading), np.sin(heading)
        dn = n - self.centre[0] + c * self.lx - s * self.ly
        de = e - self.centre[1] + s * self.lx + c * self.ly
        R = self.R_wc
        pc = dn[:, None] * R[0][None, :] + de[:, None] * R[1][None, :] + self.z_part
        depth = pc[:, 2]
        if not np.all(depth > 0):
            return np.full(4, np.nan)
        intr = self.intr
        xy = pc[:, :2] / depth[:, None]
        if intr.has_distortion:
            xy = distort_normalized(xy, intr.dist)
        u = intr.fx * xy[:, 0] + intr.cx
        v = intr.fy * xy[:, 1] + intr.cy
        W, H = self.W, self.H
        return np.array(
            [min(max(u.min(), 0.0), W), min(max(v.min(), 0.0), H), min(max(u.max(), 0.0), W), min(max(v.max(), 0.0), H)]
        )


def fit_box(
    box_xyxy,
    class_id: int,
    pos_ned: np.ndarray,
    euler: np.ndarray,
    intr: CameraIntrinsics,
    mount: CameraMount,
    init_ne: np.ndarray,
    size_lwh: tuple[float, float, float] | None = None,
    ground_z: float = 0.0,
    max_rms_px: float = 8.0,
) -> BoxFit:
    """Fit ``(n, e, ψ)`` of a class-sized box to a detected box (see the module docstring).

    ``init_ne``: the starting position, e.g. the centre-pixel localization. ``ok`` is False (and the
    caller should keep its centre-pixel estimate) when no start converges to an RMS edge error below
    ``max_rms_px``.
    """
    size = NOMINAL_SIZE_LWH.get(int(class_id), NOMINAL_SIZE_LWH[0]) if size_lwh is None else tuple(size_lwh)
    det = np.asarray(box_xyxy, dtype=float)
    pos_ned = np.asarray(pos_ned, float)
    euler = np.asarray(euler, float)
    big = 10.0 * (intr.width + intr.height)

    cid = int(class_id)
    box_of = _BoxModel(size, cid, ground_z, pos_ned, euler, intr, mount)  # pose and shape fixed over the fit

    def resid(x):
        r = box_of(x[0], x[1], x[2]) - det
        return np.where(np.isfinite(r), r, big)

    best = None
    x0 = np.asarray(init_ne, float)[:2]
    # cars and trucks are not symmetric front to back: headings all round (a bus is, half of these suffice)
    starts = np.arange(8) * np.pi / 4 if cid in (0, 1) else np.arange(4) * np.pi / 4
    for h0 in starts:
        try:
            sol = least_squares(
                resid, np.array([x0[0], x0[1], h0]), x_scale=np.array([1.0, 1.0, 0.5]), diff_step=1e-4, max_nfev=200
            )
        except ValueError:  # pragma: no cover - non-finite start
            continue
        if best is None or sol.cost < best.cost:
            best = sol
    if best is None:
        return BoxFit(np.array([x0[0], x0[1], ground_z]), 0.0, np.inf, False)
    rms = float(np.sqrt(2.0 * best.cost / 4.0))
    heading = float(np.mod(best.x[2], 2 * np.pi if cid in (0, 1) else np.pi))
    return BoxFit(np.array([best.x[0], best.x[1], ground_z]), heading, rms, bool(best.success and rms <= max_rms_px))


def refine_by_box_fit(
    dets,
    pts: np.ndarray,
    pos_ned,
    euler,
    intr: CameraIntrinsics,
    mount: CameraMount,
    ground_z: float = 0.0,
    border_px: float = 2.0,
    sizes: Mapping[int, tuple[float, float, float]] | None = None,
) -> np.ndarray:
    """For image detections ``dets`` (with ``box_xyxy``, ``class_id``) and their centre-pixel localizations
    ``pts (n, 3)``: replace the horizontal position by the box fit where it is trustworthy — the box is
    clear of the image border by ``border_px`` (a clipped edge says nothing), the fit explains the box, and
    it moves the point by less than half the class's length. ``sizes``: class id → ``(L, W, H)`` of the
    vehicles expected (e.g. the designated targets' class means, :func:`class_sizes`); a class not in it
    fits :data:`NOMINAL_SIZE_LWH`. Modifies ``pts`` in place; returns a boolean mask of the refined rows."""
    done = np.zeros(len(dets), dtype=bool)
    W, H = intr.width, intr.height
    for q, d in enumerate(dets):
        x1, y1, x2, y2 = d.box_xyxy
        if not np.all(np.isfinite(pts[q])) or x1 <= border_px or y1 <= border_px or x2 >= W - border_px or y2 >= H - border_px:
            continue
        size = (sizes or {}).get(int(d.class_id)) or NOMINAL_SIZE_LWH.get(int(d.class_id), NOMINAL_SIZE_LWH[0])
        f = fit_box(
            d.box_xyxy,
            d.class_id,
            pos_ned,
            euler,
            intr,
            mount,
            pts[q, :2],
            size_lwh=(float(size[0]), float(size[1]), float(size[2])),
            ground_z=ground_z,
        )
        L = size[0]
        if f.ok and np.hypot(*(f.position_ned[:2] - pts[q, :2])) < 0.5 * L:
            pts[q, :2] = f.position_ned[:2]
            done[q] = True
    return done


def class_sizes(sizes_lwh: Iterable, classes: Iterable[int]) -> dict[int, tuple[float, float, float]]:
    """Class id → the mean ``(L, W, H)`` of the given vehicles of that class (the box fit's ``sizes``: a
    scenario's designated targets; the same for every target of a class, so it carries no identity)."""
    out: dict[int, list] = {}
    for s, c in zip(sizes_lwh, classes):
        out.setdefault(int(c), []).append([float(x) for x in s])
    return {c: tuple(float(x) for x in np.mean(v, axis=0)) for c, v in out.items()}  # type: ignore[misc]
