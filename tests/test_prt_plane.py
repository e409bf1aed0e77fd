"""The support plane's transfer and the shadow ratio, against an analytic occluder."""

import numpy as np
import pytest

from ar_relight.core.equirect import pixel_solid_angles
from ar_relight.core.errors import InputError
from ar_relight.prt.plane import plane_grid, rests_on_table, support_plane
from ar_relight.relight.shadow import ShadowRatio


def _disc(radius, height, segments=128):
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    rim = np.c_[radius * np.cos(ang), radius * np.sin(ang), np.full(segments, height)]
    verts = np.vstack([[0.0, 0.0, height], rim]).astype(np.float32)
    faces = np.array([[0, 1 + i, 1 + (i + 1) % segments] for i in range(segments)])
    return verts, faces


def test_plane_grid_covers_the_shadow_reach():
    obj = np.array([[0.0, 0.0, 0.0], [0.1, 0.1, 0.05]], np.float32)
    v, f = plane_grid(obj, n=8, rings=0, min_elevation_deg=20.0)
    assert v.shape == (64, 3) and f.shape == (2 * 49, 3)
    assert np.all(v[:, 2] == 0)
    # Reach: half the footprint plus the height over tan(20 deg).
    reach = 0.05 + 0.05 / np.tan(np.radians(20))
    assert v[:, 0].max() - 0.05 == pytest.approx(reach, rel=1e-5)
    # Faces counter-clockwise seen from +Z.
    tri = v[f]
    assert np.all(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2] > 0)
    with pytest.raises(InputError, match=r"plane vertices.*1"):
        plane_grid(obj, n=1)
    with pytest.raises(InputError, match=r"plane rings.*-1"):
        plane_grid(obj, rings=-1)


@pytest.mark.parametrize("elevation", [5.0, 8.0, 15.0])
def test_the_outer_rings_hold_a_low_lamps_whole_shadow(elevation):
    """Even spacing over the fine square (the 20-degree reach), then rings growing by one
    ratio to the square that holds the shadow of a light at 5 degrees: the shadow of the
    object's top from any azimuth at that elevation falls on the plane."""
    obj = np.array([[0.0, 0.0, 0.0], [0.1, 0.06, 0.07]], np.float32)
    v, f = plane_grid(obj, n=16, rings=6)
    m = 16 + 2 * 6
    assert v.shape == (m * m, 3) and f.shape == (2 * (m - 1) ** 2, 3)
    ax = v[:m, 0].astype(np.float64) - 0.05
    np.testing.assert_allclose(v[::m, 1] - 0.03, ax, atol=1e-6)  # one axis for x and y
    fine = 0.05 + 0.07 / np.tan(np.radians(20))
    step = np.diff(ax)
    np.testing.assert_allclose(step[6:6 + 15], 2 * fine / 15, rtol=1e-4)
    outer = ax[6 + 16:]
    np.testing.assert_allclose(outer[1:] / outer[:-1], (outer[-1] / fine) ** (1 / 6),
                               rtol=1e-4)
    assert outer[-1] == pytest.approx(0.05 + 0.07 / np.tan(np.radians(5)), rel=1e-5)
    tri = v[f]
    assert np.all(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2] > 0)
    az = np.radians(np.arange(0, 360, 7.5))
    top = np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.06], [0.1, 0.06]])
    reach = 0.07 / np.tan(np.radians(elevation))
    tips = (top[:, None] + reach * np.stack([np.cos(az), np.sin(az)], 1)[None]).reshape(-1, 2)
    assert tips[:, 0].min() >= v[:, 0].min() - 1e-6 and tips[:, 0].max() <= v[:, 0].max() + 1e-6
    assert tips[:, 1].min() >= v[:, 1].min() - 1e-6 and tips[:, 1].max() <= v[:, 1].max() + 1e-6


def test_rests_on_table():
    v = np.array([[0, 0, 0.0], [0, 0, 0.1]])
    assert rests_on_table(v)
    assert not rests_on_table(v + [0, 0, 0.05])


def test_disc_shadow_under_uniform_sky():
    # A disc of angular radius theta seen from the point below its centre blocks sin^2(theta)
    # of a uniform sky's irradiance (the cosine-weighted solid angle of a cap, over pi).
    # theta = 45 deg: ratio 0.5. The 64 x 64 hemisphere's texels are ~2.8 deg: the rim's
    # texels are half in, half out, which moves the ratio by ~ 2 x 2.8/57 x sin(2 theta)/2.
    verts, faces = _disc(0.05, 0.05)
    plane = support_plane(verts, faces, n=9)
    env = np.ones((64, 128, 3), np.float32)
    ratio = ShadowRatio(plane).ratio(env)
    centre = np.argmin(np.linalg.norm(plane.vertices[:, :2], axis=1))
    assert np.linalg.norm(plane.vertices[centre, :2]) < 1e-6
    assert ratio[centre] == pytest.approx(0.5, abs=0.03)
    assert np.all((ratio >= 0) & (ratio <= 1))
    # Further from the centre the disc covers less of the sky.
    far = np.argmax(np.linalg.norm(plane.vertices[:, :2], axis=1))
    assert ratio[far] > ratio[centre]


def test_shadow_follows_a_point_light():
    # One bright pixel at the zenith: directly below the disc is dark, outside it is lit.
    verts, faces = _disc(0.05, 0.05)
    plane = support_plane(verts, faces, n=11)
    env = np.full((64, 128, 3), 1e-3, np.float32)
    env[0, :] = 1e4 / pixel_solid_angles(64)[0, 0] * 1e-3  # the zenith row
    ratio = ShadowRatio(plane).ratio(env)
    r = np.linalg.norm(plane.vertices[:, :2], axis=1)
    assert np.all(ratio[r < 0.03] < 0.05)
    assert np.all(ratio[r > 0.07] > 0.95)


def test_the_bounce_reads_an_uneven_grid_bilinearly():
    """``PlaneGrid`` on the graded plane: its weights give a bilinear function back exactly
    at any point inside, and a point outside the outer rings is outside."""
    from ar_relight.prt.bounce import PlaneGrid

    obj = np.array([[0.0, 0.0, 0.0], [0.08, 0.08, 0.06]], np.float32)
    v, _ = plane_grid(obj, n=10, rings=5)
    grid = PlaneGrid.of(v)
    f = 0.3 + 2.0 * v[:, 0] - 1.5 * v[:, 1] + 4.0 * v[:, 0] * v[:, 1]
    rng = np.random.default_rng(3)
    lo, hi = v[:, :2].min(0), v[:, :2].max(0)
    q = rng.uniform(lo - 0.05, hi + 0.05, (2000, 2))
    inside, idx, w = grid.bilinear(q)
    expect = np.all((q >= lo) & (q <= hi), axis=1)
    np.testing.assert_array_equal(inside, expect)
    qi = q[inside]
    np.testing.assert_allclose((f[idx] * w).sum(1), 0.3 + 2.0 * qi[:, 0] - 1.5 * qi[:, 1]
                               + 4.0 * qi[:, 0] * qi[:, 1], atol=1e-5)
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-12)
    with pytest.raises(InputError, match="ascending"):
        PlaneGrid.of(v[::-1])


def test_the_plane_is_cached_by_the_placed_object_and_a_damaged_file_recomputed(
        tmp_path, monkeypatch, caplog):
    """The second build reads the first's file (the same transfer, bit for bit); a moved
    object is another file; a damaged file is said and computed again; a file where the cache
    folder should be is refused naming the variable, as for the transfer and bounce files."""
    import logging

    monkeypatch.setenv("AR_RELIGHT_CACHE", str(tmp_path / "cache"))
    v, f = _disc(0.04, 0.03, segments=24)
    v[:, :2] += 0.1
    kw = dict(res=16, n=12, rings=4, name="disc")
    a = support_plane(v, f, **kw)
    files = sorted((tmp_path / "cache").glob("disc-plane-*.npz"))
    assert len(files) == 1
    with caplog.at_level(logging.INFO, "ar_relight.prt.plane"):
        b = support_plane(v, f, **kw)
    assert "from cache" in caplog.text
    for name in ("offsets", "index", "value", "open"):
        np.testing.assert_array_equal(getattr(a.transfer, name), getattr(b.transfer, name))
    np.testing.assert_array_equal(a.vertices, b.vertices)
    support_plane(v + [0.01, 0.0, 0.0], f, **kw)
    assert len(list((tmp_path / "cache").glob("disc-plane-*.npz"))) == 2
    raw = bytearray(files[0].read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    files[0].write_bytes(bytes(raw))
    caplog.clear()
    with caplog.at_level(logging.WARNING, "ar_relight.prt.plane"):
        c = support_plane(v, f, **kw)
    assert "recomputing" in caplog.text
    np.testing.assert_array_equal(a.transfer.value, c.transfer.value)
    (tmp_path / "ro").write_text("a file where the cache folder should be")
    monkeypatch.setenv("AR_RELIGHT_CACHE", str(tmp_path / "ro" / "cache"))
    with pytest.raises(InputError, match="AR_RELIGHT_CACHE"):
        support_plane(v, f, **kw)
