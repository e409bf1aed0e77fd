"""Interreflected light: the precomputed bounce maps (``prt.bounce``) applied to direct radiance.

Convention
----------
``direct`` L0 (V, 3) float32 is what a relighter's ``shade`` returns (albedo / pi times the
shadowed direct irradiance). With the maps' N cosine rays per vertex (all diffuse):

    L1 = albedo * (obj @ L0 + plane @ Lt + far * Lfar - env @ Lmap)
    L(k+1) = albedo * (obj @ Lk),   total = L0 + L1 + ... + L(bounces)

``Lt`` (M, 3) is the table's outgoing radiance at the plane vertices, ``rho_t / pi * E_up *
r`` (``rho_t`` the table albedo, ``E_up`` (3,) the unshadowed irradiance on an up-facing
table point from the map, sources included, :meth:`Interreflection.table_irradiance`;
``r`` the shadow ratio); ``Lfar`` the same unshadowed with the mean albedo (table hits beyond
the plane grid); ``Lmap`` the map's radiance at ``prt.bounce.ENV_HEIGHT`` rows, which the
direct transfer let those rays see and the table replaces. While the table's albedo is not
known (None), no table term is taken: the map's lower hemisphere stands in for the table,
as in the direct transfer. The total is clipped at 0 (a negative value is the map-table
difference of two quadratures). The object's light onto the table enters the shadow ratio:
``r' = r + Y(onto_plane @ total) / Y(E_up)``, clipped to [0, ``RATIO_CAP``] (a table point
next to a bright object receives more than the room alone gives it). ``bounces`` 0 returns
its inputs themselves: today's numbers bit for bit.

:func:`reference_bounce` is a pure-NumPy per-ray reference of the same sums (tiny meshes).
"""

import numpy as np

from ar_relight.core.equirect import REC709_LUMINANCE, pixel_directions, pixel_solid_angles
from ar_relight.core.errors import ParameterError
from ar_relight.core.params import Param
from ar_relight.core.validate import check_array
from ar_relight.lighting.grid import ENV_HEIGHT as GRID_ENV_HEIGHT
from ar_relight.lighting.grid import resample_env
from ar_relight.lighting.prepare import PreparedMap, as_prepared, blas_on_caller
from ar_relight.lighting.sources import SOURCES
from ar_relight.prt.bounce import ENV_HEIGHT, PlaneGrid, cosine_pattern, env_pixels, ray_directions
from ar_relight.prt.visibility import origin_offset

# 4: against the path-traced truth (all bounces) one bounce leaves the knot ~2.3 % dark and
# two ~1 %; a cup (albedo 0.8, concave) needs more: with every other piece true it is 21 %
# dark without the bounce, ~5 % with two and 0.3 % with five. Each bounce past the first
# costs ~3.5 ms per published version (one product with the object map).
# The coarse version of a change (the one shown first) gets one: most of the light (the knot
# -2.3 % against -0.6 % with four), at a third of the cost.
COARSE_BOUNCES = 1
BOUNCES = Param("bounces", 4, "bounces of interreflected light (object-object and "
                "table-object; 0: direct light only)", lo=0, hi=8, metavar="N")
# Near a bright object the table receives more than the room alone gives it: its ratio may
# exceed 1, up to this.
RATIO_CAP = 1.5
_Y = np.asarray(REC709_LUMINANCE, np.float64)


def check_table_albedo(value, n_plane=None, what="table_albedo"):
    """A table albedo: None (estimated from the frames), a number or (3,) RGB, or (M, 3) per
    plane vertex, every value in (0, 1]; returned as float32 (3,) or (M, 3), or None."""
    if value is None:
        return None
    try:
        a = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise ParameterError(what, f"expected numbers, got {value!r}") from None
    if a.ndim == 0:
        a = np.repeat(a, 3)
    per_vertex = a.ndim == 2 and a.shape[1] == 3 and (n_plane is None or a.shape[0] == n_plane)
    if a.shape != (3,) and not per_vertex:
        raise ParameterError(what, f"expected a number, R,G,B or one RGB per plane vertex "
                                   f"({n_plane}), got shape {a.shape}")
    if not np.all(np.isfinite(a)) or a.min() <= 0 or a.max() > 1:
        raise ParameterError(what, f"every value must lie in (0, 1], got "
                                   f"{np.round(a.ravel()[:6], 4).tolist()}")
    return a.astype(np.float32)


def parse_table_albedo(text, flag="--table-albedo"):
    """``auto`` (None: estimated from the frames), ``V`` or ``R,G,B`` as a table albedo
    (checked by :func:`check_table_albedo`, naming ``flag``)."""
    if text is None or str(text).strip().lower() == "auto":
        return None
    try:
        parts = [float(v) for v in str(text).split(",")]
    except ValueError:
        raise ParameterError(flag, f"expected auto, V or R,G,B in (0, 1], got {text!r}") \
            from None
    if len(parts) not in (1, 3):
        raise ParameterError(flag, f"expected auto, V or R,G,B in (0, 1], got {text!r}")
    return check_table_albedo(parts[0] if len(parts) == 1 else parts, what=flag)


def _product(m, x):
    """``m @ x`` for x (n, 3) float32: three products of contiguous columns (measured faster
    than SciPy's multi-vector product of the row-major array, 10.6 against 15.7 ms for the
    torus knot's object map)."""
    xt = np.ascontiguousarray(np.asarray(x, np.float32).T)
    return np.stack([m @ xt[c] for c in range(3)], axis=1)


def _upper_weights(h):
    """(h * 2h,) float64 solid angle x cos(theta) of the upper hemisphere's pixels."""
    cos = pixel_directions(h)[..., 2]
    return (pixel_solid_angles(h) * np.clip(cos, 0.0, None)).ravel()


class Interreflection:
    """Applies :class:`ar_relight.prt.bounce.BounceMaps` to direct radiance.

    Parameters
    ----------
    maps : BounceMaps of the placed mesh. albedo : (V, 3) float32 the mesh's albedo.
    bounces : :data:`BOUNCES`.
    plane : the support plane the maps were made with (a
        :class:`~ar_relight.prt.plane.SupportPlane` or its (M, 3) vertices), or None.
    table_albedo : see :func:`check_table_albedo`, the default of :meth:`apply` (None:
        unknown until :meth:`set_table_albedo`).
    """

    def __init__(self, maps, albedo, bounces=BOUNCES.default, plane=None, table_albedo=None):
        self.maps = maps
        v = maps.obj.shape[0]
        self.albedo = check_array("albedo", np.asarray(albedo, np.float32), (v, 3))
        self.bounces = BOUNCES.check(bounces)
        self.n_plane = maps.plane.shape[1] if maps.plane is not None else 0
        pv = getattr(plane, "vertices", plane)
        self.plane_vertices = None if pv is None else check_array(
            "plane vertices", np.asarray(pv, np.float32), (self.n_plane, 3))
        self.table_albedo = check_table_albedo(table_albedo, self.n_plane)
        self.listeners = []  # called with each table albedo found (set_table_albedo)
        self._terms = None  # (prepared, E_up, Lmap) of the last map
        self._gather = None  # (prepared, ratio, albedo, gathered (V, 3)) of the last call

    def set_table_albedo(self, rho):
        """Use ``rho`` (see :func:`check_table_albedo`) from now on; tell the listeners."""
        self.table_albedo = check_table_albedo(rho, self.n_plane)
        for fn in list(self.listeners):
            fn(self.table_albedo)

    def _map_terms(self, prepared):
        """(E_up (3,), Lmap (P, 3)) float64 of a map, unscaled; the last one's reused."""
        if self._terms is not None and self._terms[0] is prepared:
            return self._terms[1:]
        prep = prepared if isinstance(prepared, PreparedMap) else as_prepared(
            prepared, GRID_ENV_HEIGHT.default, SOURCES.default)
        h = prep.env_height
        small = prep.small.astype(np.float64)
        cos_s = np.clip(prep.source_dirs[:, 2].astype(np.float64), 0.0, None)
        e_up = _upper_weights(h) @ small + (prep.source_power * cos_s[:, None]).sum(0)
        hb = self.maps.env_height
        with blas_on_caller():
            lmap = resample_env(prep.small.reshape(h, 2 * h, 3), hb, checked=True).astype(
                np.float64)
        if len(prep.source_dirs):  # each source back into its pixel, as radiance
            pix = env_pixels(prep.source_dirs.astype(np.float64), hb)
            omega = pixel_solid_angles(hb).ravel()[pix]
            np.add.at(lmap, pix, prep.source_power / omega[:, None])
        e_up, lmap = e_up / prep.scale, lmap / prep.scale
        self._terms = (prepared, e_up, lmap)
        return e_up, lmap

    def table_irradiance(self, prepared):
        """(3,) float64 unshadowed irradiance on an up-facing table point from a map or a
        :class:`~ar_relight.lighting.prepare.PreparedMap` (rest + sources), unscaled."""
        return self._map_terms(prepared)[0].copy()

    def _gathered(self, prepared, ratio, rho):
        """(V, 3) float32: the part of L1 / albedo that is not the object (table minus map),
        cached for the versions of one rebuild."""
        m = self.maps
        last = self._gather
        if last is not None and last[0] is prepared and last[1] is ratio and last[2] is rho:
            return last[3]
        e_up, lmap = self._map_terms(prepared)
        rho_m = np.broadcast_to(np.asarray(rho, np.float64), (self.n_plane, 3))
        r = np.ones(self.n_plane) if ratio is None else np.asarray(ratio, np.float64)
        lt = (rho_m * (e_up / np.pi) * r[:, None]).astype(np.float32)
        lfar = (rho_m.mean(axis=0) * e_up / np.pi).astype(np.float32)
        # float32 operands: a float64 one would make SciPy copy the matrix to float64.
        g = _product(m.plane, lt) + m.far[:, None] * lfar - _product(m.env, lmap)
        self._gather = (prepared, ratio, rho, g)
        return g

    def apply(self, direct, prepared, ratio=None, table_albedo=None, bounces=None):
        """(radiance (V, 3) float32, ratio' (M,) float32 or None) for ``direct`` (V, 3) under
        the map ``prepared`` (raw or a PreparedMap, the one ``direct`` was shaded from) and
        the shadow ratio ``ratio`` (M,) of the plane vertices (None: no shadow drawn).
        ``table_albedo`` overrides this object's (see :func:`check_table_albedo`); ``bounces``
        (at most this object's) applies fewer, e.g. for a coarse version."""
        n = self.bounces if bounces is None else min(BOUNCES.check(bounces), self.bounces)
        if n == 0:
            return direct, ratio
        m = self.maps
        direct = check_array("direct", direct, (m.obj.shape[0], 3))
        rho = self.table_albedo if table_albedo is None else check_table_albedo(
            table_albedo, self.n_plane)
        kd = self.albedo
        lk = _product(m.obj, direct)  # float32: the term is ~10 % of the radiance
        if m.plane is not None and rho is not None:
            lk += self._gathered(prepared, ratio, rho)
        lk = kd * lk
        total = direct + lk
        for _ in range(n - 1):
            lk = kd * _product(m.obj, lk)
            total += lk
        np.clip(total, 0.0, None, out=total)
        total = total.astype(np.float32, copy=False)
        if ratio is None or m.onto_plane is None:
            return total, ratio
        e_up = self._map_terms(prepared)[0]
        y_up = float(e_up @ _Y)
        if y_up <= 0:
            return total, ratio
        extra = (m.onto_plane @ (total @ _Y.astype(np.float32))) / np.float32(y_up)
        return total, np.clip(ratio + extra, 0.0, RATIO_CAP).astype(np.float32)


def reference_bounce(vertices, faces, normals, plane_vertices, rays):
    """Dense (obj (V, V), plane (V, M) or None, far (V,), env (V, P) or None, onto (M, V) or
    None) float64 of the same rays and weights as :func:`ar_relight.prt.bounce.compute_maps`,
    traced one ray at a time in NumPy (Moller-Trumbore over every triangle, the plane analytically):
    tiny meshes only."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    nrm = np.asarray(normals, np.float64)
    pattern = cosine_pattern(rays)
    pts = [np.asarray(vertices, np.float32)]
    grid = None
    if plane_vertices is not None:
        grid = PlaneGrid.of(plane_vertices)
        pts.append(np.asarray(plane_vertices, np.float32))
    offset = origin_offset(np.concatenate(pts))
    tri = v[f]

    def first_hit(o, d):
        best = (np.inf, -1, 0.0, 0.0)
        for k in range(len(tri)):
            e1, e2 = tri[k, 1] - tri[k, 0], tri[k, 2] - tri[k, 0]
            p = np.cross(d, e2)
            det = p @ e1
            if abs(det) < 1e-15:
                continue
            s = o - tri[k, 0]
            u = (s @ p) / det
            q = np.cross(s, e1)
            w = (d @ q) / det
            t = (e2 @ q) / det
            if u >= 0 and w >= 0 and u + w <= 1 and 0 < t < best[0]:
                best = (t, k, u, w)
        return best

    nv, n = len(v), len(pattern)
    obj, far = np.zeros((nv, nv)), np.zeros(nv)
    nm = 0 if grid is None else grid.n ** 2
    plane = np.zeros((nv, nm)) if grid is not None else None
    env = np.zeros((nv, 2 * ENV_HEIGHT ** 2)) if grid is not None else None
    dirs = ray_directions(nrm, np.arange(nv), pattern).reshape(nv, n, 3)
    for i in range(nv):
        o = v[i] + offset * nrm[i]
        o = np.asarray(o.astype(np.float32), np.float64)  # as the rays cross into Embree
        for d in dirs[i]:
            t, k, a, b = first_hit(o, d)
            tp = max(-o[2] / d[2], 0.0) if (grid is not None and d[2] < 0) else np.inf
            if k >= 0 and t <= tp:
                obj[i, f[k, np.argmax([1 - a - b, a, b])]] += 1.0 / n
            elif np.isfinite(tp):
                q = o + tp * d
                inside, idx, w = grid.bilinear(q[None, :2])
                if inside[0]:
                    plane[i, idx[0]] += w[0] / n
                else:
                    far[i] += 1.0 / n
                env[i, env_pixels(d[None])[0]] += 1.0 / n
    onto = None
    if grid is not None:
        pv = np.asarray(plane_vertices, np.float64)
        up = np.tile([[0.0, 0.0, 1.0]], (nm, 1))
        pd = ray_directions(up, np.arange(nm), pattern).reshape(nm, n, 3)
        onto = np.zeros((nm, nv))
        for i in range(nm):
            o = np.asarray((pv[i] + offset * up[i]).astype(np.float32), np.float64)
            for d in pd[i]:
                t, k, a, b = first_hit(o, d)
                if k >= 0:
                    onto[i, f[k, np.argmax([1 - a - b, a, b])]] += np.pi / n
    return obj, plane, far, env, onto
