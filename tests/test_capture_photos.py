"""Offline bracketed photos: EXIF and list exposures, alignment, ghosts, 8- and 16-bit merges,
and Debevec's real Memorial bracket against his own merge."""

import shutil
from dataclasses import replace

import cv2
import numpy as np
import pytest

from ar_relight.capture.photos import (
    check_times,
    load_photos,
    merge_photos,
    read_list,
    read_photo,
    read_photo_exposures,
)
from ar_relight.core.errors import InputError
from ar_relight.world.config import PROBE_CAMERA
from ar_relight.world.photos import write_bracket

LUM = np.array([0.2126, 0.7152, 0.0722])
TRUE_TABLE = PROBE_CAMERA.sensor.response.inverse_table()


def _scene(h=128, w=192, blur=8.0, seed=0):
    """A smooth radiance image spanning ~2.5 decades (flat enough for response samples)."""
    rng = np.random.default_rng(seed)
    rad = cv2.GaussianBlur(np.exp(rng.normal(0, 3, (h, w, 3))).astype(np.float32), (0, 0), blur)
    return (rad / np.median(rad) * 10).astype(np.float32)


@pytest.mark.parametrize("fmt", ["jpg", "png", "png16", "tiff16"])
def test_exif_round_trip_and_normalisation(tmp_path, fmt):
    ps = write_bracket(_scene(32, 48), tmp_path, [1 / 1000, 1 / 60, 1 / 8], fmt=fmt,
                       f_numbers=[8, 5.6, 8], isos=[100, 100, 400])
    ex = read_photo_exposures(ps.files)
    assert [e.time_s for e in ex] == pytest.approx([1 / 1000, 1 / 60, 1 / 8], rel=1e-6)
    assert [e.f_number for e in ex] == pytest.approx([8, 5.6, 8], rel=1e-4)
    assert [e.iso for e in ex] == [100, 100, 400]
    # t (N0/N)^2 ISO/ISO0, on the first photo's scale; the files' rationals round at 1e-6.
    assert [e.relative for e in ex] == pytest.approx(list(ps.relative), rel=1e-5)
    assert "varied" in ex.notes[0]
    img = read_photo(ps.files[0])
    assert img.shape == (32, 48, 3) and img.dtype == (np.uint16 if "16" in fmt else np.uint8)


def test_list_files_both_conventions_and_stems(tmp_path):
    names = ["a.png", "b.png"]
    for n in names:
        cv2.imwrite(str(tmp_path / n), np.zeros((4, 4, 3), np.uint8))
    paths = [tmp_path / n for n in names]
    (tmp_path / "sec.txt").write_text("# times: seconds\na.ppm 1/250\nb.ppm 0.5\n")
    ex = read_photo_exposures(paths, tmp_path / "sec.txt")
    assert [e.relative for e in ex] == pytest.approx([1 / 250, 0.5])
    assert any("matched by stem" in n for n in ex.notes)
    # OpenCV's own list.txt: no header, values are 1/t (its 32 s frame reads 0.03125).
    (tmp_path / "inv.txt").write_text("a.png 250\nb.png 2\n")
    with pytest.raises(InputError, match="--list-times"):
        read_photo_exposures(paths, tmp_path / "inv.txt")
    ex = read_photo_exposures(paths, tmp_path / "inv.txt", times="inverse")
    assert [e.relative for e in ex] == pytest.approx([1 / 250, 0.5])
    (tmp_path / "rig.txt").write_text("# times: seconds\na.png 0.01 90 -30\n")
    entries, _, _ = read_list(tmp_path / "rig.txt")
    assert entries["a.png"] == (0.01, 90.0, -30.0)
    with pytest.raises(InputError, match=r"b\.png.*not named in the list"):
        read_photo_exposures(paths, tmp_path / "rig.txt")
    with pytest.raises(InputError, match=r"a\.png.*no EXIF ExposureTime"):
        read_photo_exposures(paths)


def test_alignment_recovers_known_shifts(tmp_path):
    rad = _scene(128, 192, blur=6.0, seed=3)
    rng = np.random.default_rng(1)
    for _ in range(12):  # sharp-edged patches, as furniture and windows give
        x, y, sx, sy = rng.integers(0, 170), rng.integers(0, 110), *rng.integers(8, 30, 2)
        rad[y:y + sy, x:x + sx] *= rng.choice([0.1, 8.0])
    times = [1 / 500, 1 / 125, 1 / 30, 1 / 8]
    shake = [(2.4, 1.6, 0.2), (5, -3, 0), (0, 0, 0), (0, 0, 0)]
    ps = write_bracket(rad, tmp_path, times, fmt="png", shake=shake)
    b = load_photos(ps.files, read_photo_exposures(ps.files))
    print("alignment shifts:", b.shifts, b.notes[-1])
    # Photo 1 moved by (+5, -3): aligned by (-5, +3) exactly. Photo 0 moved by (2.4, 1.6)
    # and turned 0.2 deg (0.3 px at the corners): MTB's integer answer within 1 px.
    assert b.shifts[1] == (-5, 3)
    assert abs(b.shifts[0][0] + 2.4) <= 1 and abs(b.shifts[0][1] + 1.6) <= 1
    assert b.shifts[2] == b.shifts[3] == (0, 0)
    assert not b.valid[1][:3].any() and not b.valid[1][:, -5:].any()  # shifted in: left out
    assert b.valid[1][3:, :-5].all()


def test_ghost_rejected(tmp_path):
    rad = _scene()
    times = [1 / 1000, 1 / 250, 1 / 60, 1 / 15, 1 / 4]
    ghost = (12, [(40, 40), (80, 60), (120, 64), (150, 90), None])
    ps = write_bracket(rad, tmp_path, times, fmt="jpg", ghost=ghost)
    b = load_photos(ps.files, read_photo_exposures(ps.files), align=False)
    blob = ps.ghost_masks.any(axis=0)
    err = {}
    for ghosts in (True, False):
        m = merge_photos(b, TRUE_TABLE, ghosts=ghosts)
        err[ghosts] = np.median(np.abs(m.radiance[blob] @ LUM / (rad[blob] @ LUM) - 1))
    still = merge_photos(b, TRUE_TABLE)
    print(f"ghost area median error: {err[True]:.2%} rejected, {err[False]:.2%} kept; "
          f"{still.stats['ghost_pixel_fraction']:.2%} of pixels rejected")
    # Measured 0.96 % / 66 %: a blob at 5 % radiance in a well-exposed photo (the longest
    # ones carry the most weight) pulls the mean far down; left out, what remains is JPEG
    # and sensor noise (~1-2 %).
    assert err[True] < 0.04 and err[False] > 0.08
    # Four blobs of 1.4 % of the image each (5.6 %; measured 4.9 % rejected: a dark blob
    # in an exposure where the scene was black already changes nothing). Near the blobs.
    assert still.stats["ghost_pixel_fraction"] < 0.08
    assert "ghosts" in still.notes[-2]


@pytest.mark.parametrize("fmt", ["jpg", "png"])
def test_small_bright_source_keeps_its_power(tmp_path, fmt):
    """A lamp 1-3 px wide, 1000x the background: unclipped only in the shortest photos. JPEG
    rings at its clipped plateau in the longer ones and reads some clipped samples below the
    clip point, where their long exposure times would outweigh the photo that saw the lamp
    (before the clip test against shorter exposures: 65-75 % of its power, 4 seeds)."""
    rad = _scene(48, 64, seed=1)
    prof = np.array([0.05, 0.4, 1.0, 0.7, 0.1], np.float32)  # a sharp, off-centre blob
    lamp = np.zeros((48, 64), np.float32)
    lamp[20:25, 30:35] = np.outer(prof, prof[::-1]) * 1e4
    rad += lamp[..., None] * np.array([1.0, 0.95, 0.85], np.float32)
    times = [2.0 ** (-16 + 2 * k) for k in range(7)]  # lamp at X ~ 0.15 in the shortest
    ps = write_bracket(rad, tmp_path, times, fmt=fmt, seed=1)
    b = load_photos(ps.files, read_photo_exposures(ps.files), align=False)
    m = merge_photos(b, TRUE_TABLE)
    win = (slice(16, 29), slice(26, 39))
    ratio = (m.radiance[win] @ LUM).sum() / (rad[win] @ LUM).sum()
    print(f"{fmt}: lamp power ratio {ratio:.4f}; samples read below the clip point but "
          f"clipped: {m.stats['clipped_by_shorter_sample_fraction']:.3%}")
    # Measured 0.998-1.005 for both formats over 4 seeds: shot noise of the shortest photo
    # (2.4 % per sample at X ~ 0.15 of a 12,000 e- well, ~1 % over the lamp's main pixels),
    # 8-bit and JPEG quantisation; the loss this guards against is 25-35 %.
    assert ratio == pytest.approx(1.0, abs=0.03)
    assert not m.lower[win].any()  # the shortest photo sees the lamp unclipped
    if fmt == "jpg":
        assert m.stats["clipped_by_shorter_sample_fraction"] > 0


def test_16bit_tiff_merge_is_linear_within_noise(tmp_path):
    rad = _scene()
    ps = write_bracket(rad, tmp_path, [1 / 1000, 1 / 250, 1 / 60, 1 / 15], fmt="tiff16",
                       f_numbers=[8, 8, 5.6, 8], isos=[100, 100, 100, 200])
    b = load_photos(ps.files, read_photo_exposures(ps.files), align=False)
    m = merge_photos(b)
    ratio = m.radiance[~m.lower] / rad[~m.lower]
    # Shot noise of a 12,000 e- full well: ~1 % per sample at X ~ 0.7, median |error| of a
    # merge over 1-3 useful exposures ~0.7-1 % (measured 0.99 %); 16-bit quantisation is
    # 1.5e-5 of full scale. The scale is the sensor's own (no response to recover): 0.5 %.
    assert np.median(ratio) == pytest.approx(1.0, abs=0.005)
    assert np.median(np.abs(ratio - 1)) < 0.015
    assert "linear" in m.notes[0]


def test_16bit_black_stays_black(tmp_path):
    """Black reads 0..~3 read-noise sigmas (2.5 e- of 12,000: 14 levels of 65535). A weight
    window opening below that takes whichever photo's noise came out positive: a black pixel
    merged from the shortest such photo reads its noise / 1/4096 s."""
    rad = _scene(64, 96)
    rad[:, :32] = 0.0  # e.g. outside a fisheye's image circle
    times = [2.0 ** (-12 + 2 * k) for k in range(7)]  # 1/4096 .. 1 s
    ps = write_bracket(rad, tmp_path, times, fmt="tiff16")
    m = merge_photos(load_photos(ps.files, read_photo_exposures(ps.files), align=False))
    black = m.radiance[:, :32] @ LUM
    ratio = m.radiance[:, 32:] / rad[:, 32:]
    print(f"black: max {black.max():.3g}, {black.sum() / (rad[:, 32:] @ LUM).sum():.2e} of the "
          f"lit power; lit: median |error| {np.median(np.abs(ratio - 1)):.3%}")
    # Measured over 3 seeds: max 5e-4 against a median radiance of 10 (a black pixel must not
    # borrow a lit neighbour's power). A black pixel with no weight takes its 1 s
    # photo's level: at most ~5 read sigmas, 1e-3 / 1 s.
    assert black.max() < 1e-3
    # Lit pixels as in the 16-bit test above (measured 0.72-0.77 %).
    assert np.median(np.abs(ratio - 1)) < 0.015


@pytest.mark.parametrize("fmt", ["png", "png16", "tiff16"])
def test_times_the_photos_contradict_are_refused_at_both_bit_depths(tmp_path, fmt):
    """One rule for both bit depths (``capture.merge``'s): 8-bit photos through their
    response, 16-bit ones on their linear levels. A photo labelled a stop off, or two photos
    at one time, are refused naming the photo and how bright it is against its neighbour;
    the true times pass."""
    times = [1 / 1000, 1 / 250, 1 / 60, 1 / 15]
    ps = write_bracket(_scene(48, 64), tmp_path, times, fmt=fmt)
    b = load_photos(ps.files, read_photo_exposures(ps.files), align=False)
    table = TRUE_TABLE if b.bits == 8 else None
    check_times(b.frames, b.times, table, b.files)
    merge_photos(b, table)  # the true times merge
    for wrong, name, bright in (([1, 1, 2, 1], "photo_02", "0.5"), ([1, 1, 1, 4], "photo_03",
                                                                     "0.2")):
        with pytest.raises(InputError, match=rf"{name}\.\w+: exposure .* does not match the "
                                             rf"frame: .* {bright}\d*x as bright as the times"):
            check_times(b.frames, b.times * np.array(wrong), table, b.files)
    # Two photos at one time (the last one labelled as the one before it), in the merge.
    with pytest.raises(InputError, match=r"photo_03\.\w+: exposure .* does not match"):
        merge_photos(replace(b, times=b.times * np.array([1, 1, 1, 0.25])), table)


def test_memorial_against_debevecs_merge(tmp_path, shared_data):
    from ar_relight.core.imageio import read_hdr

    folder = shared_data / "brackets" / "memorial"
    if not folder.is_dir():
        pytest.skip(f"Memorial bracket not present at {folder}")
    # Every second pixel (nearest, no blending: the blue borders stay pure) keeps it fast.
    paths = []
    for p in sorted(folder.glob("memorial*.png")):
        img = cv2.imread(str(p))[::2, ::2]
        cv2.imwrite(str(tmp_path / p.name), img)
        paths.append(tmp_path / p.name)
    shutil.copy(folder / "memorial.hdr_image_list.txt", tmp_path / "list.txt")
    ex = read_photo_exposures(paths, tmp_path / "list.txt")  # "(in seconds)", .ppm names
    assert ex[0].relative == 32 and ex[-1].relative == pytest.approx(1 / 1024)
    b = load_photos(paths, ex)
    assert all(s == (0, 0) for s in b.shifts)  # registered by Debevec with Facade
    m = merge_photos(b)
    ref = read_hdr(folder / "memorial.hdr")[::2, ::2]  # its header has a VIEW= line first
    ok = b.valid.all(axis=0) & (m.radiance.min(axis=-1) > 0) & (ref.min(axis=-1) > 0)
    ours, theirs = np.log(m.radiance[ok] @ LUM), np.log(ref[ok] @ LUM)
    d = np.abs(ours - theirs - np.median(ours - theirs))  # both only up to a scale
    corr = float(np.corrcoef(ours, theirs)[0, 1])
    print(f"Memorial vs Debevec's memorial.hdr: ln-luminance correlation {corr:.4f}, median "
          f"|d ln| {np.median(d):.3f}, p95 {np.percentile(d, 95):.3f}; ghosts "
          f"{m.stats['ghost_pixel_fraction']:.2%}")
    # Measured here (every second pixel) 0.9993 / 0.025 / p95 0.125 (0.9986 / 0.038 / 0.21
    # before clipped samples read below 255 were kept out of the response), at full resolution
    # 0.9995 / 0.023 / 0.12: two merges with different response curves (his recovered from
    # the film in 1997, ours from these scans, from fewer flat patches when subsampled) and
    # weights; the tail sits in the film's toe (levels 18-25 of the short exposures, also
    # where our ghost test rejects: 7.7 %) and the stained glass.
    assert corr > 0.99
    assert np.median(d) < 0.05
