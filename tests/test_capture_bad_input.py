"""Bad and extreme input to the capture stage and its neighbours, through the command line:
maps (``relight``, ``live --probe``), calibrations (``capture``, ``replay``, ``calibrate``),
map sizes, ``--max-hole``, brackets whose times or content say nothing true, and a light
clipped in every exposure (``capture --recover-response``).

A refusal is exit status 2 and one stderr line naming the thing and its value, with no
traceback and no output file left; what is read anyway says in the log what it left out.
"""

import os
import re
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_cli import _one_line_error, run

from ar_relight.core.imageio import write_exr, write_hdr

from conftest import RECORDING, ROOT

PROBE_CAL = "tabletop_default_probe.yml"
AR_CAL = "tabletop_default_ar.yml"


@pytest.fixture
def rec_copy(recording_copy):
    return recording_copy


def _capture(rec, out, *extra):
    return run("capture", str(rec), "--out", str(out), "--size", "64x32", *extra)


def _refused(r, out, *words):
    _one_line_error(r, *words)
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if ".part" in p.name]  # no temporary left


# -- environment maps ---------------------------------------------------------------------

def _broken_maps(folder):
    """{file: words its refusal must hold}: truncated files of both formats, files that are
    no image, an EXR without colour."""
    import OpenEXR

    env = np.full((32, 64, 3), 0.5, np.float32)
    env[5, 9] = 300.0
    write_exr(folder / "full.exr", env)
    write_hdr(folder / "full.hdr", env)
    cases = {}
    for suffix in (".exr", ".hdr"):
        data = (folder / f"full{suffix}").read_bytes()
        (folder / f"cut{suffix}").write_bytes(data[: len(data) // 2])
        cases[f"cut{suffix}"] = "truncated"
        (folder / f"text{suffix}").write_text("these are words, not pixels\n")
        cases[f"text{suffix}"] = "not a" + (" Radiance HDR file" if suffix == ".hdr" else "n "
                                            "OpenEXR file")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"Z": np.ones((32, 64), np.float32)}) as f:
        f.write(str(folder / "depth.exr"))
    cases["depth.exr"] = "no colour channels (R, G, B or Y); it has Z"
    return cases


def test_relight_refuses_maps_that_cannot_be_read_on_one_line(tmp_path):
    for name, words in _broken_maps(tmp_path).items():
        out = tmp_path / f"{name}.npz"
        r = run("relight", "sphere_cluster", str(tmp_path / name), "--out", str(out))
        # One line: OpenEXR's and OpenCV's own reports of the file are not shown.
        _refused(r, out, name, words)


def test_relight_reads_a_map_with_half_colour_and_float_alpha(tmp_path):
    import OpenEXR

    env = np.full((32, 64, 3), 0.5, np.float32)
    env[5, 9] = [300.0, 200.0, 100.0]
    planes = {c: np.ascontiguousarray(env[..., i].astype(np.float16)) for i, c in enumerate("RGB")}
    planes["A"] = np.ones((32, 64), np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, planes) as f:
        f.write(str(tmp_path / "room.exr"))
    r = run("-v", "relight", "sphere_cluster", str(tmp_path / "room.exr"), "--out",
            str(tmp_path / "r.npz"))
    assert r.returncode == 0, r.stderr
    assert "room.exr: read R, G, B (HALF); left out A (alpha)" in r.stderr
    assert (tmp_path / "r.npz").stat().st_size > 0


def test_live_refuses_a_truncated_map_as_its_probe_on_one_line(tmp_path):
    write_exr(tmp_path / "full.exr", np.full((32, 64, 3), 0.5, np.float32))
    data = (tmp_path / "full.exr").read_bytes()
    (tmp_path / "cut.exr").write_bytes(data[: len(data) - 16])
    r = run("live", "--camera", str(RECORDING), "--probe", str(tmp_path / "cut.exr"),
            "--mesh", "sphere_cluster", "--port", "0", "--duration", "5")
    _one_line_error(r, "cut.exr", "cannot read EXR", "truncated or corrupt")


def _live(probe, mesh):
    return run("live", "--camera", str(RECORDING), "--probe", str(probe), "--mesh", str(mesh),
               "--port", "0", "--duration", "5")


@pytest.mark.parametrize("name", ["cut.exr", "cut.hdr", "text.exr", "text.hdr", "depth.exr"])
def test_live_reads_its_probe_map_before_the_object(tmp_path, name):
    """The map is read (and refused) before the object's mesh and transfer are: with a mesh
    that cannot be read either, the one line names the map."""
    cases = _broken_maps(tmp_path)
    (tmp_path / "broken.obj").write_text("v 0 0 0\nf 1 2 3\n")  # a face of missing vertices
    r = _live(tmp_path / name, tmp_path / "broken.obj")
    _one_line_error(r, name, cases[name])
    assert "broken.obj" not in r.stderr


def test_live_with_a_good_probe_map_then_refuses_the_broken_mesh(tmp_path):
    # The other order's witness: the mesh of the test above is refused once the map is read.
    _broken_maps(tmp_path)
    (tmp_path / "broken.obj").write_text("v 0 0 0\nf 1 2 3\n")
    _one_line_error(_live(tmp_path / "full.exr", tmp_path / "broken.obj"), "broken.obj",
                    "refers to no vertex")


def _nan_map(folder):
    env = np.full((32, 64, 3), 0.5, np.float32)
    env[3, 4, 1], env[7, 8, 0], env[9, 9, 2] = np.nan, np.inf, -1.0
    import OpenEXR  # write_exr itself refuses what is not finite

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"RGB": env}) as f:
        f.write(str(folder / "nan.exr"))
    return folder / "nan.exr"


def test_a_map_file_with_pixels_that_are_not_light_has_one_policy(tmp_path):
    """relight and live (its probe and its fallback) refuse a map file with NaN, Inf or
    negative pixels, naming their counts and --repair; with --repair both read it, said."""
    bad = _nan_map(tmp_path)
    words = ("nan.exr", "2 of 2048 pixels are NaN or Inf and 1 are negative", "--repair")
    out = tmp_path / "r.npz"
    _refused(run("relight", "sphere_cluster", str(bad), "--method", "exact", "--out", str(out)),
             out, *words)
    _one_line_error(_live(bad, "sphere_cluster"), *words)
    (tmp_path / "broken.obj").write_text("v 0 0 0\nf 1 2 3\n")
    r = run("live", "--camera", str(RECORDING), "--probe", str(bad), "--repair", "--mesh",
            str(tmp_path / "broken.obj"), "--port", "0", "--duration", "5")
    # Past the map (read, the repair said) to the mesh, the error's one line.
    assert r.returncode == 2 and "repaired 2 of 2048 pixels" in r.stderr, r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith(f"ar-relight live: error: "
                                                        f"{tmp_path / 'broken.obj'}")
    r = run("relight", "sphere_cluster", str(bad), "--method", "exact", "--repair", "--out",
            str(out))
    assert r.returncode == 0 and "repaired 2 of 2048 pixels" in r.stderr, r.stderr
    assert out.is_file()


# -- calibrations -------------------------------------------------------------------------

BAD_CALIBRATIONS = {
    "garbage": ("hello: [unclosed\n  garbage ::: %\n", "not an OpenCV YAML/XML file (line 2"),
    "no_matrix": ("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n",
                  "field 'camera_matrix' is missing"),
    "two_by_two": ("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: "
                   "!!opencv-matrix\n   rows: 2\n   cols: 2\n   dt: d\n   data: [1., 0., 0., 1.]\n",
                   "field 'camera_matrix' must be 3x3, got 2x2"),
}


@pytest.mark.parametrize("case", sorted(BAD_CALIBRATIONS))
def test_capture_and_replay_name_a_calibration_that_is_not_one(rec_copy, case):
    m, write, cal = rec_copy
    text, words = BAD_CALIBRATIONS[case]
    (cal / PROBE_CAL).write_text(text)
    (cal / AR_CAL).write_text(text)
    rec = write(m)
    out = rec.parent / "env.exr"
    _refused(_capture(rec, out, "--response", str(ROOT / "calibration" /
                                                 "tabletop_default_probe_response.csv")),
             out, PROBE_CAL, words)
    r = run("replay", str(rec), "--mesh", "sphere_cluster", "--out", str(rec.parent / "o"),
            "--max-frames", "2")
    _one_line_error(r, AR_CAL, words)
    assert not (rec.parent / "o").exists()


def test_calibrate_writes_the_name_it_is_given(tmp_path):
    for name in ("probe.yaml", "probe.yml"):
        r = run("calibrate", str(RECORDING), "--camera", "probe", "--out", str(tmp_path / name))
        assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["probe.yaml", "probe.yml"]
    t0 = time.perf_counter()
    r = run("calibrate", str(RECORDING), "--camera", "probe", "--out", str(tmp_path / "p.txt"))
    _refused(r, tmp_path / "p.txt", "--out", "p.txt", "suffix '.txt'", ".yml or .yaml")
    assert time.perf_counter() - t0 < 30


def test_capture_refuses_a_calibration_made_for_another_size(rec_copy):
    m, write, cal = rec_copy
    text = (cal / PROBE_CAL).read_text()
    (cal / PROBE_CAL).write_text(text.replace("image_width: 640", "image_width: 320")
                                 .replace("image_height: 480", "image_height: 240"))
    rec = write(m)
    out = rec.parent / "env.exr"
    _refused(_capture(rec, out), out, PROBE_CAL, "made for 320x240 images", "640x480")


# -- sizes and settings -------------------------------------------------------------------

def _small_calibration(path, source):
    """``source``'s calibration, said to be made for 320 x 240 images, written at ``path``."""
    path.write_text(Path(source).read_text().replace("image_width: 640", "image_width: 320")
                    .replace("image_height: 480", "image_height: 240"))
    return path


@pytest.mark.parametrize("camera", ["recording", "video file"])
def test_live_names_its_calibration_made_for_another_size(tmp_path, camera):
    """The AR video's size is checked by the calibration's one rule (the probe's too, above):
    the file given is named, with both sizes."""
    cal = _small_calibration(tmp_path / "small.yml", ROOT / "calibration" / AR_CAL)
    source = RECORDING
    if camera == "video file":
        source = tmp_path / "v.avi"
        os.symlink(RECORDING / "ar" / "frames.avi", source)
    out = tmp_path / "out"
    r = run("live", "--camera", str(source), "--calibration", str(cal), "--probe",
            str(RECORDING), "--mesh", "sphere_cluster", "--port", "0", "--duration", "5",
            "--record", str(out))
    _one_line_error(r, "small.yml: made for 320x240 images, but the video's frames are "
                       "640x480")
    assert not out.exists()


def test_replay_names_its_calibration_made_for_another_size(rec_copy):
    m, write, cal = rec_copy
    _small_calibration(cal / AR_CAL, cal / AR_CAL)
    rec = write(m)
    out = rec.parent / "o"
    r = run("replay", str(rec), "--mesh", "sphere_cluster", "--out", str(out), "--max-frames",
            "2")
    _one_line_error(r, f"{AR_CAL}: made for 320x240 images, but the video's frames are "
                       "640x480")
    assert not out.exists()


@pytest.mark.parametrize("size", ["8192x4096", "100000x50000"])
def test_capture_refuses_a_map_that_cannot_fit_with_the_numbers(tmp_path, size):
    out = tmp_path / "env.exr"
    t0 = time.perf_counter()
    r = run("capture", str(RECORDING), "--out", str(out), "--size", size)
    _refused(r, out, "--size", f"a {size} map", "GiB of memory", "GiB available")
    assert re.search(r"needs about [\d,.]+ GiB .* of the [\d,.]+ GiB available", r.stderr)
    assert time.perf_counter() - t0 < 15  # it ran 23 s and died of memory at 8192x4096


@pytest.mark.parametrize("value", ["-1", "1.5"])
def test_capture_names_the_max_hole_flag(tmp_path, value):
    out = tmp_path / "env.exr"
    r = run("capture", str(RECORDING), "--out", str(out), "--max-hole", value)
    _refused(r, out, "--max-hole", value, ">= 0.0 and <= 1.0")
    assert "max_hole_fraction" not in r.stderr


# -- brackets that say nothing true -------------------------------------------------------

def test_capture_refuses_a_view_whose_frames_all_carry_one_time(rec_copy):
    m, write, _ = rec_copy
    for f in m["probe_sequences"][0]["views"][4]["frames"]:
        f["exposure_s"] = 0.008  # taken at 1/8000 .. 1/2 s
    rec = write(m)
    out = rec.parent / "env.exr"
    _refused(_capture(rec, out), out, "v04_e", "exposure 0.008 s does not match the frame",
             "as bright as the times say")


def _frames_of_view(m, view, folder, edit):
    """Replace a view's frames by edited copies (PNG, lossless) in ``folder``."""
    for f in m["probe_sequences"][0]["views"][view]["frames"]:
        img = cv2.imread(str(RECORDING / f["file"]))
        name = folder / (os.path.basename(f["file"])[:-4] + ".png")
        cv2.imwrite(str(name), edit(img))
        f["file"] = str(name)


def test_capture_reports_a_view_black_in_every_exposure(rec_copy):
    m, write, cal = rec_copy
    _frames_of_view(m, 5, cal.parent, np.zeros_like)
    rec = write(m)
    out = rec.parent / "env.exr"
    r = _capture(rec, out)
    assert r.returncode == 0, r.stderr
    assert "view 5" in r.stderr and "is black in every exposure" in r.stderr
    assert "empty views (black or clipped in every exposure): 1" in r.stdout
    assert out.is_file()


def test_capture_recovers_a_response_with_a_light_clipped_in_every_exposure(rec_copy):
    """A bare bulb metered for the room: its samples have fewer than two usable exposures,
    carry no equation and are kept out of the solve, which they would make singular."""
    m, write, cal = rec_copy

    def bulb(img):
        img = img.copy()
        img[200:216, 300:316] = 255
        return img

    _frames_of_view(m, 4, cal.parent, bulb)
    rec = write(m)
    out = rec.parent / "env.exr"
    r = _capture(rec, out, "--recover-response")
    assert r.returncode == 0, r.stderr
    assert out.is_file() and (cal / "tabletop_default_probe_response.csv").is_file()
    share = re.search(r"holds ([\d.]+)% of the map's power as a lower bound", r.stderr)
    assert share and 0 < float(share[1]) < 100, r.stderr
    assert f"{share[1]}% of the map's power" in r.stdout
