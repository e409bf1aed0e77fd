"""Marker boards (ChArUco or ArUco grid) and the world frame they define.

Convention
----------
OpenCV (>= 4.6) places a board's object points at z = 0 with x to the right and y *down* the
printed image, so its z axis points into the table. The world frame of this project is that
board frame turned 180 degrees about x: same origin (the board's top-left outer corner as
printed), X along the board's x, Y = -board y, Z = -board z, pointing up out of the table,
right-handed. :func:`board_to_world` converts object points.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from ar_relight.core.errors import InputError

BOARD_TO_WORLD = np.diag([1.0, -1.0, -1.0])

_KINDS = ("charuco", "grid")
# How a board is written on a command line (``parse_board_spec``, ``BoardSpec.spec``).
SPEC_FORMAT = "KIND:DICTIONARY:NXxNY:SQUARE_M:MARKER_M"
# The spec's part that each field comes from, for messages about a spec.
_PART = {"kind": "KIND", "dictionary": "DICTIONARY", "squares_x": "NXxNY",
         "squares_y": "NXxNY", "square_length_m": "SQUARE_M", "marker_length_m": "MARKER_M"}


def board_to_world(points):
    """OpenCV board object points (..., 3) → world-frame points (..., 3), float64."""
    return np.asarray(points, dtype=np.float64) @ BOARD_TO_WORLD.T


@dataclass(frozen=True)
class BoardSpec:
    """A marker board as a recording manifest names it.

    Attributes
    ----------
    kind : 'charuco' or 'grid'.
    dictionary : OpenCV predefined dictionary name, e.g. 'DICT_5X5_100'.
    squares_x, squares_y : int, chessboard squares (charuco) or markers (grid) per axis.
    square_length_m : float, chessboard square side (charuco) or marker side plus separation
        (grid), metres.
    marker_length_m : float, marker side, metres.
    """

    kind: str
    dictionary: str
    squares_x: int
    squares_y: int
    square_length_m: float
    marker_length_m: float

    @classmethod
    def from_dict(cls, d, where="board"):
        """Build from a manifest dict; errors name ``where.field`` and the actual value."""
        if not isinstance(d, dict):
            raise InputError(where, f"expected an object, got {type(d).__name__}")
        for key in ("kind", "dictionary", "squares_x", "squares_y", "square_length_m",
                    "marker_length_m"):
            if key not in d:
                raise InputError(f"{where}.{key}", "missing")

        def fail(key, problem):
            raise InputError(f"{where}.{key}", problem)

        return cls(*_checked(d, fail, lambda key: key))

    @property
    def spec(self):
        """The board as :func:`parse_board_spec` reads it: ``charuco:DICT_5X5_100:7x5:0.04:0.03``
        (lengths in metres, as short as they round-trip)."""
        return (f"{self.kind}:{self.dictionary}:{self.squares_x}x{self.squares_y}:"
                f"{self.square_length_m!r}:{self.marker_length_m!r}")

    def to_dict(self):
        return {"kind": self.kind, "dictionary": self.dictionary, "squares_x": self.squares_x,
                "squares_y": self.squares_y, "square_length_m": self.square_length_m,
                "marker_length_m": self.marker_length_m}

    @property
    def size_m(self):
        """(width, height) of the printed area, metres."""
        if self.kind == "charuco":
            return self.squares_x * self.square_length_m, self.squares_y * self.square_length_m
        sep = self.square_length_m - self.marker_length_m
        return (self.squares_x * self.square_length_m - sep,
                self.squares_y * self.square_length_m - sep)

    def cv2_board(self):
        """The OpenCV board object."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        if self.kind == "charuco":
            return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y),
                                          self.square_length_m, self.marker_length_m, dictionary)
        return cv2.aruco.GridBoard((self.squares_x, self.squares_y), self.marker_length_m,
                                   self.square_length_m - self.marker_length_m, dictionary)

    def image(self, px_per_m):
        """The printed board as (H, W) uint8, pixel (r, c) at board point (c, r) / px_per_m."""
        w, h = self.size_m
        size = (round(w * px_per_m), round(h * px_per_m))
        return self.cv2_board().generateImage(size, marginSize=0, borderBits=1)

    def corner_points_world(self):
        """Chessboard corners (charuco) or marker corners (grid), world frame, (N, 3)."""
        board = self.cv2_board()
        if self.kind == "charuco":
            pts = np.asarray(board.getChessboardCorners())
        else:
            pts = np.concatenate([np.asarray(p).reshape(-1, 3) for p in board.getObjPoints()])
        return board_to_world(pts)


def _checked(d, fail, label):
    """The six fields of a board dict in BoardSpec's order, checked; ``fail(key, problem)``
    raises for the first bad one (problem quotes the value, ``label(key)`` names another
    field)."""
    if d["kind"] not in _KINDS:
        fail("kind", f"{d['kind']!r} is not one of {', '.join(_KINDS)}")
    name = d["dictionary"]
    if not (isinstance(name, str) and name.startswith("DICT_")
            and isinstance(getattr(cv2.aruco, name, None), int)):
        fail("dictionary", f"{name!r} is not an OpenCV predefined dictionary (DICT_4X4_50 to "
                           f"DICT_7X7_1000, DICT_ARUCO_ORIGINAL, DICT_APRILTAG_36h11, ...)")
    for key in ("squares_x", "squares_y"):
        if not isinstance(d[key], int) or isinstance(d[key], bool) or d[key] < 2:
            fail(key, f"expected an integer >= 2, got {d[key]!r}")
    sq, mk = d["square_length_m"], d["marker_length_m"]
    for key, val in (("square_length_m", sq), ("marker_length_m", mk)):
        if not isinstance(val, (int, float)) or isinstance(val, bool) or not 0 < val < 10:
            fail(key, f"expected metres in (0, 10), got {val!r}")
    if mk >= sq:
        fail("marker_length_m", f"{mk} must be smaller than {label('square_length_m')} {sq}")
    nx, ny = d["squares_x"], d["squares_y"]
    # A ChArUco board has a marker in every other square, a grid one in every cell.
    needed = nx * ny // 2 if d["kind"] == "charuco" else nx * ny
    have = dictionary_size(name)
    if needed > have:
        fail("squares_x", f"a {nx}x{ny} {d['kind']} board needs {needed} markers, {name} has "
                          f"{have}")
    return d["kind"], name, nx, ny, float(sq), float(mk)


def dictionary_size(name):
    """Number of markers in OpenCV's predefined dictionary ``name`` (a ``DICT_*`` name)."""
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    return int(dictionary.bytesList.shape[0])


def parse_board_spec(text, where="--board"):
    """A board written as ``KIND:DICTIONARY:NXxNY:SQUARE_M:MARKER_M`` → :class:`BoardSpec`.

    KIND is ``charuco`` or ``grid``; DICTIONARY an OpenCV predefined dictionary (``DICT_*``,
    case aside); NXxNY the squares (charuco) or markers (grid) along x and y; SQUARE_M the
    chessboard square's side (charuco) or the marker pitch, marker side plus separation
    (grid); MARKER_M the marker's side; lengths in metres. The inverse of
    :attr:`BoardSpec.spec`. Example: OpenCV's tutorial board,
    ``charuco:DICT_6X6_250:5x7:0.04:0.02``.

    Raises
    ------
    InputError
        Named ``where``: one line naming the bad part (``NXxNY``, ``SQUARE_M``, ...) and its
        value, with the whole spec.
    """
    text = str(text)

    def fail(key, problem):
        raise InputError(where, f"{_PART[key]} {problem} (in {text!r})")

    parts = text.split(":")
    if len(parts) != 5:
        raise InputError(where, f"expected {SPEC_FORMAT} (5 parts), got {text!r}")
    kind, name, counts, square, marker = (p.strip() for p in parts)
    kind = kind.lower()
    # 'dict_6x6_250' names DICT_6X6_250; the exact spelling first (DICT_APRILTAG_36h11 and
    # DICT_APRILTAG_36H11 are both OpenCV's).
    if not hasattr(cv2.aruco, name):
        name = next((n for n in sorted(dir(cv2.aruco)) if n.upper() == name.upper()), name)
    xy = counts.lower().split("x")
    if len(xy) != 2 or not all(v.isdigit() for v in xy):
        fail("squares_x", f"{counts!r} is not two integers like 5x7")
    lengths = []
    for key, value in (("square_length_m", square), ("marker_length_m", marker)):
        try:
            lengths.append(float(value))
        except ValueError:
            fail(key, f"{value!r} is not a number of metres")
    return BoardSpec(*_checked({"kind": kind, "dictionary": name, "squares_x": int(xy[0]),
                                "squares_y": int(xy[1]), "square_length_m": lengths[0],
                                "marker_length_m": lengths[1]}, fail, _PART.get))


# The board the project prints (and its stand-in world uses), for cameras without a manifest.
DEFAULT_BOARD = BoardSpec("charuco", "DICT_5X5_100", 7, 5, 0.04, 0.03)
