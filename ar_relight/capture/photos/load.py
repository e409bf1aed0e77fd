"""Decoding and aligning offline photos into one bracket.

*Alignment*: hand-held brackets are aligned to the middle exposure with OpenCV's median
threshold bitmaps (``cv2.createAlignMTB``, integer shifts, exposure-invariant). Pixels a
shift brings in from outside the frame, and Debevec's pure-blue registration borders
(B = 255, R = G = 0 in an 8-bit photo), hold no scene: they are marked invalid in that photo
and carry no weight.
"""

import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ar_relight.core.errors import InputError
from ar_relight.core.imageio import decode_image

log = logging.getLogger(__name__)

# Median grey level a photo needs for its threshold bitmap to carry the scene's shapes.
_ALIGN_MEDIAN = (16, 240)


@dataclass(frozen=True)
class PhotoBracket:
    """Photos of one view, decoded, sorted by relative exposure, aligned.

    Attributes
    ----------
    frames : (E, H, W, 3) uint8 or uint16, RGB, shortest exposure first.
    times : (E,) float64, relative exposures (seconds at the reference aperture and ISO).
    files : tuple of str, same order.
    valid : (E, H, W) bool, the pixel holds scene in that photo (not shifted in, not a
        registration border).
    shifts : tuple of (dx, dy) int pixels applied to each photo to align it.
    reference : int, the photo the others were aligned to.
    bits : 8 or 16.
    notes : list of str, what was done (for the log).
    stats : dict.
    """

    frames: np.ndarray
    times: np.ndarray
    files: tuple
    valid: np.ndarray
    shifts: tuple
    reference: int
    bits: int
    notes: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)


def read_photo(path):
    """(H, W, 3) uint8 or uint16 RGB from a JPEG/PNG/TIFF (grey is repeated to RGB); what
    cannot be read is refused as :func:`ar_relight.core.imageio.decode_image` says."""
    img = decode_image(path, "the photo")
    if img.dtype not in (np.uint8, np.uint16):
        raise InputError(path, f"expected 8- or 16-bit levels, got {img.dtype}")
    if img.ndim == 2:
        return np.repeat(img[..., None], 3, axis=2)
    code = cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB
    return cv2.cvtColor(img, code)


def _grey8(img):
    """An 8-bit grey image for the bitmaps: 16-bit linear levels through a 1/2.2 power (MTB
    thresholds at the median, so any monotonic map works; this keeps shadows resolved)."""
    if img.dtype == np.uint16:
        img = np.rint(255.0 * (img / 65535.0) ** (1 / 2.2)).astype(np.uint8)
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)


def _shift(img, dx, dy):
    """Integer translation, zeros shifted in (as ``AlignMTB.shiftMat``)."""
    h, w = img.shape[:2]
    out = np.zeros_like(img)
    ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
    xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
    out[yd, xd] = img[ys, xs]
    return out


def _mismatch(mtb, a, b, shift):
    """Share of the pixels both bitmaps trust that disagree, with ``b`` shifted, and how
    many pixels that is."""
    ta, ea = mtb.computeBitmaps(a)
    tb, eb = mtb.computeBitmaps(b)
    tb, eb = _shift(tb, *shift), _shift(eb, *shift)
    both = cv2.bitwise_and(ea, eb)
    n = cv2.countNonZero(both)
    return cv2.countNonZero(cv2.bitwise_and(cv2.bitwise_xor(ta, tb), both)) / max(n, 1), n


def _align_pair(mtb, a, b):
    """The integer shift (dx, dy) that aligns ``b`` to ``a``, or (0, 0) when MTB's answer is
    not clearly better than none. MTB minimises the *count* of disagreeing trusted pixels,
    which also falls as a shift pushes trusted pixels out of the overlap: on a nearly black
    photo (few trusted pixels) it runs to its largest shift (seen on Debevec's registered
    Memorial frames: 63 px), and on a mostly clipped one (median grey 255) the bitmap is
    noise (a 22 px shift on a still bracket). So a photo whose median grey is outside
    16..240 is not aligned, and the shift is kept only when the disagreeing *share* falls
    by a fifth and still rests on at least 1 % of the frame (measured on a smooth test
    scene: a true 2-4 px shake lowers the share by 30-100 %, a false 1 px answer on a
    still bracket by 2-4 %)."""
    for img in (a, b):
        if not _ALIGN_MEDIAN[0] <= np.median(img) <= _ALIGN_MEDIAN[1]:
            return (0, 0)  # mostly clipped or black: the median threshold says nothing
    shift = tuple(int(v) for v in mtb.calculateShift(a, b))
    if shift == (0, 0):
        return shift
    r0, _ = _mismatch(mtb, a, b, (0, 0))
    r1, n1 = _mismatch(mtb, a, b, shift)
    if r1 < 0.8 * r0 and n1 >= 0.01 * a.size:
        return shift
    log.info("alignment: shift %s of a photo not kept (mismatch %.2f%% vs %.2f%% unshifted, "
             "on %d pixels)", shift, 100 * r1, 100 * r0, n1)
    return (0, 0)


def load_photos(paths, exposures, align=True, max_bits=6):
    """Decode, check, sort and align the photos of one view.

    Parameters
    ----------
    paths : sequence of photo files; exposures : list of PhotoExposure (same order).
    align : find integer shifts with median threshold bitmaps and apply them.
    max_bits : AlignMTB's pyramid depth (shifts up to 2^max_bits pixels).

    Returns
    -------
    PhotoBracket

    Raises
    ------
    InputError
        Naming the photo: of another size or bit depth than the first, undecodable; or the
        first photo when the bracket has fewer than two different exposures.
    """
    paths = [str(p) for p in paths]
    if len(paths) != len(exposures):
        raise InputError("photos", f"{len(paths)} photos but {len(exposures)} exposures")
    imgs = []
    for p in paths:
        img = read_photo(p)
        if imgs and img.shape != imgs[0].shape:
            raise InputError(p, f"photo is {img.shape[1]}x{img.shape[0]}, expected "
                                f"{imgs[0].shape[1]}x{imgs[0].shape[0]} like {paths[0]} (one "
                                "bracket, one size)")
        if imgs and img.dtype != imgs[0].dtype:
            raise InputError(p, f"photo has {8 * img.itemsize}-bit levels, {paths[0]} has "
                                f"{8 * imgs[0].itemsize}: one bracket, one bit depth")
        imgs.append(img)
    times = np.array([e.relative for e in exposures], np.float64)
    if np.unique(times).size < 2:
        raise InputError(paths[0], f"a bracket needs at least two different exposures, got "
                                   f"{len(paths)} photo(s) at {times[0]:g} s")
    order = np.argsort(times, kind="stable")
    frames = np.stack([imgs[i] for i in order])
    times, files = times[order], tuple(paths[i] for i in order)
    bits = 8 * frames.itemsize
    notes = [f"{len(files)} photos, {frames.shape[2]}x{frames.shape[1]}, {bits}-bit, relative "
             f"exposures {times[0]:.4g} .. {times[-1]:.4g} s ({np.log2(times[-1] / times[0]):.1f}"
             " stops)"]
    valid = np.ones(frames.shape[:3], bool)
    if bits == 8:
        blue = np.all(frames == np.array([0, 0, 255], np.uint8), axis=-1)
        valid &= ~blue
        if blue.any():
            notes.append(f"pure-blue registration borders masked: {blue.mean():.2%} of the "
                         f"photos' pixels")
    ref = len(frames) // 2
    shifts = [(0, 0)] * len(frames)
    # The pyramid's coarsest level must keep ~8 pixels (OpenCV asserts on smaller ones).
    depth = min(int(max_bits), int(np.log2(min(frames.shape[1:3]))) - 3)
    if align and depth < 1:
        notes.append("not aligned: photos too small for the bitmap pyramid")
    if align and depth >= 1:
        mtb = cv2.createAlignMTB(depth, 4, True)
        greys = [_grey8(f) for f in frames]
        # Outwards from the middle exposure, each photo to its aligned neighbour: adjacent
        # exposures share the most unclipped, unblack pixels.
        for e in [*range(ref - 1, -1, -1), *range(ref + 1, len(frames))]:
            n = e + 1 if e < ref else e - 1
            dx, dy = _align_pair(mtb, greys[n], greys[e])
            if dx or dy:
                frames[e] = _shift(frames[e], dx, dy)
                valid[e] = _shift(valid[e], dx, dy)
                greys[e] = _shift(greys[e], dx, dy)
            shifts[e] = (dx, dy)
        moved = [(Path(f).name, s) for f, s in zip(files, shifts, strict=True) if s != (0, 0)]
        notes.append(f"aligned to {Path(files[ref]).name} (AlignMTB, each photo to its "
                     "neighbour in exposure): " + (
                         ", ".join(f"{n} by ({dx:+d}, {dy:+d}) px" for n, (dx, dy) in moved)
                         if moved else "no shifts found"))
    stats = {"photos": len(files), "bits": bits, "shifts_px": [list(s) for s in shifts],
             "alignment_reference": files[ref], "times_relative_s": times.tolist()}
    return PhotoBracket(frames, times, files, valid, tuple(shifts), ref, bits, notes, stats)
