"""encircle locate: telemetry matching, clear input errors, and the full pipeline on rendered frames."""

import csv

import cv2
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from encircle.cli.main import app
from encircle.geodesy import GeodeticOrigin, ned_to_geodetic
from encircle.perception.footage import LocateError, load_telemetry, locate
from encircle.perception.yolo_onnx import default_model_path

ORG = GeodeticOrigin(39.0, 117.0, 0.0)


def _telemetry(path, times, ned, euler_deg):
    lla = ned_to_geodetic(np.asarray(ned, float), ORG)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time_s", "lat_deg", "lon_deg", "alt_m", "roll_deg", "pitch_deg", "yaw_deg"])
        for t, g, e in zip(times, lla, euler_deg):
            w.writerow([f"{t:.3f}", f"{g[0]:.10f}", f"{g[1]:.10f}", f"{g[2]:.4f}", *e])


def _camera(path):
    path.write_text(yaml.safe_dump({"width": 640, "height": 480, "hfov_deg": 70.0, "tilt_deg": 45.0, "target_height_m": 1.5}))


def _locate_cli(d, out, *extra, camera="cam.yaml"):
    """``encircle locate`` on the frames, telemetry and camera file in folder ``d``, writing ``out``."""
    args = ["locate", "--frames", str(d / "frames"), "--telemetry", str(d / "tel.csv"), "--camera", str(d / camera)]
    return CliRunner().invoke(app, [*args, "--out", str(out), *extra])


def test_telemetry_interpolation_and_errors(tmp_path):
    t = np.array([0.0, 0.05, 0.1, 0.5, 0.55])
    ned = np.column_stack([np.arange(5.0), np.zeros(5), -10 * np.ones(5)])
    _telemetry(tmp_path / "tel.csv", t, ned, np.zeros((5, 3)))
    tel = load_telemetry(tmp_path / "tel.csv")
    lla, eul = tel.at(np.array([0.025]), 0.1, "x")
    assert np.allclose(lla[0], (tel.lla[0] + tel.lla[1]) / 2)
    with pytest.raises(LocateError, match="telemetry gap"):
        tel.at(np.array([0.3]), 0.1, "frames")
    with pytest.raises(LocateError, match="timestamps do not match"):
        tel.at(np.array([0.6]), 0.1, "frames")


def test_input_errors_are_clear_and_write_nothing(tmp_path):
    _camera(tmp_path / "cam.yaml")
    _telemetry(tmp_path / "tel.csv", [0.0, 1.0], [[0, 0, -10], [1, 0, -10]], [[0, 0, 0]] * 2)
    (tmp_path / "frames").mkdir()
    with pytest.raises(LocateError, match="no image files"):
        locate(tmp_path / "out", tmp_path / "tel.csv", tmp_path / "cam.yaml", None, frames=tmp_path / "frames")
    cv2.imwrite(str(tmp_path / "frames" / "f_5.000.png"), np.zeros((480, 640, 3), np.uint8))
    with pytest.raises(LocateError, match="timestamps do not match"):
        locate(tmp_path / "out", tmp_path / "tel.csv", tmp_path / "cam.yaml", None, frames=tmp_path / "frames")
    (tmp_path / "bad.csv").write_text("time,lat\n0,1\n1,2\n")
    with pytest.raises(LocateError, match="missing column 'lon_deg'"):
        load_telemetry(tmp_path / "bad.csv")
    (tmp_path / "cam2.yaml").write_text("width: 640\nheight: 480\n")
    r = _locate_cli(tmp_path, tmp_path / "out", camera="cam2.yaml")
    assert r.exit_code == 2 and "hfov_deg" in r.output
    assert not (tmp_path / "out").exists()


@pytest.mark.skipif(not default_model_path().exists(), reason="shipped YOLOv5s model not built yet (scripts/train_detector.py)")
def test_locate_pipeline_on_rendered_frames(tmp_path):
    """Frames rendered by the synthetic camera from known poses + telemetry -> the car is found where it is."""
    from encircle.perception.camera import CameraIntrinsics, CameraMount
    from encircle.perception.render import SyntheticCamera, VehicleTarget

    cam = SyntheticCamera(CameraIntrinsics.from_fov(640, 480, 70.0), CameraMount(45.0), seed=5)
    (tmp_path / "frames").mkdir()
    times = np.arange(0, 2.0, 0.1)
    poses, eul = [], []
    for t in times:
        car = VehicleTarget(position_ned=(0.8 * t, 0.0, 0.0), heading=0.0, target_id=0)
        pos = np.array([0.8 * t - 11.25, 0.0, -12.0])
        e = np.deg2rad([1.0, -2.0, 0.0])
        img = cam.render(pos, e, [car], noise_seed=int(t * 10)).image
        cv2.imwrite(str(tmp_path / "frames" / f"frame_{t:07.3f}.png"), img)
        poses.append(pos)
        eul.append(np.rad2deg(e))
    _telemetry(tmp_path / "tel.csv", times, poses, eul)
    _camera(tmp_path / "cam.yaml")
    errs = {}
    for mode in ("centre", "box-fit"):
        out = tmp_path / f"out-{mode}"
        r = _locate_cli(tmp_path, out, "--origin", "39.0,117.0,0.0", "--localize", mode)
        assert r.exit_code == 0, r.output
        rows = list(csv.DictReader((out / "detections.csv").open()))
        assert len(rows) >= 0.8 * len(times)
        errs[mode] = [np.hypot(float(r["n_m"]) - 0.8 * float(r["t_s"]), float(r["e_m"])) for r in rows]
        if mode == "centre":
            assert {r["localization"] for r in rows} == {"centre"}
        else:
            assert sum(r["localization"] == "box_fit" for r in rows) >= 0.8 * len(rows)
    # the box centre is not the projection of the car's 3-D centre (perspective on a 45° view): a bias of
    # a few decimetres along the view direction is inherent to box-centre localization (paper Eq. 37-41);
    # the box fit takes most of it out
    assert max(errs["centre"]) < 1.2 and np.mean(errs["centre"]) < 0.8
    print(
        f"locate on rendered frames: mean error centre {np.mean(errs['centre']):.3f} m, box fit {np.mean(errs['box-fit']):.3f} m"
    )
    assert np.mean(errs["box-fit"]) < 0.2 and np.mean(errs["box-fit"]) < 0.5 * np.mean(
        errs["centre"]
    )  # measured 0.105 vs 0.550 m
    bad = _locate_cli(tmp_path, tmp_path / "x", "--localize", "nope")
    assert bad.exit_code != 0 and "--localize" in bad.output and not (tmp_path / "x").exists()
    tracks = list(csv.DictReader((out / "tracks.csv").open()))
    assert tracks and abs(float(tracks[-1]["vn_mps"]) - 0.8) < 0.4
    assert len(list((out / "frames").glob("*.jpg"))) == len(times)


def _jpeg_variants(img):
    from PIL import Image

    out = {}
    for name, params in [
        ("baseline", []),
        ("progressive", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]),
        ("restart", [cv2.IMWRITE_JPEG_RST_INTERVAL, 2]),
        ("optimized", [cv2.IMWRITE_JPEG_OPTIMIZE, 1]),
    ]:
        ok, buf = cv2.imencode(".jpg", img, params)
        out[name] = buf.tobytes()
    import io

    exif = Image.Exif()
    exif[0x010F] = "encircle test camera"
    b = io.BytesIO()
    thumb = Image.fromarray(img[:, :, ::-1])
    thumb.save(b, format="JPEG", exif=exif.tobytes(), quality=90)
    out["pil_exif"] = b.getvalue()
    return out


def test_read_frame_truncation_and_corruption(tmp_path):
    from encircle.perception.footage import read_frame

    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    files = {f"{k}.jpg": v for k, v in _jpeg_variants(img).items()}
    files["a.png"] = cv2.imencode(".png", img)[1].tobytes()
    files["a.bmp"] = cv2.imencode(".bmp", img)[1].tobytes()
    for name, data in files.items():
        p = tmp_path / name
        p.write_bytes(data)
        got, why = read_frame(p)
        assert why == "" and got.shape == img.shape, (name, why)
        p.write_bytes(data + b"\x00trailing bytes")  # data after the end of the image is allowed
        assert read_frame(p)[1] == "", name
        for frac in (0.02, 0.3, 0.7, 0.97):
            p.write_bytes(data[: int(len(data) * frac)])
            got, why = read_frame(p)
            assert got is None and why, (name, frac)
            if name.endswith(".jpg"):
                assert why.startswith("truncated JPEG"), (name, frac, why)
            if name.endswith(".png"):
                assert why in ("truncated PNG (no IEND chunk)", "not a decodable image"), why
    (tmp_path / "e.png").write_bytes(b"")
    assert read_frame(tmp_path / "e.png") == (None, "empty file")
    (tmp_path / "t.jpg").write_text("not an image at all")
    assert read_frame(tmp_path / "t.jpg") == (None, "not a decodable image")
    assert read_frame(tmp_path / "missing.jpg")[1].startswith("cannot be read")
