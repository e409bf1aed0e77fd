"""The exact direct light on a sphere under a map, by glTF 2.0's metallic-roughness BRDF
itself: the truth of a glossy glTF material by the file's own definition, where Mitsuba's
principled BSDF (``world.mitsuba_render``) is a different model (its lobes added, where glTF
mixes its diffuse and specular by the Fresnel term; Disney's diffuse, a separable Smith term).

Nothing here is shared with the project's renderer: the BRDF is written from the
specification's appendix B (B.3.5, "implementation"), the integral is a sum over every pixel
of the map.

Convention
----------
A sphere (centre (3,) metres, world frame; radius metres) seen through a pinhole camera (``K``
(3, 3), ``T_cam_world`` (4, 4), OpenCV pixel centres at integers) with nothing else in the
scene. Each pixel is the mean of ``sub`` × ``sub`` rays through the centres of its equal
parts (a box filter); a ray that misses adds nothing, and the share that hit is the pixel's
coverage. At a hit with normal n, seen along v (towards the eye):

    L(v) = Σ_j L_j Ω_j f(v, l_j) (n·l_j)+

over the map's pixels j (their centre directions l_j, solid angles Ω_j:
:mod:`ar_relight.core.equirect`): the sphere is convex, so nothing of it shadows itself but
its horizon (n·l > 0), and there is no interreflection. With α = roughness², h the half
vector, F = F0 + (1 − F0)(1 − v·h)⁵, F0 = mix(0.04, base, metallic), c_diff = base (1 −
metallic):

    f = (1 − F) c_diff / π + F D V,  D = α² / (π ((n·h)² (α² − 1) + 1)²),
    V = 0.5 / ((n·l) √((n·v)² (1 − α²) + α²) + (n·v) √((n·l)² (1 − α²) + α²)).

:func:`shade_reference` is :func:`shade_kernel` in NumPy.
"""

import numpy as np

from ar_relight.core.camera import pixel_rays
from ar_relight.core.equirect import check_envmap, pixel_directions, pixel_solid_angles
from ar_relight.core.errors import ParameterError
from ar_relight.core.numba_cache import numba
from ar_relight.core.validate import check_array

nb = numba()  # before any decorator: the cache locator is chosen when a kernel is made

F0_DIELECTRIC = 0.04  # the specification's dielectric: IOR 1.5


def _material(base, metallic, roughness):
    base = np.asarray(check_array("base", base, (3,), finite=True), np.float64)
    for name, x in (("metallic", metallic), ("roughness", roughness)):
        if not 0.0 <= float(x) <= 1.0:
            raise ParameterError(name, f"must be in [0, 1], got {x}")
    return base, float(metallic), max(float(roughness) ** 2, 1e-4)


@nb.njit(nogil=True, parallel=True, cache=True)
def shade_kernel(normals, views, dirs, power, base, metallic, alpha, out):
    """``out`` (M, 3) float64: the sum of the module's convention at M hits (normals, views
    (M, 3) float64 unit, world frame) over J map pixels (dirs (J, 3) float64 unit, power (J,
    3) float64 radiance × sr); base (3,) float64, metallic, alpha floats."""
    a2 = alpha * alpha
    f0 = np.empty(3)
    cd = np.empty(3)
    for c in range(3):
        f0[c] = F0_DIELECTRIC + (base[c] - F0_DIELECTRIC) * metallic
        cd[c] = base[c] * (1.0 - metallic) / np.pi
    for m in nb.prange(normals.shape[0]):
        nx, ny, nz = normals[m, 0], normals[m, 1], normals[m, 2]
        vx, vy, vz = views[m, 0], views[m, 1], views[m, 2]
        nv = nx * vx + ny * vy + nz * vz
        s0 = s1 = s2 = 0.0
        if nv > 0.0:
            gv = np.sqrt(nv * nv * (1.0 - a2) + a2)
            for j in range(dirs.shape[0]):
                lx, ly, lz = dirs[j, 0], dirs[j, 1], dirs[j, 2]
                nl = nx * lx + ny * ly + nz * lz
                if nl <= 0.0:
                    continue
                hx, hy, hz = lx + vx, ly + vy, lz + vz
                hn = np.sqrt(hx * hx + hy * hy + hz * hz)
                if hn <= 0.0:
                    continue
                nh = max((nx * hx + ny * hy + nz * hz) / hn, 0.0)
                vh = max((vx * hx + vy * hy + vz * hz) / hn, 0.0)
                dd = nh * nh * (a2 - 1.0) + 1.0
                d = a2 / (np.pi * dd * dd)
                vis = 0.5 / (nl * gv + nv * np.sqrt(nl * nl * (1.0 - a2) + a2))
                w = 1.0 - vh
                w5 = w * w * w * w * w
                dv = d * vis
                f = f0[0] + (1.0 - f0[0]) * w5
                s0 += power[j, 0] * nl * ((1.0 - f) * cd[0] + f * dv)
                f = f0[1] + (1.0 - f0[1]) * w5
                s1 += power[j, 1] * nl * ((1.0 - f) * cd[1] + f * dv)
                f = f0[2] + (1.0 - f0[2]) * w5
                s2 += power[j, 2] * nl * ((1.0 - f) * cd[2] + f * dv)
        out[m, 0], out[m, 1], out[m, 2] = s0, s1, s2


def shade_reference(normals, views, dirs, power, base, metallic, alpha):
    """:func:`shade_kernel` in NumPy (float64), the same arguments; returns (M, 3)."""
    n, v, l_ = (np.asarray(a, np.float64) for a in (normals, views, dirs))
    a2 = alpha * alpha
    nl = n @ l_.T  # (M, J)
    nv = np.sum(n * v, axis=1)[:, None]
    h = l_[None] + v[:, None]
    h /= np.linalg.norm(h, axis=2, keepdims=True)
    nh = np.maximum(np.einsum("mk,mjk->mj", n, h), 0.0)
    vh = np.maximum(np.einsum("mk,mjk->mj", v, h), 0.0)
    d = a2 / (np.pi * (nh * nh * (a2 - 1.0) + 1.0) ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        vis = 0.5 / (nl * np.sqrt(nv * nv * (1 - a2) + a2)
                     + nv * np.sqrt(np.maximum(nl, 0) ** 2 * (1 - a2) + a2))
    f0 = F0_DIELECTRIC + (np.asarray(base, np.float64) - F0_DIELECTRIC) * metallic
    f = f0 + (1.0 - f0) * ((1.0 - vh) ** 5)[..., None]  # (M, J, 3)
    brdf = (1.0 - f) * np.asarray(base) * (1.0 - metallic) / np.pi + f * (d * vis)[..., None]
    lit = (nl > 0) & (nv > 0)
    return np.einsum("mj,mjc->mc", np.where(lit, nl, 0.0),
                     np.where(lit[..., None], brdf, 0.0) * np.asarray(power)[None])


def sphere_image(env, centre, radius, K, T_cam_world, size, base, metallic, roughness,
                 box=None, sub=3):
    """(radiance (H, W, 3) float32, coverage (H, W) float32) of the sphere alone under
    ``env`` (h, 2h, 3) float32, world frame, by the module's convention; ``size`` (W, H)
    pixels; ``box`` (x0, y0, x1, y1): only those pixels (the rest zero); ``sub``: rays per
    pixel along each axis."""
    env = check_envmap(env)
    base, metallic, alpha = _material(base, metallic, roughness)
    if int(sub) < 1:
        raise ParameterError("sub", f"must be at least 1, got {sub}")
    w, h = size
    x0, y0, x1, y1 = (0, 0, w, h) if box is None else box
    s = int(sub)
    rays = pixel_rays(K, np.zeros(5), w, h, s)[y0 * s:y1 * s, x0 * s:x1 * s]
    T = np.linalg.inv(np.asarray(T_cam_world, np.float64))
    eye = T[:3, 3]
    d = rays.reshape(-1, 3) @ T[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = eye - np.asarray(centre, np.float64)
    b = d @ o
    disc = b * b - (o @ o - float(radius) ** 2)
    hit = disc > 0
    t = -b[hit] - np.sqrt(disc[hit])
    p = o + t[:, None] * d[hit]
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    dirs = pixel_directions(env.shape[0]).reshape(-1, 3).astype(np.float64)
    power = (env.astype(np.float64) * pixel_solid_angles(env.shape[0])[..., None]).reshape(-1, 3)
    keep = np.any(power > 0, axis=1)
    rad = np.zeros((len(d), 3))
    out = np.zeros((int(hit.sum()), 3))
    shade_kernel(np.ascontiguousarray(n), np.ascontiguousarray(-d[hit]),
                 np.ascontiguousarray(dirs[keep]), np.ascontiguousarray(power[keep]), base,
                 metallic, alpha, out)
    rad[hit] = out
    bh, bw = y1 - y0, x1 - x0
    img = np.zeros((h, w, 3), np.float32)
    cov = np.zeros((h, w), np.float32)
    img[y0:y1, x0:x1] = rad.reshape(bh, s, bw, s, 3).mean(axis=(1, 3))
    cov[y0:y1, x0:x1] = hit.reshape(bh, s, bw, s).mean(axis=(1, 3))
    return img, cov
