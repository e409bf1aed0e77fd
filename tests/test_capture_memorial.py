"""Real data nobody here made: Debevec's Memorial Church bracket (../shared/data/brackets).

Recover the film's response, merge, and check the round trip: re-exposing the merged HDR at
each input exposure through the recovered curve reproduces the input's well-exposed pixels.
Also compare with OpenCV's MergeDebevec on the same input.
"""

import cv2
import numpy as np
import pytest

from ar_relight.capture import make_bracket, merge_bracket, recover_response


def _memorial(shared_data):
    folder = shared_data / "brackets" / "memorial"
    if not folder.is_dir():
        pytest.skip(f"Memorial bracket not present at {folder}")
    frames, times, files = [], [], []
    for line in (folder / "memorial.hdr_image_list.txt").read_text().splitlines():
        parts = line.split()
        if len(parts) != 2 or line.startswith("#"):
            continue
        # The list names .ppm files; the files here are the same frames as PNG.
        path = folder / parts[0].replace(".ppm", ".png")
        frames.append(cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB))
        num, _, den = parts[1].partition("/")  # times are written like 32 or 1/1024
        times.append(float(num) / float(den or 1))
        files.append(str(path))
    return make_bracket(frames, times, files)


@pytest.fixture(scope="module")
def memorial(request):
    from conftest import SHARED_DATA

    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared test data not present at {SHARED_DATA}")
    b = _memorial(SHARED_DATA)
    # Debevec's README: pure-blue pixels are registration borders, not scene: mask them.
    blue = np.all(b.frames == np.array([0, 0, 255], np.uint8), axis=-1).any(axis=0)
    return b, blue


def test_memorial_round_trip_and_opencv_comparison(memorial):
    b, blue = memorial
    assert len(b.times) == 16 and b.times[0] == pytest.approx(1 / 1024) and b.times[-1] == 32
    resp = recover_response([b])
    # The motion check is off here: on these registered film scans it flags most frames
    # (edges disagree by > 28 % on > 10 % of edge pixels; see the capture notes).
    m = merge_bracket(b.frames, b.times, resp.table, check_motion=False)
    hdr = m.radiance.astype(np.float64)
    assert np.all(np.isfinite(hdr))
    errors = []
    for frame, t in zip(b.frames, b.times, strict=True):
        x = hdr * t
        # Re-expose: the level whose f^-1 is nearest in ln (per channel, through the curve).
        z = np.stack([np.clip(np.searchsorted(resp.table[:, c], x[..., c]), 0, 255)
                      for c in range(3)], axis=-1)
        lower = np.clip(z - 1, 0, 255)
        pick_lower = np.abs(np.log(np.maximum(resp.table[lower, np.arange(3)], 1e-12))
                            - np.log(np.maximum(x, 1e-12))) < np.abs(
            np.log(np.maximum(resp.table[z, np.arange(3)], 1e-12)) - np.log(np.maximum(x, 1e-12)))
        z = np.where(pick_lower, lower, z)
        well = (frame >= 16) & (frame <= 240) & ~blue[..., None]
        errors.append(np.abs(z.astype(int) - frame)[well])
    mae = float(np.median(np.concatenate(errors)))
    print(f"memorial round trip: median |error| {mae:.2f} levels")
    assert mae <= 4.0  # the expectation; the film scan's noise is ~1-2 levels

    cv_resp = cv2.createCalibrateDebevec().process([f[..., ::-1] for f in b.frames],
                                                   b.times.astype(np.float32))
    cv_hdr = cv2.createMergeDebevec().process([f[..., ::-1] for f in b.frames],
                                              b.times.astype(np.float32), cv_resp)[..., ::-1]
    ok = ~blue & np.all(cv_hdr > 0, axis=-1) & np.all(hdr > 0, axis=-1)
    lum = np.array([0.2126, 0.7152, 0.0722])
    ours, theirs = np.log(hdr[ok] @ lum), np.log(cv_hdr[ok] @ lum)
    # Both are up to a scale: compare ln luminance after removing the median offset.
    d = np.abs(ours - theirs - np.median(ours - theirs))
    corr = float(np.corrcoef(ours, theirs)[0, 1])
    print(f"vs OpenCV MergeDebevec: ln-luminance correlation {corr:.4f}, median |d ln| "
          f"{np.median(d):.3f}")
    assert corr > 0.98  # two merges of the same 16 frames: the same picture
    assert np.median(d) < 0.15
