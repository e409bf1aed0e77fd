"""HDR merge: accuracy on a known radiance field, the stiff and extreme cases, motion."""

import dataclasses
import re

import numpy as np
import pytest

from ar_relight.capture import consistent_frames, make_bracket, merge_bracket
from ar_relight.core.errors import InputError
from ar_relight.world.sensor import ResponseCurve

CURVE = ResponseCurve(gamma=(1.9, 1.8, 1.85), knee=(0.55, 0.6, 0.65))
TABLE = CURVE.inverse_table().astype(np.float32)
TIMES = np.array([1 / 8000, 1 / 1000, 1 / 125, 1 / 15, 1 / 2])


def expose(radiance, t):
    """Noise-free 8-bit exposure through the true curve (clipped at full well)."""
    return np.clip(np.rint(255 * CURVE(np.clip(radiance * t, 0, 1))), 0, 255).astype(np.uint8)


def ramp(h=32, w=64, decades=6):
    """Radiance spanning 1e-2 .. 1e4 along x, same in every channel."""
    x = np.logspace(-2, -2 + decades, w)
    return np.broadcast_to(x[None, :, None], (h, w, 3)).astype(np.float32)


def test_merge_recovers_radiance_over_five_decades():
    rad = ramp(decades=5.5)  # up to 3e3: X = 0.4 at 1/8000 s, so nothing clips
    frames = np.stack([expose(rad, t) for t in TIMES])
    m = merge_bracket(frames, TIMES, TABLE, check_motion=False)
    rel = np.abs(m.radiance / rad - 1)
    # Quantisation only: half a level at z >= 16 is <= 1/32 of the level, <= 1.9/32 = 6 %
    # of X through the gamma at z = 16 and ~1.5 % at z = 64; weights favour the longest
    # well-exposed frame, so pixels with some frame at >= 64 stay within 1.5 %.
    well = ((frames >= 64) & (frames <= 240)).any(axis=0)
    assert np.all(np.isfinite(m.radiance))
    assert np.median(rel) < 0.01
    assert well.mean() > 0.8  # the darkest columns reach level 64 in no frame
    assert rel[well].max() < 0.015
    assert not m.clipped.any()


def test_clipped_everywhere_is_a_flagged_lower_bound():
    rad = np.full((4, 4, 3), 1e6, np.float32)  # a sun: X = 125 of full well at 1/8000 s
    frames = np.stack([expose(rad, t) for t in TIMES])
    m = merge_bracket(frames, TIMES, TABLE, check_motion=False)
    np.testing.assert_allclose(m.radiance, np.broadcast_to(TABLE[255] / TIMES[0], m.radiance.shape),
                               rtol=1e-6)
    assert np.all(m.clipped == 1.0) and np.all(np.isfinite(m.radiance))


def test_black_everywhere_takes_the_longest_exposure():
    frames = np.zeros((5, 4, 4, 3), np.uint8)
    m = merge_bracket(frames, TIMES, TABLE, check_motion=False)
    assert np.all(m.radiance == TABLE[0] / TIMES[-1])
    assert np.all(m.dark == 1.0)


def test_one_exposure_only():
    rad = ramp(decades=3)
    frames = expose(rad, 1 / 125)[None]
    m = merge_bracket(frames, [1 / 125], TABLE)
    assert np.all(np.isfinite(m.radiance)) and np.all(m.radiance >= 0)
    ok = (frames[0] >= 16) & (frames[0] <= 240)
    assert np.abs(m.radiance[ok] / rad[ok] - 1).max() < 0.035


def test_duplicate_exposure_time_and_wrong_order():
    rad = ramp()
    frames = [expose(rad, t) for t in TIMES]
    ref = merge_bracket(np.stack(frames), TIMES, TABLE).radiance
    order = [3, 0, 4, 1, 2]
    b = make_bracket([frames[i] for i in order], TIMES[order])
    np.testing.assert_array_equal(b.times, TIMES)
    np.testing.assert_array_equal(merge_bracket(b.frames, b.times, TABLE).radiance, ref)
    dup = make_bracket(frames + [frames[2]], list(TIMES) + [TIMES[2]])
    m = merge_bracket(dup.frames, dup.times, TABLE)
    # The same frame twice at one time only re-weights that time: same answer where it is
    # the only well-exposed frame, close elsewhere.
    assert np.all(np.isfinite(m.radiance))
    np.testing.assert_allclose(m.radiance, ref, rtol=0.035)


def test_times_that_do_not_match_the_frames_are_refused():
    rad = ramp(decades=3)
    frames = [expose(rad, t) for t in TIMES[:3]]
    # Times listed in reverse: after sorting, b.png claims 1/1000 s but is darker than c.png.
    with pytest.raises(InputError, match=r"b\.png: exposure 0\.001 s but mean level 3\.0, "
                                         r"darker than c\.png"):
        make_bracket(frames, [TIMES[2], TIMES[1], TIMES[0]], ["a.png", "b.png", "c.png"])


def test_frames_of_different_sizes_are_refused():
    with pytest.raises(InputError, match=r"b\.jpg: frame is \(4, 5, 3\)"):
        make_bracket([np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5, 3), np.uint8)],
                     [0.1, 0.2], ["a.jpg", "b.jpg"])


def test_no_nan_or_inf_ever_leaves_the_merge():
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 256, (5, 16, 16, 3), dtype=np.uint8)
    for table in (TABLE, np.linspace(0, 1, 256)[:, None].repeat(3, 1).astype(np.float32)):
        m = merge_bracket(frames, np.sort(rng.uniform(1e-5, 10, 5)), table)
        assert np.all(np.isfinite(m.radiance)) and np.all(m.radiance >= 0)


def test_reduced_merge_is_the_box_average_of_the_full_merge(probe_brackets, probe_response):
    b = probe_brackets["seq_000"][0]
    full = merge_bracket(b.frames, b.times, probe_response.table).radiance
    half = merge_bracket(b.frames, b.times, probe_response.table, reduce=2).radiance
    box = full.reshape(240, 2, 320, 2, 3).astype(np.float64).mean(axis=(1, 3))
    np.testing.assert_allclose(half, box, rtol=1e-5)  # float32 sums of four values


def test_static_views_keep_every_frame(probe_brackets, probe_response):
    table = probe_response.table.astype(np.float64)
    worst = 0.0
    for brackets in probe_brackets.values():
        for b in brackets:
            active, dis = consistent_frames(b.frames, b.times, table)
            assert active.all(), b.files
            worst = max(worst, dis.max())
    assert worst < 0.05  # static frames stay within half the 10 % rejection threshold


def test_a_frame_that_moved_is_left_out_and_counted(probe_brackets, probe_response):
    # The view that sees the lamp: its short exposures have edges to compare.
    b = max(probe_brackets["seq_000"], key=lambda v: int(v.frames[1].max()))
    frames = b.frames.copy()
    frames[2] = np.roll(frames[2], (4, 8), axis=(0, 1))
    moved = dataclasses.replace(b, frames=frames)
    m = merge_bracket(moved.frames, moved.times, probe_response.table)
    assert m.rejected == (2,)
    assert merge_bracket(b.frames, b.times, probe_response.table).rejected == ()


def _tiles(n=32, size=8, decades=5, seed=4):
    """(n size, n size, 3) radiance: n x n flat tiles, log-uniform over 1e-1 .. 1e4, so that
    each pair of neighbouring exposures shares a few hundred well-exposed pixel-channels on
    the check's grid of every 8th pixel."""
    rad = 10.0 ** np.random.default_rng(seed).uniform(-1, -1 + decades, (n, n))
    return np.repeat(np.repeat(rad, size, 0), size, 1)[..., None].repeat(3, 2)


@pytest.mark.parametrize(("labels", "named", "taken"), [
    # Every frame labelled 1/125 s: equal times, brightness 8x apart from frame to frame.
    ([1 / 125] * 5, "e0.png", None),
    # One stop wrong: e2 labelled 1/250 s, taken at 1/125 s.
    ([1 / 8000, 1 / 1000, 1 / 250, 1 / 15, 1 / 2], "e2.png", 1 / 125),
    # e3 labelled 1/30 s, taken at 1/15 s.
    ([1 / 8000, 1 / 1000, 1 / 125, 1 / 30, 1 / 2], "e3.png", 1 / 15),
])
def test_times_that_disagree_with_the_brightness_are_refused(labels, named, taken):
    frames = np.stack([expose(_tiles(), t) for t in TIMES])
    files = [f"e{i}.png" for i in range(5)]
    b = make_bracket(list(frames), labels, files)
    with pytest.raises(InputError, match=rf"^{re.escape(named)}: exposure [\d.e-]+ s does not "
                                         r"match the frame: against e\d\.png") as e:
        consistent_frames(b.frames, b.times, TABLE, files=b.files)
    with pytest.raises(InputError, match=r"does not match the frame"):
        merge_bracket(b.frames, b.times, TABLE)  # the merge runs the same check
    if taken is not None:
        said = float(str(e.value).rsplit("about ", 1)[1].removesuffix(" s"))
        # Noise-free frames: the implied time is within the quantisation's 1.5 %.
        assert said == pytest.approx(taken, rel=0.015)


def test_times_within_the_tolerance_and_repeats_are_kept():
    frames = [expose(_tiles(), t) for t in TIMES]
    # A nominal 1/125 s shutter that really takes 1/100 s: 25 % off, within the factor 1.5
    # a mislabel is refused at (a real camera's shutter is not exact either).
    near = TIMES.copy()
    near[2] = 1 / 100
    active, _ = consistent_frames(np.stack(frames), near, TABLE)
    assert active.all()
    dup = make_bracket(frames + [frames[2]], list(TIMES) + [TIMES[2]])
    assert consistent_frames(dup.frames, dup.times, TABLE)[0].all()
    # Frames without a neighbour to compare with (all black) cannot be judged: kept.
    black = np.zeros((5, 32, 48, 3), np.uint8)
    assert consistent_frames(black, TIMES, TABLE)[0].all()
