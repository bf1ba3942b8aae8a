"""Cost of one 640×480 ``SyntheticCamera.render``: the numpy reference vs the compiled (numba) ground and
camera effects, interleaved in the same run (docs/performance.md, "Synthetic camera").

    PYTHONPATH=src python scripts/bench_render.py [--frames 20] [--cv2-threads 1]

Scenes: ``recon`` is what the reconnaissance agent's frame source renders (empty layout, one car,
pose (0, 0, -16), camera noise on); ``layouts`` are random training-set scenes (roads, lots, sheds, trees,
vehicles). Prints ms per frame (median of the frames; CPU time of the process and wall time) and the ratios, plus the ground / effects steps alone.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import cv2
import numpy as np

from encircle.perception.camera import CameraIntrinsics, CameraMount
from encircle.perception.render import SyntheticCamera, VehicleTarget, random_layout, sample_pose
from encircle.perception.render import compiled as rc
from encircle.perception.render.effects import camera_effects
from encircle.perception.render.ground import paint_ground
from encircle.perception.render.shadows import shadow_mask
from encircle.perception.render.textures import TextureBank
from encircle.perception.render.view import View


def _ms(fn, n: int) -> tuple[float, float]:
    """Median ``(CPU time of the process, wall time)`` per call, ms. The CPU time counts all threads (cv2's
    ``remap`` / ``GaussianBlur`` use a pool); on the shared 2-core machine the wall time also counts the time
    other processes hold the cores."""
    cpu, wall = [], []
    for _ in range(n):
        t, w = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - t)
        wall.append(time.perf_counter() - w)
    return 1e3 * statistics.median(cpu), 1e3 * statistics.median(wall)


def _row(label: str, a: tuple[float, float], b: tuple[float, float]) -> str:
    return (
        f"{label:34s} numpy {a[0]:6.1f} CPU {a[1]:6.1f} wall   compiled {b[0]:5.1f} CPU {b[1]:5.1f} wall"
        f"   ×{a[0] / b[0]:4.1f} CPU ×{a[1] / b[1]:4.1f} wall"
    )


def _scene(intr, tb, mount, pos, eul, veh, lay, n: int, parts: bool):
    """Whole-frame ms per frame, numpy vs compiled (and, with ``parts``, the ground and effects steps)."""
    ref = SyntheticCamera(intr, mount, seed=3, textures=tb, compiled=False)
    new = SyntheticCamera(intr, mount, seed=3, textures=tb, compiled=True)
    new.render(pos, eul, veh, layout=lay)  # compile / load the kernels
    t_ref = _ms(lambda: ref.render(pos, eul, veh, layout=lay, noise_seed=1), n)
    t_new = _ms(lambda: new.render(pos, eul, veh, layout=lay, noise_seed=1), n)
    if parts:
        view = View(pos, eul, intr, mount)
        layout = lay or ref.layout
        sh = shadow_mask(view, layout, veh)
        img = new.render(pos, eul, veh, layout=lay, noise_seed=None).image

        def ground_np():
            g = paint_ground(view, intr, tb, layout)
            g *= (1.0 - 0.5 * sh)[..., None]
            np.clip(g, 0, 255).astype(np.uint8)

        steps = [
            ("ground (+ shadow, uint8)", ground_np, lambda: rc.paint_ground_u8(view, intr, tb, layout, sh)),
            ("camera effects", lambda: camera_effects(img, np.random.default_rng(1)),
             lambda: rc.camera_effects_compiled(img, np.random.default_rng(1))),
        ]  # fmt: skip
        for label, f_ref, f_new in steps:
            print(_row(f"  recon: {label}", _ms(f_ref, n), _ms(f_new, n)))
    return t_ref, t_new


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--cv2-threads", type=int, default=None, help="cv2.setNumThreads (1: every step on one thread)")
    args = ap.parse_args()
    if args.cv2_threads is not None:
        cv2.setNumThreads(args.cv2_threads)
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
    print(
        f"load {os.getloadavg()[0]:.2f} (1 min); {n} frames per figure, median, ms; numba {rc.HAVE_NUMBA}, "
        f"cv2 threads {cv2.getNumThreads()}"
    )
    rows: dict[str, list[tuple[float, float]]] = {}
    for name, mount, pos, eul, veh, lay in scenes:
        rows.setdefault(name, []).append(_scene(intr, tb, mount, pos, eul, veh, lay, n, parts=name == "recon"))
    for name, rs in rows.items():
        a = tuple(statistics.mean(r[0][i] for r in rs) for i in (0, 1))
        b = tuple(statistics.mean(r[1][i] for r in rs) for i in (0, 1))
        print(_row(f"{name}: render, {len(rs)} scene(s)", a, b))
    print(f"load {os.getloadavg()[0]:.2f} (1 min) at the end")


if __name__ == "__main__":
    main()
