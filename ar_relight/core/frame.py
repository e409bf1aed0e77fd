"""The one local frame of a normal, shared by precompute and the lighting grid.

Convention
----------
``frame(n)`` returns R (..., 3, 3) whose rows are the tangent t, bitangent b and the normal n,
so ``R @ d_world`` is a direction in the local frame (z along n) and ``R.T @ d_local`` takes it
back. The construction is Frisvad's (2012) in the form of Duff et al. (2017) without the sign
switch: smooth over the whole sphere except at n = -Z, where every tangent field must fail
(hairy-ball theorem). Normals within ``SINGULAR_COS`` of -Z use a fixed frame; close to -Z the
frame turns quickly with n, so interpolating per-normal data there is wrong and the lighting
stage treats that cap explicitly.
"""

import numpy as np

from ar_relight.core.validate import check_array

SINGULAR_COS = 1.0 - 1e-7  # beyond this, -n.z rounds the construction's 1/(1 + z) away


def frame(n):
    """Local frames of unit normals n (..., 3) → (..., 3, 3) float64 rows (t, b, n)."""
    n = np.asarray(n, np.float64)
    check_array("n", n, (*n.shape[:-1], 3))
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    singular = z < -SINGULAR_COS
    a = 1.0 / np.where(singular, 1.0, 1.0 + z)
    b = -x * y * a
    t = np.stack([1 - x * x * a, b, -x], axis=-1)
    bt = np.stack([b, 1 - y * y * a, -y], axis=-1)
    if np.any(singular):  # the cap: the -Z frame's tangent, made orthogonal to n
        ns = n[singular]
        ts = np.array([0.0, -1.0, 0.0]) - ns[:, 1:2] * -ns
        ts /= np.linalg.norm(ts, axis=-1, keepdims=True)
        t[singular] = ts
        bt[singular] = np.cross(ns, ts)
    return np.stack([t, bt, n], axis=-2)
