"""The hemisphere map, the local frame and 2D Haar, each on its own."""

import numpy as np
import pytest

from ar_relight.core.errors import InputError
from ar_relight.core.frame import chart, chart_frame, frame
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


@pytest.mark.parametrize("charts", [1, 2])
def test_frame_is_orthonormal_everywhere(charts):
    n = _normals_everywhere()
    R = frame(n, charts)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1, atol=1e-9)
    np.testing.assert_allclose(R[:, 2], n, atol=1e-12)


def test_each_chart_is_continuous_away_from_its_pole_and_two_charts_switch_at_the_equator():
    rng = np.random.default_rng(3)
    n = _normals_everywhere()
    step = 1e-5
    m = n + step * rng.normal(size=n.shape)
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    for c, away in ((0, n[:, 2] > -0.9), (1, n[:, 2] < 0.9)):
        jump = np.abs(chart_frame(n, c) - chart_frame(m, c)).max(axis=(1, 2))
        # Smooth: the frame moves by O(step / (1 +- z)); 0.1 from its pole: under 30 steps.
        assert jump[away].max() < 30 * step
    np.testing.assert_array_equal(frame(n, 1), chart_frame(n, 0))
    lower = chart(n, 2) == 1
    np.testing.assert_array_equal(lower, n[:, 2] < 0)
    np.testing.assert_array_equal(frame(n, 2)[lower], chart_frame(n[lower], 1))
    np.testing.assert_array_equal(frame(n, 2)[~lower], chart_frame(n[~lower], 0))


def _twist_rate(n, charts, step=1e-4, seed=0):
    """Radians the tangent turns, beyond parallel transport, per radian moved from n."""
    rng = np.random.default_rng(seed)
    t = np.cross(n, rng.normal(size=n.shape))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    m = np.cos(step) * n + np.sin(step) * t  # a geodesic step along t
    # Parallel transport along that geodesic turns vectors about the axis n x m.
    axis = np.cross(n, m)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    tan0 = frame(n, charts)[:, 0]
    moved = (tan0 * np.cos(step) + np.cross(axis, tan0) * np.sin(step)
             + axis * np.einsum("ij,ij->i", axis, tan0)[:, None] * (1 - np.cos(step)))
    tan1 = frame(m, charts)[:, 0]
    return np.arccos(np.clip(np.einsum("ij,ij->i", moved, tan1), -1, 1)) / step


def test_two_charts_bound_the_twist_that_one_frame_lets_grow():
    """The frame's twist is the error interpolation between grid normals makes: one frame
    twists at tan(theta / 2) (theta from +Z), so 11 at 10 degrees from -Z; two charts keep
    it at most ~1 (at the equator) wherever a vertex is shaded."""
    rng = np.random.default_rng(8)
    n = rng.normal(size=(4000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    keep = np.abs(n[:, 2]) > 1e-3  # a step must not cross the equator (the chart switch)
    n = n[keep]
    rate1, rate2 = _twist_rate(n, 1), _twist_rate(n, 2)
    assert rate2.max() < 1.05
    near = n[:, 2] < -np.cos(np.radians(15))
    assert rate1[near].max() > 4
    theta = np.arccos(n[:, 2])
    assert np.all(rate1 <= np.tan(theta / 2) * 1.01 + 1e-3)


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
