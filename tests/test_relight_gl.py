"""The paper's GPU path (OpenGL compute shaders) against the CPU kernels it reproduces.

Every comparison's tolerance is a float32 rounding bound with u = 2^-24 (the unit roundoff),
computed per value from float64 sums of the magnitudes involved, for either side's order of
summation (the shaders sum in footprint order, the CPU's fastmath dot kernel in its own):

* a texel: n positive terms w * L, summed in float32: |error| <= n u sum (n - 1 additions and
  the product's own rounding; a fused multiply-add only drops roundings);
* a Haar level: 3 additions and an exact halving per output, so <= 3 u times the sum of the
  operands' magnitudes halved, which for the non-negative images here is the block's next
  average; texel errors carry through the same halvings. Coefficient c of block average B:
  |error| <= (n_max + 3 L) u B over L levels;
* a dot product of n terms, four of them blended: <= (n + 4) u sum_j w_j sum_e |c_e L_je|.

Both sides err, so the tests allow twice each bound (plus a little slack in the counts).
"""

import threading

import numpy as np
import pytest

from ar_relight.core.errors import ParameterError, ShapeError
from ar_relight.core.gl import GLUnavailable, create_context, gl_compute_available
from ar_relight.lighting.grid import Footprints, integrate_footprints, resample_env
from ar_relight.prt.sparse import SparseTransfer
from ar_relight.relight.paper import GridRelighter, Reordered, dot_products

U = 2.0 ** -24


@pytest.fixture(scope="module")
def gl_ok():
    ok, reason = gl_compute_available()
    if not ok:
        pytest.skip(f"no OpenGL compute context: {reason}")
    return reason


def _cpu_lighting(footprints, small, res):
    """The CPU kernel's lighting, RGB: (K, N * N, 3) float32."""
    out = np.empty((len(footprints.offsets) - 1, res * res, 3), np.float32)
    integrate_footprints(footprints, small, res, out)
    return out[..., :3]


def _texel_sums64(footprints, small, res):
    """Float64 texel images (K, N, N, 3) and the largest entry count of any texel."""
    fp, nn = footprints, res * res
    k_n = len(fp.offsets) - 1
    owner = np.repeat(np.arange(k_n), np.diff(fp.offsets))
    key = owner * nn + fp.texel.astype(np.int64)
    terms = fp.weight.astype(np.float64)[:, None] * small.astype(np.float64)[fp.pixel]
    img = np.stack([np.bincount(key, terms[:, c], minlength=k_n * nn) for c in range(3)], -1)
    n_max = int(np.bincount(key, minlength=k_n * nn).max()) if len(key) else 0
    return img.reshape(k_n, res, res, 3), n_max


def _block_averages(img):
    """Per Haar coefficient (K, N * N, 3), the average of its block at its level (Mallat
    layout), from a non-negative (K, N, N, 3) image: what a coefficient's rounding scales
    with (module docstring)."""
    k_n, n = img.shape[:2]
    out = np.empty_like(img)
    a, s = img, n
    while s > 1:
        h = s // 2
        a = (a[:, 0::2, 0::2] + a[:, 0::2, 1::2] + a[:, 1::2, 0::2] + a[:, 1::2, 1::2]) / 2
        out[:, :h, h:s] = out[:, h:s, :h] = out[:, h:s, h:s] = a
        s = h
    out[:, 0, 0] = a[:, 0, 0]
    return out.reshape(k_n, n * n, 3)


def _check_lighting(got, footprints, small, res):
    want = _cpu_lighting(footprints, small, res)
    img, n_max = _texel_sums64(footprints, small, res)
    levels = int(np.log2(res))
    tol = 2 * (n_max + 3 * levels + 2) * U * _block_averages(img)
    assert got.shape == want.shape
    assert np.all(np.abs(got - want) <= tol), float(np.max(np.abs(got - want) - tol))
    # The bound means something: far below the coefficients' size (at most ~1.5e-4 of it,
    # with ~1,500 entries in a texel of the N = 2 case; ~1e-6 on the mesh).
    assert tol.max() <= 1e-3 * np.abs(want).max()
    return want


def _dot_bound(transfer, rows, weights, coef):
    """(V, 3) in shading order: the float64 sum_j w_j sum_e |c_e L_je| of each entry and its
    coefficient count (module docstring)."""
    res, v = transfer.res, transfer.n_vertices
    counts = np.diff(transfer.offsets)
    owner = np.repeat(np.arange(v), counts)
    lit = np.abs(coef.astype(np.float64))
    w = weights.astype(np.float64)
    per = sum(w[owner, j, None] * lit[rows[owner, j], transfer.index] for j in range(4))
    s = np.stack([np.bincount(owner, np.abs(transfer.value) * per[:, c], minlength=v)
                  for c in range(3)], -1)
    dc = res * sum(w[:, j, None] * lit[rows[:, j], 0] for j in range(4))
    s[transfer.open] = dc[transfer.open]
    return s, counts


def _check_shading(got, transfer, rows, weights, order, coef):
    want = dot_products(transfer, rows, weights, coef, order)[:, :3]
    s, counts = _dot_bound(transfer, rows, weights, coef)
    tol = np.empty_like(s)
    tol[order] = 2 * (counts[:, None] + 5) * U * s
    assert np.all(np.abs(got - want) <= tol), float(np.max(np.abs(got - want) - tol))
    assert tol.max() <= 1e-3 * np.abs(want).max()
    return want


def _no_gl_error(shader):
    with shader.context:
        assert shader.context.error == "GL_NO_ERROR"


def _in_thread(fn):
    """fn() run on a new thread; its result, or its exception raised here."""
    box = {}

    def run():
        try:
            box["out"] = fn()
        except BaseException as e:  # handed to the calling thread
            box["error"] = e

    t = threading.Thread(target=run)
    t.start()
    t.join()
    if "error" in box:
        raise box["error"]
    return box["out"]


# -- the paper's relighter on a small mesh ---------------------------------------------------

@pytest.fixture(scope="module")
def mesh_transfer(tmp_path_factory):
    """The sphere cluster (occluded and open vertices) and its transfer at N = 64."""
    from ar_relight.prt.mesh import load_mesh
    from ar_relight.prt.precompute import precompute

    mesh = load_mesh("sphere_cluster")
    tr = precompute(mesh, out=tmp_path_factory.mktemp("t") / "t.npz", workers=1).transfer
    assert tr.res == 64 and 0 < tr.open.sum() < tr.n_vertices
    return mesh, tr


def _relighter(mesh_transfer):
    """The paper's relighter of the cluster on an 8 x 8 grid in two charts."""
    mesh, tr = mesh_transfer
    return GridRelighter(tr, mesh.normals, mesh.albedo, grid=8, env_height=32, sources=0)


@pytest.fixture(scope="module")
def cluster(mesh_transfer):
    return _relighter(mesh_transfer)


def _room(h=32, seed=0):
    """A map with a bright lamp on a dim, uneven room: (h, 2h, 3) float32."""
    rng = np.random.default_rng(seed)
    env = rng.uniform(0.05, 1.0, (h, 2 * h, 3)).astype(np.float32)
    env[h // 4, h // 3] = (400.0, 300.0, 200.0)
    return env


def _shade_cluster(relighter, env, debug=True):
    from ar_relight.relight.gl import GLGridShader

    shader = GLGridShader.from_relighter(relighter, debug=debug)
    try:
        small = resample_env(env, relighter.grid.env_height)
        lit = shader.lighting(small)
        got = shader.read_lighting(lit), shader.shade(lit)
        _no_gl_error(shader)
        return small, got
    finally:
        shader.release()


def test_gl_lighting_and_shading_equal_the_cpu_kernels(gl_ok, cluster):
    r = cluster
    small, (coef, rad) = _shade_cluster(r, _room())
    _check_lighting(coef, r.grid.footprints, small, r.grid.res)
    # Shaded from the GL lighting, so only the dot products differ.
    want = _check_shading(rad, r.sorted, r.rows, r.weights, r.order, coef)
    assert want.min() >= 0 and want.max() > 1.0


def test_on_a_worker_thread_the_same_values(gl_ok, cluster):
    env = _room(seed=1)
    here = _shade_cluster(cluster, env)
    there = _in_thread(lambda: _shade_cluster(cluster, env))
    # Same shaders, same inputs, deterministic sums: the same bits.
    for a, b in zip(here[1], there[1], strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_shader_made_on_one_thread_works_on_another(gl_ok, cluster):
    from ar_relight.relight.gl import GLGridShader

    r = cluster
    small = resample_env(_room(seed=2), r.grid.env_height)
    shader = _in_thread(lambda: GLGridShader.from_relighter(r, debug=True))
    try:
        lit = shader.lighting(small)
        rad = shader.shade(lit)
        rad_there = _in_thread(lambda: shader.shade(lit))
        np.testing.assert_array_equal(rad, rad_there)
        _check_shading(rad, r.sorted, r.rows, r.weights, r.order, shader.read_lighting(lit))
    finally:
        shader.release()


def test_threads_at_once_are_serialised(gl_ok, cluster):
    """Several threads shading one lighting at the same time (and one swapping the transfer
    back and forth) all get the values of one thread alone."""
    from ar_relight.relight.gl import GLGridShader

    r = cluster
    shader = GLGridShader.from_relighter(r, debug=True)
    try:
        lit = shader.lighting(resample_env(_room(seed=5), r.grid.env_height))
        alone = shader.shade(lit)
        results, errors = [], []

        def shade():
            try:
                results.extend(shader.shade(lit) for _ in range(5))
            except BaseException as e:  # handed to the test's thread
                errors.append(e)

        def swap():
            try:
                for _ in range(5):
                    shader.set_transfer(r.sorted)
            except BaseException as e:
                errors.append(e)

        threads = [threading.Thread(target=f) for f in (shade, shade, shade, swap)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors, errors
        assert len(results) == 15
        for got in results:
            np.testing.assert_array_equal(got, alone)
    finally:
        shader.release()


def test_a_truncated_transfer_shades_as_on_the_cpu(gl_ok, mesh_transfer):
    """The paper's budget: set_transfer swaps the transfer, the lighting stays valid."""
    from ar_relight.relight.gl import GLGridShader

    r = _relighter(mesh_transfer)
    shader = GLGridShader.from_relighter(r, debug=True)
    try:
        lit = shader.lighting(resample_env(_room(seed=3), 32))
        coef = shader.read_lighting(lit)
        full = shader.shade(lit)
        r.set_transfer_coeffs(16)
        shader.set_transfer(r.sorted)
        cut = shader.shade(lit)
        _check_shading(cut, r.sorted, r.rows, r.weights, r.order, coef)
        assert np.abs(cut - full).max() > 1e-3 * full.max()  # the truncation shows
        _no_gl_error(shader)
    finally:
        shader.release()


# -- synthetic footprints and transfers ------------------------------------------------------

def _synthetic(res, n_rows, n_pixels, pixel_dtype, n_vertices=300, seed=0):
    """Random footprints (rows of 0..3000 entries, texels with up to ~dozens of entries, none
    in others) and a random sorted transfer (open, blocked and sparse vertices)."""
    rng = np.random.default_rng(seed)
    nn = res * res
    counts = rng.integers(0, 3000, n_rows)
    counts[0] = 0  # a row with no entry: all zero
    offsets = np.zeros(n_rows + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    e = int(offsets[-1])
    hot = rng.integers(0, nn, max(nn // 8, 1))  # texels many entries fall in
    texel = np.where(rng.random(e) < 0.5, rng.choice(hot, e), rng.integers(0, nn, e))
    fp = Footprints(offsets, rng.integers(0, n_pixels, e).astype(pixel_dtype),
                    texel.astype(np.uint16 if nn <= 1 << 16 else np.int32),
                    rng.uniform(1e-5, 2e-3, e).astype(np.float32))
    nnz = rng.integers(0, min(80, nn) + 1, n_vertices)
    is_open = rng.random(n_vertices) < 0.2
    nnz[is_open] = 0
    tr_offsets = np.zeros(n_vertices + 1, np.int64)
    np.cumsum(nnz, out=tr_offsets[1:])
    index = np.concatenate([rng.choice(nn, n, replace=False) for n in nnz]).astype(np.uint16)
    value = rng.normal(0, 1, len(index)).astype(np.float32)
    order = rng.permutation(n_vertices).astype(np.int64)
    tr = Reordered(SparseTransfer(res, tr_offsets, index, value, is_open), order)
    rows = rng.integers(0, n_rows, (n_vertices, 4)).astype(np.int32)
    w = rng.random((n_vertices, 4))
    weights = (w / w.sum(1, keepdims=True)).astype(np.float32)
    small = rng.uniform(0.0, 5.0, (n_pixels, 3)).astype(np.float32)
    return fp, tr, rows, weights, order, small


# N = 2 (one Haar level); 64 (the default, image in shared memory); 128 (above 32 KB of
# shared memory: the image in a storage buffer); 32-bit pixel indices (maps above 2^16 px).
@pytest.mark.parametrize("res, n_rows, n_pixels, pixel_dtype", [
    (2, 5, 512, np.uint16), (64, 12, 8192, np.uint16), (128, 4, 8192, np.uint16),
    (16, 9, 131072, np.int32)])
def test_synthetic_footprints_and_transfer(gl_ok, res, n_rows, n_pixels, pixel_dtype):
    from ar_relight.relight.gl import GLGridShader

    fp, tr, rows, weights, order, small = _synthetic(res, n_rows, n_pixels, pixel_dtype)
    shader = GLGridShader(fp, res, n_pixels, tr, rows, weights, order, debug=True)
    try:
        lit = shader.lighting(small)
        coef = shader.read_lighting(lit)
        rad = shader.shade(lit)
        _no_gl_error(shader)
    finally:
        shader.release()
    want = _check_lighting(coef, fp, small, res)
    np.testing.assert_array_equal(coef[0], 0.0)  # the empty row
    assert np.all(np.abs(want[1:]).max(axis=(1, 2)) > 0)  # the others are not
    _check_shading(rad, tr, rows, weights, order, coef)
    blocked = ~tr.open & (np.diff(tr.offsets) == 0)
    assert blocked.any() and tr.open.any()
    np.testing.assert_array_equal(rad[order[blocked]], 0.0)


def test_synthetic_on_a_worker_thread(gl_ok):
    from ar_relight.relight.gl import GLGridShader

    fp, tr, rows, weights, order, small = _synthetic(64, 6, 8192, np.uint16, seed=4)

    def work():
        shader = GLGridShader(fp, 64, 8192, tr, rows, weights, order, debug=True)
        try:
            lit = shader.lighting(small)
            return shader.read_lighting(lit), shader.shade(lit)
        finally:
            shader.release()

    coef, rad = _in_thread(work)
    _check_lighting(coef, fp, small, 64)
    _check_shading(rad, tr, rows, weights, order, coef)


# -- lifetimes and refusals ------------------------------------------------------------------

def test_a_lighting_two_calls_old_is_refused_and_a_released_shader_too(gl_ok):
    from ar_relight.relight.gl import GLGridShader

    fp, tr, rows, weights, order, small = _synthetic(8, 3, 512, np.uint16, seed=5)
    shader = GLGridShader(fp, 8, 512, tr, rows, weights, order, debug=True)
    first = shader.lighting(small)
    second = shader.lighting(small * 2)
    a, b = shader.shade(first), shader.shade(second)  # both valid: two buffers
    buf = np.full_like(a, np.nan)
    assert shader.shade(first, out=buf) is buf
    np.testing.assert_array_equal(buf, a)
    np.testing.assert_allclose(b, 2 * a, rtol=1e-6, atol=1e-6 * np.abs(a).max())
    shader.lighting(small)
    with pytest.raises(ParameterError, match="lighting"):
        shader.shade(first)
    shader.shade(second)
    shader.release()
    shader.release()  # idempotent
    with pytest.raises(ParameterError, match="release"):
        shader.shade(second)


def test_tables_a_shader_would_read_out_of_range_are_refused(gl_ok):
    from ar_relight.relight.gl import GLGridShader

    fp, tr, rows, weights, order, small = _synthetic(8, 3, 512, np.uint16, seed=6)
    bad_rows = rows.copy()
    bad_rows[7, 2] = 3
    with pytest.raises(ParameterError, match=r"rows: values must lie in \[0, 3\), got 0\.\.3"):
        GLGridShader(fp, 8, 512, tr, bad_rows, weights, order)
    with pytest.raises(ParameterError, match=r"footprints.pixel.*\[0, 100\)"):
        GLGridShader(fp, 8, 100, tr, rows, weights, order)
    shader = GLGridShader(fp, 8, 512, tr, rows, weights, order)
    try:
        with pytest.raises(ShapeError, match=r"small_env: expected shape \(512, 3\), got "
                                             r"\(511, 3\)"):
            shader.lighting(small[:-1])
    finally:
        shader.release()


def test_a_table_above_the_storage_limit_is_unavailable_not_a_crash(gl_ok):
    """Footprints one float beyond this OpenGL's largest storage block: refused with a reason
    before anything is sorted or uploaded (the arrays are views of one value)."""
    from ar_relight.relight.gl import GLGridShader

    ctx = create_context()
    with ctx:
        block = int(ctx.info["GL_MAX_SHADER_STORAGE_BLOCK_SIZE"])
    ctx.release()
    if block > 1 << 31:
        pytest.skip(f"storage blocks of {block} bytes: too large to exceed in a test")
    e = block // 4 + 1
    fp = Footprints(np.array([0, e]), np.broadcast_to(np.uint16(0), (e,)),
                    np.broadcast_to(np.uint16(0), (e,)), np.broadcast_to(np.float32(1), (e,)))
    _, tr, rows, weights, order, _ = _synthetic(8, 1, 512, np.uint16, seed=7)
    with pytest.raises(GLUnavailable, match=r"footprint weights need \d+ MB, above this "
                                            r"OpenGL's shader storage limit") as err:
        GLGridShader(fp, 8, 512, tr, rows, weights, order)
    assert "\n" not in err.value.reason


def test_a_version_the_driver_does_not_offer_is_a_one_line_reason(gl_ok):
    """The fallback's path, for real: EGL asked for a version above the driver's."""
    from ar_relight.relight.gl import GLGridShader

    ctx = create_context(330, compute=False)
    have = ctx.version_code
    ctx.release()
    if have >= 460:
        pytest.skip(f"the driver offers OpenGL {have}: no version above it to refuse")
    ok, reason = gl_compute_available(460)
    assert not ok
    assert "OpenGL 4.6" in reason and "\n" not in reason and len(reason) < 300
    with pytest.raises(GLUnavailable) as err:
        create_context(460)
    assert err.value.reason == reason
    fp, tr, rows, weights, order, _ = _synthetic(8, 2, 512, np.uint16, seed=8)
    with pytest.raises(GLUnavailable, match=r"OpenGL 4\.6"):
        GLGridShader(fp, 8, 512, tr, rows, weights, order, require=460)
    ok, what = gl_compute_available()
    assert ok and "OpenGL" in what  # the available one names its renderer and version


def test_require_outside_the_versions_is_a_parameter_error():
    for bad in (330, 470, 4.3, True, "430"):
        with pytest.raises(ParameterError, match="require"):
            gl_compute_available(bad)


def test_no_egl_library_is_a_one_line_reason(monkeypatch, tmp_path):
    """A machine without EGL, for real: glcontext pointed at a library that does not exist
    (its own setting, read on every context it makes). Holds with or without a GPU."""
    missing = tmp_path / "libEGL.so.1"
    monkeypatch.setenv("GLCONTEXT_LINUX_LIBEGL", str(missing))
    ok, reason = gl_compute_available()
    assert not ok
    assert "OpenGL 4.3" in reason and str(missing) in reason and "\n" not in reason


def _relit(relighter, env):
    """Both versions of one change of light, shaded: {fidelity: (V, 3) radiance}."""
    prep = relighter.prepare(env)
    return {f: relighter.shade(relighter.lighting(prep, f)) for f in relighter.fidelities}


def test_the_relighter_on_gl_gives_the_cpu_radiance(gl_ok, mesh_transfer):
    """GridRelighter(shading="gl") end to end, sources split off and shaded on the CPU
    in both paths (they are few and per vertex): the full version equals the CPU one
    within the dot products' float32 rounding (a few hundred terms per vertex, relative ~1e-5
    at most, measured ~3e-6 above);
    the coarse version runs on the CPU in both, bit for bit. From a worker thread, as the
    pipeline's lighting worker calls it."""
    mesh, tr = mesh_transfer
    kw = dict(grid=8, env_height=32, sources=4)
    cpu = GridRelighter(tr, mesh.normals, mesh.albedo, **kw)
    gl = GridRelighter(tr, mesh.normals, mesh.albedo, shading="gl", **kw)
    assert gl.shading == "gl"
    env = _room()
    want = _relit(cpu, env)
    got = _in_thread(lambda: _relit(gl, env))
    np.testing.assert_array_equal(got["coarse"], want["coarse"])
    scale = np.abs(want["full"]).max()
    np.testing.assert_allclose(got["full"], want["full"], rtol=1e-5, atol=1e-5 * scale)
    # The budget reaches the GPU's transfer: truncated, both paths agree again.
    cpu.set_budget(16)
    gl.set_budget(16)
    a, b = _relit(cpu, env)["full"], _in_thread(lambda: _relit(gl, env))["full"]
    assert np.abs(a - want["full"]).max() > 1e-3 * scale  # the truncation changed it
    np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-5 * scale)


def test_no_gl_falls_back_to_the_cpu_with_one_line(mesh_transfer, monkeypatch, tmp_path,
                                                  caplog):
    """Without EGL (for real, as above) shading="gl" shades on the CPU, saying why once."""
    mesh, tr = mesh_transfer
    monkeypatch.setenv("GLCONTEXT_LINUX_LIBEGL", str(tmp_path / "libEGL.so.1"))
    with caplog.at_level("WARNING", logger="ar_relight.relight.paper"):
        r = GridRelighter(tr, mesh.normals, mesh.albedo, grid=8, env_height=32, sources=0,
                          shading="gl")
    assert r.shading == "cpu"
    lines = [rec.getMessage() for rec in caplog.records if "shading gl" in rec.getMessage()]
    assert len(lines) == 1 and "shading on the CPU" in lines[0] and "libEGL" in lines[0]
    cpu = GridRelighter(tr, mesh.normals, mesh.albedo, grid=8, env_height=32, sources=0)
    env = _room()
    np.testing.assert_array_equal(_relit(r, env)["full"], _relit(cpu, env)["full"])
