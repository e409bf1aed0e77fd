"""Camera indices are checked before OpenCV sees them (``core.devices``): -1 ("any camera")
crashed the process, a number beyond a C int gave OpenCV's overload traceback, and OpenCV
reads N // 100 as a backend. Every path that opens a camera by number refuses them on one
line naming its flag."""

import pytest
from test_cli import run

from ar_relight.core.devices import DEVICE_INDEX, device_index
from ar_relight.core.errors import ParameterError

from conftest import RECORDING, ROOT, one_line_error

BAD = ["-1", "99999999999", "100", "1e3", "x", ""]


def test_indices_0_to_99_and_nothing_else():
    assert [device_index(v) for v in (0, "7", " 42 ", DEVICE_INDEX.hi)] == [0, 7, 42, 99]
    for v in (*BAD, -1, 2**31, 3.0, True, None):
        with pytest.raises(ParameterError, match=r"^what: a camera index is an integer"):
            device_index(v, "what")


@pytest.mark.parametrize("index", ["-1", "99999999999", "100"])
def test_calibrate_response_refuses_an_index_opencv_would_misread(tmp_path, index):
    r = run("calibrate-response", f"--camera={index}", "--out", str(tmp_path / "r.csv"))
    one_line_error(r, "--camera", repr(index))
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("probe", ["camera:-1", "camera:99999999999", "camera:abc"])
def test_live_refuses_a_probe_camera_index_opencv_would_misread(probe):
    r = run("live", "--camera", str(RECORDING), "--probe", probe, "--mesh", "sphere_cluster")
    one_line_error(r, "--probe", repr(probe))


@pytest.mark.parametrize("index", ["-1", "99999999999"])
def test_live_refuses_an_ar_camera_index_opencv_would_misread(index):
    calibration = ROOT / "calibration" / "tabletop_default_ar.yml"
    r = run("live", f"--camera={index}", "--probe", str(RECORDING), "--mesh",
            "sphere_cluster", "--calibration", str(calibration))
    one_line_error(r, "--camera", repr(index))
