"""A change of light is checked, scaled, split and resampled once (``lighting.prepare``), and
every step of a rebuild gives from it the numbers the raw map gives."""

import numpy as np
import pytest

from ar_relight.core.equirect import pixel_solid_angles
from ar_relight.core.errors import ArRelightError, ParameterError
from ar_relight.lighting import grid as grid_module
from ar_relight.lighting import prepare as prepare_module
from ar_relight.lighting.grid import resample_env
from ar_relight.lighting.prepare import PreparedMap, as_prepared, prepare_map
from ar_relight.lighting.sources import split_sources


def _map(h=32, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.random((h, 2 * h, 3)) ** 6 * 50).astype(np.float32)


def _power(flat, h):
    """(3,) float64 power of a flattened (h * 2h, 3) map."""
    return (flat.astype(np.float64) * pixel_solid_angles(h).reshape(-1, 1)).sum(axis=0)


def test_fields_are_the_split_and_the_resampled_rest():
    env = _map(64)
    p = prepare_map(env, env_height=16, sources=5)
    assert isinstance(p, PreparedMap) and p.env_height == 16 and p.scale == 1.0
    assert p.env is env  # an ordinary float32 map is neither copied nor scaled
    rest, dirs, power = split_sources(env, 5)
    np.testing.assert_array_equal(p.small, resample_env(rest, 16))
    np.testing.assert_array_equal(p.source_dirs, dirs)
    np.testing.assert_array_equal(p.source_power, power)
    assert p.small.dtype == p.source_dirs.dtype == p.source_power.dtype == np.float32
    # small + sources hold all of the map's power: the split and the resampling keep it
    # (float32 sums over 8,192 pixels: ~1e-6 relative).
    np.testing.assert_allclose(_power(p.small, 16) + p.source_power.sum(axis=0),
                               _power(env.reshape(-1, 3), 64), rtol=1e-5)


def test_without_sources_small_is_the_raw_resampling_bit_for_bit():
    env = _map(64)
    p = prepare_map(env, env_height=32)
    np.testing.assert_array_equal(p.small, resample_env(env, 32))
    assert p.source_dirs.shape == (0, 3) and p.source_power.shape == (0, 3)


def test_an_extreme_map_is_scaled_by_a_power_of_two_before_the_split():
    env = _map(16)
    env[3, 5] = 3e38
    p = prepare_map(env, env_height=16, sources=2)
    assert p.scale < 1 and np.log2(p.scale) == int(np.log2(p.scale))
    np.testing.assert_array_equal(p.env, env * np.float32(p.scale))
    assert np.all(np.isfinite(p.small)) and np.all(np.isfinite(p.source_power))


@pytest.mark.parametrize(("bad", "match"), [
    (np.full((8, 16, 3), np.nan, np.float32), "NaN or Inf"),
    (np.zeros((8, 10, 3), np.float32), r"\(8, 16, 3\)"),
    (np.zeros((8, 16, 3), np.uint8), "floats"),
])
def test_a_bad_map_is_refused_naming_it(bad, match):
    with pytest.raises(ArRelightError, match=match):
        prepare_map(bad, env_height=8)


def test_bad_settings_are_refused_naming_the_parameter():
    with pytest.raises(ParameterError, match=r"^env_height"):
        prepare_map(_map(), env_height=1)
    with pytest.raises(ParameterError, match=r"^sources"):
        prepare_map(_map(), sources=-1)


def test_a_prepared_map_is_reused_or_prepared_again_from_its_env():
    env = _map(32)
    p = prepare_map(env, env_height=16, sources=3)
    assert as_prepared(p, 16, 3) is p
    other = as_prepared(p, 8, 3)  # another height: from p.env, nothing lost to the first
    np.testing.assert_array_equal(other.small, prepare_map(env, 8, 3).small)
    bare = as_prepared(p, 16, 0, keep_sources=False)  # a caller that cannot shade sources
    np.testing.assert_array_equal(bare.small, prepare_map(env, 16, 0).small)
    assert len(bare.source_dirs) == 0


def test_a_rebuild_checks_and_resamples_the_input_once(monkeypatch, tmp_path):
    """prepare, both fidelities of the paper's lighting and the shadow ratio from one
    PreparedMap: the input map is checked, scanned for its range and resampled once."""
    import trimesh

    from ar_relight.prt.mesh import load_mesh
    from ar_relight.prt.plane import support_plane
    from ar_relight.prt.precompute import precompute
    from ar_relight.relight.paper import GridRelighter
    from ar_relight.relight.shadow import ShadowRatio

    box = trimesh.creation.box((0.2, 0.2, 0.2))
    box.apply_translation((0, 0, 0.1))
    path = tmp_path / "box.ply"
    box.export(path)
    m = load_mesh(path)
    tr = precompute(m, res=16, out=tmp_path / "box.npz", workers=1).transfer
    relighter = GridRelighter(tr, m.normals, m.albedo, grid=4, env_height=16, sources=2)
    shadow = ShadowRatio(support_plane(m.vertices, m.faces, n=6, res=16), env_height=16)
    env = _map(64)
    calls = {"check": 0, "scale": 0, "resample input": 0}

    def counted(name, fn, test=lambda *a: True):
        def wrapper(*a, **k):
            if test(*a):
                calls[name] += 1
            return fn(*a, **k)
        return wrapper

    monkeypatch.setattr(prepare_module, "check_envmap",
                        counted("check", prepare_module.check_envmap))
    monkeypatch.setattr(grid_module, "check_envmap", counted("check", grid_module.check_envmap))
    monkeypatch.setattr(prepare_module, "scaled_map", counted("scale", prepare_module.scaled_map))
    monkeypatch.setattr(grid_module, "downsample_area",
                        counted("resample input", grid_module.downsample_area,
                                lambda e, *a: e.shape[0] == 64))
    prep = relighter.prepare(env)
    for fidelity in relighter.fidelities:
        relighter.shade(relighter.lighting(prep, fidelity))
    shadow.ratio(prep)
    assert calls == {"check": 1, "scale": 1, "resample input": 1}


def test_the_products_of_a_preparation_run_blas_on_the_calling_thread(monkeypatch):
    """OpenBLAS's helper threads spin after each call and take the cores from the lighting
    kernels that follow: the split and the resampling run with BLAS limited to one thread,
    and the caller's own setting is back afterwards."""
    from threadpoolctl import threadpool_info

    def blas_threads():  # NumPy's own BLAS: the one its products use
        return {i["num_threads"] for i in threadpool_info()
                if i["user_api"] == "blas" and "numpy" in i["filepath"]}

    seen = []
    real = grid_module.downsample_area

    def spy(*a, **k):
        seen.append(blas_threads())
        return real(*a, **k)

    before = blas_threads()
    if not before:
        pytest.skip("NumPy's BLAS is not one threadpoolctl controls")
    monkeypatch.setattr(grid_module, "downsample_area", spy)
    prepare_map(_map(64), env_height=16, sources=2)
    assert seen == [{1}] and blas_threads() == before
