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
    """

    def __init__(self, board, calibration, hold_s=HOLD_S.default, filter=True,
                 min_cutoff=MIN_CUTOFF_HZ, beta=BETA_S_PER_M):
        self.hold_s = HOLD_S.check(hold_s)
        self.calibration = calibration
        self.detector = BoardDetector(board, calibration)
        self._filter = OneEuroPose(min_cutoff=min_cutoff, beta=beta) if filter else None
        self.reset()

    def reset(self):
        """Forget the track: the next frame starts from 'lost'."""
        self._prev_ts = None
        self._last_T = None       # last pose returned (filtered), None when lost
        self._last_raw_T = None   # last accepted raw pose: the IPPE tie-breaker
        self._last_seen_s = None  # timestamp of the last accepted detection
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
        det = self.detector.detect(image)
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
            return TrackState("tracked", T.copy(), est.T_cam_world.copy(), **common)

        if self._last_T is not None and ts - self._last_seen_s <= self.hold_s:
            return TrackState("held", self._last_T.copy(), None, **common)

        self._last_T = self._last_raw_T = self._last_seen_s = None
        if self._filter is not None:
            self._filter.reset()
        return TrackState("lost", None, None, **common)
