"""The hemisphere map, the local frame and 2D Haar, each on its own."""

import numpy as np
import pytest

from ar_relight.core.errors import InputError
from ar_relight.core.frame import frame
from ar_relight.core.haar import haar2d, ihaar2d
from ar_relight.core.hemisphere import (
    direction_to_texel,
    direction_to_uv,
    texel_directions,
    texel_solid_angles,
    uv_to_direction,
)


def test_hemisphere_round_trip():
    rng = np.random.default_rng(0)
    uv = rng.uniform(-1, 1, (5000, 2))
    d = uv_to_direction(uv[:, 0], uv[:, 1])
    assert np.all(d[:, 2] >= 0)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(np.stack(direction_to_uv(d), -1), uv, atol=1e-12)
    for n in (2, 8, 64):
        r, c = direction_to_texel(texel_directions(n), n)
        np.testing.assert_array_equal(r, np.arange(n)[:, None].repeat(n, 1))
        np.testing.assert_array_equal(c, np.arange(n)[None, :].repeat(n, 0))
    # Pinned convention: the normal at the centre, the corners on the horizon at +-x, +-y.
    np.testing.assert_allclose(uv_to_direction(0, 0), [0, 0, 1])
    np.testing.assert_allclose(uv_to_direction(1, 1), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(uv_to_direction(1, -1), [0, 1, 0], atol=1e-12)


@pytest.mark.parametrize("n", [2, 4, 16, 64, 128])
def test_texel_solid_angles_sum_to_hemisphere(n):
    sa = texel_solid_angles(n)
    assert sa.shape == (n, n) and np.all(sa > 0)
    np.testing.assert_allclose(sa.sum(), 2 * np.pi, rtol=1e-12)
    if n == 64:
        assert 4 < sa.max() / sa.min() < 6  # "about 5x across the map"


def test_texel_solid_angles_match_sampling():
    # Monte Carlo: 6M uniform directions, ~375k per texel at n = 4: sigma ~ 0.16 %.
    rng = np.random.default_rng(1)
    n, count, total = 4, np.zeros((4, 4)), 0
    for _ in range(3):
        d = rng.normal(size=(4_000_000, 3))
        d = d[d[:, 2] > 0]
        r, c = direction_to_texel(d / np.linalg.norm(d, axis=1, keepdims=True), n)
        np.add.at(count, (r, c), 1)
        total += len(d)
    np.testing.assert_allclose(count / total * 2 * np.pi, texel_solid_angles(n), rtol=0.01)


def _normals_everywhere():
    rng = np.random.default_rng(2)
    n = rng.normal(size=(3000, 3))
    special = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0],
               [1, 1, 0], [1e-9, 0, -1], [0, 1e-4, -1], [0, 0.5, -0.5], [0.3, 0, -0.9]]
    n = np.concatenate([n, special])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_frame_is_orthonormal_everywhere():
    n = _normals_everywhere()
    R = frame(n)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1, atol=1e-9)
    np.testing.assert_allclose(R[:, 2], n, atol=1e-12)


def test_frame_is_continuous_away_from_minus_z():
    rng = np.random.default_rng(3)
    n = _normals_everywhere()
    n = n[n[:, 2] > -0.9]
    step = 1e-5
    m = n + step * rng.normal(size=n.shape)
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    jump = np.abs(frame(n) - frame(m)).max(axis=(1, 2))
    # Smooth: the frame moves by O(step / (1 + z)); at z > -0.9 that is under 30 steps.
    assert jump.max() < 30 * step


@pytest.mark.parametrize("dtype, tol", [(np.float32, 1e-6), (np.float64, 1e-12)])
def test_haar_perfect_reconstruction_and_parseval(dtype, tol):
    rng = np.random.default_rng(4)
    for n in (1, 2, 8, 64):
        x = rng.random((7, n, n)).astype(dtype)
        c = haar2d(x)
        assert c.dtype == dtype
        np.testing.assert_allclose(ihaar2d(c), x, atol=tol * 4)
        np.testing.assert_allclose((c.astype(float) ** 2).sum(), (x.astype(float) ** 2).sum(),
                                   rtol=10 * tol)


def test_haar_layout():
    n = 64
    c = haar2d(np.ones((n, n)))
    assert c[0, 0] == pytest.approx(n) and np.count_nonzero(np.abs(c) > 1e-12) == 1
    # A step between the left and right halves lives in the coarsest horizontal detail.
    step = np.ones((n, n))
    step[:, n // 2:] = 0
    c = haar2d(step)
    assert c[0, 1] == pytest.approx(n / 2) and np.count_nonzero(np.abs(c) > 1e-12) == 2
    with pytest.raises(InputError, match="power of two"):
        from ar_relight.core.hemisphere import check_resolution

        check_resolution(48)
