"""Shared fixtures: paths to the bundled recording and to ../shared/data (skipped if absent)."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"
RECORDING = ROOT / "recordings" / "tabletop_default"


@pytest.fixture(scope="session")
def recording():
    from ar_relight.core.recording import load_recording

    return load_recording(RECORDING)


@pytest.fixture(scope="session")
def truth(recording):
    import json

    return json.loads((recording.truth / "truth.json").read_text())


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
