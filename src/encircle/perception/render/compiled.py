"""Compiled (numba) twins of the per-pixel ground painting and camera effects.

:func:`~encircle.perception.render.ground.paint_ground` (+ the shadow darkening and the cast to ``uint8`` in
:meth:`SyntheticCamera.render`) and :func:`~encircle.perception.render.effects.camera_effects` make several
whole-frame numpy passes each (ray–ground hits, two ``cv2.remap`` per mip level, temporaries per road, haze,
a ``pow`` per sample). The kernels here do the same arithmetic, a pixel at a time:

* :func:`ground_kernel`: ray of the pixel (the cached camera-frame ray turned by the view), its ground hit
  and footprint, grass from the mip pyramid with the same per-pixel level of detail (the two levels around
  it, bilinear with wrap: ``cv2.remap``'s ``INTER_LINEAR`` of OpenCV >= 4.11, a ``lerp`` with fused
  multiply-adds, bit for bit; :func:`remap_matches_cv2` checks this OpenCV), the macro map, roads and lots,
  haze or sky, the shadow, the clip and the truncation to ``uint8``, in float32 where numpy's image is
  float32. It runs as five short passes over blocks of :data:`BLOCK_ROWS` rows (ground hits, finer mip
  level, coarser mip level, macro map, composite): one long per-pixel body was latency-bound (the CPU could
  not overlap pixels), the short ones take about 15 % less time;
* :func:`effects_lut` + :func:`noise_lut_kernel` / :func:`noise_kernel`: gain, white balance and gamma of a ``uint8`` frame take 256
  values per channel (a table computed by the numpy expressions themselves); blur stays ``cv2`` (on float32);
  the noise is the same ``rng.normal(0, σ, shape)`` draw (``0 + σ · standard_normal``, bit for bit: numba's
  ``Generator.standard_normal`` is numpy's ziggurat on the same bit generator, three times as fast here),
  drawn, added and clipped in the same pass.

The numpy code stays the reference and the fallback without numba (the ``fast`` extra);
``tests/unit/test_render_compiled.py`` compares the two: without camera noise the images are equal bit for
bit, with it a few values in a million are one grey level apart (the float32 blur). Compiled with
``cache=True``.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from encircle.perception.camera import CameraIntrinsics

from .effects import motion_kernel, tone
from .scene import WorldLayout
from .textures import TextureBank
from .view import View, _camera_rays

try:
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - numba is an optional extra
    HAVE_NUMBA = False

    def njit(*args, **kwargs):  # type: ignore[no-redef]
        def wrap(fn):
            return fn

        return wrap


F32 = np.float32

#: columns of the road table (:func:`road_table`)
ROAD_COLS = 12  # p0 (2), n (2), d (2), width, edge_lines, n_offsets, yellow, dashed, (spare)
#: the ground is painted in blocks of this many rows: each pass's per-pixel intermediates stay in the cache
BLOCK_ROWS = 8


def pack_pyramid(pyr: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A mip pyramid as one flat float32 array, the start of each level and its (square) size."""
    if any(p.ndim != 3 or p.shape[0] != p.shape[1] or p.shape[2] != 3 for p in pyr):
        raise ValueError("square (n, n, 3) tiles expected")
    sizes = np.array([p.shape[0] for p in pyr], np.int64)
    starts = np.zeros(len(pyr), np.int64)
    starts[1:] = np.cumsum([p.size for p in pyr])[:-1]
    flat = np.concatenate([np.ascontiguousarray(p, np.float32).ravel() for p in pyr])
    return flat, starts, sizes


def road_table(roads) -> tuple[np.ndarray, np.ndarray]:
    """The roads' parameters, one row each (:data:`ROAD_COLS`), and their lane-line offsets (padded)."""

    def offsets(road) -> list[float]:
        if road.lanes < 2:
            return []
        if road.lanes == 2:
            return [0.0]
        return [(k - (road.lanes - 1) / 2 + 0.5) * road.width / road.lanes for k in range(road.lanes - 1)]

    offs_all = [offsets(r) for r in roads]
    tab = np.zeros((len(roads), ROAD_COLS), np.float64)
    offs = np.zeros((len(roads), max([1] + [len(o) for o in offs_all])), np.float64)
    for i, (road, o) in enumerate(zip(roads, offs_all, strict=True)):
        n, d = road.n, road.d
        offs[i, : len(o)] = o
        tab[i] = (
            road.p0[0], road.p0[1], n[0], n[1], d[0], d[1], road.width, float(road.edge_lines), len(o),
            float(road.centre_yellow), float(road.centre_dashed), 0.0,
        )  # fmt: skip
    return tab, offs


def lot_table(lots) -> np.ndarray:
    tab = np.zeros((len(lots), 10), np.float64)
    for i, lot in enumerate(lots):
        d0, d1 = math.cos(lot.angle), math.sin(lot.angle)
        tab[i] = (lot.centre[0], lot.centre[1], d0, d1, -d1, d0, lot.length, lot.width, lot.depth, lot.stall)
    return tab


@njit(cache=True, inline="always")
def _cov(dist, half_width, fp):
    v = (half_width - abs(dist)) / max(fp, 1e-3) + 0.5
    return min(max(v, 0.0), 1.0)


if HAVE_NUMBA:
    from numba.core import types
    from numba.extending import intrinsic

    @intrinsic
    def _fma32(typingctx, a, b, c):
        """``fma(a, b, c)`` of float32 values (``llvm.fma.f32``: one instruction where the CPU has FMA, else
        libm's ``fmaf``): ``cv2.remap``'s bilinear arithmetic."""
        sig = types.float32(types.float32, types.float32, types.float32)

        def codegen(context, builder, signature, args):
            return builder.fma(*args)

        return sig, codegen

else:  # pragma: no cover - numba is an optional extra

    def _fma32(a, b, c):  # type: ignore[misc]
        return F32(np.float64(a) * np.float64(b) + np.float64(c))


@njit(cache=True, inline="always")
def _pmod(x, n):
    """``x mod n`` with Python's / numpy's sign rule, without ``fmod``. For ``n`` a power of two (the tile
    sizes) ``x / n`` and ``floor(x / n) * n`` are exact, so this is the one rounding of the exact remainder
    that ``fmod`` (exact) plus the sign fix-up make: the same number."""
    r = x - math.floor(x / n) * n
    if r < 0.0:  # only for other n
        r += n
    return r


@njit(cache=True, inline="always")
def _wrap(i, m):
    """``i mod m`` (Python's sign rule) without a division for the usual ``0 <= i <= m``."""
    if i >= 0:
        if i < m:
            return i
        if i < 2 * m:
            return i - m
    return i % m


@njit(cache=True, inline="always")
def _bilinear_wrap(tex, start, m, x, y):
    """``cv2.remap(INTER_LINEAR, BORDER_WRAP)`` of a flat ``(m, m, 3)`` float32 tile at float32 ``(x, y)``,
    per channel ``lerp(lerp(p00, p01, fx), lerp(p10, p11, fx), fy)`` with fused multiply-adds (OpenCV ≥ 4.11;
    the same bits). Returns the three channels (scalars: they stay in registers)."""
    ix = int(x)  # floor (the truncation, fixed up below 0)
    iy = int(y)
    if x < ix:
        ix -= 1
    if y < iy:
        iy -= 1
    fx = F32(x - F32(ix))
    fy = F32(y - F32(iy))
    ix = _wrap(ix, m)
    iy = _wrap(iy, m)
    ix1 = ix + 1 if ix + 1 < m else 0
    iy1 = iy + 1 if iy + 1 < m else 0
    a0 = start + (iy * m + ix) * 3
    b0 = start + (iy * m + ix1) * 3
    c0 = start + (iy1 * m + ix) * 3
    d0 = start + (iy1 * m + ix1) * 3
    return (
        _lerp2(tex[a0], tex[b0], tex[c0], tex[d0], fx, fy),
        _lerp2(tex[a0 + 1], tex[b0 + 1], tex[c0 + 1], tex[d0 + 1], fx, fy),
        _lerp2(tex[a0 + 2], tex[b0 + 2], tex[c0 + 2], tex[d0 + 2], fx, fy),
    )


@njit(cache=True, inline="always")
def _lerp2(a, b, c, d, fx, fy):
    p = _fma32(fx, F32(b - a), a)
    q = _fma32(fx, F32(d - c), c)
    return _fma32(fy, F32(q - p), p)


@njit(cache=True, inline="always")
def _sample_pyramid(tex, starts, sizes, res, gx, gy, fp):
    """``sample_tiled``: the (one or two) levels around the pixel's level of detail, weights
    ``1 - |lod - level|``, summed from the finer level up, in float32."""
    n_lv = starts.shape[0]
    n = sizes[0]
    ratio = fp / res
    lod = math.log2(ratio) if ratio > 1.0 else 0.0
    lod = min(max(lod, 0.0), n_lv - 1.0)
    tx = _pmod(gy / res, n)
    ty = _pmod(gx / res, n)
    l0 = int(lod)
    o0, o1, o2 = F32(0.0), F32(0.0), F32(0.0)
    for lvl in range(l0, min(l0 + 2, n_lv)):
        w = F32(min(max(1.0 - abs(lod - lvl), 0.0), 1.0))
        if w == 0.0:
            continue
        inv = 1.0 / (1 << lvl)  # tx / 2**lvl, exactly
        s0, s1, s2 = _bilinear_wrap(tex, starts[lvl], sizes[lvl], F32(tx * inv - 0.5 + 0.5), F32(ty * inv - 0.5 + 0.5))
        o0 = o0 + s0 * w
        o1 = o1 + s1 * w
        o2 = o2 + s2 * w
    return o0, o1, o2


@njit(cache=True, inline="always")
def _over(x, y, w):
    """``x (1 - w) + y w``."""
    return x * (1 - w) + y * w


@njit(cache=True, inline="always")
def _grass_mix(g, tint, bright, dry, dry_c, dirt, dirt_c):
    g = F32(F32(g * tint) * bright)
    g = F32(g * F32(F32(1.0) - dry)) + F32(dry_c * dry)
    return F32(g * F32(F32(1.0) - dirt)) + F32(dirt_c * dirt)


@njit(cache=True, inline="always")
def _out_u8(x):
    return np.uint8(min(max(x, 0.0), 255.0))


@njit(cache=True, inline="always")
def _haze32(g, om, hz, haze, dark):
    """Haze, shadow, clip and truncation of a float32 channel (numpy's float32 image)."""
    return _out_u8(F32(F32(F32(g * om) + F32(F32(hz) * haze)) * dark))


@njit(cache=True, inline="always", error_model="numpy")
def _ray_hit(rc, R, centre, fx_px, k):
    """``ground_hits`` of pixel ``k``: ``(ground, t, gx, gy, fp)`` (the ray turned by ``R``, met with z = 0)."""
    q0, q1, q2 = rc[k, 0], rc[k, 1], rc[k, 2]
    r0 = q0 * R[0, 0] + q1 * R[0, 1] + q2 * R[0, 2]
    r1 = q0 * R[1, 0] + q1 * R[1, 1] + q2 * R[1, 2]
    rz = q0 * R[2, 0] + q1 * R[2, 1] + q2 * R[2, 2]
    norm = math.sqrt(r0 * r0 + r1 * r1 + rz * rz)
    ground = rz > 1e-6
    t = min(-centre[2] / (rz if ground else 1.0), 1e5)
    gx = centre[0] + t * r0
    gy = centre[1] + t * r1
    cos_inc = min(max(rz / norm, 0.02), 1.0)
    fp = t * norm / fx_px / math.sqrt(cos_inc)
    return ground, t, gx, gy, fp


@njit(cache=True, nogil=True, error_model="numpy")
def _any_cover_kernel(rc, R, centre, fx_px, roads, lots):
    """Which precision numpy's frame ends in: 0 no road or lot covers a pixel (``cov > 0``; ``_road`` /
    ``_lot`` then return the float32 image unchanged), 1 only roads without edge and lane lines do (float32
    blends), 2 float64 (a lot, or a road with lines: float64 coverages)."""
    found = 0
    for k in range(rc.shape[0]):
        ground, t, gx, gy, fp = _ray_hit(rc, R, centre, fx_px, k)
        if not ground:
            continue
        for i in range(roads.shape[0]):
            s = (gx - roads[i, 0]) * roads[i, 2] + (gy - roads[i, 1]) * roads[i, 3]
            if F32(_cov(s, roads[i, 6] / 2.0, fp)) > 0.0:
                if roads[i, 7] != 0.0 or roads[i, 8] > 0:
                    return 2
                found = 1
        for i in range(lots.shape[0]):
            dx, dy = gx - lots[i, 0], gy - lots[i, 1]
            a = dx * lots[i, 2] + dy * lots[i, 3]
            s = dx * lots[i, 4] + dy * lots[i, 5]
            if _cov(a, lots[i, 6] / 2, fp) * _cov(s, lots[i, 7] / 2, fp) > 0.0:
                return 2
    return found


@njit(cache=True, nogil=True, error_model="numpy")
def _hits_kernel(rc, R, centre, fx_px, res, n, n_lv, k0, hits):
    """Pass 1: per pixel ``k0 + j`` ``hits[j] = (t, gx, gy, fp, tx, ty, lod, ground)`` (``tx, ty, lod``: of the
    grass tile). Short passes let the CPU overlap pixels (one long per-pixel body is latency-bound)."""
    for j in range(hits.shape[0]):
        ground, t, gx, gy, fp = _ray_hit(rc, R, centre, fx_px, k0 + j)
        ratio = fp / res
        lod = math.log2(ratio) if ratio > 1.0 else 0.0
        hits[j, 0] = t
        hits[j, 1] = gx
        hits[j, 2] = gy
        hits[j, 3] = fp
        hits[j, 4] = _pmod(gy / res, n)
        hits[j, 5] = _pmod(gx / res, n)
        hits[j, 6] = min(max(lod, 0.0), n_lv - 1.0)
        hits[j, 7] = 1.0 if ground else 0.0


@njit(cache=True, nogil=True, error_model="numpy")
def _level_kernel(tex, starts, sizes, hits, second, g):
    """Pass 2 (``second`` False) and 3 (True): the finer / coarser of the two levels around each pixel's level
    of detail, weighted, into ``g`` (``sample_tiled``'s sum, from the finer level up, in float32)."""
    n_lv = starts.shape[0]
    for k in range(hits.shape[0]):
        if hits[k, 7] == 0.0:
            continue
        lod = hits[k, 6]
        lvl = int(lod) + (1 if second else 0)
        if lvl >= n_lv:
            continue
        w = F32(min(max(1.0 - abs(lod - lvl), 0.0), 1.0))
        if w == 0.0:
            if not second:
                g[k, 0] = g[k, 1] = g[k, 2] = F32(0.0)
            continue
        inv = 1.0 / (1 << lvl)  # tx / 2**lvl, exactly
        s0, s1, s2 = _bilinear_wrap(
            tex, starts[lvl], sizes[lvl], F32(hits[k, 4] * inv - 0.5 + 0.5), F32(hits[k, 5] * inv - 0.5 + 0.5)
        )
        if second:
            g[k, 0] = g[k, 0] + s0 * w
            g[k, 1] = g[k, 1] + s1 * w
            g[k, 2] = g[k, 2] + s2 * w
        else:
            g[k, 0] = F32(0.0) + s0 * w
            g[k, 1] = F32(0.0) + s1 * w
            g[k, 2] = F32(0.0) + s2 * w


@njit(cache=True, nogil=True, error_model="numpy")
def _macro_kernel(macro, macro_res, macro_n, ox, oy, tint, hits, g):
    """Pass 4: the grass tinted and modulated by the macro map (brightness, dryness, dirt), in place."""
    DR0, DR1, DR2 = F32(85.0), F32(145.0), F32(160.0)
    DI0, DI1, DI2 = F32(75.0), F32(105.0), F32(130.0)
    T0, T1, T2 = tint[0], tint[1], tint[2]
    for k in range(hits.shape[0]):
        if hits[k, 7] == 0.0:
            continue
        mx = F32(_pmod((hits[k, 2] + oy) / macro_res, macro_n))
        my = F32(_pmod((hits[k, 1] + ox) / macro_res, macro_n))
        m0, m1, m2 = _bilinear_wrap(macro, 0, macro_n, mx, my)
        bright = F32(F32(1.0) + F32(0.12) * m0)
        dry = min(max(F32((m1 - F32(0.7)) * F32(1.2)), F32(0.0)), F32(0.7))
        dirt = min(max(F32((m2 - F32(1.3)) * F32(2.0)), F32(0.0)), F32(0.85))
        g[k, 0] = _grass_mix(g[k, 0], T0, bright, dry, DR0, dirt, DI0)
        g[k, 1] = _grass_mix(g[k, 1], T1, bright, dry, DR1, dirt, DI1)
        g[k, 2] = _grass_mix(g[k, 2], T2, bright, dry, DR2, dirt, DI2)


@njit(cache=True, nogil=True, error_model="numpy")
def ground_kernel(
    rc, R, centre, fx_px, grass, g_starts, g_sizes, g_res, tint, macro, macro_res, macro_n, ox, oy,
    asphalt, a_starts, a_sizes, a_res, roads, road_offs, lots, shadow, width, height,
):  # fmt: skip
    """Ground + sky of every pixel, darkened by ``shadow`` ``(H, W)``, clipped, ``(H, W, 3)`` uint8: what
    ``paint_ground`` then ``img *= 1 - 0.5 shadow; clip; astype(uint8)`` give (see the module docstring)."""
    out = np.empty((height, width, 3), np.uint8)
    # numpy's image is float64 once a road or lot covers a pixel, float32 otherwise (the rounding differs)
    cover = _any_cover_kernel(rc, R, centre, fx_px, roads, lots) if roads.shape[0] + lots.shape[0] > 0 else 0
    block = BLOCK_ROWS * width
    hits_b = np.empty((block, 8))
    grs_b = np.empty((block, 3), np.float32)
    for v0 in range(0, height, BLOCK_ROWS):
        v1 = min(v0 + BLOCK_ROWS, height)
        nb = (v1 - v0) * width
        hits = hits_b[:nb]
        grs = grs_b[:nb]
        _hits_kernel(rc, R, centre, fx_px, g_res, g_sizes[0], g_starts.shape[0], v0 * width, hits)
        _level_kernel(grass, g_starts, g_sizes, hits, False, grs)
        _level_kernel(grass, g_starts, g_sizes, hits, True, grs)
        _macro_kernel(macro, macro_res, macro_n, ox, oy, tint, hits, grs)
        _composite_kernel(rc, R, asphalt, a_starts, a_sizes, a_res, roads, road_offs, lots, cover, shadow, hits, grs, v0, v1, out)
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _composite_kernel(
    rc, R, asphalt, a_starts, a_sizes, a_res, roads, road_offs, lots, cover, shadow, hits, grs, v0, v1, out
):  # fmt: skip
    """Pass 5 of rows ``v0:v1``: roads and lots over the grass, haze or sky, shadow, clip, uint8. ``cover``
    (:func:`_any_cover_kernel`): 0 no road or lot in view (skipped), 1 only ones that keep numpy's image
    float32 (blended here in float64, rounded to float32: the rounding may differ), 2 the image is float64."""
    width = out.shape[1]
    WH0, WH1, WH2 = F32(225.0), F32(228.0), F32(228.0)  # road and lot markings
    YE0, YE1, YE2 = F32(40.0), F32(190.0), F32(225.0)
    HZ0, HZ1, HZ2 = 215.0, 205.0, 195.0
    SK0, SK1, SK2 = 205.0, 150.0, 95.0
    n_roads = roads.shape[0]
    n_lots = lots.shape[0]
    for v in range(v0, v1):
        for u in range(width):
            k = v * width + u
            j = k - v0 * width
            dark = F32(F32(1.0) - F32(0.5) * shadow[v, u])
            t = hits[j, 0]
            if hits[j, 7] == 0.0:  # sky
                q0, q1, q2 = rc[k, 0], rc[k, 1], rc[k, 2]
                r0 = q0 * R[0, 0] + q1 * R[0, 1] + q2 * R[0, 2]
                r1 = q0 * R[1, 0] + q1 * R[1, 1] + q2 * R[1, 2]
                rz = q0 * R[2, 0] + q1 * R[2, 1] + q2 * R[2, 2]
                norm = math.sqrt(r0 * r0 + r1 * r1 + rz * rz)
                elev = min(max(-rz / norm, 0.0), 1.0)
                se = math.sqrt(elev)
                s0 = F32(HZ0 * (1.0 - se) + SK0 * se)
                s1 = F32(HZ1 * (1.0 - se) + SK1 * se)
                s2 = F32(HZ2 * (1.0 - se) + SK2 * se)
                if cover == 2:
                    out[v, u, 0] = _out_u8(np.float64(s0) * dark)
                    out[v, u, 1] = _out_u8(np.float64(s1) * dark)
                    out[v, u, 2] = _out_u8(np.float64(s2) * dark)
                else:
                    out[v, u, 0] = _out_u8(F32(s0 * dark))
                    out[v, u, 1] = _out_u8(F32(s1 * dark))
                    out[v, u, 2] = _out_u8(F32(s2 * dark))
                continue
            gx, gy, fp = hits[j, 1], hits[j, 2], hits[j, 3]
            g0, g1, g2 = grs[j, 0], grs[j, 1], grs[j, 2]
            haze = F32(1.0 - math.exp(-t / 350.0))
            if cover == 0:
                om = F32(F32(1.0) - haze)
                out[v, u, 0] = _haze32(g0, om, HZ0, haze, dark)
                out[v, u, 1] = _haze32(g1, om, HZ1, haze, dark)
                out[v, u, 2] = _haze32(g2, om, HZ2, haze, dark)
                continue
            # roads and lots (float64)
            c0, c1, c2 = np.float64(g0), np.float64(g1), np.float64(g2)
            sampled = False
            a0 = a1 = a2 = F32(0.0)
            for i in range(n_roads):
                dx, dy = gx - roads[i, 0], gy - roads[i, 1]
                s = dx * roads[i, 2] + dy * roads[i, 3]
                cov = np.float64(F32(_cov(s, roads[i, 6] / 2.0, fp)))
                if cov == 0.0:
                    continue
                if not sampled:
                    a0, a1, a2 = _sample_pyramid(asphalt, a_starts, a_sizes, a_res, gx, gy, fp)
                    sampled = True
                a = dx * roads[i, 4] + dy * roads[i, 5]
                f0, f1, f2 = np.float64(a0), np.float64(a1), np.float64(a2)
                if roads[i, 7] != 0.0:
                    e = _cov(abs(s) - (roads[i, 6] / 2.0 - 0.35), 0.08, fp)
                    f0, f1, f2 = _over(f0, WH0, e), _over(f1, WH1, e), _over(f2, WH2, e)
                yellow = roads[i, 9] != 0.0
                for j in range(int(roads[i, 8])):
                    m = _cov(s - road_offs[i, j], 0.075, fp)
                    if roads[i, 10] != 0.0:
                        m = m * _cov((a % 9.0) - 1.5, 1.5, fp)
                    if yellow:
                        f0, f1, f2 = _over(f0, YE0, m), _over(f1, YE1, m), _over(f2, YE2, m)
                    else:
                        f0, f1, f2 = _over(f0, WH0, m), _over(f1, WH1, m), _over(f2, WH2, m)
                c0, c1, c2 = _over(c0, f0, cov), _over(c1, f1, cov), _over(c2, f2, cov)
            for i in range(n_lots):
                dx, dy = gx - lots[i, 0], gy - lots[i, 1]
                a = dx * lots[i, 2] + dy * lots[i, 3]
                s = dx * lots[i, 4] + dy * lots[i, 5]
                length, lw, depth, stall = lots[i, 6], lots[i, 7], lots[i, 8], lots[i, 9]
                cov = _cov(a, length / 2, fp) * _cov(s, lw / 2, fp)
                if cov == 0.0:
                    continue
                if not sampled:
                    a0, a1, a2 = _sample_pyramid(asphalt, a_starts, a_sizes, a_res, gx, gy, fp)
                    sampled = True
                row = abs(abs(s) - (lw / 2 - depth / 2))
                in_row = _cov(row, depth / 2, fp)
                sep = _cov(((a + length / 2) % stall) - stall / 2, stall / 2 - 0.07, fp)
                m = in_row * (1 - sep)
                f0, f1, f2 = _over(np.float64(a0), WH0, m), _over(np.float64(a1), WH1, m), _over(np.float64(a2), WH2, m)
                c0, c1, c2 = _over(c0, f0, cov), _over(c1, f1, cov), _over(c2, f2, cov)
            om32 = F32(F32(1.0) - haze)
            if cover == 1:
                out[v, u, 0] = _haze32(F32(c0), om32, HZ0, haze, dark)
                out[v, u, 1] = _haze32(F32(c1), om32, HZ1, haze, dark)
                out[v, u, 2] = _haze32(F32(c2), om32, HZ2, haze, dark)
                continue
            om = np.float64(om32)
            out[v, u, 0] = _out_u8((c0 * om + F32(F32(HZ0) * haze)) * dark)
            out[v, u, 1] = _out_u8((c1 * om + F32(F32(HZ1) * haze)) * dark)
            out[v, u, 2] = _out_u8((c2 * om + F32(F32(HZ2) * haze)) * dark)
    return out


@njit(cache=True, nogil=True)
def lut_kernel(img, lut):
    """``lut[c, img[..., c]]`` (``img`` uint8) as a float32 image: the input of the blurs."""
    h, w = img.shape[0], img.shape[1]
    out = np.empty((h, w, 3), np.float32)
    for v in range(h):
        for u in range(w):
            for c in range(3):
                out[v, u, c] = lut[c, img[v, u, c]]
    return out


@njit(cache=True, nogil=True)
def noise_lut_kernel(img, lut, rng, sigma):
    """``clip(lut[c, img] + float32(rng.normal(0, σ)), 0, 255)`` truncated to uint8 (``img`` uint8, no blur).
    numba's ``Generator.standard_normal`` is numpy's ziggurat on the same bit generator: the same draws in
    the same (C) order as ``rng.normal(0.0, σ, img.shape)``, which is ``0 + σ · standard_normal``."""
    h, w = img.shape[0], img.shape[1]
    out = np.empty((h, w, 3), np.uint8)
    for v in range(h):
        for u in range(w):
            for c in range(3):
                x = lut[c, img[v, u, c]] + np.float64(F32(0.0 + sigma * rng.standard_normal()))
                out[v, u, c] = np.uint8(min(max(x, 0.0), 255.0))
    return out


@njit(cache=True, nogil=True)
def noise_kernel(f, rng, sigma):
    """``clip(f + float32(rng.normal(0, σ)), 0, 255)`` truncated to uint8 (``f`` the blurred float32 frame;
    the draws as in :func:`noise_lut_kernel`)."""
    h, w = f.shape[0], f.shape[1]
    out = np.empty((h, w, 3), np.uint8)
    for v in range(h):
        for u in range(w):
            for c in range(3):
                x = np.float64(f[v, u, c]) + np.float64(F32(0.0 + sigma * rng.standard_normal()))
                out[v, u, c] = np.uint8(min(max(x, 0.0), 255.0))
    return out


# ---------------------------------------------------------------------------------------------------------
# Python-facing wrappers


@functools.cache
def remap_matches_cv2() -> bool:
    """Whether the kernels' bilinear sampling is this OpenCV's ``remap`` bit for bit (float lerp with FMAs,
    OpenCV >= 4.11; older versions quantise the weights to 1/32). Where it is not, the camera paints the
    ground with the numpy reference (``SyntheticCamera.compiled_ground``)."""
    if not HAVE_NUMBA:
        return False
    rng = np.random.default_rng(1)
    tex = rng.uniform(0, 255, (16, 16, 3)).astype(np.float32)
    mx = rng.uniform(0.0, 16.0, (8, 16)).astype(np.float32)
    my = rng.uniform(0.0, 16.0, (8, 16)).astype(np.float32)
    want = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    flat, starts, sizes = pack_pyramid([tex])
    hits = np.zeros((mx.size, 8))  # lod 0, ground
    hits[:, 4], hits[:, 5], hits[:, 7] = mx.ravel(), my.ravel(), 1.0
    got = np.empty((mx.size, 3), np.float32)
    _level_kernel(flat, starts, sizes, hits, False, got)
    return bool(np.array_equal(got.reshape(want.shape), want))


def _packed(tb: TextureBank, kind: str, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The packed pyramid ``tb.<kind>[i]``, cached on the bank."""
    cache = tb.__dict__.setdefault("_packed", {})
    key = (kind, i)
    hit = cache.get(key)
    if hit is None:
        hit = cache[key] = pack_pyramid(getattr(tb, kind)[i])
    return hit


def paint_ground_u8(view: View, intr: CameraIntrinsics, tb: TextureBank, layout: WorldLayout, shadow: np.ndarray) -> np.ndarray:
    """``clip(paint_ground(...) * (1 - 0.5 shadow), 0, 255).astype(uint8)``, compiled (:func:`ground_kernel`)."""
    W, H = int(intr.width), int(intr.height)
    rc, _ = _camera_rays(intr, W, H, 1)
    gi = layout.grass_variant % len(tb.grass)
    grass, g_starts, g_sizes = _packed(tb, "grass", gi)
    ai = layout.asphalt_variant % len(tb.asphalt)
    asphalt, a_starts, a_sizes = _packed(tb, "asphalt", ai)
    roads, offs = road_table(layout.roads)
    lots = lot_table(layout.lots)
    macro = _packed_macro(tb)
    ox, oy = layout.macro_seed_offset
    return ground_kernel(
        rc, np.ascontiguousarray(view.R_wc, float), np.ascontiguousarray(view.centre, float), float(intr.fx),
        grass, g_starts, g_sizes, float(tb.GRASS_RES), np.asarray(layout.grass_tint, np.float32),
        macro, float(tb.MACRO_RES), int(tb.MACRO_N), float(ox), float(oy),
        asphalt, a_starts, a_sizes, float(tb.ASPHALT_RES), roads, offs, lots,
        np.ascontiguousarray(shadow, np.float32), W, H,
    )  # fmt: skip


def _packed_macro(tb: TextureBank) -> np.ndarray:
    cache = tb.__dict__.setdefault("_packed", {})
    hit = cache.get("macro")
    if hit is None:
        hit = cache["macro"] = np.ascontiguousarray(tb.macro, np.float32).ravel()
    return hit


def effects_lut(gain: float, wb: np.ndarray, gamma: float) -> np.ndarray:
    """:func:`~encircle.perception.render.effects.tone` of the 256 values of each channel, ``(3, 256)``."""
    f = np.repeat(np.arange(256, dtype=np.float32)[None, :, None], 3, axis=2)
    return np.ascontiguousarray(tone(f, gain, wb, gamma)[0].T, dtype=np.float64)


def camera_effects_compiled(img: np.ndarray, rng: np.random.Generator, strength: float = 1.0) -> np.ndarray:
    """:func:`~encircle.perception.render.effects.camera_effects` of a uint8 frame: the same draws of
    ``rng`` in the same order, the same image to rounding (the blurs run on float32 instead of float64)."""
    img = np.ascontiguousarray(img, np.uint8)
    gain = rng.uniform(0.8, 1.2) ** strength
    wb = rng.uniform(0.93, 1.07, 3) ** strength
    gamma = rng.uniform(0.85, 1.15) ** strength
    lut = effects_lut(gain, wb, gamma)
    f: np.ndarray | None = None
    if rng.random() < 0.5:
        f = cv2.GaussianBlur(lut_kernel(img, lut), (0, 0), rng.uniform(0.4, 1.0))
    if rng.random() < 0.1:  # a little motion blur
        f = cv2.filter2D(lut_kernel(img, lut) if f is None else f, -1, motion_kernel(rng))
    sigma = rng.uniform(1.0, 5.0) * strength
    if f is None:
        return noise_lut_kernel(img, lut, rng, float(sigma))
    return noise_kernel(np.ascontiguousarray(f, np.float32), rng, float(sigma))
