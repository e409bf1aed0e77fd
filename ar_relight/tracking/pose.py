"""Camera pose from a board detection: IPPE's two planar solutions, refined, disambiguated.

A plane seen by a pinhole camera has up to two poses that explain the image nearly equally
well (the plane tilted one way or mirrored the other way about the line of sight); they come
apart only through perspective, so a small or distant, nearly fronto-parallel board leaves
them close. ``SOLVEPNP_IPPE`` (Collins & Bartoli 2014) returns both; each is refined with
Levenberg–Marquardt on the reprojection error, and when their errors are too close to tell
the two apart the one nearer the previous frame's rotation is kept.
"""

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ar_relight.core.calibration import CameraCalibration
from ar_relight.core.errors import InputError
from ar_relight.core.validate import check_array

# The two solutions are told apart when the worse one's RMS reprojection error is at least
# AMBIGUITY_RATIO times the better one's, the better one counted as no less than RMS_FLOOR_PX;
# otherwise the pose is ambiguous and the previous frame's rotation decides. Declaring a pose
# ambiguous costs little: the previous pose is the right guide while tracking is continuous.
# The floor matters for few points: with a single marker (4 points, 2 residual degrees of
# freedom) the right pose's squared error is exponentially distributed, so by luck it can be
# far below the pixel noise and make a wrong pose look 10x worse than a right one. A Monte
# Carlo (random tilts 0-60 degrees, 0.3-1.5 m, pixel noise 0.1-0.5 px, both branches refined;
# a cut-down copy runs in tests/test_tracking_pose.py) with a 3 cm marker: the lower-error
# branch was the wrong one in 26 % of cases; among those declared unambiguous it was wrong in
# 12 % with ratio 2 and no floor, 1.7 % with a 0.2 px floor, 1 of ~540 (two runs) with 0.3 px.
# For a 6x4-corner board the wrong branch was lower only at ratios below 1.1, and the floor
# changed nothing (~60 % decided by the points). 0.3 px is the upper end of the RMS of right
# poses on the bundled recording (0.05-0.3 px), where the ratios (floor included) are 14 or more.
AMBIGUITY_RATIO = 2.0
RMS_FLOOR_PX = 0.3

# A solution must put every board point at least this far in front of the camera: behind it
# (or in the camera centre) the projection fits the pixels but no real camera sees the board.
MIN_DEPTH_M = 1e-3


@dataclass
class PoseEstimate:
    """One camera pose.

    Attributes
    ----------
    T_cam_world : (4, 4) float64
        World points (metres) into the camera frame (OpenCV: x right, y down, z forward).
    rvec : (3,) float64
        Rodrigues vector of its rotation, radians.
    tvec : (3,) float64
        Its translation, metres: the world origin in the camera frame.
    reprojection_rms_px : float
        RMS distance between the detected and reprojected points, pixels.
    ambiguous : bool
        True when the other IPPE solution fitted the points nearly as well (error ratio below
        :data:`AMBIGUITY_RATIO`, see :data:`RMS_FLOOR_PX`), so the choice rested on
        ``previous_T`` (or, without it, on the smaller error alone).
    n_points : int
        Number of correspondences used.
    """

    T_cam_world: np.ndarray
    rvec: np.ndarray
    tvec: np.ndarray
    reprojection_rms_px: float
    ambiguous: bool
    n_points: int


def pose_matrix(rvec, tvec):
    """(4, 4) float64 transform from a Rodrigues vector (3,) and a translation (3,)."""
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]
    T[:3, 3] = np.asarray(tvec, dtype=np.float64).reshape(3)
    return T


def rotation_error_deg(T_a, T_b):
    """Angle of the rotation taking ``T_a``'s rotation to ``T_b``'s, degrees in [0, 180].

    Parameters
    ----------
    T_a, T_b : (4, 4) or (3, 3) array_like
        Poses (only the upper-left 3×3 rotation is read).
    """
    Ra = np.asarray(T_a, dtype=np.float64)[:3, :3]
    Rb = np.asarray(T_b, dtype=np.float64)[:3, :3]
    # arccos of the trace is ill-conditioned near 0; the chord form (Frobenius distance
    # ||Ra - Rb|| = 2 sqrt(2) sin(theta/2)) is accurate there and up to 180 degrees.
    s = np.linalg.norm(Ra - Rb) / (2.0 * math.sqrt(2.0))
    return math.degrees(2.0 * math.asin(min(1.0, s)))


def translation_error_m(T_a, T_b):
    """Distance between the translations of two poses, metres.

    For ``T_cam_world`` poses that is how far apart the two put the world origin (the board's
    corner) in the camera frame: the error an overlay anchored on the board shows.
    """
    ta = np.asarray(T_a, dtype=np.float64)[:3, 3]
    tb = np.asarray(T_b, dtype=np.float64)[:3, 3]
    return float(np.linalg.norm(ta - tb))


def _rms(obj, img, rvec, tvec, K, dist):
    proj = cv2.projectPoints(obj, rvec, tvec, K, dist)[0].reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=1))))


def estimate_pose(detection, calibration, previous_T=None):
    """Camera pose ``T_cam_world`` from one board detection.

    Parameters
    ----------
    detection : Detection
        From :class:`ar_relight.tracking.detect.BoardDetector`: world-frame object points on
        the plane z = 0 and their pixels.
    calibration : CameraCalibration
        Intrinsics and distortion of the camera that took the image.
    previous_T : (4, 4) array_like, optional
        The pose of the previous frame; decides between the two solutions when the points
        cannot (see :data:`AMBIGUITY_RATIO`).

    Returns
    -------
    PoseEstimate or None
        None when no solution puts the board in front of the camera.

    Raises
    ------
    ShapeError
        When the detection's arrays or ``previous_T`` have the wrong shape.
    """
    if not isinstance(calibration, CameraCalibration):
        raise InputError("calibration",
                         f"expected a CameraCalibration, got {type(calibration).__name__}")
    obj = np.ascontiguousarray(check_array("detection.object_points", detection.object_points,
                                           (None, 3), finite=True), dtype=np.float64)
    img = np.ascontiguousarray(check_array("detection.image_points", detection.image_points,
                                           (len(obj), 2), finite=True), dtype=np.float64)
    if len(obj) < 4:
        raise InputError("detection", f"{len(obj)} points; a planar pose needs at least 4")
    if previous_T is not None:
        previous_T = check_array("previous_T", previous_T, (4, 4), finite=True)
    K = np.asarray(calibration.camera_matrix, dtype=np.float64)
    dist = np.asarray(calibration.dist_coeffs, dtype=np.float64).reshape(1, -1)
    try:
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    except cv2.error:
        return None  # degenerate point sets (collinear) make IPPE's homography fail
    candidates = []
    for rvec0, tvec0 in zip(rvecs[:n], tvecs[:n], strict=True):
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec0.copy(), tvec0.copy())
        T = pose_matrix(rvec, tvec)
        depth = obj @ T[:3, :3].T[:, 2] + T[2, 3]
        if not np.all(np.isfinite(T)) or depth.min() < MIN_DEPTH_M:
            continue
        candidates.append((_rms(obj, img, rvec, tvec, K, dist), T, rvec, tvec))
    if not candidates:
        return None
    candidates.sort(key=lambda c: c[0])
    best = candidates[0]
    ambiguous = False
    if len(candidates) > 1:
        # Both branches may converge on one pose under LM refinement: then nothing is
        # ambiguous. 0.5 degrees is well above LM's convergence spread (~1e-6 degrees).
        other = candidates[1]
        distinct = rotation_error_deg(best[1], other[1]) > 0.5
        ambiguous = distinct and other[0] < AMBIGUITY_RATIO * max(best[0], RMS_FLOOR_PX)
        if ambiguous and previous_T is not None:
            best = min(candidates[:2], key=lambda c: rotation_error_deg(c[1], previous_T))
    rms, T, rvec, tvec = best
    return PoseEstimate(T_cam_world=T, rvec=np.asarray(rvec, dtype=np.float64).reshape(3),
                        tvec=np.asarray(tvec, dtype=np.float64).reshape(3),
                        reprojection_rms_px=rms, ambiguous=bool(ambiguous), n_points=len(obj))
