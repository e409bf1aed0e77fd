"""``ar-relight capture PHOTOS... --geometry ...``: bad input refused on one line before
anything is written, and a 360 camera's bracket of the room end to end."""

import numpy as np
import pytest

from ar_relight.cli import main
from ar_relight.world.photos import write_bracket


def _refused(capsys, argv, out, *words):
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    for w in words:
        assert w in err[0], (w, err[0])
    assert not out.exists()


def _photos(tmp_path, n=3, shape=(32, 64), **kw):
    rad = np.full((*shape, 3), 20.0, np.float32)
    # 16-bit linear: no response to recover, so a uniform scene merges.
    return write_bracket(rad, tmp_path, [1 / 1000, 1 / 250, 1 / 60][:n], fmt="png16",
                         **kw).files


def test_bad_inputs_are_refused_on_one_line(tmp_path, capsys):
    import cv2

    out = tmp_path / "env.exr"
    files = [str(f) for f in _photos(tmp_path)]
    bare = tmp_path / "bare.png"
    cv2.imwrite(str(bare), np.zeros((32, 64, 3), np.uint8))
    base = ["capture", "--out", str(out), "--size", "32x16"]
    _refused(capsys, [*base, str(bare), *files, "--geometry", "equirect"], out, "bare.png",
             "no EXIF ExposureTime")
    small = tmp_path / "small"
    small.mkdir()
    odd = write_bracket(np.full((16, 32, 3), 20.0, np.float32), small, [1 / 30],
                        fmt="png16").files
    _refused(capsys, [*base, *files, str(odd[0]), "--geometry", "equirect"], out, "photo_00",
             "32x16, expected 64x32")
    one = tmp_path / "one"
    one.mkdir()
    same = write_bracket(np.full((32, 64, 3), 20.0, np.float32), one, [0.01, 0.01],
                         fmt="png16").files
    _refused(capsys, [*base, *map(str, same), "--geometry", "equirect"], out,
             "at least two different exposures")
    _refused(capsys, [*base, *files, "--geometry", "cube"], out, "unknown geometry 'cube'",
             "equirect", "mirror-ball", "fisheye-up")
    _refused(capsys, [*base, *files, "--geometry", "mirror-ball"], out, "no ball found")
    _refused(capsys, [*base, *files, "--geometry", "rig"], out, "--calibration")
    _refused(capsys, [*base, *files, "--geometry", "equirect", "--reflectance", "0.5"], out,
             "--reflectance", "not a setting of geometry equirect")
    _refused(capsys, ["capture", *files, "--geometry", "equirect", "--out",
                      str(tmp_path / "env.png")], tmp_path / "env.png", "out", ".exr")


@pytest.mark.parametrize("fmt", ["png", "png16"])
def test_360_bracket_of_the_room_end_to_end(tmp_path, capsys, fmt):
    from ar_relight.core.equirect import REC709_LUMINANCE, to_file
    from ar_relight.envmap import downsample_area, read_envmap
    from ar_relight.envmap.monitor import fibonacci_normals, irradiance
    from ar_relight.world.room import default_states, render_room

    room = render_room(default_states()[0], 128, supersample=2)
    # A 360 camera facing +X writes the file layout; 9 exposures 2 stops apart take the
    # lamps (~4000) unclipped at 1e-4 s and clip the walls (~0.35) at 6.5 s, which the
    # response's scale needs.
    files = write_bracket(to_file(room), tmp_path, [1e-4 * 4 ** k for k in range(9)],
                          fmt=fmt).files
    out = tmp_path / "env.exr"
    rc = main(["capture", *map(str, files), "--geometry", "equirect", "--out", str(out),
               "--size", "128x64", "--preview", str(tmp_path / "env.png")])
    text = capsys.readouterr().out
    assert rc == 0, text
    for word in ("9 photos", "relative", "AlignMTB", "ghosts", "lower bound", "equirect"):
        assert word in text, (word, text)
    env, truth = read_envmap(out), downsample_area(room, 64)
    n = fibonacci_normals(256)
    ratio = (irradiance(env, n) @ REC709_LUMINANCE) / (irradiance(truth, n) @ REC709_LUMINANCE)
    err = np.abs(ratio - 1)
    print(f"room from 9 {fmt} photos: irradiance median {np.median(err):.2%}, max "
          f"{err.max():.2%}")
    # The target (2 % median, 5 % max). Measured, 8-bit: 0.84 % / 0.91 %, nearly the same
    # for every normal: the recovered response's scale (its clip point) is ~1 % off; 16-bit
    # linear: 0.02 % / 0.05 % (shot noise averaged over the sphere).
    assert np.median(err) < 0.02 and err.max() < 0.05


def test_a_list_that_does_not_say_its_convention_is_refused(tmp_path, capsys):
    import cv2

    files = []
    for k, t in enumerate([1 / 1000, 1 / 100, 1 / 10]):
        level = np.uint8(min(255, 20 + 2000 * t))
        p = tmp_path / f"p{k}.png"
        cv2.imwrite(str(p), np.full((16, 32, 3), level, np.uint8))
        files.append(p)
    (tmp_path / "list.txt").write_text("p0.png 1000\np1.png 100\np2.png 10\n")
    out = tmp_path / "env.exr"
    _refused(capsys, ["capture", *map(str, files), "--geometry", "equirect", "--list",
                      str(tmp_path / "list.txt"), "--out", str(out)], out, "--list-times")
