"""A recording's AR camera made larger: the scaled intrinsics project as the resized image
shows, and the upscaled recording is tracked to the same pose."""

import cv2
import numpy as np
import pytest

from ar_relight.bench.upscaled import scaled_calibration, upscaled_recording
from ar_relight.core.calibration import CameraCalibration, read_calibration
from ar_relight.core.errors import InputError
from ar_relight.tracking.pose import rotation_error_deg, translation_error_m


def test_scaled_intrinsics_project_where_the_resized_image_puts_points(recording):
    """Pixel centres kept: a point the original camera sees at (u, v) the scaled one sees at
    (s_x (u + ½) − ½, s_y (v + ½) − ½), through the lens's distortion too, for a change of
    aspect (640x480 → 1280x720: s_x 2, s_y 1.5)."""
    cal = read_calibration(recording.ar_calibration)
    big = scaled_calibration(cal, 1280, 720)
    assert (big.width, big.height) == (1280, 720)
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-0.4, 0.4, (200, 2)), rng.uniform(0.5, 1.5, 200)]
    zero = np.zeros(3)
    a = cv2.projectPoints(pts, zero, zero, cal.camera_matrix, cal.dist_coeffs)[0].reshape(-1, 2)
    b = cv2.projectPoints(pts, zero, zero, big.camera_matrix, big.dist_coeffs)[0].reshape(-1, 2)
    s = np.array([1280 / cal.width, 720 / cal.height])
    np.testing.assert_allclose(b, s * (a + 0.5) - 0.5, atol=1e-9)
    with pytest.raises(InputError, match="image_width"):
        scaled_calibration(CameraCalibration(cal.camera_matrix, cal.dist_coeffs, None, None),
                           1280, 720)


def test_upscaled_recording_is_tracked_to_the_same_pose(recording, tmp_path):
    """The board in an upscaled frame, posed with the scaled intrinsics, is where it is in
    the original frame: within 0.5° and 2 mm (the tracker's own targets)."""
    from ar_relight.core.recording import load_recording
    from ar_relight.tracking.tracker import Tracker

    big = load_recording(upscaled_recording(recording, 1280, 720, tmp_path / "big"))
    assert len(big.ar_frames) == len(recording.ar_frames) and big.truth is None
    cal_big = read_calibration(big.ar_calibration)
    poses = []
    for rec, cal in ((recording, read_calibration(recording.ar_calibration)), (big, cal_big)):
        cap = cv2.VideoCapture(str(rec.ar_video))
        for _ in range(10):
            _, bgr = cap.read()
        cap.release()
        assert bgr.shape[1::-1] == (cal.width, cal.height)
        st = Tracker(rec.board, cal, filter=False).update(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB),
                                                           0.0)
        assert st.status == "tracked"
        poses.append(st.raw_T_cam_world)
    assert rotation_error_deg(*poses) < 0.5 and translation_error_m(*poses) < 2e-3
