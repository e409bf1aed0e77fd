"""Merging a photo bracket into radiance, ghosts left out per pixel.

*Ghosts* (something moved between exposures): per pixel, each well-exposed photo's radiance
is a candidate; a candidate scores +1 for each (photo, channel) it agrees with within the
noise (well-exposed photos: ln radiance within 3 sigma; clipped photos: the candidate
predicts at least the clip point; black ones: at most the black level) and -1 for each it
contradicts. The best candidate is the consensus; well-exposed photos that contradict it in
most of their channels are left out of that pixel's merge (reported: share of pixels, per
photo). A median of the well-exposed values alone cannot decide a pixel seen well in only
two photos; the clipped and black photos' votes can.

*Clipping* is the ``capture.clipping`` rule: samples a shorter exposure proves clipped carry
no weight.

*Exposure times* the photos contradict are refused, at both bit depths, by one rule
(``capture.merge``'s: neighbours in exposure order must be as much brighter than each other
as their times say, within 1.5x, in the median over pixel-channels well exposed in both):
8-bit photos through their response (``capture.merge.consistent_frames``), 16-bit ones on
their linear levels directly (:func:`check_times`). It runs before any merge.

*Merge*: weights ``t * window(level)`` (``capture.merge.merge_window`` for 8-bit; for 16-bit
0 below 1e-3 of full scale (4 read-noise sigmas), ramping to 1 at 2e-3, down to 0 from 0.94
to 0.98), as ``capture.merge``: no weight and clipped in the shortest valid exposure → lower
bound, else the longest unclipped exposure's value (dark).
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ar_relight.capture.bracket import make_bracket
from ar_relight.capture.clipping import GHOST_K, clipped_by_shorter, level_tables
from ar_relight.capture.merge import CHECK_STRIDE, check_log_times, consistent_frames
from ar_relight.capture.response import AR_RESPONSE_BLUR, InverseResponse, recover_response
from ar_relight.core.errors import InputError
from ar_relight.core.validate import check_array

_CHUNK = 1 << 15


@dataclass(frozen=True)
class PhotoMerge:
    """The merged radiance of a photo bracket.

    Attributes
    ----------
    radiance : (H, W, 3) float32, scene-linear, relative units (response scale / relative s).
    lower : (H, W) bool, some channel clipped in every valid exposure: a lower bound.
    stats : dict; notes : list of str.
    """

    radiance: np.ndarray
    lower: np.ndarray
    stats: dict
    notes: list


def _ghosts(z, valid, ln_t, tabs):
    """(E, n) bool: photos contradicting the pixel's consensus (see the module doc).

    z (E, n, 3) int levels; valid (E, n) bool; ln_t (E,) ln relative exposure."""
    ln, sigma, _, well_t, clip, dark = tabs
    c = np.arange(3)
    lnx = ln[z, c]                                   # ln exposure (table units)
    lnr = lnx - ln_t[:, None, None]                  # ln radiance
    sig = sigma[z, c]
    ok = valid[..., None]
    well = ok & well_t[z]
    clipped = ok & (z >= clip)
    black = ok & (z <= dark)
    ln_clip = ln[clip, c][None, None]
    ln_dark = ln[min(dark + 1, ln.shape[0] - 1), c][None, None]
    e_n = z.shape[0]
    score = np.full((e_n, z.shape[1]), -np.inf)
    for e in range(e_n):
        cw = well[e]                                 # (n, 3) the candidate's channels
        if not cw.any():
            continue
        thr = GHOST_K * np.sqrt(sig ** 2 + sig[e] ** 2)
        near = np.abs(lnr - lnr[e]) <= thr
        pred = lnr[e] + ln_t[:, None, None]          # predicted ln exposure in every photo
        band = GHOST_K * sig[e]
        agree = (well & near) | (clipped & (pred >= ln_clip - band)) | (
            black & (pred <= ln_dark + band))
        against = (well & ~near) | (clipped & (pred < ln_clip - band)) | (
            black & (pred > ln_dark + band))
        s = ((agree.astype(np.int16) - against) * cw[None]).sum(axis=(0, 2))
        # Ties go to the longer (less noisy) exposure, by a fraction of a vote.
        score[e] = np.where(cw.any(axis=1), s + 1e-3 * e, -np.inf)
    best = np.argmax(score, axis=0)
    has = np.isfinite(score.max(axis=0))
    idx = np.arange(z.shape[1])
    ref, ref_sig = lnr[best, idx], sig[best, idx]     # (n, 3)
    thr = GHOST_K * np.sqrt(sig ** 2 + ref_sig[None] ** 2)
    far = well & (np.abs(lnr - ref[None]) > thr)
    near = well & ~far
    return has[None] & (far.sum(axis=2) > near.sum(axis=2))


def _linear_table():
    """(65536, 3) float64: a 16-bit photo's levels as linear exposure, 1 at full scale."""
    return np.repeat((np.arange(65536) / 65535.0)[:, None], 3, axis=1)


def check_times(frames, times, table, files=None):
    """Refuse exposure times that contradict the photos' brightness, whatever their bit
    depth (the module doc's rule).

    Parameters
    ----------
    frames : (E, H, W, 3) uint8 or uint16 levels, RGB, sorted by exposure (shortest first).
    times : (E,) float64 relative exposures, seconds, ascending.
    table : (256, 3) float, the inverse response of 8-bit photos (linear exposure per
        level), required for them; ignored for 16-bit ones (linear: level / 65535 is the
        exposure).
    files : sequence of str, the photos' names for the message.

    Raises
    ------
    InputError
        Naming the photo whose time contradicts its brightness, with both numbers.
    """
    times = np.asarray(times, np.float64)
    if frames.dtype == np.uint8:
        consistent_frames(frames, times, table, files)
        return
    # 16-bit: every 8th pixel (consistent_frames' stride) and its comparison, on linear
    # levels, well exposed meaning inside the merge's full-weight window
    # (``clipping.level_tables``: 2e-3 .. 0.94 of full scale).
    ln, _, _, well, _, _ = level_tables(_linear_table(), 16)
    sub = frames[:, ::CHECK_STRIDE, ::CHECK_STRIDE].astype(np.intp)
    ln_r = ln[sub, np.arange(3)] - np.log(times)[:, None, None, None]
    check_log_times(ln_r, well[sub], times, files)


def merge_photos(bracket, response=None, ghosts=True, response_method="debevec"):
    """Merge a photo bracket into radiance, ghosts left out per pixel.

    Parameters
    ----------
    bracket : PhotoBracket (from :func:`load_photos`).
    response : ``capture.response.InverseResponse`` or (256, 3) table for 8-bit photos;
        None: recovered from the bracket (``capture.response.recover_response``). Ignored for
        16-bit photos (linear; ``ar-relight capture`` refuses a response given with them).
    ghosts : leave out, per pixel, photos contradicting the consensus.

    Returns
    -------
    PhotoMerge

    Raises
    ------
    InputError
        From the response recovery (a bracket that cannot fix a curve), or naming a photo
        whose exposure contradicts its brightness, at either bit depth (:func:`check_times`).
    """
    frames, times, valid = bracket.frames, bracket.times, bracket.valid
    check_array("frames", frames, (None, None, None, 3))
    notes, stats = [], dict(bracket.stats)
    if bracket.bits == 8:
        if response is None:
            one = [make_bracket(frames, times, bracket.files)]
            try:
                response = recover_response(one, response_method)
                notes.append(f"response recovered from the bracket ({response_method})")
            except InputError as e:
                if "flat" not in e.problem:
                    raise
                # Sensor noise of a still bracket (no JPEG smoothing) breaks the flatness
                # test (too few flat pixels, or too few flat samples well exposed twice): a
                # 5x5 mean, as for the AR camera's static bracket.
                response = recover_response(one, response_method, blur=AR_RESPONSE_BLUR)
                notes.append(f"response recovered from the bracket ({response_method}, "
                             f"frames box-filtered {AR_RESPONSE_BLUR}x{AR_RESPONSE_BLUR}: too "
                             "few flat patches unfiltered)")
        table = response.table if isinstance(response, InverseResponse) else np.asarray(
            response, np.float64)
        check_array("response", table, (256, 3))
    else:
        table = _linear_table()
        notes.append("16-bit photos: linear response (a raw developer's linear output), "
                     "clip point at full scale")
    check_times(frames, times, table, bracket.files)  # refuses contradicting times
    tabs = level_tables(table, bracket.bits)
    ln, _, win, _, clip, _ = tabs
    lin = np.exp(ln)
    e_n, h, w = frames.shape[:3]
    ln_t = np.log(times)
    z_all = frames.reshape(e_n, -1, 3)
    v_all = valid.reshape(e_n, -1)
    out = np.empty((h * w, 3), np.float32)
    lower = np.zeros(h * w, bool)
    dark = np.zeros(h * w, bool)
    empty = np.zeros(h * w, bool)
    rejected = np.zeros((e_n, h * w), bool)
    z_top, n_hidden = ln.shape[0] - 1, 0
    c = np.arange(3)
    for a in range(0, h * w, _CHUNK):
        s = slice(a, a + _CHUNK)
        z = z_all[:, s].astype(np.int64)
        ok = v_all[:, s].copy()
        if ghosts:
            g = _ghosts(z, ok, ln_t, tabs)
            rejected[:, s] = g
            ok &= ~g
        hidden = clipped_by_shorter(z, ok, ln_t, tabs)
        z = np.where(hidden, z_top, z)
        n_hidden += int(hidden.sum())
        x = lin[z, c]                                           # (E, n, 3) exposure
        wgt = times[:, None, None] * win[z] * ok[..., None]
        den = wgt.sum(axis=0)
        num = (wgt * x / times[:, None, None]).sum(axis=0)
        # No weight: clipped in the shortest valid exposure → lower bound; else the longest
        # valid unclipped exposure (dark); no valid photo → 0.
        first = np.argmax(ok, axis=0)
        idx = np.arange(z.shape[1])
        zf = z[first, idx]                                      # (n, 3)
        is_clip = (den <= 0) & (zf >= clip) & ok.any(axis=0)[:, None]
        unclipped = ok[..., None] & (z < clip)
        last = e_n - 1 - np.argmax(unclipped[::-1], axis=0)     # (n, 3)
        zl = z[last, idx[:, None], c]
        val_dark = lin[zl, c] / times[last]
        val_clip = lin[zf, c] / times[first][:, None]
        r = np.where(den > 0, num / np.maximum(den, 1e-300),
                     np.where(is_clip, val_clip, np.where(unclipped.any(axis=0), val_dark, 0.0)))
        out[s] = r
        lower[s] = is_clip.any(axis=1)
        dark[s] = ((den <= 0) & ~is_clip).any(axis=1)
        empty[s] = ~ok.any(axis=0) & ~v_all[:, s].any(axis=0)
    radiance = out.reshape(h, w, 3)
    lower = lower.reshape(h, w)
    lum = radiance @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    total = float(lum.sum())
    any_rej = rejected.any(axis=0)
    per_photo = {Path(f).name: float(rejected[e].mean()) for e, f in enumerate(bracket.files)
                 if rejected[e].any()}
    stats.update({
        "ghost_pixel_fraction": float(any_rej.mean()),
        "ghost_fraction_per_photo": per_photo,
        "lower_bound_pixel_fraction": float(lower.mean()),
        "lower_bound_power_fraction": float(lum[lower].sum() / total) if total > 0 else 0.0,
        "dark_pixel_fraction": float(dark.mean()),
        "clipped_by_shorter_sample_fraction": n_hidden / z_all.size,
        "no_data_pixel_fraction": float(empty.mean()),
    })
    notes.append(f"read below the clip point but clipped (a shorter exposure proves it): "
                 f"{stats['clipped_by_shorter_sample_fraction']:.3%} of the samples")
    if ghosts:
        top = sorted(per_photo.items(), key=lambda kv: -kv[1])[:4]
        notes.append(f"ghosts: something left out at {any_rej.mean():.2%} of pixels" + (
            " (" + ", ".join(f"{n} {v:.2%}" for n, v in top) + ")" if top else ""))
    notes.append(f"clipped in every exposure (lower bound): {lower.mean():.3%} of pixels, "
                 f"{stats['lower_bound_power_fraction']:.1%} of the power")
    return PhotoMerge(radiance, lower, stats, notes)
