"""Invariants of the bundled recording against its ground truth (no rendering needed)."""

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from ar_relight.core.board import board_to_world
from ar_relight.core.calibration import read_calibration
from ar_relight.core.equirect import REC709_LUMINANCE
from ar_relight.core.imageio import read_image8
from ar_relight.envmap import read_envmap
from ar_relight.evaluate import capture_truth
from ar_relight.world.geometry import project
from ar_relight.world.probe import view_radiance


def _camera(truth, name):
    c = truth[f"{name}_camera"]
    K = np.array(c["camera_matrix"])
    return SimpleNamespace(K=K, dist=np.array(c["distortion_coefficients"]), width=c["width"],
                           height=c["height"], fx=K[0, 0], fy=K[1, 1])


def _response_table(recording, name):
    rows = (recording.truth / f"response_{name}.csv").read_text().split()[1:]
    return np.array([[float(v) for v in r.split(",")[1:]] for r in rows])


def _video_frames(recording, indices):
    cap = cv2.VideoCapture(str(recording.ar_video))
    frames, i = {}, 0
    want = set(indices)
    while want:
        ok, bgr = cap.read()
        if not ok:
            break
        if i in want:
            frames[i] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            want.discard(i)
        i += 1
    cap.release()
    return frames


def test_video_matches_manifest(recording, truth):
    cap = cv2.VideoCapture(str(recording.ar_video))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    cap.release()
    assert n == len(recording.ar_frames) >= 150
    assert (w, h) == (640, 480) == (truth["ar_camera"]["width"], truth["ar_camera"]["height"])


def test_probe_exposures_relinearise_to_true_radiance(recording, truth):
    """f^-1(Z) / t with the true response agrees with the truth where not clipped.

    What separates them is the camera itself: shot noise (sigma/X = 1/sqrt(X * 12000 e-),
    about 1 % at mid exposure), read noise, 8-bit quantisation (half a level: up to ~1.5 %
    in the shoulder) and JPEG coding (about one level). Their median absolute effect is
    about 1-2 %; the mean signed error must vanish (no bias) to within 1 %.
    """
    cam = _camera(truth, "probe")
    table = _response_table(recording, "probe")
    ss = truth["render"]["probe_supersample"]
    for s, seq in enumerate(recording.probe_sequences):
        # What the probe saw from where it stood, table included, in its own units (its gain
        # and white balance times true radiance).
        env = capture_truth(recording, truth, truth["lighting_states"][s]["name"])
        rel = []
        for view in seq.views[::3]:
            true = view_radiance(env, cam, view.yaw_deg, view.pitch_deg, ss)
            for frame in view.frames:
                z = read_image8(frame.file)
                ok = np.all((z > 12) & (z < 243), axis=-1)
                est = np.take_along_axis(table, z.reshape(-1, 3), 0).reshape(z.shape)
                est = est / frame.exposure_s
                rel.append(((est - true) / true)[ok].ravel())
        rel = np.concatenate(rel)
        assert rel.size > 1e5
        assert np.median(np.abs(rel)) < 0.03, np.median(np.abs(rel))
        assert abs(np.median(rel)) < 0.01, np.median(rel)


def test_true_pose_reprojects_board_corners(recording, truth):
    """Detected ChArUco corners in the rendered frames sit where the true pose puts them."""
    cam = _camera(truth, "ar")
    board = recording.board.cv2_board()
    corners_world = board_to_world(np.asarray(board.getChessboardCorners()))
    detector = cv2.aruco.CharucoDetector(board)
    free = [i for i, o in enumerate(truth["occluder"]) if o is None]
    frames = _video_frames(recording, free[::6])
    errors = []
    for i, img in frames.items():
        grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        cc, ids, _, _ = detector.detectBoard(grey)
        if ids is None:
            continue
        T = np.array(truth["ar_poses_T_cam_world"][i])
        proj = project(corners_world[ids.ravel()], T, cam.K, cam.dist)
        errors.append(np.linalg.norm(cc.reshape(-1, 2) - proj, axis=1))
    errors = np.concatenate(errors)
    assert len(errors) > 200
    assert np.median(errors) < 0.5, np.median(errors)
    assert np.percentile(errors, 95) < 1.0, np.percentile(errors, 95)


def test_board_is_occluded_or_out_of_view_in_a_stretch(recording, truth):
    detector = cv2.aruco.CharucoDetector(recording.board.cv2_board())
    occluded = [i for i, o in enumerate(truth["occluder"]) if o is not None]
    a0, a1 = truth["away_frames"]
    mid_occ, mid_away = occluded[len(occluded) // 2], (a0 + a1) // 2
    frames = _video_frames(recording, [5, mid_occ, mid_away])
    n = {}
    for i, img in frames.items():
        _, ids, _, _ = detector.detectBoard(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY))
        n[i] = 0 if ids is None else len(ids)
    assert n[5] >= 20
    assert n[mid_occ] < 0.8 * n[5] and n[mid_away] < 0.8 * n[5], n


@pytest.mark.parametrize("name", ["ar", "probe"])
def test_committed_calibration_matches_truth(recording, truth, name):
    path = recording.ar_calibration if name == "ar" else recording.probe_calibration
    est = read_calibration(path)
    true = _camera(truth, name)
    assert abs(est.fx / true.fx - 1) < 0.01 and abs(est.fy / true.fy - 1) < 0.01
    cx, cy = est.principal_point
    assert abs(cx - true.K[0, 2]) < 2 and abs(cy - true.K[1, 2]) < 2
    assert est.extra["rms_reprojection_error_px"] < 0.5


def check_truth_frames(recording, truth):
    """The truth frames can measure a 1 % error: at least 8, in both lighting states; the
    object's per-pixel noise (measured from independent renders) at most 1 %, the shadow
    ratio's at most 2 %; the 8-bit composite is the object's radiance through the camera; the
    stored ratio darkens the frame where the shadow is."""
    from ar_relight.evaluate import load_truth_frames, true_response_table

    comps = truth["composites"]
    assert len(comps) >= 8
    assert {c["state"] for c in comps} == {0, 1}
    for c in comps:
        assert c["noise"]["object_rel"] <= 0.01, c  # the truth's rule: <= 1 % per pixel
        # half the shadow's 4 % target: in quadrature it adds at most 0.5 % to a 4 % error
        assert c["noise"]["shadow_rel"] <= 0.02, c
    table = true_response_table(recording)
    tframes = load_truth_frames(recording, truth, (truth["ar_camera"]["width"],
                                                   truth["ar_camera"]["height"]))
    frames = _video_frames(recording, [tf.frame for tf in tframes[::3]])
    exposure = {f.index: f.exposure_s for f in recording.ar_frames}
    for tf in tframes[::3]:
        comp = tf.composite.astype(int)  # the object's box of the crop
        bx, by, bw, bh = tf.box
        box = (slice(by, by + bh), slice(bx, bx + bw))
        cover, rad = tf.cover[box], tf.radiance["radiance"][box]
        inside = cover > 0.99
        assert inside.sum() > 500 and cover.sum() == pytest.approx(tf.cover.sum())
        # Levels through the true inverse response, over the camera's true signal per unit
        # radiance on that frame (actual exposure, gain, white balance), against the
        # stored radiance: the sensor's shot noise (~1 % at these signals) and rounding
        # average out over the object: the means agree within 1.5 %.
        lin = np.stack([table[:, k][comp[..., k]] for k in range(3)], -1) / \
            tf.meter(exposure[tf.frame])
        assert np.allclose(lin[inside].mean(0), rad[inside].mean(0), rtol=0.015)
        x, y, w, h = tf.crop
        assert frames[tf.frame][y:y + h, x:x + w].shape == (h, w, 3)
        ratio = tf.ratio() @ REC709_LUMINANCE
        shadow = (ratio < 0.8) & (tf.cover == 0)
        assert shadow.sum() > 50  # a shadow darker than 0.8 of the table, not only noise


def test_truth_frames(recording, truth):
    check_truth_frames(recording, truth)


def test_truth_environment_maps(recording, truth):
    for state in truth["lighting_states"]:
        env = read_envmap(recording.truth / state["env"])
        assert env.shape[1] == 2 * env.shape[0] and np.isfinite(env).all()
        lum = env @ REC709_LUMINANCE
        assert 1e3 <= lum.max() / np.median(lum) <= 1e5
