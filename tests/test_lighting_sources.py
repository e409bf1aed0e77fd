"""Bright sources split off a map and shaded per vertex: exact split, exact shading of a sun."""

import numpy as np
import pytest
import trimesh

from ar_relight.core.equirect import REC709_LUMINANCE, pixel_directions, pixel_solid_angles
from ar_relight.core.errors import InputError
from ar_relight.lighting.sources import MIN_SHARE, split_sources
from ar_relight.prt.mesh import load_mesh
from ar_relight.prt.precompute import precompute
from ar_relight.relight.paper import GridRelighter, visibility_bits


def test_split_is_exact_and_most_powerful_first():
    rng = np.random.default_rng(0)
    env = (rng.random((32, 64, 3)) ** 6 * 100).astype(np.float32)
    rest, dirs, power = split_sources(env, 10)
    assert len(dirs) == 10
    lum = power @ REC709_LUMINANCE
    assert np.all(np.diff(lum) <= 1e-6 * lum[0])
    # rest + sources is the map again, pixel by pixel.
    back = rest.reshape(-1, 3).astype(np.float64)
    idx = np.argmax(pixel_directions(32).reshape(-1, 3) @ dirs.T.astype(np.float64), axis=0)
    back[idx] += power / pixel_solid_angles(32).reshape(-1)[idx, None]
    np.testing.assert_allclose(back.reshape(env.shape), env, rtol=1e-5, atol=1e-6)
    # No pixel of the rest has more power than the threshold (the 11th most powerful).
    om = pixel_solid_angles(32).reshape(-1)
    thr = np.sort((env.reshape(-1, 3) @ REC709_LUMINANCE) * om)[-11]
    assert ((rest.reshape(-1, 3) @ REC709_LUMINANCE) * om).max() <= thr * (1 + 1e-5)
    flat = (np.ones((8, 16, 3)) / pixel_solid_angles(8)[..., None]).astype(np.float32)
    assert len(split_sources(flat, 5)[1]) == 0  # nothing stands out: equal power everywhere
    assert split_sources(env, 0)[0] is env
    with pytest.raises(InputError, match="sources"):
        split_sources(env, -1)


def test_only_pixels_above_the_share_are_split_and_the_rest_keeps_no_peak():
    """Two lamps of 12 and 20 pixels on a dim sky, K = 64: all 32 lamp pixels and nothing of
    the sky are split off (each sky pixel is far below MIN_SHARE of the map's power); the rest's
    brightest pixel is the sky's, and rest + sources is the map again."""
    h = 64
    om = pixel_solid_angles(h)
    rng = np.random.default_rng(1)
    env = (1.0 + 0.1 * rng.random((h, 2 * h, 3))).astype(np.float32)
    total = float((env @ REC709_LUMINANCE * om).sum())
    lamps = [(10, slice(20, 24), slice(5, 8)), (30, slice(40, 44), slice(60, 65))]
    lamp = np.zeros((h, 2 * h), bool)
    for _, rows, cols in lamps:
        env[rows, cols] = 3e3
        lamp[rows, cols] = True
    n_lamp = 12 + 20
    rest, dirs, power = split_sources(env, 64)
    assert len(dirs) == n_lamp
    lum = (env.reshape(-1, 3) @ REC709_LUMINANCE) * om.reshape(-1)
    sky = ~lamp.reshape(-1)
    assert np.all(lum[~sky] > MIN_SHARE * lum.sum())  # every lamp pixel is above it
    assert np.all(lum[sky] < MIN_SHARE * lum.sum())
    rest_lum = (rest.reshape(-1, 3) @ REC709_LUMINANCE) * om.reshape(-1)
    assert rest_lum.max() <= lum[sky].max() * (1 + 1e-5)
    np.testing.assert_allclose(rest.reshape(-1, 3)[sky], env.reshape(-1, 3)[sky])
    back = float(rest_lum.sum() + (power @ REC709_LUMINANCE).sum())
    np.testing.assert_allclose(back, float(lum.sum()), rtol=1e-5)
    # K below the lamps' pixels: at most K (fewer where the (K+1)-th ties with some of them).
    assert 0 < len(split_sources(env, 20)[1]) <= 20
    # The dim sky alone: nothing carries the share, nothing is split.
    sky_only = (1.0 + 0.1 * rng.random((h, 2 * h, 3))).astype(np.float32)
    assert len(split_sources(sky_only, 64)[1]) == 0
    assert total > 0


def test_visibility_bits_are_the_images(tmp_path):
    mesh = trimesh.util.concatenate([trimesh.creation.icosphere(2, radius=0.3),
                                     trimesh.creation.box((2, 2, 0.1))])
    mesh.apply_translation((0, 0, 0))
    path = tmp_path / "m.ply"
    mesh.export(path)
    m = load_mesh(path)
    tr = precompute(m, res=16, out=tmp_path / "m.npz", workers=1).transfer
    bits = visibility_bits(tr, chunk=7)
    img = np.unpackbits(bits, axis=1, bitorder="little").reshape(-1, 16, 16)
    np.testing.assert_array_equal(img, tr.visibility() > 0.5)
    assert 0 < img.mean() < 1


def test_a_split_off_sun_is_shaded_exactly_and_shadowed(tmp_path):
    """A ball over a floor under a small sun: with the sun split off, a lit floor vertex gets
    albedo / pi * Phi * cos exactly (the sun is one point source); a floor vertex under the
    ball gets nothing from it; without the split the grid blends the sun over normals."""
    ball = trimesh.creation.icosphere(3, radius=0.2)
    ball.apply_translation((0, 0, 0.5))
    x, y = np.meshgrid(np.linspace(-1, 1, 21), np.linspace(-1, 1, 21))
    v = np.c_[x.ravel(), y.ravel(), np.zeros(441)]
    f = [[i * 21 + j, i * 21 + j + 1, i * 21 + j + 22] for i in range(20) for j in range(20)]
    f += [[i * 21 + j, i * 21 + j + 22, i * 21 + j + 21] for i in range(20) for j in range(20)]
    floor = trimesh.Trimesh(v, f, process=False)
    path = tmp_path / "scene.ply"
    trimesh.util.concatenate([floor, ball]).export(path)
    m = load_mesh(path, albedo=(1, 1, 1))
    tr = precompute(m, res=64, out=tmp_path / "scene.npz", workers=1).transfer
    h = 128
    env = np.zeros((h, 2 * h, 3), np.float32)
    i, j = 3, 40  # a pixel near the zenith: the ball's shadow falls around the origin
    env[i, j] = 1e4
    phi = 1e4 * pixel_solid_angles(h)[i, j]
    d = pixel_directions(h)[i, j]
    r = GridRelighter(tr, m.normals, m.albedo, grid=16, env_height=32, sources=4)
    rad = r.relight(env)[:, 1]
    on_floor = np.abs(m.vertices[:, 2]) < 1e-6
    far = on_floor & (np.linalg.norm(m.vertices[:, :2], axis=1) > 0.6)
    shade = on_floor & (np.linalg.norm(m.vertices[:, :2] - 0.5 * d[:2] / d[2], axis=1) < 0.1)
    assert far.sum() > 100 and shade.sum() >= 2
    # The split takes everything of the one bright pixel above the rest (zero), so the grid
    # gets a black map and the sun is shaded exactly: float32 rounding only.
    np.testing.assert_allclose(rad[far], phi * d[2] / np.pi, rtol=1e-5)
    np.testing.assert_array_equal(rad[shade], 0.0)
