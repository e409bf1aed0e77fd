"""Offline bracketed photos → one HDR radiance image: exposures, alignment, ghosts, merge.

Convention
----------
Photos are files of one camera at several exposures: 8-bit JPEG/PNG (a camera's non-linear
output; its response is recovered from the bracket with ``capture.response``) or 16-bit
PNG/TIFF (a raw developer's *linear* output: level / 65535 is the exposure, full scale the
clip point). In memory they are RGB, row 0 on top, sorted by exposure (shortest first).

*Exposure*: from EXIF (ExposureTime, FNumber, ISO in the Exif IFD) or a list file. Photos
whose aperture or ISO differ are put on one scale, the first photo's::

    relative = t * (N_ref / N)^2 * (ISO / ISO_ref)        # seconds at the reference's N, ISO

so the merged radiance is ``level -> response -> / relative`` in the same relative units as
every other capture (``docs/ARCHITECTURE.md``: Radiance).

*List file* (OpenCV's ``list.txt`` form): ``NAME VALUE [YAW_DEG PITCH_DEG]`` per line, ``#``
comments, names relative to the list's folder, VALUE a number or a fraction (``1/1024``).
Whether VALUE is seconds or the inverse (OpenCV's own tutorial data writes 1/t: its
``memorial00.png 0.03125`` is the 32 s frame) cannot be told from the numbers (1/t of a set
of times is another plausible set of times), so it is said: by the caller (``times=``,
``--list-times``), or in the file by a comment ``# times: seconds`` / ``# times: inverse``, or
by a comment saying ``in seconds`` (Debevec's lists do). Otherwise the list is refused.
A name that matches no photo is matched by its stem (Debevec's Memorial list names ``.ppm``
files distributed as ``.png``), and that is noted.

*Alignment*: hand-held brackets are aligned to the middle exposure with OpenCV's median
threshold bitmaps (``cv2.createAlignMTB``, integer shifts, exposure-invariant). Pixels a
shift brings in from outside the frame, and Debevec's pure-blue registration borders
(B = 255, R = G = 0 in an 8-bit photo), hold no scene: they are marked invalid in that photo
and carry no weight.

*Ghosts* (something moved between exposures): per pixel, each well-exposed photo's radiance
is a candidate; a candidate scores +1 for each (photo, channel) it agrees with within the
noise (well-exposed photos: ln radiance within 3 sigma; clipped photos: the candidate
predicts at least the clip point; black ones: at most the black level) and -1 for each it
contradicts. The best candidate is the consensus; well-exposed photos that contradict it in
most of their channels are left out of that pixel's merge (reported: share of pixels, per
photo). A median of the well-exposed values alone cannot decide a pixel seen well in only
two photos; the clipped and black photos' votes can.

*Clipping*: a sample that reads below the clip point is still clipped when a shorter
exposure of the same pixel-channel (not left out as a ghost) proves it: that exposure's
level, less its noise (the ghost test's K sigma), scaled by the ratio of the times, is at or
above the clip point (the sensor's signal grows with t). Such samples are treated as clipped
(no weight). This matters for JPEG: its 8x8 DCT quantisation rings at a clipped plateau's
sharp edge and reads clipped pixels of a small bright source as 228..250 (measured at
quality 92 on a lamp 1-3 px wide: 3-5 % of its clipped samples), inside the merge window;
weighted by their long ``t`` (up to 4096 times the exposure that sees the lamp unclipped)
they outweighed it and lost 15-18 % of the lamp's power. PNG and 16-bit files read a
clipped sample as clipped; for them the test only repeats what the level says.

*Merge*: weights ``t * window(level)`` (``capture.merge.merge_window`` for 8-bit; for 16-bit
0 below 1e-3 of full scale (4 read-noise sigmas), ramping to 1 at 2e-3, down to 0 from 0.94
to 0.98), as ``capture.merge``: no weight and clipped in the shortest valid exposure → lower
bound, else the longest unclipped exposure's value (dark).
"""

import logging
import re
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.validate import check_array

log = logging.getLogger(__name__)

EXIF_IFD = 0x8769
EXPOSURE_TIME = 0x829A
F_NUMBER = 0x829D
ISO_SPEED = 0x8827  # ISOSpeedRatings (EXIF 2.2) / PhotographicSensitivity (2.3)
LIST_TIMES = ("seconds", "inverse")

# Ghost test noise model, ln radiance per sample: sqrt((slope(z) sigma_z)^2 + floor^2).
# 8-bit: 2 levels (quantisation 0.3, JPEG q92 ~1, sensor/film noise ~1); floor 5 %: the
# recovered response's error (~2.5 % max) and the 16-bit model's relative read error.
_SIGMA_LEVELS = 2.0
_SIGMA_FLOOR = 0.05
# 16-bit linear: shot noise of a ~10^4 electron full well (1 % at full scale), and read noise
# as a fraction of full scale: 2.5-3 e- of a 12,000 e- well is 2.1-2.5e-4 (14-16 levels of
# 65535; the stand-in probe sensor's 2.5 e- reads 13.7); a raw developer clips the negative
# half at 0, so black reads 0..~3 sigma.
_SHOT_AT_FULL = 0.01
_READ_AT_FULL = 2.5e-4
_GHOST_K = 3.0
# 16-bit weights on normalised levels y = v / 65535. The window opens at 4 read sigmas: below
# it a level is mostly noise, and a weight that opens on the sample's own noisy level picks
# the photos whose noise came out positive. With the edge at 1e-4 (0.5 sigma) the black
# outside a fisheye's circle merged from whichever short photo's noise crossed it: ~1.5 % of
# those pixels read 0.5-4 relative units, 9 % more power than ict_grace through an upward
# fisheye has. A pixel left with no weight takes its longest unclipped photo's value.
_LIN_DARK, _LIN_RAMP, _LIN_HI, _LIN_CLIP = 4 * _READ_AT_FULL, 2e-3, 0.94, 0.98
_WELL8 = (16, 240)
_CHUNK = 1 << 15
# Median grey level a photo needs for its threshold bitmap to carry the scene's shapes.
_ALIGN_MEDIAN = (16, 240)


@dataclass(frozen=True)
class PhotoExposure:
    """One photo's exposure.

    Attributes
    ----------
    path : str; time_s : float seconds; f_number, iso : float or None (unknown).
    relative : float, seconds at the reference photo's aperture and ISO (see module doc).
    source : str, ``exif`` or the list file's path.
    yaw_deg, pitch_deg : float or None, a rig view's angles (list files with four columns).
    """

    path: str
    time_s: float
    f_number: float | None
    iso: float | None
    relative: float
    source: str
    yaw_deg: float | None = None
    pitch_deg: float | None = None


class Exposures(list):
    """A list of :class:`PhotoExposure` with ``notes`` (list of str): how they were found
    and normalised."""

    def __init__(self, items, notes):
        super().__init__(items)
        self.notes = list(notes)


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


# --- exposures -----------------------------------------------------------------------------

def _number(value):
    """An EXIF value (IFDRational, tuple, int) → float or None."""
    if isinstance(value, tuple | list):
        value = value[0] if value else None
    try:
        v = float(value)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return v if np.isfinite(v) and v > 0 else None


def exif_exposure(path):
    """(time_s, f_number, iso) from a photo's EXIF, each None when absent."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:  # a TIFF reads its Exif IFD from the open file
            exif = img.getexif()
            ifd = exif.get_ifd(EXIF_IFD)
    except (OSError, UnidentifiedImageError, ValueError) as e:
        raise InputError(path, f"cannot read the photo's metadata: {e}") from None

    def tag(t):
        v = _number(ifd.get(t))
        return v if v is not None else _number(exif.get(t))  # some writers put it in IFD0

    return tag(EXPOSURE_TIME), tag(F_NUMBER), tag(ISO_SPEED)


def _list_value(text, where):
    try:
        v = float(Fraction(text))
    except (ValueError, ZeroDivisionError):
        raise InputError(where, f"expected a number or fraction, got {text!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise InputError(where, f"exposure must be positive, got {text!r}")
    return v


def read_list(list_file, times=None):
    """A list file (see the module doc) → {name: (seconds, yaw_deg|None, pitch_deg|None)},
    the convention used, and a note on how it was decided."""
    list_file = Path(list_file)
    if not list_file.is_file():
        raise InputError(list_file, "list file not found")
    if times is not None and times not in LIST_TIMES:
        raise ParameterError("list_times", f"must be one of {', '.join(LIST_TIMES)}, got "
                                           f"{times!r}")
    lines = list_file.read_text(errors="replace").splitlines()
    said = None
    for line in lines:
        if line.lstrip().startswith("#"):
            m = re.search(r"times\s*:\s*(seconds|inverse)", line, re.I)
            if m:
                said = m.group(1).lower()
            elif re.search(r"in seconds", line, re.I) and said is None:
                said = "seconds"
    how = "given" if times is not None else "the file says so"
    times = times or said
    if times is None:
        raise InputError(list_file, "does not say whether its values are exposure times in "
                                    "seconds or their inverse (OpenCV's own lists give 1/t); "
                                    "pass --list-times seconds|inverse or add a line "
                                    "'# times: seconds'")
    entries = {}
    for n, line in enumerate(lines, 1):
        parts = line.split("#", 1)[0].split()
        if not parts:
            continue
        where = f"{list_file}: line {n}"
        if len(parts) == 1 and parts[0].isdigit() and not entries:
            continue  # a count line, as some lists start with
        if len(parts) not in (2, 4):
            raise InputError(where, f"expected 'NAME VALUE' or 'NAME VALUE YAW_DEG PITCH_DEG', "
                                    f"got {line.strip()!r}")
        v = _list_value(parts[1], where)
        angles = (None, None)
        if len(parts) == 4:
            try:
                angles = (float(parts[2]), float(parts[3]))
            except ValueError:
                raise InputError(where, f"yaw/pitch must be numbers, got {parts[2:]}") from None
        entries[parts[0]] = (v if times == "seconds" else 1.0 / v, *angles)
    if not entries:
        raise InputError(list_file, "no 'NAME VALUE' lines")
    return entries, times, f"list values are {times} ({how})"


def read_photo_exposures(paths, list_file=None, times=None):
    """Each photo's exposure, normalised to the first photo's aperture and ISO.

    Parameters
    ----------
    paths : sequence of str/Path, the photos.
    list_file : optional list file (then EXIF is not read); ``times`` its convention
        (``seconds`` or ``inverse``; None: the file must say, see the module doc).

    Returns
    -------
    Exposures : list of PhotoExposure in the order of ``paths``, with ``.notes``.

    Raises
    ------
    InputError
        Naming the first photo without an exposure time (no EXIF ExposureTime and no list),
        a photo the list does not name, or one whose aperture or ISO is unknown while the
        others' differ.
    """
    paths = [Path(p) for p in paths]
    for p in paths:
        if not p.is_file():
            raise InputError(p, "photo not found")
    notes = []
    if list_file is not None:
        entries, _, how = read_list(list_file, times)
        notes.append(f"exposures from {list_file}: {how}")
        by_stem = {}
        for name in entries:
            by_stem.setdefault(Path(name).stem, []).append(name)
        stem_matched = []
        out = []
        for p in paths:
            name = next((k for k in entries if Path(k).name == p.name), None)
            if name is None and len(by_stem.get(p.stem, ())) == 1:
                name = by_stem[p.stem][0]
                stem_matched.append(f"{name} -> {p.name}")
            if name is None:
                raise InputError(p, f"not named in the list {list_file}")
            t, yaw, pitch = entries[name]
            out.append(PhotoExposure(str(p), t, None, None, t, str(list_file), yaw, pitch))
        if stem_matched:
            notes.append(f"{len(stem_matched)} list names matched by stem (e.g. "
                         f"{stem_matched[0]})")
        return Exposures(out, notes)
    found = [exif_exposure(p) for p in paths]
    for p, (t, _, _) in zip(paths, found, strict=True):
        if t is None:
            raise InputError(p, "no exposure time: the photo has no EXIF ExposureTime; give "
                                "a list file (--list, 'NAME SECONDS' per line)")
    ref = found[0]
    factors = []
    for k, label in ((1, "aperture (FNumber)"), (2, "ISO")):
        vals = [f[k] for f in found]
        known = [v for v in vals if v is not None]
        if len(set(known)) > 1 and len(known) < len(vals):
            bad = paths[vals.index(None)]
            raise InputError(bad, f"{label} unknown while the other photos' differ "
                                  f"({sorted(set(known))}): exposures cannot be put on one "
                                  "scale")
        if len(set(known)) > 1:
            factors.append(label)
    out = []
    for p, (t, n, iso) in zip(paths, found, strict=True):
        rel = t
        if n is not None and ref[1] is not None:
            rel *= (ref[1] / n) ** 2
        if iso is not None and ref[2] is not None:
            rel *= iso / ref[2]
        out.append(PhotoExposure(str(p), t, n, iso, rel, "exif"))
    notes.append("exposures from EXIF" + (
        f"; {' and '.join(factors)} varied: normalised to {paths[0].name}'s "
        f"f/{ref[1]:g} ISO {ref[2]:g} (t (N0/N)^2 ISO/ISO0)" if factors else
        "; one aperture and ISO"))
    return Exposures(out, notes)


# --- photos ----------------------------------------------------------------------------------

def read_photo(path):
    """(H, W, 3) uint8 or uint16 RGB from a JPEG/PNG/TIFF (grey is repeated to RGB)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "photo not found")
    data = np.fromfile(path, np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise InputError(path, f"cannot decode the photo ({data.size} bytes; truncated or not "
                               "an image)")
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


# --- merge -----------------------------------------------------------------------------------

def _window16(levels):
    y = np.asarray(levels, np.float64) / 65535.0
    up = np.clip((y - _LIN_DARK) / (_LIN_RAMP - _LIN_DARK), 0.0, 1.0)
    down = np.clip((_LIN_CLIP - y) / (_LIN_CLIP - _LIN_HI), 0.0, 1.0)
    return up * down


def _level_tables(table, bits):
    """Per-level tables (L, 3): ln exposure, noise sigma (ln), window, well-exposed; and the
    clip and dark levels."""
    from ar_relight.capture.merge import CLIP_LEVEL, DARK_LEVEL, merge_window

    table = np.asarray(table, np.float64)
    n = table.shape[0]
    z = np.arange(n)
    ln = np.log(np.maximum(table, 1e-12))
    if bits == 8:
        slope = np.abs(np.gradient(ln, axis=0))
        sigma = np.sqrt((slope * _SIGMA_LEVELS) ** 2 + _SIGMA_FLOOR ** 2)
        win = merge_window(z)
        well = (z >= _WELL8[0]) & (z <= _WELL8[1])
        clip, dark = CLIP_LEVEL, DARK_LEVEL
    else:
        y = np.maximum(z / 65535.0, 1e-9)[:, None]
        sigma = np.sqrt(_SIGMA_FLOOR ** 2 + _SHOT_AT_FULL ** 2 / y
                        + (_READ_AT_FULL / y) ** 2) * np.ones((1, table.shape[1]))
        win = _window16(z)
        well = (z >= _LIN_RAMP * 65535) & (z <= _LIN_HI * 65535)
        clip, dark = int(np.ceil(_LIN_CLIP * 65535)), int(_LIN_DARK * 65535)
    return ln, sigma, win, well, clip, dark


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
        thr = _GHOST_K * np.sqrt(sig ** 2 + sig[e] ** 2)
        near = np.abs(lnr - lnr[e]) <= thr
        pred = lnr[e] + ln_t[:, None, None]          # predicted ln exposure in every photo
        band = _GHOST_K * sig[e]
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
    thr = _GHOST_K * np.sqrt(sig ** 2 + ref_sig[None] ** 2)
    far = well & (np.abs(lnr - ref[None]) > thr)
    near = well & ~far
    return has[None] & (far.sum(axis=2) > near.sum(axis=2))


def proved_clipped(levels, times, table, bits=8, ok=None, below=None):
    """(E, n, C) bool: samples read below ``below`` (default: the merge's clip level) that a
    shorter exposure of the same pixel-channel proves at or above the clip point (the merge's
    test, see the module doc: Clipping).

    Parameters
    ----------
    levels : (E, n, C) int, E exposures sorted by ``times`` (shortest first), C channels.
    times : (E,) float, exposure times (any consistent unit).
    table : (L, C) inverse response, linear exposure per level (any scale: the test compares
        ratios); L = 256 for 8-bit, 65536 for 16-bit.
    ok : (E, n) bool, samples that count (default all).
    below : int or None; the response recovery asks about every unclipped level (255 for
        8-bit): JPEG reads clipped samples at 251..254 too, which the merge already treats as
        clipped.
    """
    levels = np.asarray(levels, np.int64)
    check_array("levels", levels, (None, None, None))
    table = np.asarray(table, np.float64)
    if ok is None:
        ok = np.ones(levels.shape[:2], bool)
    ln_t = np.log(np.asarray(times, np.float64))
    return _clipped_by_shorter(levels, ok, ln_t, _level_tables(table, bits), below)


def _clipped_by_shorter(z, ok, ln_t, tabs, below=None):
    """(E, n, 3) bool: samples read below the clip point that a shorter exposure of the same
    pixel-channel proves clipped (see the module doc: Clipping).

    z (E, n, 3) int levels; ok (E, n) bool, samples that count; ln_t (E,) ln relative
    exposure, sorted. A sample at level z bounds its exposure from below by
    ``ln f^-1(z) - K sigma(z)`` (the ghost test's noise model: JPEG's and the sensor's level
    error within K sigma); scaled to a longer exposure, a bound at or above the clip point
    means that photo was clipped there, whatever its level reads. Only samples at or above
    the well-exposed range give a bound: below it read noise dominates, and the model's read
    term is not every camera's."""
    ln, sigma, _, well_t, clip, _ = tabs
    c = np.arange(z.shape[-1])
    lit = np.maximum.accumulate(well_t)[z]                  # at or above the well range
    bound = np.where(ok[..., None] & lit,
                     ln[z, c] - _GHOST_K * sigma[z, c] - ln_t[:, None, None],
                     -np.inf)                               # ln radiance, (E, n, 3)
    shorter = np.maximum.accumulate(bound, axis=0)          # over exposures <= e
    shorter = np.concatenate([np.full_like(bound[:1], -np.inf), shorter[:-1]])
    below = clip if below is None else below
    return ok[..., None] & (z < below) & (shorter + ln_t[:, None, None] >= ln[clip, c])


def merge_photos(bracket, response=None, ghosts=True, response_method="debevec"):
    """Merge a photo bracket into radiance, ghosts left out per pixel.

    Parameters
    ----------
    bracket : PhotoBracket (from :func:`load_photos`).
    response : ``capture.response.InverseResponse`` or (256, 3) table for 8-bit photos;
        None: recovered from the bracket (``capture.response.recover_response``). Ignored for
        16-bit photos (linear).
    ghosts : leave out, per pixel, photos contradicting the consensus.

    Returns
    -------
    PhotoMerge

    Raises
    ------
    InputError
        From the response recovery (a bracket that cannot fix a curve), or naming a photo
        whose exposure contradicts its brightness (``capture.merge.consistent_frames``).
    """
    from ar_relight.capture.bracket import make_bracket
    from ar_relight.capture.merge import consistent_frames
    from ar_relight.capture.response import (
        AR_RESPONSE_BLUR,
        InverseResponse,
        recover_response,
    )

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
        consistent_frames(frames, times, table, bracket.files)  # refuses contradicting times
    else:
        table = np.repeat((np.arange(65536) / 65535.0)[:, None], 3, axis=1)
        notes.append("16-bit photos: linear response (a raw developer's linear output), "
                     "clip point at full scale")
    tabs = _level_tables(table, bracket.bits)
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
        hidden = _clipped_by_shorter(z, ok, ln_t, tabs)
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
