"""``encircle locate``: detection + localization (Eqs. 37–41) + tracking on real camera frames.

Inputs
------
* frames: a folder of images whose file names carry their time stamp in seconds (the last number in
  the name: ``frame_000012.350.png`` → 12.35 s), or ``--fps``/``--t0`` to time them by order; or a
  video file (time = t0 + index / fps, fps from the container unless given);
* telemetry CSV, one row per sample: ``time_s, lat_deg, lon_deg, alt_m, roll_deg, pitch_deg, yaw_deg``
  (the short names ``time, lat, lon, alt, roll, pitch, yaw`` are accepted too). Altitude is the height
  of the camera above the ground plane plus ``ground_alt_m`` (both ellipsoidal); attitude is ZYX Euler
  in degrees (FRD body, NED world);
* camera YAML (:class:`CameraFile`): image size, intrinsics (``fx, fy, cx, cy`` or ``hfov_deg``),
  distortion, tilt, lever arm, the target height used for the plane of Eq. 40.

Each frame time is matched to the telemetry by linear interpolation between the two neighbouring
samples; a frame outside the telemetry's time span, or whose neighbouring samples are further apart
than ``max_gap_s``, is an error naming the frames (nothing is written).
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import cv2
import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from encircle.geodesy import GeodeticOrigin, geodetic_to_ned, ned_to_geodetic
from encircle.perception.camera import CameraIntrinsics, CameraMount
from encircle.perception.boxfit import refine_by_box_fit
from encircle.staging import staged_dir
from encircle.perception.localize import localize_pixels_nan
from encircle.perception.target_filter import Measurement, TargetFilterConfig, TargetTracker

IMAGE_EXT = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


class LocateError(ValueError):
    """Bad input for ``encircle locate``; the message names the file and the reason."""


class CameraFile(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    width: int = Field(gt=0)
    height: int = Field(gt=0)
    fx: float | None = Field(None, gt=0)
    fy: float | None = Field(None, gt=0)
    cx: float | None = None
    cy: float | None = None
    hfov_deg: float | None = Field(None, gt=0, lt=180, description="instead of fx, fy, cx, cy (square pixels, centred)")
    dist: tuple[float, ...] = Field((), description="OpenCV distortion coefficients")
    tilt_deg: float = Field(45.0, description="optical axis pitched down from body forward")
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target_height_m: float = Field(1.5, ge=0, description="height of the targets (plane at iota_ht * this)")
    iota_ht: float = Field(0.5, gt=0, le=1)

    @model_validator(mode="after")
    def _intr(self):
        have = [self.fx, self.fy, self.cx, self.cy]
        if self.hfov_deg is None and any(v is None for v in have):
            raise ValueError("give fx, fy, cx, cy or hfov_deg")
        return self

    def intrinsics(self) -> CameraIntrinsics:
        if self.fx is None:
            b = CameraIntrinsics.from_fov(self.width, self.height, self.hfov_deg)
            return CameraIntrinsics(b.fx, b.fy, b.cx, b.cy, self.width, self.height, tuple(self.dist))
        return CameraIntrinsics(self.fx, self.fy, self.cx, self.cy, self.width, self.height, tuple(self.dist))

    def mount(self) -> CameraMount:
        return CameraMount(self.tilt_deg, tuple(self.lever_arm_m))


def load_camera(path: Path) -> CameraFile:
    path = Path(path)
    if not path.is_file():
        raise LocateError(f"{path}: camera file not found")
    try:
        data = yaml.safe_load(path.read_text())
        return CameraFile.model_validate(data)
    except yaml.YAMLError as exc:
        raise LocateError(f"{path}: not valid YAML: {exc}") from None
    except ValidationError as exc:
        errs = "; ".join(f"{'.'.join(map(str, e['loc'])) or '(file)'}: {e['msg']}" for e in exc.errors())
        raise LocateError(f"{path}: invalid camera file: {errs}") from None


COLS = {
    "time_s": ("time_s", "time", "t", "t_s"),
    "lat_deg": ("lat_deg", "lat", "latitude"),
    "lon_deg": ("lon_deg", "lon", "longitude"),
    "alt_m": ("alt_m", "alt", "altitude"),
    "roll_deg": ("roll_deg", "roll"),
    "pitch_deg": ("pitch_deg", "pitch"),
    "yaw_deg": ("yaw_deg", "yaw"),
}


@dataclass
class Telemetry:
    t: np.ndarray
    lla: np.ndarray  # (K, 3)
    euler_deg: np.ndarray  # (K, 3) roll, pitch, yaw

    def at(self, times: np.ndarray, max_gap_s: float, source: str) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated (lla, euler rad) at ``times``; raises :class:`LocateError` naming the bad frames."""
        times = np.asarray(times, float)
        outside = (times < self.t[0] - 1e-9) | (times > self.t[-1] + 1e-9)
        if outside.any():
            bad = times[outside]
            raise LocateError(
                f"{source}: {outside.sum()} frame time stamp(s) outside the telemetry's span "
                f"[{self.t[0]:.3f}, {self.t[-1]:.3f}] s (e.g. {', '.join(f'{x:.3f}' for x in bad[:5])}): timestamps do not match"
            )
        k = np.clip(np.searchsorted(self.t, times, side="right"), 1, len(self.t) - 1)
        gap = self.t[k] - self.t[k - 1]
        exact = np.isclose(times, self.t[k - 1]) | np.isclose(times, self.t[k])
        big = (gap > max_gap_s) & ~exact
        if big.any():
            raise LocateError(
                f"{source}: telemetry gap: {big.sum()} frame(s) fall between samples more than {max_gap_s} s apart "
                f"(e.g. t = {times[big][0]:.3f} s between {self.t[k - 1][big][0]:.3f} and {self.t[k][big][0]:.3f})"
            )
        w = np.where(gap > 0, (times - self.t[k - 1]) / np.where(gap > 0, gap, 1), 0.0)[:, None]
        lla = self.lla[k - 1] * (1 - w) + self.lla[k] * w
        e0, e1 = np.deg2rad(self.euler_deg[k - 1]), np.deg2rad(self.euler_deg[k])
        d = (e1 - e0 + np.pi) % (2 * np.pi) - np.pi
        return lla, e0 + w * d


def load_telemetry(path: Path) -> Telemetry:
    path = Path(path)
    if not path.is_file():
        raise LocateError(f"{path}: telemetry file not found")
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if len(rows) < 3:
        raise LocateError(f"{path}: needs a header and at least two samples")
    header = [h.strip().lower() for h in rows[0]]
    idx = {}
    for key, names in COLS.items():
        hit = [header.index(n) for n in names if n in header]
        if not hit:
            raise LocateError(f"{path}: missing column {key!r} (accepted names: {', '.join(names)})")
        idx[key] = hit[0]
    data = []
    for ln, r in enumerate(rows[1:], start=2):
        try:
            data.append([float(r[idx[k]]) for k in COLS])
        except (ValueError, IndexError):
            raise LocateError(f"{path}: line {ln}: not a number in one of the columns {list(COLS)}") from None
    a = np.array(data)
    if not np.all(np.isfinite(a)):
        raise LocateError(f"{path}: NaN or infinite values")
    if np.any(np.diff(a[:, 0]) <= 0):
        k = int(np.nonzero(np.diff(a[:, 0]) <= 0)[0][0]) + 3
        raise LocateError(f"{path}: line {k}: time stamps must increase")
    if np.any(np.abs(a[:, 1]) > 90) or np.any(np.abs(a[:, 2]) > 180):
        raise LocateError(f"{path}: latitude/longitude out of range")
    return Telemetry(a[:, 0], a[:, 1:4], a[:, 4:7])


_NUM = re.compile(r"[-+]?\d+(?:\.\d+)?")


def frame_times_from_names(paths: list[Path]) -> np.ndarray:
    out = []
    for p in paths:
        nums = _NUM.findall(p.stem)
        if not nums:
            raise LocateError(f"{p}: no time stamp in the file name (or pass --fps to time frames by order)")
        out.append(float(nums[-1]))
    return np.array(out)


def list_frames(folder: Path) -> list[Path]:
    folder = Path(folder)
    if not folder.is_dir():
        raise LocateError(f"{folder}: frames folder not found")
    frames = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXT)
    if not frames:
        raise LocateError(f"{folder}: no image files ({', '.join(sorted(IMAGE_EXT))})")
    return frames


def iter_video(path: Path) -> tuple[int, float, Iterator[np.ndarray]]:
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise LocateError(f"{path}: cannot open the video")
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)

    def gen():
        try:
            while True:
                ok, img = cap.read()
                if not ok:
                    break
                yield img
        finally:
            cap.release()

    return n, fps, gen()


def locate(
    out_dir: Path,
    telemetry: Path,
    camera: Path,
    detector,
    frames: Path | None = None,
    video: Path | None = None,
    fps: float | None = None,
    t0: float = 0.0,
    origin: tuple[float, float, float] | None = None,
    ground_alt_m: float = 0.0,
    max_gap_s: float = 0.1,
    filter_config: TargetFilterConfig | None = None,
    draw: bool = True,
    progress: Callable[[int, int], None] | None = None,
    localize: str = "box_fit",
) -> dict:
    """Run the pipeline; writes ``detections.csv``, ``tracks.csv`` and annotated frames atomically.

    ``localize``: ``box_fit`` (default) refines each box-centre localization by fitting a class-sized 3-D
    box to the detected box (:mod:`encircle.perception.boxfit`; boxes touching the image border keep the
    centre); ``centre`` uses the box centre pixel through Eqs. 37–41 only."""
    if (frames is None) == (video is None):
        raise LocateError("give exactly one of --frames DIR or --video FILE")
    if localize not in ("box_fit", "centre"):
        raise LocateError(f"--localize {localize!r}: box-fit or centre")
    cam = load_camera(camera)
    tel = load_telemetry(telemetry)
    intr, mount = cam.intrinsics(), cam.mount()
    if video is not None:
        video = Path(video)
        if not video.is_file():
            raise LocateError(f"{video}: video file not found")
        n, vfps, images = iter_video(video)
        rate = fps or vfps
        if not rate or rate <= 0:
            raise LocateError(f"{video}: the container gives no frame rate; pass --fps")
        times = t0 + np.arange(n) / rate
        names = [f"{video.stem}_{i:06d}" for i in range(n)]
        source = str(video)
    else:
        paths = list_frames(frames)
        times = t0 + np.arange(len(paths)) / fps if fps else frame_times_from_names(paths)
        names = [p.stem for p in paths]
        images = (cv2.imread(str(p), cv2.IMREAD_COLOR) for p in paths)
        source = str(frames)
        n = len(paths)
    lla, euler = tel.at(times, max_gap_s, source)  # validates every time stamp before any work
    org = GeodeticOrigin(*(origin if origin is not None else (tel.lla[0, 0], tel.lla[0, 1], ground_alt_m)))
    ned = geodetic_to_ned(lla, org)
    ground_z = float(geodetic_to_ned(np.array([org.lat0_deg, org.lon0_deg, ground_alt_m]), org)[2])
    tracker = TargetTracker(filter_config or TargetFilterConfig(loss_timeout_s=2.0))
    det_rows, trk_rows = [], []
    n_det = 0
    with staged_dir(out_dir) as tmp:
        (tmp / "frames").mkdir()
        for i, img in enumerate(images):
            if i >= len(times):
                break
            if img is None:
                raise LocateError(f"{source}: frame {names[i]} could not be read")
            if img.shape[1] != cam.width or img.shape[0] != cam.height:
                raise LocateError(f"{source}: frame {names[i]} is {img.shape[1]}x{img.shape[0]}, camera file says {cam.width}x{cam.height}")
            dets = detector.detect(img)
            pts = np.zeros((0, 3))
            if dets:
                px = np.array([d.center_uv for d in dets])
                pts, reason = localize_pixels_nan(
                    px, np.broadcast_to(ned[i], px.shape[:1] + (3,)), np.broadcast_to(euler[i], px.shape[:1] + (3,)), intr, mount,
                    target_height_m=cam.target_height_m, iota_ht=cam.iota_ht, ground_z_ned=ground_z,
                )
                fitted = np.zeros(len(dets), dtype=bool)
                if localize == "box_fit":
                    fitted = refine_by_box_fit(dets, pts, ned[i], euler[i], intr, mount, ground_z)
                geo = ned_to_geodetic(np.where(np.isfinite(pts), pts, 0.0), org)
                for d, p, g, rc, fit in zip(dets, pts, geo, reason, fitted):
                    ok = bool(np.all(np.isfinite(p)))
                    if ok:
                        tracker.add(Measurement(float(times[i]), p[:2].copy(), np.eye(2) * 0.25, source_id=0, target_id=None))
                    det_rows.append([names[i], f"{times[i]:.3f}", d.class_name, f"{d.confidence:.3f}", *(f"{b:.1f}" for b in d.box_xyxy),
                                     f"{d.center_uv[0]:.1f}", f"{d.center_uv[1]:.1f}",
                                     *(f"{x:.3f}" for x in (p if ok else [np.nan] * 3)),
                                     *((f"{g[0]:.8f}", f"{g[1]:.8f}") if ok else ("nan", "nan")),
                                     ("box_fit" if fit else "centre") if ok else "", "" if ok else int(rc)])
                n_det += len(dets)
            tracker.step(float(times[i]))
            for tid, e in tracker.estimates(float(times[i])).items():
                g = ned_to_geodetic(np.array([e.position[0], e.position[1], ground_z]), org)
                trk_rows.append([names[i], f"{times[i]:.3f}", tid, f"{e.position[0]:.3f}", f"{e.position[1]:.3f}",
                                 f"{e.velocity[0]:.3f}", f"{e.velocity[1]:.3f}", f"{g[0]:.8f}", f"{g[1]:.8f}", int(e.confirmed)])
            if draw:
                im = img.copy()
                for d, p in zip(dets, pts):
                    x0, y0, x1, y1 = (int(round(v)) for v in d.box_xyxy)
                    cv2.rectangle(im, (x0, y0), (x1, y1), (0, 255, 255), 2)
                    txt = f"{d.class_name} {d.confidence:.2f}" + (f" N{p[0]:.1f} E{p[1]:.1f}" if np.all(np.isfinite(p)) else "")
                    cv2.putText(im, txt, (x0, max(12, y0 - 5)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 255, 255), 1, cv2.LINE_AA)
                cv2.putText(im, f"t={times[i]:.2f}s", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
                cv2.imwrite(str(tmp / "frames" / f"{names[i]}.jpg"), im)
            if progress:
                progress(i + 1, n)
        with (tmp / "detections.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["frame", "t_s", "class", "confidence", "x0_px", "y0_px", "x1_px", "y1_px", "u_px", "v_px",
                        "n_m", "e_m", "d_m", "lat_deg", "lon_deg", "localization", "failure_reason"])
            w.writerows(det_rows)
        with (tmp / "tracks.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["frame", "t_s", "track", "n_m", "e_m", "vn_mps", "ve_mps", "lat_deg", "lon_deg", "confirmed"])
            w.writerows(trk_rows)
    return {"frames": len(times), "detections": n_det, "tracks": len({r[2] for r in trk_rows}), "origin": [org.lat0_deg, org.lon0_deg, org.alt0_m]}
