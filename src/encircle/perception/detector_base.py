"""Detector interface (docs/design.md §3.6): what every detector returns, and the call it answers.

A detector takes one *frame or view* and returns a list of :class:`Detection`. What a frame is depends on
the detector: an image ``(H, W, 3) uint8`` (BGR, OpenCV order, unless the detector is told otherwise) for an image detector (e.g. the YOLOv5s ONNX detector in
``perception/yolo_onnx.py``), or a :class:`~encircle.perception.camera_detector.CameraView` (true pose and
targets) for the camera-model detector. Per detection (paper Section 3.3): class, confidence, box, and the
box-centre pixel ``(u, v)`` that goes into localization (Eq. 37).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["PIXEL_EDGE_OFFSET", "Detection", "Detector", "DetectorBase", "detections_to_arrays"]

#: pixel-edge coordinates (the image spans ``[0, W]``; YOLO labels and outputs) + this = pixel-centre
#: coordinates (pixel ``i``'s centre at ``i``; OpenCV, the camera model, the synthetic camera)
PIXEL_EDGE_OFFSET = -0.5


@dataclass(frozen=True)
class Detection:
    """One detection in image pixels (OpenCV convention: u right, v down, origin top-left, pixel ``(i, j)``'s
    *centre* at ``(i, j)`` — the convention of the camera model, :mod:`encircle.perception.camera`, and of the
    synthetic camera's rays and rasterizer).

    ``box_xyxy`` is ``(x1, y1, x2, y2)``; ``center_uv`` is the pixel fed to localization — for an image
    detector the box centre, for the camera-model detector the (noisy) projection of the target's centre.
    ``target_id`` is the true target id in simulation (``None`` for false alarms and real images).

    Boxes in *pixel-edge* coordinates (YOLO labels and network outputs: the image spans ``[0, W] × [0, H]``,
    pixel ``i`` covers ``[i, i + 1]``) are half a pixel right of and below these:
    :meth:`from_box` with ``pixel_edges=True`` converts them (:data:`PIXEL_EDGE_OFFSET`).
    """

    class_id: int
    class_name: str
    confidence: float
    box_xyxy: tuple[float, float, float, float]
    center_uv: tuple[float, float]
    target_id: int | None = None

    @classmethod
    def from_box(
        cls,
        class_id: int,
        class_name: str,
        confidence: float,
        box_xyxy: tuple[float, float, float, float] | np.ndarray,
        target_id: int | None = None,
        pixel_edges: bool = False,
    ) -> Detection:
        """Detection whose centre pixel is the box centre (what YOLOv5 post-processing gives).
        ``pixel_edges``: the box is in pixel-edge coordinates (a YOLO network's output, a YOLO label):
        shifted by :data:`PIXEL_EDGE_OFFSET` into the camera model's pixel-centre coordinates (class
        docstring; unconverted, the box centre of a car seen from 16 m at 45° localizes ~3.5 cm too near
        the camera, measured)."""
        o = PIXEL_EDGE_OFFSET if pixel_edges else 0.0
        x1, y1, x2, y2 = (float(b) + o for b in box_xyxy)
        return cls(
            int(class_id), str(class_name), float(confidence), (x1, y1, x2, y2), ((x1 + x2) / 2.0, (y1 + y2) / 2.0), target_id
        )

    @property
    def is_false_alarm(self) -> bool:
        """True for a simulated false alarm / any detection not tied to a true target."""
        return self.target_id is None

    @property
    def box_wh(self) -> tuple[float, float]:
        x1, y1, x2, y2 = self.box_xyxy
        return (x2 - x1, y2 - y1)


@runtime_checkable
class Detector(Protocol):
    """Anything with ``detect(frame_or_view) -> list[Detection]``."""

    def detect(self, frame_or_view: Any) -> list[Detection]: ...


class DetectorBase(ABC):
    """Optional base class for detectors (implementing :class:`Detector` structurally is enough)."""

    class_names: tuple[str, ...] = ()

    @abstractmethod
    def detect(self, frame_or_view: Any) -> list[Detection]:
        """Run the detector on one frame (image) or view (simulated camera state)."""

    def __call__(self, frame_or_view: Any) -> list[Detection]:
        return self.detect(frame_or_view)


def detections_to_arrays(dets: list[Detection]) -> dict[str, np.ndarray]:
    """Structure-of-arrays view: ``center_uv (M, 2)``, ``box_xyxy (M, 4)``, ``confidence (M,)``,
    ``class_id (M,)``, ``target_id (M,)`` (−1 where ``None``)."""
    m = len(dets)
    return {
        "center_uv": np.array([d.center_uv for d in dets], dtype=float).reshape(m, 2),
        "box_xyxy": np.array([d.box_xyxy for d in dets], dtype=float).reshape(m, 4),
        "confidence": np.array([d.confidence for d in dets], dtype=float).reshape(m),
        "class_id": np.array([d.class_id for d in dets], dtype=int).reshape(m),
        "target_id": np.array([-1 if d.target_id is None else d.target_id for d in dets], dtype=int).reshape(m),
    }
