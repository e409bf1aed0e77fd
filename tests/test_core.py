import errno
import os

import numpy as np
import pytest

from ar_relight.core import ShapeError, check_array
from ar_relight.core.atomic import atomic_path, write_text
from ar_relight.core.board import BOARD_TO_WORLD, BoardSpec, board_to_world
from ar_relight.core.equirect import (
    bilinear_taps,
    direction_to_uv,
    pixel_directions,
    pixel_solid_angles,
    sample_bilinear,
    uv_to_direction,
)
from ar_relight.core.errors import InputError


def test_check_array_names_expected_and_actual():
    with pytest.raises(ShapeError, match=r"env: expected shape \(\*, \*, 3\), got \(4, 8\)"):
        check_array("env", np.zeros((4, 8)), (None, None, 3))
    with pytest.raises(ShapeError, match="2 of 6 values are NaN or Inf"):
        check_array("x", np.array([1, np.nan, 2, np.inf, 3, 4.0]), (6,), finite=True)
    a = np.zeros((2, 3), np.float32)
    assert check_array("a", a, (2, None), dtype=np.float32) is a


def _masking_an_interrupt():
    """What np.savez raises when Ctrl-C lands mid-entry: its zip file refuses to close."""
    error = ValueError("Can't close the ZIP file while there is an open writing handle on it")
    error.__context__ = KeyboardInterrupt()
    return error


@pytest.mark.parametrize("error, raised", [
    (RuntimeError("a bug"), RuntimeError),
    (KeyboardInterrupt(), KeyboardInterrupt),  # Ctrl-C, and SIGTERM as the CLI handles it
    (_masking_an_interrupt(), KeyboardInterrupt),
    (OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)), InputError),  # the disk is full
], ids=["bug", "interrupt", "masked-interrupt", "disk-full"])
def test_atomic_write_leaves_nothing_on_failure(tmp_path, error, raised):
    target = tmp_path / "out.txt"
    write_text(target, "old")
    with pytest.raises(raised) as e, atomic_path(target) as tmp:
        tmp.write_text("half")
        raise error
    if raised is InputError:
        assert e.value.what == str(target) and "No space left on device" in e.value.problem
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]
    assert oct(os.stat(target).st_mode & 0o044) != "0o0"  # readable by others, not 0600


def test_equirect_round_trip_and_convention():
    rng = np.random.default_rng(1)
    d = rng.normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    u, v = direction_to_uv(d)
    assert np.all((u >= 0) & (u < 1) & (v >= 0) & (v <= 1))
    np.testing.assert_allclose(uv_to_direction(u, v), d, atol=1e-12)
    # Pinned convention: +Z at v = 0, +X at u = 0, +Y at u = 1/4, -Z at v = 1.
    u, v = direction_to_uv(np.array([[0, 0, 1.0], [1, 0, 0], [0, 1, 0], [0, 0, -1]]))
    np.testing.assert_allclose(v, [0, 0.5, 0.5, 1])
    np.testing.assert_allclose(u[1:3], [0, 0.25])


def test_pixel_solid_angles_sum_to_sphere():
    for h in (1, 8, 64, 512):
        np.testing.assert_allclose(pixel_solid_angles(h).sum(), 4 * np.pi, rtol=1e-12)
    d = pixel_directions(16)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1, atol=1e-12)


def test_bilinear_lookup_wraps_and_is_exact_at_centres():
    rng = np.random.default_rng(2)
    env = rng.random((8, 16, 3)).astype(np.float32)
    d = pixel_directions(8)
    np.testing.assert_allclose(sample_bilinear(env, d), env, rtol=1e-5)
    # Across the u seam, half way between the last and first column.
    dseam = uv_to_direction(np.array([0.0]), np.array([(3 + 0.5) / 8]))
    np.testing.assert_allclose(sample_bilinear(env, dseam)[0], (env[3, 0] + env[3, -1]) / 2,
                               rtol=1e-5)
    with pytest.raises(ShapeError, match=r"expected shape \(8, 16, 3\), got \(8, 8, 3\)"):
        sample_bilinear(np.zeros((8, 8, 3)), d)


def test_bilinear_taps_are_the_lookups_weights():
    """The taps, applied to any map, give sample_bilinear's values (seam and poles included),
    and their weights sum to 1."""
    rng = np.random.default_rng(3)
    env = rng.random((8, 16, 3)).astype(np.float32)
    d = rng.normal(size=(500, 3))
    d = np.r_[d, [[0, 0, 1], [0, 0, -1], [1, -1e-9, 0]]]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    idx, wt = bilinear_taps(8, d)
    assert idx.shape == wt.shape == (len(d), 4) and idx.min() >= 0 and idx.max() < 8 * 16
    np.testing.assert_allclose(wt.sum(axis=1), 1.0, rtol=1e-12)
    taps = (env.reshape(-1, 3)[idx] * wt[..., None]).sum(axis=1)
    np.testing.assert_allclose(taps, sample_bilinear(env, d), rtol=1e-5)


def test_board_world_frame_is_right_handed_z_up():
    assert np.linalg.det(BOARD_TO_WORLD) == pytest.approx(1.0)
    spec = BoardSpec("charuco", "DICT_5X5_100", 7, 5, 0.04, 0.03)
    pts = spec.corner_points_world()
    assert pts.shape == (24, 3) and np.all(pts[:, 2] == 0)
    # Printed image rows go down the board's y: in the world they go towards -Y.
    assert pts[:, 1].max() < 0 and pts[:, 0].min() > 0
    assert spec.image(1000).shape == (200, 280)
    np.testing.assert_allclose(board_to_world([[0.1, 0.2, 0.3]]), [[0.1, -0.2, -0.3]])


def test_board_spec_errors_name_the_field():
    good = BoardSpec("charuco", "DICT_5X5_100", 7, 5, 0.04, 0.03).to_dict()
    with pytest.raises(InputError, match=r"board.dictionary: 'DICT_NOPE'"):
        BoardSpec.from_dict(dict(good, dictionary="DICT_NOPE"))
    with pytest.raises(InputError, match=r"board.marker_length_m: 0.05 must be smaller"):
        BoardSpec.from_dict(dict(good, marker_length_m=0.05))
    with pytest.raises(InputError, match=r"board.squares_x: missing"):
        BoardSpec.from_dict({k: v for k, v in good.items() if k != "squares_x"})


def test_json_outputs_are_strict_json(tmp_path):
    # No file the tools write holds NaN or Infinity (not JSON; many readers refuse them).
    import json
    import math

    from ar_relight.core.atomic import write_json

    write_json(tmp_path / "x.json", {"a": math.nan, "b": [1.0, -math.inf, np.float32(2)],
                                     "c": {"d": np.array([np.nan, 3.0])}, "e": np.int64(4)})
    text = (tmp_path / "x.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [1.0, None, 2.0], "c": {"d": [None, 3.0]},
                                "e": 4}
