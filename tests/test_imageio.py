import numpy as np
import pytest

from ar_relight.core.calibration import CameraCalibration, read_calibration, write_calibration
from ar_relight.core.errors import InputError
from ar_relight.core.imageio import read_exr, read_hdr_image, read_image8, write_exr, write_image8


def test_exr_keeps_float32_beyond_half_range(tmp_path):
    rgb = np.ones((4, 8, 3), np.float32)
    rgb[1, 2] = [2.0e6, 1.0e5, 7.0e4]  # a sun: over float16's 65504
    write_exr(tmp_path / "sun.exr", rgb, half=True)
    np.testing.assert_array_equal(read_exr(tmp_path / "sun.exr"), rgb)
    small = np.full((2, 4, 3), 0.1, np.float32)
    write_exr(tmp_path / "small.exr", small, half=True)
    np.testing.assert_allclose(read_exr(tmp_path / "small.exr"), small, rtol=1e-3)


def test_truncated_files_name_the_file(tmp_path):
    write_exr(tmp_path / "a.exr", np.ones((8, 16, 3), np.float32))
    data = (tmp_path / "a.exr").read_bytes()
    (tmp_path / "cut.exr").write_bytes(data[: len(data) // 3])
    with pytest.raises(InputError, match=r"cut\.exr: cannot read EXR"):
        read_exr(tmp_path / "cut.exr")
    write_image8(tmp_path / "f.png", np.full((10, 10, 3), 128, np.uint8))
    png = (tmp_path / "f.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(png[:20])
    with pytest.raises(InputError, match=r"cut\.png: cannot decode image"):
        read_image8(tmp_path / "cut.png")
    with pytest.raises(InputError, match=r"nope\.png: image file not found"):
        read_image8(tmp_path / "nope.png")
    with pytest.raises(InputError, match=r"unknown HDR image type '\.tif'"):
        read_hdr_image(tmp_path / "x.tif")


def test_image8_round_trip_is_rgb(tmp_path):
    img = np.zeros((4, 6, 3), np.uint8)
    img[..., 0] = 200  # red
    write_image8(tmp_path / "r.png", img)
    np.testing.assert_array_equal(read_image8(tmp_path / "r.png"), img)


def test_real_hdr_envmap_reads(shared_data):
    env = read_hdr_image(shared_data / "envmaps" / "ict_grace_256x128.hdr")
    assert env.shape == (128, 256, 3) and env.dtype == np.float32
    assert np.isfinite(env).all() and env.max() / np.median(env) > 1e3


def test_calibration_round_trip_and_errors(tmp_path):
    k = np.array([[600.0, 0, 320.5], [0, 601.0, 240.25], [0, 0, 1]])
    c = CameraCalibration(k, np.array([-0.2, 0.08, 1e-3, -5e-4, 0.0]), 640, 480,
                          {"rms_reprojection_error_px": 0.21})
    write_calibration(tmp_path / "cam.yml", c)
    back = read_calibration(tmp_path / "cam.yml")
    np.testing.assert_allclose(back.camera_matrix, k)
    np.testing.assert_allclose(back.dist_coeffs, c.dist_coeffs)
    assert (back.width, back.height) == (640, 480)
    assert back.extra["rms_reprojection_error_px"] == pytest.approx(0.21)
    (tmp_path / "bad.yml").write_text("%YAML:1.0\nimage_width: 640\nimage_height: 480\n")
    with pytest.raises(InputError, match=r"bad\.yml: field 'camera_matrix' is missing"):
        read_calibration(tmp_path / "bad.yml")
    with pytest.raises(InputError, match="calibration file not found"):
        read_calibration(tmp_path / "none.yml")


def test_reads_opencv_tutorial_calibration(shared_data):
    c = read_calibration(shared_data / "aruco" / "tutorial_camera_params.yml")
    assert c.fx == pytest.approx(628.158) and c.width is None
    assert c.dist_coeffs.shape == (5,)
