"""Synthetic camera: renders RGB frames of ground vehicles seen from a reconnaissance quadrotor.

Pure numpy + OpenCV, CPU only, deterministic for a seed. Used (a) as a training-data generator for the
default YOLOv5s detector (YOLO-format labels + true vehicle positions per frame) and (b) by the simulator's
optional render→detect path (:func:`render_targets` / :class:`SyntheticCamera`).

How a frame is made (DESIGN.md §2 conventions: NED world, ground at ``z = 0``, OpenCV camera frame):

1. **Ground.** Every pixel's ray ``r_w = R_wc K⁻¹ [u, v, 1]`` is intersected with ``z = 0``. The ground point
   selects a procedural texture: grass / dry grass / dirt (periodic FFT noise tiles, sampled with a mip
   pyramid so distant ground does not alias), asphalt roads with dashed centre lines and edge lines,
   parking lots with stall lines. Rays above the horizon get a sky gradient; far ground fades into haze.
2. **Shadows.** Every object's silhouette cast along the sun direction onto ``z = 0``, darkened.
3. **Objects,** painter's order (far → near): vehicles (car, truck, bus) and sheds as shaded 3-D boxes (the
   8 corners projected by the camera model, visible faces only, Lambert shading, near-plane clipping),
   with glass/windshield/wheel-strip decorations; trees as shaded blobs.
4. **Camera effects:** exposure/white-balance jitter, blur, sensor noise.

Labels come from an id buffer drawn in the same order: a vehicle's box is the extent of its *visible*
pixels; vehicles less than ``min_visible`` visible (occluded / truncated) or smaller than ``min_box_px`` are
not labelled. Images are BGR ``uint8`` (OpenCV's order), like a real camera frame read by OpenCV.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from encircle.perception.camera import (
    CameraIntrinsics,
    CameraMount,
    camera_pose_world,
    distort_normalized,
    undistort_pixels,
)

__all__ = [
    "CLASS_NAMES",
    "VehicleTarget",
    "RenderedLabel",
    "RenderResult",
    "Pose",
    "WorldLayout",
    "SyntheticCamera",
    "random_vehicle",
    "sample_pose",
    "random_layout",
    "render_frame",
    "render_targets",
    "generate_dataset",
]

CLASS_NAMES: tuple[str, ...] = ("car", "truck", "bus")
_CLASS_ID = {n: i for i, n in enumerate(CLASS_NAMES)}

_NEAR = 0.1  # m, near clipping plane in camera z
_SKY_TOP = np.array([205.0, 150.0, 95.0])  # BGR
_HAZE = np.array([215.0, 205.0, 195.0])  # BGR

# BGR palettes
_CAR_COLOURS = [
    (235, 235, 235), (245, 245, 240), (25, 25, 28), (40, 40, 45), (180, 180, 185), (140, 140, 145),
    (40, 40, 190), (30, 30, 150), (160, 80, 30), (110, 50, 20), (60, 110, 40), (40, 200, 230),
    (150, 190, 210), (20, 120, 220), (90, 90, 100), (200, 200, 200),
]
_TRUCK_CAB_COLOURS = [(235, 235, 235), (40, 40, 190), (160, 80, 30), (30, 150, 230), (40, 40, 45), (60, 110, 40)]
_TRUCK_CARGO_COLOURS = [(235, 235, 235), (210, 210, 215), (170, 170, 175), (150, 90, 40), (40, 60, 170), (30, 130, 200)]
_BUS_COLOURS = [(30, 200, 240), (240, 240, 240), (40, 40, 200), (170, 100, 30), (60, 140, 40), (20, 130, 230)]
_SHED_COLOURS = [(60, 90, 130), (140, 140, 140), (210, 210, 205), (50, 70, 90), (90, 120, 150), (110, 140, 110)]
_ROOF_COLOURS = [(60, 60, 150), (80, 80, 80), (160, 160, 165), (40, 50, 70), (90, 110, 90)]
_GLASS = (60, 45, 35)


# --------------------------------------------------------------------------------------------------------
# Data types
# --------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VehicleTarget:
    """A ground vehicle. ``position_ned`` is the centre of its footprint on the ground (``z`` = ground level,
    0 for the flat world); its 3-D centre is ``position_ned − [0, 0, height/2]``. ``heading`` (rad) is the
    direction of its front, from north towards east. ``colour`` is BGR 0–255 (``None``: chosen from the
    seed)."""

    position_ned: tuple[float, float, float]
    heading: float = 0.0
    length: float = 4.5
    width: float = 1.8
    height: float = 1.5
    class_id: int = 0
    colour: tuple[int, int, int] | None = None
    target_id: int | None = None
    # Secondary colour (truck cargo box, bus roof); None: derived from the seed.
    colour2: tuple[int, int, int] | None = None

    @property
    def class_name(self) -> str:
        return CLASS_NAMES[self.class_id]

    @property
    def centre_ned(self) -> np.ndarray:
        p = np.asarray(self.position_ned, dtype=float)
        return p - np.array([0.0, 0.0, self.height / 2.0])


@dataclass(frozen=True)
class RenderedLabel:
    """Ground truth for one vehicle in a frame (labelled or not)."""

    target_index: int
    target_id: int | None
    class_id: int
    class_name: str
    box_xyxy: tuple[float, float, float, float]  # visible-pixel extent, image pixels
    centre_px: tuple[float, float]  # projection of the vehicle's 3-D centre
    visible_fraction: float
    labelled: bool  # passes the size / visibility rule → written to the YOLO label file
    position_ned: tuple[float, float, float]
    heading: float
    size_lwh: tuple[float, float, float]


@dataclass
class RenderResult:
    image: np.ndarray  # (H, W, 3) uint8, BGR
    labels: list[RenderedLabel]

    @property
    def yolo_lines(self) -> list[str]:
        """``class cx cy w h`` normalized to [0, 1], labelled vehicles only."""
        h, w = self.image.shape[:2]
        out = []
        for lb in self.labels:
            if not lb.labelled:
                continue
            x0, y0, x1, y1 = lb.box_xyxy
            out.append(
                f"{lb.class_id} {(x0 + x1) / 2 / w:.6f} {(y0 + y1) / 2 / h:.6f} {(x1 - x0) / w:.6f} {(y1 - y0) / h:.6f}"
            )
        return out


@dataclass(frozen=True)
class Pose:
    """Quadrotor pose: position NED (m), Euler (roll, pitch, yaw) rad, camera tilt (deg)."""

    pos_ned: tuple[float, float, float]
    euler: tuple[float, float, float]
    tilt_deg: float = 45.0

    @property
    def altitude(self) -> float:
        return -float(self.pos_ned[2])


@dataclass
class Road:
    p0: np.ndarray  # (2,) a point on the centre line (N, E)
    angle: float  # direction of the centre line, rad from north
    width: float
    centre_dashed: bool = True
    centre_yellow: bool = False
    edge_lines: bool = True
    lanes: int = 2

    @property
    def d(self) -> np.ndarray:
        return np.array([math.cos(self.angle), math.sin(self.angle)])

    @property
    def n(self) -> np.ndarray:
        return np.array([-math.sin(self.angle), math.cos(self.angle)])


@dataclass
class Lot:
    centre: np.ndarray  # (2,)
    angle: float
    length: float  # along the angle
    width: float
    stall: float = 2.6  # stall width along `angle`
    depth: float = 5.0  # stall depth


@dataclass
class Shed:
    centre: np.ndarray
    angle: float
    length: float
    width: float
    height: float
    colour: tuple[int, int, int]
    roof: tuple[int, int, int]


@dataclass
class Tree:
    centre: np.ndarray  # (2,)
    radius: float
    crown_height: float  # height of the crown's centre above ground
    colour: tuple[int, int, int]


@dataclass
class WorldLayout:
    """Everything static in a scene (the vehicles come separately)."""

    roads: list[Road] = field(default_factory=list)
    lots: list[Lot] = field(default_factory=list)
    sheds: list[Shed] = field(default_factory=list)
    trees: list[Tree] = field(default_factory=list)
    sun_dir: np.ndarray = field(default_factory=lambda: _sun_vector(math.radians(135.0), math.radians(50.0)))
    ambient: float = 0.45
    grass_variant: int = 0
    asphalt_variant: int = 0
    grass_tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    macro_seed_offset: tuple[float, float] = (0.0, 0.0)


def _sun_vector(azimuth: float, elevation: float) -> np.ndarray:
    """Direction the sunlight travels (NED, pointing down), from the sun's azimuth/elevation."""
    ce = math.cos(elevation)
    return -np.array([ce * math.cos(azimuth), ce * math.sin(azimuth), -math.sin(elevation)])


# --------------------------------------------------------------------------------------------------------
# Procedural textures
# --------------------------------------------------------------------------------------------------------
def _fft_noise(rng: np.random.Generator, n: int, beta: float) -> np.ndarray:
    """Periodic (tileable) 1/f^beta noise, zero mean, unit std, ``(n, n)`` float32."""
    fy = np.fft.fftfreq(n)[:, None]
    fx = np.fft.rfftfreq(n)[None, :]
    f = np.sqrt(fx * fx + fy * fy)
    f[0, 0] = 1.0
    spec = (rng.normal(size=f.shape) + 1j * rng.normal(size=f.shape)) / f**beta
    spec[0, 0] = 0.0
    img = np.fft.irfft2(spec, s=(n, n))
    img = (img - img.mean()) / (img.std() + 1e-12)
    return img.astype(np.float32)


def _pyramid(tile: np.ndarray, levels: int) -> list[np.ndarray]:
    out = [tile]
    for _ in range(levels - 1):
        t = out[-1]
        h, w = t.shape[:2]
        if h < 4:
            break
        out.append(t.reshape(h // 2, 2, w // 2, 2, -1).mean(axis=(1, 3)).astype(np.float32))
    return out


class _TextureBank:
    """Tileable ground textures (shared by all frames of one generator; built from a seed)."""

    N = 512
    GRASS_RES = 0.06  # m per texel → 30.7 m period
    ASPHALT_RES = 0.04
    MACRO_N = 256
    MACRO_RES = 1.5  # m per texel → 384 m period

    def __init__(self, seed: int, n_grass: int = 3, n_asphalt: int = 2):
        rng = np.random.default_rng(seed)
        self.grass = [_pyramid(self._grass(rng), 8) for _ in range(n_grass)]
        self.asphalt = [_pyramid(self._asphalt(rng), 8) for _ in range(n_asphalt)]
        # macro modulation: channels (brightness, dryness, dirt)
        m = np.stack([_fft_noise(rng, self.MACRO_N, 1.6) for _ in range(3)], axis=-1)
        self.macro = m

    def _grass(self, rng: np.random.Generator) -> np.ndarray:
        n = self.N
        base = np.array([55.0, 120.0, 85.0]) * rng.uniform(0.85, 1.15, 3)  # BGR green
        low = _fft_noise(rng, n, 1.2)
        mid = _fft_noise(rng, n, 0.8)
        grain = _fft_noise(rng, n, 0.2)
        dry = np.clip((_fft_noise(rng, n, 1.4) - 0.6) * 1.5, 0.0, 1.0)[..., None]
        g = base[None, None, :] * (1.0 + 0.12 * low[..., None] + 0.10 * mid[..., None] + 0.10 * grain[..., None])
        dry_col = np.array([80.0, 150.0, 165.0]) * (1.0 + 0.1 * grain[..., None])
        g = g * (1 - 0.6 * dry) + dry_col * 0.6 * dry
        return np.clip(g, 0, 255).astype(np.float32)

    def _asphalt(self, rng: np.random.Generator) -> np.ndarray:
        n = self.N
        level = rng.uniform(70, 115)
        grain = _fft_noise(rng, n, 0.1)
        low = _fft_noise(rng, n, 1.3)
        stains = np.clip((_fft_noise(rng, n, 1.5) - 1.2) * 1.0, 0, 1)
        v = level * (1.0 + 0.08 * grain + 0.07 * low - 0.25 * stains)
        tint = np.array([1.03, 1.0, 0.97])
        return np.clip(v[..., None] * tint[None, None, :], 0, 255).astype(np.float32)


def _sample_tiled(pyr: list[np.ndarray], res: float, gx: np.ndarray, gy: np.ndarray, lod: np.ndarray) -> np.ndarray:
    """Trilinear-ish sampling of a periodic tile pyramid at ground coords (m), per-pixel level of detail."""
    n = pyr[0].shape[0]
    lod = np.clip(lod, 0.0, len(pyr) - 1.0)
    out = np.zeros(gx.shape + (3,), dtype=np.float32)
    lo, hi = int(np.floor(lod.min())), int(np.ceil(lod.max()))
    # tile coordinates (texels at level 0); wrap in float64 before casting
    tx = np.mod(gy / res, n)  # column = east
    ty = np.mod(gx / res, n)  # row = north
    for lvl in range(lo, hi + 1):
        w = np.clip(1.0 - np.abs(lod - lvl), 0.0, 1.0).astype(np.float32)
        if not np.any(w > 0):
            continue
        s = 2.0**lvl
        t = pyr[lvl]
        mx = (tx / s - 0.5 + 0.5 / 1.0).astype(np.float32)
        my = (ty / s - 0.5 + 0.5 / 1.0).astype(np.float32)
        smp = cv2.remap(t, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        out += smp * w[..., None]
    return out


def _coverage(dist: np.ndarray, half_width: float, fp: np.ndarray) -> np.ndarray:
    """Anti-aliased coverage of a stripe ``|dist| < half_width`` given the pixel footprint ``fp`` (m)."""
    return np.clip((half_width - np.abs(dist)) / np.maximum(fp, 1e-3) + 0.5, 0.0, 1.0)


# --------------------------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------------------------
class _View:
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
        ok = depth > _NEAR
        if np.any(ok):
            px[ok] = self.cam_to_px(pc[ok])
        return px, depth

    def poly_px(self, poly_world: np.ndarray) -> np.ndarray | None:
        """Project a planar polygon, clipped against the near plane; ``None`` when fully behind."""
        pc = self.to_cam(poly_world)
        z = pc[:, 2]
        if np.all(z > _NEAR):
            return self.cam_to_px(pc)
        if np.all(z <= _NEAR):
            return None
        out = []
        k = len(pc)
        for i in range(k):
            a, b = pc[i], pc[(i + 1) % k]
            ia, ib = a[2] > _NEAR, b[2] > _NEAR
            if ia:
                out.append(a)
            if ia != ib:
                t = (_NEAR - a[2]) / (b[2] - a[2])
                out.append(a + t * (b - a))
        if len(out) < 3:
            return None
        return self.cam_to_px(np.array(out))

    def pixel_rays(self, width: int, height: int, step: int = 1) -> np.ndarray:
        """World-frame ray directions for the pixel grid ``(h, w, 3)`` (float64)."""
        us = np.arange(0, width, step, dtype=float) + 0.5 * step - 0.5
        vs = np.arange(0, height, step, dtype=float) + 0.5 * step - 0.5
        uu, vv = np.meshgrid(us, vs)
        px = np.stack([uu.ravel(), vv.ravel()], axis=1)
        xy = undistort_pixels(px, self.intr)
        rc = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
        rw = rc @ self.R_wc.T
        return rw.reshape(len(vs), len(us), 3)


def _rect_corners_2d(c: np.ndarray, angle: float, length: float, width: float) -> np.ndarray:
    f = np.array([math.cos(angle), math.sin(angle)])
    r = np.array([-math.sin(angle), math.cos(angle)])
    hl, hw = length / 2.0, width / 2.0
    return np.array([c + f * hl + r * hw, c + f * hl - r * hw, c - f * hl - r * hw, c - f * hl + r * hw])


def _rects_overlap(a: np.ndarray, b: np.ndarray, margin: float = 0.0) -> bool:
    """Separating-axis test for two convex quads ``(4, 2)`` (with a margin, m)."""
    for poly in (a, b):
        for i in range(4):
            e = poly[(i + 1) % 4] - poly[i]
            ax = np.array([-e[1], e[0]])
            ax /= np.linalg.norm(ax) + 1e-12
            pa, pb = a @ ax, b @ ax
            if pa.max() + margin < pb.min() or pb.max() + margin < pa.min():
                return False
    return True


def _separating_side(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> int:
    """For convex quads ``a``, ``b`` with a separating axis: +1 if point ``p`` is on a's side, −1 if on b's side,
    0 if it lies in the gap or no axis separates them."""
    for poly in (a, b):
        for i in range(4):
            e = poly[(i + 1) % 4] - poly[i]
            ax = np.array([-e[1], e[0]])
            pa, pb, pp = a @ ax, b @ ax, float(p @ ax)
            if pa.max() < pb.min():
                if pp <= pa.max():
                    return 1
                if pp >= pb.min():
                    return -1
            elif pb.max() < pa.min():
                if pp >= pa.min():
                    return 1
                if pp <= pb.max():
                    return -1
    return 0


def _painter_order(items: list, footprints: list[np.ndarray], cam: np.ndarray) -> list:
    """Order objects standing on the ground far → near. If a vertical plane separates two footprints, the
    object on the camera's side of it can never be hidden by the other (the camera is above the objects'
    tops in every pose we render), so it is drawn later; pairs without such a plane fall back to the
    distance of their reference points. Topological sort, distance as the tie-break (and cycle breaker)."""
    n = len(items)
    if n < 2:
        return items
    p = np.asarray(cam[:2], float)
    dist = np.array([it[0] for it in items])
    after = [set() for _ in range(n)]  # after[i]: objects that must be drawn after i
    for i in range(n):
        for j in range(i + 1, n):
            side = _separating_side(footprints[i], footprints[j], p)
            if side == 0:
                side = 1 if dist[i] < dist[j] else -1
            if side > 0:
                after[j].add(i)  # i is nearer → drawn after j
            else:
                after[i].add(j)
    indeg = np.zeros(n, int)
    for i in range(n):
        for j in after[i]:
            indeg[j] += 1
    done = np.zeros(n, bool)
    order = []
    for _ in range(n):
        cand = [i for i in range(n) if not done[i] and indeg[i] == 0]
        if not cand:  # cycle: take the farthest remaining
            cand = [i for i in range(n) if not done[i]]
        i = max(cand, key=lambda q: dist[q])
        done[i] = True
        order.append(items[i])
        for j in after[i]:
            indeg[j] -= 1
    return order


@dataclass
class _Face:
    corners: np.ndarray  # (4, 3): bottom-left, bottom-right, top-right, top-left (s along, t up)
    normal: np.ndarray  # (3,) outward
    colour: tuple[float, float, float]
    decorations: list[tuple[float, float, float, float, tuple[float, float, float]]] = field(default_factory=list)


def _box_faces(
    c2: np.ndarray, angle: float, length: float, width: float, z_bottom: float, height: float, colour
) -> dict[str, _Face]:
    """Faces of an oriented box; ``z_bottom`` is the NED z of its bottom (≤ 0), top at ``z_bottom − height``."""
    f = np.array([math.cos(angle), math.sin(angle), 0.0])
    r = np.array([-math.sin(angle), math.cos(angle), 0.0])
    up = np.array([0.0, 0.0, -1.0])
    c = np.array([c2[0], c2[1], z_bottom])
    hl, hw = length / 2.0, width / 2.0

    def P(a, b, h):
        return c + a * hl * f + b * hw * r + h * height * up

    faces = {
        "front": _Face(np.array([P(1, -1, 0), P(1, 1, 0), P(1, 1, 1), P(1, -1, 1)]), f, colour),
        "back": _Face(np.array([P(-1, 1, 0), P(-1, -1, 0), P(-1, -1, 1), P(-1, 1, 1)]), -f, colour),
        "right": _Face(np.array([P(1, 1, 0), P(-1, 1, 0), P(-1, 1, 1), P(1, 1, 1)]), r, colour),
        "left": _Face(np.array([P(-1, -1, 0), P(1, -1, 0), P(1, -1, 1), P(-1, -1, 1)]), -r, colour),
        # top: s from back to front, t from left to right
        "top": _Face(np.array([P(-1, -1, 1), P(1, -1, 1), P(1, 1, 1), P(-1, 1, 1)]), up, colour),
    }
    return faces


def _sub_quad(corners: np.ndarray, s0, s1, t0, t1) -> np.ndarray:
    bl, br, tr, tl = corners

    def at(s, t):
        return (1 - t) * ((1 - s) * bl + s * br) + t * ((1 - s) * tl + s * tr)

    return np.array([at(s0, t0), at(s1, t0), at(s1, t1), at(s0, t1)])


def _vehicle_parts(v: VehicleTarget, rng: np.random.Generator) -> list[dict[str, _Face]]:
    """The boxes (with decorated faces) that make up a vehicle, bottom first."""
    c2 = np.asarray(v.position_ned[:2], float)
    z0 = float(v.position_ned[2]) if len(v.position_ned) > 2 else 0.0
    L, W, H = v.length, v.width, v.height
    col = v.colour if v.colour is not None else _CAR_COLOURS[int(rng.integers(len(_CAR_COLOURS)))]
    col = tuple(float(x) for x in col)
    dark = (22.0, 22.0, 24.0)
    f = np.array([math.cos(v.heading), math.sin(v.heading)])
    parts: list[dict[str, _Face]] = []
    if v.class_id == 0:  # car: body + cabin
        hb = 0.55 * H
        body = _box_faces(c2, v.heading, L, W, z0, hb, col)
        for k in ("left", "right", "front", "back"):
            body[k].decorations.append((0.0, 1.0, 0.0, 0.3, dark))
        body["front"].decorations.append((0.25, 0.75, 0.4, 0.7, (50.0, 50.0, 55.0)))
        cab_len = 0.5 * L
        cab = _box_faces(c2 - f * 0.06 * L, v.heading, cab_len, 0.9 * W, z0 - hb, H - hb, col)
        cab["front"].decorations.append((0.05, 0.95, 0.05, 0.95, _GLASS))
        cab["back"].decorations.append((0.08, 0.92, 0.1, 0.9, _GLASS))
        cab["left"].decorations.append((0.06, 0.94, 0.1, 0.92, _GLASS))
        cab["right"].decorations.append((0.06, 0.94, 0.1, 0.92, _GLASS))
        # windshield visible on the roof edge from above
        cab["top"].decorations.append((0.88, 1.0, 0.05, 0.95, _GLASS))
        parts += [body, cab]
    elif v.class_id == 1:  # truck: cab + cargo box
        cab_col = col
        cargo_col = v.colour2 if v.colour2 is not None else _TRUCK_CARGO_COLOURS[int(rng.integers(len(_TRUCK_CARGO_COLOURS)))]
        cargo_col = tuple(float(x) for x in cargo_col)
        cl = min(2.2, 0.3 * L)
        hc = 0.8 * H
        cab = _box_faces(c2 + f * (L / 2 - cl / 2), v.heading, cl, W, z0, hc, cab_col)
        cab["front"].decorations += [(0.05, 0.95, 0.55, 0.92, _GLASS), (0.0, 1.0, 0.0, 0.22, dark)]
        cab["left"].decorations += [(0.45, 0.95, 0.55, 0.9, _GLASS), (0.0, 1.0, 0.0, 0.22, dark)]
        cab["right"].decorations += [(0.05, 0.55, 0.55, 0.9, _GLASS), (0.0, 1.0, 0.0, 0.22, dark)]
        gl = L - cl - 0.2
        cargo = _box_faces(c2 - f * (L / 2 - gl / 2), v.heading, gl, W, z0, H, cargo_col)
        for k in ("left", "right", "back"):
            cargo[k].decorations.append((0.0, 1.0, 0.0, 0.2, dark))
        parts += [cab, cargo]
    else:  # bus: one box with a window band
        roof_col = v.colour2 if v.colour2 is not None else (225.0, 225.0, 225.0)
        roof_col = tuple(float(x) for x in roof_col)
        bus = _box_faces(c2, v.heading, L, W, z0, H, col)
        bus["top"].colour = roof_col
        bus["front"].decorations += [(0.05, 0.95, 0.4, 0.93, _GLASS), (0.0, 1.0, 0.0, 0.14, dark)]
        bus["back"].decorations += [(0.1, 0.9, 0.6, 0.9, _GLASS), (0.0, 1.0, 0.0, 0.14, dark)]
        nwin = 6
        for k in ("left", "right"):
            bus[k].decorations.append((0.0, 1.0, 0.0, 0.14, dark))
            for i in range(nwin):
                s0 = 0.04 + i * 0.92 / nwin
                bus[k].decorations.append((s0 + 0.01, s0 + 0.92 / nwin - 0.01, 0.45, 0.86, _GLASS))
        parts.append(bus)
    return parts


# --------------------------------------------------------------------------------------------------------
# Renderer
# --------------------------------------------------------------------------------------------------------
class SyntheticCamera:
    """Renders frames of a :class:`WorldLayout` plus vehicles from a quadrotor pose.

    ``seed`` fixes the texture bank; layouts, vehicle colours and camera noise take their own generators,
    so the same ``(seed, layout, vehicles, pose, noise_seed)`` always gives the same image.
    """

    def __init__(
        self,
        intr: CameraIntrinsics | None = None,
        mount: CameraMount | None = None,
        seed: int = 0,
        layout: WorldLayout | None = None,
        min_box_px: float = 10.0,
        min_visible: float = 0.35,
        textures: "_TextureBank | None" = None,
    ):
        self.intr = intr or CameraIntrinsics.from_fov(640, 480, 70.0)
        self.mount = mount or CameraMount()
        self.seed = int(seed)
        self.textures = textures if textures is not None else _TextureBank(self.seed)
        self.layout = layout if layout is not None else WorldLayout()
        self.min_box_px = float(min_box_px)
        self.min_visible = float(min_visible)

    # -- ground ---------------------------------------------------------------------------------------
    def _ground(self, view: _View, layout: WorldLayout) -> np.ndarray:
        W, H = self.intr.width, self.intr.height
        rays = view.pixel_rays(W, H)
        rz = rays[..., 2]
        cz = view.centre[2]
        ground = rz > 1e-6
        t = np.where(ground, -cz / np.where(ground, rz, 1.0), 1e6)
        t = np.minimum(t, 1e5)
        gx = view.centre[0] + t * rays[..., 0]
        gy = view.centre[1] + t * rays[..., 1]
        norm = np.linalg.norm(rays, axis=-1)
        cos_inc = np.clip(rz / norm, 0.02, 1.0)
        # ground footprint of one pixel (m): along the view it stretches by 1/cos(incidence)
        fp_iso = t * norm / self.intr.fx
        fp = fp_iso / np.sqrt(cos_inc)  # compromise between the short and long axes
        tb = self.textures
        gi = layout.grass_variant % len(tb.grass)
        ai = layout.asphalt_variant % len(tb.asphalt)
        lod_g = np.log2(np.maximum(fp / tb.GRASS_RES, 1.0))
        img = _sample_tiled(tb.grass[gi], tb.GRASS_RES, gx, gy, lod_g)
        img *= np.asarray(layout.grass_tint, np.float32)[None, None, :]
        # macro modulation (brightness, dryness, dirt), bilinear from a coarse periodic map
        ox, oy = layout.macro_seed_offset
        mx = np.mod((gy + oy) / tb.MACRO_RES, tb.MACRO_N).astype(np.float32)
        my = np.mod((gx + ox) / tb.MACRO_RES, tb.MACRO_N).astype(np.float32)
        macro = cv2.remap(tb.macro, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        img *= (1.0 + 0.12 * macro[..., 0:1])
        dry = np.clip((macro[..., 1:2] - 0.7) * 1.2, 0.0, 0.7)
        img = img * (1 - dry) + np.array([85.0, 145.0, 160.0], np.float32) * dry
        dirt = np.clip((macro[..., 2:3] - 1.3) * 2.0, 0.0, 0.85)
        img = img * (1 - dirt) + np.array([75.0, 105.0, 130.0], np.float32) * dirt

        # asphalt areas: roads and lots
        need_asphalt = layout.roads or layout.lots
        if need_asphalt:
            lod_a = np.log2(np.maximum(fp / tb.ASPHALT_RES, 1.0))
            asphalt = _sample_tiled(tb.asphalt[ai], tb.ASPHALT_RES, gx, gy, lod_a)
            white = np.array([225.0, 228.0, 228.0], np.float32)
            yellow = np.array([40.0, 190.0, 225.0], np.float32)
            for road in layout.roads:
                dx, dy = gx - road.p0[0], gy - road.p0[1]
                s = dx * road.n[0] + dy * road.n[1]
                a = dx * road.d[0] + dy * road.d[1]
                cov = _coverage(s, road.width / 2.0, fp)[..., None].astype(np.float32)
                if not np.any(cov > 0):
                    continue
                surf = asphalt.copy()
                if road.edge_lines:
                    e = _coverage(np.abs(s) - (road.width / 2.0 - 0.35), 0.08, fp)[..., None]
                    surf = surf * (1 - e) + white * e
                if road.lanes >= 2:
                    mc = yellow if road.centre_yellow else white
                    offsets = [0.0] if road.lanes == 2 else [(i - (road.lanes - 1) / 2 + 0.5) * road.width / road.lanes
                                                              for i in range(road.lanes - 1)]
                    for off in offsets:
                        m = _coverage(s - off, 0.075, fp)
                        if road.centre_dashed:
                            m = m * _coverage(np.mod(a, 9.0) - 1.5, 1.5, fp)
                        m = m[..., None]
                        surf = surf * (1 - m) + mc * m
                img = img * (1 - cov) + surf * cov
            for lot in layout.lots:
                d = np.array([math.cos(lot.angle), math.sin(lot.angle)])
                n = np.array([-d[1], d[0]])
                dx, dy = gx - lot.centre[0], gy - lot.centre[1]
                a = dx * d[0] + dy * d[1]
                s = dx * n[0] + dy * n[1]
                cov = (_coverage(a, lot.length / 2, fp) * _coverage(s, lot.width / 2, fp))[..., None]
                if not np.any(cov > 0):
                    continue
                surf = asphalt.copy()
                # stall separators: lines across s within the two stall rows at the lot's sides
                row = np.abs(np.abs(s) - (lot.width / 2 - lot.depth / 2))
                in_row = _coverage(row, lot.depth / 2, fp)
                sep = _coverage(np.mod(a + lot.length / 2, lot.stall) - lot.stall / 2, lot.stall / 2 - 0.07, fp)
                m = (in_row * (1 - sep))[..., None]
                surf = surf * (1 - m) + white * m
                img = img * (1 - cov) + surf * cov

        # far-ground haze and sky
        haze = (1.0 - np.exp(-t / 350.0))[..., None].astype(np.float32)
        img = img * (1 - haze) + _HAZE.astype(np.float32) * haze
        if not np.all(ground):
            elev = np.clip(-rz / norm, 0.0, 1.0)[..., None]
            sky = _HAZE * (1 - np.sqrt(elev)) + _SKY_TOP * np.sqrt(elev)
            img = np.where(ground[..., None], img, sky.astype(np.float32))
        return img

    # -- objects -------------------------------------------------------------------------------------
    def _shade(self, colour, normal, layout: WorldLayout) -> tuple[float, float, float]:
        lam = max(0.0, float(-np.dot(normal, layout.sun_dir)))
        k = layout.ambient + (1.0 - layout.ambient) * lam
        return tuple(float(min(255.0, c * k)) for c in colour)

    def _shadow_mask(self, view: _View, layout: WorldLayout, vehicles: Sequence[VehicleTarget]) -> np.ndarray:
        W, H = self.intr.width, self.intr.height
        mask = np.zeros((H, W), np.uint8)
        s = layout.sun_dir
        if s[2] <= 1e-3:
            return mask.astype(np.float32)

        def cast(pts3):
            pts3 = np.asarray(pts3, float)
            k = -pts3[:, 2] / s[2]
            g = pts3 + k[:, None] * s
            g[:, 2] = 0.0
            return g

        def fill_hull(ground_pts):
            hull = cv2.convexHull(ground_pts[:, :2].astype(np.float32)).reshape(-1, 2)
            poly = np.concatenate([hull, np.zeros((len(hull), 1))], axis=1)
            px = view.poly_px(poly)
            if px is not None:
                cv2.fillPoly(mask, [np.round(px * 16).astype(np.int32)], 255, cv2.LINE_AA, shift=4)

        boxes = []
        for v in vehicles:
            c = np.asarray(v.position_ned[:2], float)
            boxes.append((c, v.heading, v.length, v.width, v.height))
        for sh in layout.sheds:
            boxes.append((sh.centre, sh.angle, sh.length, sh.width, sh.height))
        for c, ang, l, w, h in boxes:
            q = _rect_corners_2d(np.asarray(c, float), ang, l, w)
            pts = np.concatenate([np.c_[q, np.zeros(4)], np.c_[q, -h * np.ones(4)]], axis=0)
            fill_hull(cast(pts))
        for tr in layout.trees:
            th = np.linspace(0, 2 * np.pi, 16, endpoint=False)
            # crown silhouette seen from the sun: circle ⟂ to s
            a = np.cross(s, [0.0, 0.0, 1.0])
            a /= np.linalg.norm(a) + 1e-12
            b = np.cross(s, a)
            cc = np.array([tr.centre[0], tr.centre[1], -tr.crown_height])
            pts = cc + tr.radius * (np.cos(th)[:, None] * a + np.sin(th)[:, None] * b)
            fill_hull(cast(pts))
        mask = cv2.GaussianBlur(mask, (0, 0), 1.0)
        return mask.astype(np.float32) / 255.0

    def _draw_poly(self, img, idbuf, px, colour, idv):
        pts = np.round(px * 16).astype(np.int32)
        cv2.fillPoly(img, [pts], colour, cv2.LINE_AA, shift=4)
        if idbuf is not None:
            cv2.fillPoly(idbuf, [pts], int(idv), cv2.LINE_8, shift=4)

    def _draw_faces(self, img, idbuf, view: _View, faces: dict[str, _Face], layout, idv):
        for face in faces.values():
            ctr = face.corners.mean(axis=0)
            if np.dot(face.normal, ctr - view.centre) >= 0:
                continue  # back face
            px = view.poly_px(face.corners)
            if px is None:
                continue
            self._draw_poly(img, idbuf, px, self._shade(face.colour, face.normal, layout), idv)
            for s0, s1, t0, t1, dcol in face.decorations:
                q = _sub_quad(face.corners, s0, s1, t0, t1)
                qp = view.poly_px(q)
                if qp is not None:
                    self._draw_poly(img, None, qp, self._shade(dcol, face.normal, layout), idv)

    def _draw_tree(self, img, idbuf, view: _View, tr: Tree, layout: WorldLayout, idv):
        base = np.array([tr.centre[0], tr.centre[1], 0.0])
        top = np.array([tr.centre[0], tr.centre[1], -tr.crown_height])
        px, depth = view.project(np.array([base, top]))
        if depth[1] <= _NEAR or np.any(np.isnan(px[1])):
            return
        r_px = self.intr.fx * tr.radius / depth[1]
        if not np.isnan(px[0, 0]):
            trunk_w = max(1, int(round(self.intr.fx * 0.15 / max(depth[0], _NEAR))))
            cv2.line(img, tuple(np.round(px[0] * 16).astype(int)), tuple(np.round(px[1] * 16).astype(int)),
                     (30, 50, 70), trunk_w, cv2.LINE_AA, shift=4)
        col = np.asarray(tr.colour, float)
        k_dark = layout.ambient
        c = tuple(np.round(px[1] * 16).astype(int))
        cv2.circle(img, c, int(round(r_px * 16)), tuple(float(x) for x in col * (k_dark + 0.15)), -1, cv2.LINE_AA, shift=4)
        if idbuf is not None:
            cv2.circle(idbuf, c, int(round(r_px * 16)), int(idv), -1, cv2.LINE_8, shift=4)
        # lit lobes towards the sun
        sp = view.project(np.atleast_2d(top - 0.45 * tr.radius * layout.sun_dir))[0][0]
        if not np.any(np.isnan(sp)):
            rng = np.random.default_rng(int(abs(tr.centre[0] * 1000 + tr.centre[1] * 7)) % (2**32))
            for _ in range(5):
                off = rng.normal(0, 0.25, 2) * r_px
                cc = tuple(np.round((sp + off) * 16).astype(int))
                rr = int(round(r_px * rng.uniform(0.3, 0.55) * 16))
                shade = col * rng.uniform(0.8, 1.05)
                cv2.circle(img, cc, rr, tuple(float(x) for x in np.clip(shade, 0, 255)), -1, cv2.LINE_AA, shift=4)

    # -- public -----------------------------------------------------------------------------------------
    def render(
        self,
        pos_ned: Sequence[float],
        euler: Sequence[float],
        vehicles: Sequence[VehicleTarget] = (),
        layout: WorldLayout | None = None,
        noise_seed: int | None = 0,
        effects: dict | None = None,
    ) -> RenderResult:
        """Render one frame. ``noise_seed=None`` disables camera effects (exposure, blur, noise)."""
        layout = layout if layout is not None else self.layout
        view = _View(pos_ned, euler, self.intr, self.mount)
        W, H = self.intr.width, self.intr.height
        img = self._ground(view, layout)
        shadow = self._shadow_mask(view, layout, vehicles)
        img *= (1.0 - 0.5 * shadow)[..., None]
        img = np.clip(img, 0, 255).astype(np.uint8)
        img = np.ascontiguousarray(img)
        idbuf = np.zeros((H, W), np.uint16)

        # painter's order: objects sorted by distance of their reference point (far first)
        items = []
        for i, v in enumerate(vehicles):
            p = np.asarray(v.position_ned, float)
            ref = np.array([p[0], p[1], p[2] - v.height / 2.0])
            items.append((float(np.linalg.norm(ref - view.centre)), "v", i))
        for j, sh in enumerate(layout.sheds):
            ref = np.array([sh.centre[0], sh.centre[1], -sh.height / 2.0])
            items.append((float(np.linalg.norm(ref - view.centre)), "s", j))
        for j, tr in enumerate(layout.trees):
            ref = np.array([tr.centre[0], tr.centre[1], -tr.crown_height])
            items.append((float(np.linalg.norm(ref - view.centre)), "t", j))
        items = _painter_order(items, self._footprints(vehicles, layout, items), view.centre)
        occluder_id = 65535
        parts_cache: dict[int, list[dict[str, _Face]]] = {}
        for _, kind, k in items:
            if kind == "v":
                parts = _vehicle_parts(vehicles[k], np.random.default_rng([self.seed, k]))
                parts_cache[k] = parts
                for faces in parts:
                    self._draw_faces(img, idbuf, view, faces, layout, k + 1)
            elif kind == "s":
                sh = layout.sheds[k]
                faces = _box_faces(sh.centre, sh.angle, sh.length, sh.width, 0.0, sh.height, sh.colour)
                faces["top"].colour = sh.roof
                faces["front"].decorations.append((0.35, 0.65, 0.0, 0.75, (40.0, 50.0, 60.0)))
                self._draw_faces(img, idbuf, view, faces, layout, occluder_id)
            else:
                self._draw_tree(img, idbuf, view, layout.trees[k], layout, occluder_id)

        labels = self._labels(view, vehicles, parts_cache, idbuf)
        if noise_seed is not None:
            img = _camera_effects(img, np.random.default_rng(noise_seed), **(effects or {}))
        return RenderResult(image=img, labels=labels)

    @staticmethod
    def _footprints(vehicles, layout: WorldLayout, items) -> list[np.ndarray]:
        out = []
        for _, kind, k in items:
            if kind == "v":
                v = vehicles[k]
                out.append(_rect_corners_2d(np.asarray(v.position_ned[:2], float), v.heading, v.length, v.width))
            elif kind == "s":
                sh = layout.sheds[k]
                out.append(_rect_corners_2d(np.asarray(sh.centre, float), sh.angle, sh.length, sh.width))
            else:
                tr = layout.trees[k]
                out.append(_rect_corners_2d(np.asarray(tr.centre, float), 0.0, 2 * tr.radius, 2 * tr.radius))
        return out

    def _labels(self, view: _View, vehicles, parts_cache, idbuf) -> list[RenderedLabel]:
        W, H = self.intr.width, self.intr.height
        out = []
        for i, v in enumerate(vehicles):
            ctr_px, ctr_depth = view.project(np.atleast_2d(v.centre_ned))
            ctr = (float(ctr_px[0, 0]), float(ctr_px[0, 1]))
            # full (unclipped, unoccluded) silhouette area from the projected corners
            allpx = []
            for faces in parts_cache.get(i, []):
                for face in faces.values():
                    px = view.poly_px(face.corners)
                    if px is not None:
                        allpx.append(px)
            box = (float("nan"),) * 4
            vis = 0.0
            if allpx:
                pts = np.concatenate(allpx, axis=0)
                hull = cv2.convexHull(pts.astype(np.float32))
                full_area = float(cv2.contourArea(hull))
                x0 = int(max(0, math.floor(pts[:, 0].min())))
                y0 = int(max(0, math.floor(pts[:, 1].min())))
                x1 = int(min(W, math.ceil(pts[:, 0].max()) + 1))
                y1 = int(min(H, math.ceil(pts[:, 1].max()) + 1))
                if x1 > x0 and y1 > y0 and full_area > 0:
                    crop = idbuf[y0:y1, x0:x1] == (i + 1)
                    n_vis = int(crop.sum())
                    vis = min(1.0, n_vis / full_area)
                    if n_vis > 0:
                        rows = np.flatnonzero(crop.any(axis=1))
                        cols = np.flatnonzero(crop.any(axis=0))
                        box = (float(x0 + cols[0]), float(y0 + rows[0]), float(x0 + cols[-1] + 1), float(y0 + rows[-1] + 1))
            bw, bh = box[2] - box[0], box[3] - box[1]
            labelled = bool(
                np.isfinite(bw) and bw >= self.min_box_px and bh >= self.min_box_px and vis >= self.min_visible
            )
            out.append(
                RenderedLabel(
                    target_index=i,
                    target_id=v.target_id,
                    class_id=v.class_id,
                    class_name=v.class_name,
                    box_xyxy=box,
                    centre_px=ctr,
                    visible_fraction=float(vis),
                    labelled=labelled,
                    position_ned=tuple(float(x) for x in v.position_ned),
                    heading=float(v.heading),
                    size_lwh=(float(v.length), float(v.width), float(v.height)),
                )
            )
        return out


def _camera_effects(img: np.ndarray, rng: np.random.Generator, strength: float = 1.0) -> np.ndarray:
    f = img.astype(np.float32)
    gain = rng.uniform(0.8, 1.2) ** strength
    wb = rng.uniform(0.93, 1.07, 3) ** strength
    f = f * gain * wb[None, None, :]
    gamma = rng.uniform(0.85, 1.15) ** strength
    f = 255.0 * np.power(np.clip(f / 255.0, 0, 1), gamma)
    if rng.random() < 0.5:
        f = cv2.GaussianBlur(f, (0, 0), rng.uniform(0.4, 1.0))
    if rng.random() < 0.1:  # a little motion blur
        k = int(rng.integers(3, 6))
        ker = np.zeros((k, k), np.float32)
        ker[k // 2, :] = 1.0 / k
        M = cv2.getRotationMatrix2D((k / 2 - 0.5, k / 2 - 0.5), float(rng.uniform(0, 180)), 1.0)
        ker = cv2.warpAffine(ker, M, (k, k))
        ker /= ker.sum() + 1e-9
        f = cv2.filter2D(f, -1, ker)
    sigma = rng.uniform(1.0, 5.0) * strength
    f = f + rng.normal(0.0, sigma, f.shape).astype(np.float32)
    return np.clip(f, 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------------------------------------
# Random scenes (training data)
# --------------------------------------------------------------------------------------------------------
def random_vehicle(rng: np.random.Generator, position_ned, heading: float, class_id: int | None = None,
                   target_id: int | None = None) -> VehicleTarget:
    """A vehicle with class, size and colours drawn from realistic ranges."""
    if class_id is None:
        class_id = int(rng.choice(3, p=[0.5, 0.25, 0.25]))
    if class_id == 0:
        if rng.random() < 0.3:  # SUV / van
            L, W, H = rng.uniform(4.5, 5.3), rng.uniform(1.8, 2.0), rng.uniform(1.7, 2.0)
        else:
            L, W, H = rng.uniform(3.7, 4.9), rng.uniform(1.65, 1.9), rng.uniform(1.35, 1.6)
        col = _CAR_COLOURS[int(rng.integers(len(_CAR_COLOURS)))]
        col2 = None
    elif class_id == 1:
        L, W, H = rng.uniform(6.0, 10.0), rng.uniform(2.3, 2.55), rng.uniform(2.7, 3.6)
        col = _TRUCK_CAB_COLOURS[int(rng.integers(len(_TRUCK_CAB_COLOURS)))]
        col2 = _TRUCK_CARGO_COLOURS[int(rng.integers(len(_TRUCK_CARGO_COLOURS)))]
    else:
        L, W, H = rng.uniform(10.0, 12.5), rng.uniform(2.45, 2.55), rng.uniform(2.9, 3.3)
        col = _BUS_COLOURS[int(rng.integers(len(_BUS_COLOURS)))]
        col2 = (225, 225, 225) if rng.random() < 0.7 else col
    jitter = rng.uniform(0.9, 1.1, 3)
    col = tuple(int(np.clip(c * j, 0, 255)) for c, j in zip(col, jitter))
    p = np.asarray(position_ned, float)
    if p.size == 2:
        p = np.array([p[0], p[1], 0.0])
    return VehicleTarget(tuple(float(x) for x in p), float(heading), float(L), float(W), float(H), int(class_id),
                         col, target_id, None if col2 is None else tuple(int(c) for c in col2))


def sample_pose(
    rng: np.random.Generator,
    altitude_range=(5.0, 16.0),
    high_altitude_range=(16.0, 20.0),
    p_high: float = 0.15,
    tilt_range_deg=(30.0, 60.0),
    max_roll_pitch_deg: float = 10.0,
) -> Pose:
    """A reconnaissance pose: altitude (mostly ``altitude_range``, sometimes ``high_altitude_range``), any
    yaw, roll/pitch up to ±``max_roll_pitch_deg``, camera tilt in ``tilt_range_deg``."""
    alt = rng.uniform(*high_altitude_range) if rng.random() < p_high else rng.uniform(*altitude_range)
    tilt = rng.uniform(*tilt_range_deg) if rng.random() < 0.7 else float(np.clip(rng.normal(45.0, 2.0), *tilt_range_deg))
    rp = np.deg2rad(max_roll_pitch_deg)
    euler = (rng.uniform(-rp, rp), rng.uniform(-rp, rp), rng.uniform(-np.pi, np.pi))
    xy = rng.uniform(-500, 500, 2)
    return Pose((float(xy[0]), float(xy[1]), -float(alt)), tuple(float(e) for e in euler), float(tilt))


def _visible_ground_points(view: _View, intr: CameraIntrinsics, max_range: float, rng, n: int = 400,
                           margin: float = 0.05) -> np.ndarray:
    """Ground points (N, 2) seen by random pixels (slightly beyond the frame), within ``max_range``."""
    u = rng.uniform(-margin, 1 + margin, n) * intr.width
    v = rng.uniform(-margin, 1 + margin, n) * intr.height
    xy = undistort_pixels(np.stack([u, v], 1), intr) if intr.has_distortion else np.stack(
        [(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy], 1)
    rw = np.concatenate([xy, np.ones((n, 1))], 1) @ view.R_wc.T
    ok = rw[:, 2] > 1e-3
    t = -view.centre[2] / np.where(ok, rw[:, 2], 1.0)
    g = view.centre[:2] + t[:, None] * rw[:, :2]
    rng_h = np.linalg.norm(g - view.centre[:2], axis=1)
    keep = ok & (rng_h < max_range)
    return g[keep]


def random_layout(
    rng: np.random.Generator,
    pose: Pose,
    intr: CameraIntrinsics,
    n_vehicles: tuple[int, int] = (0, 12),
    max_range: float = 70.0,
) -> tuple[WorldLayout, list[VehicleTarget]]:
    """A random scene around what the camera of ``pose`` sees: roads, lots, sheds, trees, and vehicles (on
    roads, in lots, on grass), without overlaps."""
    mount = CameraMount(tilt_deg=pose.tilt_deg)
    view = _View(pose.pos_ned, pose.euler, intr, mount)
    pts = _visible_ground_points(view, intr, max_range, rng)
    if len(pts) < 5:
        pts = np.array(pose.pos_ned[:2])[None, :] + rng.uniform(-20, 20, (50, 2))
    lay = WorldLayout(
        sun_dir=_sun_vector(rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(25, 75))),
        ambient=float(rng.uniform(0.35, 0.6)),
        grass_variant=int(rng.integers(100)),
        asphalt_variant=int(rng.integers(100)),
        grass_tint=tuple(float(x) for x in rng.uniform(0.85, 1.15, 3)),
        macro_seed_offset=tuple(float(x) for x in rng.uniform(0, 384, 2)),
    )

    def pick():
        return pts[int(rng.integers(len(pts)))].copy()

    n_roads = int(rng.choice([0, 1, 1, 1, 2, 2, 3]))
    base_ang = rng.uniform(0, np.pi)
    for i in range(n_roads):
        lanes = int(rng.choice([2, 2, 2, 3, 4]))
        width = lanes * rng.uniform(3.0, 3.7) + rng.uniform(0.4, 1.2)
        ang = base_ang + (np.pi / 2 if i == 1 else rng.uniform(0, np.pi) if i > 1 else 0.0)
        lay.roads.append(Road(pick(), float(ang), float(width), bool(rng.random() < 0.8), bool(rng.random() < 0.25),
                              bool(rng.random() < 0.7), lanes))
    if rng.random() < 0.3:
        lay.lots.append(Lot(pick(), float(rng.uniform(0, np.pi)), float(rng.uniform(20, 45)),
                            float(rng.uniform(14, 24)), float(rng.uniform(2.4, 2.8)), 5.0))

    footprints: list[np.ndarray] = []

    def on_road(p, margin=1.0):
        for r in lay.roads:
            if abs(np.dot(p - r.p0, r.n)) < r.width / 2 + margin:
                return True
        for lt in lay.lots:
            d = np.array([math.cos(lt.angle), math.sin(lt.angle)])
            n = np.array([-d[1], d[0]])
            q = p - lt.centre
            if abs(q @ d) < lt.length / 2 + margin and abs(q @ n) < lt.width / 2 + margin:
                return True
        return False

    def free(q, margin=0.3):
        return all(not _rects_overlap(q, f, margin) for f in footprints)

    # clutter first (vehicles avoid it)
    for _ in range(int(rng.integers(0, 4))):
        for _try in range(10):
            c = pick()
            L, Wd = rng.uniform(2.5, 7.0), rng.uniform(2.0, 5.0)
            if on_road(c, margin=max(L, Wd) / 2 + 0.5):
                continue
            sh_h = float(rng.uniform(2.0, min(3.6, pose.altitude - 1.0)))
            ang = float(rng.uniform(0, np.pi))
            q = _rect_corners_2d(c, ang, L, Wd)
            if not free(q):
                continue
            footprints.append(q)
            lay.sheds.append(Shed(c, ang, float(L), float(Wd), sh_h,
                                  _SHED_COLOURS[int(rng.integers(len(_SHED_COLOURS)))],
                                  _ROOF_COLOURS[int(rng.integers(len(_ROOF_COLOURS)))]))
            break
    for _ in range(int(rng.integers(0, 10))):
        for _try in range(10):
            c = pick()
            bush = rng.random() < 0.35
            R = rng.uniform(0.5, 1.2) if bush else rng.uniform(1.2, 3.2)
            hc = R * rng.uniform(0.8, 1.0) if bush else R + rng.uniform(1.0, 4.0)
            if hc + R > pose.altitude - 1.0:  # the camera flies above every object
                continue
            if on_road(c, margin=R + 0.3):
                continue
            q = _rect_corners_2d(c, 0.0, 2 * R * 0.6, 2 * R * 0.6)
            if not free(q):
                continue
            footprints.append(q)
            g = rng.uniform(0.7, 1.2)
            lay.trees.append(Tree(c, float(R), float(hc), (float(40 * g), float(105 * g), float(60 * g))))
            break

    vehicles: list[VehicleTarget] = []
    n_v = int(rng.integers(n_vehicles[0], n_vehicles[1] + 1))
    for _ in range(n_v):
        for _try in range(15):
            mode = rng.random()
            cls = int(rng.choice(3, p=[0.5, 0.25, 0.25]))
            if lay.roads and mode < 0.6:
                r = lay.roads[int(rng.integers(len(lay.roads)))]
                p = pick()
                a = float(np.dot(p - r.p0, r.d))
                lane = int(rng.integers(r.lanes))
                lw = r.width / r.lanes
                s = (lane - (r.lanes - 1) / 2) * lw + rng.normal(0, 0.2)
                c = r.p0 + a * r.d + s * r.n
                forward = s > 0 if r.lanes > 1 else rng.random() < 0.5
                heading = r.angle + (0.0 if forward else np.pi) + rng.normal(0, 0.03)
            elif lay.lots and mode < 0.8:
                lt = lay.lots[0]
                d = np.array([math.cos(lt.angle), math.sin(lt.angle)])
                n = np.array([-d[1], d[0]])
                k = int(rng.integers(int(lt.length // lt.stall)))
                a = -lt.length / 2 + (k + 0.5) * lt.stall
                side = 1 if rng.random() < 0.5 else -1
                c = lt.centre + a * d + side * (lt.width / 2 - lt.depth / 2) * n
                heading = lt.angle + side * np.pi / 2 + (np.pi if rng.random() < 0.5 else 0.0) + rng.normal(0, 0.05)
                if cls != 0 and rng.random() < 0.7:
                    cls = 0
            else:
                c = pick()
                heading = rng.uniform(-np.pi, np.pi)
            v = random_vehicle(rng, (c[0], c[1], 0.0), float(heading), cls, target_id=len(vehicles))
            q = _rect_corners_2d(c, v.heading, v.length, v.width)
            if not free(q, 0.4):
                continue
            footprints.append(q)
            vehicles.append(v)
            break
    return lay, vehicles


# --------------------------------------------------------------------------------------------------------
# One-call API
# --------------------------------------------------------------------------------------------------------
_CAMERA_CACHE: dict[tuple, SyntheticCamera] = {}


def _camera(intr: CameraIntrinsics, mount: CameraMount, seed: int) -> SyntheticCamera:
    key = (intr, mount, seed)
    cam = _CAMERA_CACHE.get(key)
    if cam is None:
        if len(_CAMERA_CACHE) > 16:
            _CAMERA_CACHE.clear()
        cam = SyntheticCamera(intr, mount, seed)
        _CAMERA_CACHE[key] = cam
    return cam


def render_frame(
    pose: Pose,
    vehicles: Sequence[VehicleTarget],
    layout: WorldLayout | None = None,
    intr: CameraIntrinsics | None = None,
    seed: int = 0,
    noise_seed: int | None = 0,
) -> RenderResult:
    """Render ``vehicles`` (and ``layout``) seen from ``pose`` (camera tilt from ``pose.tilt_deg``)."""
    intr = intr or CameraIntrinsics.from_fov(640, 480, 70.0)
    cam = _camera(intr, CameraMount(tilt_deg=pose.tilt_deg), seed)
    return cam.render(pose.pos_ned, pose.euler, vehicles, layout=layout or WorldLayout(), noise_seed=noise_seed)


def render_targets(
    positions_ned: np.ndarray,
    headings: np.ndarray,
    sizes_lwh: np.ndarray,
    pos_ned: Sequence[float],
    euler: Sequence[float],
    intr: CameraIntrinsics | None = None,
    mount: CameraMount | None = None,
    class_ids: Sequence[int] | None = None,
    target_ids: Sequence[int] | None = None,
    colours: Sequence[tuple[int, int, int]] | None = None,
    layout: WorldLayout | None = None,
    seed: int = 0,
    noise_seed: int | None = 0,
) -> RenderResult:
    """Render a frame of given true targets, for the simulator's render→detect path.

    ``positions_ned (N, 2|3)``: footprint centres on the ground (z = ground level, default 0);
    ``headings (N,)`` rad; ``sizes_lwh (N, 3)`` m. ``class_ids`` default: inferred from the length
    (< 5.5 m car, < 10 m truck, else bus). Returns the image (BGR) and per-target ground truth (box, projected
    centre, visibility), indexed like the inputs.
    """
    P = np.atleast_2d(np.asarray(positions_ned, float))
    if P.shape[1] == 2:
        P = np.concatenate([P, np.zeros((len(P), 1))], axis=1)
    hd = np.broadcast_to(np.asarray(headings, float), (len(P),))
    S = np.broadcast_to(np.atleast_2d(np.asarray(sizes_lwh, float)), (len(P), 3))
    vehicles = []
    for i in range(len(P)):
        L = S[i, 0]
        cid = int(class_ids[i]) if class_ids is not None else (0 if L < 5.5 else 1 if L < 10.0 else 2)
        col = tuple(colours[i]) if colours is not None else _CAR_COLOURS[(i * 5 + 3) % len(_CAR_COLOURS)] if cid == 0 else (
            _TRUCK_CAB_COLOURS[i % len(_TRUCK_CAB_COLOURS)] if cid == 1 else _BUS_COLOURS[i % len(_BUS_COLOURS)])
        tid = int(target_ids[i]) if target_ids is not None else i
        vehicles.append(VehicleTarget(tuple(P[i]), float(hd[i]), float(S[i, 0]), float(S[i, 1]), float(S[i, 2]), cid,
                                      col, tid))
    intr = intr or CameraIntrinsics.from_fov(640, 480, 70.0)
    cam = _camera(intr, mount or CameraMount(), seed)
    return cam.render(pos_ned, euler, vehicles, layout=layout or cam.layout, noise_seed=noise_seed)


# --------------------------------------------------------------------------------------------------------
# Dataset generator
# --------------------------------------------------------------------------------------------------------
def _render_split(out_dir: Path, split: str, n: int, seed: int, sizes, hfov_deg, pose_kw, progress, task,
                  jpeg_quality=(75, 95)) -> int:
    img_dir = out_dir / "images" / split
    lab_dir = out_dir / "labels" / split
    tru_dir = out_dir / "truth" / split
    for d in (img_dir, lab_dir, tru_dir):
        d.mkdir(parents=True, exist_ok=True)
    ss = np.random.SeedSequence([int(seed), {"train": 1, "val": 2, "test": 3}.get(split, 9)])
    bank = _TextureBank(int(seed))
    n_labels = 0
    rows = []
    for k in range(n):
        rng = np.random.default_rng(ss.spawn(1)[0])
        w, h = sizes[int(rng.integers(len(sizes)))]
        intr = CameraIntrinsics.from_fov(int(w), int(h), float(hfov_deg))
        pose = sample_pose(rng, **pose_kw)
        cam = SyntheticCamera(intr, CameraMount(tilt_deg=pose.tilt_deg), seed=int(seed), textures=bank)
        layout, vehicles = random_layout(rng, pose, intr)
        res = cam.render(pose.pos_ned, pose.euler, vehicles, layout=layout, noise_seed=int(rng.integers(2**31)))
        name = f"{split}_{k:05d}"
        q = int(rng.integers(jpeg_quality[0], jpeg_quality[1] + 1))
        cv2.imwrite(str(img_dir / f"{name}.jpg"), res.image, [cv2.IMWRITE_JPEG_QUALITY, q])
        lines = res.yolo_lines
        n_labels += len(lines)
        (lab_dir / f"{name}.txt").write_text("\n".join(lines) + ("\n" if lines else ""))
        truth = {
            "image": f"images/{split}/{name}.jpg",
            "width": int(w), "height": int(h), "hfov_deg": float(hfov_deg),
            "pose": {"pos_ned": list(pose.pos_ned), "euler_rad": list(pose.euler), "tilt_deg": pose.tilt_deg,
                     "altitude_m": pose.altitude},
            "vehicles": [asdict(lb) for lb in res.labels],
        }
        (tru_dir / f"{name}.json").write_text(json.dumps(truth, indent=1))
        for lb in res.labels:
            rows.append([name, lb.target_id, lb.class_name, *lb.position_ned, lb.heading, *lb.size_lwh,
                         *lb.centre_px, *lb.box_xyxy, round(lb.visible_fraction, 4), int(lb.labelled),
                         round(pose.altitude, 3), round(pose.tilt_deg, 3)])
        if progress is not None:
            progress.advance(task)
    with open(out_dir / f"truth_{split}.csv", "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["frame", "target_id", "class", "x_n", "y_e", "z_d", "heading_rad", "length", "width", "height",
                     "u_centre", "v_centre", "x0", "y0", "x1", "y1", "visible_fraction", "labelled", "altitude_m",
                     "tilt_deg"])
        wr.writerows(rows)
    return n_labels


def generate_dataset(
    out_dir: str | Path,
    n_train: int = 600,
    n_val: int = 120,
    seed: int = 0,
    val_seed: int | None = None,
    sizes: Sequence[tuple[int, int]] = ((640, 480),),
    hfov_deg: float = 70.0,
    train_pose: dict | None = None,
    val_pose: dict | None = None,
    show_progress: bool = True,
) -> dict:
    """Render a YOLO-format data set: ``images/{train,val}/*.jpg``, ``labels/{train,val}/*.txt`` (``class cx cy
    w h`` normalized; classes car/truck/bus), ``truth/{split}/*.json`` + ``truth_{split}.csv`` (true vehicle
    positions, headings, sizes, projected centres, visibility, pose) and ``data.yaml`` for Ultralytics.

    The validation split uses ``val_seed`` (default ``seed + 1000``) for both scenes and textures, and by
    default the whole altitude range 5–20 m uniformly (training: mostly 5–16 m, 15 % 16–20 m).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    val_seed = seed + 1000 if val_seed is None else val_seed
    train_pose = train_pose or {}
    val_pose = val_pose or {"altitude_range": (5.0, 20.0), "p_high": 0.0}
    summary = {"seed": seed, "val_seed": val_seed, "n_train": n_train, "n_val": n_val, "sizes": [list(s) for s in sizes],
               "hfov_deg": hfov_deg, "classes": list(CLASS_NAMES)}
    try:
        from rich.progress import Progress
    except ImportError:  # pragma: no cover
        Progress = None  # type: ignore
    if show_progress and Progress is not None:
        with Progress() as prog:
            t1 = prog.add_task("train", total=n_train)
            t2 = prog.add_task("val", total=n_val)
            summary["labels_train"] = _render_split(out, "train", n_train, seed, sizes, hfov_deg, train_pose, prog, t1)
            summary["labels_val"] = _render_split(out, "val", n_val, val_seed, sizes, hfov_deg, val_pose, prog, t2)
    else:
        summary["labels_train"] = _render_split(out, "train", n_train, seed, sizes, hfov_deg, train_pose, None, None)
        summary["labels_val"] = _render_split(out, "val", n_val, val_seed, sizes, hfov_deg, val_pose, None, None)
    names = "\n".join(f"  {i}: {n}" for i, n in enumerate(CLASS_NAMES))
    (out / "data.yaml").write_text(f"path: {out.resolve()}\ntrain: images/train\nval: images/val\nnames:\n{names}\n")
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary
