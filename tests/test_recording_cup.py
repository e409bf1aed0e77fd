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
    """The cup's second probe sequence completes after the last frame: its four later truth
    frames are left out (no pipeline shows that light yet). The probe stands 0.2 m beside the
    cup; the recording says where, and the replay moves its maps to the cup
    (``envmap.parallax``). The RMS over all covered pixels and over the interior, the shadow
    and PSNR meet the issue's targets. The mean is the method's 2 % target plus the
    recovered AR response's scale: the composite's every pixel goes out through that
    response, whose recovery is held to 2 % (``capture.response``'s target, in its median
    over the levels, which is where its scale shows); with the true response the cup meets
    the 2 % (``bench composite``, BENCHMARKS.md)."""
    out, ev, printed = cup_replayed
    assert ev["light_not_seen"] == [80, 85, 90, 95]
    assert len(ev["composites"]) == 4
    # target |mean| <= 2 %, plus the recovered response's 2 % scale tolerance
    assert abs(ev["object_mean_rel_median"]) <= 0.02 + 0.02, ev["summary"]
    assert ev["interior_rel_rms_median"] <= 0.05, ev["summary"]  # target: rel. RMS <= 5 %
    assert ev["object_rel_rms_median"] <= 0.05, ev["summary"]  # target: rel. RMS <= 5 %
    assert ev["shadow_rel_rms_median"] <= 0.04, ev["summary"]  # target: shadow <= 4 %
    assert ev["psnr_db_median"] >= 35, ev["summary"]  # target: PSNR >= 35 dB
    # The shadow target means something here: the bare frame, without the shadow, misses it.
    assert ev["shadow_bare_rel_rms_median"] > 0.04, ev["summary"]
    assert "left out: taken before the probe had seen their light" in printed
    html = (out / "report.html").read_text()
    assert html.count("<img") >= 3 + 6 * 3  # plots, and 3 frames side by side
    assert "composite vs truth" in printed
