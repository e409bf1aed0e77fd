"""Frame-by-frame board tracking: detect → pose → guard → filter, with hold and loss.

Each frame is in one of three states:

- ``tracked``: the board was found and its pose passed the guard; ``T_cam_world`` is the
  filtered pose, ``raw_T_cam_world`` the unfiltered one.
- ``held``: no acceptable detection, but one was accepted at most ``hold_s`` seconds ago:
  ``T_cam_world`` repeats the last filtered pose (a short occlusion or a blurred frame should
  not blank the overlay).
- ``lost``: no acceptable detection for longer than ``hold_s``: ``T_cam_world`` is None. The
  tracker never invents a pose; the next accepted detection restarts the filter.
"""

import math
import time
from dataclasses import dataclass

import numpy as np

from ar_relight.core.camera import project_rays
from ar_relight.core.errors import InputError
from ar_relight.core.params import Param
from ar_relight.tracking.detect import BoardDetector
from ar_relight.tracking.filter import BETA_S_PER_M, MIN_CUTOFF_HZ, OneEuroPose
from ar_relight.tracking.pose import estimate_pose

# Pose-jump guard: a pose whose RMS reprojection error exceeds this is treated as no
# detection. Right poses on the bundled recording have 0.05-0.3 px (the calibration's own RMS
# is 0.09 px); blur or a slightly wrong calibration may reach ~1 px. Wrong poses fitted to
# mislabelled or near-degenerate corners sit far above (11 px on a 4-corner frame of the
# recording). 3 px keeps a margin of 3x on both sides.
MAX_RMS_PX = 3.0

STATUSES = ("tracked", "held", "lost")

# Detection on the region the last pose predicts: the board's projected outline widened by
# this share of its larger side (the board moving up to a quarter of its size in a frame)
# and by REGION_PAD_PX (OpenCV's widest adaptive-threshold window, 23 px, and one more, so
# every marker pixel sees the neighbourhood it has in the whole frame). A region over
# REGION_MAX_SHARE of the frame is not worth cropping.
REGION_MARGIN = 0.25
REGION_PAD_PX = 24
REGION_MAX_SHARE = 0.6


@dataclass
class TrackState:
    """What the tracker knows after one frame.

    Attributes
    ----------
    status : str
        'tracked', 'held' or 'lost' (see the module docstring).
    T_cam_world : (4, 4) float64 or None
        The pose to render with (filtered when filtering is on), world → camera, metres;
        None when lost.
    raw_T_cam_world : (4, 4) float64 or None
        This frame's unfiltered pose; None unless tracked.
    n_points : int
        Correspondences this frame's detection had (0 without one; a detection rejected by
        the guard still reports its count).
    reprojection_rms_px : float
        RMS reprojection error of this frame's pose, pixels; NaN without one (a pose rejected
        by the guard still reports its error).
    ambiguous : bool
        This frame's pose had two near-equal IPPE solutions (see ``tracking.pose``).
    detect_ms, pose_ms : float
        Wall time of detection and of pose estimation this frame, milliseconds.
    """

    status: str
    T_cam_world: np.ndarray | None
    raw_T_cam_world: np.ndarray | None
    n_points: int
    reprojection_rms_px: float
    ambiguous: bool
    detect_ms: float
    pose_ms: float


# A quarter second bridges a hand passing over the board at 30 fps (about 8 frames) and is
# short enough that a board really gone hides the object before its pose is visibly stale.
HOLD_S = Param("hold_s", 0.25, "seconds to keep the last pose when the board is lost, then "
               "hide the object", kind=float, lo=0, metavar="S")


class Tracker:
    """Tracks the camera's pose relative to a marker board through a frame sequence.

    Parameters
    ----------
    board : BoardSpec
    calibration : CameraCalibration
        Of the camera taking the frames.
    hold_s : float
        How long, in seconds of frame time, the last pose is held when the board is not
        found (finite, ≥ 0; 0 reports 'lost' at the first miss).
    filter : bool
        One-Euro filter the poses (:class:`ar_relight.tracking.filter.OneEuroPose`).
    min_cutoff : float
        The filter's cutoff at rest, Hz.
    beta : float
        The filter's cutoff increase with speed, s/m.
    region : bool
        Look for the board on the region the last pose predicts (the whole frame without
        one, or when the region shows fewer points); False: always on the whole frame.
    """

    def __init__(self, board, calibration, hold_s=HOLD_S.default, filter=True,
                 min_cutoff=MIN_CUTOFF_HZ, beta=BETA_S_PER_M, region=True):
        self.hold_s = HOLD_S.check(hold_s)
        self.calibration = calibration
        self.detector = BoardDetector(board, calibration)
        self.board, self.use_region = board, bool(region)
        self._outline = _outline(board)
        self.region_frames = self.full_frames = 0  # detections on a region, on the frame
        self._filter = OneEuroPose(min_cutoff=min_cutoff, beta=beta) if filter else None
        self.reset()

    def reset(self):
        """Forget the track: the next frame starts from 'lost'."""
        self._prev_ts = None
        self._last_T = None       # last pose returned (filtered), None when lost
        self._last_raw_T = None   # last accepted raw pose: the IPPE tie-breaker
        self._last_seen_s = None  # timestamp of the last accepted detection
        self._last_points = 0     # points of the last accepted detection
        if self._filter is not None:
            self._filter.reset()

    def update(self, image, timestamp_s):
        """Track one frame.

        Parameters
        ----------
        image : (H, W, 3) uint8 RGB or (H, W) uint8 grey
            The frame, of the calibration's size.
        timestamp_s : float
            Its capture time, seconds; must increase from frame to frame.

        Returns
        -------
        TrackState

        Raises
        ------
        InputError
            When the timestamp is not finite or does not increase (naming both values).
        """
        ts = timestamp_s
        if not isinstance(ts, (int, float, np.floating, np.integer)) or not math.isfinite(ts):
            raise InputError("timestamp_s", f"expected a finite number of seconds, got {ts!r}")
        ts = float(ts)
        if self._prev_ts is not None and ts <= self._prev_ts:
            raise InputError("timestamp_s", f"{ts!r} is not after the previous frame's "
                                            f"{self._prev_ts!r}")

        t0 = time.perf_counter()
        det = self._detect(image)
        t1 = time.perf_counter()
        est = (estimate_pose(det, self.calibration, previous_T=self._last_raw_T)
               if det is not None else None)
        t2 = time.perf_counter()
        self._prev_ts = ts
        common = dict(n_points=0 if det is None else det.n_points,
                      reprojection_rms_px=math.nan if est is None else est.reprojection_rms_px,
                      ambiguous=False if est is None else est.ambiguous,
                      detect_ms=(t1 - t0) * 1e3, pose_ms=(t2 - t1) * 1e3)

        if est is not None and est.reprojection_rms_px <= MAX_RMS_PX:
            if self._filter is None:
                T = est.T_cam_world.copy()
            else:
                if self._last_T is None:
                    self._filter.reset()  # re-acquired: the pose before the loss is stale
                T = self._filter.filter(ts, est.T_cam_world)
            self._last_T, self._last_raw_T, self._last_seen_s = T, est.T_cam_world, ts
            self._last_points = det.n_points
            return TrackState("tracked", T.copy(), est.T_cam_world.copy(), **common)

        if self._last_T is not None and ts - self._last_seen_s <= self.hold_s:
            return TrackState("held", self._last_T.copy(), None, **common)

        self._last_T = self._last_raw_T = self._last_seen_s = None
        if self._filter is not None:
            self._filter.reset()
        return TrackState("lost", None, None, **common)

    def _detect(self, image):
        """The board in ``image``: on the region the last accepted pose predicts when there
        is one, and on the whole frame when there is none, or when the region shows fewer
        points than that pose's detection had (the board moved out of it, or is partly
        hidden: the frame's detection is kept if it has more)."""
        region = self._region(image.shape[1], image.shape[0])
        if region is not None:
            det, _ = self.detector.find(image, region)
            if det is not None and det.n_points >= self._last_points:
                self.region_frames += 1
                return det
        self.full_frames += 1
        full = self.detector.detect(image)
        if region is not None and det is not None and (full is None or
                                                       full.n_points < det.n_points):
            return det
        return full

    def _region(self, w, h):
        """(x0, y0, x1, y1) pixels where the last accepted pose puts the board, widened
        (REGION_MARGIN, REGION_PAD_PX); None without a pose, with the board's outline
        behind the camera, or when the region is most of the frame."""
        if self._last_raw_T is None or not self.use_region:
            return None
        T = self._last_raw_T
        cam = self._outline @ T[:3, :3].T + T[:3, 3]
        if np.any(cam[:, 2] <= 0.0):
            return None
        px = project_rays(cam, self.calibration.camera_matrix, self.calibration.dist_coeffs)
        lo, hi = px.min(axis=0), px.max(axis=0)
        pad = REGION_MARGIN * float((hi - lo).max()) + REGION_PAD_PX
        x0, y0 = (int(max(np.floor(v - pad), 0)) for v in lo)
        x1, y1 = int(min(np.ceil(hi[0] + pad), w)), int(min(np.ceil(hi[1] + pad), h))
        if x0 >= x1 or y0 >= y1 or (x1 - x0) * (y1 - y0) > REGION_MAX_SHARE * w * h:
            return None
        return x0, y0, x1, y1


def _outline(board):
    """(4, 3) float64: the printed board's outer corners, world frame (metres, z = 0)."""
    bw, bh = board.size_m
    return np.array([[0.0, 0.0, 0.0], [bw, 0.0, 0.0], [bw, -bh, 0.0], [0.0, -bh, 0.0]])
