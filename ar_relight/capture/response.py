"""Camera response curves: recover the inverse response from brackets, store and reuse it.

Convention
----------
An inverse response is a (256, 3) float32 table ``f^-1(z)``: the linear exposure
``X = radiance * t`` that produces 8-bit level z, per RGB channel. A bracket fixes the curve
only up to a scale; we fix it at the clip point: ``X = 1`` is the exposure at which a pixel
starts to read 255, found as the boundary between clipped and unclipped samples of known
radiance. The table's last entry, ``f^-1(255) = 1``, is therefore the lower bound of any
clipped pixel. (A true sensor clips half a level above 254, so the scale of a camera whose
full well reads exactly 255 comes out within about 0.5 % of it.)

The recovered curve is trusted over :data:`WELL_EXPOSED` levels; below and above, the merge
gives little weight anyway.

Methods (``RESPONSE_METHODS``):

- ``debevec`` (default): Debevec & Malik's least-squares solve of
  ``g(Z) = ln E + ln t`` with a second-difference smoothness prior, on samples chosen from
  flat patches (so JPEG coding and sub-pixel motion do not enter) and stratified over the
  whole radiance range of all views together; clipped samples are kept out of the solve and
  used for the scale, and so are samples read below 255 that a shorter exposure proves
  clipped (the merge's test, ``capture.clipping.proved_clipped``: JPEG reads a clipped
  plateau's edge at 250-254).
- ``opencv-debevec``, ``opencv-robertson``: OpenCV's ``CalibrateDebevec`` and
  ``CalibrateRobertson`` fed the same samples, scaled by the same rule.
"""

import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ar_relight.capture.clipping import proved_clipped
from ar_relight.core.atomic import write_text
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.validate import check_int

log = logging.getLogger(__name__)

LEVELS = 256
#: 8-bit levels over which a recovered curve is trusted (and checked against truth).
WELL_EXPOSED = (16, 240)
# Samples come from patches whose levels vary by at most 3 levels + 6 % over 5x5 pixels in
# every exposure: JPEG q95, sensor noise and film grain stay within it, edges do not.
_FLAT_LEVELS = 3
_FLAT_RELATIVE = 0.06
_FLAT_SIZE = 5
# Smoothness weight of the solve. The usual 3-stop bracket has exposure ratios of ~8, and any
# perturbation of g periodic in ln X with period ln 8 fits the data equally well: only the
# prior removes it. 200 (per unit hat weight) holds that wiggle to ~2 % on the stand-in probe
# (measured at 100 / 200 / 400: max error 4.7 / 2.5 / 4.5 % over WELL_EXPOSED).
_SMOOTHNESS = 200.0
# Levels kept out of the solve: 255 is clipped (an inequality, not an equation), 0-1 are
# below the noise floor.
_SOLVE_RANGE = (2, 254)
# Widest gap between the pairs either side of the clip cut that their geometric middle
# bridges (at most 12 % from either); beyond, the curve's own top is nearer: extrapolated by
# the smoothness prior over a shoulder it has few samples of, it sits 1-4 % below the true
# clip point (measured on the probes benchmark's photos), where the middle of a 2x gap
# is up to 41 % off.
_CLIP_GAP = 1.25
# Refits after leaving out the samples a shorter exposure proves clipped (measured: the set
# stops changing after one or two).
_CLIP_PASSES = 3


@dataclass(frozen=True)
class InverseResponse:
    """A camera's inverse response.

    Attributes
    ----------
    table : (256, 3) float32, linear exposure per 8-bit level and RGB channel; strictly
        increasing, ``table[255] == 1`` (the clip point).
    method : str, how it was recovered.
    info : dict, provenance and fit statistics (written to the file's header).
    """

    table: np.ndarray
    method: str = "unknown"
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        t = np.asarray(self.table, np.float32)
        if t.shape != (LEVELS, 3):
            raise InputError("response", f"expected a (256, 3) table, got {t.shape}")
        if not np.all(np.isfinite(t)) or np.any(t < 0):
            raise InputError("response", "table must be finite and non-negative")
        if np.any(np.diff(t[1:], axis=0) <= 0):
            raise InputError("response", "table must increase strictly with the level")
        object.__setattr__(self, "table", t)


def _hat(z):
    z = np.asarray(z, np.float64)
    return np.minimum(z, 255.0 - z) + 1.0


def _flat_mask(frames):
    """(H, W, 3) bool: pixel-channels flat over a 5x5 patch in every exposure."""
    k = np.ones((_FLAT_SIZE, _FLAT_SIZE), np.uint8)
    ok = np.ones(frames.shape[1:], bool)
    for f in frames:
        hi = cv2.dilate(f, k).astype(np.int16)
        ok &= (hi - cv2.erode(f, k)) <= _FLAT_LEVELS + _FLAT_RELATIVE * hi
    return ok


def _blurred(frames, blur):
    """Box-filtered frames (E, H, W, 3) uint8, and (E, H, W, 3) bool: windows that mix
    clipped and unclipped pixels. Such a mean is neither: it reads below 255 at an exposure
    above the clip point (the clipped pixels count as 255, whatever their exposure), which
    put the scale 3-6 % off on a 360 photo of ict_grace."""
    k = np.ones((blur, blur), np.uint8)
    mixed = np.stack([(cv2.dilate(f, k) == LEVELS - 1) & (cv2.erode(f, k) < LEVELS - 1)
                      for f in frames])
    return np.stack([cv2.blur(f, (blur, blur)) for f in frames]), mixed


def response_samples(brackets, n=6000, seed=0, blur=1):
    """Samples for response recovery: per channel, (N_c, E) uint8 levels of flat pixels.

    Stratified in 64 bins of the summed levels over the bracket (monotonic in radiance), so
    the dark, middle and bright parts of the curve are all constrained however the scene's
    histogram is shaped.

    Parameters
    ----------
    brackets : list of Bracket, all with the same exposure times.
    blur : int, box-filter the frames ``blur`` x ``blur`` first (1: off; see
        :func:`recover_response`); a window that mixes clipped and unclipped pixels reads
        255 (out of the solve).

    Returns
    -------
    samples : list of three (N_c, E) uint8 arrays (R, G, B).
    times : (E,) float64 seconds.
    """
    z, mixed, times = _sample_levels(brackets, n, seed, blur)
    return [np.where(m, np.uint8(LEVELS - 1), s) for s, m in zip(z, mixed, strict=True)], times


def _sample_levels(brackets, n, seed, blur):
    """:func:`response_samples`' levels, and per channel (N_c, E) bool: the blurred window
    mixed clipped and unclipped pixels there (neither label holds)."""
    times = brackets[0].times
    for b in brackets[1:]:
        if b.times.shape != times.shape or not np.allclose(b.times, times, rtol=1e-6):
            raise InputError(b.files[0], f"exposure times {b.times.tolist()} differ from "
                                         f"{brackets[0].files[0]}'s {times.tolist()}; response "
                                         "recovery needs one bracket layout")
    if len(times) < 2 or np.unique(times).size < 2:
        raise InputError(brackets[0].files[0], "response recovery needs at least two "
                                               "different exposure times")
    rng = np.random.default_rng(seed)
    per_channel, per_mixed = [[], [], []], [[], [], []]
    for b in brackets:
        frames = b.frames
        mixed = np.zeros(frames.shape, bool)
        if blur > 1:
            frames, mixed = _blurred(frames, blur)
        flat = _flat_mask(frames)
        levels = frames.reshape(len(times), -1, 3)
        mixed = mixed.reshape(len(times), -1, 3)
        for c in range(3):
            per_channel[c].append(levels[:, flat[..., c].ravel(), c].T)
            per_mixed[c].append(mixed[:, flat[..., c].ravel(), c].T)
    out, out_mixed = [], []
    for c in range(3):
        z = np.concatenate(per_channel[c])
        if len(z) < 100:
            raise InputError(brackets[0].files[0], f"only {len(z)} flat pixels in channel "
                                                   f"{'RGB'[c]}; the views are too textured or "
                                                   "moved between exposures")
        key = z.astype(np.int32).sum(axis=1)
        bins = np.minimum(key * 64 // (key.max() + 1), 63)
        take = []
        per_bin = max(n // 64, 1)
        for b in np.unique(bins):
            cand = np.flatnonzero(bins == b)
            take.append(rng.choice(cand, min(cand.size, per_bin), replace=False))
        take = np.sort(np.concatenate(take))
        out.append(z[take])
        out_mixed.append(np.concatenate(per_mixed[c])[take])
    return out, out_mixed, times


def _constraining(z):
    """(N,) bool: samples with at least two levels inside the solve's range. A sample
    clipped (or black) in every exposure but one gives its own radiance one equation and the
    curve none; clipped in every exposure (a lamp, the sun), it would give its unknown no
    equation at all and make the system singular."""
    inside = (z >= _SOLVE_RANGE[0]) & (z <= _SOLVE_RANGE[1])
    return inside.sum(axis=1) >= 2


def _solve_debevec(z, times, smoothness):
    """ln f^-1 (256,) for one channel from samples (N, E) uint8 (up to an additive constant).
    Only samples that constrain the curve (:func:`_constraining`) enter the system."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    z = z[_constraining(z)]
    n, e = z.shape
    zi = z.ravel().astype(np.int64)
    ii = np.repeat(np.arange(n), e)
    ln_t = np.tile(np.log(times), n)
    use = (zi >= _SOLVE_RANGE[0]) & (zi <= _SOLVE_RANGE[1])
    zi, ii, ln_t = zi[use], ii[use], ln_t[use]
    w = _hat(zi)
    rows = np.arange(zi.size)
    data = sp.coo_matrix((np.r_[w, -w], (np.r_[rows, rows], np.r_[zi, LEVELS + ii])),
                         shape=(zi.size, LEVELS + n))
    k = np.arange(1, LEVELS - 1)
    ws = smoothness * _hat(k)
    r2 = np.arange(k.size)
    smooth = sp.coo_matrix((np.r_[ws, -2 * ws, ws], (np.r_[r2, r2, r2], np.r_[k - 1, k, k + 1])),
                           shape=(k.size, LEVELS + n))
    anchor = sp.coo_matrix(([1.0], ([0], [128])), shape=(1, LEVELS + n))
    a = sp.vstack([data, smooth, anchor]).tocsr()
    b = np.r_[w * ln_t, np.zeros(k.size), 0.0]
    # Normal equations: (256 + N) unknowns, sparse apart from the 256 x 256 curve block.
    return spsolve((a.T @ a).tocsc(), a.T @ b)[:LEVELS]


def _check_constraining(z, where):
    """Enough samples per channel must see two exposures inside the solve's range; the rest
    (clipped or black in every exposure but one) are logged and kept out of the solve."""
    for c, s in enumerate(z):
        ok = _constraining(s)
        if ok.sum() < 100:
            raise InputError(where, f"only {int(ok.sum())} flat samples in channel "
                                    f"{'RGB'[c]} are well exposed in two or more exposures; "
                                    "the bracket cannot fix a response (add exposures "
                                    "between its shortest and longest)")
        if not ok.all():
            log.info("response: channel %s: %d of %d samples are clipped or black in all but "
                     "at most one exposure and are kept out of the solve", "RGB"[c],
                     int((~ok).sum()), len(s))


def _opencv_tiles(samples):
    """Samples flat in all channels as E square RGB tiles (BGR for OpenCV), and the count."""
    n = min(len(s) for s in samples)
    side = int(np.sqrt(n))
    e = samples[0].shape[1]
    tiles = np.stack([s[:side * side] for s in samples], axis=-1)  # (side², E, 3)
    imgs = [np.ascontiguousarray(tiles[:, j, ::-1].reshape(side, side, 3)) for j in range(e)]
    return imgs, side * side


# OpenCV's Debevec solves its system densely (O((256 + N)^3)): 6000 samples take ~40 s.
_OPENCV_SAMPLES = 1024


def _opencv(samples, times, which):
    imgs, count = _opencv_tiles([s[np.linspace(0, len(s) - 1, _OPENCV_SAMPLES).astype(int)]
                                 for s in samples])
    # random=False on a square tile with samples == pixels visits every pixel once.
    cal = (cv2.createCalibrateDebevec(count, 10.0, False) if which == "debevec"
           else cv2.createCalibrateRobertson())
    crf = cal.process(imgs, np.asarray(times, np.float32)).reshape(LEVELS, 3)[:, ::-1]
    g = np.empty((3, LEVELS))
    levels = np.arange(LEVELS)
    for c in range(3):
        # Robertson leaves levels it never saw as NaN: interpolate those in ln f^-1.
        ok = np.isfinite(crf[:, c]) & (crf[:, c] > 0)
        g[c] = np.interp(levels, levels[ok], np.log(crf[ok, c].astype(np.float64)))
        if not ok.all():
            log.info("response (opencv-%s): channel %s: %d levels unobserved, interpolated",
                     which, "RGB"[c], int((~ok).sum()))
    return g


def _proved_clipped(g, z, times):
    """(N, E) bool: samples of one channel read below 255 that a shorter exposure proves
    clipped, by the merge's test (``capture.clipping.proved_clipped``) on the curve ``g`` in its
    own units (the test compares ratios). Only unclipped levels prove: a sample that reads
    255 in a shorter exposure and less in a longer one contradicts itself (a registration
    border, as Debevec's Memorial photos have, or motion) and proves nothing."""
    order = np.argsort(times, kind="stable")
    zs = z[:, order]
    out = np.empty(z.shape, bool)
    out[:, order] = proved_clipped(np.where(zs == LEVELS - 1, 0, zs).T[..., None],
                                   times[order], np.exp(g)[:, None],
                                   below=LEVELS - 1)[..., 0].T & (zs < LEVELS - 1)
    return out


def _fit_debevec(z, times, smoothness):
    """ln f^-1 (256,) for one channel, and the samples with those a shorter exposure proves
    clipped read as 255. A JPEG reads some clipped samples at 250-254 (ringing at the clip
    plateau's edge passes the flatness test); in the solve they pull the curve's top up, and
    in the scale they count as unclipped. Refitted until the proved set stops changing."""
    g = _solve_debevec(z, times, smoothness)
    marked = z
    for _ in range(_CLIP_PASSES):
        again = np.where(_proved_clipped(g, z, times), np.uint8(LEVELS - 1), z)
        if np.array_equal(again, marked):
            break
        marked = again
        g = _solve_debevec(marked, times, smoothness)
    return g, marked


def _clip_scale(g, z, times, unknown=None):
    """Exposure (in the curve's units) at which a pixel starts to read 255, for one channel.

    Each sample's radiance is merged from its unclipped levels; every (sample, exposure)
    pair is then a point X = E t labelled clipped or not, and the threshold is the X that
    misclassifies fewest pairs (``unknown``, (N, E) bool: pairs that carry no label, a
    blurred window mixing clipped and unclipped pixels). The data put it between the pairs
    either side of the cut, at their geometric middle; where they leave a wide gap (a scene
    with few flat clipped patches: one such sample in a channel left a gap of 16x), the
    curve says where in it: half a level above 254.
    """
    f = np.exp(g)
    use = (z >= _SOLVE_RANGE[0]) & (z <= _SOLVE_RANGE[1])
    w = _hat(z) * use
    e = (w * f[z] / times).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-30)
    known = w.sum(axis=1) > 0
    label = np.ones(z.shape, bool) if unknown is None else ~unknown
    x = (e[known, None] * times[None, :])[label[known]]
    clipped = (z[known] == 255)[label[known]]
    if not clipped.any():
        raise InputError("response", "no sample reaches 255 in any exposure: the clip point "
                                     "(the curve's scale) cannot be found; add a longer "
                                     "exposure")
    o = np.argsort(x)
    xs, cs = x[o], clipped[o]
    errors = np.r_[0, np.cumsum(cs)] + np.r_[np.cumsum((~cs)[::-1])[::-1], 0]
    i = int(np.argmin(errors))
    lo, hi = xs[max(i - 1, 0)], xs[min(i, xs.size - 1)]
    lo, hi = min(lo, hi), max(lo, hi)
    if hi <= _CLIP_GAP * lo:
        cut = np.sqrt(lo * hi)
    else:
        cut = np.clip(np.exp(g[LEVELS - 2] + (g[LEVELS - 2] - g[LEVELS - 3]) / 2), lo, hi)
    return float(cut), int(errors[i]), int(xs.size)


def _monotone(table):
    """Make each column strictly increasing from level 1 (rounding can leave flat steps)."""
    out = table.copy()
    fixed = 0
    for c in range(3):
        for z in range(2, LEVELS):
            floor = out[z - 1, c] * (1 + 1e-6)
            if out[z, c] < floor:
                out[z, c] = floor
                fixed += 1
    return out, fixed


def recover_response(brackets, method="debevec", samples=6000, smoothness=_SMOOTHNESS, seed=0,
                     blur=1):
    """Recover the inverse response of the camera that took ``brackets``.

    Parameters
    ----------
    brackets : list of Bracket
        Static views of one camera, all with the same exposure times.
    method : str
        One of :data:`RESPONSE_METHODS`.
    samples : int
        Samples per channel (stratified over radiance).
    blur : int
        Box-filter every frame ``blur`` x ``blur`` before sampling (1: off). For a static
        bracket of a noisy sensor (the AR camera's): a 5x5 mean cuts the noise 5x, so flat
        patches pass the flatness test, at a bias second order in noise / curvature.

    Returns
    -------
    InverseResponse
    """
    if method not in RESPONSE_METHODS:
        raise ParameterError("method", f"unknown method {method!r}; valid: "
                                       f"{', '.join(sorted(RESPONSE_METHODS))}")
    blur = check_int(blur, "blur", lo=1)
    z, mixed, times = _sample_levels(brackets, samples, seed, blur)
    z = [np.where(m, np.uint8(LEVELS - 1), s) for s, m in zip(z, mixed, strict=True)]
    _check_constraining(z, brackets[0].files[0])
    if method == "debevec":
        fits = [_fit_debevec(z[c], times, smoothness) for c in range(3)]
        g = np.stack([f[0] for f in fits])
        marked = [f[1] for f in fits]
    else:
        g = _opencv(z, times, method.removeprefix("opencv-"))
    if not np.all(np.isfinite(g)):
        raise InputError(brackets[0].files[0], f"response recovery ({method}) found no "
                                               "curve: its samples do not constrain one")
    if method != "debevec":
        marked = [np.where(_proved_clipped(g[c], z[c], times), np.uint8(LEVELS - 1), z[c])
                  for c in range(3)]
    table = np.empty((LEVELS, 3))
    info = {"method": method, "views": len(brackets), "exposures": len(times), "blur": blur,
            "samples": [len(s) for s in z], "seed": seed,
            "unconstraining_samples": [int((~_constraining(s)).sum()) for s in z],
            "proved_clipped_samples": [int((m != s).sum()) for m, s in zip(marked, z,
                                                                             strict=True)]}
    misfit = []
    for c in range(3):
        x_clip, wrong, pairs = _clip_scale(g[c], marked[c], times, mixed[c])
        table[:, c] = np.exp(g[c]) / x_clip
        misfit.append(wrong / pairs)
    table[0] = np.minimum(table[0], 0.0)  # level 0 is black (below the noise floor).
    # Below 255 a level cannot read at or above the clip point: cap the fit's top end there.
    cap = 1.0 - 1e-4 * (LEVELS - 1 - np.arange(LEVELS))[:, None]
    over = table[:LEVELS - 1] > cap[:LEVELS - 1]
    table[:LEVELS - 1] = np.minimum(table[:LEVELS - 1], cap[:LEVELS - 1])
    table, fixed = _monotone(table)
    fixed += int(over.sum())
    table[LEVELS - 1] = 1.0
    info["clip_misclassified_fraction"] = [round(m, 5) for m in misfit]
    info["monotonic_fixes"] = fixed
    if fixed:
        log.warning("response (%s): %d levels were not increasing and were raised", method,
                    fixed)
    log.info("response recovered (%s) from %d views x %d exposures, %s samples", method,
             len(brackets), len(times), info["samples"])
    return InverseResponse(table.astype(np.float32), method, info)


RESPONSE_METHODS = {
    "debevec": "Debevec-Malik least squares on stratified flat samples (default)",
    "opencv-debevec": "OpenCV CalibrateDebevec on the same samples",
    "opencv-robertson": "OpenCV CalibrateRobertson on the same samples",
}


def response_path(calibration_path):
    """Where a camera's response is stored: beside its calibration YAML, as
    ``NAME_response.csv`` for ``NAME.yml``."""
    calibration_path = Path(calibration_path)
    return calibration_path.with_name(calibration_path.stem + "_response.csv")


def write_response(path, response):
    """Write an inverse response as CSV ``z,r,g,b`` with ``#`` header lines (atomic)."""
    lines = ["# ar-relight inverse camera response: linear exposure per 8-bit level",
             "# scale: 1 = the exposure at which a pixel starts to read 255 (clip point)",
             f"# method: {response.method}"]
    lines += [f"# {k}: {v}" for k, v in response.info.items() if k != "method"]
    lines.append("z,r,g,b")
    lines += [f"{z},{r:.9g},{g:.9g},{b:.9g}" for z, (r, g, b) in enumerate(response.table)]
    write_text(path, "\n".join(lines) + "\n")


def read_response(path):
    """Read a response CSV (ours, or any ``z,r,g,b`` table of 256 rows)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "response file not found")
    method, info, rows = "unknown", {}, []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.lower().startswith("z,"):
            continue
        if line.startswith("#"):
            key, _, value = line[1:].partition(":")
            if key.strip() == "method":
                method = value.strip()
            elif value:
                info[key.strip()] = value.strip()
            continue
        try:
            rows.append([float(v) for v in line.split(",")])
        except ValueError:
            raise InputError(path, f"line {n}: expected numbers z,r,g,b, got {line!r}") from None
    table = np.asarray(rows)
    if table.shape != (LEVELS, 4) or not np.array_equal(table[:, 0], np.arange(LEVELS)):
        raise InputError(path, f"expected 256 rows z,r,g,b for z = 0..255, got shape "
                               f"{table.shape}")
    try:
        return InverseResponse(table[:, 1:], method, info)
    except InputError as e:
        raise InputError(path, e.problem) from None


def srgb_response():
    """The sRGB decoding curve (IEC 61966-2-1) as an inverse response: the assumption for a
    camera whose response was never measured."""
    v = np.arange(LEVELS, dtype=np.float64) / 255.0
    lin = np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)
    lin[0] = 1e-6  # strictly increasing from level 0
    return InverseResponse(np.repeat(lin[:, None], 3, axis=1).astype(np.float32), "srgb",
                           {"assumed": "sRGB decoding curve"})


def calibrated_response(calibration, camera, consequence):
    """A camera's inverse response and where it came from, by the one rule every camera without
    a recording follows: ``NAME_response.csv`` beside its calibration ``NAME.yml`` when there is
    one, else the sRGB curve, assumed and logged as a warning.

    ``calibration``: the calibration file's path, or None (none given). ``camera``: its name in
    the log ("AR camera", "probe camera"); ``consequence``: what the assumption costs, said in
    the warning. Returns (InverseResponse, source description).
    """
    if calibration is not None:
        path = response_path(Path(calibration))
        if path.is_file():
            return read_response(path), str(path)
        where = f"assumed sRGB (no measured response at {path})"
    else:
        where = f"assumed sRGB (no {camera} calibration given)"
    log.warning("%s response: %s; %s (ar-relight calibrate-response measures it)", camera,
                where, consequence)
    return srgb_response(), where


# The AR camera's static bracket is one noisy view (no motion between exposures): see blur.
AR_RESPONSE_BLUR = 5


def probe_camera_response(recording, brackets=None, recover=False, method="debevec",
                          store=True):
    """The probe camera's inverse response: read from beside its calibration, or recovered
    from ``brackets`` (default: the recording's first probe sequence, decoded here) and then
    stored there (unless not ``store``).

    Returns (InverseResponse, source description).
    """
    path = response_path(recording.probe_calibration)
    if path.is_file() and not recover:
        return read_response(path), str(path)
    label = "the given brackets"
    if brackets is None:
        from ar_relight.capture.bracket import load_sequence

        if not recording.probe_sequences:
            raise InputError(recording.manifest_path,
                             f"no probe sequences, and no stored probe response at {path}")
        seq = recording.probe_sequences[0]
        brackets, label = load_sequence(seq), seq.id
    response = recover_response(brackets, method)
    if not store:
        return response, f"recovered from {label} ({method})"
    write_response(path, response)
    log.info("probe response recovered from %s and stored in %s", label, path)
    return response, f"recovered from {label} ({method}), stored in {path}"


def ar_camera_response(recording, recover=False, method="debevec", store=True):
    """The AR camera's inverse response: read from beside its calibration, or recovered from
    the recording's ``response_sequences`` bracket of camera ``ar`` (then stored there, unless
    not ``store``).

    Returns (InverseResponse, source description).
    """
    from ar_relight.capture.bracket import make_bracket
    from ar_relight.core.imageio import read_image8

    path = response_path(recording.ar_calibration)
    if path.is_file() and not recover:
        return read_response(path), str(path)
    frames = recording.response_sequences.get("ar")
    if not frames:
        raise InputError(recording.manifest_path,
                         f"no response_sequences entry for camera 'ar', and no stored response "
                         f"at {path}: the AR camera's radiometry is unknown")
    bracket = make_bracket([read_image8(f.file) for f in frames], [f.exposure_s for f in frames],
                           [f.file for f in frames])
    response = recover_response([bracket], method, blur=AR_RESPONSE_BLUR)
    if not store:
        return response, f"recovered from {len(frames)} exposures ({method})"
    write_response(path, response)
    return response, f"recovered from {len(frames)} exposures ({method}), stored in {path}"
