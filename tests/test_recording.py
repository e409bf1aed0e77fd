"""The recording format: the bundled session loads, and bad manifests name the bad field."""

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from ar_relight.core.board import BoardSpec
from ar_relight.core.calibration import CameraCalibration, write_calibration
from ar_relight.core.errors import InputError
from ar_relight.core.imageio import write_image8
from ar_relight.core.recording import (
    MANIFEST,
    ARFrame,
    CalibrationSequence,
    ExposureFrame,
    ProbeSequence,
    ProbeView,
    load_recording,
    manifest_dict,
    write_manifest,
)

from conftest import RECORDING, ROOT

MAX_BYTES = 40 * 1024 * 1024


def test_bundled_recording_is_complete(recording):
    assert len(recording.ar_frames) >= 150
    assert len(recording.probe_sequences) >= 2
    for seq in recording.probe_sequences:
        assert len(seq.views) >= 12
        assert all(len(v.frames) >= 5 for v in seq.views)
    cams = {s.camera for s in recording.calibration_sequences}
    assert cams == {"ar", "probe"}
    assert recording.truth is not None and (recording.truth / "truth.json").is_file()
    size = sum(p.stat().st_size for p in RECORDING.rglob("*") if p.is_file())
    assert size <= MAX_BYTES, f"{size / 2**20:.1f} MiB"


def test_probe_sequences_bracket_the_light_change(recording, truth):
    first, second = recording.probe_sequences[:2]
    assert first.complete_s <= recording.ar_frames[0].timestamp_s
    assert second.complete_s > truth["change_time_s"]
    assert second.complete_s < recording.ar_frames[-1].timestamp_s


def _tiny_recording(folder):
    """A minimal valid recording with tiny files, to corrupt field by field."""
    folder.mkdir()
    img = np.full((4, 4, 3), 100, np.uint8)
    write_image8(folder / "p.png", img)
    (folder / "v.avi").write_bytes(b"not checked here")
    write_calibration(folder / "c.yml", CameraCalibration(np.eye(3) * [100, 100, 1] + [[0, 0, 2],
                      [0, 0, 2], [0, 0, 0]], np.zeros(5), 4, 4))
    frame = {"file": "p.png", "exposure_s": 0.01, "timestamp_s": 0.0}
    manifest = {
        "schema": "ar-relight.recording", "schema_version": 1, "name": "tiny",
        "board": {"kind": "charuco", "dictionary": "DICT_5X5_100", "squares_x": 7,
                  "squares_y": 5, "square_length_m": 0.04, "marker_length_m": 0.03},
        "ar_camera": {"calibration": "c.yml", "video": "v.avi",
                      "frames": [{"index": 0, "timestamp_s": 0.0, "exposure_s": 0.01},
                                 {"index": 1, "timestamp_s": 0.033, "exposure_s": 0.01}]},
        "probe_camera": {"calibration": "c.yml"},
        "probe_sequences": [{"id": "s0", "views": [{"yaw_deg": 0, "pitch_deg": 0,
                                                    "frames": [frame]}]}],
    }
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return manifest


def _expect(tmp_path, manifest, *words):
    (tmp_path / "r" / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(InputError) as e:
        load_recording(tmp_path / "r")
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_bad_manifests_name_the_first_bad_field(tmp_path):
    good = _tiny_recording(tmp_path / "r")
    assert load_recording(tmp_path / "r").name == "tiny"

    m = copy.deepcopy(good)
    m["schema_version"] = 7
    _expect(tmp_path, m, "manifest.json: schema_version", "unknown version 7")
    m = copy.deepcopy(good)
    m["probe_sequences"][0]["views"][0]["frames"][0]["exposure_s"] = -1
    _expect(tmp_path, m, "probe_sequences[0].views[0].frames[0].exposure_s",
            "expected a positive number, got -1")
    m = copy.deepcopy(good)
    del m["ar_camera"]["video"]
    _expect(tmp_path, m, "ar_camera.video: missing")
    m = copy.deepcopy(good)
    m["probe_sequences"][0]["views"][0]["frames"][0]["file"] = "gone.png"
    _expect(tmp_path, m, "frames[0].file", "'gone.png' not found")
    m = copy.deepcopy(good)
    m["ar_camera"]["frames"][1]["timestamp_s"] = 0.0
    _expect(tmp_path, m, "ar_camera.frames[1].timestamp_s", "not after")
    m = copy.deepcopy(good)
    m["board"]["dictionary"] = "DICT_9X9"
    _expect(tmp_path, m, "board.dictionary", "DICT_9X9")
    m = copy.deepcopy(good)
    m["probe_camera"]["position_m"] = [0.1, "up", 0.0]
    _expect(tmp_path, m, "probe_camera.position_m", "expected 3 finite numbers",
            "[0.1, 'up', 0.0]")
    m["probe_camera"]["position_m"] = [0.1, 0.2]
    _expect(tmp_path, m, "probe_camera.position_m", "[0.1, 0.2]")
    (tmp_path / "r" / "manifest.json").write_text("{ not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_recording(tmp_path / "r")


def test_not_a_recording(tmp_path):
    with pytest.raises(InputError, match="recording folder not found"):
        load_recording(tmp_path / "none")
    with pytest.raises(InputError, match=r"not a recording: no manifest\.json"):
        load_recording(tmp_path)


def _fields(rec):
    """``manifest_dict``'s arguments from a loaded recording (absolute paths)."""
    return dict(name=rec.name, board=rec.board, ar_calibration=rec.ar_calibration,
                ar_video=rec.ar_video, ar_frames=rec.ar_frames,
                probe_calibration=rec.probe_calibration, probe_sequences=rec.probe_sequences,
                calibration_sequences=rec.calibration_sequences,
                response_sequences=rec.response_sequences, truth=rec.truth,
                created_by=rec.raw.get("created_by"), probe_position_m=rec.probe_position_m)


def test_written_manifest_loads_back_with_the_same_values(tmp_path):
    folder = tmp_path / "r"
    board = BoardSpec.from_dict(_tiny_recording(folder)["board"])
    write_image8(folder / "sub" / "q.png", np.full((4, 4, 3), 50, np.uint8))
    (folder / "truth").mkdir()
    f0 = ExposureFrame(Path("p.png"), 0.01, -1.5)
    f1 = ExposureFrame(Path("sub/q.png"), 0.08, -1.25)
    fields = dict(
        name="tiny", board=board, ar_calibration="c.yml", ar_video=Path("v.avi"),
        ar_frames=(ARFrame(0, 0.0, 0.01), ARFrame(1, 0.033, 0.02)),
        probe_calibration="c.yml",
        probe_sequences=(ProbeSequence("s0", (ProbeView(15.0, -52.0, (f0, f1)),
                                              ProbeView(105.0, 0.0, (f1,)))),),
        calibration_sequences=(CalibrationSequence("probe", board, ("p.png", "sub/q.png")),),
        response_sequences={"ar": (f1, f0)}, truth="truth", created_by="a test",
        probe_position_m=(0.4, -0.1, 0.05))
    assert write_manifest(folder, **fields) == folder / MANIFEST

    rec = load_recording(folder)
    root = folder.resolve()

    def absolute(frame):
        return ExposureFrame(root / frame.file, frame.exposure_s, frame.timestamp_s)

    assert (rec.name, rec.board, rec.ar_frames) == ("tiny", board, fields["ar_frames"])
    assert (rec.ar_calibration, rec.ar_video, rec.probe_calibration) == (
        root / "c.yml", root / "v.avi", root / "c.yml")
    assert rec.probe_sequences == (ProbeSequence("s0", (
        ProbeView(15.0, -52.0, (absolute(f0), absolute(f1))),
        ProbeView(105.0, 0.0, (absolute(f1),)))),)
    assert rec.calibration_sequences == (CalibrationSequence(
        "probe", board, (root / "p.png", root / "sub" / "q.png")),)
    assert rec.response_sequences == {"ar": (absolute(f1), absolute(f0))}
    assert rec.truth == root / "truth" and rec.manifest_path == root / MANIFEST
    assert rec.raw["created_by"] == "a test" and rec.probe_position_m == (0.4, -0.1, 0.05)
    # What was loaded (absolute paths) writes the same manifest again.
    assert manifest_dict(folder, **_fields(rec)) == rec.raw


@pytest.mark.parametrize("name", ["tabletop_default", "tabletop_cup"])
def test_writer_reproduces_the_bundled_manifests(name):
    recording = load_recording(ROOT / "recordings" / name)
    text = json.dumps(manifest_dict(recording.root, **_fields(recording)), indent=1) + "\n"
    assert text == recording.manifest_path.read_text(encoding="utf-8")
