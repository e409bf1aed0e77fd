"""A live UVC probe camera through OpenCV: its driver, the settle test, the exposure schedule,
adaptive brackets and the response calibration.

Hardware meant: any UVC webcam (or a 360/fisheye camera that enumerates as one) whose driver
exposes *manual exposure* to OpenCV (``driver`` says what each backend needs). Frames are RGB
uint8, exposure times seconds as the driver reads them back.

Modules: ``driver`` (opening the camera, backend quirks, exposure and white-balance locks),
``schedule`` (the bracket's step, limits and targets; mains flicker), ``settle`` (whether a
frame shows the new exposure), ``bracketer`` (:class:`Bracketer`: one exposure at a time),
``adaptive`` (the adaptive bracket), ``calibrate`` (the camera's inverse response).
"""

from ar_relight.capture.device.adaptive import DeviceBracket
from ar_relight.capture.device.bracketer import Bracketer
from ar_relight.capture.device.calibrate import calibrate_response
from ar_relight.capture.device.driver import (
    DeviceError,
    Quirks,
    backend_quirks,
    lock_exposure,
    lock_white_balance,
    open_camera,
)
from ar_relight.capture.device.schedule import (
    BRACKET_BUDGET_S,
    DARK_PERCENTILE,
    DARK_TARGET,
    MAINS,
    MAX_EXPOSURE_S,
    START_S,
    STEP,
    flicker_frames,
    flicker_safe,
    is_flicker_safe,
)
from ar_relight.capture.device.settle import MAX_SETTLE_FRAMES

__all__ = [
    "BRACKET_BUDGET_S",
    "DARK_PERCENTILE",
    "DARK_TARGET",
    "MAINS",
    "MAX_EXPOSURE_S",
    "MAX_SETTLE_FRAMES",
    "START_S",
    "STEP",
    "Bracketer",
    "DeviceBracket",
    "DeviceError",
    "Quirks",
    "backend_quirks",
    "calibrate_response",
    "flicker_frames",
    "flicker_safe",
    "is_flicker_safe",
    "lock_exposure",
    "lock_white_balance",
    "open_camera",
]
