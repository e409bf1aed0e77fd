"""Shared fixtures: paths to the bundled recording and to ../shared/data (skipped if absent)."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"
RECORDING = ROOT / "recordings" / "tabletop_default"


def one_line_error(r, *words):
    """The user-error rule for a finished ``subprocess.run``: status 2, one stderr line, no
    traceback, each of ``words`` in the line."""
    assert r.returncode == 2, r
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])


@pytest.fixture(scope="session")
def recording():
    from ar_relight.core.recording import load_recording

    return load_recording(RECORDING)


@pytest.fixture(scope="session")
def truth(recording):
    import json

    return json.loads((recording.truth / "truth.json").read_text())


@pytest.fixture
def recording_copy(tmp_path):
    """The bundled recording's manifest as a dict, to be broken by a test, with its frames
    linked and its calibration folder copied (a capture may store a recovered response
    there: the repository's must stay as it is). Returns (manifest, write(manifest) ->
    the copy's folder, the copied calibration folder)."""
    import json
    import os
    import shutil

    rec = tmp_path / "recordings" / "copy"
    rec.mkdir(parents=True)
    for name in ("ar", "probe", "calibration", "response", "truth"):
        os.symlink(RECORDING / name, rec / name)
    shutil.copytree(ROOT / "calibration", tmp_path / "calibration")
    manifest = json.loads((RECORDING / "manifest.json").read_text())

    def write(m):
        (rec / "manifest.json").write_text(json.dumps(m))
        return rec

    return manifest, write, tmp_path / "calibration"


@pytest.fixture
def shared_data():
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared test data not present at {SHARED_DATA}")
    return SHARED_DATA


def mitsuba_or_skip():
    """Mitsuba 3 is the optional 'truth' extra: tests of the renderer need it."""
    return pytest.importorskip("mitsuba", reason="Mitsuba 3 ('truth' extra) not installed")


@pytest.fixture(scope="session")
def probe_brackets(recording):
    """Both bundled probe sequences, decoded: {sequence id: list of Bracket}."""
    from ar_relight.capture import load_sequence

    return {s.id: load_sequence(s) for s in recording.probe_sequences}


@pytest.fixture(scope="session")
def probe_response(recording):
    """The probe camera's inverse response stored next to its calibration."""
    from ar_relight.capture import read_response, response_path

    return read_response(response_path(recording.probe_calibration))


@pytest.fixture(scope="session")
def frames(recording):
    """All AR frames of the bundled recording, RGB."""
    import cv2

    cap = cv2.VideoCapture(str(recording.ar_video))
    out = []
    try:
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            out.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    finally:
        cap.release()
    assert len(out) == len(recording.ar_frames)
    return out


@pytest.fixture(scope="session")
def calib(recording):
    """The AR camera's calibration."""
    from ar_relight.core.calibration import read_calibration

    return read_calibration(recording.ar_calibration)
