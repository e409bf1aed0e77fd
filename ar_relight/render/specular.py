"""The specular term's GL side: the captured map's brightest pixels split off as sources, shaded
exactly per pixel, and the rest prefiltered into a chain by roughness — once per map (each
lighting version that brings a new one) — and the split-sum table.

Convention
----------
*Sources*: the map is brought to at most ``SOURCE_HEIGHT`` rows (power kept:
``envmap.downsample_area``) and its ``SPECULAR_SOURCES`` pixels of most power give up their
excess as small sources (``lighting.sources.split_checked``, the rule the relighters' split
uses: map = rest + sources exactly); each is shaded by glTF's BRDF itself at the pixel, its
GGX width widened for the pixel's extent (``source_widths``). The split sum's lobe is taken
with n = v = r, which is far from a bright small light's true highlight off normal incidence
(DECISIONS.md, "The specular term"); the rest, without peaks, is where that matters least.

The chain is one equirectangular texture (:mod:`ar_relight.core.equirect`'s layout, row 0 the
zenith) of ``CHAIN_LEVELS`` mipmap levels from ``CHAIN_WIDTH`` x ``CHAIN_WIDTH / 2``: level k
holds the map prefiltered at roughness ``k / (CHAIN_LEVELS - 1)`` (:mod:`render.brdf`'s P;
level 0 the map itself), so a lookup at lod ``roughness (CHAIN_LEVELS - 1)`` blends the two
nearest roughnesses. Each level is half its predecessor's size, about as fine as its lobe
needs: the lobe's half-maximum width grows faster than the texels down the chain (level 1,
roughness 0.2: 3° wide on 2.8° texels). Only the levels the material's roughness reads are
prefiltered (``chain_levels``: its factor times its texture's range; the others are not
drawn — whatever they hold is not read — and are logged as skipped), so a uniform roughness
costs one or two levels, not five. Level k's texels take ``level_samples(k)`` GGX samples
each, twice as many each level down, and every level a map needs is drawn in one pass over
an atlas ``ATLAS_WIDTH`` texels wide (each level's texels in order from its first row), so
that the small levels spread over the renderer's threads too.

The object's material and geometry for the term: :class:`GlossInputs`.
"""

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from ar_relight.core.equirect import check_envmap, direction_to_uv
from ar_relight.core.validate import check_array
from ar_relight.envmap.resample import downsample_area
from ar_relight.lighting.sources import split_checked
from ar_relight.render import shaders
from ar_relight.render.brdf import brdf_table

CHAIN_WIDTH = 256
CHAIN_LEVELS = 6
PREFILTER_SAMPLES = 32  # GGX samples per texel of level 1, twice as many each level down
MAX_PREFILTER_SAMPLES = 512
ATLAS_WIDTH = shaders.PREFILTER_ATLAS_WIDTH
SOURCE_HEIGHT = CHAIN_WIDTH // 2  # the rows the sources are split off at (level 0's)
SPECULAR_SOURCES = 8  # at most MAX_SOURCES
MAX_SOURCES = shaders.GLOSS_SOURCES
# A level a lookup weighs by less than this (its roughness that close to a neighbour's) is
# not needed: an unfilled (black) level then moves the result by at most this share.
LEVEL_WEIGHT_FLOOR = 1e-4

log = logging.getLogger(__name__)


def level_samples(k):
    """GGX samples per texel of level k >= 1 (0 for level 0, the map itself):
    ``PREFILTER_SAMPLES`` at level 1, doubling down the chain (each level has a quarter of
    its predecessor's texels, and a wider lobe to cover), at most ``MAX_PREFILTER_SAMPLES``.

    >>> [level_samples(k) for k in range(6)]
    [0, 32, 64, 128, 256, 512]
    """
    return 0 if k <= 0 else min(PREFILTER_SAMPLES << (k - 1), MAX_PREFILTER_SAMPLES)


def _atlas_rows(texels):
    """The atlas rows a level of ``texels`` texels takes."""
    return -(-texels // ATLAS_WIDTH)


def chain_levels(lo, hi, levels=CHAIN_LEVELS):
    """The chain's levels, range(first, last + 1), that the gloss program's lookup at lod
    ``roughness (levels - 1)`` reads for every roughness in [lo, hi] (trilinear: the two
    levels around it, a neighbour left out where its weight is below
    ``LEVEL_WEIGHT_FLOOR``).

    >>> list(chain_levels(0.2, 0.2)), list(chain_levels(0.3, 0.3)), list(chain_levels(0, 1))
    ([1], [1, 2], [0, 1, 2, 3, 4, 5])
    """
    top = levels - 1
    lo, hi = min(max(float(lo), 0.0), 1.0) * top, min(max(float(hi), 0.0), 1.0) * top
    first = math.floor(lo + LEVEL_WEIGHT_FLOOR)
    last = max(math.ceil(hi - LEVEL_WEIGHT_FLOOR), first)
    return range(min(first, top), min(last, top) + 1)


def roughness_range(gloss):
    """(lo, hi) of the roughness a glossy object's pixels take: its factor times its
    texture's range (``GlossInputs.texture``'s first channel; its filtered lookups stay
    inside it), clamped to [0, 1] as the program clamps it."""
    r = float(gloss.roughness)
    if gloss.texture is None:
        lo = hi = r
    else:
        t = gloss.texture[..., 0]
        lo, hi = r * float(t.min()), r * float(t.max())
    return min(max(lo, 0.0), 1.0), min(max(hi, 0.0), 1.0)


def source_widths(directions, height):
    """The GGX width² each source adds, (k,) float32: a pixel of an (height, 2 height) map
    is s_θ = π / height by s_φ = s_θ sin θ; a light spread uniformly over it moves the half
    vector by half as much, variance s² / 48 per axis, which for a narrow lobe adds to the
    slopes' α² / 2: α'² = α² + (s_θ² + s_φ²) / 48."""
    _, v = direction_to_uv(np.asarray(directions, np.float64).reshape(-1, 3))
    s_theta = np.pi / height
    s_phi = s_theta * np.sin(np.pi * v)
    return ((s_theta ** 2 + s_phi ** 2) / 48.0).astype(np.float32)


def split_specular(env):
    """(rest (h, 2h, 3) float32, directions (k, 3), power (k, 3) radiance × sr, width² (k,))
    of a checked map: at most ``SOURCE_HEIGHT`` rows, its ``SPECULAR_SOURCES`` brightest
    pixels' excess as sources (the module's convention)."""
    h = env.shape[0]
    if h > SOURCE_HEIGHT:
        env, h = downsample_area(env, SOURCE_HEIGHT, checked=True), SOURCE_HEIGHT
    rest, dirs, power = split_checked(env, SPECULAR_SOURCES)
    return rest, dirs, power, source_widths(dirs, h)


# Texture units of the gloss program (unit 0 is the base colour's, as for MESH_TEX).
UNITS = {"u_albedo": 0, "u_mr": 1, "u_spec": 2, "u_table": 3}


@dataclass
class GlossInputs:
    """What the renderer needs of a glossy object, per render vertex.

    normals : (N, 3) float32, unit, world frame. base : (N, 3) float32, the linear base
    colour the texel is multiplied by (the vertex albedo, or 1 where a texture holds it).
    metallic, roughness : the material's factors. texture : (H, W, 2) float32 roughness and
    metalness multipliers, or None (ones); it uses the mesh's UVs. What of the reflected
    rest each vertex sees past the object itself is set per view
    (``Renderer.set_specular_occlusion``; 1 until then).
    """

    normals: np.ndarray
    base: np.ndarray
    metallic: float
    roughness: float
    texture: np.ndarray | None = None

    def checked(self, n):
        """These inputs with their arrays checked for ``n`` render vertices, as float32."""
        def f(name, a, shape):
            return np.ascontiguousarray(check_array(name, a, shape, finite=True), np.float32)

        tex = None if self.texture is None else f("gloss texture", self.texture, (None, None, 2))
        return GlossInputs(f("normals", self.normals, (n, 3)), f("base", self.base, (n, 3)),
                           float(self.metallic), float(self.roughness), tex)


class SpecularLight:
    """The prefiltered chain and the split-sum table, in one GL context (call with it current).

    :meth:`set_env` prefilters a map (``last_ms`` its time) at the levels the material
    needs (:meth:`program_parts` sets them from its roughness; every level until then);
    :meth:`bind` binds both to the gloss program's units (``UNITS``).
    """

    def __init__(self, ctx):
        self.ctx = ctx
        self.levels = CHAIN_LEVELS
        self._objects = []
        self._prog = ctx.program(vertex_shader=shaders.IMAGE_VS,
                                 fragment_shader=shaders.PREFILTER_FS)
        self._vao = ctx.vertex_array(self._prog, [])
        self._objects += [self._vao, self._prog]
        p = self._prog
        p["u_env"].value = 0
        p["u_levels"].value, p["u_width0"].value = CHAIN_LEVELS, CHAIN_WIDTH
        p["u_samples"].value = [level_samples(k) for k in range(CHAIN_LEVELS)]
        table = brdf_table()
        self.table = ctx.texture(table.shape[1::-1], 2, table.tobytes(), dtype="f4")
        self.table.repeat_x = self.table.repeat_y = False
        w, h = CHAIN_WIDTH, CHAIN_WIDTH // 2
        self.chain = ctx.texture((w, h), 3, dtype="f4")
        self.chain.build_mipmaps(0, self.levels - 1)
        for k in range(self.levels):  # black until a map is given
            self.chain.write(np.zeros((max(1, h >> k), max(1, w >> k), 3), np.float32),
                             level=k)
        self.chain.filter = (ctx.LINEAR_MIPMAP_LINEAR, ctx.LINEAR)
        self.chain.repeat_x, self.chain.repeat_y = True, False
        self._sizes = [(max(1, w >> k), max(1, h >> k)) for k in range(self.levels)]
        rows = sum(_atlas_rows(a * b) for a, b in self._sizes)
        self._atlas = ctx.texture((ATLAS_WIDTH, rows), 3, dtype="f4")
        self._atlas_fbo = ctx.framebuffer([self._atlas])
        self._objects += [self._atlas_fbo, self._atlas]
        self._objects += [self.table, self.chain]
        self._env = None
        self.needed = range(self.levels)  # the levels a map is prefiltered at
        self._drawn = set()  # the levels holding the last map's prefiltered rest
        self.last_ms = None
        self.rest = None
        self.sources = (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32),
                        np.zeros(0, np.float32))

    def set_env(self, env):
        """Split ``env`` (H, 2H, 3) float32, world frame, into sources and a rest, and
        prefilter the rest into the chain's :attr:`needed` levels."""
        env = check_envmap(env)
        t0 = time.perf_counter()
        env, *self.sources = split_specular(env)
        self.rest = env
        ctx, h = self.ctx, env.shape[0]
        if self._env is None or self._env.size != (2 * h, h):
            if self._env is not None:
                self._env.release()
            self._env = ctx.texture((2 * h, h), 3, dtype="f4")
            self._env.filter = (ctx.LINEAR_MIPMAP_LINEAR, ctx.LINEAR)
            self._env.repeat_x, self._env.repeat_y = True, False
        self._env.write(np.ascontiguousarray(env).tobytes())
        self._env.build_mipmaps()
        self._drawn = set()
        self._draw(self.needed)
        self.last_ms = (time.perf_counter() - t0) * 1e3

    def _draw(self, levels):
        """Prefilter the map held (``_env``, its rest) into the chain's ``levels`` not yet
        holding it: one pass over an atlas of every such level (``shaders.PREFILTER_FS``),
        read once, each level written to the chain."""
        ctx, env = self.ctx, self.rest
        h = env.shape[0]
        todo = [k for k in levels if k not in self._drawn]
        self._drawn.update(todo)
        if 0 in todo and self._sizes[0] == (2 * h, h):  # the rest itself, at the chain's size
            self.chain.write(np.ascontiguousarray(env).tobytes(), level=0)
            todo.remove(0)
        if not todo:
            return
        first, row = [-1] * self.levels, 0
        for k in sorted(todo):
            first[k] = row
            row += _atlas_rows(self._sizes[k][0] * self._sizes[k][1])
        p = self._prog
        p["u_env_size"].value = (2.0 * h, float(h))
        p["u_first_row"].value = first
        self._env.use(0)
        saved = ctx.fbo
        view = (0, 0, ATLAS_WIDTH, row)
        self._atlas_fbo.use()
        self._atlas_fbo.viewport = view
        ctx.disable(ctx.DEPTH_TEST | ctx.CULL_FACE | ctx.BLEND)
        self._vao.render(vertices=3)
        atlas = np.frombuffer(self._atlas_fbo.read(viewport=view, components=3, dtype="f4"),
                              np.float32).reshape(row, ATLAS_WIDTH, 3)
        for k in todo:
            w, hk = self._sizes[k]
            n = _atlas_rows(w * hk)
            level = atlas[first[k]:first[k] + n].reshape(-1, 3)[:w * hk]
            self.chain.write(np.ascontiguousarray(level).tobytes(), level=k)
        if saved is not None:
            saved.use()

    def set_levels(self, levels):
        """Prefilter maps at the chain's ``levels`` (a range) only; the map held, if any, is
        prefiltered at those it lacks now."""
        self.needed = range(levels.start, levels.stop)
        if self._env is not None:
            self._draw(self.needed)

    def read_level(self, k):
        """Level k of the chain as (h, 2h, 3) float32, row 0 the zenith (for tests)."""
        w, h = self._sizes[k]
        return np.frombuffer(self.chain.read(level=k), np.float32).reshape(h, w, 3).copy()

    def program_parts(self, prog, gloss, n):
        """Set the gloss program ``prog``'s material and unit uniforms for ``gloss`` (checked
        :class:`GlossInputs` of ``n`` render vertices); return the geometry's static
        attributes and textures (``gl_objects.Geometry``'s ``statics``, ``textures``): the
        normals, the base colour, the occlusion and the sources' visibility (ones until set),
        the metallic-roughness texture (ones without one)."""
        statics = [(gloss.normals, "in_normal"), (gloss.base, "in_base"),
                   (np.ones((n, 1), np.float32), "in_so"),
                   (np.ones((n, MAX_SOURCES), np.float32),
                    tuple(f"in_vis{k}" for k in range(MAX_SOURCES // 4)))]
        mr = gloss.texture if gloss.texture is not None else np.ones((1, 1, 2), np.float32)
        lo, hi = roughness_range(gloss)
        levels = chain_levels(lo, hi, self.levels)
        if len(levels) < self.levels:
            log.info("prefilter: levels %s of %d skipped (roughness %.3g to %.3g reads %s)",
                     ", ".join(str(k) for k in range(self.levels) if k not in levels),
                     self.levels, lo, hi, ", ".join(str(k) for k in levels))
        self.set_levels(levels)
        prog["u_metallic"].value, prog["u_roughness"].value = gloss.metallic, gloss.roughness
        prog["u_levels"].value = float(self.levels)
        prog["u_spec"].value, prog["u_table"].value = UNITS["u_spec"], UNITS["u_table"]
        return statics, [(mr, "u_mr", UNITS["u_mr"])]

    def bind(self, prog):
        """Bind the chain and the table to their units, and the sources to ``prog``'s
        ``u_src_*`` (none before a map is given)."""
        self.chain.use(UNITS["u_spec"])
        self.table.use(UNITS["u_table"])
        dirs, power, width2 = self.sources
        k = len(dirs)
        prog["u_src_n"].value = k
        if k:
            pad = np.zeros((MAX_SOURCES, 4), np.float32)
            pad[:k, :3], pad[:k, 3] = dirs, width2
            prog["u_src_dir"].write(pad.tobytes())
            pad = np.zeros((MAX_SOURCES, 3), np.float32)
            pad[:k] = power
            prog["u_src_pow"].write(pad.tobytes())

    def release(self):
        for o in (*self._objects, *([self._env] if self._env is not None else [])):
            o.release()
        self._objects, self._env = [], None
