"""The table's albedo read from the AR frames (``pipeline.table_albedo``): points the lens
model cannot project are not read, and not cast."""

import warnings

import numpy as np

from ar_relight.core.calibration import CameraCalibration
from ar_relight.pipeline.table_albedo import TableAlbedoEstimate
from ar_relight.render.radiometry import CameraRadiometry


def test_a_point_the_lens_cannot_project_is_not_read():
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    cal = CameraCalibration(K, np.array([-0.214, 0.082, 0.0007, -0.0005, 0.0]), 640, 480)
    table = np.repeat(np.linspace(1 / 256, 1, 256)[:, None], 3, axis=1).astype(np.float32)
    # One point on the optical axis, one just in front of the camera far to the side: its
    # normalised radius overflows the distortion polynomial (NaN), as the table's far rim can.
    points = np.array([[0.0, 0.0, 1.0], [1e3, 0.0, 1e-300]])
    est = TableAlbedoEstimate(points, cal, CameraRadiometry(table))
    rgb = np.full((480, 640, 3), 128, np.uint8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # NumPy's "invalid value encountered in cast"
        out = est._sample(rgb, 1 / 30, np.eye(4))
    assert np.all(np.isfinite(out[0])) and np.all(np.isnan(out[1]))
