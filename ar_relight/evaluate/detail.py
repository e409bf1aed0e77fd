"""Whether a composite keeps the truth's detail: structural similarity and gradient energy over
a mask of pixels.

Convention
----------
Both take luminance images of one crop, (h, w) float, ours and the truth, in the same units,
and a (h, w) bool mask (the object's fully covered pixels: its rim mixes it with the table).

- **SSIM** (Wang, Bovik, Sheikh, Simoncelli 2004): local means, variances and covariance over
  an 11×11 Gaussian window of σ = 1.5 px, ``C1 = (0.01 L)²``, ``C2 = (0.03 L)²`` with ``L``
  the truth's largest value over the mask (the crop's dynamic range), averaged over the mask.
  Returned as the per-pixel sum and count too, so frames pool by pixel.
- **Gradient energy**: the sum of squared differences between horizontal and vertical
  neighbours both in the mask; the ratio is ours over the truth's (1: as much detail; below:
  blurred; above: noisier or sharper than the truth).

>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> t = rng.uniform(0, 1, (32, 32)); m = np.ones((32, 32), bool)
>>> round(ssim(t, t, m)[0], 6), round(gradient_energy(t, t, m)[0], 6)
(1.0, 1.0)
"""

import cv2
import numpy as np

WINDOW_SIGMA = 1.5
WINDOW = 11
K1, K2 = 0.01, 0.03


def _blur(x):
    return cv2.GaussianBlur(x, (WINDOW, WINDOW), WINDOW_SIGMA, borderType=cv2.BORDER_REFLECT)


def ssim_map(ours, truth, data_range):
    """The SSIM of every pixel (h, w) float64 (see the module's convention)."""
    x, y = np.asarray(ours, np.float64), np.asarray(truth, np.float64)
    c1, c2 = (K1 * data_range) ** 2, (K2 * data_range) ** 2
    mx, my = _blur(x), _blur(y)
    vx, vy = _blur(x * x) - mx * mx, _blur(y * y) - my * my
    cxy = _blur(x * y) - mx * my
    return ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))


def ssim(ours, truth, mask):
    """(mean SSIM over ``mask``, its sum, its pixel count); (None, 0, 0) for an empty mask or
    a truth without range."""
    mask = np.asarray(mask, bool)
    if not mask.any():
        return None, 0.0, 0
    top = float(np.max(np.asarray(truth)[mask]))
    if not top > 0:
        return None, 0.0, 0
    s = ssim_map(ours, truth, top)[mask]
    return float(s.mean()), float(s.sum()), int(s.size)


def _energy(img, mask):
    img = np.asarray(img, np.float64)
    h = mask[:, 1:] & mask[:, :-1]
    v = mask[1:] & mask[:-1]
    return float(np.sum(np.diff(img, axis=1)[h] ** 2) + np.sum(np.diff(img, axis=0)[v] ** 2))


def gradient_energy(ours, truth, mask):
    """(ours / the truth's gradient energy over ``mask``, ours, the truth's); (None, 0, 0)
    where the truth has none."""
    mask = np.asarray(mask, bool)
    eo, et = _energy(ours, mask), _energy(truth, mask)
    return (eo / et if et > 0 else None), eo, et
