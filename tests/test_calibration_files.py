"""Every file under calibration/ is what the code makes from the bundled recordings: each
camera's calibration from its ChArUco images (the fit make-recordings runs) and each camera's
response from its brackets (the recovery the pipeline runs), made again here and compared."""

import numpy as np
import pytest

from ar_relight.capture.response import ar_camera_response, probe_camera_response, read_response
from ar_relight.core.calibration import read_calibration
from ar_relight.core.recording import load_recording
from ar_relight.tracking.calibrate import calibrate_charuco
from ar_relight.world.generate import CALIBRATION_MODELS

from conftest import ROOT

RECORDINGS = [ROOT / "recordings" / n for n in ("tabletop_default", "tabletop_cup")]
# The fits are deterministic on one machine; another machine's BLAS and OpenCV build may round
# the last bits of an iterative solve differently. A millionth of the value is far below
# anything a calibration or response error could hide in (a pixel is 1e-3 of a focal length).
RTOL = 1e-6


def test_every_calibration_file_belongs_to_a_recording():
    names = {f"{r.name}_{cam}{tail}" for r in RECORDINGS for cam in CALIBRATION_MODELS
             for tail in (".yml", "_response.csv")}
    assert {p.name for p in (ROOT / "calibration").iterdir()} == names


@pytest.mark.parametrize("path", RECORDINGS, ids=lambda p: p.name)
def test_calibrations_are_what_their_images_give(path):
    rec = load_recording(path)
    files = {"ar": rec.ar_calibration, "probe": rec.probe_calibration}
    for seq in rec.calibration_sequences:
        result = calibrate_charuco(list(seq.images), seq.board, CALIBRATION_MODELS[seq.camera])
        stored = read_calibration(files[seq.camera])
        np.testing.assert_allclose(result.calibration.camera_matrix, stored.camera_matrix,
                                   rtol=RTOL, atol=1e-9, err_msg=seq.camera)
        np.testing.assert_allclose(result.calibration.dist_coeffs, stored.dist_coeffs,
                                   rtol=RTOL, atol=1e-9, err_msg=seq.camera)
        assert (stored.width, stored.height) == (result.calibration.width,
                                                 result.calibration.height)


@pytest.mark.parametrize("path", RECORDINGS, ids=lambda p: p.name)
def test_responses_are_what_their_brackets_give(path):
    from ar_relight.capture.response import response_path

    rec = load_recording(path)
    for camera, recover, calib in (("ar", ar_camera_response, rec.ar_calibration),
                                   ("probe", probe_camera_response, rec.probe_calibration)):
        made, _ = recover(rec, recover=True, store=False)
        stored = read_response(response_path(calib))
        np.testing.assert_allclose(made.table, stored.table, rtol=RTOL, atol=1e-9,
                                   err_msg=camera)
