"""``SyntheticCamera``: renders one frame of a world layout plus vehicles from a quadrotor pose (ground,
shadows, objects in painter's order with an id buffer, labels, camera effects)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from encircle.perception.camera import CameraIntrinsics, CameraMount

from . import compiled as _compiled
from .effects import camera_effects
from .ground import paint_ground
from .labels import frame_labels
from .order import item_footprints, painter_order, scene_items
from .raster import draw_faces, draw_tree
from .scene import RenderResult, VehicleTarget, WorldLayout
from .shadows import shadow_mask
from .shapes import Face, shed_faces, vehicle_parts
from .textures import TextureBank
from .view import View

_OCCLUDER_ID = 65535  # id-buffer value of sheds and trees


class SyntheticCamera:
    """Renders frames of a :class:`WorldLayout` plus vehicles from a quadrotor pose.

    ``seed`` fixes the texture bank; layouts, vehicle colours and camera noise take their own generators,
    so the same ``(seed, layout, vehicles, pose, noise_seed)`` always gives the same image.

    ``compiled``: paint the ground and apply the camera effects with the numba kernels of
    :mod:`~encircle.perception.render.compiled` (default where numba is installed) instead of the numpy
    reference; the images agree to rounding (a few pixels in a million one grey level apart). The ground
    kernel is used only where it reproduces this OpenCV's ``remap`` (>= 4.11), see ``compiled_ground``.
    """

    def __init__(
        self,
        intr: CameraIntrinsics | None = None,
        mount: CameraMount | None = None,
        seed: int = 0,
        layout: WorldLayout | None = None,
        min_box_px: float = 10.0,
        min_visible: float = 0.35,
        textures: TextureBank | None = None,
        compiled: bool | None = None,
    ):
        self.intr = intr or CameraIntrinsics.from_fov(640, 480, 70.0)
        self.mount = mount or CameraMount()
        self.seed = int(seed)
        self.textures = textures if textures is not None else TextureBank(self.seed)
        self.layout = layout if layout is not None else WorldLayout()
        self.min_box_px = float(min_box_px)
        self.min_visible = float(min_visible)
        self.compiled = _compiled.HAVE_NUMBA if compiled is None else bool(compiled) and _compiled.HAVE_NUMBA
        self.compiled_ground = self.compiled and _compiled.remap_matches_cv2()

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
        view = View(pos_ned, euler, self.intr, self.mount)
        W, H = self.intr.width, self.intr.height
        shadow = shadow_mask(view, layout, vehicles)
        if self.compiled_ground:
            img = _compiled.paint_ground_u8(view, self.intr, self.textures, layout, shadow)
        else:
            img = paint_ground(view, self.intr, self.textures, layout)
            img *= (1.0 - 0.5 * shadow)[..., None]
            img = np.clip(img, 0, 255).astype(np.uint8)
            img = np.ascontiguousarray(img)
        idbuf = np.zeros((H, W), np.uint16)

        items = scene_items(view.centre, vehicles, layout)
        items = painter_order(items, item_footprints(vehicles, layout, items), view.centre)
        parts_cache: dict[int, list[dict[str, Face]]] = {}
        for _, kind, k in items:
            if kind == "v":
                parts = vehicle_parts(vehicles[k], np.random.default_rng([self.seed, k]))
                parts_cache[k] = parts
                for faces in parts:
                    draw_faces(img, idbuf, view, faces, layout, k + 1)
            elif kind == "s":
                draw_faces(img, idbuf, view, shed_faces(layout.sheds[k]), layout, _OCCLUDER_ID)
            else:
                draw_tree(img, idbuf, view, layout.trees[k], layout, _OCCLUDER_ID)

        labels = frame_labels(view, vehicles, parts_cache, idbuf, self.min_box_px, self.min_visible)
        if noise_seed is not None:
            fx = _compiled.camera_effects_compiled if self.compiled else camera_effects
            img = fx(img, np.random.default_rng(noise_seed), **(effects or {}))
        return RenderResult(image=img, labels=labels)
