"""The one local frame of a normal, shared by precompute and the lighting grid.

Convention
----------
``frame(n)`` returns R (..., 3, 3) whose rows are the tangent t, bitangent b and the normal n,
so ``R @ d_world`` is a direction in the local frame (z along n) and ``R.T @ d_local`` takes it
back. The construction is Frisvad's (2012) in the form of Duff et al. (2017) without the sign
switch: smooth over the whole sphere except at n = -Z, where every tangent field must fail
(hairy-ball theorem). Close to -Z it twists fast: relative to parallel transport, the tangent
turns by tan(theta / 2) radians per radian moved around the pole (theta from +Z), 1 at the
equator and without bound towards -Z. Interpolating per-normal data between normals whose
frames twist apart is wrong by that twist.

*Charts* (``charts=2``, the default): normals with z >= 0 use that frame; normals with z < 0
use its mirror ``frame1(S n) S`` with S = diag(1, -1, -1) (the half turn about x), smooth
everywhere except at +Z. Each chart then stays within a twist rate of about 1 on its own
hemisphere and a little beyond, and the frame is discontinuous only across the equator,
where :func:`chart` switches: the lighting grid keeps lighting of both charts for the normals
near it, so a vertex never interpolates across the switch. ``charts=1`` is the single frame
(the paper's scheme), singular at -Z.
"""

import numpy as np

from ar_relight.core.errors import ParameterError
from ar_relight.core.validate import check_array, is_integer

CHARTS = 2
SINGULAR_COS = 1.0 - 1e-7  # beyond this, -n.z rounds the construction's 1/(1 + z) away
_S = np.array([1.0, -1.0, -1.0])


def check_charts(charts, what="charts"):
    if not is_integer(charts) or charts not in (1, 2):
        raise ParameterError(what, f"must be 1 (one frame, singular at -Z) or 2 (two charts), "
                                   f"got {charts!r}")
    return int(charts)


def chart(n, charts=CHARTS):
    """Chart index of unit normals (..., 3): 0 (the frame singular at -Z) or 1 (its mirror,
    for z < 0 when ``charts == 2``); (...) int8."""
    n = np.asarray(n)
    if check_charts(charts) == 1:
        return np.zeros(n.shape[:-1], np.int8)
    return (n[..., 2] < 0).astype(np.int8)


def _frisvad(n):
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    singular = z < -SINGULAR_COS
    a = 1.0 / np.where(singular, 1.0, 1.0 + z)
    b = -x * y * a
    t = np.stack([1 - x * x * a, b, -x], axis=-1)
    bt = np.stack([b, 1 - y * y * a, -y], axis=-1)
    if np.any(singular):  # the pole: the -Z frame's tangent, made orthogonal to n
        ns = n[singular]
        ts = np.array([0.0, -1.0, 0.0]) - ns[:, 1:2] * -ns
        ts /= np.linalg.norm(ts, axis=-1, keepdims=True)
        t[singular] = ts
        bt[singular] = np.cross(ns, ts)
    return np.stack([t, bt, n], axis=-2)


def chart_frame(n, c):
    """The frame of chart c (0 or 1) at unit normals n (..., 3), on either hemisphere (the
    lighting grid needs a chart's frames a little beyond its own half)."""
    n = np.asarray(n, np.float64)
    check_array("n", n, (*n.shape[:-1], 3))
    # Mirror chart: rows of frame1(S n) S are S applied to frame1's rows (S is symmetric).
    return _frisvad(n) if c == 0 else _frisvad(n * _S) * _S


def frame(n, charts=CHARTS):
    """Local frames of unit normals n (..., 3) → (..., 3, 3) float64 rows (t, b, n), each in
    the chart :func:`chart` gives it."""
    n = np.asarray(n, np.float64)
    check_array("n", n, (*n.shape[:-1], 3))
    lower = chart(n, charts).astype(bool)
    if not lower.any():
        return _frisvad(n)
    return np.where(lower[..., None, None], chart_frame(n, 1), _frisvad(n))
