"""The virtual object: a mesh placed on the board with its relighter, shadow plane, bounce
and parallax.

Convention
----------
The object's mesh is in the table's frame (``core.mesh_frame``: metres, Z up, z = 0 its
resting plane, a file's footprint centred on its origin); it is placed with its origin at
``placement`` on the board (world frame, default the board's centre;
checked by :func:`~ar_relight.pipeline.options.check_placement`), translated only, so its
normals (and transfer) hold in the world frame unchanged.
"""

import functools
import logging
import math
import time

import numpy as np

from ar_relight.core.camera import camera_centre
from ar_relight.core.errors import ParameterError
from ar_relight.core.frame import CHARTS
from ar_relight.core.gloss import SPECULAR
from ar_relight.core.hemisphere import RES
from ar_relight.core.normal_map import NORMAL_MAP, SH_HEIGHT, sh_irradiance, vertex_tangents
from ar_relight.envmap import downsample_area
from ar_relight.envmap.parallax import ROOM_RADIUS, parallax_for
from ar_relight.pipeline.options import check_placement
from ar_relight.prt.bounce import BOUNCE_RAYS, bounce_maps
from ar_relight.prt.mesh import load_mesh
from ar_relight.prt.plane import plane_grid, rests_on_table, support_plane
from ar_relight.prt.precompute import precompute
from ar_relight.prt.texture import ALBEDO_FLOOR, TEXTURE
from ar_relight.relight.bounce import BOUNCES, Interreflection, check_table_albedo
from ar_relight.relight.methods import DEFAULT_METHOD, budget_prt, live_method, make_relighter
from ar_relight.relight.shadow import ShadowRatio

log = logging.getLogger(__name__)

# A mesh more than this many board diagonals across is almost surely not in metres.
MAX_MESH_BOARD_RATIO = 10.0


def place_mesh(mesh, board, placement=None):
    """The mesh's vertices in the world frame (V, 3) float32, origin at ``placement``
    (checked by :func:`~ar_relight.pipeline.options.check_placement`)."""
    bw, bh = board.size_m
    placement = check_placement(placement, board)
    xy = (bw / 2, -bh / 2) if placement is None else placement
    extent = float(np.max(np.ptp(mesh.vertices, axis=0)))
    diag = math.hypot(bw, bh)
    if extent > MAX_MESH_BOARD_RATIO * diag:
        raise ParameterError("mesh", f"{mesh.name} is {extent:.3g} m across, {extent / diag:.0f}x "
                                   f"the board's {diag:.3g} m diagonal; meshes are read in "
                                   f"metres")
    offset = np.array([xy[0], xy[1], 0.0], np.float32)
    return np.asarray(mesh.vertices, np.float32) + offset


# GGX samples of a vertex's reflection lobe for its occlusion: the share of 16 is a 1/16 step,
# interpolated across triangles.
LOBE_SAMPLES = 16


@functools.lru_cache(maxsize=1)
def _lobe_points():
    from ar_relight.render.brdf import hammersley

    return hammersley(LOBE_SAMPLES).astype(np.float32)


class VirtualObject:
    """A mesh placed on the board with its relighter (and the precompute it needs) and, if it
    rests on the table, the shadow plane.

    Parameters
    ----------
    mesh : str or path, a bundled object's name or a mesh file, read by ``importing``
        (:class:`~ar_relight.core.mesh_frame.MeshImport`, None: its defaults: the format's
        up axis, metres, resting on the table with its footprint centred).
    texture : :data:`~ar_relight.prt.texture.TEXTURE`, how a textured mesh is drawn.
    board : core.board.BoardSpec, where the object is placed.
    method : a name of :data:`ar_relight.relight.methods.METHODS`; settings : its settings
        (checked by :func:`~ar_relight.relight.methods.make_relighter`). The paper's method
        needs the mesh's Haar transfer (``prt.precompute``, cached on disk); sh and ng2003
        their cube-map precompute instead (computed here, at every budget they declare:
        nothing caches it).
    shadow : bool, build the shadow plane when the object rests on the table; its ratio is
        the same for every method (the plane's own Haar transfer, ``relight.shadow``).
    placement : (x, y) metres, world frame, or None: the board's centre.
    bounces : interreflected light, :data:`ar_relight.relight.bounce.BOUNCES` (0: none, no
        maps built; else :attr:`interreflection`, applied after any method's shading).
    table_albedo : the table's albedo for the bounce ((3,) in (0, 1]), or None: estimated
        from the AR frames (:class:`~ar_relight.pipeline.frame.FrameCompositor`).
        bounce_rays : rays per vertex of the bounce maps (``prt.bounce.BOUNCE_RAYS``).
    probe_at : (x, y, z) metres, world frame, where the probe stands, or None (its maps are
        taken as seen from the object); room_radius : metres (``envmap.parallax``).
        :attr:`parallax` moves a probe's map to the centre of the object's bounding box, or
        is None (logged) when there is nothing to move.
    """

    def __init__(self, mesh, board, method=DEFAULT_METHOD, settings=None, shadow=True,
                 placement=None, bounces=BOUNCES.default, table_albedo=None,
                 bounce_rays=BOUNCE_RAYS.default, probe_at=None,
                 room_radius=ROOM_RADIUS.default, importing=None, texture=TEXTURE.default,
                 specular=SPECULAR.default, normal_map=NORMAL_MAP.default):
        bounces = BOUNCES.check(bounces)
        self.table_albedo = check_table_albedo(table_albedo)
        self.mesh = load_mesh(mesh, importing=importing)
        self.texture = TEXTURE.check(texture)
        # What the renderer draws: the split surface per pixel, or the welded mesh.
        self.surface = self.mesh.surface if self.texture == "pixel" else None
        if self.mesh.surface is not None and self.surface is None:
            log.info("%s: texture drawn per vertex (--texture vertex)", self.mesh.name)
        # The normal texture: read through the split surface's UVs, so only where it is drawn.
        self.normal_map = self.mesh.normal_map if self.surface is not None and \
            NORMAL_MAP.check(normal_map) == "on" else None
        if self.mesh.normal_map is not None and self.normal_map is None:
            log.info("%s: normal map skipped: %s", self.mesh.name,
                     "turned off" if normal_map == "off" else "the texture is drawn per vertex")
        self.vertices = place_mesh(self.mesh, board, placement)
        self.centre_m = (self.vertices.min(axis=0) + self.vertices.max(axis=0)) / 2.0
        self.parallax = parallax_for(probe_at, self.centre_m, room_radius,
                                     what=f"the object's centre {np.round(self.centre_m, 3)}")
        self.method = live_method(method)
        transfer = precompute(self.mesh).transfer if self.method.needs_transfer else None
        self.relighter = make_relighter(method, self.mesh, transfer,
                                        budget_prt(method, self.mesh), **(settings or {}))
        self.gloss = self.mesh.gloss if SPECULAR.check(specular) == "on" else None
        if self.mesh.gloss is not None and self.gloss is None:
            log.info("%s: specular term skipped: turned off", self.mesh.name)
        self._visibility = None
        if self.gloss is not None:
            if transfer is None:
                log.info("%s: reflections unshadowed by the object itself: the %s method "
                         "has no visibility transfer", self.mesh.name, self.method.name)
            else:
                self._visibility = self._visibility_images(transfer)
        res, charts = (transfer.res, transfer.charts) if transfer is not None else \
            (RES.default, CHARTS)
        self.plane = None
        resting = rests_on_table(self.vertices)
        if not shadow:
            log.info("shadow pass skipped: turned off")
        elif not resting:
            log.info("shadow pass skipped: the object does not rest on the table (lowest "
                     "point %.3f m above it): no support plane", float(self.vertices[:, 2].min()))
        else:
            self.plane = support_plane(self.vertices, self.mesh.faces, res=res, charts=charts,
                                       name=self.mesh.name)
        self.shadow = ShadowRatio(self.plane) if self.plane is not None else None
        self.interreflection = None
        if bounces:
            # The table bounces light onto a resting object with or without a drawn shadow.
            grid = self.plane.vertices if self.plane is not None else (
                plane_grid(self.vertices)[0] if resting else None)
            maps = bounce_maps(self.vertices, self.mesh.faces, self.mesh.normals, grid,
                               bounce_rays, name=self.mesh.name)
            self.interreflection = Interreflection(maps, self.mesh.albedo, bounces, grid,
                                                   self.table_albedo)

    def render_radiance(self, radiance):
        """What the renderer's per-vertex attribute is for vertex radiance (V, 3): the
        radiance itself, or for a textured or glossy mesh the light each render vertex
        receives over π (the renderer multiplies it by the pixel's base colour;
        ``prt.texture``)."""
        s = self.surface
        if s is not None:
            return s.shading(radiance, self.mesh.albedo)
        if self.gloss is not None:
            return np.asarray(radiance, np.float32) / np.maximum(self.mesh.albedo,
                                                                 ALBEDO_FLOOR)
        return radiance

    def _visibility_images(self, transfer):
        """(frames (V, 3, 3) float32, bits (V, N²/8) uint8, N): each vertex's frame and
        bit-packed visibility image, the relighter's where it keeps them."""
        from ar_relight.core.frame import frame
        from ar_relight.relight.paper import visibility_bits

        r = self.relighter
        frames = getattr(r, "frames", None)
        bits = getattr(r, "bits", None)
        if frames is None or bits is None:
            frames = frame(self.mesh.normals, transfer.charts).astype(np.float32)
            bits = visibility_bits(transfer)
        return np.ascontiguousarray(frames, np.float32), bits, transfer.res

    def source_visibility(self, directions):
        """(R, k) float32 per render vertex: 1 where the vertex sees each direction (k, 3)
        (above its horizon and open in its visibility image), else 0; ones without a
        transfer."""
        from ar_relight.relight.kernels import visibility_kernel

        d = np.ascontiguousarray(directions, np.float32).reshape(-1, 3)
        n = len(self.vertices)
        if self._visibility is None:
            vis = np.ones((n, len(d)), np.float32)
        else:
            frames, bits, res = self._visibility
            vis = np.empty((n, len(d)), np.float32)
            visibility_kernel()(frames, bits, d, res, vis)
        return vis if self.surface is None else vis[self.surface.vertex]

    def reflection_occlusion(self, eye):
        """(R,) float32 per render vertex: the share of its reflection lobe (the material's
        roughness factor; ``LOBE_SAMPLES`` GGX samples) seen from ``eye`` (3,) metres, world
        frame, that the object itself leaves open (``relight.kernels.lobe_kernel``); ones
        without a transfer."""
        from ar_relight.relight.kernels import lobe_kernel

        n = len(self.vertices)
        if self._visibility is None:
            so = np.ones(n, np.float32)
        else:
            frames, bits, res = self._visibility
            so = np.empty(n, np.float32)
            lobe_kernel()(frames, bits, self.vertices, np.asarray(eye, np.float32),
                          _lobe_points(), np.float32(self.gloss.roughness ** 2), res, so)
        return so if self.surface is None else so[self.surface.vertex]

    def set_view(self, renderer, T_cam_world):
        """Before a glossy object is drawn from ``T_cam_world`` (4, 4): its reflections'
        occlusion for that view (:meth:`reflection_occlusion`); nothing when drawn diffuse.
        Returns the milliseconds (None: nothing done)."""
        if self.gloss is None:
            return None
        t0 = time.perf_counter()
        renderer.set_specular_occlusion(self.reflection_occlusion(camera_centre(T_cam_world)))
        return (time.perf_counter() - t0) * 1e3

    def set_reflections(self, renderer, env):
        """Give the renderer what it draws of the map ``env`` (H, 2H, 3) float32, world frame,
        beyond the per-vertex light: for a glossy object the map it reflects (prefiltered
        there, its sources split off) and each render vertex's visibility of those sources;
        for a normal-mapped one the map's 9-term irradiance. Returns the milliseconds, None
        when there is neither."""
        if self.gloss is None and self.normal_map is None:
            return None
        t0 = time.perf_counter()
        if self.gloss is not None:
            renderer.set_specular_env(env)
            renderer.set_source_visibility(self.source_visibility(renderer.specular_sources))
        if self.normal_map is not None:
            small = env if env.shape[0] <= SH_HEIGHT else downsample_area(env, SH_HEIGHT)
            renderer.set_irradiance(sh_irradiance(small))
        return (time.perf_counter() - t0) * 1e3

    @property
    def draws_the_map(self):
        """Whether the renderer needs the map itself (:meth:`set_reflections`): a glossy or a
        normal-mapped object."""
        return self.gloss is not None or self.normal_map is not None

    def normal_inputs(self):
        """The renderer's :class:`~ar_relight.render.normal_mapping.NormalInputs` of this
        object per render vertex, or None without a normal map drawn."""
        from ar_relight.render.normal_mapping import NormalInputs

        nm, s = self.normal_map, self.surface
        if nm is None:
            return None
        normals = self.mesh.normals[s.vertex]
        tangents = vertex_tangents(self.vertices[s.vertex], s.faces, normals, s.uv)
        return NormalInputs(normals, tangents, nm.texture, nm.scale)

    def gloss_inputs(self):
        """The renderer's :class:`~ar_relight.render.specular.GlossInputs` of this object
        per render vertex, or None when it is drawn diffuse."""
        from ar_relight.render.specular import GlossInputs

        g, s = self.gloss, self.surface
        if g is None:
            return None
        idx = np.arange(len(self.vertices)) if s is None else s.vertex
        base = self.mesh.albedo[idx] if s is None else np.ones((len(idx), 3), np.float32)
        return GlossInputs(self.mesh.normals[idx], base, g.metallic, g.roughness,
                           g.texture if s is not None else None)

    @property
    def render_vertices(self):
        """How many vertices the renderer draws (more than the mesh's where a texture splits
        it at its UV seams)."""
        s = self.surface
        return len(self.vertices) if s is None else len(s.vertex)

    @property
    def bounces(self):
        return 0 if self.interreflection is None else self.interreflection.bounces

    def light(self, env_or_prepared, table_albedo=None, bounces=None):
        """(radiance (V, 3) float32, shadow ratio (M,) float32 or None) of the object under
        a map (H, 2H, 3) or the relighter's prepared map, at the method's last fidelity, with
        the bounce (``table_albedo`` overriding the object's; see
        :func:`ar_relight.relight.bounce.check_table_albedo`; ``bounces`` overriding the
        object's, up to it: 0 gives the direct light alone). The map is used as given: a
        probe's is moved to the object first by the caller (:attr:`parallax`). Not for a
        thread that shares the object with a running lighting worker."""
        r = self.relighter
        prepared = env_or_prepared
        if isinstance(env_or_prepared, np.ndarray):
            prepared = r.prepare(env_or_prepared)
        direct = r.shade(r.lighting(prepared, fidelity=r.fidelities[-1]))
        ratio = self.shadow.ratio(prepared) if self.shadow is not None else None
        ir = self.interreflection
        if ir is None or bounces == 0:
            # a copy: a relighter may shade into one buffer it reuses at the next call
            return direct.copy(), ratio
        saved = ir.bounces
        ir.bounces = saved if bounces is None else BOUNCES.check(bounces)
        try:
            return ir.apply(direct, prepared, ratio, table_albedo)
        finally:
            ir.bounces = saved

    def renderer(self, size, calibration, samples, shadow_eps=None):
        """A :class:`ar_relight.render.Renderer` for frames of ``size`` (w, h) with this
        object and its shadow plane loaded (GL is imported here, not at import time);
        ``shadow_eps``: the camera's unchanged darkening (None: the renderer's default)."""
        from ar_relight.render.renderer import Renderer
        from ar_relight.render.shadow_plane import SHADOW_EPS

        w, h = size
        r = Renderer(w, h, calibration.camera_matrix, calibration.dist_coeffs, samples=samples,
                     shadow_eps=SHADOW_EPS if shadow_eps is None else shadow_eps)
        closed = bool(self.mesh.report.get("watertight", False))
        s = self.surface
        gloss = self.gloss_inputs()
        if s is None:
            r.set_mesh(self.vertices, self.mesh.faces, closed=closed, gloss=gloss)
        else:  # albedo per pixel: the mesh split at its UV seams (prt.texture)
            r.set_mesh(self.vertices[s.vertex], s.faces, closed, s.uv, s.texture.image,
                       gloss=gloss, normal_map=self.normal_inputs())
        if self.plane is not None:
            r.set_shadow_plane(self.plane.vertices, self.plane.faces,
                               np.ones(len(self.plane.vertices), np.float32))
        return r
