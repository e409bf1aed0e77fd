"""Which way round map files run: ``core.equirect.FILE_CONVENTION`` pinned.

Arrays keep u = atan2(y, x) / 2 pi (counter-clockwise seen from above); files are laid out as
Blender/Cycles and 360 cameras write them, u = 0.5 - atan2(y, x) / 2 pi (clockwise, +X at the
centre column). The mirror ball against 360 camera test in test_capture_geometry.py shows the
rule is the physical one without assuming it; here its arithmetic is pinned.
"""

import numpy as np
import pytest

from ar_relight.core.equirect import (
    CONVENTIONS,
    FILE_CONVENTION,
    direction_to_uv,
    file_columns,
    from_file,
    to_file,
)
from ar_relight.core.imageio import read_exr, read_hdr
from ar_relight.envmap import read_envmap, write_envmap


def test_the_rule_is_clockwise():
    assert FILE_CONVENTION == "clockwise"
    assert set(CONVENTIONS) == {"clockwise", "counter-clockwise"}


@pytest.mark.parametrize("w", [2, 4, 16, 512])
def test_file_layout_is_an_exact_involution(w):
    k = file_columns(w)
    assert sorted(k) == list(range(w))
    np.testing.assert_array_equal(k[k], np.arange(w))
    a = np.random.default_rng(w).random((w // 2, w, 3)).astype(np.float32)
    np.testing.assert_array_equal(from_file(to_file(a)), a)
    np.testing.assert_array_equal(file_columns(w, "counter-clockwise"), np.arange(w))


def _cycles_u(d):
    """Blender/Cycles' direction_to_equirectangular: u = (atan2(y, x) - pi) / (-2 pi)."""
    return np.mod((np.arctan2(d[..., 1], d[..., 0]) - np.pi) / (-2 * np.pi), 1.0)


@pytest.mark.parametrize("suffix", [".exr", ".hdr"])
@pytest.mark.parametrize("azimuth_deg", [0.0, 37.0, 90.0, 200.0])
def test_a_lamp_lands_where_blender_puts_it(tmp_path, suffix, azimuth_deg):
    h, w = 32, 64
    a = np.radians(azimuth_deg)
    d = np.array([np.cos(a) * 0.8, np.sin(a) * 0.8, 0.6])
    u, v = direction_to_uv(d)
    env = np.full((h, w, 3), 0.1, np.float32)
    row, col = int(v * h), int(u * w)
    env[row, col] = 1000.0
    path = tmp_path / f"lamp{suffix}"
    write_envmap(path, env)
    raw = (read_exr if suffix == ".exr" else read_hdr)(path)
    r, c = np.unravel_index(np.argmax(raw[..., 0]), raw.shape[:2])
    assert r == row
    # The file's lamp column holds the Cycles u of the array pixel's centre direction.
    centre = np.array([np.cos(2 * np.pi * (col + 0.5) / w), np.sin(2 * np.pi * (col + 0.5) / w),
                       0.0])
    assert (c + 0.5) / w == pytest.approx(_cycles_u(centre), abs=1e-9)
    back = read_envmap(path)
    assert np.unravel_index(np.argmax(back[..., 0]), back.shape[:2]) == (row, col)
