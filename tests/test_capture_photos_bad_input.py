"""``ar-relight capture PHOTOS... --geometry ...``: bad input refused on one line, naming the
file or flag and its value, exit status 2, no map written, whatever the photos' bit depth:

- exposure times the photos contradict (8-bit through their response, 16-bit on their linear
  levels);
- response flags (``--response``, ``--response-method``, ``--recover-response``): a file given
  is checked at any bit depth, and 16-bit photos, read as linear, refuse all three;
- image circles (``--circle``, ``--circle-back``) against the photo they describe, before any
  merge: a circle cut by the photo's edge is taken, one off the photo (or its lens's half)
  is not;
- a folder of photos stands for its images (``cli.folders``, calibrate's rule); a recording's
  folder keeps its meaning.
"""

import cv2
import numpy as np
import pytest

from ar_relight.capture.geometry import GEOMETRIES
from ar_relight.capture.response import InverseResponse, write_response
from ar_relight.cli import capture as capture_cli
from ar_relight.cli import main
from ar_relight.core.errors import ParameterError
from ar_relight.world.config import PROBE_CAMERA
from ar_relight.world.photos import write_bracket

from conftest import RECORDING

TIMES = [1 / 100, 1 / 25, 1 / 6]
SIZE = ["--size", "32x16"]
FMTS = ["png", "png16"]  # 8-bit through the sensor's response, 16-bit linear


def _scene(h=32, w=64):
    """A smooth radiance image, 10x from its darkest to its brightest pixel: every photo of
    the bracket has well-exposed pixels in common with its neighbours."""
    yy, xx = np.mgrid[0:h, 0:w] / np.array([h, w])[:, None, None]
    rad = 0.5 * 10.0 ** (xx + 0.3 * np.sin(6 * yy))
    return np.stack([rad, 0.9 * rad, 0.8 * rad], axis=-1).astype(np.float32)


def _bracket(folder, fmt, shape=(32, 64)):
    """Three photos at TIMES (EXIF) in ``folder``: their paths as str."""
    folder.mkdir(parents=True, exist_ok=True)
    return [str(p) for p in write_bracket(_scene(*shape), folder, TIMES, fmt=fmt).files]


def _list(folder, files, times):
    """A list file giving ``times`` (seconds) to ``files``."""
    from pathlib import Path

    path = folder / "list.txt"
    path.write_text("# times: seconds\n" + "".join(
        f"{Path(f).name} {t!r}\n" for f, t in zip(files, times, strict=True)))
    return str(path)


def _response(tmp_path):
    """The stand-in probe camera's true inverse response as a CSV."""
    path = tmp_path / "response.csv"
    write_response(path, InverseResponse(PROBE_CAMERA.sensor.response.inverse_table(), "true"))
    return str(path)


def _refused(capsys, argv, out, *words):
    """One stderr line holding each of ``words``, status 2, no map (nor its temporary)."""
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "Traceback" not in err[0]
    for w in words:
        assert w in err[0], (w, err[0])
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if ".part" in p.name]
    return err[0]


def _capture(files, out, *extra):
    return ["capture", *files, "--geometry", "equirect", "--out", str(out), *SIZE, *extra]


@pytest.fixture
def no_merge(monkeypatch):
    """Fails a test whose refusal comes after the merge has started."""
    def merge(*a, **k):
        raise AssertionError("merged before the input was refused")

    monkeypatch.setattr(capture_cli, "merge_photos", merge)


# -- 1. exposure times the photos contradict, at both bit depths -----------------------------

@pytest.mark.parametrize("fmt", FMTS)
@pytest.mark.parametrize("case", ["reversed", "one a stop off", "two at one time"])
def test_times_the_photos_contradict_are_refused_at_both_bit_depths(tmp_path, capsys, fmt,
                                                                     case):
    files = _bracket(tmp_path, fmt)
    times = {"reversed": TIMES[::-1], "one a stop off": [TIMES[0], 2 * TIMES[1], TIMES[2]],
             "two at one time": [TIMES[0], TIMES[1], TIMES[1]]}[case]
    out = tmp_path / "env.exr"
    extra = ["--list", _list(tmp_path, files, times)]
    if fmt == "png":  # the response given: the same check without a recovery before it
        extra += ["--response", _response(tmp_path)]
    line = _refused(capsys, _capture(files, out, *extra), out, "photo_0", "exposure")
    assert "does not match" in line or "darker than" in line, line


@pytest.mark.parametrize("fmt", FMTS)
def test_true_times_are_taken_at_both_bit_depths(tmp_path, capsys, fmt):
    files = _bracket(tmp_path, fmt)
    out = tmp_path / "env.exr"
    extra = ["--list", _list(tmp_path, files, TIMES)]
    if fmt == "png":
        extra += ["--response", _response(tmp_path)]
    assert main(_capture(files, out, *extra)) == 0, capsys.readouterr().err
    assert out.is_file()


def test_8bit_times_contradicted_are_refused_while_the_response_is_recovered(tmp_path,
                                                                              capsys):
    """Without --response the recovery's own order check refuses them first."""
    files = _bracket(tmp_path, "png")
    out = tmp_path / "env.exr"
    _refused(capsys, _capture(files, out, "--list", _list(tmp_path, files, TIMES[::-1])), out,
             "photo_0", "exposure times do not match")


# -- 2. response flags, at any bit depth ------------------------------------------------------

@pytest.mark.parametrize("fmt", FMTS)
def test_a_missing_response_file_is_refused_at_both_bit_depths(tmp_path, capsys, fmt,
                                                                no_merge):
    files = _bracket(tmp_path, fmt)
    out = tmp_path / "env.exr"
    missing = str(tmp_path / "nowhere.csv")
    _refused(capsys, _capture(files, out, "--response", missing), out, missing,
             "response file not found")


@pytest.mark.parametrize("flags, words", [
    (["--response", "RESPONSE"], ["--response: ", "response.csv", "16-bit", "linear"]),
    (["--response-method", "opencv-robertson"], ["--response-method: opencv-robertson",
                                                 "16-bit", "linear"]),
    (["--recover-response"], ["--recover-response: ", "16-bit", "linear"]),
])
def test_16bit_photos_refuse_a_response(tmp_path, capsys, flags, words, no_merge):
    """16-bit photos are linear: a response given with them would not be used, so it is
    refused rather than ignored."""
    files = _bracket(tmp_path, "png16")
    out = tmp_path / "env.exr"
    flags = [_response(tmp_path) if f == "RESPONSE" else f for f in flags]
    _refused(capsys, _capture(files, out, *flags), out, *words)


@pytest.mark.parametrize("fmt", FMTS)
@pytest.mark.parametrize("flags, words", [
    (["--recover-response"], ["--recover-response", "give one of the two"]),
    (["--response-method", "opencv-debevec"], ["--response-method: opencv-debevec",
                                               "give one of the two"]),
])
def test_a_response_file_and_a_recovery_contradict(tmp_path, capsys, fmt, flags, words):
    files = _bracket(tmp_path, fmt)
    out = tmp_path / "env.exr"
    _refused(capsys, _capture(files, out, "--response", _response(tmp_path), *flags), out,
             *words)


def test_an_unknown_response_method_is_refused_before_anything(tmp_path, capsys):
    files = _bracket(tmp_path, "png16")
    out = tmp_path / "env.exr"
    with pytest.raises(SystemExit) as e:
        main(_capture(files, out, "--response-method", "bogus"))
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and "--response-method" in err[0]
    assert "'bogus'" in err[0] and not out.exists()


def test_8bit_photos_use_the_response_given_and_say_so(tmp_path, capsys):
    files = _bracket(tmp_path, "png")
    out = tmp_path / "env.exr"
    response = _response(tmp_path)
    assert main(_capture(files, out, "--response", response)) == 0
    assert f"response: {response}" in capsys.readouterr().out
    assert out.is_file()


# -- 3. image circles against the photo they describe -----------------------------------------

def _geometry(files, out, geometry, *flags):
    return ["capture", *files, "--geometry", geometry, "--out", str(out), *SIZE, *flags]


@pytest.mark.parametrize("geometry, flag, value, words", [
    # wholly outside the 64x32 photo
    ("mirror-ball", "--circle", "1000,1000,20", ["is not on the 64x32 photo", "x -0.5..63.5"]),
    ("fisheye-up", "--circle", "100,16,10", ["is not on the 64x32 photo"]),
    # overlapping it, but its centre off the photo: less than half the disc in it
    ("mirror-ball", "--circle", "-10,16,20", ["is not on the 64x32 photo"]),
    ("fisheye-up", "--circle", "32,40,12", ["is not on the 64x32 photo", "y -0.5..31.5"]),
    # centre on it, the outline wholly outside
    ("mirror-ball", "--circle", "32,16,500", ["puts the whole outline outside the 64x32",
                                              "at most 36.4 px"]),
    ("mirror-ball", "--circle", "32,16,0.5", ["under 1 px"]),
    # a dual fisheye's lens reads only its own half
    ("dual-fisheye", "--circle", "48,16,15", ["left half (the front lens's) of the 64x32",
                                              "x -0.5..31.5"]),
    ("dual-fisheye", "--circle-back", "16,16,15", ["right half (the back lens's) of the 64x32",
                                                   "x 31.5..63.5"]),
    ("dual-fisheye", "--circle-back", "48,16,90", ["puts the whole outline outside"]),
])
def test_circles_off_the_photo_are_refused_before_the_merge(tmp_path, capsys, geometry, flag,
                                                            value, words, no_merge):
    files = _bracket(tmp_path, "png16")
    out = tmp_path / "env.exr"
    line = _refused(capsys, _geometry(files, out, geometry, f"{flag}={value}"), out,
                    f"{flag}: {value}", "photo_00.png", *words)
    print(line)


@pytest.mark.parametrize("geometry, flags", [
    ("mirror-ball", ["--circle", "8,16,14"]),               # cut by the left edge
    ("fisheye-up", ["--circle", "32,16,30"]),               # a circle wider than the photo
    ("dual-fisheye", ["--circle", "15.5,15.5,16", "--circle-back=60,15.5,16"]),
])
def test_circles_cut_by_the_photo_edge_are_taken(tmp_path, capsys, geometry, flags):
    """A circle partly out of frame maps what the photo holds; what it would have shown is
    filled and reported as unseen."""
    files = _bracket(tmp_path, "png16")
    out = tmp_path / "env.exr"
    assert main(_geometry(files, out, geometry, *flags)) == 0, capsys.readouterr().err
    assert "unseen" in capsys.readouterr().out
    assert out.is_file()


def test_the_library_checks_circles_in_every_mapping():
    """The rule lives in the geometries (``Geometry.check_circles``): mappers, maps and the
    mirror ball's pair name their own parameter (the CLI turns it into the flag)."""
    photo = np.ones((32, 64, 3), np.float32)
    ball = GEOMETRIES["mirror-ball"]
    with pytest.raises(ParameterError, match=r"^circle: 1000,1000,20 is not on the 64x32"):
        ball.mapper((32, 64), 16, circle=(1000, 1000, 20))
    with pytest.raises(ParameterError, match=r"^circle: .* photo\.png"):
        ball.to_envmap(photo, None, 16, where="photo.png", circle=(-3, 5, 10))
    with pytest.raises(ParameterError, match=r"^circle: "):
        ball.to_envmap_reference(photo, None, 16, circle=(30, 16, 300))
    with pytest.raises(ParameterError, match=r"^circle_b: 99,5,10 is not on"):
        ball.pair_mapper((32, 64), (32, 64), 16, circle=(30, 16, 10), circle_b=(99, 5, 10))
    with pytest.raises(ParameterError, match=r"^circle_b: "):
        ball.to_envmap_pair(photo, None, photo, None, 16, circle=(30, 16, 10),
                            circle_b=(30, 99, 10))
    with pytest.raises(ParameterError, match=r"^circle_b: "):
        ball.to_envmap_pair_reference(photo, None, photo, None, 16, circle=(30, 16, 10),
                                      circle_b=(30, 99, 10))
    dual = GEOMETRIES["dual-fisheye"]
    with pytest.raises(ParameterError, match=r"^circle_back: .*right half"):
        dual.to_envmap_reference(photo, None, 16, circle=(16, 16, 15), circle_back=(16, 16, 15))
    with pytest.raises(ParameterError, match=r"^circle: "):
        GEOMETRIES["fisheye-up"].to_envmap_reference(photo, None, 16, circle=(70, 16, 10))
    # On the photo (edges at -0.5 and w - 0.5): taken.
    ball.mapper((32, 64), 16, circle=(-0.5, 31.5, 20))


# -- 4. a folder of photos ---------------------------------------------------------------------

@pytest.mark.parametrize("fmt", FMTS)
def test_a_folder_of_photos_is_its_images(tmp_path, capsys, fmt):
    """The folder's images, sorted (calibrate's rule); a list file, notes and a subfolder in
    it are not photos. The map is the one its files give."""
    folder = tmp_path / "photos"
    files = _bracket(folder, fmt)
    extra = ["--response", _response(tmp_path)] if fmt == "png" else []
    lst = _list(folder, files, TIMES)
    (folder / "notes.txt").write_text("bracket of the lab\n")
    (folder / "older.png").mkdir()  # a folder named like an image is none
    by_folder, by_files = tmp_path / "folder.exr", tmp_path / "files.exr"
    assert main(_capture([str(folder)], by_folder, "--list", lst, *extra)) == 0
    assert "3 photos" in capsys.readouterr().out
    assert main(_capture(files[::-1], by_files, "--list", lst, *extra)) == 0
    a, b = (cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in (by_folder, by_files))
    np.testing.assert_array_equal(a, b)


def test_folder_images_are_sorted_by_name_any_case(tmp_path):
    from ar_relight.cli import calibrate
    from ar_relight.cli.folders import folder_images

    assert calibrate.folder_images is folder_images  # one rule for both commands
    for name in ("b.PNG", "a.jpg", "c.tif", "list.txt", "d.exr"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in folder_images(tmp_path)] == ["a.jpg", "b.PNG", "c.tif"]


@pytest.mark.parametrize("content", ["nothing", "no images"])
def test_a_folder_without_images_is_refused(tmp_path, capsys, content):
    folder = tmp_path / "photos"
    folder.mkdir()
    if content == "no images":
        (folder / "list.txt").write_text("# times: seconds\na.png 0.01\n")
        (folder / "sub.jpg").mkdir()
    out = tmp_path / "env.exr"
    _refused(capsys, _capture([str(folder)], out), out, str(folder), "no images (.png, .jpg")


def test_a_folder_without_geometry_is_not_a_recording(tmp_path, capsys):
    folder = tmp_path / "photos"
    _bracket(folder, "png16")
    out = tmp_path / "env.exr"
    _refused(capsys, ["capture", str(folder), "--out", str(out)], out, str(folder),
             "not inside a recording (no manifest.json", "--geometry")


def test_a_recording_folder_keeps_its_meaning(tmp_path, capsys):
    out = tmp_path / "env.exr"
    _refused(capsys, _capture([str(RECORDING)], out), out, "--geometry",
             "is a recording folder (the rig)")
    files = _bracket(tmp_path / "photos", "png16")
    _refused(capsys, _capture([str(RECORDING), *files], out), out, str(RECORDING),
             "is a recording folder", "on its own")
