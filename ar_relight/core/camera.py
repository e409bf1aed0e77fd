"""Camera geometry shared by every stage: the probe rig's angles and OpenCV's lens model.

Convention
----------
OpenCV camera frame (x right, y down, z forward), pixel centres at integer coordinates.
``R_world_cam`` has the camera axes in world coordinates as columns, so a camera-frame ray
``d`` points along ``R_world_cam @ d`` in the world.
"""

import cv2
import numpy as np

from ar_relight.core.validate import check_array

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


def camera_centre(T_cam_world):
    """Where a camera stands, (3,) float64 world frame, from its pose ``T_cam_world`` (4, 4),
    world → camera: ``-R^T t``.

    >>> T = np.eye(4); T[:3, 3] = [0.0, 0.0, 2.0]
    >>> camera_centre(T).tolist()
    [0.0, 0.0, -2.0]
    """
    T = np.asarray(T_cam_world, np.float64)
    return -T[:3, :3].T @ T[:3, 3]


def rig_rotation(yaw_deg, pitch_deg):
    """R_world_cam (3, 3) float64 of the probe on its bracket: optical axis at azimuth ``yaw``
    (about world +Z, from +X towards +Y) and elevation ``pitch`` above the horizon, image
    rows level (the camera's x axis horizontal)."""
    y, p = np.radians(yaw_deg), np.radians(pitch_deg)
    z = np.array([np.cos(p) * np.cos(y), np.cos(p) * np.sin(y), np.sin(p)])
    x = np.array([np.sin(y), -np.cos(y), 0.0])
    return np.stack([x, np.cross(z, x), z], axis=1)


def pixel_rays(K, dist, width, height, supersample=1):
    """Unit ray directions (camera frame) through a grid of sub-pixel positions.

    Returns (height * s, width * s, 3) float64 for s = ``supersample``, sub-pixels at the
    centres of an s x s split of each pixel (OpenCV pixel centres at integers).
    """
    s = supersample
    xs = (np.arange(width * s) + 0.5) / s - 0.5
    ys = (np.arange(height * s) + 0.5) / s - 0.5
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel()], -1).reshape(-1, 1, 2)
    n = cv2.undistortPoints(pts, K, np.asarray(dist, float), None, None, None,
                            _UNDISTORT_CRITERIA).reshape(height * s, width * s, 2)
    d = np.concatenate([n, np.ones((*n.shape[:2], 1))], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def project_rays(rays_cam, K, dist):
    """Camera-frame directions (N, 3) with z > 0 → distorted pixel coordinates (N, 2) float64."""
    rays_cam = check_array("rays_cam", rays_cam, (None, 3))
    px, _ = cv2.projectPoints(np.ascontiguousarray(rays_cam, np.float64).reshape(-1, 1, 3),
                              np.zeros(3), np.zeros(3), np.asarray(K, float),
                              np.asarray(dist, float))
    return px.reshape(-1, 2)
