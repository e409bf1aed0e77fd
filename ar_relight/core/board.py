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
        if d["kind"] not in _KINDS:
            raise InputError(f"{where}.kind", f"{d['kind']!r} is not one of {_KINDS}")
        if not hasattr(cv2.aruco, str(d["dictionary"])):
            raise InputError(f"{where}.dictionary",
                             f"{d['dictionary']!r} is not an OpenCV predefined dictionary")
        for key in ("squares_x", "squares_y"):
            if not isinstance(d[key], int) or d[key] < 2:
                raise InputError(f"{where}.{key}", f"expected an integer >= 2, got {d[key]!r}")
        sq, mk = d["square_length_m"], d["marker_length_m"]
        for key, val in (("square_length_m", sq), ("marker_length_m", mk)):
            if not isinstance(val, (int, float)) or not 0 < val < 10:
                raise InputError(f"{where}.{key}", f"expected metres in (0, 10), got {val!r}")
        if mk >= sq:
            raise InputError(f"{where}.marker_length_m",
                             f"{mk} must be smaller than square_length_m {sq}")
        return cls(d["kind"], d["dictionary"], d["squares_x"], d["squares_y"], float(sq),
                   float(mk))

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
