"""Camera poses and lens mapping shared by the simulated cameras.

Convention
----------
A pose is ``T_cam_world`` (4x4, world points into the camera frame), OpenCV camera frame
(x right, y down, z forward). ``R_world_cam`` = its rotation's transpose: columns are the
camera axes in world coordinates.
"""

import cv2
import numpy as np

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


def look_at(eye, target, roll_rad=0.0, up=(0.0, 0.0, 1.0)):
    """T_cam_world (4, 4) float64 of a camera at ``eye`` looking at ``target``."""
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


def rig_rotation(yaw_deg, pitch_deg):
    """R_world_cam (3, 3) of the probe on its bracket: optical axis at azimuth ``yaw`` (about
    +Z, from +X towards +Y) and elevation ``pitch`` above the horizon, image rows level."""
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


def project(points_world, T_cam_world, K, dist):
    """World points (N, 3) → distorted pixel coordinates (N, 2) float64."""
    rvec, _ = cv2.Rodrigues(T_cam_world[:3, :3])
    px, _ = cv2.projectPoints(np.asarray(points_world, float).reshape(-1, 1, 3), rvec,
                              T_cam_world[:3, 3], K, np.asarray(dist, float))
    return px.reshape(-1, 2)
