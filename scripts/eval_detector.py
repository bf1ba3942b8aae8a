#!/usr/bin/env python
"""Evaluate a YOLO ONNX detector on a held-out synthetic split: mAP50, precision, recall, speed.

    python scripts/eval_detector.py --model models/yolov5s-synthetic/yolov5s-synthetic.onnx \
        --data-dir /work/encircle-train/data --split val --json models/yolov5s-synthetic/eval_fp32.json

* **mAP50**: per class, detections of all frames sorted by confidence, greedily matched to unmatched ground
  truth of the same class at IoU ≥ 0.5; AP = area under the precision envelope, 101-point interpolation (the
  COCO / Ultralytics convention); mAP50 = mean over classes that have ground truth. Detections at
  ``--conf 0.001`` (NMS IoU ``--iou 0.6``) for the curve.
* **precision / recall** at the operating point ``--op-conf`` (default 0.25, the detector's default) and at
  the confidence that maximizes F1.
* mAP50 per altitude band (from the split's ``truth/*.json``).
* **speed**: median ms per 416×416 frame for ``detect()`` end to end (letterbox + inference + decode + NMS)
  and for the ``onnxruntime`` call alone, with intra-op threads 1 and 2, over ``--bench-frames`` frames.

Ground truth: the YOLO label files (``class cx cy w h`` normalized) rendered by
:func:`encircle.perception.render.generate_dataset`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from encircle.perception.detector_base import PIXEL_EDGE_OFFSET  # noqa: E402
from encircle.perception.yolo_onnx import YoloOnnxDetector, preprocess  # noqa: E402


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a.reshape(-1, 4)
    b = b.reshape(-1, 4)
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    aa = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    ab = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / (aa[:, None] + ab[None, :] - inter + 1e-9)


def match_frame(det_boxes, det_scores, det_cls, gt_boxes, gt_cls, iou_thr=0.5):
    """TP flags per detection (greedy by score, same class, each GT used once)."""
    tp = np.zeros(len(det_scores), bool)
    if len(det_scores) == 0 or len(gt_cls) == 0:
        return tp
    iou = box_iou(det_boxes, gt_boxes)
    used = np.zeros(len(gt_cls), bool)
    for i in np.argsort(-det_scores, kind="stable"):
        cand = np.where((gt_cls == det_cls[i]) & ~used & (iou[i] >= iou_thr))[0]
        if cand.size:
            j = cand[np.argmax(iou[i, cand])]
            used[j] = True
            tp[i] = True
    return tp


def average_precision(tp: np.ndarray, scores: np.ndarray, n_gt: int) -> float:
    if n_gt == 0:
        return float("nan")
    if len(scores) == 0:
        return 0.0
    order = np.argsort(-scores, kind="stable")
    tpc = np.cumsum(tp[order])
    fpc = np.cumsum(~tp[order])
    recall = tpc / n_gt
    precision = tpc / (tpc + fpc)
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[1.0], precision, [0.0]])
    mpre = np.flip(np.maximum.accumulate(np.flip(mpre)))
    x = np.linspace(0, 1, 101)
    return float(np.trapezoid(np.interp(x, mrec, mpre), x))


def evaluate(records, n_classes: int, op_conf: float = 0.25) -> dict:
    """``records``: list of ``(det_boxes, det_scores, det_cls, gt_boxes, gt_cls)`` per frame."""
    per_class = {}
    all_tp, all_sc, all_cls = [], [], []
    n_gt = np.zeros(n_classes, int)
    for db, ds, dc, gb, gc in records:
        tp = match_frame(db, ds, dc, gb, gc)
        all_tp.append(tp)
        all_sc.append(ds)
        all_cls.append(dc)
        for c in gc:
            n_gt[int(c)] += 1
    tp = np.concatenate(all_tp) if all_tp else np.zeros(0, bool)
    sc = np.concatenate(all_sc) if all_sc else np.zeros(0)
    cl = np.concatenate(all_cls) if all_cls else np.zeros(0, int)
    aps = []
    for c in range(n_classes):
        m = cl == c
        ap = average_precision(tp[m], sc[m], int(n_gt[c]))
        op = m & (sc >= op_conf)
        p = float(tp[op].sum() / max(op.sum(), 1))
        r = float(tp[op].sum() / max(n_gt[c], 1))
        per_class[c] = {"n_gt": int(n_gt[c]), "ap50": ap, "precision": p, "recall": r}
        if n_gt[c] > 0:
            aps.append(ap)
    op = sc >= op_conf
    p_op = float(tp[op].sum() / max(op.sum(), 1))
    r_op = float(tp[op].sum() / max(n_gt.sum(), 1))
    # max-F1 point over all classes pooled
    order = np.argsort(-sc, kind="stable")
    tpc = np.cumsum(tp[order])
    prec = tpc / np.arange(1, len(order) + 1)
    rec = tpc / max(n_gt.sum(), 1)
    f1 = 2 * prec * rec / np.maximum(prec + rec, 1e-9)
    k = int(np.argmax(f1)) if len(f1) else 0
    return {
        "map50": float(np.mean(aps)) if aps else float("nan"),
        "precision_at_op": p_op,
        "recall_at_op": r_op,
        "op_conf": op_conf,
        "best_f1": float(f1[k]) if len(f1) else 0.0,
        "precision_at_best_f1": float(prec[k]) if len(f1) else 0.0,
        "recall_at_best_f1": float(rec[k]) if len(f1) else 0.0,
        "conf_at_best_f1": float(sc[order][k]) if len(f1) else 0.0,
        "n_gt": int(n_gt.sum()),
        "per_class": per_class,
    }


def load_gt(label_file: Path, w: int, h: int):
    rows = [ln.split() for ln in label_file.read_text().splitlines() if ln.strip()] if label_file.exists() else []
    if not rows:
        return np.zeros((0, 4)), np.zeros(0, int)
    a = np.array(rows, float)
    cx, cy, bw, bh = a[:, 1] * w, a[:, 2] * h, a[:, 3] * w, a[:, 4] * h
    return np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], 1), a[:, 0].astype(int)


def run_eval(
    model: Path, data_dir: Path, split: str, conf: float, iou: float, threads: int, op_conf: float, limit: int | None = None
) -> dict:
    det = YoloOnnxDetector(model, conf_thres=conf, iou_thres=iou, threads=threads)
    imgs = sorted((data_dir / "images" / split).glob("*.jpg"))[:limit]
    records, alts = [], []
    for f in imgs:
        img = cv2.imread(str(f))
        h, w = img.shape[:2]
        dets = det.detect(img)
        # detections are in pixel-centre coordinates, the labels in pixel-edge ones (detector_base.Detection)
        db = np.array([d.box_xyxy for d in dets]).reshape(-1, 4) - PIXEL_EDGE_OFFSET
        ds = np.array([d.confidence for d in dets])
        dc = np.array([d.class_id for d in dets], int)
        gb, gc = load_gt(data_dir / "labels" / split / (f.stem + ".txt"), w, h)
        records.append((db, ds, dc, gb, gc))
        tj = data_dir / "truth" / split / (f.stem + ".json")
        alts.append(json.loads(tj.read_text())["pose"]["altitude_m"] if tj.exists() else float("nan"))
    nc = len(det.class_names)
    res = evaluate(records, nc, op_conf)
    res["class_names"] = list(det.class_names)
    res["n_frames"] = len(imgs)
    alts = np.array(alts)
    bands = {}
    for lo, hi in ((5, 10), (10, 16), (16, 20.01)):
        m = (alts >= lo) & (alts < hi)
        if m.any():
            sub = evaluate([r for r, k in zip(records, m) if k], nc, op_conf)
            bands[f"{lo}-{int(hi)}m"] = {"frames": int(m.sum()), "map50": sub["map50"], "n_gt": sub["n_gt"]}
    res["by_altitude"] = bands
    return res


def benchmark(model: Path, data_dir: Path, split: str, n: int, threads_list=(1, 2)) -> dict:
    imgs = [cv2.imread(str(f)) for f in sorted((data_dir / "images" / split).glob("*.jpg"))[:n]]
    out = {}
    for th in threads_list:
        det = YoloOnnxDetector(model, threads=th)
        for img in imgs[:3]:
            det.detect(img)  # warm-up
        t_full, t_inf = [], []
        for img in imgs:
            t0 = time.perf_counter()
            det.detect(img)
            t_full.append(time.perf_counter() - t0)
            x, _ = preprocess(img, det.input_hw, dtype=det.input_dtype)
            t0 = time.perf_counter()
            det.session.run(None, {det.input_name: x})
            t_inf.append(time.perf_counter() - t0)
        out[f"threads_{th}"] = {
            "detect_ms_median": 1e3 * float(np.median(t_full)),
            "onnxruntime_ms_median": 1e3 * float(np.median(t_inf)),
            "frames": len(imgs),
        }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, nargs="+", required=True)
    ap.add_argument("--data-dir", type=Path, default=Path("/work/encircle-train/data"))
    ap.add_argument("--split", default="val")
    ap.add_argument("--conf", type=float, default=0.001)
    ap.add_argument("--iou", type=float, default=0.6)
    ap.add_argument("--op-conf", type=float, default=0.25)
    ap.add_argument("--threads", type=int, default=2, help="threads for the accuracy pass")
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--bench-frames", type=int, default=30)
    ap.add_argument("--no-bench", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    results = {}
    for m in args.model:
        r = {"model": str(m), "size_mb": m.stat().st_size / 1e6}
        r["accuracy"] = run_eval(m, args.data_dir, args.split, args.conf, args.iou, args.threads, args.op_conf, args.limit)
        if not args.no_bench:
            r["speed"] = benchmark(m, args.data_dir, args.split, args.bench_frames)
        results[m.name] = r
        a = r["accuracy"]
        print(
            f"{m.name}: {r['size_mb']:.1f} MB  mAP50 {a['map50']:.3f}  P {a['precision_at_op']:.3f}  "
            f"R {a['recall_at_op']:.3f} (conf {args.op_conf})  best-F1 {a['best_f1']:.3f} "
            f"(P {a['precision_at_best_f1']:.3f} R {a['recall_at_best_f1']:.3f} @ {a['conf_at_best_f1']:.2f})  "
            f"frames {a['n_frames']} gt {a['n_gt']}"
        )
        for c, pc in a["per_class"].items():
            print(
                f"   {a['class_names'][int(c)]:>6}: n={pc['n_gt']:4d} AP50 {pc['ap50']:.3f} P {pc['precision']:.3f} "
                f"R {pc['recall']:.3f}"
            )
        for band, b in a["by_altitude"].items():
            print(f"   altitude {band}: frames {b['frames']} gt {b['n_gt']} mAP50 {b['map50']:.3f}")
        for k, s in r.get("speed", {}).items():
            print(
                f"   {k}: detect {s['detect_ms_median']:.1f} ms, onnxruntime {s['onnxruntime_ms_median']:.1f} ms "
                f"(median of {s['frames']} frames, 416x416)"
            )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
