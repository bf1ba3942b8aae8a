"""Compiled (numba) twins of the per-pixel ground painting and camera effects.

:func:`~encircle.perception.render.ground.paint_ground` (+ the shadow darkening and the cast to ``uint8`` in
:meth:`SyntheticCamera.render`) and :func:`~encircle.perception.render.effects.camera_effects` make several
whole-frame numpy passes each (ray–ground hits, two ``cv2.remap`` per mip level, temporaries per road, haze,
a ``pow`` per sample). The kernels here do the same arithmetic in one pass per pixel:

* :func:`ground_kernel`: ray of the pixel (the cached camera-frame ray turned by the view), its ground hit
  and footprint, grass from the mip pyramid with the same per-pixel level of detail (the two levels around
  it, bilinear with wrap, ``cv2.remap``'s ``INTER_LINEAR`` in OpenCV ≥ 4.11: ``lerp`` with fused
  multiply-adds, emulated in float64), the macro map, roads and lots, haze or sky, the shadow, the clip and
  the truncation to ``uint8``;
* :func:`effects_lut` + :func:`effects_kernel`: gain, white balance and gamma of a ``uint8`` frame take 256
  values per channel (a table computed by the numpy expressions themselves); blur stays ``cv2`` (on float32);
  the noise is the same ``rng.normal(0, σ, shape)`` draw (``σ · standard_normal``, bit for bit), added and
  clipped in the same pass.

The numpy code stays the reference and the fallback without numba (the ``fast`` extra);
``tests/unit/test_render_compiled.py`` holds the two within one grey level (the differences are float32 /
float64 rounding of intermediate values, a few pixels in a million). Compiled with ``cache=True``.
"""

from __future__ import annotations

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
MAX_OFFSETS = 8


def pack_pyramid(pyr: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A mip pyramid as one flat float32 array, the start of each level and its (square) size."""
    sizes = np.array([p.shape[0] for p in pyr], np.int64)
    starts = np.zeros(len(pyr), np.int64)
    starts[1:] = np.cumsum([p.size for p in pyr])[:-1]
    flat = np.concatenate([np.ascontiguousarray(p, np.float32).ravel() for p in pyr])
    return flat, starts, sizes


def road_table(roads) -> tuple[np.ndarray, np.ndarray]:
    """The roads' parameters, one row each, and their lane-line offsets (padded)."""
    tab = np.zeros((len(roads), ROAD_COLS), np.float64)
    offs = np.zeros((len(roads), MAX_OFFSETS), np.float64)
    for i, road in enumerate(roads):
        n, d = road.n, road.d
        if road.lanes >= 2:
            o = (
                [0.0]
                if road.lanes == 2
                else [(k - (road.lanes - 1) / 2 + 0.5) * road.width / road.lanes for k in range(road.lanes - 1)]
            )
        else:
            o = []
        if len(o) > MAX_OFFSETS:
            raise ValueError(f"at most {MAX_OFFSETS + 1} lanes")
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

    def _fma32(a, b, c):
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
def _bilinear_wrap(tex, start, m, x, y, out):
    """``cv2.remap(INTER_LINEAR, BORDER_WRAP)`` of a flat ``(m, m, 3)`` float32 tile at float32 ``(x, y)``:
    ``out[c] = lerp(lerp(p00, p01, fx), lerp(p10, p11, fx), fy)`` with fused multiply-adds."""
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
    r0 = start + iy * m * 3
    r1 = start + iy1 * m * 3
    for c in range(3):
        a = tex[r0 + ix * 3 + c]
        b = tex[r0 + ix1 * 3 + c]
        cc = tex[r1 + ix * 3 + c]
        d = tex[r1 + ix1 * 3 + c]
        p = _fma32(fx, F32(b - a), a)
        q = _fma32(fx, F32(d - cc), cc)
        out[c] = _fma32(fy, F32(q - p), p)


@njit(cache=True, inline="always")
def _sample_pyramid(tex, starts, sizes, res, gx, gy, fp, out, tmp):
    """``sample_tiled``: the levels around the pixel's level of detail, weights ``1 - |lod - level|``."""
    n_lv = starts.shape[0]
    n = sizes[0]
    ratio = fp / res
    lod = math.log2(ratio) if ratio > 1.0 else 0.0
    lod = min(max(lod, 0.0), n_lv - 1.0)
    tx = _pmod(gy / res, n)
    ty = _pmod(gx / res, n)
    l0 = int(math.floor(lod))
    for c in range(3):
        out[c] = F32(0.0)
    for lvl in range(l0, min(l0 + 2, n_lv)):
        w = F32(min(max(1.0 - abs(lod - lvl), 0.0), 1.0))
        if w == 0.0:
            continue
        inv = 1.0 / (1 << lvl)  # tx / 2**lvl, exactly
        mx = F32(tx * inv - 0.5 + 0.5)
        my = F32(ty * inv - 0.5 + 0.5)
        _bilinear_wrap(tex, starts[lvl], sizes[lvl], mx, my, tmp)
        for c in range(3):
            out[c] = out[c] + tmp[c] * w


@njit(cache=True, nogil=True)
def ground_kernel(
    rc, R, centre, fx_px, grass, g_starts, g_sizes, g_res, tint, macro, macro_res, macro_n, ox, oy,
    asphalt, a_starts, a_sizes, a_res, roads, road_offs, lots, shadow, width, height,
):  # fmt: skip
    """Ground + sky of every pixel, darkened by ``shadow`` ``(H, W)``, clipped, ``(H, W, 3)`` uint8: what
    ``paint_ground`` then ``img *= 1 - 0.5 shadow; clip; astype(uint8)`` give (see the module docstring)."""
    out = np.empty((height, width, 3), np.uint8)
    grass_s = np.empty(3, np.float32)
    asph = np.empty(3, np.float32)
    tmp = np.empty(3, np.float32)
    mac = np.empty(3, np.float32)
    col = np.empty(3, np.float64)
    surf = np.empty(3, np.float64)
    white = np.array([225.0, 228.0, 228.0], np.float32)
    yellow = np.array([40.0, 190.0, 225.0], np.float32)
    dry_c = np.array([85.0, 145.0, 160.0], np.float32)
    dirt_c = np.array([75.0, 105.0, 130.0], np.float32)
    haze_c = np.array([215.0, 205.0, 195.0])
    sky_c = np.array([205.0, 150.0, 95.0])
    haze32 = haze_c.astype(np.float32)
    n_roads = roads.shape[0]
    n_lots = lots.shape[0]
    wide = n_roads + n_lots > 0  # numpy's image is float64 after roads / lots, float32 otherwise
    cx, cy, cz = centre[0], centre[1], centre[2]
    for v in range(height):
        for u in range(width):
            k = v * width + u
            q0, q1, q2 = rc[k, 0], rc[k, 1], rc[k, 2]
            r0 = q0 * R[0, 0] + q1 * R[0, 1] + q2 * R[0, 2]
            r1 = q0 * R[1, 0] + q1 * R[1, 1] + q2 * R[1, 2]
            rz = q0 * R[2, 0] + q1 * R[2, 1] + q2 * R[2, 2]
            norm = math.sqrt(r0 * r0 + r1 * r1 + rz * rz)
            dark = F32(F32(1.0) - F32(0.5) * shadow[v, u])
            if not rz > 1e-6:  # sky
                elev = min(max(-rz / norm, 0.0), 1.0)
                se = math.sqrt(elev)
                for c in range(3):
                    val = F32(haze_c[c] * (1.0 - se) + sky_c[c] * se)
                    if wide:
                        x = np.float64(val) * dark
                    else:
                        x = np.float64(F32(val * dark))
                    out[v, u, c] = np.uint8(min(max(x, 0.0), 255.0))
                continue
            t = min(-cz / rz, 1e5)
            gx = cx + t * r0
            gy = cy + t * r1
            cos_inc = min(max(rz / norm, 0.02), 1.0)
            fp = t * norm / fx_px / math.sqrt(cos_inc)
            # grass
            _sample_pyramid(grass, g_starts, g_sizes, g_res, gx, gy, fp, grass_s, tmp)
            mx = F32(_pmod((gy + oy) / macro_res, macro_n))
            my = F32(_pmod((gx + ox) / macro_res, macro_n))
            _bilinear_wrap(macro, 0, macro_n, mx, my, mac)
            bright = F32(F32(1.0) + F32(0.12) * mac[0])
            dry = min(max(F32((mac[1] - F32(0.7)) * F32(1.2)), F32(0.0)), F32(0.7))
            dirt = min(max(F32((mac[2] - F32(1.3)) * F32(2.0)), F32(0.0)), F32(0.85))
            for c in range(3):
                g = F32(F32(grass_s[c] * tint[c]) * bright)
                g = F32(g * F32(F32(1.0) - dry)) + F32(dry_c[c] * dry)
                g = F32(g * F32(F32(1.0) - dirt)) + F32(dirt_c[c] * dirt)
                col[c] = g
            # roads and lots
            if wide:
                sampled = False
                for i in range(n_roads):
                    dx, dy = gx - roads[i, 0], gy - roads[i, 1]
                    s = dx * roads[i, 2] + dy * roads[i, 3]
                    cov = np.float64(F32(_cov(s, roads[i, 6] / 2.0, fp)))
                    if cov == 0.0:
                        continue
                    if not sampled:
                        _sample_pyramid(asphalt, a_starts, a_sizes, a_res, gx, gy, fp, asph, tmp)
                        sampled = True
                    a = dx * roads[i, 4] + dy * roads[i, 5]
                    for c in range(3):
                        surf[c] = asph[c]
                    if roads[i, 7] != 0.0:
                        e = _cov(abs(s) - (roads[i, 6] / 2.0 - 0.35), 0.08, fp)
                        for c in range(3):
                            surf[c] = surf[c] * (1 - e) + white[c] * e
                    for j in range(int(roads[i, 8])):
                        m = _cov(s - road_offs[i, j], 0.075, fp)
                        if roads[i, 10] != 0.0:
                            m = m * _cov((a % 9.0) - 1.5, 1.5, fp)
                        for c in range(3):
                            mc = yellow[c] if roads[i, 9] != 0.0 else white[c]
                            surf[c] = surf[c] * (1 - m) + mc * m
                    for c in range(3):
                        col[c] = col[c] * (1 - cov) + surf[c] * cov
                for i in range(n_lots):
                    dx, dy = gx - lots[i, 0], gy - lots[i, 1]
                    a = dx * lots[i, 2] + dy * lots[i, 3]
                    s = dx * lots[i, 4] + dy * lots[i, 5]
                    length, lw, depth, stall = lots[i, 6], lots[i, 7], lots[i, 8], lots[i, 9]
                    cov = _cov(a, length / 2, fp) * _cov(s, lw / 2, fp)
                    if cov == 0.0:
                        continue
                    if not sampled:
                        _sample_pyramid(asphalt, a_starts, a_sizes, a_res, gx, gy, fp, asph, tmp)
                        sampled = True
                    row = abs(abs(s) - (lw / 2 - depth / 2))
                    in_row = _cov(row, depth / 2, fp)
                    sep = _cov(((a + length / 2) % stall) - stall / 2, stall / 2 - 0.07, fp)
                    m = in_row * (1 - sep)
                    for c in range(3):
                        sc = asph[c] * (1 - m) + white[c] * m
                        col[c] = col[c] * (1 - cov) + sc * cov
            # haze, shadow, clip, truncate
            haze = F32(1.0 - math.exp(-t / 350.0))
            for c in range(3):
                if wide:
                    x = (col[c] * F32(F32(1.0) - haze) + F32(haze32[c] * haze)) * dark
                else:
                    g = F32(F32(F32(col[c]) * F32(F32(1.0) - haze)) + F32(haze32[c] * haze))
                    x = np.float64(F32(g * dark))
                out[v, u, c] = np.uint8(min(max(x, 0.0), 255.0))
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
def noise_lut_kernel(img, lut, z, sigma):
    """``clip(lut[c, img] + float32(0 + σ z), 0, 255)`` truncated to uint8 (``img`` uint8, no blur)."""
    h, w = img.shape[0], img.shape[1]
    out = np.empty((h, w, 3), np.uint8)
    for v in range(h):
        for u in range(w):
            for c in range(3):
                x = lut[c, img[v, u, c]] + np.float64(F32(0.0 + sigma * z[v, u, c]))
                out[v, u, c] = np.uint8(min(max(x, 0.0), 255.0))
    return out


@njit(cache=True, nogil=True)
def noise_kernel(f, z, sigma):
    """``clip(f + float32(0 + σ z), 0, 255)`` truncated to uint8 (``f`` the blurred float32 frame)."""
    h, w = f.shape[0], f.shape[1]
    out = np.empty((h, w, 3), np.uint8)
    for v in range(h):
        for u in range(w):
            for c in range(3):
                x = np.float64(f[v, u, c]) + np.float64(F32(0.0 + sigma * z[v, u, c]))
                out[v, u, c] = np.uint8(min(max(x, 0.0), 255.0))
    return out


# ---------------------------------------------------------------------------------------------------------
# Python-facing wrappers


def _packed(tb: TextureBank, kind: str, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The packed pyramid ``tb.<kind>[i]``, cached on the bank."""
    cache = tb.__dict__.setdefault("_packed", {})
    key = (kind, i)
    hit = cache.get(key)
    if hit is None:
        hit = cache[key] = pack_pyramid(getattr(tb, kind)[i])
    return hit


def paint_ground_u8(
    view: View, intr: CameraIntrinsics, tb: TextureBank, layout: WorldLayout, shadow: np.ndarray
) -> np.ndarray:
    """``clip(paint_ground(...) * (1 - 0.5 shadow), 0, 255).astype(uint8)`` in one compiled pass."""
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
    z = rng.standard_normal(img.shape)  # rng.normal(0, σ, shape) is 0 + σ · this, bit for bit
    if f is None:
        return noise_lut_kernel(img, lut, z, float(sigma))
    return noise_kernel(np.ascontiguousarray(f, np.float32), z, float(sigma))
