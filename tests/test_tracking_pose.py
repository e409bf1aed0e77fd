"""Board detection and pose: accuracy on the bundled recording, IPPE's two-fold ambiguity on
rendered single-marker views, degenerate point sets, the error helpers."""

import math

import cv2
import numpy as np
import pytest

from ar_relight.core.board import BoardSpec
from ar_relight.core.calibration import CameraCalibration
from ar_relight.core.errors import InputError, ShapeError
from ar_relight.tracking.detect import BoardDetector, Detection, is_degenerate, max_collinear
from ar_relight.tracking.pose import (
    AMBIGUITY_RATIO,
    _rms,
    estimate_pose,
    pose_matrix,
    rotation_error_deg,
    translation_error_m,
)
from ar_relight.tracking.tracker import MAX_RMS_PX, Tracker

S = np.diag([1.0, -1.0, -1.0])  # world ↔ OpenCV board frame (its own inverse)


@pytest.fixture(scope="module")
def truth_poses(truth):
    return np.asarray(truth["ar_poses_T_cam_world"], dtype=np.float64)


# --- the bundled recording -------------------------------------------------------------------


def test_raw_pose_matches_truth_on_recording(recording, frames, truth_poses, calib):
    """Every frame: detect, estimate, compare with the stand-in world's true pose.

    Bounds: 0.5 degree and 2 mm median. Corner noise of ~0.1 px over a board spanning ~250 px
    at 0.55 m allows ~0.05 degree; the calibration is an estimate (its principal point is
    0.7 px off the truth), which biases the pose by about 1 mm; the bounds leave 2x above that.
    """
    det = BoardDetector(recording.board, calib)
    rot, trans, missed = [], [], []
    for i, img in enumerate(frames):
        d = det.detect(img)
        est = None if d is None else estimate_pose(d, calib)
        if est is None or est.reprojection_rms_px > MAX_RMS_PX:
            missed.append(i)
            continue
        # world frame: object points on the table plane, the board covering y in [-H, 0]
        assert np.all(d.object_points[:, 2] == 0) and np.all(d.object_points[:, 1] <= 0)
        # every board point in front of the camera
        assert np.all((d.object_points @ est.T_cam_world[:3, :3].T)[:, 2]
                      + est.T_cam_world[2, 3] > 0)
        rot.append(rotation_error_deg(est.T_cam_world, truth_poses[i]))
        trans.append(translation_error_m(est.T_cam_world, truth_poses[i]))
    rot, trans = np.array(rot), np.array(trans)
    msg = (f"raw pose vs truth over {len(rot)} frames: rotation median {np.median(rot):.3f} "
           f"max {rot.max():.3f} deg, translation median {np.median(trans) * 1e3:.2f} "
           f"max {trans.max() * 1e3:.2f} mm; missed {missed}")
    assert np.median(rot) <= 0.5 and np.median(trans) <= 2e-3, msg
    # Never a wrong pose: the worst accepted frame (a box crossing the board, few corners)
    # within 2 degrees and 5 mm.
    assert rot.max() <= 2.0 and trans.max() <= 5e-3, msg
    # Frames 40-65 hide part of the board behind a box, 122-146 turn partly away from it;
    # only frames whose corners cannot fix a pose may be missed.
    assert len(missed) <= 5, msg


def test_detection_reprojects_through_true_pose(recording, frames, truth_poses, calib):
    """Object points are in the world frame: the true pose maps them onto their pixels.

    1.5 px: the rendered corners sit ~0.7 px from the true projection (the estimated
    calibration against the true one), a frame convention error would move them by tens of
    pixels.
    """
    det = BoardDetector(recording.board, calib)
    for i in (0, 90, 170):
        d = det.detect(frames[i])
        T = truth_poses[i]
        rms = _rms(d.object_points, d.image_points, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3],
                   calib.camera_matrix, calib.dist_coeffs)
        assert rms < 1.5, f"frame {i}: {rms:.2f} px"
        assert d.n_markers == len(d.marker_ids) > 0
        assert d.image_points.dtype == np.float64 and d.object_points.shape == (d.n_points, 3)


def test_detect_checks_the_image(recording, frames, calib):
    det = BoardDetector(recording.board, calib)
    grey = cv2.cvtColor(frames[0], cv2.COLOR_RGB2GRAY)
    assert det.detect(grey).n_points == det.detect(frames[0]).n_points
    with pytest.raises(InputError, match="640x480"):
        det.detect(grey[:240])
    with pytest.raises(ShapeError, match="dtype"):
        det.detect(frames[0].astype(np.float32))
    with pytest.raises(ShapeError, match="shape"):
        det.detect(frames[0][..., :2])
    assert det.detect(np.full_like(grey, 128)) is None  # no board, no detection


# --- degenerate point sets --------------------------------------------------------------------


def _grid(*ij):
    return np.array([[0.04 * i, -0.04 * j, 0.0] for i, j in ij])


@pytest.mark.parametrize(("points", "degenerate"), [
    (_grid((0, 0), (1, 0), (2, 0), (3, 0), (4, 0)), True),     # one row
    (_grid((0, 0), (1, 1), (2, 2), (5, 0)), True),             # 3 on a diagonal + 1
    (_grid((5, 1), (5, 2), (5, 3), (0, 3)), True),             # frame 51 of the recording
    (_grid((0, 0), (0, 1), (0, 2), (0, 3), (5, 3)), True),     # 4 on a column + 1
    (_grid((0, 0), (1, 0), (1, 1), (0, 1)), False),            # a square
    (_grid((0, 0), (1, 0), (2, 0), (0, 1), (2, 2)), False),    # 3 on a row + 2 off it
    (_grid((0, 0), (1, 0), (2, 0)), True),                     # too few
])
def test_degenerate_sets(points, degenerate):
    assert is_degenerate(points, 4e-4) is degenerate


def test_max_collinear_tolerates_float32_positions():
    pts = _grid((0, 1), (1, 1), (2, 1), (3, 1)).astype(np.float32)[:, :2]
    assert max_collinear(pts, 4e-4) == 4
    assert max_collinear(pts + [[0, 0], [0, 0], [0, 0], [0, 0.01]], 4e-4) == 3


def test_degenerate_points_give_no_pose(calib):
    # IPPE's homography cannot be fitted to collinear points; estimate_pose says so, no crash
    obj = _grid((0, 0), (1, 0), (2, 0), (3, 0))
    img = np.array([[100.0, 100], [150, 101], [200, 102], [250, 103]])
    assert estimate_pose(Detection(img, obj, np.zeros(0, np.int64), 0), calib) is None
    with pytest.raises(InputError, match="3 points"):
        estimate_pose(Detection(img[:3], obj[:3], np.zeros(0, np.int64), 0), calib)
    with pytest.raises(ShapeError, match="previous_T"):
        estimate_pose(Detection(img, obj, np.zeros(0, np.int64), 0), calib, np.eye(3))


# --- IPPE's two-fold ambiguity on a single rendered marker ------------------------------------

K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
SYNTH = CameraCalibration(K, np.zeros(5), 640, 480)
MARKER = BoardSpec("grid", "DICT_5X5_100", 1, 1, 0.04, 0.03)  # one 3 cm marker


def render(board, T_cam_world, rng, noise=2.0, ss=4, px_per_m=10000):
    """Board seen by the synthetic camera: (480, 640) uint8 grey.

    The printed board warped by the plane's homography onto a white background, supersampled
    ``ss``x and box-filtered, then dimmed to 20-224 and given Gaussian noise of ``noise`` grey
    levels (seeded), so that corners carry ~0.1 px of noise as in a real camera.
    """
    R = T_cam_world[:3, :3] @ S  # board frame → camera
    # Pixel centres at integers at both scales: hi-res pixel ss*x + (ss-1)/2 is low-res x.
    Kh = np.array([[ss * K[0, 0], 0, ss * K[0, 2] + (ss - 1) / 2],
                   [0, ss * K[1, 1], ss * K[1, 2] + (ss - 1) / 2], [0, 0, 1]])
    H = Kh @ np.column_stack([R[:, 0] / px_per_m, R[:, 1] / px_per_m, T_cam_world[:3, 3]])
    hi = cv2.warpPerspective(board.image(px_per_m), H, (640 * ss, 480 * ss),
                             flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                             borderValue=255)
    lo = cv2.resize(hi, (640, 480), interpolation=cv2.INTER_AREA).astype(np.float64)
    lo = lo * 0.8 + 20 + rng.normal(0.0, noise, lo.shape)
    return np.clip(np.round(lo), 0, 255).astype(np.uint8)


def facing_pose(tilt_deg, azimuth_deg, distance_m, centre_world=(0.015, -0.015, 0.0)):
    """T_cam_world of a camera looking straight at ``centre_world`` from ``distance_m``, the
    board tilted by ``tilt_deg`` about an in-plane axis at ``azimuth_deg``."""
    axis = np.array([math.cos(math.radians(azimuth_deg)), math.sin(math.radians(azimuth_deg)),
                     0.0])
    R = cv2.Rodrigues(axis * math.radians(tilt_deg))[0] @ S  # S: world Z towards the camera
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.array([0.0, 0.0, distance_m]) - R @ np.asarray(centre_world)
    return T


def test_previous_pose_decides_between_ambiguous_solutions():
    """A 3 cm marker at 0.8 m tilted 15 degrees: the mirrored pose (tilted -15 degrees) fits
    its four corners about as well. Given either as the previous pose, that branch is chosen.

    Bounds: the right branch lies within 10 degrees of the truth (pixel noise on four corners
    30 px apart moves it by ~5 degrees), the branches ~30 degrees apart.
    """
    rng = np.random.default_rng(11)
    det = BoardDetector(MARKER, SYNTH)
    n_ambiguous = 0
    for az in range(0, 360, 45):
        T = facing_pose(15, az, 0.8)
        mirror = facing_pose(-15, az, 0.8)
        d = det.detect(render(MARKER, T, rng))
        assert d is not None and d.n_points == 4 and list(d.marker_ids) == [0]
        near_truth = estimate_pose(d, SYNTH, previous_T=T)
        near_mirror = estimate_pose(d, SYNTH, previous_T=mirror)
        if not near_truth.ambiguous:
            continue
        n_ambiguous += 1
        assert near_mirror.ambiguous
        assert rotation_error_deg(near_truth.T_cam_world, T) < 10
        assert rotation_error_deg(near_mirror.T_cam_world, mirror) < 10
        assert rotation_error_deg(near_mirror.T_cam_world, T) > 20
    assert n_ambiguous >= 6, f"only {n_ambiguous} of 8 views were ambiguous"


def test_clear_views_ignore_a_wrong_previous_pose():
    """Close up (0.2 m, 30 degrees) perspective tells the branches apart: a wrong previous
    pose must not pull the estimate onto the mirrored branch."""
    rng = np.random.default_rng(12)
    T = facing_pose(30, 20, 0.2)
    d = BoardDetector(MARKER, SYNTH).detect(render(MARKER, T, rng))
    est = estimate_pose(d, SYNTH, previous_T=facing_pose(-30, 20, 0.2))
    assert not est.ambiguous
    assert rotation_error_deg(est.T_cam_world, T) < 3


def test_sequence_stays_on_the_right_branch():
    """The camera backs away from 0.25 m to 0.9 m over 40 frames, the marker turning slowly:
    frame by frame (no previous pose) the lower-error branch is the mirrored one several
    times; tracked (the previous pose deciding), never."""
    rng = np.random.default_rng(3)
    tracker = Tracker(MARKER, SYNTH, filter=False)
    det = BoardDetector(MARKER, SYNTH)
    flips_alone, flips_tracked, ambiguous, worst = 0, 0, [], 0.0
    for k in range(40):
        T = facing_pose(15, 30 + k, 0.25 + 0.65 * k / 39)
        img = render(MARKER, T, rng)
        alone = estimate_pose(det.detect(img), SYNTH)
        st = tracker.update(img, k / 30)
        assert st.status == "tracked"
        err = rotation_error_deg(st.T_cam_world, T)
        worst = max(worst, err)
        flips_alone += rotation_error_deg(alone.T_cam_world, T) > 15
        flips_tracked += err > 15
        ambiguous.append(st.ambiguous)
    assert not ambiguous[0]  # acquired where perspective decides
    assert sum(ambiguous) >= 20
    assert flips_alone >= 2, "the scenario is not ambiguous enough to test anything"
    assert flips_tracked == 0, f"tracked poses left the right branch; worst {worst:.1f} deg"


def test_monte_carlo_ambiguity_threshold():
    """Cut-down version of the Monte Carlo behind AMBIGUITY_RATIO and RMS_FLOOR_PX.

    Poses the points alone decide (not ambiguous) should be on the right branch. For the
    recording's 6x4-corner board: always. For a single marker no threshold is safe (the
    module comment): bound the wrong rate at 5 % of the decided poses, and require that the
    floor helps, i.e. the ratio test without it is wrong at least twice as often.
    """
    rng = np.random.default_rng(2024)
    dist = np.zeros(5)
    corners = {
        "marker": np.array([[0, 0, 0], [0.03, 0, 0], [0.03, -0.03, 0], [0, -0.03, 0.0]]),
        "board": np.array([[0.04 * (i + 1), -0.04 * (j + 1), 0.0]
                           for j in range(4) for i in range(6)]),
    }
    report = {}
    for name, obj in corners.items():
        obj = obj - obj.mean(axis=0)
        decided = wrong = hard = decided_nofloor = wrong_nofloor = 0
        for _ in range(500):
            T = facing_pose(rng.uniform(0, 60), rng.uniform(0, 360), rng.uniform(0.3, 1.5),
                            centre_world=(0.0, 0.0, 0.0))
            img = cv2.projectPoints(obj, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], K, dist)[0]
            img = img.reshape(-1, 2) + rng.normal(0, rng.uniform(0.1, 0.5), (len(obj), 2))
            # without a previous pose: the lower-error branch
            est = estimate_pose(Detection(img, obj, np.zeros(0, np.int64), 0), SYNTH)
            # Both branches, to tell a wrong branch from a right but noisy one (a 12 px
            # marker at 1.5 m is off by 10 degrees on the right branch too).
            n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K, dist,
                                                     flags=cv2.SOLVEPNP_IPPE)
            branches = []
            for r, t in zip(rvecs, tvecs, strict=True):
                r, t = cv2.solvePnPRefineLM(obj, img, K, dist, r, t)
                branches.append((pose_matrix(r, t), _rms(obj, img, r, t, K, dist)))
            if n < 2 or rotation_error_deg(branches[0][0], branches[1][0]) < 5:
                continue  # one pose only: nothing to choose
            branches.sort(key=lambda b: rotation_error_deg(b[0], est.T_cam_world))
            (mine, rms_mine), (other, rms_other) = branches
            on_wrong = rotation_error_deg(mine, T) > rotation_error_deg(other, T)
            hard += on_wrong  # the lower-error branch is the wrong one
            if not est.ambiguous:
                decided += 1
                wrong += on_wrong
            if rms_other >= AMBIGUITY_RATIO * rms_mine:
                decided_nofloor += 1
                wrong_nofloor += on_wrong
        report[name] = (f"{name}: lower-error branch wrong in {hard} cases; decided "
                        f"{decided}, {wrong} wrong (without the floor: {decided_nofloor}, "
                        f"{wrong_nofloor} wrong)")
        if name == "board":
            assert wrong == 0 and decided >= 250, report[name]
        else:
            assert hard >= 50, report[name]  # the scenario is hard enough to mean something
            assert decided >= 30 and wrong <= 0.05 * decided, report[name]
            assert wrong_nofloor >= 2 * max(wrong, 1), report[name]


# --- error helpers ----------------------------------------------------------------------------


def test_error_helpers():
    T = pose_matrix([0.1, -0.2, 0.3], [0.01, 0.02, 0.5])
    for angle in (1e-6, 0.5, 30.0, 179.0, 180.0):
        axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
        U = T.copy()
        U[:3, :3] = cv2.Rodrigues(axis * math.radians(angle))[0] @ T[:3, :3]
        assert rotation_error_deg(T, U) == pytest.approx(angle, rel=1e-6, abs=1e-9)
    U = T.copy()
    U[:3, 3] += [0.003, -0.004, 0]
    assert translation_error_m(T, U) == pytest.approx(0.005)
    assert rotation_error_deg(T, U) == 0.0
