"""YOLOv5s detector run by onnxruntime (docs/design.md §3.6): letterbox → ONNX → decode → class-wise NMS → pixels.

Works with the model the project ships (``models/yolov5s-synthetic/``) and with users' own exports:

* **YOLOv5 export** (github.com/ultralytics/yolov5 ``export.py``): output ``[1, N, 5 + nc]``, rows
  ``(cx, cy, w, h, objectness, class scores…)``; score = objectness × class score.
* **Ultralytics anchor-free export** (``ultralytics`` package, YOLOv5u/v8/11 heads; what
  ``scripts/train_detector.py`` produces): output ``[1, 4 + nc, N]``, columns ``(cx, cy, w, h, class
  scores…)``; score = class score.

**Layout auto-detection** (``layout="auto"``): the anchor axis ``N`` is always the long one (thousands of
candidates, e.g. 3549 at 416 px for a stride-8/16/32 head) and the attribute axis the short one. So for an
output ``[1, A, B]``: ``A < B`` → anchor-free ``[1, 4 + nc, N]`` with ``nc = A − 4``; ``A > B`` → YOLOv5
``[1, N, 5 + nc]`` with ``nc = B − 5``. When class names are known (argument or ONNX metadata ``names``), the
detected ``nc`` must match them, otherwise the detector raises with a message; pass ``layout="yolov5"`` or
``"anchor_free"`` to force one.

Pre-processing follows YOLOv5/Ultralytics exactly: letterbox (keep aspect ratio, scale to fit, pad with
grey 114 to the model's square input, which is a multiple of the stride 32), BGR→RGB (frames are OpenCV
BGR by default; ``input_format="rgb"`` for RGB frames), ``/255``, NCHW, the model's input dtype.
Nothing is downloaded: the model path must exist.
"""

from __future__ import annotations

import ast
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from encircle.perception.detector_base import Detection, DetectorBase

__all__ = [
    "LetterboxInfo",
    "letterbox",
    "unletterbox_boxes",
    "nms",
    "decode_yolov5",
    "decode_anchor_free",
    "decode_output",
    "detect_layout",
    "YoloOnnxDetector",
    "preprocess",
    "DEFAULT_MODEL_DIR",
    "default_model_path",
    "ModelLoadError",
]


class ModelLoadError(ValueError):
    """A detector model that cannot be used: missing, not an ONNX file onnxruntime can load, or not a
    YOLO-format network (one image input, one ``(1, A, B)`` output). The message names the file and why."""


#: Where the project's default model lives: package data (``encircle/models/yolov5s-synthetic``), so a
#: wheel install carries it; ``models/`` at the repository root links there.
DEFAULT_MODEL_DIR = Path(__file__).resolve().parents[1] / "models" / "yolov5s-synthetic"


def default_model_path(int8: bool = True) -> Path:
    """The shipped model: the int8 (static quantization, decode kept fp32) file by default, else the fp32 one."""
    return DEFAULT_MODEL_DIR / ("yolov5s-synthetic-int8.onnx" if int8 else "yolov5s-synthetic.onnx")


_MAX_WH = 7680.0  # class offset for class-wise NMS (larger than any box coordinate)


@dataclass(frozen=True)
class LetterboxInfo:
    """How an image was letterboxed: ``x_lb = x · ratio + pad_x`` (same for y)."""

    ratio: float
    pad_x: float
    pad_y: float
    orig_w: int
    orig_h: int
    new_w: int
    new_h: int


def letterbox(
    img: np.ndarray, new_shape: int | tuple[int, int] = 416, color=(114, 114, 114), stride: int = 32, scaleup: bool = True
) -> tuple[np.ndarray, LetterboxInfo]:
    """Resize keeping the aspect ratio and pad to ``new_shape`` (``(h, w)`` or square side, rounded up to a
    multiple of ``stride``), like YOLOv5's ``letterbox(auto=False)``."""
    if isinstance(new_shape, int):
        new_shape = (new_shape, new_shape)
    th, tw = (int(np.ceil(s / stride) * stride) for s in new_shape)
    h, w = img.shape[:2]
    r = min(th / h, tw / w)
    if not scaleup:
        r = min(r, 1.0)
    nw, nh = int(round(w * r)), int(round(h * r))
    dw, dh = (tw - nw) / 2.0, (th - nh) / 2.0
    if (w, h) != (nw, nh):
        img = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_LINEAR)
    top, bottom = int(round(dh - 0.1)), int(round(dh + 0.1))
    left, right = int(round(dw - 0.1)), int(round(dw + 0.1))
    out = cv2.copyMakeBorder(img, top, bottom, left, right, cv2.BORDER_CONSTANT, value=color)
    return out, LetterboxInfo(float(r), float(left), float(top), int(w), int(h), int(tw), int(th))


def unletterbox_boxes(boxes_xyxy: np.ndarray, info: LetterboxInfo, clip: bool = True) -> np.ndarray:
    """Map boxes ``(M, 4)`` from letterboxed pixels back to the original image."""
    b = np.array(boxes_xyxy, dtype=float, copy=True).reshape(-1, 4)
    b[:, [0, 2]] = (b[:, [0, 2]] - info.pad_x) / info.ratio
    b[:, [1, 3]] = (b[:, [1, 3]] - info.pad_y) / info.ratio
    if clip:
        b[:, [0, 2]] = b[:, [0, 2]].clip(0, info.orig_w)
        b[:, [1, 3]] = b[:, [1, 3]].clip(0, info.orig_h)
    return b


def preprocess(
    img: np.ndarray, size: int | tuple[int, int] = 416, input_format: str = "bgr", dtype=np.float32
) -> tuple[np.ndarray, LetterboxInfo]:
    """Letterbox + channel order → RGB + ``/255`` + NCHW. Returns ``(1, 3, H, W)`` and the letterbox info."""
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) image, got shape {img.shape}")
    lb, info = letterbox(img, size)
    if input_format.lower() == "bgr":
        lb = lb[:, :, ::-1]
    elif input_format.lower() != "rgb":
        raise ValueError("input_format must be 'bgr' or 'rgb'")
    x = np.ascontiguousarray(lb.transpose(2, 0, 1)[None]).astype(dtype) / dtype(255.0)
    return x, info


def xywh2xyxy(b: np.ndarray) -> np.ndarray:
    out = np.empty_like(b)
    out[:, 0] = b[:, 0] - b[:, 2] / 2
    out[:, 1] = b[:, 1] - b[:, 3] / 2
    out[:, 2] = b[:, 0] + b[:, 2] / 2
    out[:, 3] = b[:, 1] + b[:, 3] / 2
    return out


def nms(boxes_xyxy: np.ndarray, scores: np.ndarray, iou_thres: float) -> np.ndarray:
    """Greedy NMS; returns kept indices in descending score order."""
    boxes = np.asarray(boxes_xyxy, dtype=float).reshape(-1, 4)
    scores = np.asarray(scores, dtype=float).reshape(-1)
    order = np.argsort(-scores, kind="stable")
    x1, y1, x2, y2 = boxes.T
    area = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    keep = []
    while order.size:
        i = order[0]
        keep.append(i)
        rest = order[1:]
        xx1 = np.maximum(x1[i], x1[rest])
        yy1 = np.maximum(y1[i], y1[rest])
        xx2 = np.minimum(x2[i], x2[rest])
        yy2 = np.minimum(y2[i], y2[rest])
        inter = np.clip(xx2 - xx1, 0, None) * np.clip(yy2 - yy1, 0, None)
        iou = inter / (area[i] + area[rest] - inter + 1e-9)
        order = rest[iou <= iou_thres]
    return np.asarray(keep, dtype=int)


def _finish(boxes_xywh, scores, cls, conf_thres, iou_thres, max_det, agnostic):
    m = scores > conf_thres
    boxes = xywh2xyxy(np.asarray(boxes_xywh, float)[m])
    scores, cls = scores[m], cls[m]
    if boxes.shape[0] == 0:
        return np.zeros((0, 4)), np.zeros(0), np.zeros(0, int)
    if boxes.shape[0] > 30000:
        top = np.argsort(-scores)[:30000]
        boxes, scores, cls = boxes[top], scores[top], cls[top]
    offset = 0.0 if agnostic else cls[:, None].astype(float) * _MAX_WH
    keep = nms(boxes + offset, scores, iou_thres)[:max_det]
    return boxes[keep], scores[keep], cls[keep].astype(int)


def decode_yolov5(
    pred: np.ndarray, conf_thres: float = 0.25, iou_thres: float = 0.45, max_det: int = 300, agnostic: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Original YOLOv5 layout ``(N, 5 + nc)`` (or ``(1, N, 5 + nc)``): score = objectness × class score.
    Returns boxes xyxy (input pixels), scores, class ids, after class-wise NMS."""
    p = np.asarray(pred, dtype=np.float32)
    if p.ndim == 3:
        p = p[0]
    obj = p[:, 4]
    cand = obj > conf_thres  # score ≤ objectness, so this pre-filter is exact
    p = p[cand]
    cls_scores = p[:, 5:] * p[:, 4:5]
    cls = cls_scores.argmax(axis=1) if cls_scores.shape[1] else np.zeros(len(p), int)
    scores = cls_scores[np.arange(len(p)), cls] if cls_scores.shape[1] else p[:, 4]
    return _finish(p[:, :4], scores, cls, conf_thres, iou_thres, max_det, agnostic)


def decode_anchor_free(
    pred: np.ndarray, conf_thres: float = 0.25, iou_thres: float = 0.45, max_det: int = 300, agnostic: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ultralytics anchor-free layout ``(4 + nc, N)`` (or ``(1, 4 + nc, N)``): score = class score."""
    p = np.asarray(pred, dtype=np.float32)
    if p.ndim == 3:
        p = p[0]
    p = p.T  # (N, 4 + nc)
    cls_scores = p[:, 4:]
    cls = cls_scores.argmax(axis=1)
    scores = cls_scores[np.arange(len(p)), cls]
    return _finish(p[:, :4], scores, cls, conf_thres, iou_thres, max_det, agnostic)


def detect_layout(shape: Sequence[int], n_classes: int | None = None) -> tuple[str, int]:
    """``("yolov5" | "anchor_free", nc)`` from an output shape ``(1, A, B)`` (see the module docstring)."""
    shape = tuple(int(s) for s in shape)
    if len(shape) == 2:
        shape = (1,) + shape
    if len(shape) != 3 or shape[0] != 1:
        raise ValueError(f"expected a YOLO output of shape (1, A, B), got {shape}")
    _, a, b = shape
    if a < b:
        layout, nc = "anchor_free", a - 4
    else:
        layout, nc = "yolov5", b - 5
    if nc < 1:
        raise ValueError(f"output shape {shape} leaves no class scores for layout {layout}")
    if n_classes is not None and nc != n_classes:
        raise ValueError(
            f"output shape {shape} read as {layout} gives {nc} classes, but {n_classes} class names are known; "
            "pass layout='yolov5' or layout='anchor_free' explicitly, or fix class_names"
        )
    return layout, nc


def decode_output(
    out: np.ndarray,
    conf_thres=0.25,
    iou_thres=0.45,
    layout: str = "auto",
    n_classes: int | None = None,
    max_det: int = 300,
    agnostic: bool = False,
):
    """Decode either layout (auto-detected unless ``layout`` is given)."""
    out = np.asarray(out)
    if layout == "auto":
        layout, _ = detect_layout(out.shape, n_classes)
    if layout == "yolov5":
        return decode_yolov5(out, conf_thres, iou_thres, max_det, agnostic)
    if layout in ("anchor_free", "ultralytics"):
        return decode_anchor_free(out, conf_thres, iou_thres, max_det, agnostic)
    raise ValueError(f"unknown layout {layout!r}")


def _parse_names(meta: dict) -> tuple[str, ...] | None:
    raw = meta.get("names")
    if not raw:
        return None
    try:
        val = ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        return None
    if isinstance(val, dict):
        return tuple(str(val[k]) for k in sorted(val, key=lambda k: int(k)))
    if isinstance(val, (list, tuple)):
        return tuple(str(v) for v in val)
    return None


class YoloOnnxDetector(DetectorBase):
    """YOLOv5s(-format) ONNX model behind the :class:`~encircle.perception.detector_base.Detector` interface.

    ``detect(image)`` takes an ``(H, W, 3) uint8`` frame (BGR unless ``input_format="rgb"``) and returns
    :class:`Detection` objects in the frame's pixels (box xyxy, centre = box centre), in pixel-centre
    coordinates: the network's boxes are in pixel-edge coordinates (its labels'), shifted by half a pixel
    (:data:`~encircle.perception.detector_base.PIXEL_EDGE_OFFSET`) to the camera model's convention.
    """

    def __init__(
        self,
        model_path: str | Path,
        conf_thres: float = 0.25,
        iou_thres: float = 0.45,
        img_size: int = 416,
        class_names: Sequence[str] | None = None,
        providers: Sequence[str] = ("CPUExecutionProvider",),
        threads: int | None = None,
        layout: str = "auto",
        input_format: str = "bgr",
        max_det: int = 300,
        agnostic_nms: bool = False,
        session=None,
    ):
        """``session``: an already-made ``onnxruntime.InferenceSession`` (or anything with its
        ``get_inputs / get_outputs / get_modelmeta / run`` methods); then ``model_path`` is only a label."""
        path = Path(model_path)
        if session is None:
            import onnxruntime as ort

            if not path.is_file():
                raise ModelLoadError(
                    f"ONNX model not found: {path}. The default model lives in {DEFAULT_MODEL_DIR} "
                    "(produce it with scripts/train_detector.py); nothing is downloaded at run time."
                )
            so = ort.SessionOptions()
            so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
            if threads is not None:
                so.intra_op_num_threads = int(threads)
                so.inter_op_num_threads = 1
                # no busy-waiting worker threads between the operators: on a machine whose cores the other
                # agents need, a spinning pool burns the CPU it saves (measured: 2 threads, 63 ms of CPU per
                # 416 px frame against 32 ms with 1 thread, for no faster a frame beside other processes)
                so.add_session_config_entry("session.intra_op.allow_spinning", "0")
                so.add_session_config_entry("session.inter_op.allow_spinning", "0")
            try:
                session = ort.InferenceSession(str(path), sess_options=so, providers=list(providers))
            except Exception as exc:  # onnxruntime raises its own exception types (InvalidProtobuf, Fail, ...)
                first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                raise ModelLoadError(f"{path}: onnxruntime cannot load it as an ONNX model ({first})") from None
        self.session = session
        self.model_path = path
        self.conf_thres = float(conf_thres)
        self.iou_thres = float(iou_thres)
        self.max_det = int(max_det)
        self.agnostic_nms = bool(agnostic_nms)
        self.input_format = input_format
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 4 or not outputs:
            raise ModelLoadError(
                f"{path}: not a YOLO-format detector (needs one (1, 3, H, W) image input and an output; has "
                f"{len(inputs)} input(s) {[list(i.shape) for i in inputs]} and {len(outputs)} output(s))"
            )
        inp = inputs[0]
        self.input_name = inp.name
        self.input_dtype = np.float16 if "float16" in inp.type else np.float32
        shp = inp.shape  # (1, 3, H, W), possibly symbolic
        if isinstance(shp[2], int) and isinstance(shp[3], int):
            self.input_hw = (int(shp[2]), int(shp[3]))
        else:
            s = int(np.ceil(img_size / 32) * 32)
            self.input_hw = (s, s)
        meta = self.session.get_modelmeta().custom_metadata_map
        self.metadata = dict(meta)
        names = tuple(class_names) if class_names is not None else _parse_names(meta)
        out_shape = self.session.get_outputs()[0].shape
        static = all(isinstance(d, int) for d in out_shape)
        if layout == "auto" and static:
            try:
                layout, nc = detect_layout(out_shape, len(names) if names else None)
            except ValueError as exc:
                raise ModelLoadError(f"{path}: not a YOLO-format detector: {exc}") from None
        else:
            nc = None
        self.layout = layout
        if names is None:
            names = tuple(f"class{i}" for i in range(nc or 0))
        self.class_names = tuple(names)

    def infer_raw(self, image: np.ndarray) -> tuple[np.ndarray, LetterboxInfo]:
        """Raw network output for one frame, and the letterbox used."""
        x, info = preprocess(image, self.input_hw, self.input_format, self.input_dtype)
        out = self.session.run(None, {self.input_name: x})[0]
        return out, info

    def detect(self, image: np.ndarray) -> list[Detection]:
        out, info = self.infer_raw(image)
        boxes, scores, cls = decode_output(
            out.astype(np.float32),
            self.conf_thres,
            self.iou_thres,
            self.layout,
            len(self.class_names) or None,
            self.max_det,
            self.agnostic_nms,
        )
        boxes = unletterbox_boxes(boxes, info)
        dets = []
        for b, s, c in zip(boxes, scores, cls):
            if b[2] - b[0] <= 0 or b[3] - b[1] <= 0:
                continue
            name = self.class_names[c] if c < len(self.class_names) else f"class{c}"
            dets.append(Detection.from_box(int(c), name, float(s), b, pixel_edges=True))  # → pixel-centre coordinates
        return dets
