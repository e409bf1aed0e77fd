"""Camera intrinsics and distortion in OpenCV's FileStorage YAML.

Convention
----------
OpenCV's pinhole model and pixel convention (pixel centres at integer coordinates, x right,
y down). Fields: ``camera_matrix`` (3x3), ``distortion_coefficients`` (1xN, N in 4, 5, 8, 12,
14), ``image_width``, ``image_height``: the layout ``cv2.calibrateCamera`` tools and ROS-style
tools write, so such files load as they are.
"""

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ar_relight.core.atomic import atomic_path
from ar_relight.core.errors import InputError

_DIST_LENGTHS = (4, 5, 8, 12, 14)


@dataclass
class CameraCalibration:
    """Intrinsics of one camera.

    Attributes
    ----------
    camera_matrix : (3, 3) float64, pixels.
    dist_coeffs : (N,) float64, OpenCV order (k1, k2, p1, p2, k3, ...).
    width, height : int or None, image size in pixels the matrix belongs to (None when the
        file does not say).
    extra : dict, scalar metadata written alongside (e.g. ``rms_reprojection_error_px``).
    """

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    width: int | None
    height: int | None
    extra: dict = field(default_factory=dict)

    @property
    def fx(self):
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self):
        return float(self.camera_matrix[1, 1])

    @property
    def principal_point(self):
        return float(self.camera_matrix[0, 2]), float(self.camera_matrix[1, 2])


def read_calibration(path):
    """Read a calibration YAML; errors name the file and the missing or bad field."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "calibration file not found")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as e:
        raise InputError(path, f"not a readable OpenCV YAML/XML file ({e.msg.strip()})") from None
    if not fs.isOpened():
        raise InputError(path, "not a readable OpenCV YAML/XML file")
    try:
        k = fs.getNode("camera_matrix").mat()
        if k is None:
            raise InputError(path, "field 'camera_matrix' is missing")
        if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise InputError(path, f"field 'camera_matrix' is not a valid 3x3 intrinsic "
                                   f"matrix (shape {k.shape})")
        d = fs.getNode("distortion_coefficients").mat()
        d = np.zeros(5) if d is None else d.reshape(-1).astype(np.float64)
        if d.size not in _DIST_LENGTHS:
            raise InputError(path, f"field 'distortion_coefficients' has {d.size} values, "
                                   f"expected one of {_DIST_LENGTHS}")
        size = []
        for name in ("image_width", "image_height"):
            node = fs.getNode(name)
            if node.empty():
                size.append(None)  # OpenCV's own tutorial files omit the size
            elif not node.real() > 0:
                raise InputError(path, f"field {name!r} must be positive, got {node.real()}")
            else:
                size.append(int(node.real()))
        w, h = size
        extra = {}
        for name in ("rms_reprojection_error_px", "image_count"):
            node = fs.getNode(name)
            if not node.empty():
                extra[name] = node.real()
    finally:
        fs.release()
    return CameraCalibration(k.astype(np.float64), d, w, h, extra)


def write_calibration(path, calib):
    """Write a :class:`CameraCalibration` as OpenCV FileStorage YAML, atomically."""
    with atomic_path(Path(path).with_suffix(".yml")) as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        if calib.width is not None and calib.height is not None:
            fs.write("image_width", int(calib.width))
            fs.write("image_height", int(calib.height))
        fs.write("camera_matrix", np.asarray(calib.camera_matrix, np.float64))
        fs.write("distortion_coefficients",
                 np.asarray(calib.dist_coeffs, np.float64).reshape(1, -1))
        for name, value in calib.extra.items():
            fs.write(name, float(value))
        fs.release()
