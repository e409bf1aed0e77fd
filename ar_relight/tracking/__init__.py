"""The AR camera branch: calibration, board detection, pose estimation, filtering, tracking."""

from ar_relight.tracking.calibrate import CalibrationResult, calibrate_charuco
from ar_relight.tracking.detect import BoardDetector, Detection
from ar_relight.tracking.filter import OneEuroPose
from ar_relight.tracking.pose import (
    AMBIGUITY_RATIO,
    PoseEstimate,
    estimate_pose,
    rotation_error_deg,
    translation_error_m,
)
from ar_relight.tracking.tracker import MAX_RMS_PX, Tracker, TrackState

__all__ = [
    "AMBIGUITY_RATIO",
    "MAX_RMS_PX",
    "BoardDetector",
    "CalibrationResult",
    "Detection",
    "OneEuroPose",
    "PoseEstimate",
    "TrackState",
    "Tracker",
    "calibrate_charuco",
    "estimate_pose",
    "rotation_error_deg",
    "translation_error_m",
]
