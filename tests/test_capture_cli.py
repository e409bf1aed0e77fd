"""``ar-relight capture`` and ``bench capture`` end to end, and their errors on bad input."""

import json

import numpy as np
import pytest
from test_cli import _one_line_error, run

from ar_relight.capture import response_path
from ar_relight.envmap import read_envmap

from conftest import RECORDING, ROOT

RESPONSE = response_path(ROOT / "calibration" / "tabletop_default_probe.yml")


def test_capture_writes_a_map_a_preview_and_timings(tmp_path):
    out, preview = tmp_path / "env.exr", tmp_path / "env.png"
    r = run("capture", str(RECORDING / "probe" / "seq_001"), "--out", str(out), "--response",
            str(RESPONSE), "--preview", str(preview), "--size", "128x64")
    assert r.returncode == 0, r.stderr
    env = read_envmap(out)
    assert env.shape == (64, 128, 3) and np.all(np.isfinite(env)) and env.min() >= 0
    assert preview.stat().st_size > 0
    for stage in ("decode", "consistency", "merge", "reprojection+blend", "seq_001"):
        assert stage in r.stdout, r.stdout


@pytest.fixture
def broken_recording(recording_copy, tmp_path):
    """The bundled recording's manifest to be broken by each test (see conftest)."""
    manifest, write, _ = recording_copy
    return manifest, write, tmp_path


def _capture(rec, tmp, *extra):
    return run("capture", str(rec), "--out", str(tmp / "env.exr"), "--response", str(RESPONSE),
               "--size", "64x32", *extra)


def test_missing_exposure_time_is_named(broken_recording):
    m, write, tmp = broken_recording
    del m["probe_sequences"][0]["views"][3]["frames"][1]["exposure_s"]
    _one_line_error(_capture(write(m), tmp), "probe_sequences[0].views[3].frames[1].exposure_s")


def test_frames_of_another_size_and_unreadable_frames_are_named(broken_recording):
    import cv2

    m, write, tmp = broken_recording
    small = tmp / "small.jpg"
    cv2.imwrite(str(small), np.zeros((240, 320, 3), np.uint8))
    m["probe_sequences"][0]["views"][2]["frames"][4]["file"] = str(small)
    _one_line_error(_capture(write(m), tmp), "small.jpg", "frame is (240, 320, 3), expected "
                                                          "(480, 640, 3)")
    garbage = tmp / "garbage.jpg"
    garbage.write_bytes(b"not a jpeg at all")
    m["probe_sequences"][0]["views"][2]["frames"][4]["file"] = str(garbage)
    _one_line_error(_capture(write(m), tmp), "garbage.jpg", "cannot decode image")


def test_a_rig_that_leaves_the_sphere_unseen_is_refused(broken_recording):
    m, write, tmp = broken_recording
    seq = m["probe_sequences"][0]
    seq["views"] = [v for v in seq["views"] if v["pitch_deg"] == 0]
    rec = write(m)
    _one_line_error(_capture(rec, tmp), "probe sequence seq_000", "of the sphere unseen",
                    "limit 2.0%")
    r = _capture(rec, tmp, "--max-hole", "1")
    assert r.returncode == 0, r.stderr
    assert "filled from neighbours" in r.stderr
    assert np.all(np.isfinite(read_envmap(tmp / "env.exr")))


def test_bad_arguments(tmp_path):
    _one_line_error(run("capture", str(RECORDING), "--out", "x.exr", "--size", "100x100"),
                    "--size", "100x100")
    _one_line_error(run("capture", str(RECORDING), "--out", "x.exr", "--sequence", "seq_9"),
                    "--sequence", "seq_9", "seq_000, seq_001")
    _one_line_error(run("capture", str(tmp_path), "--out", "x.exr"), "not inside a recording")


def test_bench_capture_smoke(tmp_path):
    r = run("bench", "capture", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    row = json.loads((tmp_path / "capture.json").read_text())["rows"][0]
    assert row["sequence"] == "seq_000" and row["median_ms"] > 0
    assert 0 <= row["median_rel_error"] < 1 and np.isfinite(row["power_ratio"])
