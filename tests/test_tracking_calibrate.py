"""The lens models a calibration fits (tracking.calibrate.DIST_MODELS): the one list the
command's choices come from, and an unknown model refused by name before any image is read."""

import pytest

from ar_relight.cli import build_parser
from ar_relight.core.board import DEFAULT_BOARD
from ar_relight.core.errors import ParameterError
from ar_relight.tracking.calibrate import DEFAULT_DIST_MODEL, DIST_MODELS, calibrate_charuco


def test_an_unknown_model_is_refused_by_name_before_the_images(tmp_path):
    with pytest.raises(ParameterError) as e:
        calibrate_charuco([tmp_path / "missing.png"], DEFAULT_BOARD, "k9")
    assert e.value.what == "dist_model" and "k9" in str(e.value)
    assert all(name in str(e.value) for name in DIST_MODELS)


def test_the_command_offers_the_registry_and_its_default():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices["calibrate"]
    flag = next(a for a in sub._actions if a.dest == "dist_model")
    assert tuple(flag.choices) == tuple(DIST_MODELS) and flag.default == DEFAULT_DIST_MODEL
