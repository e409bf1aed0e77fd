"""A chrome ball photographed from a distance: its optics and finding it in the photo.

Convention
----------
Ball-centred camera frame (OpenCV: x right, y down, z forward): the camera at the origin, the
ball's centre on the axis at distance D, radius 1; pixel offsets (dx, dy) are taken from the
ball outline's centre in the photo, so a ball near the image centre is modelled as if exactly
on the axis (its outline, a slight ellipse off the axis, is taken as the circle found). With a
focal length of f pixels, the tangent rays make the angle alpha with the axis, tan alpha =
R / f for an outline of R pixels, so D = 1 / sin(alpha). ``f = None`` is the orthographic
limit (D infinite: every ray along +z).

Reflection r = d - 2 (d.n) n of the incident ray d at the surface normal n; the chrome's
reflectance is Schlick's F0 + (1 - F0)(1 - cos i)^5, cos i = -d.n.
"""

import numpy as np

from ar_relight.core.equirect import REC709_LUMINANCE
from ar_relight.core.errors import InputError

#: Fixed-point steps of :func:`pixel_of_direction` (perspective): each shrinks the error by
#: about sin(alpha) / 2 (< 0.2 for any ball that fills less than a 45 deg view).
_INVERSE_STEPS = 8
# cos of the largest angle between r and the reflection at the point found (1e-3 rad) for
# the point to count as reflecting r.
_CONSISTENT = np.cos(1e-3)


def distance(radius_px, focal_px):
    """Camera distance in ball radii (inf for the orthographic limit ``focal_px=None``)."""
    if focal_px is None:
        return np.inf
    return 1.0 / np.sin(np.arctan(radius_px / focal_px))


def reflect_pixels(dx, dy, radius_px, focal_px):
    """Forward model: pixel offsets from the outline's centre → reflected directions.

    Parameters
    ----------
    dx, dy : (...) float, offsets in pixels (x right, y down).
    radius_px : the outline's radius R in pixels.
    focal_px : focal length in pixels, or None (orthographic).

    Returns
    -------
    r : (..., 3) float64 unit reflected directions, ball camera frame; NaN off the ball.
    rho : (...) float64, the offset's radius / R (1 at the outline).
    cos_i : (...) float64, cosine of incidence (NaN off the ball).
    """
    dx, dy = np.broadcast_arrays(np.asarray(dx, np.float64), np.asarray(dy, np.float64))
    rho = np.hypot(dx, dy) / radius_px
    if focal_px is None:
        nz = -np.sqrt(np.clip(1 - rho * rho, 0, None))
        n = np.stack([dx / radius_px, dy / radius_px, nz], axis=-1)
        d = np.broadcast_to([0.0, 0.0, 1.0], n.shape)
        on = rho <= 1
    else:
        dist = distance(radius_px, focal_px)
        d = np.stack([dx / focal_px, dy / focal_px, np.ones_like(dx)], axis=-1)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        b = dist * d[..., 2]
        disc = b * b - (dist * dist - 1)
        on = disc >= 0
        t = b - np.sqrt(np.clip(disc, 0, None))
        n = t[..., None] * d - np.array([0.0, 0.0, dist])
    cos_i = -np.sum(d * n, axis=-1)
    r = d + 2 * cos_i[..., None] * n
    r /= np.linalg.norm(r, axis=-1, keepdims=True)
    r[~on] = np.nan
    return r, rho, np.where(on, cos_i, np.nan)


def pixel_of_direction(r, radius_px, focal_px):
    """Inverse model: reflected directions → pixel offsets from the outline's centre.

    The normal that reflects the incident ray d into r is along r - d; d depends on where the
    ray meets the ball, so (perspective) the point is found by fixed-point steps from the
    orthographic answer.

    Parameters
    ----------
    r : (n, 3) float unit directions, ball camera frame.

    Returns
    -------
    dx, dy : (n,) float64 offsets in pixels; rho : (n,) the offset / R; cos_i : (n,) cosine
    of incidence; -1 where no visible point reflects r (directions within alpha of straight
    behind the ball, which it hides), found by reflecting the answer back.
    """
    r = np.asarray(r, np.float64)
    d = np.broadcast_to([0.0, 0.0, 1.0], r.shape).copy()
    n = _normalise(r - d)
    if focal_px is not None:
        dist = distance(radius_px, focal_px)
        centre = np.array([0.0, 0.0, dist])
        for _ in range(_INVERSE_STEPS):
            p = centre + n
            d = _normalise(p)
            n = _normalise(r - d)
        p = centre + n
        dx, dy = focal_px * p[:, 0] / p[:, 2], focal_px * p[:, 1] / p[:, 2]
    else:
        dx, dy = radius_px * n[:, 0], radius_px * n[:, 1]
    cos_i = -np.sum(d * n, axis=1)
    # Directions within alpha of straight behind the ball reflect from no visible point (the
    # ball hides them): there the steps settle on a point that reflects elsewhere.
    back, _, _ = reflect_pixels(dx, dy, radius_px, focal_px)
    cos_i[~(np.sum(back * r, axis=1) > _CONSISTENT)] = -1.0
    return dx, dy, np.hypot(dx, dy) / radius_px, cos_i


def _normalise(v):
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(norm > 0, norm, 1.0)


def schlick(cos_i, f0):
    """Chrome reflectance at incidence cosine ``cos_i``: F0 + (1 - F0)(1 - cos i)^5."""
    return f0 + (1 - f0) * (1 - np.clip(cos_i, 0.0, 1.0)) ** 5


def find_ball(radiance, where):
    """The ball's outline in a photo: (cx, cy, r) in pixels (centres at integers).

    A chrome ball shows the whole room compressed into a disc, so its outline is a circle of
    edges against whatever is behind it. Candidates come from OpenCV's HoughCircles on the
    log-luminance image (:func:`_candidates`: both gradient methods, radii a tenth to half
    the image's smaller side); each is brought to the outline (:func:`_polish`: the
    outermost strong step, :func:`_refine`, then :func:`_onset_fit`: where the ball first
    departs from its background, started at three radii since the step lies up to 3 px
    inside the rim, chrome reflecting nearly all of what lies just behind the ball there)
    and scored by the share of its rim along which that onset is clean and on the circle
    (:func:`_rim_score`); the best one is the outline, none when the best scores under
    :data:`MIN_RIM_SCORE`.

    Accuracy (physical renders, radius 60..200 px, lens 30..55 deg, off centre): on 40 of
    room, ict_grace, ict_pisa, studio_small_03, 38 found, radius within 0.3 px (median
    0.07), centre within 0.6 px (median 0.12), 2 refused (studio R60: its background
    changes at the scale of the onset profiles); on 38 others (three further maps, other
    radii, lenses and positions) all found, radius within 0.4 px, centre within 0.75 px; no
    ball reported on 14 photos without one (pinhole and 360 photos of seven maps). Small
    balls stay fragile: a 60 px ball turned through 18 yaws came out 1.2..1.6 px off on 2
    of 18 (ict_pisa) and on one yaw of ict_grace; give ``circle`` for those.

    Raises
    ------
    InputError
        ``where: no ball found in the photo ...``, one line.
    """
    import cv2

    img = _log_luminance_8bit(radiance)
    h, w = img.shape
    blur = cv2.GaussianBlur(img, (0, 0), 1.0)
    y = _luminance(radiance)
    best, best_score, starts = None, 0.0, []
    for cand in _candidates(blur):
        # Candidates within 2 % (+1 px) of one already tried end where it did.
        if any(max(np.hypot(cand[0] - t[0], cand[1] - t[1]), abs(cand[2] - t[2]))
               < 0.02 * cand[2] + 1.0 for t in starts):
            continue
        starts.append(cand)
        circle, score = _polish(blur, y, cand)
        if score > best_score:
            best, best_score = circle, score
        if best_score >= SURE_RIM_SCORE:
            break
    if best is None or best_score < MIN_RIM_SCORE:
        seen = "no circle" if best is None else (
            f"best circle at ({best[0]:.0f}, {best[1]:.0f}) r {best[2]:.0f} px has a clean "
            f"rim on only {best_score:.0%} of its outline")
        raise InputError(where, f"no ball found in the photo ({w}x{h}: {seen}); give its "
                                "outline as circle CX,CY,R")
    return best


#: Least :func:`_rim_score` of an outline. Measured: 0.46..1.0 (median 0.8) on 76 true
#: outlines of 7 maps; at most 0.26 for the best circle on 14 photos without a ball.
MIN_RIM_SCORE = 0.35
#: A candidate scoring this ends the search (well above any circle found without a ball).
SURE_RIM_SCORE = 0.6
#: HoughCircles runs on the photo shrunk to this smaller side (px) at most: its time grows
#: with the edge pixels times the radii; a candidate 2.5x too coarse is still within
#: :func:`_refine`'s reach (6 % of r).
_HOUGH_SIDE = 160
#: Candidates taken from each Hough method (strongest first).
_HOUGH_TAKE = 8
#: Radius offsets (px) the onset fit starts from: the strong step :func:`_refine` finds lies
#: 0..3 px inside the rim, and the onset fit reaches ~1.5 px.
_POLISH_STARTS = (0.0, 1.5, 3.0)


def _candidates(blur):
    """Circles (cx, cy, r) in pixels of ``blur`` (H, W) uint8, likeliest first: the
    gradient-alternative method (which scores how closely the edges follow a circle) and
    the classic gradient method (accumulator votes; its strongest is most often within a
    pixel or two where the other is several off), interleaved."""
    import cv2

    scale = min(1.0, _HOUGH_SIDE / min(blur.shape))
    small = blur if scale == 1.0 else cv2.resize(blur, None, fx=scale, fy=scale,
                                                 interpolation=cv2.INTER_AREA)
    side = min(small.shape)
    lo, hi = max(4, side // 10), side // 2 + 2
    found = []
    for method, dp, min_dist, param2 in ((cv2.HOUGH_GRADIENT_ALT, 1.5, side / 4, 0.6),
                                         (cv2.HOUGH_GRADIENT, 1.0, side / 20, 20)):
        got = cv2.HoughCircles(small, method, dp=dp, minDist=min_dist, param1=60,
                               param2=param2, minRadius=lo, maxRadius=hi)
        if got is not None:
            found.append(got[0][:_HOUGH_TAKE])
    out = []
    for k in range(max((len(f) for f in found), default=0)):
        for f in found:
            if k < len(f):
                x, y, r = (float(v) for v in f[k])
                out.append(((x + 0.5) / scale - 0.5, (y + 0.5) / scale - 0.5, r / scale))
    return out


def _polish(blur, y, cand):
    """A candidate brought to the outline: ((cx, cy, r), rim score). The outermost strong
    step (:func:`_refine`, on the 8-bit log image ``blur``), then the onset fit on the
    linear luminance ``y`` from each of :data:`_POLISH_STARTS`; the best-scoring result.
    The onset fit measures its profiles from R - 4 to R + 6 px about the last circle: once
    within a pixel, a round moves it by its own error and the next by a small fraction of
    that; it stops when the move is under 0.02 px (a fifth of the spread of the edge
    estimate across scenes) or after 6 rounds."""
    cx, cy, r = _refine(blur, *cand)
    best, best_score = None, -1.0
    for dr in _POLISH_STARTS:
        circle = (cx, cy, r + dr)
        for _ in range(6):
            new = _onset_fit(y, *circle)
            moved = max(abs(new[2] - circle[2]), np.hypot(new[0] - circle[0], new[1] - circle[1]))
            circle = new
            if moved < 0.02:
                break
        score = _rim_score(y, *circle)
        if score > best_score:
            best, best_score = circle, score
        if best_score >= SURE_RIM_SCORE:
            break
    return best, best_score


#: Radial profile offsets about the current outline (px) sampled by :func:`_onset_fit`.
_ONSET_STEPS = np.arange(-4.0, 6.001, 0.1)
#: Where the profile's departure from the background first shows, outside the true outline
#: (px): the pixel footprint and bilinear sampling spread the departure about 0.7 px out,
#: the outermost sliver (which reflects what lies just behind the ball) hides about 0.3 px
#: of it. Measured on 40 physical renders (4 rooms, radius 60..200 px, off centre):
#: mean 0.46 px, spread 0.09 px (sd) across renders.
_ONSET_OFFSET = 0.46


def _onset_fit(y, cx, cy, r, samples=720):
    """Sub-pixel outline from where the ball starts to differ from its background.

    Along each ray, in log-luminance, the background just outside (1.5..4 px out) is a
    straight line (the room seen directly: smooth at this scale); extrapolated inwards it
    says what the pixels would record without the ball. The departure from it rises from
    the rim inwards (chrome reflects the room compressed ever more towards the rim), so
    its outermost onset marks the outline: the mean of where the departure first reaches a
    tenth of its level 1.5..2.5 px inside and where it first reaches 0.02 (2 %) — the first
    tracks the contrast, the second the Fresnel darkening; their errors across scenes
    partly cancel — less :data:`_ONSET_OFFSET` (:func:`_onset_edges`). A Huber-weighted
    circle fit (scale 0.3 px) takes the rays with an edge. Keeps (cx, cy, r) when fewer
    than a quarter of the rays have an edge or the fit moves more than 3 px (the profiles
    reach 4 px in)."""
    c, s, edge = _onset_edges(y, cx, cy, r, samples, _ONSET_STEPS[-1])
    good = np.isfinite(edge)
    if good.sum() < samples // 4:
        return float(cx), float(cy), float(r)
    rad = r + edge[good]
    fit = _fit_circle_huber(cx + rad * c[good], cy + rad * s[good], 0.3)
    if fit is None or abs(fit[2] - r) > 3 or np.hypot(fit[0] - cx, fit[1] - cy) > 3:
        return float(cx), float(cy), float(r)
    return fit


def _onset_edges(y, cx, cy, r, samples, reach):
    """Per ray, the onset edge's offset from the circle (px; :func:`_onset_fit`), searched
    out to ``reach`` px: (cos, sin, edge), each (samples,) float64, edge NaN where the
    ray has none — its background is not a line (an edge in the room, residual over 3 %),
    the ball hardly differs from it (under 10 %), the profile leaves the photo (clamped
    samples would look like a flat background) or the departure reaches its level only
    at ``reach``."""
    ds = _ONSET_STEPS
    a = np.linspace(0, 2 * np.pi, samples, endpoint=False)
    c, s = np.cos(a), np.sin(a)
    rr = r + ds[:, None]
    x, yy = cx + rr * c, cy + rr * s
    h, w = y.shape
    inside = ((x >= 0) & (x <= w - 1) & (yy >= 0) & (yy <= h - 1)).all(axis=0)
    prof = _sample(y, x.ravel(), yy.ravel()).reshape(ds.size, samples)
    lp = np.log(np.maximum(prof, 1e-12))
    out = (ds >= 1.5) & (ds <= 4.0)
    design = np.stack([ds, np.ones_like(ds)], axis=1)
    coef, *_ = np.linalg.lstsq(design[out], lp[out], rcond=None)
    dev = np.abs(lp - design @ coef)
    resid = dev[out].max(axis=0)
    inner = dev[(ds >= -2.5) & (ds <= -1.5)].mean(axis=0)
    ok = (inner > 0.1) & (resid < 0.03) & (prof.min(axis=0) > 0) & inside
    edge = np.full(samples, np.nan)
    if ok.any():
        near = ds <= reach + 1e-9
        d, ds_near = dev[near][:, ok], ds[near]
        edge[ok] = 0.5 * (_outermost(d / inner[ok], 0.1, ds_near)
                          + _outermost(d, 0.02, ds_near)) - _ONSET_OFFSET
    return c, s, edge


def _rim_score(y, cx, cy, r, samples=720):
    """Share of rays along which the circle is a chrome ball's rim: a clean onset edge
    (:func:`_onset_edges`, searched out to :data:`_RIM_REACH`) within :data:`_RIM_TOLERANCE`
    of the circle. Sharply peaked: a circle 2 px too small has the rim in its background
    window, one 2 px too large sees no ball inside; a circle in a smooth room has onsets
    scattered over the profile."""
    _, _, edge = _onset_edges(y, cx, cy, r, samples, _RIM_REACH)
    return float(np.mean(np.abs(np.nan_to_num(edge, nan=np.inf)) < _RIM_TOLERANCE))


#: How far out (px) :func:`_rim_score` looks for the onset (where the background fit begins)
#: and how close (px) to the circle it must lie: 5x the 0.1 px spread of the edge estimate.
_RIM_REACH = 1.5
_RIM_TOLERANCE = 0.5


def _outermost(v, level, ds):
    """Per column of ``v`` (steps, rays), the outermost offset where v reaches ``level``,
    interpolated between steps; NaN where it never does (or only at the last step)."""
    n = v.shape[0]
    above = v >= level
    k = n - 1 - np.argmax(above[::-1], axis=0)
    has = above.any(axis=0) & (k < n - 1)
    k = np.minimum(k, n - 2)
    cols = np.arange(v.shape[1])
    v0, v1 = v[k, cols], v[k + 1, cols]
    t = np.clip((v0 - level) / np.where(v0 != v1, v0 - v1, 1.0), 0.0, 1.0)
    return np.where(has, ds[k] + t * (ds[1] - ds[0]), np.nan)


def _fit_circle_huber(px, py, scale, rounds=8):
    """Circle through points, robust: Kasa fits reweighted by Huber weights of the radial
    residuals (``scale`` px), ``rounds`` times; None with under 20 points."""
    fit = _fit_circle(px, py)
    if fit is None:
        return None
    m = np.stack([px, py, np.ones_like(px)], axis=1)
    rhs = -(px * px + py * py)
    for _ in range(rounds):
        res = np.abs(np.hypot(px - fit[0], py - fit[1]) - fit[2])
        w = np.sqrt(np.minimum(1.0, scale / np.maximum(res, 1e-12)))
        sol, *_ = np.linalg.lstsq(m * w[:, None], rhs * w, rcond=None)
        ccx, ccy = -sol[0] / 2, -sol[1] / 2
        fit = (float(ccx), float(ccy), float(np.sqrt(max(ccx * ccx + ccy * ccy - sol[2], 0.0))))
    return fit


def _luminance(radiance):
    a = np.asarray(radiance, np.float64)
    y = a @ REC709_LUMINANCE if a.ndim == 3 else a
    return np.where(np.isfinite(y), y, 0.0)


def _log_luminance_8bit(radiance):
    """Luminance of a radiance image (H, W, 3) or (H, W), log-scaled to 0..255 uint8 over
    its 1st..99.9th percentiles (a ball's edge is a contrast, not a level)."""
    y = _luminance(radiance)
    pos = y[y > 0]
    if pos.size == 0:
        return np.zeros(y.shape, np.uint8)
    lo, hi = np.percentile(pos, [1, 99.9])
    lo = max(lo, hi * 1e-6)
    t = (np.log(np.clip(y, lo, hi)) - np.log(lo)) / max(np.log(hi / lo), 1e-9)
    return np.round(255 * t).astype(np.uint8)


def _sample(img, x, y):
    """Bilinear samples of a 2-D image at float positions, clamped to the image."""
    h, w = img.shape
    x = np.clip(x, 0, w - 1.001)
    y = np.clip(y, 0, h - 1.001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    im = np.asarray(img, np.float64)
    return ((im[y0, x0] * (1 - fx) + im[y0, x0 + 1] * fx) * (1 - fy)
            + (im[y0 + 1, x0] * (1 - fx) + im[y0 + 1, x0 + 1] * fx) * fy)


def _refine(img, cx, cy, r, samples=360):
    """Sub-pixel outline: along each of ``samples`` rays from the centre, the radius of the
    outermost strong radial step near r; a least-squares circle through those points with the ones
    more than 1.5 px off dropped and fitted again; three rounds on narrowing windows (6, 3,
    2 % of r). Keeps the circle found when the fit wanders (more than 10 % of r)."""
    a = np.linspace(0, 2 * np.pi, samples, endpoint=False)
    c0 = (float(cx), float(cy), float(r))
    for span in (0.06, 0.03, 0.02):
        radii = r + np.linspace(-span, span, 41)[:, None] * r
        x = cx + radii * np.cos(a)
        y = cy + radii * np.sin(a)
        prof = _sample(img, x.ravel(), y.ravel()).reshape(x.shape)
        step = np.abs(prof[2:] - prof[:-2])
        # The outermost strong step: outside the ball the room is seen directly (smooth at
        # this scale), inside it compressed (edges of its own close to the rim).
        strong = step > 0.4 * step.max(axis=0)
        k = step.shape[0] - 1 - np.argmax(strong[::-1], axis=0)
        cols = np.arange(samples)
        for _ in range(step.shape[0]):  # inwards to that step's peak
            up = (k > 0) & (step[np.maximum(k - 1, 0), cols] >= step[k, cols])
            if not up.any():
                break
            k = k - up
        rr = radii[k + 1, 0]
        px, py = cx + rr * np.cos(a), cy + rr * np.sin(a)
        fit = _fit_circle(px, py)
        if fit is None:
            return c0
        res = np.abs(np.hypot(px - fit[0], py - fit[1]) - fit[2])
        fit = _fit_circle(px[res < 1.5], py[res < 1.5]) or fit
        if abs(fit[2] - c0[2]) > 0.1 * c0[2] or np.hypot(fit[0] - c0[0], fit[1] - c0[1]) > (
                0.1 * c0[2]):
            return c0
        cx, cy, r = fit
    return float(cx), float(cy), float(r)


def _fit_circle(px, py):
    """Least-squares (Kasa) circle through points: (cx, cy, r), or None with under 20."""
    if px.size < 20:
        return None
    m = np.stack([px, py, np.ones_like(px)], axis=1)
    sol, *_ = np.linalg.lstsq(m, -(px * px + py * py), rcond=None)
    ccx, ccy = -sol[0] / 2, -sol[1] / 2
    return float(ccx), float(ccy), float(np.sqrt(max(ccx * ccx + ccy * ccy - sol[2], 0.0)))
