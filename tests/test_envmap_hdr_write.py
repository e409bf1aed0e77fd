"""write_envmap to Radiance .hdr (RGBE), read back by OpenCV (which wrote it), by an RGBE
decoder written here from the format, and by read_envmap.

Tolerance: RGBE stores per pixel one exponent e, that of the brightest channel m
(2^(e-1) <= m < 2^e), and per channel an 8-bit mantissa in steps of 2^(e-8). A step is at most
2^-7 m, so each channel reads back within 2^-7 m (truncated or rounded alike). Pixels under
1e-32 are written black.
"""

import cv2
import numpy as np
import pytest

from ar_relight.core.equirect import from_file
from ar_relight.core.errors import InputError, ParameterError, ShapeError
from ar_relight.core.imageio import write_hdr
from ar_relight.envmap import check_envmap_path, read_envmap, write_envmap

RGBE_TOL = 2.0 ** -7
BLACK_BELOW = 1e-32


def _map():
    """(16, 32, 3) float32 over 1e-3..1e5, with marked corners and colours."""
    rng = np.random.default_rng(5)
    env = (10.0 ** rng.uniform(-3, 2, (16, 32, 3))).astype(np.float32)
    env[0, 0] = [1e5, 0.0, 0.0]  # top-left: a red sun
    env[15, 31] = [0.0, 0.0, 3.0]  # bottom-right: blue
    env[0, 31] = [0.0, 0.25, 0.0]  # top-right: green
    env[8, 8] = [1.0, 1e-3, 1e-30]  # dim channels beside a bright one
    env[9, 9] = 1e-35  # below RGBE's floor
    return env


def _assert_rgbe_close(got, want):
    tol = RGBE_TOL * want.max(axis=-1, keepdims=True) + BLACK_BELOW
    err = np.abs(got.astype(np.float64) - want)
    assert (err <= tol).all(), f"worst {np.max(err / tol):.3g} of the tolerance"


def _decode_rgbe(data):
    """(H, W, 3) float32 RGB of a Radiance file: flat or new-style run-length scanlines."""
    end = data.index(b"\n\n") + 2
    header = data[:end].decode("ascii")
    assert header.startswith(("#?RADIANCE\n", "#?RGBE\n"))
    assert "FORMAT=32-bit_rle_rgbe" in header
    size_end = data.index(b"\n", end)
    words = data[end:size_end].decode("ascii").split()
    assert words[0] == "-Y" and words[2] == "+X", words  # rows top first, columns left first
    h, w = int(words[1]), int(words[3])
    pos, rows = size_end + 1, []
    for _ in range(h):
        if data[pos:pos + 2] == b"\x02\x02" and (data[pos + 2] << 8 | data[pos + 3]) == w:
            pos += 4
            row = np.empty((4, w), np.uint8)
            for c in range(4):
                x = 0
                while x < w:
                    n = data[pos]
                    if n > 128:  # a run
                        row[c, x:x + n - 128] = data[pos + 1]
                        x, pos = x + n - 128, pos + 2
                    else:  # literal bytes
                        row[c, x:x + n] = np.frombuffer(data, np.uint8, n, pos + 1)
                        x, pos = x + n, pos + 1 + n
            rows.append(row.T)
        else:
            rows.append(np.frombuffer(data, np.uint8, 4 * w, pos).reshape(w, 4))
            pos += 4 * w
    assert pos == len(data)
    rgbe = np.stack(rows).astype(np.float64)
    scale = np.where(rgbe[..., 3:] > 0, np.ldexp(1.0, rgbe[..., 3:].astype(int) - 136), 0.0)
    return (rgbe[..., :3] * scale).astype(np.float32)


def test_check_envmap_path_names_value_and_suffixes(tmp_path):
    assert check_envmap_path("a/room.HDR") == ".hdr"
    assert check_envmap_path(tmp_path / "room.exr") == ".exr"
    with pytest.raises(ParameterError, match=r"^out: .*\.exr or \.hdr, got 'room\.png'$"):
        check_envmap_path("room.png")
    # write_envmap checks the suffix before the map: nothing is written.
    with pytest.raises(ParameterError, match=r"^path: .*\.exr or \.hdr, got '.*map\.png'"):
        write_envmap(tmp_path / "map.png", np.zeros((3, 3)))
    assert not list(tmp_path.iterdir())


def test_hdr_round_trip_within_rgbe_precision(tmp_path):
    env = _map()
    path = tmp_path / "room.hdr"
    write_envmap(path, env, half=True)  # half has no meaning for RGBE
    assert [p.name for p in tmp_path.iterdir()] == ["room.hdr"]  # no temporary left

    back = read_envmap(path)
    assert back.shape == env.shape and back.dtype == np.float32
    _assert_rgbe_close(back, env)
    bgr = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)
    # The file is laid out clockwise (core.equirect.FILE_CONVENTION): a column permutation.
    _assert_rgbe_close(from_file(bgr[..., ::-1]), env)
    mine = from_file(_decode_rgbe(path.read_bytes()))
    _assert_rgbe_close(mine, env)
    np.testing.assert_array_equal(mine, back)  # both decoders see the same bytes alike

    # Orientation (rows) and channel order, in the file itself.
    assert mine[0, 0, 0] == pytest.approx(1e5, rel=RGBE_TOL) and mine[0, 0, 1:].max() == 0
    assert mine[15, 31, 2] == pytest.approx(3.0, rel=RGBE_TOL) and mine[15, 31, :2].max() == 0
    assert mine[0, 31, 1] == 0.25 and mine[0, 31, [0, 2]].max() == 0
    assert mine[8, 8, 1] == pytest.approx(1e-3, abs=RGBE_TOL)  # dim beside bright: coarse
    assert mine[9, 9].max() == 0  # under 1e-32: black


def test_hdr_written_compressed_is_smaller_than_flat(tmp_path):
    env = np.full((16, 32, 3), 0.5, np.float32)
    write_envmap(tmp_path / "flat.hdr", env)
    assert (tmp_path / "flat.hdr").stat().st_size < 16 * 32 * 4  # scanlines run-length coded
    np.testing.assert_array_equal(_decode_rgbe((tmp_path / "flat.hdr").read_bytes()), env)


def test_hdr_refuses_what_rgbe_cannot_store(tmp_path):
    neg = np.ones((16, 32, 3), np.float32)
    neg[2, 3, 1] = -1
    with pytest.raises(InputError, match=r"env: 1 of 512 pixels are negative"):
        write_envmap(tmp_path / "a.hdr", neg)
    with pytest.raises(ShapeError, match="1 of 1536 values are NaN or Inf"):
        write_envmap(tmp_path / "a.hdr", np.where(np.arange(1536).reshape(16, 32, 3) == 5,
                                                  np.inf, 1.0))
    huge = np.ones((2, 4, 3), np.float32)
    huge[1, 1] = 2.0 ** 127
    with pytest.raises(InputError, match=r"rgb: values 0\.\.1\.7\d*e\+38; .*< 2\^127"):
        write_hdr(tmp_path / "a.hdr", huge)
    with pytest.raises(InputError, match=r"rgb: values -1\.\.1;"):
        write_hdr(tmp_path / "a.hdr", neg)
    assert not list(tmp_path.iterdir())
