"""numba kernels of the lighting stage: texel footprints, their integration, 2D Haar.

Every kernel runs over normals in parallel; the arrays crossing into them are float32 (radiance,
weights) and int32/uint16 (indices), cast once by the callers.

Importing this module imports numba (about half a second): the lighting stage imports it when
a kernel is first needed. The kernels are module-level functions, compiled once and cached in
the user's cache folder (:mod:`ar_relight.core.numba_cache`, which says why no kernel may
close over another).

*Four-wide vectors*: an RGB texel is one ``f32x4`` value (lanes R, G, B and a fourth, 0 or
ignored), loaded, multiplied-added and stored as one SSE operation. numba ships with LLVM's
SLP vectoriser off (numba issue #8705, a miscompilation), so three scalar channels stay three
scalar loads and FMAs however they are written; the ``v_*`` intrinsics below emit the vector
operations explicitly and touch nothing else. Arrays of RGB rows (n, 3) are read and written
through masked loads and stores of lanes 0..2 (``v_load3``, ``v_store3``), so the public
(K, N*N, 3) layout is kept at the speed of a padded one (measured equal); the kernels' own
scratch buffers and the integration's map are (n, 4). The inner loops index entries with
unsigned integers: with a signed index numba adds a negative-index wrap-around to every
access (measured on one thread, torus knot: the integration 34 -> 24 ms without it).
"""

import numpy as np
from llvmlite import ir

from ar_relight.core.numba_cache import numba

nb = numba()  # before any decorator: the cache locator is chosen when a kernel is made

_types = nb.core.types
_cgutils = nb.core.cgutils
_VEC = ir.VectorType(ir.FloatType(), 4)
_I32 = ir.IntType(32)
_MASK3 = ir.Constant(ir.VectorType(ir.IntType(1), 4), [1, 1, 1, 0])


class F32x4(_types.Type):
    """Four float32 lanes in one SSE register (LLVM ``<4 x float>``)."""

    def __init__(self):
        super().__init__(name="f32x4")


f32x4 = F32x4()


@nb.extending.register_model(F32x4)
class _F32x4Model(nb.core.datamodel.models.PrimitiveModel):
    def __init__(self, dmm, fe_type):
        super().__init__(dmm, fe_type, _VEC)


def _is_rows(arr):
    """A C-contiguous 2-D float32 array: rows of 3 or 4 lanes."""
    return (isinstance(arr, _types.Array) and arr.ndim == 2 and arr.layout == "C"
            and arr.dtype == _types.float32)


def _row_pointer(context, builder, sig, args, lanes):
    """Pointer to row ``args[1]`` of the 2-D array ``args[0]`` of ``lanes`` floats per row,
    as ``<4 x float>*``: data + i * lanes (a constant stride, so no multiply by the array's
    runtime shape; the row width is the caller's contract, as the docstrings say)."""
    i = context.cast(builder, args[1], sig.args[1], _types.intp)
    ary = context.make_array(sig.args[0])(context, builder, args[0])
    step = builder.mul(i, ir.Constant(i.type, lanes))
    return builder.bitcast(builder.gep(ary.data, [step]), _VEC.as_pointer())


def _splat(builder, s):
    v = builder.insert_element(ir.Constant(_VEC, ir.Undefined), s, ir.Constant(_I32, 0))
    return builder.shuffle_vector(v, ir.Constant(_VEC, ir.Undefined),
                                  ir.Constant(ir.VectorType(_I32, 4), [0, 0, 0, 0]))


def _f32(context, builder, sig, args, k):
    return context.cast(builder, args[k], sig.args[k], _types.float32)


@nb.extending.intrinsic
def v_zero(typingctx):
    """(0, 0, 0, 0)."""
    def codegen(context, builder, sig, args):
        return ir.Constant(_VEC, [0.0] * 4)

    return f32x4(), codegen


@nb.extending.intrinsic
def v_load(typingctx, arr, i):
    """Row i of an (n, 4) float32 array."""
    if not _is_rows(arr):
        return None

    def codegen(context, builder, sig, args):
        return builder.load(_row_pointer(context, builder, sig, args, 4), align=4)

    return f32x4(arr, i), codegen


@nb.extending.intrinsic
def v_store(typingctx, arr, i, v):
    """Row i of an (n, 4) float32 array = v."""
    if not _is_rows(arr):
        return None

    def codegen(context, builder, sig, args):
        builder.store(args[2], _row_pointer(context, builder, sig, args, 4), align=4)
        return context.get_dummy_value()

    return _types.none(arr, i, v), codegen


def _declare(builder, name, ret, argtys):
    """The LLVM intrinsic ``name`` (its type suffixes included) in the kernel's module."""
    return _cgutils.get_or_insert_function(builder.module, ir.FunctionType(ret, argtys), name)


@nb.extending.intrinsic
def v_load3(typingctx, arr, i):
    """Row i of an (n, 3) float32 array, lane 3 = 0 (a masked load: nothing beyond the row's
    three floats is read, so the last row of an array is safe)."""
    if not _is_rows(arr):
        return None

    def codegen(context, builder, sig, args):
        fn = _declare(builder, "llvm.masked.load.v4f32.p0", _VEC,
                      [_VEC.as_pointer(), _I32, _MASK3.type, _VEC])
        return builder.call(fn, [_row_pointer(context, builder, sig, args, 3),
                                 ir.Constant(_I32, 4), _MASK3, ir.Constant(_VEC, [0.0] * 4)])

    return f32x4(arr, i), codegen


@nb.extending.intrinsic
def v_store3(typingctx, arr, i, v):
    """Row i of an (n, 3) float32 array = lanes 0..2 of v (a masked store: the next row's
    first float is not touched)."""
    if not _is_rows(arr):
        return None

    def codegen(context, builder, sig, args):
        fn = _declare(builder, "llvm.masked.store.v4f32.p0", ir.VoidType(),
                      [_VEC, _VEC.as_pointer(), _I32, _MASK3.type])
        builder.call(fn, [args[2], _row_pointer(context, builder, sig, args, 3),
                          ir.Constant(_I32, 4), _MASK3])
        return context.get_dummy_value()

    return _types.none(arr, i, v), codegen


@nb.extending.intrinsic
def v_fma(typingctx, acc, s, v):
    """acc + s * v, s a scalar (cast to float32), one rounding per lane."""
    def codegen(context, builder, sig, args):
        fn = _declare(builder, "llvm.fma.v4f32", _VEC, [_VEC] * 3)
        return builder.call(fn, [_splat(builder, _f32(context, builder, sig, args, 1)),
                                 args[2], args[0]])

    return f32x4(acc, s, v), codegen


@nb.extending.intrinsic
def v_add(typingctx, a, b):
    """a + b."""
    def codegen(context, builder, sig, args):
        return builder.fadd(args[0], args[1])

    return f32x4(a, b), codegen


@nb.extending.intrinsic
def v_sub(typingctx, a, b):
    """a - b."""
    def codegen(context, builder, sig, args):
        return builder.fsub(args[0], args[1])

    return f32x4(a, b), codegen


@nb.extending.intrinsic
def v_mul(typingctx, a, s):
    """a * s, s a scalar (cast to float32)."""
    def codegen(context, builder, sig, args):
        return builder.fmul(args[0], _splat(builder, _f32(context, builder, sig, args, 1)))

    return f32x4(a, s), codegen


@nb.extending.intrinsic
def v_lane(typingctx, a, k):
    """Lane k of a, float32."""
    def codegen(context, builder, sig, args):
        k = context.cast(builder, args[1], sig.args[1], _types.int32)
        return builder.extract_element(args[0], k)

    return _types.float32(a, k), codegen


@nb.njit(inline="always")
def _texel(r, d0, d1, d2, res):
    x = r[0, 0] * d0 + r[0, 1] * d1 + r[0, 2] * d2
    y = r[1, 0] * d0 + r[1, 1] * d1 + r[1, 2] * d2
    z = r[2, 0] * d0 + r[2, 1] * d1 + r[2, 2] * d2
    s = abs(x) + abs(y) + z
    u = (x + y) / s
    v = (x - y) / s
    col = min(max(int((u + 1.0) * 0.5 * res), 0), res - 1)
    row = min(max(int((v + 1.0) * 0.5 * res), 0), res - 1)
    return z, row * res + col


@nb.njit(parallel=True, nogil=True, cache=True)
def count(frames, centre, reach, sub_dir, res):
    k_n, p_n, s_n = frames.shape[0], sub_dir.shape[0], sub_dir.shape[1]
    counts = np.zeros(k_n, np.int64)
    for k in nb.prange(k_n):
        r = frames[k]
        seen = np.empty(s_n, np.int64)
        c = 0
        for p in range(p_n):
            nz = r[2, 0] * centre[p, 0] + r[2, 1] * centre[p, 1] + r[2, 2] * centre[p, 2]
            if nz < -reach[p]:
                continue  # the whole pixel is below this horizon
            m = 0
            for s in range(s_n):
                z, t = _texel(r, sub_dir[p, s, 0], sub_dir[p, s, 1], sub_dir[p, s, 2], res)
                if z <= 0.0:
                    continue
                new = True
                for q in range(m):
                    if seen[q] == t:
                        new = False
                        break
                if new:
                    seen[m] = t
                    m += 1
            c += m
        counts[k] = c
    return counts


@nb.njit(parallel=True, nogil=True, cache=True)
def fill(frames, centre, reach, sub_dir, sub_omega, res, offsets, pix, tex, wgt):
    k_n, p_n, s_n = frames.shape[0], sub_dir.shape[0], sub_dir.shape[1]
    for k in nb.prange(k_n):
        r = frames[k]
        seen = np.empty(s_n, np.int64)
        acc = np.empty(s_n, np.float64)
        e = offsets[k]
        for p in range(p_n):
            nz = r[2, 0] * centre[p, 0] + r[2, 1] * centre[p, 1] + r[2, 2] * centre[p, 2]
            if nz < -reach[p]:
                continue
            m = 0
            for s in range(s_n):
                z, t = _texel(r, sub_dir[p, s, 0], sub_dir[p, s, 1], sub_dir[p, s, 2], res)
                if z <= 0.0:
                    continue
                w = sub_omega[p, s] * z
                q = 0
                while q < m and seen[q] != t:
                    q += 1
                if q == m:
                    seen[m] = t
                    acc[m] = 0.0
                    m += 1
                acc[q] += w
            for q in range(m):
                pix[e] = p
                tex[e] = seen[q]
                wgt[e] = acc[q]
                e += 1


def footprint_kernels():
    """(count, fill) kernels that build the per-normal texel footprint lists.

    For normal k, every sub-sample s of environment pixel p with direction d (world frame)
    above the horizon of n_k lands in the hemisphere texel of R_k d; its weight is its solid
    angle times cos = n_k . d. Sub-samples of one pixel landing in one texel are merged, so the
    list holds one entry (pixel, texel, weight) per overlap.
    """
    return count, fill


_HALF = np.float32(0.5)  # a float32 constant: the Haar sums stay float32


@nb.njit(inline="always")
def _integrate(buf, lo, hi, pix, tex, wgt, env):
    """buf (N*N, 4) = sum of weight * env[pixel] per texel over entries lo:hi; env (P, 4)."""
    z = v_zero()
    for t in range(buf.shape[0]):
        v_store(buf, t, z)
    # An unsigned entry index: numba adds no negative-index wrap-around to every access.
    for e in range(np.uint64(lo), np.uint64(hi)):
        t = tex[e]
        v_store(buf, t, v_fma(v_load(buf, t), wgt[e], v_load(env, pix[e])))


@nb.njit(inline="always")
def _haar(src, nxt, dst, res):
    """One pass per level: each 2x2 block of the current averages (a b / c d) gives
    its average (a+b+c+d)/2 and the details (a-b+c-d)/2, (a+b-c-d)/2, (a-b-c+d)/2 at
    their Mallat positions: the row step then the column step of haar2d, fused. Reads
    src (N*N, 4) (compact s x s blocks, nxt the same size for the next level's), writes
    dst (N*N, 3), all three channels of a texel in one vector."""
    s = res
    while s > 1:
        h = s // 2
        for r in range(h):
            top, bot = (2 * r) * s, (2 * r + 1) * s
            for c in range(h):
                a = v_load(src, top + 2 * c)
                b = v_load(src, top + 2 * c + 1)
                cc = v_load(src, bot + 2 * c)
                d = v_load(src, bot + 2 * c + 1)
                apb, amb = v_add(a, b), v_sub(a, b)
                cpd, cmd = v_add(cc, d), v_sub(cc, d)
                v_store(nxt, r * h + c, v_mul(v_add(apb, cpd), _HALF))
                v_store3(dst, r * res + h + c, v_mul(v_add(amb, cmd), _HALF))
                v_store3(dst, (h + r) * res + c, v_mul(v_sub(apb, cpd), _HALF))
                v_store3(dst, (h + r) * res + h + c, v_mul(v_sub(amb, cmd), _HALF))
        src, nxt = nxt, src
        s = h
    v_store3(dst, 0, v_load(src, 0))


@nb.njit(parallel=True, nogil=True, cache=True)
def integrate(offsets, pix, tex, wgt, env, out):
    for k in nb.prange(out.shape[0]):
        buf = np.empty((out.shape[1], 4), np.float32)
        _integrate(buf, offsets[k], offsets[k + 1], pix, tex, wgt, env)
        o = out[k]
        for t in range(out.shape[1]):
            v_store3(o, t, v_load(buf, t))


@nb.njit(parallel=True, nogil=True, cache=True)
def haar(out, res):
    for k in nb.prange(out.shape[0]):
        o = out[k]
        a_buf = np.empty((res * res, 4), np.float32)
        for t in range(res * res):
            v_store(a_buf, t, v_load3(o, t))
        _haar(a_buf, np.empty_like(a_buf), o, res)


@nb.njit(parallel=True, nogil=True, cache=True)
def fused(offsets, pix, tex, wgt, env, out, res):
    for k in nb.prange(out.shape[0]):
        a_buf = np.empty((res * res, 4), np.float32)
        b_buf = np.empty((res * res, 4), np.float32)
        _integrate(a_buf, offsets[k], offsets[k + 1], pix, tex, wgt, env)
        _haar(a_buf, b_buf, out[k], res)


def lighting_kernels():
    """(integrate, haar, fused) kernels over out (K, N*N, 3) float32, the map ``env``
    (P, 4) float32 (RGB and a fourth lane, 0: see :func:`ar_relight.lighting.grid.padded`).

    ``integrate``: out[k, t] = sum of weight * env[pixel] over normal k's entries in texel t.
    ``haar``: in place, the orthonormal non-standard 2D Haar of each row, with the layout and
    steps of :func:`ar_relight.core.haar.haar2d` (row-major texels, Mallat layout).
    ``fused``: both per normal while its 64 KB image is still in cache (the fast path; the
    separate kernels exist to time the two stages apart).
    """
    return integrate, haar, fused


@nb.njit(parallel=True, nogil=True, cache=True)
def truncate(out, keep, lum):
    m = out.shape[1]
    for k in nb.prange(out.shape[0]):
        o = out[k]
        mag = np.abs(o[:, 0] * lum[0] + o[:, 1] * lum[1] + o[:, 2] * lum[2])
        thr = np.partition(mag, m - keep)[m - keep]
        above = 0
        for i in range(m):
            if mag[i] > thr:
                above += 1
        ties = keep - above
        for i in range(m):
            if mag[i] > thr:
                continue
            if mag[i] == thr and ties > 0:
                ties -= 1
                continue
            o[i, 0] = 0.0
            o[i, 1] = 0.0
            o[i, 2] = 0.0


def truncate_kernel():
    """truncate(out (K, M, 3), keep, luminance (3,)): per row, zero all but the ``keep``
    coefficients of largest |luminance| (ties at the threshold kept in index order)."""
    return truncate
