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
    strong edges against whatever is behind it (dark or busy). The log-luminance image is
    searched with OpenCV's HoughCircles (gradient-alternative method, which scores how closely
    the edges follow a circle) for circles between a tenth and half the image's smaller side;
    the largest along whose outline edges run most of the way (:func:`_edge_support`) is
    refined to a fraction of a pixel (:func:`_refine`, :func:`_half_crossing`, then
    :func:`_onset_fit`: where the ball first departs from its background, which the
    half-level crossing alone puts 0.3..0.8 px too far in, chrome reflecting nearly all of
    what lies just behind the ball at its rim).

    Accuracy: on 40 physical renders (room, ict_grace, ict_pisa, studio_small_03; radius
    60..200 px, off centre) whose coarse circle is found within ~1 px: radius within 0.2 px
    (median 0.07), centre within 0.3 px (median 0.1). A coarse circle 2 px or more off (8 of
    40, busy or plain backgrounds) or none (4 of 40) is not mended: give ``circle``.

    Raises
    ------
    InputError
        ``where: no ball found in the photo ...``, one line.
    """
    import cv2

    img = _log_luminance_8bit(radiance)
    h, w = img.shape
    side = min(h, w)
    blur = cv2.GaussianBlur(img, (0, 0), 1.0)
    found = cv2.HoughCircles(blur, cv2.HOUGH_GRADIENT_ALT, dp=1.5, minDist=side / 4,
                             param1=60, param2=0.6, minRadius=max(4, side // 10),
                             maxRadius=side // 2 + 2)
    best, best_support = None, 0.0
    if found is not None:
        # The outline is the largest well-supported circle: the room reflected inside the
        # ball holds smaller round shapes of its own.
        for cx, cy, r in sorted(found[0], key=lambda c: -c[2]):
            circle = _refine(blur, cx, cy, r)
            support = _edge_support(blur, *circle)
            if support >= MIN_EDGE_SUPPORT:
                best, best_support = circle, support
                break
            if support > best_support:
                best, best_support = circle, support
    if best is None or best_support < MIN_EDGE_SUPPORT:
        seen = "no circle" if best is None else (
            f"best circle at ({best[0]:.0f}, {best[1]:.0f}) r {best[2]:.0f} px has edges on "
            f"only {best_support:.0%} of its outline")
        raise InputError(where, f"no ball found in the photo ({w}x{h}: {seen}); give its "
                                "outline as circle CX,CY,R")
    circle = best
    y = _luminance(radiance)
    for _ in range(3):  # each crossing is measured 1 px either side of the last circle
        circle = _half_crossing(y, *circle)
    # The onset fit measures its profiles from R - 4 to R + 6 px about the last circle: once
    # the circle is within a pixel, a round moves it by its own error and the next by a
    # small fraction of that; stop when the move is under 0.02 px (a fifth of the spread of
    # the edge estimate across scenes) or after 6 rounds (a coarse circle 3 px off).
    for _ in range(6):
        new = _onset_fit(y, *circle)
        moved = max(abs(new[2] - circle[2]), np.hypot(new[0] - circle[0], new[1] - circle[1]))
        circle = new
        if moved < 0.02:
            break
    return circle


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
    partly cancel — less :data:`_ONSET_OFFSET`. Rays whose background is not a line (an
    edge in the room, residual over 3 %) or whose ball hardly differs from the background
    (under 10 %) are skipped; a Huber-weighted circle fit (scale 0.3 px) takes the rest.
    Keeps (cx, cy, r) when fewer than a quarter of the rays have an edge or the fit moves
    more than 3 px (the profiles reach 4 px in)."""
    ds = _ONSET_STEPS
    a = np.linspace(0, 2 * np.pi, samples, endpoint=False)
    c, s = np.cos(a), np.sin(a)
    rr = r + ds[:, None]
    prof = _sample(y, (cx + rr * c).ravel(), (cy + rr * s).ravel()).reshape(ds.size, samples)
    lp = np.log(np.maximum(prof, 1e-12))
    out = (ds >= 1.5) & (ds <= 4.0)
    design = np.stack([ds, np.ones_like(ds)], axis=1)
    coef, *_ = np.linalg.lstsq(design[out], lp[out], rcond=None)
    dev = np.abs(lp - design @ coef)
    resid = dev[out].max(axis=0)
    inner = dev[(ds >= -2.5) & (ds <= -1.5)].mean(axis=0)
    ok = (inner > 0.1) & (resid < 0.03) & (prof.min(axis=0) > 0)
    if ok.sum() < samples // 4:
        return float(cx), float(cy), float(r)
    dev, inner = dev[:, ok], inner[ok]
    edge = 0.5 * (_outermost(dev / inner, 0.1, ds) + _outermost(dev, 0.02, ds)) - _ONSET_OFFSET
    good = np.isfinite(edge)
    if good.sum() < samples // 4:
        return float(cx), float(cy), float(r)
    rad = r + edge[good]
    px, py = cx + rad * c[ok][good], cy + rad * s[ok][good]
    fit = _fit_circle_huber(px, py, 0.3)
    if fit is None or abs(fit[2] - r) > 3 or np.hypot(fit[0] - cx, fit[1] - cy) > 3:
        return float(cx), float(cy), float(r)
    return fit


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


#: Share of the outline along which a found circle must have a strong edge.
MIN_EDGE_SUPPORT = 0.6


def _luminance(radiance):
    a = np.asarray(radiance, np.float64)
    y = a @ REC709_LUMINANCE if a.ndim == 3 else a
    return np.where(np.isfinite(y), y, 0.0)


def _half_crossing(y, cx, cy, r, samples=720):
    """The outline to a fraction of a pixel: a pixel on the outline records the ball over
    the share of its area inside, so in *linear* luminance the outline is where the profile
    crosses the mean of the levels just inside and just outside (1 px away). Rays with
    too little contrast there (under 15 %) are skipped; the crossings nearest to r get a
    least-squares circle, 1 px outliers dropped. Keeps (cx, cy, r) when too few rays
    have an edge or the fit moves more than 2 px."""
    a = np.linspace(0, 2 * np.pi, samples, endpoint=False)
    radii = r + np.arange(-2.0, 2.001, 0.05)[:, None]
    prof = _sample(y, (cx + radii * np.cos(a)).ravel(),
                   (cy + radii * np.sin(a)).ravel()).reshape(radii.shape[0], samples)
    inner = _sample(y, cx + (r - 1.0) * np.cos(a), cy + (r - 1.0) * np.sin(a))
    outer = _sample(y, cx + (r + 1.0) * np.cos(a), cy + (r + 1.0) * np.sin(a))
    contrast = np.abs(inner - outer) > 0.15 * np.maximum(inner, outer)
    side = np.sign(prof - 0.5 * (inner + outer))
    change = side[1:] != side[:-1]
    centre = radii.shape[0] // 2
    dist = np.where(change, np.abs(np.arange(change.shape[0])[:, None] + 0.5 - centre), np.inf)
    k = np.argmin(dist, axis=0)
    ok = contrast & np.isfinite(dist[k, np.arange(samples)])
    if ok.sum() < samples // 4:
        return float(cx), float(cy), float(r)
    cols = np.flatnonzero(ok)
    k = k[cols]
    mid = 0.5 * (inner + outer)[cols]
    p0, p1 = prof[k, cols], prof[k + 1, cols]
    t = np.clip((mid - p0) / np.where(p1 != p0, p1 - p0, 1.0), 0.0, 1.0)
    rr = radii[k, 0] + t * (radii[1, 0] - radii[0, 0])
    px, py = cx + rr * np.cos(a[cols]), cy + rr * np.sin(a[cols])
    fit = _fit_circle(px, py)
    if fit is None:
        return float(cx), float(cy), float(r)
    res = np.abs(np.hypot(px - fit[0], py - fit[1]) - fit[2])
    fit = _fit_circle(px[res < 1.0], py[res < 1.0]) or fit
    if abs(fit[2] - r) > 2 or np.hypot(fit[0] - cx, fit[1] - cy) > 2:
        return float(cx), float(cy), float(r)
    return fit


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


def _edge_support(img, cx, cy, r, samples=180):
    """Share of ``samples`` points on the circle where the radial contrast (inside minus
    outside, 2 px apart) is a strong edge: above a fifth of the image's 95th-percentile
    gradient, in either direction (a ball may be darker or brighter than what is behind)."""
    a = np.linspace(0, 2 * np.pi, samples, endpoint=False)
    c, s = np.cos(a), np.sin(a)
    inner = _sample(img, cx + (r - 2) * c, cy + (r - 2) * s)
    outer = _sample(img, cx + (r + 2) * c, cy + (r + 2) * s)
    gy, gx = np.gradient(img.astype(np.float64))
    scale = np.percentile(np.hypot(gx, gy), 95) * 4  # 4 px apart vs a 1 px gradient
    return float(np.mean(np.abs(inner - outer) > 0.2 * max(scale, 1.0)))


def _sample(img, x, y):
    """Bilinear samples of a 2-D image at float positions, clamped to the image."""
    h, w = img.shape
    x = np.clip(x, 0, w - 1.001)
    y = np.clip(y, 0, h - 1.001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    im = img.astype(np.float64)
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
