"""Camera intrinsics and distortion from ChArUco board images (``cv2.calibrateCamera``)."""

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from ar_relight.core.calibration import CameraCalibration
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.imageio import read_image8
from ar_relight.core.progress import progress

log = logging.getLogger(__name__)

MIN_CORNERS = 8  # per image: fewer cannot pin a homography with margin for outliers
MIN_IMAGES = 4


@dataclass
class CalibrationResult:
    """calibration: the estimate; rms_px: RMS reprojection error over all corners (pixels);
    used / skipped: image paths that did / did not give enough corners."""

    calibration: CameraCalibration
    rms_px: float
    used: list
    skipped: list


# The lens models a calibration can estimate: name -> what it fits. The first is the default.
DIST_MODELS = {
    "k1k2p1p2k3": "OpenCV's five coefficients (k1, k2, p1, p2, k3)",
    "k1k2": "radial only, for lenses whose tangential terms few views cannot identify",
}
DEFAULT_DIST_MODEL = next(iter(DIST_MODELS))


def calibrate_charuco(images, board, dist_model=DEFAULT_DIST_MODEL):
    """Calibrate one camera from ChArUco images.

    Parameters
    ----------
    images : list of paths to 8-bit images of ``board``, all the same size.
    board : BoardSpec of kind 'charuco'.
    dist_model : a name of :data:`DIST_MODELS`.

    Raises
    ------
    InputError
        Naming the image that is unreadable or of another size, or saying how many images
        had usable corners when too few did.
    """
    if dist_model not in DIST_MODELS:
        raise ParameterError("dist_model", f"must be one of {', '.join(DIST_MODELS)}, got "
                                           f"{dist_model!r}")
    if board.kind != "charuco":
        raise InputError("board.kind", f"calibration needs a 'charuco' board, got {board.kind!r}")
    detector = cv2.aruco.CharucoDetector(board.cv2_board())
    obj_all, img_all, used, skipped, size = [], [], [], [], None
    for path in progress(images, desc="detect corners", unit="img"):
        img = read_image8(path)
        grey = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        if size is None:
            size = grey.shape[::-1]
        elif grey.shape[::-1] != size:
            raise InputError(path, f"image is {grey.shape[1]}x{grey.shape[0]}, the first was "
                                   f"{size[0]}x{size[1]}")
        corners, ids, _, _ = detector.detectBoard(grey)
        if ids is None or len(ids) < MIN_CORNERS:
            skipped.append(path)
            log.info("%s: %d corners, skipped", path, 0 if ids is None else len(ids))
            continue
        obj, imgp = board.cv2_board().matchImagePoints(corners, ids)
        obj_all.append(obj.astype(np.float32))
        img_all.append(imgp.astype(np.float32))
        used.append(path)
    if len(used) < MIN_IMAGES:
        raise InputError("images", f"only {len(used)} of {len(images)} images show at least "
                                   f"{MIN_CORNERS} board corners; need {MIN_IMAGES}")
    flags = 0 if dist_model == DEFAULT_DIST_MODEL else (
        cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3)
    rms, K, dist, _, _ = cv2.calibrateCamera(obj_all, img_all, size, None, None, flags=flags)
    calib = CameraCalibration(K, dist.reshape(-1), size[0], size[1],
                              {"rms_reprojection_error_px": rms, "image_count": len(used)})
    return CalibrationResult(calib, float(rms), used, skipped)
