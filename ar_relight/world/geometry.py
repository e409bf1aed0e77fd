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
from ar_relight.core.camera import look_at, pixel_rays, rig_rotation

__all__ = ["look_at", "pixel_rays", "project", "rig_rotation"]


def project(points_world, T_cam_world, K, dist):
    """World points (N, 3) → distorted pixel coordinates (N, 2) float64."""
    rvec, _ = cv2.Rodrigues(T_cam_world[:3, :3])
    px, _ = cv2.projectPoints(np.asarray(points_world, float).reshape(-1, 1, 3), rvec,
                              T_cam_world[:3, 3], K, np.asarray(dist, float))
    return px.reshape(-1, 2)
