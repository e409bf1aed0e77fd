"""Camera intrinsics and distortion in OpenCV's FileStorage YAML.

Convention
----------
OpenCV's pinhole model and pixel convention (pixel centres at integer coordinates, x right,
y down). Fields: ``camera_matrix`` (3x3), ``distortion_coefficients`` (1xN, N in 4, 5, 8, 12,
14), ``image_width``, ``image_height``: the layout ``cv2.calibrateCamera`` tools and ROS-style
tools write, so such files load as they are. A matrix is read from OpenCV's
``!!opencv-matrix`` (rows, cols, dt, data), from ROS's (rows, cols, data) or from a plain
YAML list (flat, or one list per row). Files are named ``.yml`` or ``.yaml``.

Errors name the file and the field, with the value found: a file that is not YAML (with
OpenCV's parser's line and reason), a missing field, a matrix of the wrong shape.
"""

import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ar_relight.core.atomic import atomic_path
from ar_relight.core.errors import InputError, ParameterError

_DIST_LENGTHS = (4, 5, 8, 12, 14)
SUFFIXES = (".yml", ".yaml")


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
    source : Path or None, the file it was read from (for messages).
    """

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    width: int | None
    height: int | None
    extra: dict = field(default_factory=dict)
    source: Path | None = None

    def check_image_size(self, width, height, what, name=None):
        """Refuse frames of another size than the one the intrinsics (pixels) were made for;
        ``what`` names the frames in the message. Nothing to check when the size is unknown.
        The one rule for every camera's frames (probe views, AR video).

        Raises
        ------
        InputError
            Naming the calibration file (else ``name``, else ``calibration``) and both sizes.
        """
        if self.width is None or (self.width, self.height) == (width, height):
            return
        raise InputError(self.source or name or "calibration",
                         f"made for {self.width}x{self.height} images, but {what} are "
                         f"{width}x{height}; calibrate the camera at the size it captures")

    @property
    def fx(self):
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self):
        return float(self.camera_matrix[1, 1])

    @property
    def principal_point(self):
        return float(self.camera_matrix[0, 2]), float(self.camera_matrix[1, 2])


# OpenCV's parse errors read "... error: (-212:Parsing error) parse in function
# 'FILE(LINE): REASON'": the line and the reason are what a user can act on.
_CV_PARSE = re.compile(r"in function '.*\((\d+)\): (.*)'\s*$", re.S)


def _open(path):
    """A FileStorage on ``path``, or an InputError saying why the file is not YAML/XML."""
    if path.stat().st_size == 0:
        raise InputError(path, "empty file; expected OpenCV YAML with 'camera_matrix'")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as e:
        # A parse error reaches Python as a SystemError whose context is the cv2.error.
        cause = e if isinstance(e, cv2.error) else (e.__cause__ or e.__context__ or e)
        text = str(cause).strip()
        m = _CV_PARSE.search(text)
        why = f"line {m[1]}: {m[2].strip()}" if m else text.splitlines()[-1]
        raise InputError(path, f"not an OpenCV YAML/XML file ({why})") from None
    if not fs.isOpened():
        raise InputError(path, "not a readable OpenCV YAML/XML file")
    if not fs.root().isMap():
        fs.release()
        raise InputError(path, "not a YAML mapping of fields (expected 'camera_matrix: ...')")
    return fs


def _number(node, path, what):
    if node.isInt() or node.isReal():
        return float(node.real())
    shown = node.string() if node.isString() else f"a node of type {node.type()}"
    raise InputError(path, f"field {what} must be a number, got {shown!r}")


def _numbers(node, path, what):
    """The numbers of a YAML list (flat or one list per row) as a 2D float64 array."""
    items = [node.at(i) for i in range(node.size())]
    if items and all(it.isSeq() for it in items):
        rows = [[_number(it.at(j), path, f"{what}[{i}][{j}]") for j in range(it.size())]
                for i, it in enumerate(items)]
        if len({len(r) for r in rows}) != 1:
            raise InputError(path, f"field {what} has rows of lengths "
                                   f"{[len(r) for r in rows]}")
        return np.array(rows, np.float64)
    return np.array([[_number(it, path, f"{what}[{i}]") for i, it in enumerate(items)]],
                    np.float64).reshape(1, -1)


def _matrix(fs, name, path):
    """A matrix field (rows x cols float64), or None when the field is absent.

    Read from OpenCV's or ROS's layout (a map with rows, cols and data) or a plain list; the
    element count must match rows x cols."""
    node = fs.getNode(name)
    if node.empty() or node.isNone():
        return None
    what = repr(name)
    if node.isSeq():
        return _numbers(node, path, what)
    if not node.isMap():
        shown = node.string() if node.isString() else node.real()
        raise InputError(path, f"field {what} must be a matrix (rows, cols, data), got "
                               f"{shown!r}")
    parts = {k: node.getNode(k) for k in ("rows", "cols", "data")}
    missing = [k for k, n in parts.items() if n.empty()]
    if missing:
        raise InputError(path, f"field {what} has no {', '.join(missing)} (keys: "
                               f"{', '.join(node.keys())})")
    rows, cols = (_number(parts[k], path, f"{what}.{k}") for k in ("rows", "cols"))
    data = parts["data"]
    values = _numbers(data, path, f"{what}.data").ravel() if data.isSeq() else np.array(
        [_number(data, path, f"{what}.data")])
    if rows != int(rows) or cols != int(cols) or rows < 1 or cols < 1 or \
            values.size != rows * cols:
        raise InputError(path, f"field {what} says rows {rows:g}, cols {cols:g} but has "
                               f"{values.size} values")
    return values.reshape(int(rows), int(cols))


def _camera_matrix(fs, path):
    k = _matrix(fs, "camera_matrix", path)
    if k is None:
        raise InputError(path, "field 'camera_matrix' is missing")
    if k.shape != (3, 3):
        raise InputError(path, f"field 'camera_matrix' must be 3x3, got {k.shape[0]}x"
                               f"{k.shape[1]}")
    if not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0 or \
            not np.allclose(k[2], [0, 0, 1], rtol=0, atol=1e-9):
        raise InputError(path, f"field 'camera_matrix' is not an intrinsic matrix (fx, fy > "
                               f"0, last row 0 0 1), got {k.tolist()}")
    return k


def _dist_coeffs(fs, path):
    d = _matrix(fs, "distortion_coefficients", path)
    if d is None:
        return np.zeros(5)
    d = d.reshape(-1)
    if d.size not in _DIST_LENGTHS or not np.all(np.isfinite(d)):
        raise InputError(path, f"field 'distortion_coefficients' must be {_DIST_LENGTHS} "
                               f"finite values, got {d.tolist()}")
    return d


def _image_size(fs, path):
    """(width, height) in pixels, or (None, None) when the file gives neither."""
    size = {}
    for name in ("image_width", "image_height"):
        node = fs.getNode(name)
        if node.empty():
            continue  # OpenCV's own tutorial files omit the size
        v = _number(node, path, repr(name))
        if v != int(v) or v < 1:
            raise InputError(path, f"field {name!r} must be a positive whole number of "
                                   f"pixels, got {v:g}")
        size[name] = int(v)
    if len(size) == 1:
        given, = size
        raise InputError(path, f"field {given!r} is given but "
                               f"{({'image_width', 'image_height'} - {given}).pop()!r} is not")
    return size.get("image_width"), size.get("image_height")


def read_calibration(path):
    """Read a calibration YAML; errors name the file and the missing or bad field.

    Raises
    ------
    InputError
        Naming the file: missing, empty, not YAML/XML (with the parser's line and reason),
        not a mapping, ``camera_matrix`` missing or not 3x3 (with what it holds), bad
        distortion coefficients or image size.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "calibration file not found")
    fs = _open(path)
    try:
        k = _camera_matrix(fs, path)
        d = _dist_coeffs(fs, path)
        w, h = _image_size(fs, path)
        extra = {}
        for name in ("rms_reprojection_error_px", "image_count"):
            node = fs.getNode(name)
            if node.isInt() or node.isReal():
                extra[name] = node.real()
    finally:
        fs.release()
    return CameraCalibration(k, d, w, h, extra, path)


def check_calibration_path(path, what="out"):
    """Check, before any work, that ``path`` names a calibration file: ``.yml`` or ``.yaml``
    (any case), written under that very name.

    Raises
    ------
    ParameterError
        ``out: a calibration is written as .yml or .yaml, got 'c.txt' (suffix '.txt')``;
        ``what`` is the parameter's name.
    """
    suffix = Path(path).suffix
    if suffix.lower() not in SUFFIXES:
        raise ParameterError(what, f"a calibration is written as {' or '.join(SUFFIXES)}, got "
                                   f"{str(path)!r} (suffix {suffix!r})")
    return Path(path)


def write_calibration(path, calib):
    """Write a :class:`CameraCalibration` as OpenCV FileStorage YAML, atomically, under the
    name given (``.yml`` or ``.yaml``)."""
    path = check_calibration_path(path, "path")
    with atomic_path(path) as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
        if calib.width is not None and calib.height is not None:
            fs.write("image_width", int(calib.width))
            fs.write("image_height", int(calib.height))
        fs.write("camera_matrix", np.asarray(calib.camera_matrix, np.float64))
        fs.write("distortion_coefficients",
                 np.asarray(calib.dist_coeffs, np.float64).reshape(1, -1))
        for name, value in calib.extra.items():
            fs.write(name, float(value))
        fs.release()
