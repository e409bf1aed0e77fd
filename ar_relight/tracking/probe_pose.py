"""Where the probe stands, from the marker board seen in its own frames.

A probe camera on its rig looks down at the table in its lower views; wherever a view shows
the board, the board's points fix that view's pose ``T_cam_world`` exactly as they fix the AR
camera's, so the probe's centre ``C = -R^T t`` is in the world frame with no other input.
Each view gives one centre with its covariance (the pose's Gauss-Newton covariance from the
reprojection residuals, carried to ``C``); the views' centres are combined by their inverse
covariances, and when they disagree by more than their covariances allow, the combined
covariance is widened by the excess (the Birge ratio). The covariance is the corners' noise
alone: the calibration's own error is not in it, and where few corners show, the residuals
understate it (``bench probe-pose`` measures the error against it). The views' orientations
are compared with the rig's angles (``core.camera.rig_rotation``) and reported: the maps are
placed by the rig's angles, so an offset says the rig is turned against the board.

Convention
----------
World frame and OpenCV camera frame as in ARCHITECTURE.md; metres; ``cov_m2`` (3, 3) float64
in square metres. A probe is *located* from one view or more; none (no view shows the board,
the board twice in one view, views that put the probe too far apart) is ``None`` with the
reason in one line.

Example
-------
>>> loc, why = locate_probe(views, board, calibration)   # doctest: +SKIP
>>> loc.position_m, loc.sigma_m                          # doctest: +SKIP
(array([0.3201, 0.0002, 0.0899]), array([0.0001, 0.0001, 0.0001]))
"""

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ar_relight.core.camera import rig_rotation
from ar_relight.core.imageio import read_image8
from ar_relight.tracking.detect import BoardDetector
from ar_relight.tracking.pose import estimate_pose, rotation_error_deg

# The smallest per-corner noise a pose's covariance assumes, pixels: sub-pixel corner
# refinement does not localise a printed corner better than about a tenth of a pixel, so a
# view whose few corners happen to fit to a hundredth is not believed to a hundredth.
MIN_CORNER_SIGMA_PX = 0.1
# Views that put the probe further apart than this (metres) are not one probe seeing one
# board: twice the 1 cm the position is meant to be good to.
MAX_SPREAD_M = 0.02


@dataclass(frozen=True)
class ViewFix:
    """The probe's centre from one view that shows the board.

    ``centre_m`` (3,) float64 world frame; ``cov_m2`` (3, 3) float64; ``offset`` (3, 3)
    float64: the world-frame rotation taking the rig's orientation at ``(yaw_deg, pitch_deg)``
    to the measured one (identity for a rig aligned with the board); ``rotation_sigma_rad``:
    its one-sigma uncertainty (the pose's, radians)."""

    yaw_deg: float
    pitch_deg: float
    n_points: int
    rms_px: float
    centre_m: np.ndarray
    cov_m2: np.ndarray
    offset: np.ndarray
    rotation_sigma_rad: float

    @property
    def rotation_offset_deg(self):
        """The angle of :attr:`offset`, degrees."""
        return rotation_error_deg(self.offset, np.eye(3))


@dataclass(frozen=True)
class ProbeLocation:
    """The probe's position combined over the views that show the board.

    ``position_m`` (3,) float64 world frame; ``cov_m2`` (3, 3) float64 (widened when the views
    disagree); ``views``: the :class:`ViewFix` used; ``n_views``: how many views were looked
    at; ``spread_m``: the largest distance of a view's centre from the position."""

    position_m: np.ndarray
    cov_m2: np.ndarray
    views: tuple
    n_views: int
    spread_m: float

    @property
    def sigma_m(self):
        """(3,) float64 one-sigma uncertainty per axis, metres."""
        return np.sqrt(np.diag(self.cov_m2))

    @property
    def offset(self):
        """(3, 3) float64: the rig's turn against the board, the views' offsets averaged
        (chordal mean, each weighted by its inverse variance)."""
        m = sum(v.offset / v.rotation_sigma_rad ** 2 for v in self.views)
        u, _, vt = np.linalg.svd(m)
        return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt

    @property
    def rotation_offset_deg(self):
        """The angle of :attr:`offset`, degrees: how far the rig's angles are from the board's
        frame (the maps are placed by the rig's angles)."""
        return rotation_error_deg(self.offset, np.eye(3))

    def describe(self):
        """One line: where, how well and from what."""
        p, s = self.position_m, self.sigma_m * 1e3
        pts = "+".join(str(v.n_points) for v in self.views)
        return (f"({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m ± ({s[0]:.1f}, {s[1]:.1f}, "
                f"{s[2]:.1f}) mm from the board in {len(self.views)} of its {self.n_views} "
                f"views ({pts} points), the rig turned {self.rotation_offset_deg:.2f}° from the "
                f"board's frame")


def _centre_and_cov(pose, detection, calibration):
    """The camera centre (3,), its covariance (3, 3) and the rotation's one-sigma uncertainty
    (radians) of one refined pose."""
    obj, img = detection.object_points, detection.image_points
    K = np.asarray(calibration.camera_matrix, np.float64)
    dist = np.asarray(calibration.dist_coeffs, np.float64).reshape(1, -1)
    rvec, tvec = pose.rvec.reshape(3, 1), pose.tvec.reshape(3, 1)
    proj, jac = cv2.projectPoints(obj, rvec, tvec, K, dist)
    res = proj.reshape(-1, 2) - img
    J = jac[:, :6]
    dof = max(2 * len(obj) - 6, 1)
    sigma2 = max(float(np.sum(res ** 2)) / dof, MIN_CORNER_SIGMA_PX ** 2)
    cov_pose = sigma2 * np.linalg.pinv(J.T @ J)

    def centre(p):
        R = cv2.Rodrigues(p[:3].reshape(3, 1))[0]
        return -R.T @ p[3:]

    p0 = np.concatenate([pose.rvec, pose.tvec])
    c0 = centre(p0)
    D = np.empty((3, 6))
    for k in range(6):  # central differences; the centre is smooth in the pose
        h = 1e-7 * max(1.0, abs(p0[k]))
        e = np.zeros(6)
        e[k] = h
        D[:, k] = (centre(p0 + e) - centre(p0 - e)) / (2 * h)
    return c0, D @ cov_pose @ D.T, math.sqrt(np.trace(cov_pose[:3, :3]))


def view_fix(yaw_deg, pitch_deg, images, detector):
    """The probe's centre from one rig view: the board detected in each of ``images`` (the
    view's exposures, (H, W, 3) or (H, W) uint8), the detection with the most points (then the
    lowest reprojection error) posed. Returns (ViewFix or None, problem or None): None and no
    problem when the view does not show the board; None and a problem when it shows a marker
    twice (two boards)."""
    best = None
    for image in images:
        d, twice = detector.find(image)
        if twice:
            return None, (f"its view at yaw {yaw_deg:g}°, pitch {pitch_deg:g}° shows {twice} "
                          f"of the board's markers twice (two boards)")
        if d is None:
            continue
        pose = estimate_pose(d, detector.calibration)
        if pose is None:
            continue
        key = (d.n_points, -pose.reprojection_rms_px)
        if best is None or key > best[0]:
            best = (key, d, pose)
    if best is None:
        return None, None
    _, d, pose = best
    centre, cov, sigma_rot = _centre_and_cov(pose, d, detector.calibration)
    # R_world_cam measured = offset @ R_world_cam of the rig
    offset = pose.T_cam_world[:3, :3].T @ rig_rotation(yaw_deg, pitch_deg).T
    return ViewFix(float(yaw_deg), float(pitch_deg), d.n_points, pose.reprojection_rms_px,
                   centre, cov, offset, sigma_rot), None


def combine(fixes, n_views):
    """The :class:`ProbeLocation` of ``fixes`` (a non-empty list of :class:`ViewFix`):
    inverse-covariance weighted, widened by the Birge ratio when chi-square exceeds its
    degrees of freedom. Returns (ProbeLocation or None, problem or None): None when the views
    lie more than :data:`MAX_SPREAD_M` apart."""
    W = [np.linalg.pinv(f.cov_m2) for f in fixes]
    cov = np.linalg.pinv(sum(W))
    pos = cov @ sum(w @ f.centre_m for w, f in zip(W, fixes, strict=True))
    if len(fixes) > 1:
        chi2 = sum(float((f.centre_m - pos) @ w @ (f.centre_m - pos))
                   for w, f in zip(W, fixes, strict=True))
        cov = cov * max(1.0, chi2 / (3 * (len(fixes) - 1)))
    spread = max(float(np.linalg.norm(f.centre_m - pos)) for f in fixes)
    if spread > MAX_SPREAD_M:
        return None, (f"its views put it {100 * spread:.1f} cm apart (more than "
                      f"{100 * MAX_SPREAD_M:g} cm: two boards, or the probe moved between "
                      f"views)")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(cov))):
        return None, "its views gave no finite position"
    return ProbeLocation(pos, cov, tuple(fixes), int(n_views), spread), None


def locate_probe(views, board, calibration):
    """The probe's position from the board in its views.

    Parameters
    ----------
    views : iterable of (yaw_deg, pitch_deg, images): each rig view's angles (degrees, the rig's
        convention: ``core.camera.rig_rotation``) and its exposures, an iterable of (H, W, 3)
        or (H, W) uint8 RGB images of the calibration's size.
    board : BoardSpec the probe sees; calibration : CameraCalibration of the probe camera.

    Returns
    -------
    (ProbeLocation, None), or (None, why): why is one line (no view shows the board, two
    boards, views that disagree).
    """
    detector = BoardDetector(board, calibration)
    fixes, n = [], 0
    for yaw, pitch, images in views:
        n += 1
        fix, problem = view_fix(yaw, pitch, images, detector)
        if problem is not None:
            return None, problem
        if fix is not None:
            fixes.append(fix)
    if not fixes:
        return None, f"the board is in none of its {n} views"
    return combine(fixes, n)


def locate_in_sequence(sequence, board, calibration):
    """:func:`locate_probe` on a recording's probe sequence (``core.recording.ProbeSequence``:
    its views' frames read from their files, one view at a time)."""
    def views():
        for v in sequence.views:
            yield v.yaw_deg, v.pitch_deg, (read_image8(f.file) for f in v.frames)
    return locate_probe(views(), board, calibration)

