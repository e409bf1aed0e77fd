"""The AR camera branch: calibration now; board detection and pose tracking build on it."""

from ar_relight.tracking.calibrate import CalibrationResult, calibrate_charuco

__all__ = ["CalibrationResult", "calibrate_charuco"]
