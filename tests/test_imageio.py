import logging
import re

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


# -- HDR files other tools write ---------------------------------------------------------------

def _exr(path, channels, parts=None, header=None):
    """Write an EXR with OpenEXR directly: ``channels`` name -> array of any pixel type, or
    ``parts``, a list of such dicts (a multi-part file)."""
    import OpenEXR

    base = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
            **(header or {})}
    # OpenEXR's binding reads an array's buffer as if it were C-contiguous.
    channels = {k: np.ascontiguousarray(v) for k, v in (channels or {}).items()}
    parts = [{k: np.ascontiguousarray(v) for k, v in p.items()} for p in parts or []] or None
    if parts is None:
        with OpenEXR.File(base, channels) as f:
            f.write(str(path))
        return
    with OpenEXR.File([OpenEXR.Part(dict(base), ch, name=f"p{i}")
                       for i, ch in enumerate(parts)]) as f:
        f.write(str(path))


RGB = np.random.default_rng(5).random((8, 16, 3)).astype(np.float32) * 4
# float16 keeps 11 significant bits: relative rounding <= 2^-11 for normal values; below
# 2^-14 its steps are 2^-24 apart, so rounding there is <= 2^-25 absolute.
HALF_RTOL, HALF_ATOL = 2.0 ** -11, 2.0 ** -25


def _planes(rgb, dtypes):
    return {c: rgb[..., i].astype(d) for i, (c, d) in enumerate(zip("RGB", dtypes, strict=True))}


@pytest.mark.parametrize(("name", "channels", "left_out"), [
    ("rgba_half", {"RGBA": np.dstack([RGB, np.ones((8, 16))]).astype(np.float16)},
     "left out A (alpha)"),
    ("rgb_half_a_float", {**_planes(RGB, "eee"), "A": np.ones((8, 16), np.float32)},
     "left out A (alpha)"),
    ("r_float_gb_half", _planes(RGB, "fee"), None),
    ("layers_and_depth", {"RGB": RGB, "Z": RGB[..., 0], "diffuse.R": RGB[..., 1]},
     "left out Z, diffuse.R"),
])
def test_exr_reads_rgb_of_any_pixel_type_and_says_what_it_left_out(tmp_path, caplog, name,
                                                                    channels, left_out):
    _exr(tmp_path / f"{name}.exr", channels)
    with caplog.at_level(logging.INFO, logger="ar_relight.core.imageio"):
        rgb = read_exr(tmp_path / f"{name}.exr")
    assert rgb.shape == (8, 16, 3) and rgb.dtype == np.float32
    np.testing.assert_allclose(rgb, RGB, rtol=HALF_RTOL, atol=HALF_ATOL)
    assert f"{name}.exr: read R, G, B" in caplog.text
    if left_out:
        assert left_out in caplog.text


def test_exr_of_unsigned_integers_layers_and_parts(tmp_path, caplog):
    counts = np.arange(8 * 16 * 3, dtype=np.uint32).reshape(8, 16, 3)
    _exr(tmp_path / "uint.exr", {"RGB": counts})
    with caplog.at_level(logging.INFO, logger="ar_relight.core.imageio"):
        np.testing.assert_array_equal(read_exr(tmp_path / "uint.exr"), counts)
        # Colour only in one layer: that layer is the colour.
        _exr(tmp_path / "beauty.exr", {f"beauty.{c}": RGB[..., i] for i, c in enumerate("RGB")})
        np.testing.assert_array_equal(read_exr(tmp_path / "beauty.exr"), RGB)
        # A depth part first, the colour in the second part.
        _exr(tmp_path / "parts.exr", None, parts=[{"Z": RGB[..., 0]}, {"RGB": RGB}])
        np.testing.assert_array_equal(read_exr(tmp_path / "parts.exr"), RGB)
    assert "stored as unsigned integers" in caplog.text
    assert "colour from layer 'beauty'" in caplog.text
    assert "read part 1; left out the other 1 parts" in caplog.text


def test_exr_luminance_only_is_grey_and_a_data_window_is_placed(tmp_path, caplog):
    _exr(tmp_path / "y.exr", {"Y": RGB[..., 1]})
    with caplog.at_level(logging.WARNING, logger="ar_relight.core.imageio"):
        grey = read_exr(tmp_path / "y.exr")
    np.testing.assert_array_equal(grey, np.repeat(RGB[..., 1:2], 3, axis=2))
    assert "luminance only (Y): read as grey" in caplog.text
    window = {"dataWindow": (np.array([2, 1], np.int32), np.array([9, 4], np.int32)),
              "displayWindow": (np.array([0, 0], np.int32), np.array([15, 7], np.int32))}
    _exr(tmp_path / "dw.exr", {"RGB": RGB[:4, :8]}, header=window)
    img = read_exr(tmp_path / "dw.exr")
    assert img.shape == (8, 16, 3)
    np.testing.assert_array_equal(img[1:5, 2:10], RGB[:4, :8])
    assert img.sum() == pytest.approx(float(RGB[:4, :8].sum()), rel=1e-6)  # 0 elsewhere


def test_exr_that_cannot_be_read_is_refused_on_one_line(tmp_path, capfd):
    _exr(tmp_path / "depth.exr", {"Z": RGB[..., 0], "N.x": RGB[..., 1]})
    _exr(tmp_path / "two.exr", {**{f"a.{c}": RGB[..., 0] for c in "RGB"},
                                **{f"b.{c}": RGB[..., 1] for c in "RGB"}})
    write_exr(tmp_path / "full.exr", np.ones((64, 128, 3), np.float32))
    data = (tmp_path / "full.exr").read_bytes()
    cases = {"depth.exr": "no colour channels (R, G, B or Y); it has N.x, Z",
             "two.exr": "layers 'a', 'b' all hold R, G, B"}
    for cut in (100, len(data) // 2, len(data) - 8):  # in the header, the pixels, the last
        (tmp_path / f"cut{cut}.exr").write_bytes(data[:cut])
        cases[f"cut{cut}.exr"] = "truncated or corrupt"
    (tmp_path / "text.exr").write_text("not an image at all")
    cases["text.exr"] = "cannot read EXR: Unable to open"
    (tmp_path / "empty.exr").write_bytes(b"")
    cases["empty.exr"] = "empty file (0 bytes)"
    capfd.readouterr()
    for name, words in cases.items():
        with pytest.raises(InputError, match=rf"{name}: .*{re.escape(words)}"):
            read_exr(tmp_path / name)
    # OpenEXR's own reports of the bad files went to the log, not to the terminal.
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def _rgbe_flat(rgb):
    """(n1, n2, 3) float → flat (not run-length encoded) RGBE bytes, scanline by scanline."""
    m = rgb.max(axis=-1)
    mant, exp = np.frexp(m)
    scale = np.where(m > 0, mant * 256.0 / np.where(m > 0, m, 1), 0)
    out = np.zeros((*rgb.shape[:2], 4), np.uint8)
    out[..., :3] = np.floor(rgb * scale[..., None])
    out[..., 3] = np.where(m > 0, exp + 128, 0)
    return out.tobytes()


@pytest.mark.parametrize("res", ["-Y 4 +X 8", "+Y 4 +X 8", "-Y 4 -X 8", "+Y 4 -X 8",
                                 "+X 8 -Y 4", "+X 8 +Y 4", "-X 8 -Y 4", "-X 8 +Y 4"])
def test_radiance_file_in_any_orientation(tmp_path, res):
    # Pixel (row, col) of the image (row 0 at the top) holds 2^(row * 8 + col) / 2^16: each
    # is a power of two, exact in RGBE; the file stores the scanlines its line says.
    img = (2.0 ** (np.arange(32).reshape(4, 8) - 16)).astype(np.float32)[..., None].repeat(3, 2)
    first, _, second, _ = res.split()
    s1, a1, s2 = first[0], first[1], second[0]
    scan = img if a1 == "Y" else img.transpose(1, 0, 2)  # scanlines along the first axis
    if a1 == "Y":
        scan = scan[:: -1 if s1 == "+" else 1, :: -1 if s2 == "-" else 1]
    else:
        scan = scan[:: -1 if s1 == "-" else 1, :: -1 if s2 == "+" else 1]
    header = f"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n{res}\n".encode()
    (tmp_path / "o.hdr").write_bytes(header + _rgbe_flat(scan))
    np.testing.assert_array_equal(read_hdr_image(tmp_path / "o.hdr"), img)


def test_radiance_file_with_a_line_before_its_magic(tmp_path):
    img = np.full((4, 8, 3), 0.5, np.float32)
    (tmp_path / "v.hdr").write_bytes(b"VIEW= -vtv\n#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n"
                                     b"-Y 4 +X 8\n" + _rgbe_flat(img))
    np.testing.assert_array_equal(read_hdr_image(tmp_path / "v.hdr"), img)


def test_real_radiance_file_with_a_line_before_its_magic(shared_data):
    # Debevec's memorial.hdr starts with a VIEW= line (cv2.imread alone returns None).
    env = read_hdr_image(shared_data / "brackets" / "memorial" / "memorial.hdr")
    assert env.shape == (768, 512, 3) and np.isfinite(env).all() and env.max() > 0


def test_radiance_file_that_cannot_be_read_is_refused_on_one_line(tmp_path, capfd):
    from ar_relight.core.imageio import write_hdr

    rng = np.random.default_rng(1)
    write_hdr(tmp_path / "full.hdr", (rng.random((64, 128, 3)) * 10).astype(np.float32))
    data = (tmp_path / "full.hdr").read_bytes()
    cases = {}
    for cut in (60, len(data) // 10, len(data) // 2, len(data) - 10):
        (tmp_path / f"cut{cut}.hdr").write_bytes(data[:cut])
        cases[f"cut{cut}.hdr"] = "truncated"
    (tmp_path / "text.hdr").write_text("not an image at all")
    cases["text.hdr"] = "not a Radiance HDR file"
    (tmp_path / "xyz.hdr").write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_xyze\n\n-Y 1 +X 1\n"
                                       b"\x80\x80\x80\x81")
    cases["xyz.hdr"] = "pixel format '32-bit_rle_xyze' is not read"
    (tmp_path / "res.hdr").write_bytes(b"#?RADIANCE\n\n-Y 4 -Y 8\n" + bytes(128))
    cases["res.hdr"] = "bad Radiance resolution line b'-Y 4 -Y 8'"
    capfd.readouterr()
    for name, words in cases.items():
        with pytest.raises(InputError, match=rf"{name}: .*{re.escape(words)}"):
            read_hdr_image(tmp_path / name)
    out, err = capfd.readouterr()  # OpenCV's "RGBE read error" went to the log
    assert out == "" and err == ""


def test_content_of_the_other_format_is_read_as_what_it_is(tmp_path, caplog):
    from ar_relight.core.imageio import write_hdr

    img = np.full((4, 8, 3), 2.0, np.float32)
    write_hdr(tmp_path / "a.hdr", img)
    (tmp_path / "really_hdr.exr").write_bytes((tmp_path / "a.hdr").read_bytes())
    write_exr(tmp_path / "b.exr", img)
    (tmp_path / "really_exr.hdr").write_bytes((tmp_path / "b.exr").read_bytes())
    with caplog.at_level(logging.WARNING, logger="ar_relight.core.imageio"):
        np.testing.assert_array_equal(read_hdr_image(tmp_path / "really_hdr.exr"), img)
        np.testing.assert_array_equal(read_hdr_image(tmp_path / "really_exr.hdr"), img)
    assert "is Radiance RGBE despite its suffix" in caplog.text
    assert "is OpenEXR despite its suffix" in caplog.text


# -- calibration files ---------------------------------------------------------------------------

_MATRIX = "!!opencv-matrix\n   rows: {r}\n   cols: {c}\n   dt: d\n   data: [{d}]\n"


@pytest.mark.parametrize(("text", "words"), [
    ("hello: [unclosed\n  garbage ::: %\n", "not an OpenCV YAML/XML file (line 2: Missing ,"),
    ("just some words\n", "not an OpenCV YAML/XML file (line 1: Only collections"),
    ("\x89PNG\x00\x01binary", "not an OpenCV YAML/XML file"),
    ("", "empty file"),
    ("- 1\n- 2\n", "not a YAML mapping of fields"),
    ("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n",
     "field 'camera_matrix' is missing"),
    ("%YAML:1.0\n---\ncamera_matrix: " + _MATRIX.format(r=2, c=2, d="1., 0., 0., 1."),
     "field 'camera_matrix' must be 3x3, got 2x2"),
    ("%YAML:1.0\n---\ncamera_matrix: " + _MATRIX.format(r=3, c=3, d="1., 0., 0., 1."),
     "field 'camera_matrix' says rows 3, cols 3 but has 4 values"),
    ("camera_matrix: 5\n", "field 'camera_matrix' must be a matrix (rows, cols, data), got 5"),
    ("camera_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 1]\n",
     "field 'camera_matrix' must be 3x3, got 1x9"),
    ("camera_matrix: [[500, 0, 320], [0, 500, 240], [0, 0, 2]]\n",
     "field 'camera_matrix' is not an intrinsic matrix (fx, fy > 0, last row 0 0 1), got "
     "[[500.0"),
    ("camera_matrix: [[500, 0, 320], [0, 500, 240], [0, 0, 1]]\nimage_width: abc\n"
     "image_height: 480\n", "field 'image_width' must be a number, got 'abc'"),
    ("camera_matrix: [[500, 0, 320], [0, 500, 240], [0, 0, 1]]\nimage_width: 640\n",
     "field 'image_width' is given but 'image_height' is not"),
    ("camera_matrix: [[500, 0, 320], [0, 500, 240], [0, 0, 1]]\n"
     "distortion_coefficients: [0.1, 0.2, 0.3]\n",
     "field 'distortion_coefficients' must be (4, 5, 8, 12, 14) finite values, got [0.1"),
])
def test_a_calibration_that_is_not_one_is_named_with_its_field(tmp_path, capfd, text, words):
    (tmp_path / "cam.yaml").write_bytes(text.encode("latin-1"))
    capfd.readouterr()
    with pytest.raises(InputError, match=rf"cam\.yaml: {re.escape(words)}"):
        read_calibration(tmp_path / "cam.yaml")
    assert capfd.readouterr() == ("", "")


def test_calibration_layouts_other_tools_write(tmp_path):
    k = [[500.0, 0, 320], [0, 501, 240], [0, 0, 1]]
    ros = ("image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
           "  data: [500, 0, 320, 0, 501, 240, 0, 0, 1]\ndistortion_model: plumb_bob\n"
           "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.1, 0.01, 0, 0, 0]\n")
    (tmp_path / "ros.yaml").write_text(ros)
    (tmp_path / "plain.yaml").write_text(f"camera_matrix: {k}\n")
    for name in ("ros.yaml", "plain.yaml"):
        c = read_calibration(tmp_path / name)
        np.testing.assert_array_equal(c.camera_matrix, k)
        assert c.source == tmp_path / name
    assert (c.width, c.height) == (None, None)
    assert read_calibration(tmp_path / "ros.yaml").dist_coeffs.tolist() == [-0.1, 0.01, 0, 0, 0]


def test_calibration_is_written_under_the_name_given(tmp_path):
    from ar_relight.core.errors import ParameterError

    c = CameraCalibration(np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]]), np.zeros(5),
                          640, 480)
    for name in ("c.yaml", "c.yml", "C.YAML"):
        write_calibration(tmp_path / name, c)
        assert read_calibration(tmp_path / name).fx == 600
    assert sorted(p.name for p in tmp_path.iterdir()) == ["C.YAML", "c.yaml", "c.yml"]
    with pytest.raises(ParameterError, match=r"^path: a calibration is written as \.yml or "
                                             r"\.yaml, got '.*c\.txt' \(suffix '\.txt'\)"):
        write_calibration(tmp_path / "c.txt", c)
    assert not (tmp_path / "c.txt").exists() and len(list(tmp_path.iterdir())) == 3


def test_calibration_refuses_frames_of_another_size(tmp_path):
    c = CameraCalibration(np.eye(3), np.zeros(5), 640, 480, source=tmp_path / "p.yml")
    c.check_image_size(640, 480, "the frames")
    with pytest.raises(InputError, match=r"p\.yml: made for 640x480 images, but the frames "
                                         r"are 320x240"):
        c.check_image_size(320, 240, "the frames")
    CameraCalibration(np.eye(3), np.zeros(5), None, None).check_image_size(1, 1, "any")
