"""Marker-board detection: image → 2D–3D point correspondences in the world frame.

A ChArUco board gives its chessboard corners (interpolated from the detected markers and
refined to sub-pixel accuracy by OpenCV's ``CharucoDetector``); an ArUco grid board gives the
four corners of every detected marker (sub-pixel refined, missing markers recovered with
``refineDetectedMarkers``). Object points are returned in the world frame of
``core.board`` (Z up out of the table), so :func:`ar_relight.tracking.pose.estimate_pose`
yields ``T_cam_world`` directly.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from ar_relight.core.board import BoardSpec, board_to_world
from ar_relight.core.calibration import CameraCalibration
from ar_relight.core.errors import InputError
from ar_relight.core.validate import check_array

MIN_POINTS = 4  # a homography (and so IPPE) needs four points, no three of them collinear

# Two board points count as on one line when within this fraction of a square of it. Board
# points sit on an exact grid (OpenCV stores them as float32, hence the tolerance), so any
# point off a line is at least a fraction of a square from it; 1 % separates the two cases
# with a wide margin on both sides.
COLLINEAR_TOL_SQUARES = 0.01


@dataclass
class Detection:
    """The board as seen in one image.

    Attributes
    ----------
    image_points : (N, 2) float64
        Pixel coordinates (OpenCV convention: pixel centres at integers), distorted, i.e. as
        measured in the image.
    object_points : (N, 3) float64
        The same points on the board, world frame (metres, z = 0).
    marker_ids : (M,) int64
        Ids of the detected ArUco markers.
    n_markers : int
        M.
    """

    image_points: np.ndarray
    object_points: np.ndarray
    marker_ids: np.ndarray
    n_markers: int

    @property
    def n_points(self):
        return int(self.image_points.shape[0])


def max_collinear(points_xy, tol):
    """Largest number of ``points_xy`` (N, 2) lying within ``tol`` of one straight line.

    Returns N for N ≤ 2. Exhaustive over point pairs, O(N³): meant for the ≤ a few dozen
    corners of a ChArUco board.
    """
    p = np.asarray(points_xy, dtype=np.float64)
    n = len(p)
    if n <= 2:
        return n
    i, j = np.triu_indices(n, 1)
    d = p[j] - p[i]
    length = np.linalg.norm(d, axis=1)
    keep = length > tol  # coincident pairs define no line
    i, d, length = i[keep], d[keep], length[keep]
    if len(i) == 0:
        return n
    normal = np.stack([-d[:, 1], d[:, 0]], axis=1) / length[:, None]
    # distance of every point (N) from every pair's line (P): (P, N)
    dist = np.abs(np.einsum("pk,pnk->pn", normal, p[None, :, :] - p[i][:, None, :]))
    return int((dist <= tol).sum(axis=1).max())


def is_degenerate(object_points, tol):
    """True when the planar points cannot fix a homography (and so a planar pose).

    A set holds four points with no three collinear exactly when at least two of its points
    lie off its largest collinear subset L: if p, q are off L, the line pq meets L in at most
    one point, so two points a, b of L lie off pq, and no three of a, b, p, q are collinear
    (with no three points collinear at all, any four do). So the test is
    ``max_collinear ≥ N − 1``.
    """
    pts = np.asarray(object_points, dtype=np.float64)
    n = len(pts)
    return n < MIN_POINTS or max_collinear(pts[:, :2], tol) >= n - 1


def _grey(image):
    image = np.asarray(image)
    if image.ndim == 3:
        check_array("image", image, (None, None, 3), np.uint8)
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return check_array("image", image, (None, None), np.uint8)


class BoardDetector:
    """Finds a marker board in images from one calibrated camera.

    Parameters
    ----------
    board : BoardSpec
        Kind 'charuco' or 'grid'.
    calibration : CameraCalibration
        Intrinsics of the camera; with a ChArUco board OpenCV uses them to interpolate the
        corners through an approximate pose (better than a local homography under lens
        distortion), with a grid board to recover missed markers.
    """

    def __init__(self, board, calibration):
        if not isinstance(board, BoardSpec):
            raise InputError("board", f"expected a BoardSpec, got {type(board).__name__}")
        if not isinstance(calibration, CameraCalibration):
            raise InputError("calibration",
                             f"expected a CameraCalibration, got {type(calibration).__name__}")
        self.board = board
        self.calibration = calibration
        self._cv_board = board.cv2_board()
        self._K = np.asarray(calibration.camera_matrix, dtype=np.float64)
        self._dist = np.asarray(calibration.dist_coeffs, dtype=np.float64).reshape(1, -1)
        self._tol = COLLINEAR_TOL_SQUARES * board.square_length_m
        refine = cv2.aruco.RefineParameters()
        self._markers = None  # the markers' own detector, for a region (:meth:`find`)
        if board.kind == "charuco":
            params = cv2.aruco.CharucoParameters()
            params.cameraMatrix = self._K
            params.distCoeffs = self._dist
            # Recovers markers the first pass rejected: on the bundled recording 5 % more
            # corners, and two more frames with enough of them near the edge of view.
            params.tryRefineMarkers = True
            self._detector = cv2.aruco.CharucoDetector(
                self._cv_board, params, cv2.aruco.DetectorParameters(), refine)
            # What detectBoard runs inside, run here on a region of the frame.
            self._markers = cv2.aruco.ArucoDetector(self._cv_board.getDictionary(),
                                                    cv2.aruco.DetectorParameters(), refine)
        else:
            dparams = cv2.aruco.DetectorParameters()
            # Grid boards use the marker corners themselves as points: refine them.
            dparams.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
            self._detector = cv2.aruco.ArucoDetector(self._cv_board.getDictionary(), dparams,
                                                     refine)

    def detect(self, image):
        """Detect the board in one image.

        Parameters
        ----------
        image : (H, W, 3) uint8 RGB or (H, W) uint8 grey
            Of the size the calibration belongs to (when the calibration knows its size).

        Returns
        -------
        Detection or None
            None when fewer than four points were found or they cannot fix a pose (all
            collinear, or all but one on one line).

        Raises
        ------
        ShapeError
            When the image is not 8-bit grey or RGB.
        InputError
            When its size differs from the calibration's.
        """
        return self.find(image)[0]

    def find(self, image, region=None):
        """:meth:`detect` and, from the same pass, how many of the board's markers ``image``
        shows more than once: (Detection or None, repeated). More than 0 means two copies of
        the board are in view, which the detection cannot tell apart (with a ChArUco board
        it then finds no corners at all). Raises as :meth:`detect`.

        ``region`` (x0, y0, x1, y1) pixels, ends exclusive, or None (the whole frame): the
        markers are looked for there alone (OpenCV's smallest marker is scaled so that it
        stays the frame's), then refined and the corners found on the whole frame, as
        :meth:`detect` does."""
        grey = _grey(image)
        cal = self.calibration
        if cal.width is not None and cal.height is not None and (
                grey.shape[1] != cal.width or grey.shape[0] != cal.height):
            raise InputError("image", f"is {grey.shape[1]}x{grey.shape[0]}, the calibration "
                                      f"is for {cal.width}x{cal.height}")
        if region is not None:
            markers, marker_ids, rejected = self._markers_in(grey, region)
        if self.board.kind == "charuco":
            if region is None:
                corners, ids, _, marker_ids = self._detector.detectBoard(grey)
            elif marker_ids is None or len(marker_ids) == 0:
                corners = ids = marker_ids = None
            else:  # detectBoard's own refinement, then its corners from these markers
                markers, marker_ids, _, _ = self._markers.refineDetectedMarkers(
                    grey, self._cv_board, markers, marker_ids, rejected)
                corners, ids, _, marker_ids = self._detector.detectBoard(
                    grey, markerCorners=markers, markerIds=marker_ids)
            found = ids is not None and len(ids) >= MIN_POINTS
        else:
            if region is None:
                markers, marker_ids, rejected = self._detector.detectMarkers(grey)
            found = marker_ids is not None and len(marker_ids) > 0
            corners = markers
            if found:
                corners, marker_ids, _, _ = self._detector.refineDetectedMarkers(
                    grey, self._cv_board, corners, marker_ids, rejected, self._K, self._dist)
            ids = marker_ids
        marker_ids = (np.zeros(0, np.int64) if marker_ids is None
                      else np.asarray(marker_ids, dtype=np.int64).reshape(-1))
        _, counts = np.unique(marker_ids, return_counts=True)
        repeated = int(np.sum(counts > 1))
        return (self._detection(corners, ids, marker_ids) if found else None), repeated

    def _markers_in(self, grey, region):
        """The markers (corners, ids, rejected candidates) found inside ``region`` of
        ``grey``, in the whole frame's pixels."""
        h, w = grey.shape
        x0, y0, x1, y1 = (int(v) for v in region)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return (), None, ()
        det = self._markers if self.board.kind == "charuco" else self._detector
        params = det.getDetectorParameters()
        base = params.minMarkerPerimeterRate
        # OpenCV's rate is of the image's larger side: the region's, scaled to the frame's.
        params.minMarkerPerimeterRate = base * max(w, h) / max(x1 - x0, y1 - y0)
        det.setDetectorParameters(params)
        try:
            corners, ids, rejected = det.detectMarkers(grey[y0:y1, x0:x1])
        finally:
            params.minMarkerPerimeterRate = base
            det.setDetectorParameters(params)
        shift = np.array([x0, y0], np.float32)
        return (tuple(c + shift for c in corners), ids, tuple(c + shift for c in rejected))

    def _detection(self, corners, ids, marker_ids):
        """The Detection of OpenCV's corners (or marker corners) and their ids, or None when
        they cannot fix a pose."""
        obj, img = self._cv_board.matchImagePoints(corners, ids)
        if obj is None or len(obj) < MIN_POINTS:
            return None
        obj = np.asarray(obj, dtype=np.float64).reshape(-1, 3)
        # A grid board's points come four per marker, each marker a square: never degenerate.
        if self.board.kind == "charuco" and is_degenerate(obj, self._tol):
            return None
        return Detection(image_points=np.asarray(img, dtype=np.float64).reshape(-1, 2),
                         object_points=board_to_world(obj), marker_ids=marker_ids,
                         n_markers=len(marker_ids))
