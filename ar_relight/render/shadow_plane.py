"""The renderer's shadow plane: a mesh on the table whose per-vertex ratio multiplies the
frame, drawn only over the triangles that darken by more than the camera can show, at
1/``PLANE_STEP`` of the canvas's resolution."""

from ar_relight.core.errors import InputError
from ar_relight.render.calls import float_array as _float_array
from ar_relight.render.calls import gl_method as _gl
from ar_relight.render.calls import mesh_arrays
from ar_relight.render.gl_objects import Target

# Shadow ratios within this of 1 count as no shadow where the camera is not known: a 0.1 %
# change of linear radiance is an eighth of the smallest step between 8-bit levels of an
# sRGB-like camera above level 128 (0.8 %), and less relative to the larger steps below. A
# renderer for a known camera takes its CameraRadiometry.unchanged_darkening instead.
SHADOW_EPS = 1e-3
# The shadow plane is drawn at 1/PLANE_STEP of the canvas's resolution and read bilinearly
# through the lens warp: its ratio is linear across each triangle (bilinear reading gives a
# linear function back exactly), so only the bends at its triangles' edges are smoothed, by
# under a pixel's share of the change of slope there (DECISIONS.md).
PLANE_STEP = 2


def _dark_box(vertices, faces, ratio, eps):
    """(lo, hi) world box of the triangles with a corner whose shadow ratio is under
    1 − ``eps``, or None: the rest of the plane multiplies the frame by 1 within ``eps``, so
    it is neither drawn, read nor warped."""
    dark = (ratio < 1.0 - eps)[faces].any(axis=1)
    if not dark.any():
        return None
    v = vertices[faces[dark].ravel()]
    return v.min(axis=0), v.max(axis=0)


class ShadowPlaneMethods:
    """The renderer's shadow-plane methods. The host holds ``_ctx``, ``_targets`` (its
    passes' targets by name), ``_geoms``, ``distorter``, ``shadow_eps`` and
    ``_set_geometry``."""

    @_gl
    def set_shadow_plane(self, vertices, faces, ratio):
        """Set the shadow plane: a mesh on the table (world z = 0) and its per-vertex ratio.

        Parameters
        ----------
        vertices : (M, 3) array_like
            World frame, metres.
        faces : (F, 3) int array_like
        ratio : (M,) array_like
            Shadow ratio (shadowed / unshadowed irradiance of the table), interpolated across
            triangles; the frame is multiplied by it where the plane is seen.
        """
        vertices, faces = mesh_arrays(vertices, faces)
        ratio = _float_array("ratio", ratio, (len(vertices),))
        if "plane" not in self._targets:
            # No multisampling: the ratio is smooth inside and 1 at the plane's rim, so there
            # is no edge to antialias (the object's own edges come from its pass).
            cw, ch = self.distorter.canvas_size
            self._targets["plane"] = Target(self._ctx, (-(-cw // PLANE_STEP),
                                                        -(-ch // PLANE_STEP)), 1, 0,
                                            step=PLANE_STEP)
        self._set_geometry("plane", vertices, faces, ratio[:, None], "in_ratio", False)
        self._plane = (vertices, faces)
        self._shadow_bounds(ratio)

    @_gl
    def update_shadow_ratio(self, ratio):
        """Replace the shadow plane's per-vertex ratio, (M,)."""
        g = self._geoms.get("plane")
        if g is None:
            raise InputError("ratio", "set_shadow_plane() first")
        ratio = _float_array("ratio", ratio, (g.n,))
        g.write_attr(ratio)
        self._shadow_bounds(ratio)

    def _shadow_bounds(self, ratio):
        """Bound the plane pass by the triangles that darken anything (see
        :func:`_dark_box`); with ``roi=False`` the whole plane is drawn (the reference the
        bound is tested against)."""
        g = self._geoms["plane"]
        box = _dark_box(*self._plane, ratio, self.shadow_eps)
        g.empty = box is None
        if box is not None:
            g.lo, g.hi = box

    @_gl
    def clear_shadow_plane(self):
        """Remove the shadow plane (:meth:`render` then returns ``shadow=None``)."""
        g = self._geoms.pop("plane", None)
        if g is not None:
            g.release()
