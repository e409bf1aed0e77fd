"""ar_relight.envmap.io: reading, checking, repairing and writing environment maps."""

import logging
import subprocess
import sys

import numpy as np
import pytest

from ar_relight.core.equirect import from_file
from ar_relight.core.errors import InputError, ShapeError
from ar_relight.core.imageio import write_exr
from ar_relight.envmap import read_envmap, repair_envmap, write_envmap

from conftest import RECORDING

TRUTH = RECORDING / "truth"


def _write_raw_exr(path, rgb):
    """Write an EXR without core's finiteness check, as a broken capture tool might."""
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"RGB": np.ascontiguousarray(rgb, np.float32)}) as f:
        f.write(str(path))


def _bad_map():
    """16 x 32 map: 3 non-finite pixels (+Inf, NaN, -Inf) and 2 negative ones."""
    env = np.full((16, 32, 3), 0.5, np.float32)
    env[3, 4] = [2.0, 7.0, 1.0]  # the largest finite value is 7
    env[0, 0, 1] = np.inf
    env[1, 2, 0] = np.nan
    env[5, 6, 2] = -np.inf
    env[7, 8] = [-0.25, 0.5, 0.5]
    env[9, 10, 1] = -1e-3
    return env


def test_import_pulls_in_no_renderer_and_no_colour_science():
    code = ("import sys, ar_relight.envmap; print(sorted(m for m in ('moderngl', 'mitsuba', "
            "'embreex', 'glcontext', 'colour') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "[]"


def test_exr_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    env = (rng.random((8, 16, 3)) ** 4 * 1e5).astype(np.float32)
    env[0, 0] = 1e5  # beyond float16's 65504
    write_envmap(tmp_path / "e.exr", env, half=True)  # half refused: a value exceeds 65504
    np.testing.assert_array_equal(read_envmap(tmp_path / "e.exr"), env)
    small = env / np.float32(1e5)
    write_envmap(tmp_path / "s.exr", small, half=True)
    # float16 keeps 11 significant bits: relative rounding <= 2^-11 = 4.9e-4 (normal range);
    # atol covers values below float16's smallest normal, 6.1e-5.
    np.testing.assert_allclose(read_envmap(tmp_path / "s.exr"), small, rtol=5e-4, atol=6.1e-5)


def test_truth_maps_read():
    for name in ("env_lamp_left.exr", "env_lamp_right.exr"):
        env = read_envmap(TRUTH / name)
        assert env.shape == (256, 512, 3) and env.dtype == np.float32
        assert np.isfinite(env).all() and env.min() >= 0


def test_nan_inf_negative_refused_with_counts_and_path(tmp_path):
    path = tmp_path / "broken.exr"
    _write_raw_exr(path, _bad_map())
    with pytest.raises(InputError) as e:
        read_envmap(path)
    msg = str(e.value)
    assert str(path) in msg
    assert "3 of 512 pixels are NaN or Inf and 2 are negative" in msg
    assert "repair=True" in msg


def test_repair_replaces_and_logs(tmp_path, caplog):
    bad = _bad_map()
    keep = bad.copy()
    fixed, counts = repair_envmap(bad)
    assert counts == {"pixels": 512, "nonfinite": 3, "negative": 2}
    np.testing.assert_array_equal(bad, keep)  # input untouched (NaN == NaN here)
    assert fixed.dtype == np.float32 and np.isfinite(fixed).all() and fixed.min() >= 0
    assert fixed[0, 0, 1] == 7.0  # +Inf -> the largest finite value
    assert fixed[1, 2, 0] == 0 and fixed[5, 6, 2] == 0  # NaN, -Inf -> 0
    assert fixed[7, 8, 0] == 0 and fixed[9, 10, 1] == 0  # negative -> 0
    assert fixed[7, 8, 1] == 0.5  # the other channels of a repaired pixel are kept

    path = tmp_path / "broken.exr"
    _write_raw_exr(path, bad)
    with caplog.at_level(logging.WARNING, logger="ar_relight.envmap.io"):
        env = read_envmap(path, repair=True)
    np.testing.assert_array_equal(env, from_file(fixed))  # a raw file is in the file layout
    assert "repaired 3 of 512 pixels" in caplog.text and "2 negative" in caplog.text


def test_wrong_suffix_names_path_and_accepted(tmp_path):
    with pytest.raises(InputError, match=r"map\.png: unknown environment map type '\.png' "
                                         r"\(accepted: \.exr, \.hdr\)"):
        read_envmap(tmp_path / "map.png")


def test_width_not_twice_height(tmp_path):
    write_exr(tmp_path / "square.exr", np.ones((10, 10, 3), np.float32))
    with pytest.raises(InputError, match=r"square\.exr: .*W = 2H.*got H x W = 10 x 10"):
        read_envmap(tmp_path / "square.exr")


def test_write_refuses_bad_maps(tmp_path):
    with pytest.raises(ShapeError, match=r"env: expected shape \(10, 20, 3\), got \(10, 10, 3\)"):
        write_envmap(tmp_path / "a.exr", np.ones((10, 10, 3), np.float32))
    with pytest.raises(ShapeError, match="1 of 1536 values are NaN or Inf"):
        write_envmap(tmp_path / "a.exr", np.where(np.arange(1536).reshape(16, 32, 3) == 5,
                                                  np.nan, 1.0))
    neg = np.ones((16, 32, 3), np.float32)
    neg[2, 3] = -1
    with pytest.raises(InputError, match=r"env: 1 of 512 pixels are negative \(min -1\)"):
        write_envmap(tmp_path / "a.exr", neg)
    with pytest.raises(InputError, match=r"path: .*\.exr or \.hdr, got '.*a\.png'"):
        write_envmap(tmp_path / "a.png", np.ones((16, 32, 3), np.float32))
    assert not list(tmp_path.iterdir())


def test_an_integer_map_is_levels_not_radiance():
    from ar_relight.core.equirect import check_envmap
    from ar_relight.core.errors import ShapeError

    for dtype in (np.uint8, np.uint16, np.int32, bool):
        with pytest.raises(ShapeError, match=rf"^env: .*floats, got dtype {np.dtype(dtype)}; "
                                             r"decode levels"):
            check_envmap(np.zeros((4, 8, 3), dtype))
    for dtype in (np.float16, np.float32, np.float64):
        out = check_envmap(np.ones((4, 8, 3), dtype))
        assert out.dtype == np.float32 and np.all(out == 1)


def test_maps_other_tools_write_are_read_and_broken_ones_named(tmp_path, capfd):
    """read_envmap reads what core.imageio reads (alpha, half floats, mixed pixel types) and
    refuses a truncated file of either format on one line, naming it."""
    import OpenEXR

    env = np.full((16, 32, 3), 0.25, np.float32)
    env[3, 5] = [8.0, 4.0, 2.0]
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    planes = {c: np.ascontiguousarray(env[..., i].astype(np.float16)) for i, c in enumerate("RGB")}
    planes["A"] = np.ones((16, 32), np.float32)  # alpha float, colour half: mixed types
    with OpenEXR.File(header, planes) as f:
        f.write(str(tmp_path / "rgba.exr"))
    # Exact in half; a file is in the clockwise layout (core.equirect.FILE_CONVENTION).
    np.testing.assert_array_equal(read_envmap(tmp_path / "rgba.exr"), from_file(env))
    for suffix in (".exr", ".hdr"):
        write_envmap(tmp_path / f"full{suffix}", env * 3)
        data = (tmp_path / f"full{suffix}").read_bytes()
        (tmp_path / f"cut{suffix}").write_bytes(data[: len(data) * 2 // 3])
        capfd.readouterr()
        with pytest.raises(InputError, match=rf"cut\{suffix}: .*truncated"):
            read_envmap(tmp_path / f"cut{suffix}")
        assert capfd.readouterr() == ("", "")
