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


def resampled_intrinsics(K, sx, sy=None):
    """(3, 3) float64: the intrinsics ``K`` of an image resampled to ``sx`` (and ``sy``,
    default ``sx``) times its pixels per side, pixel centres kept: position u becomes
    sx (u + ½) − ½ (v likewise); the distortion, on normalised coordinates, stays.

    >>> resampled_intrinsics(np.diag([100.0, 100.0, 1.0]), 2.0)[0].tolist()
    [200.0, 0.0, 0.5]
    """
    sy = sx if sy is None else sy
    K = np.array(K, np.float64)
    K[0] *= sx
    K[1] *= sy
    K[0, 2] += (sx - 1) / 2
    K[1, 2] += (sy - 1) / 2
    return K


def look_at(eye, target, roll_rad=0.0, up=(0.0, 0.0, 1.0)):
    """T_cam_world (4, 4) float64 of a camera at ``eye`` (3,) looking at ``target`` (3,),
    metres, world frame, its image's up towards ``up`` (turned by ``roll_rad``).

    >>> T = look_at([0.0, -2.0, 0.0], [0.0, 0.0, 0.0])
    >>> np.round(camera_centre(T), 9).tolist(), np.round(T[2, :3], 9).tolist()
    ([0.0, -2.0, 0.0], [0.0, 1.0, 0.0])
    """
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    x, y = c * x + s * y, -s * x + c * y
    t = np.eye(4)
    t[:3, :3] = np.stack([x, y, z])
    t[:3, 3] = -t[:3, :3] @ eye
    return t


def orbit_pose(target, distance, yaw_deg, pitch_deg):
    """T_cam_world (4, 4) float64 of a camera ``distance`` metres from ``target`` (3,), world
    frame (Z up), looking at it from azimuth ``yaw_deg`` (about +Z, from +X towards +Y) and
    elevation ``pitch_deg`` (above the horizontal; |pitch| < 90), image up towards +Z.

    >>> T = orbit_pose([0.0, 0.0, 0.1], 2.0, 90.0, 0.0)
    >>> np.round(camera_centre(T), 9).tolist()
    [0.0, 2.0, 0.1]
    """
    target = np.asarray(target, np.float64)
    yaw, pitch = np.radians(float(yaw_deg)), np.radians(float(pitch_deg))
    offset = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw),
                       np.sin(pitch)])
    return look_at(target + float(distance) * offset, target)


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
