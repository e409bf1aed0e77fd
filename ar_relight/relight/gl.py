"""The paper's lighting grid and per-vertex dot products as OpenGL 4.3 compute shaders.

The same computation as the CPU kernels, on the GPU through moderngl on a headless EGL
context (:mod:`ar_relight.core.gl`):

* *lighting*: for every lighting row k, ``L_k[t] = sum of weight * env[pixel]`` over the
  footprint entries of texel t (:func:`ar_relight.lighting.grid.integrate_footprints`), then
  its orthonormal 2D Haar in the Mallat layout (:func:`ar_relight.core.haar.haar2d`);
* *shading*: per vertex the four interpolated dot products with its sparse transfer, an open
  vertex's DC term, written in vertex order (:func:`ar_relight.relight.paper.dot_products`).

Convention
----------
*Gather, not scatter*: the CPU kernel adds each footprint entry into its texel; float atomics
are not core OpenGL (llvmpipe has none). The footprints are re-sorted once, at set-up, by
(row, texel), keeping the footprint order within a texel, so each invocation sums its own
texel's entries in that order, with a (row, texel) start table (K * N * N + 1 uint32).
*Haar in shared memory*: one work group per (row, channel) integrates its N x N image into
shared memory (16 KB at N = 64; above the 32 KB every GL 4.3 offers, a per-group image in a
storage buffer) and transforms it level by level between barriers, in place: the averages
of level s stay at stride N / s, the details go straight to their Mallat positions.
*Where the coefficients live*: on the GPU, in one of two buffers used in turn, as the CPU
relighter's two lightings (a lighting stays valid until the call after next); only the
(V, 3) dot products come back (:meth:`GLGridShader.read_lighting` reads the ~65 MB array,
for tests). 16-bit tables (pixels, transfer indices) are uploaded as they are, two per 32-bit
word.

Threads
-------
An OpenGL context is current on one thread at a time. Every method makes the shader's context
current on the calling thread on entry and releases it on return (``with ctx:``, as the
renderer does), so a shader built on one thread may be used on another (the lighting
worker's). Calls from several threads at once are serialised by a lock (a budget change from
the viewer's thread while the worker shades, say); methods are not reentrant.
"""

import functools
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ar_relight.core.errors import ParameterError
from ar_relight.core.gl import COMPUTE_VERSION, GLUnavailable, create_context, describe
from ar_relight.core.validate import check_array

_LIGHTING_CS = """
#version 430
// Defined before this text: N (hemisphere side), NN (N * N), LOCAL (work-group size),
// PIXEL16 (pixels stored as 16-bit pairs), IMG_SHARED (the image fits shared memory).
// One work group per lighting row k (gl_WorkGroupID.x) and colour channel ch (.y).
layout(local_size_x = LOCAL) in;

// binding 0: uint[K * NN + 1]; the entries of row k's texel t are
//            texel_start[k * NN + t] .. texel_start[k * NN + t + 1] - 1
layout(std430, binding = 0) readonly buffer TexelStart { uint texel_start[]; };
// binding 1: each entry's pixel, the flattened (h, 2h) map index; with PIXEL16 two uint16
//            per uint (entry e in bits 16 (e & 1) .. 16 (e & 1) + 15), else one uint each
layout(std430, binding = 1) readonly buffer Pixel { uint fp_pixel[]; };
// binding 2: float[E], each entry's weight: solid angle x cos, sr
layout(std430, binding = 2) readonly buffer Weight { float fp_weight[]; };
// binding 3: float[P * 3], the resampled map's radiance, RGB interleaved
layout(std430, binding = 3) readonly buffer Env { float env[]; };
// binding 4: float[K * NN * 3], out: row k's Haar coefficients at (k * NN + Mallat index) * 3
//            + ch, the layout of the CPU's (K, N * N, 3) array
layout(std430, binding = 4) writeonly buffer Coef { float coef[]; };

#ifdef IMG_SHARED
shared float img[NN];
#define IMG(i) img[i]
#define SYNC() memoryBarrierShared(); barrier()
#else
// binding 5: float[K * 3 * NN], scratch: the image of work group (k, ch) at (k * 3 + ch) * NN
layout(std430, binding = 5) coherent buffer Scratch { float scratch[]; };
#define IMG(i) scratch[img_base + (i)]
#define SYNC() memoryBarrierBuffer(); barrier()
#endif

uint pixel_at(uint e) {
#ifdef PIXEL16
    return (fp_pixel[e >> 1] >> ((e & 1u) << 4)) & 0xFFFFu;
#else
    return fp_pixel[e];
#endif
}

void main() {
    uint k = gl_WorkGroupID.x, ch = gl_WorkGroupID.y, lid = gl_LocalInvocationIndex;
    uint base = k * NN;
#ifndef IMG_SHARED
    uint img_base = (k * 3u + ch) * NN;
#endif
    // Integration: each invocation sums its texels' entries, in footprint order.
    for (uint t = lid; t < NN; t += LOCAL) {
        float s = 0.0;
        uint end = texel_start[base + t + 1u];
        for (uint e = texel_start[base + t]; e < end; ++e)
            s += fp_weight[e] * env[pixel_at(e) * 3u + ch];
        IMG(t) = s;
    }
    SYNC();
    // Haar, one level per pass: the averages of this level sit at stride st; each 2 x 2 block
    // (a b / c d) leaves its average (a+b+c+d)/2 in a's place, its details at their Mallat
    // positions, as the CPU kernel (same expressions, same order).
    for (uint st = 1u; st < N; st *= 2u) {
        uint h = N / (2u * st);  // blocks per side at this level
        for (uint b = lid; b < h * h; b += LOCAL) {
            uint r = b / h, c = b - r * h;
            uint top = 2u * r * st * N + 2u * c * st;
            float a = IMG(top), bb = IMG(top + st);
            float cc = IMG(top + st * N), d = IMG(top + st * N + st);
            IMG(top) = (a + bb + cc + d) * 0.5;
            coef[(base + r * N + h + c) * 3u + ch] = (a - bb + cc - d) * 0.5;
            coef[(base + (h + r) * N + c) * 3u + ch] = (a + bb - cc - d) * 0.5;
            coef[(base + (h + r) * N + h + c) * 3u + ch] = (a - bb - cc + d) * 0.5;
        }
        SYNC();
    }
    if (lid == 0u)
        coef[base * 3u + ch] = IMG(0u);
}
"""

_SHADE_CS = """
#version 430
// Defined before this text: N, NN, LOCAL, V (entries = vertices).
// One invocation per entry v of the shading order (vertices sorted by grid cell).
layout(local_size_x = LOCAL) in;

// binding 0: uint[V + 1]; entry v's transfer coefficients are tr_start[v] .. tr_start[v+1] - 1
layout(std430, binding = 0) readonly buffer TrStart { uint tr_start[]; };
// binding 1: each coefficient's position in the flattened N x N Mallat layout, two uint16 per
//            uint (coefficient e in bits 16 (e & 1) .. 16 (e & 1) + 15)
layout(std430, binding = 1) readonly buffer TrIndex { uint tr_index[]; };
// binding 2: float[nnz], the coefficients (dimensionless)
layout(std430, binding = 2) readonly buffer TrValue { float tr_value[]; };
// binding 3: uint[V], 1 where entry v's hemisphere is fully open (only the DC term N)
layout(std430, binding = 3) readonly buffer TrOpen { uint tr_open[]; };
// binding 4: ivec4[V], the four lighting rows entry v blends
layout(std430, binding = 4) readonly buffer Rows { ivec4 rows[]; };
// binding 5: vec4[V], their bilinear weights
layout(std430, binding = 5) readonly buffer Weights { vec4 weights[]; };
// binding 6: uint[V], the vertex of entry v
layout(std430, binding = 6) readonly buffer Order { uint order[]; };
// binding 7: float[K * NN * 3], the lighting's coefficients (written by the lighting shader)
layout(std430, binding = 7) readonly buffer Coef { float coef[]; };
// binding 8: float[V * 3], out: <V_v, L> of vertex order[v] at order[v] * 3, RGB
layout(std430, binding = 8) writeonly buffer Out { float radiance[]; };

vec3 lit(int row, uint i) {
    uint a = (uint(row) * NN + i) * 3u;
    return vec3(coef[a], coef[a + 1u], coef[a + 2u]);
}

void main() {
    uint v = gl_GlobalInvocationID.x;
    if (v >= V)
        return;
    ivec4 r = rows[v];
    vec4 w = weights[v];
    vec3 s;
    if (tr_open[v] != 0u) {
        s = float(N) * (w.x * lit(r.x, 0u) + w.y * lit(r.y, 0u) + w.z * lit(r.z, 0u)
                        + w.w * lit(r.w, 0u));
    } else {
        // The four dot products apart, blended at the end, as the CPU kernel.
        vec3 a0 = vec3(0.0), a1 = vec3(0.0), a2 = vec3(0.0), a3 = vec3(0.0);
        uint end = tr_start[v + 1u];
        for (uint e = tr_start[v]; e < end; ++e) {
            uint i = (tr_index[e >> 1] >> ((e & 1u) << 4)) & 0xFFFFu;
            float c = tr_value[e];
            a0 += c * lit(r.x, i);
            a1 += c * lit(r.y, i);
            a2 += c * lit(r.z, i);
            a3 += c * lit(r.w, i);
        }
        s = w.x * a0 + w.y * a1 + w.z * a2 + w.w * a3;
    }
    uint o = order[v] * 3u;
    radiance[o] = s.x;
    radiance[o + 1u] = s.y;
    radiance[o + 2u] = s.z;
}
"""

# 256 invocations per lighting work group: N * N / 256 = 16 texels each at N = 64, and the
# last Haar levels (fewer blocks than invocations) are a few idle passes.
_LIGHTING_LOCAL = 256
_SHADE_LOCAL = 64
# Every OpenGL 4.3 offers at least this much shared memory per work group.
_SHARED_MIN_BYTES = 32768


@dataclass
class GLLighting:
    """A lighting computed by :meth:`GLGridShader.lighting`: its coefficients stay on the GPU,
    in buffer ``slot``, valid until the call after next (``version`` tells)."""

    slot: int
    version: int
    timings_ms: dict = field(default_factory=dict)


def _gl(method):
    """Run a method with the shader's context current on the calling thread, released after
    (module's Threads)."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with self._lock:
            if self._ctx is None:
                raise ParameterError("shader", "used after release()")
            with self._ctx:
                return method(self, *args, **kwargs)

    return wrapper


def _words16(a):
    """A uint16 array laid out as uint32 words, two per word (little-endian: element 2i in
    the low half), padded to a whole word."""
    a = np.ascontiguousarray(a, np.uint16)
    return np.concatenate([a, np.zeros(1, np.uint16)]) if len(a) % 2 else a


def _u32(a):
    return np.ascontiguousarray(a, np.uint32)


def sort_by_texel(footprints, res):
    """The footprints re-sorted by (row, texel), the pixel order kept within a texel.

    Returns ``texel_start`` (K * N * N + 1,) int64 (the entries of row k's texel t are
    ``texel_start[k * N * N + t]`` to the next start), ``pixel`` (E,) and ``weight`` (E,) in
    the dtypes of ``footprints``.
    """
    fp, nn = footprints, res * res
    k_n = len(fp.offsets) - 1
    starts = np.empty(k_n * nn + 1, np.int64)
    starts[0] = 0
    pixel, weight = np.empty(fp.pixel.shape, fp.pixel.dtype), np.empty(fp.weight.shape,
                                                                        np.float32)
    for k in range(k_n):
        lo, hi = int(fp.offsets[k]), int(fp.offsets[k + 1])
        tex = fp.texel[lo:hi]
        perm = lo + np.argsort(tex, kind="stable")  # a radix sort for uint16
        pixel[lo:hi], weight[lo:hi] = fp.pixel[perm], fp.weight[perm]
        starts[k * nn + 1:(k + 1) * nn + 1] = lo + np.cumsum(np.bincount(tex, minlength=nn))
    return starts, pixel, weight


def _check_range(name, a, hi):
    """Refuse values a shader would read out of range with (GPU reads are not checked)."""
    if len(a) and (int(a.min()) < 0 or int(a.max()) >= hi):
        raise ParameterError(name, f"values must lie in [0, {hi}), got "
                                   f"{int(a.min())}..{int(a.max())}")


def _check_transfer(transfer, res, n_vertices):
    if transfer.res != res or transfer.n_vertices != n_vertices:
        raise ParameterError("transfer", f"has {transfer.n_vertices} vertices at N = "
                                         f"{transfer.res}, expected {n_vertices} at N = {res}")
    check_array("transfer.offsets", transfer.offsets, (n_vertices + 1,))
    if len(transfer.index) != len(transfer.value) or transfer.offsets[-1] != len(
            transfer.value):
        raise ParameterError("transfer", f"offsets end at {transfer.offsets[-1]} for "
                                         f"{len(transfer.index)} indices and "
                                         f"{len(transfer.value)} values")
    _check_range("transfer.index", transfer.index, res * res)


def _check_tables(footprints, res, n_pixels, transfer, rows, weights, order):
    fp, v = footprints, transfer.n_vertices
    _check_range("footprints.pixel", fp.pixel, n_pixels)
    _check_range("footprints.texel", fp.texel, res * res)
    _check_transfer(transfer, res, v)
    rows = check_array("rows", rows, (v, 4))
    check_array("weights", weights, (v, 4))
    _check_range("rows", rows.reshape(-1), len(fp.offsets) - 1)
    _check_range("order", check_array("order", order, (v,)), v)


def buffer_sizes(footprints, res, n_vertices, nnz):
    """Bytes of each storage buffer of a :class:`GLGridShader`, by what it holds."""
    e, k_nn, v = len(footprints.weight), (len(footprints.offsets) - 1) * res * res, n_vertices
    sizes = {"texel starts": 4 * (k_nn + 1),
             "footprint pixels": (2 if footprints.pixel.dtype == np.uint16 else 4) * e,
             "footprint weights": 4 * e, "lighting coefficients": 12 * k_nn,
             "transfer coefficients": 4 * nnz, "transfer indices": 2 * nnz,
             "interpolation rows": 16 * v, "radiance": 12 * v}
    if res * res * 4 > _SHARED_MIN_BYTES:
        sizes["Haar images"] = 12 * k_nn
    return sizes


class GLGridShader:
    """The paper's lighting grid and per-vertex dot products on the GPU, made once per mesh.

    Parameters
    ----------
    footprints : :class:`ar_relight.lighting.grid.Footprints` of the K lighting rows.
    res : N, the hemisphere side the footprints and the transfer use.
    n_pixels : P, pixels of the resampled map the footprints index (2 env_height²).
    transfer : the transfer in shading order (:class:`ar_relight.relight.paper.Reordered`:
        ``offsets``, ``index`` uint16, ``value``, ``open``, ``res``, ``n_vertices``).
    rows : (V, 4) int32, the lighting rows each entry blends; weights : (V, 4) float32, their
        bilinear weights; order : (V,) int, the vertex of each entry.
    debug : check ``ctx.error`` after every dispatch (raises ``RuntimeError``).
    require : the OpenGL version asked of EGL (430, 4.3, by default: compute shaders).

    Raises
    ------
    GLUnavailable
        No OpenGL >= ``require`` context with compute shaders, or a table larger than this
        OpenGL's limits (shader storage block size, work groups per dispatch), found before
        anything is uploaded: fall back to the CPU.

    Attributes
    ----------
    device : str, the renderer and OpenGL version the shaders run on.
    upload_s : float, seconds the set-up took (sorting and uploading the tables, compiling).

    The context is made here and is current on no thread between calls (module's Threads).
    """

    def __init__(self, footprints, res, n_pixels, transfer, rows, weights, order, *,
                 debug=False, require=COMPUTE_VERSION):
        _check_tables(footprints, res, n_pixels, transfer, rows, weights, order)
        self.res, self.n_pixels, self.debug = int(res), int(n_pixels), bool(debug)
        self.n_rows, self.n_vertices = len(footprints.offsets) - 1, transfer.n_vertices
        self._ctx, self._bufs, self._progs = None, {}, {}
        self._lock = threading.Lock()
        self._slots, self._versions, self._next = [], [0, 0], 0
        self._ctx = create_context(require, compute=True)
        try:
            with self._ctx:
                self._check_limits(buffer_sizes(footprints, res, self.n_vertices,
                                                len(transfer.value)))
                t0 = time.perf_counter()
                self._upload_footprints(footprints)
                self._upload_transfer(transfer)
                self._upload_interpolation(rows, weights, order)
                self._slots = [self._buffer(self.n_rows * res * res * 12)
                               for _ in range(2)]
                self._bufs["out"] = self._buffer(self.n_vertices * 12)
                self._compile()
                self.upload_s = time.perf_counter() - t0
                self.device = describe(self._ctx)
        except BaseException:
            self.release()
            raise

    @classmethod
    def from_relighter(cls, relighter, *, debug=False):
        """The shader of a :class:`~ar_relight.relight.paper.GridRelighter`: its grid's
        footprints, its sorted transfer and interpolation tables."""
        g = relighter.grid
        return cls(g.footprints, g.res, 2 * g.env_height ** 2, relighter.sorted,
                   relighter.rows, relighter.weights, relighter.order, debug=debug)

    # -- set-up (context current) ------------------------------------------------------------

    def _check_limits(self, sizes):
        """Refuse, as :class:`GLUnavailable`, a set-up beyond this OpenGL's limits: a buffer
        above the shader storage block size (a shader could not address it) or 32-bit
        indices, more work groups than one dispatch takes."""
        info = self._ctx.info
        block = int(info["GL_MAX_SHADER_STORAGE_BLOCK_SIZE"])
        for what, size in sizes.items():
            if size > block:
                raise GLUnavailable(f"the {what} need {size / 1e6:.0f} MB, above this "
                                    f"OpenGL's shader storage limit of {block / 1e6:.0f} MB")
            if size // 4 >= 1 << 32:  # the shaders index 4-byte words with 32-bit uints
                raise GLUnavailable(f"the {what} need {size / 1e9:.1f} GB, beyond 32-bit "
                                    f"indices")
        groups = int(info["GL_MAX_COMPUTE_WORK_GROUP_COUNT"][0])
        for what, n, per_group in (("lighting rows", self.n_rows, 1),
                                   ("vertices", self.n_vertices, _SHADE_LOCAL)):
            if -(-n // per_group) > groups:
                raise GLUnavailable(f"{n} {what} exceed this OpenGL's {groups} work groups "
                                    f"per dispatch")

    def _buffer(self, data_or_size):
        """A storage buffer holding an array's bytes, or of that many bytes uninitialised (4
        at least: OpenGL has no empty buffers)."""
        if isinstance(data_or_size, int):
            return self._ctx.buffer(reserve=max(data_or_size, 4))
        data = np.ascontiguousarray(data_or_size)
        return self._ctx.buffer(data if data.nbytes else b"\0" * 4)

    def _upload_footprints(self, footprints):
        starts, pixel, weight = sort_by_texel(footprints, self.res)
        self._pixel16 = pixel.dtype == np.uint16
        self._bufs.update(texel_start=self._buffer(_u32(starts)),
                          pixel=self._buffer(_words16(pixel) if self._pixel16 else _u32(pixel)),
                          weight=self._buffer(weight), env=self._buffer(self.n_pixels * 12))
        if self.res * self.res * 4 > _SHARED_MIN_BYTES:
            self._bufs["scratch"] = self._buffer(self.n_rows * 3 * self.res ** 2 * 4)

    def _upload_transfer(self, transfer):
        for name in ("tr_start", "tr_index", "tr_value", "tr_open"):
            if name in self._bufs:
                self._bufs.pop(name).release()
        self._bufs.update(tr_start=self._buffer(_u32(transfer.offsets)),
                          tr_index=self._buffer(_words16(transfer.index)),
                          tr_value=self._buffer(np.asarray(transfer.value, np.float32)),
                          tr_open=self._buffer(_u32(transfer.open)))

    def _upload_interpolation(self, rows, weights, order):
        self._bufs.update(rows=self._buffer(np.asarray(rows, np.int32)),
                          weights=self._buffer(np.asarray(weights, np.float32)),
                          order=self._buffer(_u32(order)))

    def _compile(self):
        n = self.res
        common = f"#define N {n}u\n#define NN {n * n}u\n"
        light = common + f"#define LOCAL {_LIGHTING_LOCAL}u\n"
        light += "#define PIXEL16\n" if self._pixel16 else ""
        light += "#define IMG_SHARED\n" if "scratch" not in self._bufs else ""
        shade = common + f"#define LOCAL {_SHADE_LOCAL}u\n#define V {self.n_vertices}u\n"
        self._progs = {"lighting": self._ctx.compute_shader(_with_defines(_LIGHTING_CS, light)),
                       "shade": self._ctx.compute_shader(_with_defines(_SHADE_CS, shade))}

    # -- work --------------------------------------------------------------------------------

    def _check_error(self, what):
        if self.debug:
            err = self._ctx.error
            if err != "GL_NO_ERROR":
                raise RuntimeError(f"OpenGL error {err} after {what}")

    @_gl
    def lighting(self, small_env, wait=False):
        """Integrate and Haar-transform every lighting row of a map, on the GPU.

        ``small_env``: (P, 3) float32, the map resampled to the footprints' env_height and
        flattened (:func:`ar_relight.lighting.grid.resample_env`, ``PreparedMap.small``).
        ``wait``: wait for the GPU to finish (for timing; shading waits anyway).
        Returns a :class:`GLLighting`, valid until the call after next.
        """
        small_env = check_array("small_env", small_env, (self.n_pixels, 3))
        t0 = time.perf_counter()
        slot = self._next
        self._next = 1 - slot
        b = self._bufs
        b["env"].write(np.ascontiguousarray(small_env, np.float32))
        for i, name in enumerate(("texel_start", "pixel", "weight", "env")):
            b[name].bind_to_storage_buffer(i)
        self._slots[slot].bind_to_storage_buffer(4)
        if "scratch" in b:
            b["scratch"].bind_to_storage_buffer(5)
        self._progs["lighting"].run(self.n_rows, 3)
        self._ctx.memory_barrier()
        self._check_error("the lighting dispatch")
        t = {"dispatch": (time.perf_counter() - t0) * 1e3}
        if wait:
            self._ctx.finish()
            t["gpu"] = (time.perf_counter() - t0) * 1e3
        self._versions[slot] += 1
        return GLLighting(slot, self._versions[slot], t)

    def _check_valid(self, lighting):
        if not isinstance(lighting, GLLighting) or lighting.slot not in (0, 1) or \
                self._versions[lighting.slot] != lighting.version:
            raise ParameterError("lighting", "is not a current lighting of this shader (a "
                                             "lighting stays valid until the call after next)")

    @_gl
    def shade(self, lighting, out=None):
        """The interpolated dot products <V_v, L> (V, 3) float32 in vertex order (without the
        albedo), as :func:`ar_relight.relight.paper.dot_products`; into ``out`` when given
        ((V, 3) float32, C-contiguous)."""
        self._check_valid(lighting)
        out = np.empty((self.n_vertices, 3), np.float32) if out is None else check_array(
            "out", out, (self.n_vertices, 3), dtype=np.float32)
        if not out.flags.c_contiguous:
            raise ParameterError("out", "must be C-contiguous (the radiance is read into it)")
        b = self._bufs
        for i, name in enumerate(("tr_start", "tr_index", "tr_value", "tr_open", "rows",
                                  "weights", "order")):
            b[name].bind_to_storage_buffer(i)
        self._slots[lighting.slot].bind_to_storage_buffer(7)
        b["out"].bind_to_storage_buffer(8)
        self._progs["shade"].run(-(-self.n_vertices // _SHADE_LOCAL))
        self._ctx.memory_barrier()
        self._check_error("the shading dispatch")
        b["out"].read_into(out)
        return out

    @_gl
    def read_lighting(self, lighting):
        """The coefficients of a lighting, read back: (K, N * N, 3) float32 (the CPU's
        ``Lighting.coefficients``; ~65 MB at G = 32, N = 64: for tests, not every frame)."""
        self._check_valid(lighting)
        raw = self._slots[lighting.slot].read()
        return np.frombuffer(raw, np.float32).reshape(self.n_rows, self.res ** 2, 3).copy()

    @_gl
    def set_transfer(self, transfer):
        """Shade with another transfer of the same vertices in the same order (a truncated
        one: ``GridRelighter.set_transfer_coeffs``). Lightings stay valid."""
        _check_transfer(transfer, self.res, self.n_vertices)
        nnz = len(transfer.value)
        self._check_limits({"transfer coefficients": 4 * nnz, "transfer indices": 2 * nnz})
        self._upload_transfer(transfer)

    @property
    def context(self):
        """The ``moderngl.Context`` (for error checks in tests), None after :meth:`release`;
        current only inside ``with shader.context:``."""
        return self._ctx

    def release(self):
        """Free the buffers, programs and context (idempotent)."""
        with self._lock:
            if self._ctx is None:
                return
            with self._ctx:
                for obj in [*self._bufs.values(), *self._slots, *self._progs.values()]:
                    obj.release()
            self._bufs, self._slots, self._progs = {}, [], {}
            self._ctx.release()
            self._ctx = None


def _with_defines(source, defines):
    """The shader text with ``defines`` right after its ``#version`` line."""
    head, rest = source.lstrip().split("\n", 1)
    return f"{head}\n{defines}{rest}"
