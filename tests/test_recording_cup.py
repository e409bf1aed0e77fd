"""The second recorded world (``make-recordings --world second``): the cup off the board's
centre, coloured lamps, a brighter window, the probe beside the board, another camera path.
Its truth frames hold to the same rules as the default recording's, and the replay meets the
same targets against them: nothing is tuned to one scene."""

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
from test_truth import check_truth_frames

from ar_relight.cli import main
from ar_relight.core.recording import load_recording

CUP = Path(__file__).resolve().parents[1] / "recordings" / "tabletop_cup"


@pytest.fixture(scope="module")
def cup():
    rec = load_recording(CUP)
    return rec, json.loads((rec.truth / "truth.json").read_text())


def test_cup_truth_frames(cup):
    check_truth_frames(*cup)


def test_the_probe_sees_the_room_from_elsewhere(cup):
    """The probe stands 0.2 m from the cup: its maps are not the ones the cup is lit by."""
    from ar_relight.envmap import read_envmap

    rec, truth = cup
    probe, eye = np.asarray(truth["probe_at_m"]), np.asarray(truth["truth_eye_m"])
    assert np.linalg.norm((probe - eye)[:2]) > 0.15
    for s in truth["lighting_states"]:
        at_cup = read_envmap(rec.truth / s["env"])
        at_probe = read_envmap(rec.truth / s["env"].replace(".exr", "_probe.exr"))
        assert at_cup.shape == at_probe.shape
        assert np.abs(at_cup - at_probe).max() > 0.1 * at_cup.max()


@pytest.fixture(scope="module")
def cup_replayed(tmp_path_factory, cup):
    _, truth = cup
    out = tmp_path_factory.mktemp("cup")
    x, y = truth["object"]["placement_xy_m"]
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["replay", str(CUP), "--mesh", truth["object"]["name"], "--at",
                     f"{x},{y}", "--out", str(out)]) == 0
    return out, json.loads((out / "truth_errors.json").read_text()), printed.getvalue()


def test_cup_composite_against_truth(cup_replayed):
    """Both of the cup's lights are shown and scored: every truth frame. The probe stands
    0.2 m beside the cup; the recording says where, and the replay moves its maps to the cup
    (``envmap.parallax``). The AR camera is less than half as sensitive as the probe, with
    other white balances, and halves its exposure unannounced: the camera scale found on the
    table puts the object in its units. The same targets as the default recording's."""
    from test_pipeline_replay import composite_targets

    out, ev, printed = cup_replayed
    composite_targets(ev)
    assert "every covered pixel" in printed and "followed" in printed
    html = (out / "report.html").read_text()
    assert html.count("<img") >= 3 + 6 * 3  # plots, and 3 frames side by side
    assert "composite vs truth" in printed
