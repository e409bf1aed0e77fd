"""The overlay warp: pinhole canvas → the real lens, checked against cv2.projectPoints."""

import cv2
import numpy as np
import pytest

from ar_relight.core.errors import InputError
from ar_relight.render import OverlayDistorter

W, H = 640, 480
K = np.array([[604.2, 0.0, 322.6], [0.0, 602.8, 236.9], [0.0, 0.0, 1.0]])
BARREL = np.array([-0.214, 0.082, 0.0007, -0.0005, 0.0])
PINCUSHION = np.array([0.12, 0.03, -0.0004, 0.0006, 0.0])


@pytest.fixture(scope="module")
def barrel():
    return OverlayDistorter(K, BARREL, W, H)


def canvas_to_frame(d, canvas_px):
    """Where the lens puts canvas pixel positions (N, 2): normalise, distort, project."""
    rays = np.c_[canvas_px, np.ones(len(canvas_px))] @ np.linalg.inv(d.canvas_K).T
    px, _ = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, d.dist)
    return px.reshape(-1, 2)


def roi_canvas(size, roi, fill, channels, rng):
    """A (h, w, channels) float32 canvas of ``size`` (w, h) holding ``fill`` but for random
    values inside ``roi`` (clipped to it); and the clipped ROI."""
    w, h = size
    x0, y0, x1, y1 = roi
    x1, y1 = min(x1, w), min(y1, h)
    canvas = np.full((h, w, channels), fill, np.float32)
    canvas[y0:y1, x0:x1] = rng.random((y1 - y0, x1 - x0, channels), np.float32)
    return canvas, (x0, y0, x1, y1)


@pytest.mark.parametrize("dist", [None, np.zeros(5), np.zeros(8)])
def test_zero_distortion_is_the_identity_without_copies(dist):
    d = OverlayDistorter(K, dist, W, H)
    assert d.identity and d.canvas_size == (W, H)
    np.testing.assert_array_equal(d.canvas_K, K)
    img = np.random.default_rng(0).random((H, W, 4), np.float32)
    assert d.apply(img) is img
    part, box = d.apply_roi(img[10:20, 30:50], (30, 10, 50, 20))
    assert box == (30, 10, 50, 20) and np.shares_memory(part, img)


@pytest.mark.parametrize("dist", [BARREL, PINCUSHION])
def test_canvas_covers_every_frame_pixel_with_a_tight_two_pixel_margin(dist):
    d = OverlayDistorter(K, dist, W, H)
    mx, my = d.maps
    cw, ch = d.canvas_size
    assert mx.shape == my.shape == (H, W) and mx.dtype == np.float32
    # Every bilinear read lies at least 2 px inside the canvas, and the bound is tight
    # (the extreme frame pixel lands less than a pixel further in).
    for m, n in ((mx, cw), (my, ch)):
        assert 2 <= m.min() < 3 and n - 4 < m.max() <= n - 3
    # Barrel distortion squeezes the frame's corners: its canvas is larger than the frame;
    # pincushion the reverse. Same focal lengths either way.
    bigger = dist[0] < 0
    assert (cw > W and ch > H) if bigger else (cw < W and ch < H)
    np.testing.assert_array_equal(np.diag(d.canvas_K), np.diag(K))


@pytest.mark.parametrize("dist", [BARREL, PINCUSHION])
def test_each_frame_pixel_reads_the_canvas_where_the_lens_sees_it(dist):
    # A canvas holding its own pixel coordinates (linear, so bilinear reads are exact up to
    # OpenCV's 1/32 px fixed-point map resolution: ≤ 1/64 px per axis) warped to the frame
    # gives each frame pixel's canvas position; the lens model must send it back onto that
    # frame pixel. 0.05 px leaves 3x that quantisation.
    d = OverlayDistorter(K, dist, W, H)
    cw, ch = d.canvas_size
    gx, gy = np.meshgrid(np.arange(cw, dtype=np.float32), np.arange(ch, dtype=np.float32))
    warped = d.apply(np.dstack([gx, gy, np.zeros_like(gx)]))
    assert warped.shape == (H, W, 3) and warped.dtype == np.float32
    back = canvas_to_frame(d, warped[..., :2].reshape(-1, 2).astype(np.float64))
    fx, fy = np.meshgrid(np.arange(W), np.arange(H))
    err = np.abs(back - np.c_[fx.ravel(), fy.ravel()])
    assert err.max() < 0.05, err.max()


def test_world_points_land_where_projectpoints_puts_them(barrel):
    # A small Gaussian blob (σ = 1.2 px) drawn in the canvas at the pinhole projection of a
    # world point, warped, has its centroid at cv2.projectPoints(X, K, dist). Over the blob
    # (±5 px) the warp is affine to ~1e-3 px, so the centroid moves exactly with it; the rest
    # is the 1/32 px map quantisation averaged over the blob. Points out to the corners,
    # where the lens moves them by ~20 px, so a wrong warp could not pass.
    rng = np.random.default_rng(11)
    rvec, tvec = np.array([0.3, -0.2, 0.1]), np.array([0.05, -0.02, 0.6])
    R, _ = cv2.Rodrigues(rvec)
    target = rng.uniform([8, 8], [W - 9, H - 9], (40, 2))
    target = np.r_[target, [[8, 8], [W - 9, 8], [8, H - 9], [W - 9, H - 9]]]
    # World points that the lens sends onto those targets, at 0.4-0.9 m.
    rays = cv2.undistortPoints(target.reshape(-1, 1, 2), K, BARREL).reshape(-1, 2)
    z = rng.uniform(0.4, 0.9, len(rays))
    X = (np.c_[rays, np.ones(len(rays))] * z[:, None] - tvec) @ R
    cam = X @ R.T + tvec
    canvas_px = (cam @ barrel.canvas_K.T)[:, :2] / cam[:, 2:]
    ref, _ = cv2.projectPoints(X, rvec, tvec, K, BARREL)
    ref = ref.reshape(-1, 2)
    cw, ch = barrel.canvas_size
    gx, gy = np.meshgrid(np.arange(cw), np.arange(ch))
    moved = 0.0
    for c, p in zip(canvas_px, ref, strict=True):
        blob = np.exp(-((gx - c[0]) ** 2 + (gy - c[1]) ** 2) / (2 * 1.2**2)).astype(np.float32)
        out = barrel.apply(blob)
        x0, y0 = (int(v) - 7 for v in np.rint(p))
        win = out[max(y0, 0):y0 + 15, max(x0, 0):x0 + 15]
        wy, wx = np.mgrid[max(y0, 0):y0 + 15, max(x0, 0):x0 + 15]
        centroid = np.array([(win * wx).sum(), (win * wy).sum()]) / win.sum()
        assert np.abs(centroid - p).max() < 0.05, (c, p, centroid)
        moved = max(moved, np.abs(c - barrel.canvas_K[:2, 2] + K[:2, 2] - p).max())
    assert moved > 15  # the lens really moved them


@pytest.mark.parametrize("roi", [(300, 200, 420, 310), (0, 0, 90, 60), (600, 450, 708, 532),
                                 (0, 100, 708, 180)])
def test_roi_warp_equals_the_whole_warp(barrel, roi):
    rng = np.random.default_rng(5)
    for fill, channels in ((0.0, 4), (1.0, 1)):
        canvas, (x0, y0, x1, y1) = roi_canvas(barrel.canvas_size, roi, fill, channels, rng)
        whole = barrel.apply(canvas, fill)
        part, box = barrel.apply_roi(canvas[y0:y1, x0:x1], (x0, y0, x1, y1), fill)
        fx0, fy0, fx1, fy1 = box
        assert part.shape == (fy1 - fy0, fx1 - fx0, channels)
        # Same maps, same interpolation: identical inside the box; outside it the whole
        # warp must read nothing but fill (else the box missed frame pixels).
        np.testing.assert_array_equal(part, whole[fy0:fy1, fx0:fx1])
        outside = np.ones((H, W), bool)
        outside[fy0:fy1, fx0:fx1] = False
        assert np.all(whole[outside] == fill)
        # ... and the box is not lavish: within 3 px of the pixels that do differ from fill.
        changed = np.argwhere(np.any(whole != fill, axis=-1))
        lo, hi = changed.min(0), changed.max(0)
        assert lo[1] - fx0 <= 3 and lo[0] - fy0 <= 3 and fx1 - 1 - hi[1] <= 3
        assert fy1 - 1 - hi[0] <= 3


def test_roi_outside_the_frame_is_empty(barrel):
    # Barrel distortion: the frame's undistorted outline bulges out at the corners, so the
    # canvas above the middle of the top edge (which the top-middle frame pixel reads at
    # canvas row ~17.7) is margin no frame pixel reads; the canvas corner is not.
    cx = int(barrel.canvas_K[0, 2])
    assert barrel.maps[1][0, W // 2] > 16
    part, box = barrel.apply_roi(np.zeros((8, 20), np.float32), (cx - 10, 0, cx + 10, 8))
    assert part is None and box is None
    assert barrel.frame_roi((0, 0, 4, 4)) is not None


def test_channel_layouts_and_bad_input(barrel):
    cw, ch = barrel.canvas_size
    single = np.ones((ch, cw), np.float32)
    assert barrel.apply(single).shape == (H, W)
    assert barrel.apply(single[..., None]).shape == (H, W, 1)
    np.testing.assert_allclose(barrel.apply(single), 1.0, rtol=0, atol=1e-6)
    with pytest.raises(InputError, match="canvas_image"):
        barrel.apply(np.zeros((H, W), np.float32))  # frame-sized, not canvas-sized
    with pytest.raises(InputError, match="canvas_image"):
        barrel.apply(np.zeros((ch, cw, 5), np.float32))
    with pytest.raises(InputError, match="canvas_roi"):
        barrel.apply_roi(np.zeros((4, 4), np.float32), (cw - 2, 0, cw + 2, 4))
    with pytest.raises(InputError, match="dist"):
        OverlayDistorter(K, [0.1, 0.2, 0.3], W, H)
    with pytest.raises(InputError, match="skew"):
        OverlayDistorter(np.array([[600, 2, 320], [0, 600, 240], [0, 0, 1.0]]), BARREL, W, H)


@pytest.mark.parametrize("dist", [None, BARREL])
@pytest.mark.parametrize("roi", [(150, 100, 210, 155), (0, 0, 45, 30), (300, 230, 354, 266)])
def test_coarse_roi_warp_reads_the_coarse_canvas_where_the_lens_sees_it(dist, roi):
    """A part drawn at half the canvas's resolution: every frame pixel reads the coarse
    canvas bilinearly at (c + ½) / 2 − ½ of its canvas position c; inside the box as the
    whole coarse canvas's warp does, outside it nothing but fill."""
    d = OverlayDistorter(K, dist, W, H)
    cw, ch = d.canvas_size
    cw, ch = -(-cw // 2), -(-ch // 2)
    rng = np.random.default_rng(8)
    for fill, channels in ((0.0, 1), (1.0, 3)):
        coarse, (x0, y0, x1, y1) = roi_canvas((cw, ch), roi, fill, channels, rng)
        mx, my = d.maps
        whole = cv2.remap(coarse, (mx + 0.5) / 2 - 0.5, (my + 0.5) / 2 - 0.5, cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=(fill,) * 4)
        whole = whole.reshape(H, W, channels)
        part, box = d.apply_roi(coarse[y0:y1, x0:x1], (x0, y0, x1, y1), fill, step=2)
        fx0, fy0, fx1, fy1 = box
        np.testing.assert_allclose(part.reshape(fy1 - fy0, fx1 - fx0, channels),
                                   whole[fy0:fy1, fx0:fx1], atol=1e-6)
        outside = np.ones((H, W), bool)
        outside[fy0:fy1, fx0:fx1] = False
        assert np.all(whole[outside] == fill)
    with pytest.raises(InputError, match="canvas_roi"):
        d.apply_roi(np.zeros((4, 4), np.float32), (cw - 2, 0, cw + 2, 4), step=2)
