"""``capture PHOTOS --geometry rig``: loose photos of the scanning rig, each listed with its
exposure and view, make the same map as the recording that holds the same frames."""

import os

import numpy as np
from test_cli import run

from ar_relight.envmap import read_envmap

from conftest import RECORDING, ROOT, one_line_error

RESPONSE = ROOT / "calibration" / "tabletop_default_probe_response.csv"
CALIBRATION = ROOT / "calibration" / "tabletop_default_probe.yml"


def _photos(tmp_path, recording, angles=True):
    """The first probe sequence's frames linked into a folder, with a list file."""
    lines, files = ["# times: seconds"], []
    for view in recording.probe_sequences[0].views:
        for f in view.frames:
            name = f"y{view.yaw_deg:g}_p{view.pitch_deg:g}_{f.file.name}"
            os.symlink(f.file, tmp_path / name)
            files.append(str(tmp_path / name))
            extra = f" {view.yaw_deg!r} {view.pitch_deg!r}" if angles else ""
            lines.append(f"{name} {f.exposure_s!r}{extra}")
    (tmp_path / "list.txt").write_text("\n".join(lines) + "\n")
    return files


def test_rig_photos_give_the_recordings_map(tmp_path, recording):
    files = _photos(tmp_path, recording)
    r = run("capture", *files, "--geometry", "rig", "--list", str(tmp_path / "list.txt"),
            "--calibration", str(CALIBRATION), "--response", str(RESPONSE),
            "--size", "128x64", "--out", str(tmp_path / "photos.exr"))
    assert r.returncode == 0, r.stderr
    assert "12 views, 60 photos (rig)" in r.stdout
    r = run("capture", str(RECORDING), "--response", str(RESPONSE), "--size", "128x64",
            "--out", str(tmp_path / "recording.exr"))
    assert r.returncode == 0, r.stderr
    # The same frames, times, angles, response and operator: the same map, bit for bit.
    np.testing.assert_array_equal(read_envmap(tmp_path / "photos.exr"),
                                  read_envmap(tmp_path / "recording.exr"))


def test_rig_photos_need_their_angles_and_the_calibration(tmp_path, recording):
    files = _photos(tmp_path, recording, angles=False)
    lst = str(tmp_path / "list.txt")
    one_line_error(run("capture", *files, "--geometry", "rig", "--list", lst,
                       "--out", str(tmp_path / "x.exr")), "--calibration")
    one_line_error(run("capture", *files, "--geometry", "rig", "--list", lst, "--calibration",
                       str(CALIBRATION), "--out", str(tmp_path / "x.exr")),
                   "no rig angles for this photo")
    assert not (tmp_path / "x.exr").exists()
