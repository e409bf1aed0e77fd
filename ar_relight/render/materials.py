"""The object's mesh program by its material, and the material's GL inputs: the renderer's
methods for a textured, glossy or normal-mapped mesh (:class:`MaterialMethods`, mixed into
:class:`~ar_relight.render.renderer.Renderer`).

A mesh is drawn by one program: diffuse per vertex (``shaders.MESH_FS``), textured
(``MESH_TEX``), glossy (``MESH_GLOSS``, :mod:`~ar_relight.render.specular`), each of the last
two compiled with ``NORMAL_MAP`` defined for a normal-mapped mesh
(:mod:`~ar_relight.render.normal_mapping`). Programs are compiled once per renderer and kept.
"""

import numpy as np

from ar_relight.core.errors import InputError
from ar_relight.render import shaders
from ar_relight.render.calls import float_array as _float_array
from ar_relight.render.calls import gl_method as _gl
from ar_relight.render.normal_mapping import program_parts as normal_program_parts
from ar_relight.render.normal_mapping import set_irradiance
from ar_relight.render.specular import MAX_SOURCES, SpecularLight


class MaterialMethods:
    """The renderer's material methods. The host holds ``_ctx`` (its context), ``_progs``
    (its programs by key, the plain mesh's under ``"mesh"``), ``_geoms`` (its geometries by
    name) and ``_specular`` (a :class:`SpecularLight` or None)."""

    def _material_program(self, name, n, uv, gloss, normal_map):
        """(program, static attributes, textures) of mesh ``name`` of ``n`` vertices: its
        material's program, and what that program reads beyond the geometry
        (``gl_objects.Geometry``'s ``statics`` and ``textures``)."""
        prog = self._progs[name]
        statics, textures = [], []
        nm = normal_map is not None
        key, vs, fs = (("mesh_gloss", shaders.MESH_GLOSS_VS, shaders.MESH_GLOSS_FS)
                       if gloss is not None else
                       ("mesh_tex", shaders.MESH_TEX_VS, shaders.MESH_TEX_FS)
                       if uv is not None else (None, None, None))
        if key is not None:
            prog = self._program(key + "_nm" * nm, *((shaders.with_normal_map(vs),
                                                      shaders.with_normal_map(fs))
                                                     if nm else (vs, fs)))
        if gloss is not None:
            if self._specular is None:
                self._specular = SpecularLight(self._ctx)
            statics, textures = map(list, self._specular.program_parts(prog, gloss, n))
        if nm:
            more, tex = normal_program_parts(prog, normal_map, gloss is not None)
            statics, textures = statics + more, textures + tex
        return prog, statics, textures

    def _program(self, key, vs, fs):
        if key not in self._progs:
            self._progs[key] = self._ctx.program(vertex_shader=vs, fragment_shader=fs)
        return self._progs[key]

    @_gl
    def set_irradiance(self, sh):
        """The map's 9-term irradiance (9, 3) a normal-mapped object's diffuse light is
        turned by (``core.normal_map.sh_irradiance``); nothing without a normal map."""
        g = self._geoms.get("mesh")
        if g is not None and g.normal_mapped:
            set_irradiance(g.prog, sh)

    @property
    def specular_sources(self):
        """The directions (k, 3) float32 of the sources split off the last map given to
        :meth:`set_specular_env` (none before, or without a glossy mesh)."""
        if self._specular is None:
            return np.zeros((0, 3), np.float32)
        return self._specular.sources[0]

    def _glossy_mesh(self, what):
        g = self._geoms.get("mesh")
        if g is None or not g.gloss:
            raise InputError(what, "set_mesh() with gloss first")
        return g

    @_gl
    def set_source_visibility(self, visibility):
        """Each render vertex's visibility of each of :attr:`specular_sources`, (N, k) in
        [0, 1], interpolated across triangles (ones until given; a new map's sources need
        theirs)."""
        g = self._glossy_mesh("visibility")
        k = len(self.specular_sources)
        vis = np.ones((g.n, MAX_SOURCES), np.float32)
        vis[:, :k] = _float_array("visibility", visibility, (g.n, k))
        g.write_static("in_vis0", vis)

    @_gl
    def set_specular_occlusion(self, occlusion):
        """Each render vertex's share (N,) in [0, 1] of its reflection of the map's rest that
        it sees past the object itself, for the view about to be drawn (interpolated across
        triangles; ones until given)."""
        g = self._glossy_mesh("occlusion")
        g.write_static("in_so", _float_array("occlusion", occlusion, (g.n,)))

    @_gl
    def set_specular_env(self, env):
        """Prefilter the map the glossy object reflects, (H, 2H, 3) float32, world frame
        (``render.specular``); returns its milliseconds. Without a glossy mesh, nothing is
        done (None)."""
        if self._specular is None:
            return None
        self._specular.set_env(env)
        return self._specular.last_ms
