"""Board specs on the command line, the printable board (PNG, PDF) and live's --board."""

import re
import subprocess
import sys
import zlib

import numpy as np
import pytest

from ar_relight.core.board import DEFAULT_BOARD, BoardSpec, parse_board_spec
from ar_relight.core.calibration import CameraCalibration
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.tracking.detect import BoardDetector
from ar_relight.tracking.printable import page_image, write_board

from conftest import RECORDING, ROOT, one_line_error

TUTORIAL = "charuco:DICT_6X6_250:5x7:0.04:0.02"  # OpenCV's ChArUco tutorial board
GRID = "grid:DICT_4X4_50:4x3:0.05:0.04"  # 40 mm markers, 10 mm apart


def run(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "ar_relight", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("text", [TUTORIAL, GRID, DEFAULT_BOARD.spec,
                                  "charuco:DICT_APRILTAG_36h11:11x8:0.015:0.011",
                                  "grid:DICT_ARUCO_ORIGINAL:2x2:1e-05:5e-06"])
def test_spec_round_trip(text):
    board = parse_board_spec(text)
    assert board.spec == text
    assert parse_board_spec(board.spec) == board
    assert BoardSpec.from_dict(board.to_dict()) == board


def test_spec_reads_names_case_aside_and_keeps_grid_pitch():
    b = parse_board_spec("ChArUco:dict_6x6_250:5X7:0.04:0.02")
    assert b == parse_board_spec(TUTORIAL)
    g = parse_board_spec(GRID)
    # SQUARE_M of a grid is the marker pitch: 4 markers of 40 mm, 3 gaps of 10 mm.
    assert g.size_m == pytest.approx((0.19, 0.14))


@pytest.mark.parametrize("text, part, value", [
    ("charuco:9x6", "KIND:DICTIONARY", "charuco:9x6"),
    ("round:DICT_6X6_250:5x7:0.04:0.02", "KIND", "round"),
    ("charuco:DICT_6X6_25:5x7:0.04:0.02", "DICTIONARY", "DICT_6X6_25"),
    ("charuco:CharucoBoard:5x7:0.04:0.02", "DICTIONARY", "CharucoBoard"),
    ("charuco:DICT_6X6_250:5by7:0.04:0.02", "NXxNY", "5by7"),
    ("charuco:DICT_6X6_250:5x:0.04:0.02", "NXxNY", "'5x'"),
    ("charuco:DICT_6X6_250:1x7:0.04:0.02", "NXxNY", "1"),
    ("charuco:DICT_4X4_50:11x11:0.04:0.02", "NXxNY", "needs 60 markers"),
    ("grid:DICT_4X4_50:8x8:0.04:0.03", "NXxNY", "needs 64 markers"),
    ("charuco:DICT_6X6_250:5x7:4cm:0.02", "SQUARE_M", "4cm"),
    ("charuco:DICT_6X6_250:5x7:40:20", "SQUARE_M", "40"),
    ("charuco:DICT_6X6_250:5x7:nan:0.02", "SQUARE_M", "nan"),
    ("charuco:DICT_6X6_250:5x7:0.04:-0.02", "MARKER_M", "-0.02"),
    ("charuco:DICT_6X6_250:5x7:0.04:0.05", "MARKER_M", "0.05"),
])
def test_each_bad_part_is_named_on_one_line(text, part, value):
    with pytest.raises(InputError) as e:
        parse_board_spec(text)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("--board: ")
    assert part in msg and value in msg, msg


def test_manifest_boards_get_the_same_checks():
    d = parse_board_spec(GRID).to_dict() | {"squares_x": 20}
    with pytest.raises(InputError, match=r"board\.squares_x: a 20x3 grid board needs 60"):
        BoardSpec.from_dict(d)
    with pytest.raises(InputError, match=r"board\.dictionary"):
        BoardSpec.from_dict(d | {"dictionary": "ArucoDetector"})  # a cv2.aruco name, no dict


def _detect(image, board):
    """Board points found in a page image: (image points (N, 2), board x/y (N, 2), markers)."""
    h, w = image.shape
    f = float(max(w, h))  # any pinhole looking straight at the page; no distortion
    cal = CameraCalibration(np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]]),
                            np.zeros(5), w, h)
    det = BoardDetector(board, cal).detect(image)
    assert det is not None
    obj = det.object_points[:, :2] * [1.0, -1.0]  # world y = -board y (core.board)
    return det.image_points, obj, det.n_markers


def _true_scale(img_pts, obj, dpi, offset):
    """Fit pixel = s · board point + t per axis; check s is ``dpi`` to within a pixel over the
    points' span and t is the board's offset on the page. OpenCV draws each square edge on a
    whole pixel (measured: a 944 px span drawn 0.7 px long at 150 dpi), and the detector's
    corners are sub-pixel: one pixel over the span bounds the scale error, one pixel the
    offset (pixel centres at integers: the board's edge is at offset - 0.5)."""
    px_per_m = dpi / 0.0254
    for axis in (0, 1):
        a = np.c_[obj[:, axis], np.ones(len(obj))]
        (s, t), *_ = np.linalg.lstsq(a, img_pts[:, axis], rcond=None)
        span_px = np.ptp(obj[:, axis]) * px_per_m
        assert abs(s / px_per_m - 1) < 1.0 / span_px, (axis, s, px_per_m)
        assert abs(t - (offset[axis] - 0.5)) < 1.0, (axis, t, offset)


def test_png_states_its_dpi_true_size_and_is_detected(tmp_path):
    from PIL import Image

    board, dpi, margin = parse_board_spec(TUTORIAL), 100, 7.0
    info = write_board(tmp_path / "b.png", board, dpi, margin)
    with Image.open(tmp_path / "b.png") as im:
        im.load()
        stated, text, size, pixels = im.info["dpi"], im.text, im.size, np.asarray(im)
    # pHYs holds whole pixels per metre: 100 dpi = 3937.008 px/m is stored as 3937, off by
    # at most 0.5 px/m = 0.0127 dpi.
    assert stated == pytest.approx((dpi, dpi), abs=0.0127)
    assert parse_board_spec(text["ar-relight.board"]) == board
    assert text["ar-relight.board_mm"] == "200.000x280.000"
    assert text["ar-relight.page_mm"] == "214.000x294.000"
    assert text["ar-relight.dpi"] == "100"
    for got, mm in zip(size, (214.0, 294.0), strict=True):
        assert abs(got - mm * dpi / 25.4) <= 1.0  # rounded to whole pixels
    assert size == info.pixels
    img_pts, obj, markers = _detect(pixels, board)
    assert markers == 17 and len(img_pts) == 4 * 6  # every marker, every inner corner
    _true_scale(img_pts, obj, dpi, page_image(board, dpi, margin)[1][:2])


def test_grid_board_is_detected_at_true_size(tmp_path):
    board, dpi = parse_board_spec(GRID), 90
    image, box = page_image(board, dpi, 5.0)
    img_pts, obj, markers = _detect(image, board)
    assert markers == 12 and len(img_pts) == 48  # four corners of every marker
    _true_scale(img_pts, obj, dpi, box[:2])


def _pdf_objects(data):
    """{number: body} of a PDF, each found at the offset its cross-reference table gives."""
    start = int(re.search(rb"startxref\s+(\d+)\s+%%EOF\s*$", data)[1])
    xref = re.match(rb"xref\s+0 (\d+)\s+", data[start:])
    assert xref is not None
    rows = data[start + xref.end():].split(b"\n")[:int(xref[1])]
    objects = {}
    for n, row in enumerate(rows[1:], 1):
        at = int(row[:10])
        m = re.match(rb"(\d+) 0 obj\n", data[at:])
        assert m is not None and int(m[1]) == n
        objects[n] = data[at + m.end():data.index(b"\nendobj", at)]
    return objects


def test_pdf_page_is_board_plus_margins_in_points(tmp_path):
    board, dpi, margin = parse_board_spec(TUTORIAL), 120, 12.5
    write_board(tmp_path / "b.pdf", board, dpi, margin)
    data = (tmp_path / "b.pdf").read_bytes()
    assert data.startswith(b"%PDF-1.")
    objects = _pdf_objects(data)
    pt = 72 / 25.4
    box = [float(v) for v in re.search(rb"/MediaBox \[([^\]]+)\]", data)[1].split()]
    assert box[:2] == [0, 0]
    assert box[2:] == pytest.approx([(200 + 2 * margin) * pt, (280 + 2 * margin) * pt],
                                    abs=0.5)
    # The image is drawn over exactly the board, a margin from the left and bottom edges.
    content = next(b for b in objects.values() if b"/Board Do" in b)
    cm = [float(v) for v in re.search(rb"q ([-\d. ]+) cm", content)[1].split()]
    assert cm == pytest.approx([200 * pt, 0, 0, 280 * pt, margin * pt, margin * pt], abs=1e-3)
    # Its pixels are the board's, as the PNG's page holds them.
    xobj = next(b for b in objects.values() if b"/Subtype /Image" in b)
    w, h = (int(re.search(rb"/%s (\d+)" % k, xobj)[1]) for k in (b"Width", b"Height"))
    length = int(re.search(rb"/Length (\d+)", xobj)[1])
    stream = xobj[xobj.index(b"stream\n") + 7:][:length]
    pixels = np.frombuffer(zlib.decompress(stream), np.uint8).reshape(h, w)
    image, (x0, y0, bw, bh) = page_image(board, dpi, margin)
    assert (w, h) == (bw, bh)
    assert np.array_equal(pixels, image[y0:y0 + bh, x0:x0 + bw])


def test_page_refuses_what_it_cannot_draw():
    board = parse_board_spec("charuco:DICT_6X6_250:5x7:0.01:0.005")
    with pytest.raises(ParameterError, match=r"dpi: at 72 dpi a marker cell is 1\.8 px"):
        page_image(board, 72)  # 5 mm over 8 cells at 72 dpi
    with pytest.raises(ParameterError, match="dpi"):
        page_image(board, 20)
    with pytest.raises(ParameterError, match="margin_mm"):
        page_image(board, 300, -1.0)
    # Too many pixels: the dpi named with the most it may be, where a lower one still
    # draws the cells; the board named where none does (the page at 72 dpi is too large).
    with pytest.raises(ParameterError, match=r"^dpi: .* at most 680 dpi$"):
        page_image(parse_board_spec("charuco:DICT_5X5_100:7x5:0.1:0.08"), 1200)
    page_image(parse_board_spec("charuco:DICT_5X5_100:7x5:0.1:0.08"), 680)
    with pytest.raises(ParameterError, match=r"^board: .* too large to draw"):
        page_image(parse_board_spec("charuco:DICT_4X4_1000:40x40:0.2:0.1"), 1200)


def test_cli_board_writes_a_pdf_and_a_png(tmp_path):
    r = run("board", "--board", TUTORIAL, "--out", "x.pdf", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1 and "200.0 x 280.0 mm" in lines[0] and "300 dpi" in lines[0]
    assert (tmp_path / "x.pdf").read_bytes().startswith(b"%PDF")
    r = run("board", "--out", str(tmp_path / "d.png"), "--dpi", "150", "--margin-mm", "0")
    assert r.returncode == 0, r.stderr
    assert "280.0 x 200.0 mm" in r.stdout and "150 dpi" in r.stdout  # the default board
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.png", "x.pdf"]


def test_cli_board_refusals_write_nothing(tmp_path):
    out = str(tmp_path / "y.pdf")
    one_line_error(run("board", "--board", "charuco:DICT_6X6_250:5x:0.04:0.02", "--out", out),
                   "--board", "NXxNY", "'5x'")
    one_line_error(run("board", "--out", str(tmp_path / "y.jpg")), "y.jpg", "unknown suffix")
    one_line_error(run("board", "--out", out, "--dpi", "10"), "--dpi", "10")
    one_line_error(run("board", "--board", "charuco:DICT_6X6_250:5x7:0.01:0.005", "--out", out,
                       "--dpi", "72"), "--dpi", "marker cell")
    one_line_error(run("board", "--board", "charuco:DICT_4X4_1000:40x40:0.2:0.15", "--out",
                       out, "--dpi", "72"), "--board", "too large to draw")
    (tmp_path / "dir.png").mkdir()
    one_line_error(run("board", "--out", str(tmp_path / "dir.png")), "existing folder")
    assert [p.name for p in tmp_path.iterdir()] == ["dir.png"]  # no file, no temporary


def _map(tmp_path):
    from ar_relight.core.imageio import write_exr

    path = tmp_path / "room.exr"
    write_exr(path, np.full((8, 16, 3), 0.5, np.float32))
    return str(path)


def test_live_refuses_a_bad_board_before_any_camera(tmp_path):
    live = ("live", "--probe", _map(tmp_path), "--mesh", "sphere_cluster", "--port", "0")
    # Without --board the same command stops at the camera's set-up (no calibration for a
    # device): the board is refused before it.
    one_line_error(run(*live, "--camera", "0"), "--calibration")
    one_line_error(run(*live, "--camera", "0", "--board", "bad"), "--board", "'bad'")
    one_line_error(run(*live, "--camera", "0", "--board", "charuco:DICT_6X6_250:5x7:0.04:0"),
                   "--board", "MARKER_M", "0.0")


@pytest.mark.skipif(not (RECORDING / "manifest.json").is_file(), reason="no bundled recording")
def test_live_refuses_another_board_than_a_recordings(tmp_path):
    from ar_relight.core.recording import load_recording

    own = load_recording(RECORDING).board
    r = run("live", "--camera", str(RECORDING), "--probe", _map(tmp_path), "--mesh",
            "sphere_cluster", "--port", "0", "--board", TUTORIAL)
    one_line_error(r, "--board", "names its own board", own.spec, TUTORIAL)


def test_live_options_take_only_a_board_spec():
    from ar_relight.pipeline.live import LiveOptions

    assert LiveOptions(board=parse_board_spec(TUTORIAL)).board.squares_y == 7
    with pytest.raises(ParameterError, match="board: expected a BoardSpec"):
        LiveOptions(board=TUTORIAL)


def test_board_help():
    r = run("board", "--help")
    assert r.returncode == 0 and "usage: ar-relight board" in r.stdout
    assert DEFAULT_BOARD.spec in " ".join(r.stdout.split())
