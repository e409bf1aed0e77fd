"""The renderer's GL objects: one indexed mesh in buffers, and a (multisampled) float target
with the resolve targets that the sub-window rendering of
:mod:`~ar_relight.render.renderer` reuses."""

import numpy as np

from ar_relight.render import shaders

RESOLVE_STEP = 64  # resolve targets come in multiples of 64 px, so a handful get reused
RESOLVE_CACHE = 6


class Geometry:
    """One indexed mesh in GL buffers: positions, one per-vertex attribute that changes
    (:meth:`write_attr`), faces; optionally UVs and a float RGB texture (mipmapped, repeating)
    bound to the program's ``u_albedo``; ``statics`` more per-vertex attributes that do not
    change ((array (N, C) float32, attribute name) pairs); ``textures`` more float textures
    ((image (H, W, C) float32, uniform name, unit) triples, mipmapped, repeating)."""

    def __init__(self, ctx, prog, vertices, faces, attr, attr_name, cull, uv=None,
                 texture=None, statics=(), textures=()):
        self.n, self.prog = len(vertices), prog
        self.width = attr.shape[1]
        self.lo, self.hi = vertices.min(axis=0), vertices.max(axis=0)
        self.empty = False  # nothing to draw: the bound of renderer._dark_box is empty
        self.gloss = False  # drawn by the glossy program (render.specular)
        self.normal_mapped = False  # drawn with a normal map (render.normal_mapping)
        self.cull = cull
        self.vbo_pos = ctx.buffer(vertices.tobytes())
        self.vbo_attr = ctx.buffer(attr.tobytes())
        self.ibo = ctx.buffer(faces.tobytes())
        self._objects = [self.vbo_pos, self.vbo_attr, self.ibo]
        layout = [(self.vbo_pos, "3f", "in_pos"), (self.vbo_attr, f"{self.width}f", attr_name)]
        self.texture = None
        if uv is not None:
            vbo_uv = ctx.buffer(uv.tobytes())
            layout.append((vbo_uv, "2f", "in_uv"))
            h, w = texture.shape[:2]
            self.texture = ctx.texture((w, h), 3, texture.tobytes(), dtype="f4")
            self.texture.build_mipmaps()
            self.texture.filter = (ctx.LINEAR_MIPMAP_LINEAR, ctx.LINEAR)
            self.texture.repeat_x = self.texture.repeat_y = True
            prog["u_albedo"].value = 0
            self._objects += [vbo_uv, self.texture]
        self.buffers = {}
        for a, name in statics:  # a name, or several vec4 names over one buffer's rows
            vbo = ctx.buffer(a.tobytes())
            names = (name,) if isinstance(name, str) else tuple(name)
            fmt = f"{a.shape[1]}f" if len(names) == 1 else " ".join(["4f"] * len(names))
            layout.append((vbo, fmt, *names))
            self.buffers[names[0]] = vbo
            self._objects.append(vbo)
        self.textures = []
        for image, name, unit in textures:
            h, w, c = image.shape
            tex = ctx.texture((w, h), c, np.ascontiguousarray(image, np.float32).tobytes(),
                              dtype="f4")
            tex.build_mipmaps()
            tex.filter = (ctx.LINEAR_MIPMAP_LINEAR, ctx.LINEAR)
            tex.repeat_x = tex.repeat_y = True
            prog[name].value = unit
            self.textures.append((tex, unit))
            self._objects.append(tex)
        self.vao = ctx.vertex_array(prog, layout, index_buffer=self.ibo, index_element_size=4)

    def write_attr(self, attr):
        self.vbo_attr.write(attr.tobytes())

    def write_static(self, name, a):
        self.buffers[name].write(a.tobytes())

    def bind(self):
        """Bind the texture (if any) to unit 0 before drawing."""
        if self.texture is not None:
            self.texture.use(0)
        for tex, unit in self.textures:
            tex.use(unit)

    def release(self):
        for o in (self.vao, *self._objects):
            o.release()


class Target:
    """A float colour target + depth for one pass, and its resolve targets. At canvas size
    (or at 1/``step`` of it), multisampled or not; with ``grid`` > 1 (the supersampling
    grid's side) drawn at ``grid`` times the resolution into a texture sized to the rectangle
    drawn (in steps of RESOLVE_STEP, a few kept), which the box filter resolves."""

    def __init__(self, ctx, size, components, samples, grid=1, step=1):
        self.ctx, self.components, self.samples, self.grid = ctx, components, samples, grid
        self.step = step  # canvas pixels per target pixel and axis (``size`` already /step)
        self.size = size  # the canvas's: what is resolved and read
        self._box = self._drawn = None
        self._grids = {}  # (w, h) → (texture, depth, framebuffer), least recently used first
        if grid > 1:  # the box filter reads the grid's texture
            prog = ctx.program(vertex_shader=shaders.IMAGE_VS,
                               fragment_shader=shaders.GRID_RESOLVE_FS)
            prog["u_grid"].value, prog["u_s"].value = 0, grid
            self._box = (prog, ctx.vertex_array(prog, []))
            self.fbo = None
        else:
            self.color = ctx.renderbuffer(size, components, samples=samples, dtype="f4")
            self.depth = ctx.depth_renderbuffer(size, samples=samples)
            self.fbo = ctx.framebuffer([self.color], self.depth)
        self._resolved = {}  # (w, h) → (renderbuffer, framebuffer), least recently used first

    def _key(self, w, h):
        return (min(-(-w // RESOLVE_STEP) * RESOLVE_STEP, self.size[0]),
                min(-(-h // RESOLVE_STEP) * RESOLVE_STEP, self.size[1]))

    def drawing(self, w, h):
        """The framebuffer to draw the (w, h) canvas rectangle into, at the origin (with a
        grid, (w, h) times ``grid`` of its pixels)."""
        if self._box is None:
            return self.fbo
        key = self._key(w, h)
        entry = _cached(self._grids, key, lambda: self._grid_target(key))
        self._drawn = entry[0]
        return entry[2]

    def _grid_target(self, key):
        size = (key[0] * self.grid, key[1] * self.grid)
        tex = self.ctx.texture(size, self.components, dtype="f4")
        tex.filter = (self.ctx.NEAREST, self.ctx.NEAREST)
        depth = self.ctx.depth_renderbuffer(size)
        return tex, depth, self.ctx.framebuffer([tex], depth)

    def resolved(self, w, h):
        """The framebuffer holding the resolved (w, h) canvas rectangle at the origin (the
        one :meth:`drawing` gave, drawn)."""
        if self.samples == 0 and self._box is None:
            return self.fbo
        key = self._key(w, h)
        entry = _cached(self._resolved, key, lambda: self._resolve_target(key))
        if self._box is not None:
            entry[1].use()
            entry[1].viewport = (0, 0, w, h)
            self.ctx.disable(self.ctx.DEPTH_TEST | self.ctx.CULL_FACE)
            self._drawn.use(0)
            self._box[1].render(self.ctx.TRIANGLES, vertices=3)
            return entry[1]
        # Blits the origin-anchored min(src, dst) rectangle: exactly the sub-window drawn.
        self.ctx.copy_framebuffer(entry[1], self.fbo)
        return entry[1]

    def _resolve_target(self, key):
        rb = self.ctx.renderbuffer(key, self.components, dtype="f4")
        return rb, self.ctx.framebuffer([rb])

    def release(self):
        for cache in (self._resolved, self._grids):
            for objects in cache.values():
                for o in reversed(objects):
                    o.release()
            cache.clear()
        if self.fbo is not None:
            for o in (self.fbo, self.color, self.depth):
                o.release()
        for o in (self._box or ())[::-1]:
            o.release()


def _cached(cache, key, make):
    """``cache[key]``, made by ``make()`` when missing; the least recently used entry of
    more than RESOLVE_CACHE released (each entry a tuple of GL objects)."""
    entry = cache.pop(key, None)
    if entry is None:
        entry = make()
        if len(cache) >= RESOLVE_CACHE:
            for o in reversed(cache.pop(next(iter(cache)))):
                o.release()
    cache[key] = entry
    return entry
