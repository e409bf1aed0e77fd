"""The probe finds where it stands from the board in its own views (tracking.probe_pose).

Synthetic views are the stand-in world's own probe camera (true lens, its sensor's response,
shot and read noise) looking at its table and board from positions of this test's choosing;
the bundled recordings' first sequences are located against their manifests. The targets are
the issue's: within 1 cm and 1° of the truth. The stated uncertainty is the corners' noise
alone (``bench probe-pose`` measures the error against it); here it must be finite, positive
and below the target wherever the position is within it.
"""

import csv
import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from ar_relight.core.board import DEFAULT_BOARD
from ar_relight.core.calibration import CameraCalibration, read_calibration
from ar_relight.core.camera import rig_rotation
from ar_relight.core.recording import load_recording
from ar_relight.tracking.pose import rotation_error_deg
from ar_relight.tracking.probe_pose import (
    MAX_SPREAD_M,
    ViewFix,
    combine,
    locate_in_sequence,
    locate_probe,
)

from conftest import ROOT

TARGET_M, TARGET_DEG = 0.01, 1.0


@pytest.fixture(scope="module")
def world():
    from ar_relight.world.config import WorldConfig
    from ar_relight.world.tabletop import TableTop

    c = WorldConfig()
    env = np.full((32, 64, 3), 30.0, np.float32)  # a uniform sky: the table at albedo x 30
    return {"config": c, "env": env, "table": TableTop(c.board, c, env),
            "n_views": c.probe_yaw_steps * len(c.probe_pitch_deg),
            "calibration": c.probe_camera.calibration()}


def _views(world, eye, seed, turn_deg=0.0):
    from ar_relight.world.probe import bracketed_views

    return bracketed_views(world["config"], world["table"], world["env"], eye,
                           np.random.default_rng(seed), turn_deg)


def _positions(board, n, seed):
    """``n`` probe positions 5-30 cm (horizontally) from the board's centre, 5-30 cm above the
    table, the first two at the range's ends."""
    rng = np.random.default_rng(seed)
    bw, bh = board.size_m
    out = []
    for k in range(n):
        r, z = ((0.05, 0.05), (0.30, 0.30))[k] if k < 2 else rng.uniform(0.05, 0.30, 2)
        a = rng.uniform(0, 2 * np.pi)
        out.append(np.array([bw / 2 + r * np.cos(a), -bh / 2 + r * np.sin(a), z]))
    return out


@pytest.mark.parametrize("k", range(3))
def test_a_probe_of_our_own_is_located_within_the_target_and_its_stated_sigma(world, k):
    eye = _positions(world["config"].board, 3, seed=29)[k]
    loc, why = locate_probe(_views(world, eye, seed=k), world["config"].board,
                            world["calibration"])
    assert why is None and loc is not None
    e = loc.position_m - eye
    assert np.linalg.norm(e) <= TARGET_M, (eye, loc.describe())
    assert loc.rotation_offset_deg <= TARGET_DEG, loc.describe()
    assert np.all(np.isfinite(loc.sigma_m)) and np.all(loc.sigma_m > 0)
    assert loc.sigma_m.max() < TARGET_M
    assert loc.n_views == world["n_views"] and 1 <= len(loc.views) <= loc.n_views


def test_a_rig_turned_against_the_board_is_measured_and_still_located(world):
    eye = np.array([0.40, -0.05, 0.12])
    loc, _ = locate_probe(_views(world, eye, seed=5, turn_deg=3.0), world["config"].board,
                          world["calibration"])
    assert np.linalg.norm(loc.position_m - eye) <= TARGET_M
    assert abs(loc.rotation_offset_deg - 3.0) <= TARGET_DEG, loc.describe()
    # the offset is a turn about +Z (the rig's yaw), as made
    assert rotation_error_deg(loc.offset, rig_rotation(93.0, 0) @ rig_rotation(90.0, 0).T) \
        <= TARGET_DEG


@pytest.mark.parametrize("name", ["tabletop_default", "tabletop_cup"])
def test_the_bundled_probes_are_located_where_their_manifests_say(name):
    rec = load_recording(ROOT / "recordings" / name)
    cal = read_calibration(rec.probe_calibration)
    for seq in rec.probe_sequences:
        loc, why = locate_in_sequence(seq, rec.board, cal)
        assert why is None, why
        assert np.linalg.norm(loc.position_m - rec.probe_position_m) <= TARGET_M, \
            loc.describe()
        assert loc.rotation_offset_deg <= TARGET_DEG  # the world's rig is square to the board
        assert np.all(np.isfinite(loc.sigma_m)) and np.all(loc.sigma_m > 0)


def _cal():
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    return CameraCalibration(K, np.zeros(5), 640, 480)


def _printed(board, at_columns):
    """A 640x480 picture of white paper with the board printed 300 px wide at each column."""
    import cv2

    img = board.image(1000.0)
    small = cv2.resize(img, (300, 300 * img.shape[0] // img.shape[1]),
                       interpolation=cv2.INTER_AREA)
    page = np.full((480, 640), 255, np.uint8)
    for col in at_columns:
        page[100:100 + small.shape[0], col:col + small.shape[1]] = small
    return np.repeat(page[..., None], 3, axis=2)


def test_no_board_in_any_view_is_said_and_gives_no_position():
    grey = np.full((480, 640, 3), 128, np.uint8)
    loc, why = locate_probe([(0.0, -52.0, [grey]), (90.0, -52.0, [grey])], DEFAULT_BOARD,
                            _cal())
    assert loc is None and why == "the board is in none of its 2 views"


def test_two_boards_in_a_view_are_said_and_give_no_position():
    one, two = _printed(DEFAULT_BOARD, [170]), _printed(DEFAULT_BOARD, [10, 330])
    loc, why = locate_probe([(0.0, -52.0, [one])], DEFAULT_BOARD, _cal())
    assert loc is not None and np.all(np.isfinite(loc.position_m))  # the page itself is fine
    loc, why = locate_probe([(0.0, -52.0, [one]), (90.0, -52.0, [two])], DEFAULT_BOARD,
                            _cal())
    assert loc is None and "twice (two boards)" in why and "yaw 90°" in why


def _fix(centre, sigma):
    return ViewFix(0.0, -52.0, 20, 0.2, np.asarray(centre, float), np.eye(3) * sigma ** 2,
                   np.eye(3), 1e-3)


def test_combining_views_weights_by_covariance_and_widens_when_they_disagree():
    a, b = _fix([0.3, 0, 0.1], 1e-3), _fix([0.3, 0, 0.1002], 1e-3)
    loc, _ = combine([a, b], 12)
    assert np.allclose(loc.position_m, [0.3, 0, 0.1001])
    assert np.allclose(loc.cov_m2, np.eye(3) * 0.5e-6)  # agreeing views: half the variance
    c = _fix([0.3, 0, 0.1], 1e-3)
    d = _fix([0.3, 0, 0.11], 1e-4)  # far beyond both sigmas
    loc, _ = combine([c, d], 12)
    w = 1e6, 1e8
    assert loc.position_m[2] == pytest.approx((w[0] * 0.1 + w[1] * 0.11) / sum(w))
    assert loc.sigma_m[2] > 1 / np.sqrt(sum(w)) * 2  # widened by the disagreement
    loc, why = combine([c, _fix([0.3, 0, 0.1 + 1.01 * MAX_SPREAD_M * 2], 1e-3)], 12)
    assert loc is None and "cm apart" in why


def _without_position(recording, views=None):
    seqs = recording.probe_sequences
    if views is not None:
        seqs = tuple(dataclasses.replace(s, views=tuple(v for v in s.views if views(v)))
                     for s in seqs)
    return dataclasses.replace(recording, probe_position_m=None, probe_sequences=seqs)


def test_a_session_locates_a_probe_its_manifest_does_not_place(recording):
    from ar_relight.pipeline import ReplayOptions
    from ar_relight.pipeline.session import CameraSource, ProbeSource, Session

    rec = _without_position(recording)
    s = Session(ReplayOptions(), CameraSource(rec), ProbeSource(rec), "sphere_cluster")
    assert s.probe_position_from == "located"
    assert np.linalg.norm(np.subtract(s.probe_position, recording.probe_position_m)) <= \
        TARGET_M
    assert s.object.parallax is not None
    assert np.allclose(s.object.parallax.probe_m, s.probe_position)
    f = s.probe_fields()
    assert f["probe_position_from"] == "located" and 0 < f["probe_sigma_m"] < TARGET_M
    # --probe-at wins, and nothing is located
    at = (0.3, 0.05, 0.1)
    s = Session(ReplayOptions(probe_at=at), CameraSource(rec), ProbeSource(rec),
                "sphere_cluster")
    assert (s.probe_position, s.probe_position_from, s.probe_location) == \
        (at, "--probe-at", None)


def test_a_probe_that_sees_no_board_is_said_and_its_maps_used_as_seen(recording):
    from ar_relight.pipeline import ReplayOptions
    from ar_relight.pipeline.session import CameraSource, ProbeSource, Session

    rec = _without_position(recording, views=lambda v: v.pitch_deg > 0)  # the upper row
    notes = []
    s = Session(ReplayOptions(), CameraSource(rec), ProbeSource(rec), "sphere_cluster",
                note=lambda level, text: notes.append((level, text)))
    assert s.probe_position is None and s.probe_position_from is None
    assert s.object.parallax is None
    assert len(notes) == 1 and notes[0][0] == "warning"
    assert "the board is in none of its 4 views of seq_000" in notes[0][1]
    assert s.probe_fields()["probe_position_from"] == "none"


def test_replay_reports_the_located_probe_in_its_output_csv_and_report(recording_copy,
                                                                       tmp_path):
    manifest, write, _ = recording_copy
    truth_at = manifest["probe_camera"].pop("position_m")
    rec = write(manifest)
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "ar_relight", "replay", str(rec), "--mesh",
                        "sphere_cluster", "--max-frames", "3", "--no-truth", "--out",
                        str(out)], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "probe located at (" in r.stdout
    with (out / "frames.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert {row["probe_position_from"] for row in rows} == {"located"}
    got = [float(rows[0][f"probe_{a}_m"]) for a in "xyz"]
    assert np.linalg.norm(np.subtract(got, truth_at)) <= TARGET_M
    html = (out / "report.html").read_text()
    assert "probe position from</th><td>located" in html


def test_a_world_that_keeps_its_probe_out_of_the_manifest_is_located(tmp_path):
    """End to end: a small world rendered with ``[probe] in_manifest = false``, its probe found
    by the session from the recording's own frames."""
    from conftest import mitsuba_or_skip

    mitsuba_or_skip()
    from ar_relight.pipeline import ReplayOptions
    from ar_relight.pipeline.session import CameraSource, ProbeSource, Session
    from ar_relight.world.config import WorldConfig
    from ar_relight.world.generate import make_recording

    config = dataclasses.replace(WorldConfig.small(seed=3), probe_in_manifest=False)
    make_recording(config, tmp_path / "rec", tmp_path / "calibration")
    rec = load_recording(tmp_path / "rec")
    assert rec.probe_position_m is None
    s = Session(ReplayOptions(), CameraSource(rec), ProbeSource(rec), "sphere_cluster")
    assert s.probe_position_from == "located"
    assert np.linalg.norm(np.subtract(s.probe_position, config.probe_at)) <= TARGET_M
    assert s.probe_location.rotation_offset_deg <= TARGET_DEG
