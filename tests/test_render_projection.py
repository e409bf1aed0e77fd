"""The OpenGL matrices reproduce OpenCV's pinhole projection (pure NumPy; rasterisation itself
is pinned in test_render_renderer.py)."""

import cv2
import numpy as np
import pytest

from ar_relight.core.errors import InputError
from ar_relight.render import gl_projection, gl_view, ndc_to_pixels, pixels_from_clip

W, H = 640, 480
# Principal point well off the image centre (319.5, 239.5), and unequal focal lengths.
K = np.array([[604.2, 0.0, 352.6], [0.0, 602.8, 216.9], [0.0, 0.0, 1.0]])


def random_pose(rng):
    rvec = rng.normal(size=3)
    R, _ = cv2.Rodrigues(rvec)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, rng.normal(scale=0.3, size=3)
    return T


def points_in_front(rng, T, n):
    """World points whose camera-frame depth lies in [0.2, 3] m and that project near the
    image (some outside it: the formula must hold there too)."""
    z = rng.uniform(0.2, 3.0, n)
    uv = rng.uniform([-100, -100], [W + 100, H + 100], (n, 2))
    cam = np.c_[(uv - K[:2, 2]) / np.diag(K)[:2] * z[:, None], z]
    R, t = T[:3, :3], T[:3, 3]
    return (cam - t) @ R  # R^T (cam - t), row-wise


def test_matrices_reproduce_opencv_projection():
    rng = np.random.default_rng(7)
    Ks = K
    for _ in range(5):
        T = random_pose(rng)
        X = points_in_front(rng, T, 200)
        P, V = gl_projection(Ks, W, H, 0.01, 20.0), gl_view(T)
        assert P.dtype == np.float32 and V.dtype == np.float32
        # The float32 matrices as the GPU gets them, multiplied in float64 here: float32
        # entries carry ~6e-8 relative error, ~1e-4 px on a 640 px image; 1e-3 px leaves 10x.
        clip = np.c_[X, np.ones(len(X))] @ (P.astype(np.float64) @ V.astype(np.float64)).T
        uv, _ = pixels_from_clip(clip, W, H)
        rvec, _ = cv2.Rodrigues(T[:3, :3])
        ref, _ = cv2.projectPoints(X, rvec, T[:3, 3], Ks, np.zeros(5))
        np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-3, rtol=0)
        # w_clip is the camera-frame depth (positive in front).
        np.testing.assert_allclose(clip[:, 3], (X @ T[:3, :3].T + T[:3, 3])[:, 2], rtol=1e-5)


def test_depth_maps_near_to_minus_one_and_far_to_plus_one():
    near, far = 0.05, 12.0
    T = np.eye(4)
    P, V = gl_projection(K, W, H, near, far), gl_view(T)
    X = np.array([[0.0, 0.0, near], [0.01, -0.02, near], [0.3, 0.1, far], [0, 0, 1.0]])
    clip = np.c_[X, np.ones(4)] @ (P.astype(np.float64) @ V).T
    _, depth = pixels_from_clip(clip, W, H)
    np.testing.assert_allclose(depth[:3], [-1, -1, 1], atol=1e-5)
    assert -1 < depth[3] < 1  # monotone in between
    assert np.all(np.diff(pixels_from_clip(
        np.c_[np.zeros((5, 2)), np.linspace(near, far, 5), np.ones(5)] @ (P @ V).T.astype(
            np.float64), W, H)[1]) > 0)


def test_view_turns_opencv_axes_into_opengl_eye_axes():
    T = random_pose(np.random.default_rng(3))
    V = gl_view(T).astype(np.float64)
    X = np.array([0.2, -0.1, 0.5, 1.0])
    cam, eye = T @ X, V @ X
    np.testing.assert_allclose(eye[:3], [cam[0], -cam[1], -cam[2]], atol=1e-6)


def test_ndc_corners_are_opencv_image_corners():
    # OpenCV's image spans [-0.5, W - 0.5] × [-0.5, H - 0.5]; NDC y = +1 is the top row.
    uv = ndc_to_pixels([[-1, 1], [1, -1], [0, 0]], W, H)
    np.testing.assert_allclose(uv, [[-0.5, -0.5], [W - 0.5, H - 0.5],
                                    [(W - 1) / 2, (H - 1) / 2]])


def test_skew_is_refused_as_opencv_ignores_it():
    Ks = K.copy()
    Ks[0, 1] = 1.7
    with pytest.raises(InputError, match="skew"):
        gl_projection(Ks, W, H, 0.01, 20.0)


@pytest.mark.parametrize(("near", "far"), [(0.0, 1.0), (1.0, 0.5), (0.1, np.inf)])
def test_bad_clip_distances_are_refused(near, far):
    with pytest.raises(InputError, match="near"):
        gl_projection(K, W, H, near, far)
