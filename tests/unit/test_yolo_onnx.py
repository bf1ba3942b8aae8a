"""YOLO ONNX detector: letterbox round trip, decoding of both output layouts, class-wise NMS, and a real
onnxruntime run of the shipped model on a rendered frame."""

import numpy as np
import pytest

from encircle.perception.detector_base import Detection, Detector
from encircle.perception.yolo_onnx import (
    ModelLoadError,
    YoloOnnxDetector,
    decode_anchor_free,
    decode_output,
    decode_yolov5,
    default_model_path,
    detect_layout,
    letterbox,
    nms,
    preprocess,
    unletterbox_boxes,
)

N_ANCHORS = 3549  # 416 px: 52² + 26² + 13²


# ----------------------------------------------------------------------------------------------- letterbox
@pytest.mark.parametrize("hw", [(480, 640), (720, 1280), (600, 400), (416, 416), (100, 150)])
def test_letterbox_shape_and_round_trip(hw):
    h, w = hw
    img = np.full((h, w, 3), 200, np.uint8)
    out, info = letterbox(img, 416)
    assert out.shape == (416, 416, 3)
    r = min(416 / h, 416 / w)
    assert info.ratio == pytest.approx(r)
    # padding is grey 114 and symmetric (±1 px)
    nw, nh = round(w * r), round(h * r)
    assert abs(info.pad_x - (416 - nw) / 2) <= 0.5 and abs(info.pad_y - (416 - nh) / 2) <= 0.5
    if info.pad_y >= 1:
        assert (out[0] == 114).all() and (out[-1] == 114).all()
    if info.pad_x >= 1:
        assert (out[:, 0] == 114).all() and (out[:, -1] == 114).all()
    # forward-map boxes, then undo
    rng = np.random.default_rng(0)
    x0 = rng.uniform(0, w * 0.5, 20)
    y0 = rng.uniform(0, h * 0.5, 20)
    boxes = np.stack([x0, y0, x0 + rng.uniform(1, w * 0.5, 20), y0 + rng.uniform(1, h * 0.5, 20)], 1)
    lb = boxes.copy()
    lb[:, [0, 2]] = lb[:, [0, 2]] * info.ratio + info.pad_x
    lb[:, [1, 3]] = lb[:, [1, 3]] * info.ratio + info.pad_y
    back = unletterbox_boxes(lb, info)
    np.testing.assert_allclose(back, boxes, atol=1e-9)


def test_letterbox_content_lands_where_expected():
    img = np.zeros((480, 640, 3), np.uint8)
    img[200:280, 300:340] = 255  # white block
    out, info = letterbox(img, 416)
    ys, xs = np.nonzero(out[..., 0] > 128)
    box = unletterbox_boxes(np.array([[xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]], float), info)[0]
    np.testing.assert_allclose(box, [300, 200, 340, 280], atol=2.0)


def test_preprocess_bgr_to_rgb_nchw():
    img = np.zeros((480, 640, 3), np.uint8)
    img[..., 0] = 255  # blue in BGR
    x, _ = preprocess(img, 416)
    assert x.shape == (1, 3, 416, 416) and x.dtype == np.float32
    centre = x[0, :, 208, 208]
    np.testing.assert_allclose(centre, [0.0, 0.0, 1.0])  # RGB: blue is the last channel
    x2, _ = preprocess(img, 416, input_format="rgb")
    np.testing.assert_allclose(x2[0, :, 208, 208], [1.0, 0.0, 0.0])


# ----------------------------------------------------------------------------------------------- decoding
def _v5_tensor(rows):
    """(1, N, 5 + 3) YOLOv5 tensor; ``rows``: (cx, cy, w, h, obj, c0, c1, c2) at random anchor slots."""
    t = np.zeros((1, N_ANCHORS, 8), np.float32)
    t[0, :, :4] = [10, 10, 4, 4]
    t[0, :, 4] = 0.001
    slots = np.random.default_rng(1).choice(N_ANCHORS, len(rows), replace=False)
    for s, r in zip(slots, rows):
        t[0, s] = r
    return t


def _af_tensor(rows):
    """(1, 4 + 3, N) anchor-free tensor; ``rows``: (cx, cy, w, h, c0, c1, c2)."""
    t = np.zeros((1, 7, N_ANCHORS), np.float32)
    t[0, :4, :] = np.array([10, 10, 4, 4])[:, None]
    slots = np.random.default_rng(2).choice(N_ANCHORS, len(rows), replace=False)
    for s, r in zip(slots, rows):
        t[0, :, s] = r
    return t


def test_decode_yolov5_objectness_times_class():
    rows = [
        (100, 100, 40, 20, 0.9, 0.1, 0.8, 0.1),  # class 1, score 0.72
        (102, 101, 40, 20, 0.8, 0.1, 0.8, 0.1),  # duplicate of the first, 0.64 → suppressed
        (300, 200, 60, 60, 0.5, 0.6, 0.1, 0.1),  # class 0, score 0.30 → kept (> 0.25)
        (200, 300, 30, 30, 0.2, 1.0, 0.0, 0.0),  # obj 0.2 × 1.0 = 0.2 → below threshold
        (50, 350, 20, 10, 1.0, 0.2, 0.24, 0.0),  # max cls 0.24 → below threshold although obj = 1
    ]
    boxes, scores, cls = decode_yolov5(_v5_tensor(rows), conf_thres=0.25, iou_thres=0.45)
    assert len(scores) == 2
    np.testing.assert_allclose(scores, [0.72, 0.30], atol=1e-6)
    np.testing.assert_array_equal(cls, [1, 0])
    np.testing.assert_allclose(boxes[0], [80, 90, 120, 110], atol=1e-4)
    np.testing.assert_allclose(boxes[1], [270, 170, 330, 230], atol=1e-4)


def test_decode_anchor_free():
    rows = [
        (100, 100, 40, 20, 0.1, 0.9, 0.0),  # class 1, 0.9
        (101, 100, 40, 20, 0.1, 0.7, 0.0),  # duplicate → suppressed
        (250, 250, 50, 80, 0.0, 0.0, 0.6),  # class 2, 0.6
        (350, 50, 20, 20, 0.2, 0.1, 0.1),  # below threshold
    ]
    boxes, scores, cls = decode_anchor_free(_af_tensor(rows), conf_thres=0.25, iou_thres=0.45)
    np.testing.assert_allclose(scores, [0.9, 0.6], atol=1e-6)
    np.testing.assert_array_equal(cls, [1, 2])
    np.testing.assert_allclose(boxes, [[80, 90, 120, 110], [225, 210, 275, 290]], atol=1e-4)


def test_layout_autodetection():
    assert detect_layout((1, N_ANCHORS, 8)) == ("yolov5", 3)
    assert detect_layout((1, 7, N_ANCHORS)) == ("anchor_free", 3)
    assert detect_layout((1, 85, 8400)) == ("anchor_free", 81)
    assert detect_layout((1, 25200, 85)) == ("yolov5", 80)
    with pytest.raises(ValueError, match="classes"):
        detect_layout((1, 7, N_ANCHORS), n_classes=80)
    # decode_output picks the right decoder
    _, s1, _ = decode_output(_v5_tensor([(100, 100, 40, 20, 0.9, 0.0, 1.0, 0.0)]))
    _, s2, _ = decode_output(_af_tensor([(100, 100, 40, 20, 0.0, 0.9, 0.0)]))
    np.testing.assert_allclose(s1, [0.9]) and np.testing.assert_allclose(s2, [0.9])


def test_classwise_nms_keeps_overlapping_boxes_of_different_classes():
    rows = [
        (100, 100, 40, 40, 0.9, 0.0, 0.0),  # car
        (101, 101, 40, 40, 0.0, 0.8, 0.0),  # truck, same place
        (102, 100, 40, 40, 0.7, 0.0, 0.0),  # car again → suppressed
    ]
    _, scores, cls = decode_anchor_free(_af_tensor(rows), 0.25, 0.45)
    np.testing.assert_array_equal(cls, [0, 1])
    np.testing.assert_allclose(scores, [0.9, 0.8], atol=1e-6)
    _, scores_a, cls_a = decode_anchor_free(_af_tensor(rows), 0.25, 0.45, agnostic=True)
    np.testing.assert_array_equal(cls_a, [0])


def test_nms_basic():
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30], [0, 0, 10, 10.5]], float)
    keep = nms(boxes, np.array([0.5, 0.9, 0.3, 0.4]), 0.5)
    np.testing.assert_array_equal(keep, [1, 2])


# --------------------------------------------------------------------------------- detector, fake session
class _Meta:
    def __init__(self, names):
        self.custom_metadata_map = {"names": str(dict(enumerate(names)))} if names else {}


class _IO:
    def __init__(self, name, shape, type_="tensor(float)"):
        self.name, self.shape, self.type = name, shape, type_


class FakeSession:
    """Stands in for an onnxruntime session: returns a fixed tensor, records the input."""

    def __init__(self, out, names=("car", "truck", "bus")):
        self.out = out
        self.names = names
        self.last_input = None

    def get_inputs(self):
        return [_IO("images", [1, 3, 416, 416])]

    def get_outputs(self):
        return [_IO("output0", list(self.out.shape))]

    def get_modelmeta(self):
        return _Meta(self.names)

    def run(self, _names, feeds):
        self.last_input = feeds["images"]
        return [self.out]


@pytest.mark.parametrize("layout", ["yolov5", "anchor_free"])
def test_detector_end_to_end_undoes_letterbox(layout):
    # A 640×480 frame letterboxes with ratio 0.65 and 52 px of padding at the top.
    r, pad = 0.65, 52.0
    box = np.array([200.0, 150.0, 300.0, 210.0])  # in the frame
    cx, cy = (box[0] + box[2]) / 2 * r, (box[1] + box[3]) / 2 * r + pad
    w, h = (box[2] - box[0]) * r, (box[3] - box[1]) * r
    if layout == "yolov5":
        out = _v5_tensor([(cx, cy, w, h, 0.95, 0.0, 0.0, 0.9)])
    else:
        out = _af_tensor([(cx, cy, w, h, 0.0, 0.0, 0.855)])
    sess = FakeSession(out)
    det = YoloOnnxDetector("fake.onnx", session=sess)
    assert det.layout == layout and det.class_names == ("car", "truck", "bus")
    assert isinstance(det, Detector)
    dets = det.detect(np.zeros((480, 640, 3), np.uint8))
    assert sess.last_input.shape == (1, 3, 416, 416)
    assert len(dets) == 1
    d = dets[0]
    assert isinstance(d, Detection) and d.class_name == "bus" and d.class_id == 2
    assert d.confidence == pytest.approx(0.855, abs=1e-5)
    # the network's pixel-edge box, in the camera model's pixel-centre coordinates (half a pixel up-left)
    np.testing.assert_allclose(d.box_xyxy, box - 0.5, atol=1e-3)
    np.testing.assert_allclose(d.center_uv, [249.5, 179.5], atol=1e-3)


def test_detector_rejects_inconsistent_class_names():
    with pytest.raises(ValueError, match="classes"):
        YoloOnnxDetector("fake.onnx", session=FakeSession(_af_tensor([]), names=[str(i) for i in range(80)]))


def test_missing_model_is_an_error_not_a_download(tmp_path):
    with pytest.raises(ModelLoadError, match="nothing is downloaded"):
        YoloOnnxDetector(tmp_path / "nope.onnx")


# ------------------------------------------------------------------------------------ the shipped model
@pytest.mark.parametrize("int8", [False, True])
def test_shipped_model_detects_rendered_vehicles(int8):
    path = default_model_path(int8=int8)
    if not path.exists():
        pytest.skip(f"{path} not built yet (scripts/train_detector.py)")
    from encircle.perception.camera import CameraIntrinsics, CameraMount
    from encircle.perception.render import render_targets

    intr = CameraIntrinsics.from_fov(640, 480, 70.0)
    # quadrotor 10 m up facing north, camera tilted 45°: a car, a truck and a bus ahead on grass
    pos = np.array([[11.0, -5.0, 0.0], [13.0, 1.0, 0.0], [18.0, 7.5, 0.0]])
    res = render_targets(
        pos,
        [0.3, 1.2, -0.2],
        [[4.5, 1.8, 1.5], [7.5, 2.4, 3.2], [11.0, 2.5, 3.1]],
        pos_ned=(0.0, 0.0, -10.0),
        euler=(0.0, 0.0, 0.0),
        intr=intr,
        mount=CameraMount(45.0),
        class_ids=[0, 1, 2],
        seed=3,
        noise_seed=1,
    )
    assert all(lb.labelled for lb in res.labels)
    det = YoloOnnxDetector(path, threads=1)
    assert det.class_names == ("car", "truck", "bus")
    dets = det.detect(res.image)
    for lb in res.labels:
        gt = np.array(lb.box_xyxy)
        best = None
        for d in dets:
            b = np.array(d.box_xyxy)
            iw = max(0.0, min(b[2], gt[2]) - max(b[0], gt[0]))
            ih = max(0.0, min(b[3], gt[3]) - max(b[1], gt[1]))
            inter = iw * ih
            iou = inter / ((b[2] - b[0]) * (b[3] - b[1]) + (gt[2] - gt[0]) * (gt[3] - gt[1]) - inter)
            if best is None or iou > best[0]:
                best = (iou, d)
        assert best is not None and best[0] > 0.5, f"{lb.class_name} not found: {dets}"
        assert best[1].class_name == lb.class_name
        cu, cv = best[1].center_uv
        assert abs(cu - (gt[0] + gt[2]) / 2) < 15 and abs(cv - (gt[1] + gt[3]) / 2) < 15
