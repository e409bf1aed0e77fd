"""Offscreen OpenGL renderer of the relit object and its shadow plane, in the real lens.

Each frame: draw the object (per-vertex scene-linear radiance) and, in a separate pass, the
shadow plane (per-vertex shadow ratio) into multisampled float targets laid out as the pinhole
canvas of :class:`~ar_relight.render.distortion.OverlayDistorter`; resolve the samples; read
back only the rectangle the geometry can cover; warp that onto the distorted camera frame.

Convention
----------
Inputs and outputs follow the project's conventions (OpenCV camera frame, ``T_cam_world``,
pixel centres at integers, images with row 0 at the top, world Z up out of the table).
OpenGL's conventions stay inside this module, its GL programs and objects
(:mod:`~ar_relight.render.shaders`, :mod:`~ar_relight.render.gl_objects`) and
:mod:`ar_relight.render.projection`: the canvas is drawn in OpenGL's orientation (window row 0
at the bottom, front faces counter-clockwise there, as for the world) and its rows are
flipped once, on reading.

*Decision — sub-window rendering.* The canvas rectangle that the projected bounding box of a
mesh can cover is drawn at the origin of the targets with a projection whose principal point
is shifted by the rectangle's corner (a whole-pixel shift, so the sample grid is unchanged);
clearing, resolving (``glBlitFramebuffer`` into a target of about that size) and reading then
cost the object's area rather than the canvas's.

*Decision — shadow stored as darkening.* The shadow pass writes ``1 − ratio`` into a target
cleared to 0 and the output is ``1 − (resolved, warped darkening)``: identical to averaging
the ratio over samples with 1.0 where the plane is absent, but "no plane" then stays exactly
1.0 through the bilinear warp (a weighted sum of zeros is zero; one of ones need not be one).
"""

import itertools
import time
from dataclasses import dataclass

import numpy as np

from ar_relight.core.camera import camera_centre, resampled_intrinsics
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.params import Param
from ar_relight.core.validate import check_array, check_number
from ar_relight.render import shaders
from ar_relight.render.calls import float_array as _float_array
from ar_relight.render.calls import gl_method as _gl
from ar_relight.render.calls import mesh_arrays
from ar_relight.render.context import ImageDrawer, close_window, open_context
from ar_relight.render.distortion import OverlayDistorter
from ar_relight.render.gl_objects import Geometry, Target
from ar_relight.render.materials import MaterialMethods
from ar_relight.render.projection import _projection64, _view64
from ar_relight.render.shadow_plane import SHADOW_EPS, ShadowPlaneMethods


def _sample_count(n, what):
    if n not in SAMPLE_COUNTS:
        raise ParameterError(what, f"must be one of {', '.join(map(str, SAMPLE_COUNTS))}, "
                                   f"got {n!r}")
    return n


# Sample counts drawn as a grid of whole pixels, this many per canvas pixel and axis, and
# box-filtered (on the GPU), instead of GL multisampling. A rasteriser such as Mesa's
# llvmpipe pays much per triangle with multisampling: the knot's 40k triangles at 640x480
# took 13.1 ms on a 3x3 grid against 19.0 ms with 4x MSAA, its edges nearer a 64-sample
# reference from every side tried; but the grid shades 9 fragments a pixel, so with the
# object large in view (1280x720) 4x MSAA is the cheaper (DECISIONS.md).
SUPERSAMPLE_GRID = {9: 3}
# The sample counts every GL 4.x driver offers for float targets (0: no multisampling),
# and the grid's.
SAMPLE_COUNTS = (0, 1, 2, 4, 8, *SUPERSAMPLE_GRID)
# 4x MSAA by default: without it the replay's object error against truth rose from 15.5 % to
# 17.0 % relative RMS; 0 cuts live glass-to-glass p95 from 59 to 36 ms (BENCHMARKS.md).
SAMPLES = Param("samples", 4, "samples per pixel for the object's edges (2, 4, 8: GL "
                "multisampling; 9: a 3x3 grid, faster on a software rasteriser while the "
                "object is small in view; 0: none, the low-latency setting)", lo=0,
                rule=_sample_count)



@dataclass
class RenderOutput:
    """One rendered frame, distorted to the camera, OpenCV orientation (row 0 at the top).

    Attributes
    ----------
    radiance : (height, width, 3) float32
        Scene-linear radiance premultiplied by coverage (``coverage · radiance``), unclamped.
    alpha : (height, width) float32
        Object coverage in [0, 1]; fractional on edges with MSAA.
    shadow : (height, width) float32 or None
        Shadow ratio (1.0 where there is no plane or the ratio is 1); None when no shadow
        plane is set.
    bbox : tuple of int or None
        (x0, y0, x1, y1), ends exclusive (``image[y0:y1, x0:x1]``): the box of pixels with
        alpha > 0 or shadow ≠ 1; None when there are none.
    timings_ms : dict
        ``'render'`` (clear, draw, resolve, waited for), ``'read'`` (read back and row flip),
        ``'distort'`` (warp and assembly of the outputs), milliseconds.
    object_bbox : tuple of int or None
        The same for the object alone (alpha > 0).
    """

    radiance: np.ndarray
    alpha: np.ndarray
    shadow: np.ndarray | None
    bbox: tuple | None
    timings_ms: dict
    object_bbox: tuple | None = None


def _nonzero_box(mask, x0, y0):
    """(x0, y0, x1, y1), ends exclusive, of a mask's True pixels offset by (x0, y0); or None."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return None
    return (x0 + int(cols[0]), y0 + int(rows[0]), x0 + int(cols[-1]) + 1, y0 + int(rows[-1]) + 1)


def _canvas_roi(lo, hi, T, distorter, near, far, bound=True):
    """Canvas box (x0, y0, x1, y1) that a mesh within the world box ``lo``..``hi`` (3,) can
    cover at pose T (4, 4), or None; the whole canvas where it crosses the near plane or
    ``bound`` is False."""
    corners = np.array(list(itertools.product(*zip(lo, hi, strict=True))), np.float64)
    cam = corners @ T[:3, :3].T + T[:3, 3]
    z = cam[:, 2]
    if z.max() < near or z.min() > far:  # wholly outside the depth range
        return None
    cw, ch = distorter.canvas_size
    if not bound or z.min() <= near:  # crosses the near plane: no bound
        return (0, 0, cw, ch)
    # In front of the camera the projected box lies in the hull of its projected corners.
    # MSAA samples sit within half a pixel of a pixel's centre: pad 0.5 and one more pixel.
    uv = cam @ distorter.canvas_K.T
    uv = uv[:, :2] / uv[:, 2:]
    x0 = max(int(np.floor(uv[:, 0].min() - 0.5)) - 1, 0)
    y0 = max(int(np.floor(uv[:, 1].min() - 0.5)) - 1, 0)
    x1 = min(int(np.ceil(uv[:, 0].max() + 0.5)) + 2, cw)
    y1 = min(int(np.ceil(uv[:, 1].max() + 0.5)) + 2, ch)
    return (x0, y0, x1, y1) if x0 < x1 and y0 < y1 else None


def _union_box(boxes):
    """The box (x0, y0, x1, y1) around every box of ``boxes`` that is not None, or None."""
    b = np.array([b for b in boxes if b is not None])
    if not len(b):
        return None
    return (int(b[:, 0].min()), int(b[:, 1].min()), int(b[:, 2].max()), int(b[:, 3].max()))


class Renderer(MaterialMethods, ShadowPlaneMethods):
    """Offscreen (EGL) moderngl renderer of an object and a shadow plane into a real lens.

    Parameters
    ----------
    width, height : int
        Camera frame size in pixels.
    K : (3, 3) array_like
        OpenCV intrinsics of the camera, pixels.
    dist : array_like or None
        OpenCV distortion coefficients; the overlay is rendered on a pinhole canvas and
        warped into this lens (see :class:`~ar_relight.render.distortion.OverlayDistorter`).
    samples : int
        Samples per pixel of the object's pass (:data:`SAMPLE_COUNTS`): 9 a 3x3 grid drawn
        at three times the resolution and box-filtered (:data:`SUPERSAMPLE_GRID`); 2, 4, 8
        GL multisampling; 0 or 1 one sample (binary coverage).
    near, far : float
        Clip distances along the optical axis, metres.
    window : bool
        Create the OpenGL context on a visible window (needs a display and the ``glfw``
        package; :meth:`show` draws an image there) instead of offscreen EGL. Rendering is
        offscreen either way.
    roi : bool, keyword-only
        Draw, resolve and read only the canvas rectangle each mesh's projected bounding box
        can cover (default); False always processes the whole canvas (for tests).
    shadow_eps : float, keyword-only
        Shadow ratios within this of 1 count as no shadow (the plane's triangles that darken
        by no more are not drawn): the camera's
        :attr:`~ar_relight.render.radiometry.CameraRadiometry.unchanged_darkening`, under
        which no 8-bit level changes; :data:`SHADOW_EPS` by default.
    debug : bool, keyword-only
        Check ``ctx.error`` after every :meth:`render` and raise ``RuntimeError`` on an error.

    Raises
    ------
    InputError
        For an impossible sample count, a context or window that cannot be created.
    """

    def __init__(self, width, height, K, dist, samples=SAMPLES.default, near=0.01, far=20.0,
                 window=False, *, roi=True, debug=False, shadow_eps=SHADOW_EPS):
        self.distorter = OverlayDistorter(K, dist, width, height)
        self.width, self.height = self.distorter.width, self.distorter.height
        _projection64(self.distorter.canvas_K, 1, 1, near, far)  # validates near and far
        self.near, self.far = float(near), float(far)
        self.roi, self.debug = bool(roi), bool(debug)
        self.shadow_eps = check_number(shadow_eps, "shadow_eps", 0.0, 1.0, hi_open=True)
        samples = SAMPLES.check(samples)
        self._ctx = None
        self._window = None
        self._geoms, self._targets, self._progs = {}, {}, {}
        self._specular = None
        import moderngl

        self._mgl = moderngl
        self._ctx, self._window = open_context(window, self.width, self.height, moderngl)
        self._images = ImageDrawer(self._ctx, moderngl)
        try:
            ctx = self._ctx
            if samples > ctx.max_samples and samples not in SUPERSAMPLE_GRID:
                raise InputError("samples", f"{samples} exceeds this OpenGL's maximum of "
                                            f"{ctx.max_samples}")
            self.samples = samples if samples > 1 else 0
            self.grid = SUPERSAMPLE_GRID.get(self.samples, 1)
            msaa = self.samples if self.grid == 1 else 0
            with ctx:  # released on leaving, for use from any thread (see _gl)
                self._progs = {
                    "mesh": ctx.program(vertex_shader=shaders.MESH_VS,
                                        fragment_shader=shaders.MESH_FS),
                    "plane": ctx.program(vertex_shader=shaders.PLANE_VS,
                                         fragment_shader=shaders.PLANE_FS),
                }
                self._targets = {"mesh": Target(ctx, self.distorter.canvas_size, 4, msaa,
                                                 self.grid)}
        except BaseException:
            self.release()
            raise

    # -- context ----------------------------------------------------------------------------

    @property
    def context(self):
        """The ``moderngl.Context`` (for error checks and tests), None after :meth:`release`.
        It is current only inside the renderer's calls: use it directly within
        ``with r.context:``, and call no renderer method inside that block (see
        :func:`~ar_relight.render.calls.gl_method`). One thread at a time may use a renderer;
        any thread may."""
        return self._ctx

    def release(self):
        """Free every GL object, the context and the window; safe to call twice."""
        if self._ctx is not None:
            with self._ctx:  # objects are deleted in their own context
                for g in self._geoms.values():
                    g.release()
                for t in self._targets.values():
                    t.release()
                for p in self._progs.values():
                    p.release()
                if self._specular is not None:
                    self._specular.release()
                self._images.release()
            self._ctx.release()
        self._ctx, self._geoms, self._targets, self._progs = None, {}, {}, {}
        self._specular = None
        if self._window is not None:
            close_window(self._window)
            self._window = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()

    # -- scene ------------------------------------------------------------------------------

    @_gl
    def set_mesh(self, vertices, faces, closed, uv=None, texture=None, gloss=None,
                 normal_map=None):
        """Set the object's mesh (its radiance is reset to zero until :meth:`set_radiance`).

        Parameters
        ----------
        vertices : (N, 3) array_like
            World frame, metres.
        faces : (F, 3) int array_like
            Vertex indices, counter-clockwise seen from outside.
        closed : bool
            True: a closed surface, back faces culled. False: an open surface, both sides
            drawn.
        uv, texture : (N, 2) array_like and (H, W, 3) float32, or None: a texture each pixel's
            interpolated per-vertex value is multiplied by (linear reflectance; UVs as
            :mod:`ar_relight.core.base_colour` has them, v up the image, repeating; the
            lookup: ``shaders.MESH_TEX_FS``).
        gloss : :class:`~ar_relight.render.specular.GlossInputs` or None: a glossy object,
            drawn with the specular term (``shaders.MESH_GLOSS_FS``): its per-vertex value is
            then the light it receives over π, times the base colour per pixel; the
            reflections are of the map last given to :meth:`set_specular_env` (black before).
        normal_map : :class:`~ar_relight.render.normal_mapping.NormalInputs` or None: a
            normal-mapped textured object (``uv`` needed): the pixel's normal for the specular
            term, and its diffuse light turned by the irradiance of the map last given to
            :meth:`set_irradiance` (``core.normal_map``; black before).
        """
        vertices, faces = mesh_arrays(vertices, faces)
        if (uv is None) != (texture is None):
            raise ParameterError("texture", "uv and texture go together, got one of them")
        if uv is not None:
            uv = _float_array("uv", uv, (len(vertices), 2))
            texture = np.ascontiguousarray(check_array("texture", texture, (None, None, 3),
                                                       finite=True), np.float32)
        if normal_map is not None:
            if uv is None:
                raise ParameterError("normal_map", "a normal map needs the mesh's uv and "
                                                   "texture")
            normal_map = normal_map.checked(len(vertices))
        if gloss is not None:
            gloss = gloss.checked(len(vertices))
            if uv is None:  # no texture: the base colour is per vertex, times a white texel
                uv = np.zeros((len(vertices), 2), np.float32)
                texture = np.ones((1, 1, 3), np.float32)
        self._set_geometry("mesh", vertices, faces, np.zeros((len(vertices), 3), np.float32),
                           "in_rad", bool(closed), uv, texture, gloss, normal_map)

    @_gl
    def set_radiance(self, radiance):
        """Per-vertex radiance, (N, 3) scene-linear RGB, interpolated perspective-correctly
        across triangles and written unclamped."""
        g = self._geoms.get("mesh")
        if g is None:
            raise InputError("radiance", "set_mesh() first")
        g.write_attr(_float_array("radiance", radiance, (g.n, 3)))

    def _set_geometry(self, name, vertices, faces, attr, attr_name, cull, uv=None,
                      texture=None, gloss=None, normal_map=None):
        old = self._geoms.pop(name, None)
        if old is not None:
            old.release()
        prog, statics, textures = self._material_program(name, len(vertices), uv, gloss,
                                                         normal_map)
        self._geoms[name] = Geometry(self._ctx, prog, vertices, faces, attr, attr_name, cull,
                                      uv, texture, statics, textures)
        self._geoms[name].gloss = gloss is not None  # see Geometry.gloss
        self._geoms[name].normal_mapped = normal_map is not None

    # -- rendering --------------------------------------------------------------------------

    def _render_layer(self, name, T, V, timings):
        """Draw, resolve, read and warp one mesh; (frame part, frame box) or None."""
        g, target, mgl = self._geoms[name], self._targets[name], self._mgl
        if self.roi and g.empty:
            return None
        roi = _canvas_roi(g.lo, g.hi, T, self.distorter, self.near, self.far, self.roi)
        if roi is None:
            return None
        x0, y0, x1, y1 = roi
        step, s = target.step, target.grid
        if step > 1:  # the target's pixels cover step × step canvas pixels
            x0, y0, x1, y1 = x0 // step, y0 // step, -(-x1 // step), -(-y1 // step)
        w, h = (x1 - x0) * s, (y1 - y0) * s
        # The target's pixels (1/step of the canvas's per side) from its ROI's corner, each
        # drawn as s × s grid pixels.
        K = resampled_intrinsics(self.distorter.canvas_K, 1.0 / step)
        K[:2, 2] -= (x0, y0)
        K = resampled_intrinsics(K, s)
        mvp = _projection64(K, w, h, self.near, self.far) @ V
        t0 = time.perf_counter()
        g.prog["u_mvp"].write(np.ascontiguousarray(mvp.T, np.float32).tobytes())
        g.bind()
        if g.gloss:
            g.prog["u_eye"].value = tuple(float(x) for x in camera_centre(T))
            self._specular.bind(g.prog)
        ctx = self._ctx
        fbo = target.drawing(x1 - x0, y1 - y0)
        fbo.use()
        fbo.viewport = (0, 0, w, h)
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0, viewport=(0, 0, w, h))
        ctx.enable_only(mgl.DEPTH_TEST | (mgl.CULL_FACE if g.cull else mgl.NOTHING))
        ctx.front_face, ctx.cull_face = "ccw", "back"  # see projection's Convention: Winding
        g.vao.render(mgl.TRIANGLES)
        w, h = x1 - x0, y1 - y0  # each canvas pixel the mean of its s × s grid pixels
        src = target.resolved(w, h)
        ctx.finish()  # so that 'render' is the GL work, not just its submission
        t1 = time.perf_counter()
        c = target.components
        buf = np.empty((h, w, c), np.float32)
        src.read_into(buf, viewport=(0, 0, w, h), components=c, dtype="f4")
        part = np.ascontiguousarray(buf[::-1])  # GL rows run bottom-up
        t2 = time.perf_counter()
        out = self.distorter.apply_roi(part, (x0, y0, x1, y1), 0.0, step)
        t3 = time.perf_counter()
        timings["render"] += 1e3 * (t1 - t0)
        timings["read"] += 1e3 * (t2 - t1)
        timings["distort"] += 1e3 * (t3 - t2)
        return None if out[0] is None else out

    @_gl
    def render(self, T_cam_world):
        """Render the object and the shadow plane seen from a pose.

        Parameters
        ----------
        T_cam_world : (4, 4) array_like
            World → OpenCV camera frame, metres.

        Returns
        -------
        RenderOutput
        """
        T = check_array("T_cam_world", T_cam_world, (4, 4), finite=True).astype(np.float64)
        V = _view64(T)
        H, W = self.height, self.width
        timings = {"render": 0.0, "read": 0.0, "distort": 0.0}
        radiance = np.zeros((H, W, 3), np.float32)
        alpha = np.zeros((H, W), np.float32)
        shadow = None
        boxes, object_bbox = [], None
        if "mesh" in self._geoms:
            part = self._render_layer("mesh", T, V, timings)
            if part is not None:
                t = time.perf_counter()
                img, (fx0, fy0, fx1, fy1) = part
                radiance[fy0:fy1, fx0:fx1] = img[..., :3]
                # Bilinear weights may sum to 1 ± 1 ulp: keep coverage in [0, 1].
                alpha[fy0:fy1, fx0:fx1] = np.clip(img[..., 3], 0.0, 1.0)
                object_bbox = _nonzero_box(img[..., 3] > 0, fx0, fy0)
                boxes.append(object_bbox)
                timings["distort"] += 1e3 * (time.perf_counter() - t)
        if "plane" in self._geoms:
            shadow = np.ones((H, W), np.float32)
            part = self._render_layer("plane", T, V, timings)
            if part is not None:
                t = time.perf_counter()
                img, (fx0, fy0, fx1, fy1) = part
                ratio = 1.0 - img[..., 0]
                shadow[fy0:fy1, fx0:fx1] = ratio
                boxes.append(_nonzero_box(ratio != 1.0, fx0, fy0))
                timings["distort"] += 1e3 * (time.perf_counter() - t)
        if self.debug:
            err = self._ctx.error
            if err != "GL_NO_ERROR":
                raise RuntimeError(f"OpenGL error after render: {err}")
        bbox = _union_box(boxes)
        return RenderOutput(radiance, alpha, shadow, bbox, timings, object_bbox)

    # -- display ----------------------------------------------------------------------------

    def _draw_image(self, fbo, image):
        """Draw an image (row 0 at the top) over the whole of ``fbo``, upright (call with the
        context current)."""
        self._images.draw(fbo, image)

    @_gl
    def show(self, image):
        """Show an image in the window (``window=True`` only).

        Parameters
        ----------
        image : (H, W, 3|4) uint8 or float32
            Display-encoded (e.g. an sRGB composite in [0, 1]), row 0 at the top; scaled to
            the window.
        """
        if self._window is None:
            raise InputError("window", "show() needs Renderer(window=True)")
        glfw, win = self._window
        self._draw_image(self._ctx.screen, image)
        glfw.swap_buffers(win)
        glfw.poll_events()
