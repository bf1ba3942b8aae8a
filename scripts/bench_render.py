"""Cost of one 640×480 ``SyntheticCamera.render``: the numpy reference vs the compiled (numba) ground and
camera effects, interleaved in the same run (docs/performance.md, "Synthetic camera").

    PYTHONPATH=src python scripts/bench_render.py [--frames 20]

Scenes: ``recon`` is what the reconnaissance agent's frame source renders (empty layout, one car,
pose (0, 0, -16), camera noise on); ``layouts`` are random training-set scenes (roads, lots, sheds, trees,
vehicles). Prints ms per frame (median of the frames) and the ratio, plus the ground / effects steps alone.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from encircle.perception.camera import CameraIntrinsics, CameraMount
from encircle.perception.render import SyntheticCamera, VehicleTarget, random_layout, sample_pose
from encircle.perception.render import compiled as rc
from encircle.perception.render.effects import camera_effects
from encircle.perception.render.ground import paint_ground
from encircle.perception.render.shadows import shadow_mask
from encircle.perception.render.textures import TextureBank
from encircle.perception.render.view import View


def _ms(fn, n: int) -> float:
    out = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return 1e3 * statistics.median(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=20)
    args = ap.parse_args()
    n = args.frames
    intr = CameraIntrinsics.from_fov(640, 480, 70.0)
    tb = TextureBank(3)
    car = [VehicleTarget((25.0, 2.0, 0.0), 0.3, 4.5, 1.8, 1.5, 0)]
    scenes = [("recon", CameraMount(), (0.0, 0.0, -16.0), (0.0, 0.0, 0.0), car, None)]
    rng = np.random.default_rng(7)
    for _ in range(3):
        pose = sample_pose(rng)
        lay, veh = random_layout(rng, pose, intr)
        scenes.append(("layouts", CameraMount(pose.tilt_deg), pose.pos_ned, pose.euler, veh, lay))
    print(f"load {os.getloadavg()[0]:.2f} (1 min); {n} frames per figure, median; numba {rc.HAVE_NUMBA}")
    rows: dict[str, list[tuple[float, float]]] = {}
    for name, mount, pos, eul, veh, lay in scenes:
        ref = SyntheticCamera(intr, mount, seed=3, textures=tb, compiled=False)
        new = SyntheticCamera(intr, mount, seed=3, textures=tb, compiled=True)
        new.render(pos, eul, veh, layout=lay)  # compile / load the kernels
        t_ref = _ms(lambda: ref.render(pos, eul, veh, layout=lay, noise_seed=1), n)
        t_new = _ms(lambda: new.render(pos, eul, veh, layout=lay, noise_seed=1), n)
        rows.setdefault(name, []).append((t_ref, t_new))
        if name == "recon":
            view = View(pos, eul, intr, mount)
            layout = lay or ref.layout
            sh = shadow_mask(view, layout, veh)
            img = new.render(pos, eul, veh, layout=lay, noise_seed=None).image

            def ground_np():
                g = paint_ground(view, intr, tb, layout)
                g *= (1.0 - 0.5 * sh)[..., None]
                np.clip(g, 0, 255).astype(np.uint8)

            parts = [
                ("ground (+ shadow, uint8)", ground_np, lambda: rc.paint_ground_u8(view, intr, tb, layout, sh)),
                ("camera effects", lambda: camera_effects(img, np.random.default_rng(1)),
                 lambda: rc.camera_effects_compiled(img, np.random.default_rng(1))),
            ]  # fmt: skip
            for label, f_ref, f_new in parts:
                a, b = _ms(f_ref, n), _ms(f_new, n)
                print(f"  recon {label:26s} numpy {a:7.1f} ms   compiled {b:6.1f} ms   ×{a / b:5.1f}")
    for name, rs in rows.items():
        a = statistics.mean(r[0] for r in rs)
        b = statistics.mean(r[1] for r in rs)
        print(f"{name:8s} render (whole frame, {len(rs)} scene(s))   numpy {a:7.1f} ms   compiled {b:6.1f} ms   ×{a / b:5.1f}")
    print(f"load {os.getloadavg()[0]:.2f} (1 min) at the end")


if __name__ == "__main__":
    main()
