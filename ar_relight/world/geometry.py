"""Camera poses and lens mapping shared by the simulated cameras.

Convention
----------
A pose is ``T_cam_world`` (4x4, world points into the camera frame), OpenCV camera frame
(x right, y down, z forward). ``R_world_cam`` = its rotation's transpose: columns are the
camera axes in world coordinates.
"""

import cv2
import numpy as np

# The rig and lens geometry is shared with the pipeline; re-exported for the world's modules.
from ar_relight.core.camera import pixel_rays, rig_rotation

__all__ = ["look_at", "pixel_rays", "project", "rig_rotation"]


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


def project(points_world, T_cam_world, K, dist):
    """World points (N, 3) → distorted pixel coordinates (N, 2) float64."""
    rvec, _ = cv2.Rodrigues(T_cam_world[:3, :3])
    px, _ = cv2.projectPoints(np.asarray(points_world, float).reshape(-1, 1, 3), rvec,
                              T_cam_world[:3, 3], K, np.asarray(dist, float))
    return px.reshape(-1, 2)
