"""Synthetic camera: renders RGB frames of ground vehicles seen from a reconnaissance quadrotor.

numpy + OpenCV (+ numba kernels where installed), CPU only, deterministic for a seed. Used (a) as a training-data generator for the
default YOLOv5s detector (YOLO-format labels + true vehicle positions per frame) and (b) by the simulator's
optional render→detect path (:func:`render_targets` / :class:`SyntheticCamera`).

How a frame is made (``docs/design.md`` §2 conventions: NED world, ground at ``z = 0``, OpenCV camera
frame), module by module:

1. **Ground** (``ground``, ``textures``, ``view``). Every pixel's ray ``r_w = R_wc K⁻¹ [u, v, 1]`` is
   intersected with ``z = 0``. The ground point selects a procedural texture: grass / dry grass / dirt
   (periodic FFT noise tiles, sampled with a mip pyramid so distant ground does not alias), asphalt roads
   with dashed centre lines and edge lines, parking lots with stall lines. Rays above the horizon get a sky
   gradient; far ground fades into haze.
2. **Shadows** (``shadows``). Every object's silhouette cast along the sun direction onto ``z = 0``,
   darkened.
3. **Objects** (``order``, ``shapes``, ``raster``), painter's order (far → near): vehicles (car, truck, bus)
   and sheds as shaded 3-D boxes (the 8 corners projected by the camera model, visible faces only, Lambert
   shading, near-plane clipping), with glass/windshield/wheel-strip decorations; trees as shaded blobs.
4. **Camera effects** (``effects``): exposure/white-balance jitter, blur, sensor noise.

The ground (1, 2's darkening) and the camera effects (4) run as numba kernels where numba is installed
(``compiled``: the same images to rounding, ``docs/performance.md`` "Synthetic camera"); the numpy modules
stay the reference and the fallback (``SyntheticCamera(compiled=False)``).

Labels (``labels``) come from an id buffer drawn in the same order: a vehicle's box is the extent of its
*visible* pixels; vehicles less than ``min_visible`` visible (occluded / truncated) or smaller than
``min_box_px`` are not labelled. Images are BGR ``uint8`` (OpenCV's order), like a real camera frame read by
OpenCV.

``scene`` holds the data types, ``synthetic_camera`` the :class:`SyntheticCamera` that runs the steps above,
``layout`` the random poses, vehicles and layouts, ``oneshot`` the one-call API and ``dataset`` the data-set
writer.
"""

from .dataset import generate_dataset
from .layout import random_layout, random_vehicle, sample_pose
from .oneshot import render_frame, render_targets
from .scene import (
    CLASS_NAMES,
    Lot,
    Pose,
    RenderedLabel,
    RenderResult,
    Road,
    Shed,
    Tree,
    VehicleTarget,
    WorldLayout,
)
from .synthetic_camera import SyntheticCamera

__all__ = [
    "CLASS_NAMES",
    "Lot",
    "Pose",
    "RenderResult",
    "RenderedLabel",
    "Road",
    "Shed",
    "SyntheticCamera",
    "Tree",
    "VehicleTarget",
    "WorldLayout",
    "generate_dataset",
    "random_layout",
    "random_vehicle",
    "render_frame",
    "render_targets",
    "sample_pose",
]
