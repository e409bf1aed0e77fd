"""HDR merge of a bracket: radiance = sum(w f^-1(Z) / t) / sum(w), per pixel and channel.

Convention
----------
Weights are ``w = t * window(Z)``: under shot noise the variance of ``f^-1(Z) / t`` falls as
1/t, so of two well-exposed frames the longer counts more; ``window`` is 0 for near-black
levels (Z <= 2) and for levels at or near clipping (Z >= 251, where JPEG ringing around a
clipped lamp also lands), and 1 over 16..240. Where no exposure has weight:

- clipped in every exposure (a lamp, the sun): the shortest exposure's value,
  ``f^-1(Z) / t_min``, flagged as a lower bound;
- otherwise (black in every exposure): the longest unclipped exposure's value, flagged dark.

So every output is finite and non-negative. Frames that moved between exposures are found
by comparing each frame's radiance with its accepted neighbour's on a subsampled grid, and
left out of the merge (counted in the result). Exposure times that contradict the frames'
brightness (a mislabelled frame, or a bracket whose frames all carry one time) would scale
the radiance wrongly without a trace, so they are refused, naming the frame
(:func:`consistent_frames`).

The merge runs in one pass per view (table lookups, weighted sum, and an r x r box average
when the consumer needs less resolution; averaging *radiance* after the per-pixel merge is
what conserves energy, averaging 8-bit levels first would not).
"""

import functools
import logging
from dataclasses import dataclass

import numpy as np

from ar_relight.core.errors import InputError
from ar_relight.core.validate import check_array

log = logging.getLogger(__name__)

#: Levels at or above this read as clipped (255 less JPEG ringing).
CLIP_LEVEL = 251
#: Levels at or below this read as black (below the read noise).
DARK_LEVEL = 2
_RAMP_LO, _RAMP_HI = 16, 240
# Consistency check. Motion shows at edges, so only pixel-channels on an edge (levels
# change by >= 24 over +-2 px in either frame) and at levels 24..230 in both frames are
# compared; a pair disagrees there when the two radiance estimates differ by more than
# e^0.25 (28 %). A frame is rejected when more than 10 % of them disagree with its accepted
# neighbour. Measured on the 24 static stand-in views: at most 3.3 % (median 0); a frame
# moved by 4-8 px: 39-71 % (median), where the views have content to tell.
_DISAGREE_LN = 0.25
_MOVED_FRACTION = 0.10
_CHECK_LEVELS = (24, 230)
_EDGE_LEVELS = 24
_EDGE_STEP = 2
CHECK_STRIDE = 8
_CHECK_MIN_PIXELS = 30
# Exposure check: neighbouring frames' radiance (f^-1(Z) / t) over pixel-channels at levels
# 24..230 in both must agree in the median within a factor 1.5. Measured on the 24 stand-in
# views with their stored response: at most 1.5 % apart (median 0.2 %); a time off by one
# stop is a factor 2, a bracket labelled with one time a factor 8 per 3-stop step.
_TIME_TOLERANCE_LN = float(np.log(1.5))


def merge_window(z):
    """Weight window over 8-bit levels (256,) float64: 0 dark, ramps, 1 on 16..240, 0 clipped."""
    z = np.asarray(z, np.float64)
    up = np.clip((z - DARK_LEVEL) / (_RAMP_LO - DARK_LEVEL), 0.0, 1.0)
    down = np.clip((CLIP_LEVEL - z) / (CLIP_LEVEL - _RAMP_HI), 0.0, 1.0)
    return up * down


@dataclass(frozen=True)
class MergeResult:
    """The merge of one bracket.

    Attributes
    ----------
    radiance : (H/r, W/r, 3) float32, scene-linear, relative units (f^-1 scale / seconds).
    clipped : (H/r, W/r, 3) float32, fraction of each output pixel's source pixels that were
        clipped in every exposure (their radiance is a lower bound).
    dark : (H/r, W/r, 3) float32, fraction black in every exposure.
    rejected : tuple of int, indices (in the bracket's sorted order) of frames left out
        because they moved.
    """

    radiance: np.ndarray
    clipped: np.ndarray
    dark: np.ndarray
    rejected: tuple = ()


def set_merge_threads(n):
    """The merge kernel's parallel regions on the calling thread: ``n`` threads (numba's
    setting is per thread). A probe thread beside a video loop takes one core, not all."""
    from ar_relight.core.numba_cache import numba

    numba().set_num_threads(int(n))


@functools.cache
def _kernel():
    """The numba kernel, compiled on first use (importing this module stays cheap) and cached
    in the user's cache folder (:mod:`ar_relight.core.numba_cache`)."""
    from ar_relight.core.numba_cache import numba

    nb = numba()  # before the decorator: the cache locator is chosen when a kernel is made

    @nb.njit(parallel=True, nogil=True, cache=True)
    def merge_reduce(frames, active, num, den, lin, clip_level, r, out, clipped, dark):
        n_exp, h, w, _ = frames.shape
        first = 0
        while not active[first]:
            first += 1
        inv = 1.0 / (r * r)
        wo = w // r
        for by in nb.prange(h // r):
            acc = np.zeros((wo, 3))
            n_clip = np.zeros((wo, 3))
            n_dark = np.zeros((wo, 3))
            for y in range(by * r, by * r + r):
                for x in range(w):
                    bx = x // r
                    for c in range(3):
                        nu = 0.0
                        de = 0.0
                        for e in range(n_exp):
                            if active[e]:
                                z = frames[e, y, x, c]
                                nu += num[z, c]
                                de += den[e, z, c]
                        if de > 0.0:
                            acc[bx, c] += nu / de
                        elif frames[first, y, x, c] >= clip_level:
                            acc[bx, c] += lin[first, frames[first, y, x, c], c]
                            n_clip[bx, c] += 1.0
                        else:
                            k = n_exp - 1
                            while k > first and (not active[k]
                                                 or frames[k, y, x, c] >= clip_level):
                                k -= 1
                            acc[bx, c] += lin[k, frames[k, y, x, c], c]
                            n_dark[bx, c] += 1.0
            for bx in range(wo):
                for c in range(3):
                    out[by, bx, c] = acc[bx, c] * inv
                    clipped[by, bx, c] = n_clip[bx, c] * inv
                    dark[by, bx, c] = n_dark[bx, c] * inv

    return merge_reduce


def _tables(table, times):
    """Per-level tables of the kernel (numba does not bounds-check: shapes are exact)."""
    win = merge_window(np.arange(256))[:, None]
    num = (win * table).astype(np.float64)
    den = np.repeat(times[:, None, None] * win[None], 3, axis=2)  # (E, 256, 3)
    lin = (table[None] / times[:, None, None]).astype(np.float64)
    return num, den, lin


def _edge(f, y, x):
    g = _EDGE_STEP

    def at(dy, dx):
        return f[y + dy, x + dx].astype(np.int16)

    return (np.abs(at(0, g) - at(0, -g)) + np.abs(at(g, 0) - at(-g, 0))) >= _EDGE_LEVELS


def _exposure_offsets(ln_r, good):
    """How much brighter each frame is than its exposure time says, against its neighbours.

    Neighbouring frames (in exposure order) with at least 30 pixel-channels well exposed in
    both are compared by the median of their ln radiance difference; chained, those steps
    give each frame's ln offset, taken relative to the median frame of its chain (a scale
    common to every time cannot be seen in the frames).

    Returns
    -------
    offsets : (E,) float64, ln of (brightness / time), relative; 0 where unjudged.
    steps : list of (i, step, count): the compared pairs (i, i + 1).
    """
    offsets, chain, steps = np.zeros(len(ln_r)), np.zeros(len(ln_r), int), []
    for i in range(len(ln_r) - 1):
        both = good[i] & good[i + 1]
        chain[i + 1] = chain[i]
        if both.sum() < _CHECK_MIN_PIXELS:
            chain[i + 1] += 1
            continue
        step = float(np.median((ln_r[i + 1] - ln_r[i])[both]))
        offsets[i + 1] = offsets[i] + step
        steps.append((i, step, int(both.sum())))
    for c in np.unique(chain):
        offsets[chain == c] -= np.median(offsets[chain == c])
    return offsets, steps


def check_log_times(ln_r, good, times, files):
    """Refuse exposure times that contradict the frames' brightness (the rule of
    :func:`consistent_frames`), at any bit depth: ``ln_r`` (E, h, w, 3) the log of each
    sampled pixel-channel's linear level over its frame's time, ``good`` (E, h, w, 3) bool
    where it is well exposed, ``times`` (E,) seconds ascending, ``files`` the frames' names
    (None: "frame k")."""
    offsets, steps = _exposure_offsets(ln_r, good)
    bad = [(i, step, n) for i, step, n in steps if abs(step) > _TIME_TOLERANCE_LN]
    if not bad:
        return
    i, step, n = bad[0]
    # Of the pair, name the frame further from its chain's consensus.
    k = i + int(np.argmax(np.abs(offsets[i:i + 2])))
    j = 2 * i + 1 - k
    names = files if files is not None else [f"frame {e}" for e in range(len(times))]
    off = step if k > i else -step  # ln of frame k's brightness over what the times say
    raise InputError(names[k], f"exposure {times[k]:g} s does not match the frame: against "
                               f"{names[j]} ({times[j]:g} s) it is {np.exp(off):.3g}x as "
                               f"bright as the times say (median of {n} pixel-channels; "
                               f"{np.exp(_TIME_TOLERANCE_LN):g}x allowed), as if taken at "
                               f"about {times[k] * np.exp(off):.3g} s")


def consistent_frames(frames, times, table, files=None):
    """Which frames of a bracket agree with each other (did not move between exposures),
    once their exposure times are found to agree with their brightness.

    *Times, refused when wrong*: neighbouring frames in exposure order must be as much
    brighter than each other as their times say, within a factor 1.5, in the median over
    pixel-channels well exposed in both (levels 24..230, every 8th pixel). This catches a
    mislabelled frame and frames with equal times but clearly different brightness (a
    bracket whose frames all carry one time). A wrong scale common to all times cannot be
    seen in the frames and is not caught.

    *Motion, left out*: starting from the frame with the most well-exposed pixels, each
    frame is compared with its nearest accepted frame in exposure order on a grid of every
    8th pixel, at edges only (see the constants above); it is accepted when at most 10 % of
    the compared pixel-channels disagree. Pairs with fewer than 30 comparable pixels (a dark
    frame of a view without lamps) cannot be judged and are kept: such a frame carries
    almost no weight in the merge.

    Parameters
    ----------
    frames : (E, H, W, 3) uint8, sorted by time; times : (E,) float64 seconds, ascending.
    table : (256, 3) float, the inverse response.
    files : sequence of str, optional, the frames' names for messages.

    Returns
    -------
    active : (E,) bool
    disagreement : (E,) float64, each frame's fraction (0 for the anchor and unjudged).

    Raises
    ------
    InputError
        Naming the frame whose time contradicts its brightness, with both numbers.
    """
    g = _EDGE_STEP
    h, w = frames.shape[1:3]
    y = np.arange(g, h - g, CHECK_STRIDE)[:, None]
    x = np.arange(g, w - g, CHECK_STRIDE)[None, :]
    sub = frames[:, y, x]
    good = (sub >= _CHECK_LEVELS[0]) & (sub <= _CHECK_LEVELS[1])
    ln_table = np.log(np.maximum(table, 1e-12))
    ln_r = ln_table[sub, np.arange(3)] - np.log(times)[:, None, None, None]
    check_log_times(ln_r, good, np.asarray(times, np.float64), files)
    edge = np.stack([_edge(f, y, x) for f in frames])
    anchor = int(np.argmax(((sub >= 16) & (sub <= 240)).sum(axis=(1, 2, 3))))
    active = np.zeros(len(frames), bool)
    active[anchor] = True
    disagreement = np.zeros(len(frames))
    for step in (-1, 1):
        ref = anchor
        e = anchor + step
        while 0 <= e < len(frames):
            both = good[e] & good[ref] & (edge[e] | edge[ref])
            if both.sum() >= _CHECK_MIN_PIXELS:
                disagreement[e] = (np.abs(ln_r[e] - ln_r[ref])[both] > _DISAGREE_LN).mean()
            if disagreement[e] <= _MOVED_FRACTION:
                active[e] = True
                ref = e
            e += step
    return active, disagreement


def merge_bracket(frames, times, table, reduce=1, check_motion=True, active=None):
    """Merge one bracket into radiance.

    Parameters
    ----------
    frames : (E, H, W, 3) uint8, RGB, sorted by exposure time (see ``capture.bracket``).
    times : (E,) float64, seconds, ascending.
    table : (256, 3) float32, the inverse response (``InverseResponse.table``).
    reduce : int
        Box-average the merged radiance over ``reduce`` x ``reduce`` pixels (H and W must be
        multiples of it).
    check_motion : bool
        Leave out frames inconsistent with the rest (see :func:`consistent_frames`).
    active : (E,) bool, optional
        Frames to use, when the caller has already run :func:`consistent_frames`.

    Returns
    -------
    MergeResult
    """
    frames = check_array("frames", frames, (None, None, None, 3), dtype=np.uint8)
    times = np.asarray(times, np.float64)
    check_array("times", times, (frames.shape[0],))
    table = check_array("table", table, (256, 3)).astype(np.float64)
    h, w = frames.shape[1:3]
    if reduce < 1 or h % reduce or w % reduce:
        raise ValueError(f"reduce: {reduce} does not divide the frame size {w}x{h}")
    if active is not None:
        active = check_array("active", np.asarray(active, bool), (frames.shape[0],))
        disagreement = np.full(len(frames), np.nan)
        if not active.any():
            raise ValueError("active: no frame left to merge")
    elif check_motion and len(frames) > 1:
        active, disagreement = consistent_frames(frames, times, table)
    else:
        active, disagreement = np.ones(len(frames), bool), np.zeros(len(frames))
    rejected = tuple(int(i) for i in np.flatnonzero(~active))
    if rejected:
        log.warning("merge: left out %d of %d frames that moved (disagreement %s)",
                    len(rejected), len(frames),
                    ", ".join(f"{disagreement[i]:.1%}" for i in rejected))
    num, den, lin = _tables(table, times)
    shape = (h // reduce, w // reduce, 3)
    out, clipped, dark = (np.empty(shape, np.float32) for _ in range(3))
    _kernel()(np.ascontiguousarray(frames), active, num, den, lin, CLIP_LEVEL, int(reduce),
              out, clipped, dark)
    return MergeResult(out, clipped, dark, rejected)
