"""How a mesh file's coordinates become the table's: its up axis, its units, a scale or a fit,
and where it stands.

Convention
----------
The table's frame (every stage's mesh frame): metres, Z up, the object resting on z = 0 with
its bounding box's x/y centre at the origin, so that a placement on the board (``--at``, by
default the board's centre) is where its footprint's centre stands.

A file is read as it means itself:

- **Up axis.** glTF is Y up by its specification (``FORMAT_UP``); its +Y becomes the table's
  +Z by the rotation :data:`Y_UP_TO_Z_UP`, (x, y, z) → (x, −z, y), whose inverse is what
  ``relight --out x.glb`` writes, so our own files come back as they were. Formats that do
  not say (OBJ, PLY, STL, OFF) are taken as Z up; ``up`` says otherwise (``y`` or ``z``).
- **Size.** glTF is in metres by its specification, and a unit for it is refused (``scale``
  says how much larger); other formats are in ``units`` (``m`` unless given: mm, cm, m, in).
  ``scale`` multiplies that, or ``fit_m`` makes the largest extent that many metres (not
  both). A scale is one positive number: a mirror or a stretch is no import.
- **Where it stands.** The bounding box's lowest z goes to 0 and its x/y centre to the
  origin, unless ``keep_origin`` (the file's origin is then its resting point). The demo
  objects are authored in the table's frame, origin included, and keep it; a scale or fit
  applies to them about that origin.

The whole rule is one 4×4 matrix (:meth:`MeshImport.matrix`), applied in float64 before the
float32 cast, and reported (:meth:`MeshImport.describe`): it is part of the prepared mesh
and so of the transfer's cache key.

>>> import numpy as np
>>> v = np.array([[0.0, 0.1, 0.0], [0.2, 1.7, 0.4]])  # a glTF box, Y up, off its origin
>>> m = MeshImport(fit_m=0.16).matrix(v, "GLB")
>>> np.round(apply(m, v), 6).tolist()
[[-0.01, 0.02, 0.0], [0.01, -0.02, 0.16]]
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ar_relight.core.errors import ParameterError
from ar_relight.core.params import Param
from ar_relight.core.validate import check_number

# glTF's frame (Y up, +Z the model's front) to the table's (Z up): (x, y, z) -> (x, -z, y).
Y_UP_TO_Z_UP = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], np.float64)
_ROTATION = {"z": np.eye(3), "y": Y_UP_TO_Z_UP}
# Formats whose up axis and units their specification fixes (by FileInfo.format).
FORMAT_UP = {"GLB": "y", "GLTF": "y"}
FORMAT_METRES = frozenset(FORMAT_UP)
# Metres per unit.
UNITS_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "in": 0.0254}

UP = Param("up", None, "the file's up axis, y or z (default: the format's own: y for glTF, "
           "z for formats that do not say)", kind=str, choices=tuple(_ROTATION),
           allow_none=True, metavar="y|z")
UNITS = Param("units", None, "the file's units, for formats without any: mm, cm, m or in "
              "(default m; glTF is metres by its specification)", kind=str,
              choices=tuple(UNITS_M), allow_none=True, metavar="|".join(UNITS_M))
SCALE = Param("scale", None, "multiply the mesh's size by S (after its units)", kind=float,
              lo=0.0, lo_open=True, allow_none=True, metavar="S")
FIT = Param("fit_m", None, "scale the mesh so that its largest extent is M metres", kind=float,
            lo=0.0, lo_open=True, allow_none=True, metavar="M")
IMPORT_PARAMS = (UP, UNITS, SCALE, FIT)


def format_of(path):
    """A mesh file's format as :data:`FORMAT_UP` keys it, from its name (``GLB``)."""
    return Path(path).suffix.lstrip(".").upper()


def apply(matrix, vertices):
    """``vertices`` (N, 3) through the 4×4 ``matrix``: (N, 3) float64."""
    v = np.asarray(vertices, np.float64)
    return v @ matrix[:3, :3].T + matrix[:3, 3]


@dataclass(frozen=True)
class MeshImport:
    """How a mesh file's coordinates become the table's (see the module's convention).

    Attributes
    ----------
    up : None (the format's), ``"y"`` or ``"z"``.
    units : None (metres), or a key of ``UNITS_M``; refused for glTF.
    scale : None or a positive factor; fit_m : None or the largest extent in metres.
    keep_origin : the file's origin is where it rests and stands (no rest and centre).
    """

    up: str | None = None
    units: str | None = None
    scale: float | None = None
    fit_m: float | None = None
    keep_origin: bool = False

    def __post_init__(self):
        for p in IMPORT_PARAMS:
            object.__setattr__(self, p.name, p.check(getattr(self, p.name)))
        if self.scale is not None and self.fit_m is not None:
            raise ParameterError("fit_m", f"{self.fit_m:g} m given with scale {self.scale:g}: "
                                          "a fit sets the scale, give one of them",
                                 options=(("scale", "scale"),))

    def check_format(self, fmt, what):
        """Refuse a unit for a format that fixes its own (``what``: the file, for the
        message)."""
        if self.units is not None and fmt.upper() in FORMAT_METRES:
            raise ParameterError("units", f"{self.units!r} for {what}: {fmt} is in metres by "
                                          "its specification (scale says how much larger)",
                                 options=(("scale", "scale"),))

    def up_of(self, fmt):
        """The up axis a file of format ``fmt`` (``FileInfo.format``) is read with."""
        return self.up or FORMAT_UP.get(fmt.upper(), "z")

    def matrix(self, vertices, fmt, authored=False):
        """The 4×4 float64 matrix taking ``vertices`` (N, 3), a file's coordinates as read
        (format ``fmt``), to the table's frame; ``authored``: a demo object (already in the
        table's frame, its origin kept)."""
        v = np.asarray(vertices, np.float64)
        rot = _ROTATION[self.up_of(fmt)] * UNITS_M[self.units or "m"]
        turned = v @ rot.T
        s = self.scale or 1.0
        if self.fit_m is not None:
            extent = float(np.max(np.ptp(turned, axis=0)))
            s = check_number(self.fit_m / extent, "fit_m", 0.0, lo_open=True)
        m = np.eye(4)
        m[:3, :3] = s * rot
        if not (self.keep_origin or authored):
            lo, hi = (turned * s).min(axis=0), (turned * s).max(axis=0)
            m[:3, 3] = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
        return m

    def describe(self, matrix, fmt, authored=False):
        """What :meth:`matrix` did, as a dict for reports and the cache key (JSON types)."""
        scale = float(np.cbrt(np.linalg.det(matrix[:3, :3])))
        return {"up": self.up_of(fmt), "units": self.units or "m", "scale": scale,
                "fit_m": self.fit_m,
                "origin": "kept" if (self.keep_origin or authored) else "rested and centred",
                "translation_m": [float(c) for c in matrix[:3, 3]],
                "matrix": [[float(c) for c in row] for row in matrix]}



def is_identity(matrix):
    """Whether an import's 4×4 matrix (array or :meth:`MeshImport.describe`'s list) moved
    nothing."""
    return bool(np.array_equal(np.asarray(matrix, np.float64), np.eye(4)))


def describe_text(d):
    """One line of :meth:`MeshImport.describe`'s dict, for logs and the CLI."""
    up = "Y up turned to Z up" if d["up"] == "y" else "Z up"
    t = ", ".join(f"{c:.4g}" for c in d["translation_m"])
    fit = f" (fit to {d['fit_m']:g} m)" if d.get("fit_m") is not None else ""
    return (f"{up}, units {d['units']}, scale {d['scale']:.6g}{fit}, origin "
            f"{d['origin']} (moved by {t} m)")
