"""OpenGL view and projection matrices that reproduce OpenCV's pinhole camera exactly.

Convention
----------
This module (with :mod:`ar_relight.render.renderer`) is the only place that knows OpenGL's
conventions; everything it takes and returns outside of clip space is in the project's.

- **Camera frame**: OpenCV's (x right, y down, z forward). :func:`gl_view` turns it into
  OpenGL's eye frame (x right, y up, z backward) with ``diag(1, -1, -1)``: a rotation by π
  about x, so handedness, and with it triangle winding, is kept.
- **Pixels**: OpenCV pixel (u, v) has its centre at integer coordinates, row 0 at the *top*;
  the image covers u ∈ [−0.5, W − 0.5], v ∈ [−0.5, H − 0.5]. OpenGL window coordinates with
  ``glViewport(0, 0, W, H)`` put pixel centres at half integers, row 0 at the *bottom*, the
  image covering [0, W] × [0, H]. Hence, exactly,

      x_win = u + 0.5,        y_win = H − 0.5 − v,

  so OpenCV row v is OpenGL row H − 1 − v: an image read back with ``glReadPixels`` has its
  rows flipped relative to OpenCV's (flip them once, on reading).
- **Projection**: with ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` and a camera-frame point
  (x, y, z), z > 0, the pinhole pixel is ``u = fx x / z + cx``, ``v = fy y / z + cy``. A
  nonzero skew ``K[0, 1]`` is refused: OpenCV's projection and undistortion ignore it, so no
  other stage would agree with a renderer that honoured it. :func:`gl_projection` is the
  matrix whose clip coordinates give those pixels through the two equations above, with
  w_clip = z.
- **Depth**: NDC z = −1 at camera-frame depth z = ``near``, +1 at z = ``far``
  (OpenGL's default depth range), the usual hyperbolic mapping in between.
- **Winding**: the whole chain world → window is orientation-preserving, so a triangle that
  is counter-clockwise seen from the camera in the world is counter-clockwise in OpenGL's
  window coordinates (y up): ``front_face = 'ccw'`` culls back faces of outward-CCW meshes.
  (In OpenCV pixel coordinates, v pointing down, the same triangle's signed area is
  negative: code that flipped y in the projection instead would have to cull 'cw'.)
"""

import numpy as np

from ar_relight.core.errors import InputError
from ar_relight.core.validate import check_array

# Camera frame (OpenCV) → eye frame (OpenGL): y and z change sign.
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def check_intrinsics(K):
    """K as (3, 3) float64, refusing what OpenCV's lens model cannot express (skew)."""
    K = check_array("K", K, (3, 3), finite=True).astype(np.float64)
    if K[0, 1] != 0 or K[1, 0] != 0 or np.any(K[2] != [0, 0, 1]) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError("K", f"expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0 "
                              f"(OpenCV's model has no skew), got {K.tolist()}")
    return K


def _projection64(K, width, height, near, far):
    """:func:`gl_projection` in float64 (composed with the view before the one cast)."""
    K = check_intrinsics(K)
    if not (width > 0 and height > 0):
        raise InputError("size", f"width and height must be positive, got {width}×{height}")
    if not (0 < near < far and np.isfinite(far)):
        raise InputError("near/far", f"need 0 < near < far < inf, got near={near}, far={far}")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    W, H = float(width), float(height)
    P = np.zeros((4, 4))
    # Rows 0 and 1 solve x_win = u + 0.5 and y_win = H - 0.5 - v for NDC (see Convention),
    # written in eye coordinates (x_e, y_e, z_e) = (x, -y, -z), with w_clip = -z_e = z.
    P[0] = [2 * fx / W, 0, 1 - 2 * (cx + 0.5) / W, 0]
    P[1] = [0, 2 * fy / H, 2 * (cy + 0.5) / H - 1, 0]
    P[2] = [0, 0, -(far + near) / (far - near), -2 * far * near / (far - near)]
    P[3] = [0, 0, -1, 0]
    return P


def _view64(T_cam_world):
    """:func:`gl_view` in float64."""
    T = check_array("T_cam_world", T_cam_world, (4, 4), finite=True).astype(np.float64)
    return _CV_TO_GL @ T


def gl_projection(K, width, height, near, far):
    """OpenGL projection matrix of an OpenCV pinhole camera (module docstring: Convention).

    Parameters
    ----------
    K : (3, 3) array_like
        OpenCV intrinsics of the image being rendered, pixels (no skew).
    width, height : int
        Image (and viewport) size in pixels.
    near, far : float
        Clip distances along the optical axis, metres, 0 < near < far.

    Returns
    -------
    (4, 4) float32
        ``P`` acting on OpenGL eye coordinates (column vectors: ``clip = P @ eye``).
    """
    return _projection64(K, width, height, near, far).astype(np.float32)


def gl_view(T_cam_world):
    """OpenGL view matrix (world → eye) from an OpenCV pose.

    Parameters
    ----------
    T_cam_world : (4, 4) array_like
        World → OpenCV camera frame, metres.

    Returns
    -------
    (4, 4) float32
        ``diag(1, -1, -1, 1) @ T_cam_world``: world → OpenGL eye frame.
    """
    return _view64(T_cam_world).astype(np.float32)


def ndc_to_pixels(ndc_xy, width, height):
    """OpenGL NDC (x, y) → OpenCV pixel coordinates (u, v) for a (0, 0, W, H) viewport.

    Parameters
    ----------
    ndc_xy : (N, 2) array_like
    width, height : int

    Returns
    -------
    (N, 2) float64
        ``u = (x + 1) W / 2 − 0.5``, ``v = (1 − y) H / 2 − 0.5``.
    """
    ndc = check_array("ndc_xy", ndc_xy, (None, 2)).astype(np.float64)
    u = (ndc[:, 0] + 1) * width / 2 - 0.5
    v = (1 - ndc[:, 1]) * height / 2 - 0.5
    return np.stack([u, v], axis=-1)


def pixels_from_clip(clip, width, height):
    """Clip coordinates → OpenCV pixels and NDC depth (perspective divide, then the viewport).

    Parameters
    ----------
    clip : (N, 4) array_like
        ``P @ V @ [X, 1]`` for each point; w must be nonzero (points in front of the camera
        have w = z_cam > 0).
    width, height : int

    Returns
    -------
    uv : (N, 2) float64
        OpenCV pixel coordinates.
    depth : (N,) float64
        NDC z: −1 at ``near``, +1 at ``far``.
    """
    clip = check_array("clip", clip, (None, 4)).astype(np.float64)
    ndc = clip[:, :3] / clip[:, 3:4]
    return ndc_to_pixels(ndc[:, :2], width, height), ndc[:, 2]
