"""`ar-relight replay` on the bundled recording, end to end, and its handling of bad input."""

import contextlib
import csv
import io
import json
import re

import cv2
import numpy as np
import pytest

from ar_relight.cli import main
from ar_relight.core.errors import InputError
from ar_relight.pipeline import behind_camera, place_mesh
from ar_relight.prt.mesh import load_mesh
from ar_relight.sinks import VideoSink

from conftest import RECORDING


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["replay", str(RECORDING), "--mesh", "torus_knot", "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "frames.csv").read_text().splitlines()))
    return out, rows, json.loads((out / "truth_errors.json").read_text()), printed.getvalue()


def test_outputs_complete(replayed, recording):
    out, rows, *_ = replayed
    assert sorted(p.name for p in out.iterdir()) == ["composite.mp4", "frames.csv",
                                                      "report.html", "truth_errors.json"]
    cap = cv2.VideoCapture(str(out / "composite.mp4"))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    cap.release()
    assert n == len(recording.ar_frames) == len(rows) and size == (640, 480)
    assert [int(r["frame"]) for r in rows] == list(range(len(rows)))
    for key in ("timestamp_s", "status", "lighting_version", "lighting_fidelity",
                "lighting_method", "rvec_x", "tvec_z_m", "detect_ms", "render_ms",
                "composite_ms", "encode_ms"):
        assert key in rows[0]
    html = (out / "report.html").read_text()
    assert html.count("<img") >= 3  # frame time, lighting latency, pose error
    # The lighting table: a row per change of light, both latencies; and a row each time the
    # table's albedo, found in the frames (the first frame, then four), was bounced again.
    assert "<th>latency (first)</th>" in html and "<th>latency (full)</th>" in html
    assert html.count("<td>built</td>") == 4
    assert html.count("table albedo") >= 2
    # The truth sections: three frames side by side (ours, truth, error; shadow likewise).
    assert html.count("<img") >= 3 + 3 * 6


def _first_of_the_second_light(rows):
    """The first frame showing a version of the second change of light (the paper's method
    publishes a coarse and a full version per change: the first frames show the first
    change's full one, bounced again with the table's albedo)."""
    # By 2 s the first light's versions re-bounced with the table's albedo (found within
    # its first 4 x 0.2 s) are in; the light changes at 3 s.
    first = int(rows[60]["lighting_version"])
    return min(int(r["frame"]) for r in rows if int(r["lighting_version"] or 0) > first)


def test_lighting_changes_once_and_in_order(replayed, recording):
    _, rows, *_ = replayed
    tracked = [r for r in rows if r["status"] == "tracked"]
    versions = [int(r["lighting_version"]) for r in tracked]
    assert np.all(np.diff(versions) >= 0)  # never back to an older lighting
    assert {r["lighting_method"] for r in rows} == {"paper"}
    # The first change's full version from the start; the second's full version at the end.
    assert tracked[0]["lighting_fidelity"] == tracked[-1]["lighting_fidelity"] == "full"
    full = sorted({int(r["lighting_version"]) for r in tracked
                   if r["lighting_fidelity"] == "full"})
    # The first light's full version, bounced again with the table's albedo found in the
    # first frame (shown from frame 0) and again from four frames; then the second light's.
    assert len(full) == 3 and versions[0] == full[0] and versions[-1] == full[2]
    # What the command says: the first light's version re-bounced from frame 0, the second's
    # first version shown (coarse, or full if the full one was ready by the next frame) and
    # its full one.
    printed = replayed[3]
    assert re.search(rf"seq_000: lighting v{full[0]} \(full\) first shown at frame 0, .*table "
                     rf"albedo [0-9., ]+ found in the frames", printed), printed
    first, fv = re.search(r"seq_001: lighting v(\d) \((?:coarse|full)\) first shown at frame "
                          r"\d+, \d+ ms(?:; full v(\d) at frame \d+, \d+ ms)? after",
                          printed).groups()
    assert full[2] == int(fv or first)
    second = recording.probe_sequences[1]
    first_v2 = _first_of_the_second_light(rows)
    # Not before the sequence was complete; within the lighting rebuild's time after it
    # (a few hundred ms is ten frames at 30 fps; 30 frames = 1 s is a broken worker).
    assert recording.ar_frames[first_v2].timestamp_s >= second.complete_s
    assert recording.ar_frames[first_v2].timestamp_s < second.complete_s + 1.0


def test_object_changes_colour_with_the_light(replayed):
    out, rows, *_ = replayed
    cap = cv2.VideoCapture(str(out / "composite.mp4"))
    frames = []
    for _ in range(len(rows)):
        frames.append(cap.read()[1])
    cap.release()
    # Same view just before and well after the new lighting: the object's pixels (where the
    # composite departs from the bare recorded frame) change colour, the table does not.
    bare = cv2.VideoCapture(str(RECORDING / "ar" / "frames.avi"))
    raw = [bare.read()[1] for _ in range(len(rows))]
    bare.release()
    first_v2 = _first_of_the_second_light(rows)

    def chroma(i):  # mean colour of the object's pixels, as shares of B + G + R
        mask = np.abs(frames[i].astype(int) - raw[i]).sum(axis=2) > 40
        assert mask.sum() > 2000
        c = frames[i][mask].mean(axis=0)
        return c / c.sum()

    # The change across the lighting switch is far larger than between two frames six
    # frames apart under one lighting (the view moves; the light does not).
    same = np.abs(chroma(first_v2 - 1) - chroma(first_v2 - 7)).max()
    switch = np.abs(chroma(first_v2 + 5) - chroma(first_v2 - 1)).max()
    assert switch > 3 * same, (switch, same)


# The stand-in world's AR video is Motion-JPEG through OpenCV: decoded against the same frames
# before coding it moves the table's channel means by up to 4.9 % in linear radiance (the cup,
# R and B; the knot up to 4.3 %; BENCHMARKS.md, "Two cameras"). The camera scale is read from
# those coded frames, so the object carries that shift, which the truth (before any coding)
# does not have: the per-channel mean is bounded by the 1.5 % target plus it.
CODEC_SHIFT = 0.05


def composite_targets(ev):
    """The composite against the recording's low-noise truth (<= 1 % per pixel on the object,
    ~1.3 % in the shadow ratio) with two cameras that disagree, over every covered pixel of
    every truth frame at once: every truth frame scored (none shown while its light was still
    on its way), the shadow within the 3 % target, the AR camera's unannounced exposure step
    followed within 1 s, each channel's mean within the 1.5 % target plus the world's codec
    shift (above). The relative-RMS (5 %) and PSNR (35 dB) targets over all covered pixels are
    not claimed: the rim mixes the recorded frame's own per-pixel noise (18-25 % at 16 spp)
    into the composite, which the truth's 1024 spp does not have (BENCHMARKS.md)."""
    p = ev["pooled"]
    assert p["frames"] == 8 and not ev.get("within_latency"), ev.get("within_latency")
    assert p["shadow_rel_rms"] <= 0.03, p  # target: shadow <= 3 %
    for v in (p["object_mean_rel"], *p["object_mean_rel_rgb"]):
        assert abs(v) <= 0.015 + CODEC_SHIFT, p  # target 1.5 %, plus the codec's shift
    # The shadow target means something here: the bare frame, without the shadow, misses it.
    assert ev["shadow_bare_rel_rms_median"] > 0.03, ev["summary"]
    (step,) = ev["camera_scale"]["steps"]
    assert not step["announced"] and step["recovery_s"] is not None, step
    assert step["recovery_s"] <= 1.0, step  # target: back within 2 % in <= 1 s


def test_pose_and_composite_against_truth(replayed):
    _, _, ev, _ = replayed
    # Issue targets at ~0.5 m: median rotation <= 0.5 deg, translation <= 2 mm.
    assert ev["rotation_median_deg"] <= 0.5
    assert ev["translation_median_m"] <= 0.002
    composite_targets(ev)


@pytest.mark.parametrize(("method", "frames", "changes"), [("sh", 170, 2), ("ng2003", 30, 1)])
def test_replay_with_a_peer_method(tmp_path, recording, capsys, method, frames, changes):
    """sh and ng2003 replay the recording end to end: every frame shows their (one, full)
    version of the light; sh's run is long enough for the recorded change (frame 152)."""
    out = tmp_path / "out"
    assert main(["replay", str(RECORDING), "--mesh", "sphere_cluster", "--out", str(out),
                 "--method", method, "--max-frames", str(frames), "--no-truth"]) == 0
    printed = capsys.readouterr().out
    rows = list(csv.DictReader((out / "frames.csv").read_text().splitlines()))
    assert len(rows) == frames and {r["lighting_method"] for r in rows} == {method}
    shown = [r for r in rows if r["lighting_version"] not in ("", "0")]
    assert len(shown) > frames - 5 and {r["lighting_fidelity"] for r in shown} == {"full"}
    versions = [int(r["lighting_version"]) for r in shown]
    # The first light's version is bounced again with the table's albedo found in the first
    # frame (before it is shown) and from four frames: two more versions.
    assert sorted(set(versions)) == list(range(2, changes + 3))
    assert versions == sorted(versions)
    if changes == 2:
        t = recording.ar_frames[_first_of_the_second_light(rows)].timestamp_s
        assert recording.probe_sequences[1].complete_s <= t < \
            recording.probe_sequences[1].complete_s + 1.0
    html = (out / "report.html").read_text()
    assert html.count(f"<td>{method}</td><td>light changed</td>") == changes
    assert html.count("<td>built</td>") == changes + 2
    # shown: every change's version but the first light's own (re-bounced before frame 0)
    assert printed.count("(full) first shown at frame") == changes + 1


def test_mesh_far_larger_than_the_board(recording):
    mesh = load_mesh("torus_knot")
    mesh.vertices = mesh.vertices * 100.0  # a mesh in centimetres read as metres
    with pytest.raises(InputError, match=r"across.*metres"):
        place_mesh(mesh, recording.board)


def test_behind_camera():
    v = np.array([[0, 0, 0], [0.1, 0.1, 0.1]], np.float32)
    T = np.eye(4)
    T[2, 3] = 0.5
    assert not behind_camera(v, T)
    T[2, 3] = -0.5
    assert behind_camera(v, T)


def _short_recording(tmp_path, recording, n_video, n_listed, calib=None):
    """A copy of the bundled recording's manifest whose video has n_video frames and whose
    manifest lists n_listed (the rest cannot be decoded)."""
    m = json.loads((RECORDING / "manifest.json").read_text())
    src = cv2.VideoCapture(str(RECORDING / "ar" / "frames.avi"))
    (tmp_path / "ar").mkdir()
    w = cv2.VideoWriter(str(tmp_path / "ar" / "frames.avi"), cv2.VideoWriter_fourcc(*"MJPG"),
                        30, (640, 480))
    for _ in range(n_video):
        w.write(src.read()[1])
    w.release()
    src.release()

    def absolute(rel):
        return str((RECORDING / rel).resolve())

    for s in m["probe_sequences"]:
        for v in s["views"]:
            for f in v["frames"]:
                f["file"] = absolute(f["file"])
    for s in m.get("response_sequences", []):
        for f in s["frames"]:
            f["file"] = absolute(f["file"])
    m["calibration_sequences"] = []
    m["ar_camera"]["calibration"] = calib or absolute(m["ar_camera"]["calibration"])
    m["probe_camera"]["calibration"] = absolute(m["probe_camera"]["calibration"])
    m["ar_camera"]["frames"] = m["ar_camera"]["frames"][:n_listed]
    m.pop("truth")
    (tmp_path / "manifest.json").write_text(json.dumps(m))
    return tmp_path


def test_undecodable_frames_are_skipped_and_counted(tmp_path, recording, capsys):
    (tmp_path / "rec").mkdir()
    rec = _short_recording(tmp_path / "rec", recording, 4, 7)
    out = tmp_path / "out"
    assert main(["replay", str(rec), "--mesh", "torus_knot", "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "frames.csv").read_text().splitlines()))
    assert [r["status"] for r in rows[4:]] == ["decode_failed"] * 3
    assert "not decodable 3" in capsys.readouterr().out
    cap = cv2.VideoCapture(str(out / "composite.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 4
    cap.release()


def test_calibration_of_another_size(tmp_path, recording, capsys):
    from ar_relight.core.calibration import read_calibration, write_calibration

    cal = read_calibration(recording.ar_calibration)
    cal.width, cal.height = 320, 240
    write_calibration(tmp_path / "small.yml", cal)
    (tmp_path / "rec").mkdir()
    rec = _short_recording(tmp_path / "rec", recording, 2, 2, str(tmp_path / "small.yml"))
    out = tmp_path / "out"
    assert main(["replay", str(rec), "--mesh", "torus_knot", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "320x240" in err and "640x480" in err and "small.yml" in err
    assert not (out / "composite.mp4").exists()


@pytest.mark.parametrize("args, message", [
    (["--samples", "3"], "--samples"),
    (["--at", "left"], "--at"),
    (["--grid", "1"], "--grid"),
    (["--max-frames", "0"], "--max-frames"),
    (["--method", "exact"], "--method: exact is too slow for replay and live"),
    (["--method", "sh", "--grid", "16"], "--grid: not a setting of method sh"),
    (["--method", "ng2003", "--light-coeffs", "0"], "--light-coeffs: must be an integer"),
])
def test_bad_flags(tmp_path, capsys, args, message):
    code = main(["replay", str(RECORDING), "--mesh", "torus_knot", "--out",
                 str(tmp_path / "o"), *args])
    assert code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_interrupted_video_leaves_nothing(tmp_path):
    frame = np.zeros((48, 64, 3), np.uint8)
    with pytest.raises(KeyboardInterrupt), VideoSink(tmp_path / "c.mp4", 30, (64, 48)) as sink:
        sink.write(frame)
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []
    with VideoSink(tmp_path / "c.mp4", 30, (64, 48)) as sink:
        for _ in range(3):
            sink.write(frame)
    assert [p.name for p in tmp_path.iterdir()] == ["c.mp4"]
    with pytest.raises(InputError, match=r"\(48, 64, 3\) uint8, got \(10, 10, 3\)"), \
            VideoSink(tmp_path / "d.mp4", 30, (64, 48)) as sink:
        sink.write(np.zeros((10, 10, 3), np.uint8))
    assert not (tmp_path / "d.mp4").exists()
