"""Detail kept (``evaluate.detail``): SSIM against a direct windowed computation, and both
measures' properties on synthetic images."""

import cv2
import numpy as np
import pytest

from ar_relight.evaluate.detail import WINDOW, WINDOW_SIGMA, gradient_energy, ssim, ssim_map


def _direct_ssim(x, y, L, i, j):
    """SSIM at pixel (i, j) from its Gaussian-weighted window, summed term by term."""
    r = WINDOW // 2
    g = cv2.getGaussianKernel(WINDOW, WINDOW_SIGMA)
    w = (g @ g.T)
    px = np.pad(x, r, mode="symmetric")[i:i + WINDOW, j:j + WINDOW]
    py = np.pad(y, r, mode="symmetric")[i:i + WINDOW, j:j + WINDOW]
    mx, my = np.sum(w * px), np.sum(w * py)
    vx, vy = np.sum(w * px * px) - mx**2, np.sum(w * py * py) - my**2
    cxy = np.sum(w * px * py) - mx * my
    c1, c2 = (0.01 * L) ** 2, (0.03 * L) ** 2
    return ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx**2 + my**2 + c1) * (vx + vy + c2))


def test_ssim_is_the_windowed_definition():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 1, (24, 20)), rng.uniform(0, 1, (24, 20))
    m = ssim_map(x, y, 1.0)
    for i, j in ((0, 0), (5, 7), (12, 19), (23, 10)):
        assert m[i, j] == pytest.approx(_direct_ssim(x, y, 1.0, i, j), abs=1e-9)


def test_ssim_and_energy_properties():
    rng = np.random.default_rng(1)
    t = cv2.GaussianBlur(rng.uniform(0, 1, (64, 64)), (0, 0), 2.0)
    mask = np.zeros((64, 64), bool)
    mask[8:56, 8:56] = True
    assert ssim(t, t, mask)[0] == pytest.approx(1.0)
    assert ssim(t, 1.3 * t, mask)[0] < 1.0
    a = ssim(t + rng.normal(0, 0.01, t.shape), t, mask)[0]
    b = ssim(t + rng.normal(0, 0.05, t.shape), t, mask)[0]
    assert 1.0 > a > b  # more noise, less similar
    blurred = cv2.GaussianBlur(t, (0, 0), 2.0)
    assert gradient_energy(t, t, mask)[0] == pytest.approx(1.0)
    assert gradient_energy(blurred, t, mask)[0] < 1.0 < gradient_energy(t, blurred, mask)[0]
    assert gradient_energy(2 * t, t, mask)[0] == pytest.approx(4.0)
    assert ssim(t, t, np.zeros_like(mask))[0] is None
    assert gradient_energy(t, np.ones_like(t), mask)[0] is None


def test_ssim_is_symmetric():
    rng = np.random.default_rng(2)
    x, y = rng.uniform(0, 1, (32, 32)), rng.uniform(0, 1, (32, 32))
    np.testing.assert_allclose(ssim_map(x, y, 1.0), ssim_map(y, x, 1.0), atol=1e-12)
