"""The compiled (numba) ground painting and camera effects give the numpy reference's images to rounding and
the same labels (perception/render/compiled.py). The detector was trained on the reference's images."""

import math

import numpy as np
import pytest

from encircle.perception.camera import CameraIntrinsics, CameraMount
from encircle.perception.render import (
    Lot,
    Road,
    SyntheticCamera,
    VehicleTarget,
    WorldLayout,
    random_layout,
    sample_pose,
)
from encircle.perception.render import compiled as rc
from encircle.perception.render.effects import camera_effects
from encircle.perception.render.textures import TextureBank

pytestmark = pytest.mark.skipif(not rc.HAVE_NUMBA, reason="numba (the fast extra) not installed")

INTR = CameraIntrinsics.from_fov(640, 480, 70.0)


@pytest.fixture(scope="module")
def bank():
    return TextureBank(3)


def _diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    assert a.shape == b.shape and a.dtype == b.dtype == np.uint8
    return np.abs(a.astype(np.int16) - b.astype(np.int16))


def _assert_close(a: np.ndarray, b: np.ndarray) -> None:
    """At most 2 grey levels anywhere, and differing pixels (any amount) at most 0.1 % of the values."""
    d = _diff(a, b)
    assert d.max() <= 2, d.max()
    assert (d > 0).mean() <= 1e-3, (d > 0).mean()


def _pair(bank, mount):
    ref = SyntheticCamera(INTR, mount, seed=3, textures=bank, compiled=False)
    new = SyntheticCamera(INTR, mount, seed=3, textures=bank, compiled=True)
    assert new.compiled and not ref.compiled
    if not new.compiled_ground:
        pytest.skip("this OpenCV's remap quantises its weights (< 4.11): the ground stays numpy")
    return ref, new


def _scenes():
    """Random training-set scenes (roads, lots, sheds, trees, vehicles), the recon agent's frame (empty layout,
    one car), a view with the horizon (sky) and a hand-made layout with every road / lot feature."""
    out = []
    for k in range(6):
        rng = np.random.default_rng(100 + k)
        pose = sample_pose(rng)
        lay, veh = random_layout(rng, pose, INTR)
        out.append((f"random{k}", CameraMount(pose.tilt_deg), pose.pos_ned, pose.euler, veh, lay))
    car = [VehicleTarget((25.0, 2.0, 0.0), 0.3, 4.5, 1.8, 1.5, 0)]
    out.append(("recon", CameraMount(), (0.0, 0.0, -16.0), (0.0, 0.0, 0.0), car, WorldLayout()))
    roads = [
        Road(np.array([20.0, -3.0]), 0.2, 7.0),
        Road(np.array([30.0, 5.0]), 1.4, 12.0, centre_dashed=False, centre_yellow=True, lanes=4),
        Road(np.array([15.0, 8.0]), -0.6, 4.0, edge_lines=False, lanes=1),
    ]
    lay = WorldLayout(
        roads=roads, lots=[Lot(np.array([24.0, -12.0]), 0.5, 30.0, 16.0)], grass_variant=2, asphalt_variant=1,
        grass_tint=(0.9, 1.05, 1.1), macro_seed_offset=(37.0, -120.0),
    )  # fmt: skip
    veh = [VehicleTarget((24.0, -12.0, 0.0), 0.5, 4.4, 1.8, 1.5, 0), VehicleTarget((20.0, -3.0, 0.0), 0.2, 7.5, 2.4, 3.2, 1)]
    out.append(("features", CameraMount(40.0), (0.0, 0.0, -12.0), (0.0, 0.0, 0.3), veh, lay))
    out.append(("horizon", CameraMount(30.0), (3.0, -2.0, -8.0), (0.05, math.radians(8.0), 2.0), veh, lay))
    return out


SCENES = _scenes()


@pytest.mark.parametrize("scene", SCENES, ids=[s[0] for s in SCENES])
@pytest.mark.parametrize("noise_seed", [None, 11])
def test_compiled_render_equals_numpy_render(bank, scene, noise_seed):
    name, mount, pos, eul, veh, lay = scene
    ref, new = _pair(bank, mount)
    a = ref.render(pos, eul, veh, layout=lay, noise_seed=noise_seed)
    b = new.render(pos, eul, veh, layout=lay, noise_seed=noise_seed)
    _assert_close(a.image, b.image)
    assert repr(a.labels) == repr(b.labels)  # (repr: NaN boxes of unseen vehicles compare unequal)


def test_scenes_cover_sky_roads_lots_and_labels():
    """The scenes above exercise every branch of the ground kernel."""
    assert any(s[5].roads for s in SCENES) and any(s[5].lots for s in SCENES)
    assert any(s[5].sheds for s in SCENES) and any(s[5].trees for s in SCENES)
    assert any(s[5].roads and any(r.lanes > 2 for r in s[5].roads) for s in SCENES)
    cam = SyntheticCamera(INTR, CameraMount(30.0), seed=3, compiled=True)
    _, mount, pos, eul, veh, lay = SCENES[-1]
    img = cam.render(pos, eul, veh, layout=lay, noise_seed=None).image
    top = img[:5].reshape(-1, 3).mean(axis=0)
    assert top[0] > top[1] - 5  # sky in view


def test_compiled_effects_equal_numpy_effects_on_every_branch():
    """Many noise seeds: blur / no blur / motion blur branches, several strengths; ``rng`` draws identical."""
    img = np.random.default_rng(0).integers(0, 256, (120, 160, 3), dtype=np.uint8)
    worst, frac = 0, 0.0
    for seed in range(40):
        for strength in (0.0, 1.0, 1.6):
            r1, r2 = np.random.default_rng(seed), np.random.default_rng(seed)
            a = camera_effects(img, r1, strength)
            b = rc.camera_effects_compiled(img, r2, strength)
            d = _diff(a, b)
            worst, frac = max(worst, int(d.max())), max(frac, float((d > 0).mean()))
            assert r1.random() == r2.random()  # the generators are in the same state afterwards
    assert worst <= 1 and frac <= 1e-3, (worst, frac)


def test_bilinear_matches_cv2_remap():
    """The kernel's texture sampling is ``cv2.remap(INTER_LINEAR, BORDER_WRAP)`` at one level (at wrapped
    coordinates of any sign, as the ground's), and the probe that enables the ground kernel says so."""
    import cv2

    if not rc.remap_matches_cv2():
        pytest.skip("this OpenCV's remap quantises its weights (< 4.11)")

    rng = np.random.default_rng(1)
    tex = rng.uniform(0, 255, (64, 64, 3)).astype(np.float32)
    gx = rng.uniform(-500.0, 500.0, (30, 40))
    gy = rng.uniform(-500.0, 500.0, (30, 40))
    res, n = 0.06, 64
    mx = np.mod(gy / res, n).astype(np.float32)
    my = np.mod(gx / res, n).astype(np.float32)
    want = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    flat, starts, sizes = rc.pack_pyramid([tex])
    hits = np.zeros((gx.size, 8))  # lod 0
    hits[:, 4], hits[:, 5], hits[:, 7] = mx.ravel(), my.ravel(), 1.0
    g = np.empty((gx.size, 3), np.float32)
    rc._level_kernel(flat, starts, sizes, hits, False, g)
    np.testing.assert_array_equal(g.reshape(want.shape), want)  # OpenCV >= 4.11: float lerp with FMAs
