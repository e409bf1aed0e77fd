"""Equirectangular environment maps: directions, pixels, solid angles, lookups.

Convention
----------
An environment map is (H, W, 3) float32 with W = 2H, scene-linear RGB, directions in the
world frame (Z up). For a unit direction d = (x, y, z)::

    u = (atan2(y, x) / (2 pi)) mod 1      # u = 0 at +X, increasing towards +Y
    v = acos(z) / pi                      # v = 0 at +Z (zenith), 1 at -Z

Pixel (row i, column j) covers u in [j/W, (j+1)/W], v in [i/H, (i+1)/H]; its centre is at
((j + 0.5)/W, (i + 0.5)/H). Continuous pixel coordinates are x = u W, y = v H (pixel centres at
half-integers). Lookups wrap in u and clamp in v.

Files
-----
Arrays keep the convention above (u grows counter-clockwise seen from above). Map *files* follow
the ecosystem's: 360 cameras, Blender/Cycles and Poly Haven write u growing clockwise, with +X at
the centre column (Cycles: ``u = 0.5 - atan2(y, x) / (2 pi)``; row 0 at the zenith either way).
Read as they are, such maps come out mirrored: the lamp on the wrong side of the object. Every
reader and writer of a map file therefore goes through :func:`from_file` / :func:`to_file`,
whose rule has one home, :data:`FILE_CONVENTION`. Between the two layouts the map is an exact
permutation of columns: array column j is file column (W/2 - 1 - j) mod W.
"""

import numpy as np

from ar_relight.core.errors import ShapeError
from ar_relight.core.validate import check_array

CONVENTIONS = ("clockwise", "counter-clockwise")
# How the maps we read and write as files run: clockwise, as Blender's and the 360 cameras'.
FILE_CONVENTION = "clockwise"

# Relative luminance of scene-linear Rec.709 RGB.
REC709_LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def check_envmap(env, name="env"):
    """Validate an environment map's shape (H, 2H, 3) and dtype; return it as float32.

    Radiance is a float (float16, float32 or float64, cast to float32 here, once): an integer
    map is 8- or 16-bit display levels, not radiance, and is refused with the way to convert
    it (``read_envmap`` decodes image files; levels need the camera's response, or at least
    the sRGB curve, and a division by the exposure time).
    """
    env = check_array(name, env, (None, None, 3))
    if env.dtype.kind != "f":
        raise ShapeError(f"{name}: an environment map holds radiance as floats, got dtype "
                         f"{env.dtype}; decode levels to linear radiance first (e.g. "
                         f"capture's merge, or read the file with envmap.read_envmap)")
    h, w = env.shape[:2]
    if w != 2 * h:
        check_array(name, env, (h, 2 * h, 3))
    return env.astype(np.float32, copy=False)


def file_columns(w, convention=None):
    """Column permutation between an array and a file of width ``w``: array column j is file
    column ``k[j]`` (an involution, so the same ``k`` maps a file to an array and back)."""
    convention = FILE_CONVENTION if convention is None else convention
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}, got {convention!r}")
    j = np.arange(w)
    if convention == "counter-clockwise":
        return j
    if w % 2:
        raise ShapeError(f"an equirect map file has an even width (2 x height), got {w}")
    return (w // 2 - 1 - j) % w


def from_file(img, convention=None):
    """An equirect image in a file's layout (H, W, ...) → the array convention (a copy)."""
    img = np.asarray(img)
    return img[:, file_columns(img.shape[1], convention)]


def to_file(env, convention=None):
    """An array-convention map (H, W, ...) → the layout its file is written in (a copy)."""
    return from_file(env, convention)  # the permutation is its own inverse


def direction_to_uv(d):
    """Unit directions (..., 3), world frame → (u, v) in [0, 1), each (...)."""
    d = np.asarray(d, dtype=np.float64)
    u = np.mod(np.arctan2(d[..., 1], d[..., 0]) / (2 * np.pi), 1.0)
    v = np.arccos(np.clip(d[..., 2], -1.0, 1.0)) / np.pi
    return u, v


def uv_to_direction(u, v):
    """(u, v) arrays → unit directions (..., 3) float64, world frame."""
    phi, theta = np.broadcast_arrays(2 * np.pi * np.asarray(u, dtype=np.float64),
                                     np.pi * np.asarray(v, dtype=np.float64))
    s = np.sin(theta)
    return np.stack([s * np.cos(phi), s * np.sin(phi), np.cos(theta)], axis=-1)


def pixel_directions(h):
    """Directions of the pixel centres of an (h, 2h) map: (h, 2h, 3) float64."""
    w = 2 * h
    u = (np.arange(w) + 0.5) / w
    v = (np.arange(h) + 0.5) / h
    return uv_to_direction(u[None, :], v[:, None])


def pixel_solid_angles(h):
    """Exact solid angle of each pixel of an (h, 2h) map: (h, 2h) float64, sums to 4 pi."""
    w = 2 * h
    theta = np.pi * np.arange(h + 1) / h
    band = (np.cos(theta[:-1]) - np.cos(theta[1:])) * (2 * np.pi / w)
    return np.repeat(band[:, None], w, axis=1)


def bilinear_taps(h, d):
    """The four taps of :func:`sample_bilinear` on an (h, 2h) map at unit directions ``d``
    (N, 3), world frame: flat pixel indices (N, 4) int64 and weights (N, 4) float64 (summing
    to 1), for lookups repeated over many maps."""
    w = 2 * h
    u, v = direction_to_uv(d)
    x = u * w - 0.5
    y = np.clip(v * h - 0.5, 0.0, h - 1.0)
    x0 = np.floor(x)
    y0 = np.minimum(np.floor(y), h - 2) if h > 1 else np.zeros_like(y)
    fx, fy = x - x0, y - y0
    x0 = x0.astype(np.int64) % w
    x1 = (x0 + 1) % w
    y0 = y0.astype(np.int64)
    y1 = np.minimum(y0 + 1, h - 1)
    idx = np.stack([y0 * w + x0, y0 * w + x1, y1 * w + x0, y1 * w + x1], axis=1)
    wt = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], axis=1)
    return idx, wt


def sample_bilinear(env, d):
    """Bilinear lookup of an environment map at unit directions.

    Parameters
    ----------
    env : (H, 2H, 3) float32, scene-linear, world frame.
    d : (..., 3) float, unit directions, world frame.

    Returns
    -------
    (..., 3) float32 radiance.
    """
    env = check_envmap(env)
    h, w = env.shape[:2]
    u, v = direction_to_uv(d)
    x = u * w - 0.5
    y = np.clip(v * h - 0.5, 0.0, h - 1.0)
    x0 = np.floor(x)
    y0 = np.minimum(np.floor(y), h - 2) if h > 1 else np.zeros_like(y)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    x0 = x0.astype(np.int64) % w
    x1 = (x0 + 1) % w
    y0 = y0.astype(np.int64)
    y1 = np.minimum(y0 + 1, h - 1)
    top = env[y0, x0] * (1 - fx) + env[y0, x1] * fx
    bot = env[y1, x0] * (1 - fx) + env[y1, x1] * fx
    return (top * (1 - fy) + bot * fy).astype(np.float32)
