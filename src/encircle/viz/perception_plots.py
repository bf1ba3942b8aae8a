"""Perception figures: estimated vs true target tracks, localization error over time (raw and filtered),
and a few detection frames with the boxes and the estimated positions drawn."""

from __future__ import annotations

from pathlib import Path

import cv2
import matplotlib.pyplot as plt
import numpy as np


def plot_estimates(res, path: Path) -> None:
    loop = res.extra["perception"]
    a = loop.arrays()
    fig, ax = plt.subplots(figsize=(7, 6))
    for j, tid in enumerate(res.mission.target_ids):
        tp = a["true_pos"][:, j]
        ep = a["est_pos"][:, j]
        ax.plot(tp[:, 1], tp[:, 0], "k-", lw=1.5, label="true" if j == 0 else None)
        ax.plot(ep[:, 1], ep[:, 0], "--", lw=1.2, label=f"{tid} filtered")
        raw = a["raw"][a["raw"][:, 2] == j]
        ax.plot(raw[::5, 4], raw[::5, 3], ".", ms=2, alpha=0.4, label=f"{tid} raw (1 in 5)")
    pos = getattr(res.log, "pos", None)  # a streamed log keeps no positions: the paths are in the timeseries table
    if pos is not None:
        for i in loop.recon:
            ax.plot(pos[:, i, 1], pos[:, i, 0], ":", lw=1, color="gray")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("targets: true, raw localizations and filtered estimates (recon paths dotted)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_localization_error(res, path: Path) -> None:
    loop = res.extra["perception"]
    a = loop.arrays()
    n = len(res.mission.target_ids)
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.3 * n), sharex=True, squeeze=False)
    for j, tid in enumerate(res.mission.target_ids):
        ax = axes[j, 0]
        raw = a["raw"][a["raw"][:, 2] == j]
        if len(raw):
            ax.plot(raw[:, 0], np.hypot(raw[:, 3] - raw[:, 5], raw[:, 4] - raw[:, 6]), ".", ms=2, alpha=0.5, label="raw")
        fe = np.hypot(*(a["est_pos"][:, j] - a["true_pos"][:, j]).T)
        ax.plot(a["est_t"], fe, "k", lw=1.2, label="filtered")
        ax.set_ylabel(f"{tid} error (m)")
        ax.set_ylim(0, max(0.5, np.nanpercentile(fe, 99) * 1.5 if np.isfinite(fe).any() else 0.5))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle("horizontal localization error")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_detection_frames(res, folder: Path) -> list[Path]:
    loop = res.extra["perception"]
    out = []
    for n, (t, rid, img, dets, pts) in enumerate(loop.log.frames):
        im = img.copy()
        for d, p in zip(dets, pts):
            x0, y0, x1, y1 = (int(round(v)) for v in d.box_xyxy)
            cv2.rectangle(im, (x0, y0), (x1, y1), (0, 255, 255), 2)
            cu, cv_ = (int(round(v)) for v in d.center_uv)
            cv2.drawMarker(im, (cu, cv_), (0, 0, 255), cv2.MARKER_CROSS, 10, 2)
            txt = f"{d.class_name} {d.confidence:.2f}"
            if np.all(np.isfinite(p)):
                txt += f" N{p[0]:.1f} E{p[1]:.1f}"
            cv2.putText(im, txt, (x0, max(12, y0 - 5)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 255, 255), 1, cv2.LINE_AA)
        cv2.putText(im, f"{rid} t={t:.2f}s", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
        p = folder / f"detections_{n:02d}_{rid}.png"
        cv2.imwrite(str(p), im)
        out.append(p)
    return out


def write_perception_figures(res, folder: Path) -> list[Path]:
    folder = Path(folder)
    plot_estimates(res, folder / "estimates.png")
    plot_localization_error(res, folder / "localization_error.png")
    return [folder / "estimates.png", folder / "localization_error.png", *write_detection_frames(res, folder)]
