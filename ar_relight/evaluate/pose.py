"""The replay's rendered poses, and their error against the truth's camera poses."""

import numpy as np

from ar_relight.tracking.pose import rotation_error_deg, translation_error_m


def tracked_poses(rows):
    """{frame: (4, 4) float64 T_cam_world (metres)} of the frames a replay rendered at a pose.

    ``rows``: the replay's per-frame rows (``ReplayResult.rows``); a row without ``rvec_x``
    (or with it empty) had no pose.
    """
    import cv2

    out = {}
    for r in rows:
        if r.get("rvec_x", "") == "":
            continue
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(np.array([r["rvec_x"], r["rvec_y"], r["rvec_z"]]))[0]
        T[:3, 3] = (r["tvec_x_m"], r["tvec_y_m"], r["tvec_z_m"])
        out[r["frame"]] = T
    return out


def pose_errors(rows, truth):
    """Per frame with a rendered pose: rotation (deg) and translation (m) error vs truth.

    ``truth``: the recording's truth.json, whose ``ar_poses_T_cam_world`` holds one (4, 4)
    pose per AR frame. Returns {"frame", "rotation_deg", "translation_m"}: lists, in row order.
    """
    true = truth["ar_poses_T_cam_world"]
    out = {"frame": [], "rotation_deg": [], "translation_m": []}
    for frame, T in tracked_poses(rows).items():
        if frame >= len(true):
            continue
        Tt = np.asarray(true[frame])
        out["frame"].append(frame)
        out["rotation_deg"].append(rotation_error_deg(T, Tt))
        out["translation_m"].append(translation_error_m(T, Tt))
    return out
