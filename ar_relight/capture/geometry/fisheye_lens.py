"""Equidistant circular fisheye lenses: the lens model, finding the image circle, and reading
photos through lenses (``dual_fisheye`` and ``fisheye_up`` share it).

Convention
----------
A lens's camera frame is OpenCV's (x right, y down, z along the optical axis). An image
circle (cx, cy, R) in pixels (centres at integers) of a lens with full field of view ``fov``
maps the angle theta from the axis to the radius r = f theta, f = R / (fov / 2); the
azimuth about the axis is the pixel offset's angle (x right, y down).
"""

import numpy as np

from ar_relight.capture.geometry.mapper import smoothstep
from ar_relight.core.equirect import REC709_LUMINANCE
from ar_relight.core.errors import InputError

# A lens's image circle is not read within this many pixels of its edge: those pixels are
# partly outside the circle (and vignetted, on a real lens).
_LENS_EDGE_PX = 1.0


def focal(radius_px, fov_rad):
    """Equidistant focal length in pixels per radian."""
    return radius_px / (fov_rad / 2)


def pixel_to_camera(dx, dy, radius_px, fov_rad):
    """Pixel offsets from the circle's centre → (..., 3) float64 unit directions in the lens
    frame; NaN outside the circle."""
    dx, dy = np.broadcast_arrays(np.asarray(dx, np.float64), np.asarray(dy, np.float64))
    r = np.hypot(dx, dy)
    theta = r / focal(radius_px, fov_rad)
    k = np.sin(theta) / np.where(r > 0, r, 1.0)
    d = np.stack([k * dx, k * dy, np.cos(theta)], axis=-1)
    d[r > radius_px] = np.nan
    return d


def camera_to_pixel(d, radius_px, fov_rad):
    """(n, 3) unit directions in the lens frame → pixel offsets dx, dy (n,) and the angle
    from the axis theta (n,) (radians); a direction beyond fov / 2 lies outside the circle."""
    d = np.asarray(d, np.float64)
    theta = np.arccos(np.clip(d[:, 2], -1.0, 1.0))
    s = np.hypot(d[:, 0], d[:, 1])
    k = focal(radius_px, fov_rad) * theta / np.where(s > 0, s, 1.0)
    return k * d[:, 0], k * d[:, 1], theta


def find_image_circle(radiance, where, what="fisheye image circle"):
    """The lens's image circle in a photo: (cx, cy, r) in pixels.

    A circular fisheye lights a disc of the sensor and leaves the rest black (only noise).
    Pixels brighter than a small share of the image's bright level (1 % of its 90th
    percentile luminance, and above the dark level's noise) are the disc; dark patches inside
    it (a dark corner of the room) do not matter because the circle is the smallest one
    enclosing the largest lit region (OpenCV's minEnclosingCircle of its contour), made half
    a pixel larger (the contour runs through the outermost pixels' centres).

    Raises
    ------
    InputError
        ``where: no fisheye image circle found ...`` (a frame lit to its corners, or black).
    """
    import cv2

    a = np.asarray(radiance, np.float64)
    y = a @ REC709_LUMINANCE if a.ndim == 3 else a
    y = np.where(np.isfinite(y), y, 0.0)
    h, w = y.shape
    bright = np.percentile(y, 90)
    if not bright > 0:
        raise InputError(where, f"no {what} found: the {w}x{h} image is black")
    dark = np.percentile(y, 1)
    lit = (y > max(0.01 * bright, dark + 0.01 * (bright - dark))).astype(np.uint8)
    lit = cv2.morphologyEx(lit, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    contours, _ = cv2.findContours(lit, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        raise InputError(where, f"no {what} found in the {w}x{h} image")
    big = max(contours, key=cv2.contourArea)
    (cx, cy), r = cv2.minEnclosingCircle(big)
    r = _edge_radius(y, cx, cy, r)
    lit_share = float(lit.mean())
    touches = cx - r < -1 or cy - r < -1 or cx + r > w or cy + r > h
    if r < 0.1 * min(h, w) or (touches and lit_share > 0.95):
        raise InputError(where, f"no {what} found in the {w}x{h} image (lit region "
                                f"{lit_share:.0%} of the frame, circle r {r:.0f} px); give "
                                "it as circle CX,CY,R")
    return float(cx), float(cy), float(r)


def _edge_radius(y, cx, cy, r, samples=360):
    """The circle's radius to a tenth of a pixel: along each of ``samples`` rays from the
    centre, where the luminance first falls below half its value 3 px inside ``r`` (rays
    whose inside is dark carry no edge and are skipped); the median over the rays."""
    h, w = y.shape
    a = np.linspace(0, 2 * np.pi, samples, endpoint=False)
    radii = r + np.arange(-3.0, 3.01, 0.1)
    xs = np.clip(cx + radii[:, None] * np.cos(a), 0, w - 1.001)
    ys = np.clip(cy + radii[:, None] * np.sin(a), 0, h - 1.001)
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = xs - x0, ys - y0
    prof = ((y[y0, x0] * (1 - fx) + y[y0, x0 + 1] * fx) * (1 - fy)
            + (y[y0 + 1, x0] * (1 - fx) + y[y0 + 1, x0 + 1] * fx) * fy)
    inner = prof[0]
    below = prof < 0.5 * inner
    crossing = below.any(axis=0) & (inner > 0.05 * np.percentile(y, 90))
    if crossing.sum() < samples // 4:
        return float(r)
    return float(np.median(radii[np.argmax(below, axis=0)[crossing]]))


def lens_views(d, lenses, fov, shape, halves=False):
    """(x, y, weight, gain) per lens for world directions d. ``lenses``: (R_world_cam,
    circle). Weight 1 within 90 deg - (fov/2 - 90 deg) of the axis, falling smoothly to 0 at
    the circle's edge, so back-to-back lenses blend over their overlap; ``halves``: lens k
    reads only its half of the image (side by side)."""
    h, w = shape
    half_fov = fov / 2
    ramp = max(half_fov - np.pi / 2, np.radians(2.0))
    out = []
    for k, (rot, (cx, cy, rad)) in enumerate(lenses):
        dx, dy, theta = camera_to_pixel(d @ rot, rad, fov)
        x, y = cx + dx, cy + dy
        wt = smoothstep((half_fov - theta) / (2 * ramp))
        edge = theta > half_fov * (1 - _LENS_EDGE_PX / rad)  # the circle's vignetted edge
        wt[edge | (x < -0.5) | (x > w - 0.5) | (y < -0.5) | (y > h - 0.5)] = 0
        if halves:
            wt[(x < k * w / 2 - 0.5) | (x > (k + 1) * w / 2 - 0.5)] = 0
        out.append((x, y, wt, np.ones_like(wt)))
    return out


def lens_rays(shape, lenses, fov, halves=False):
    """World unit directions (H, W, 3) float64 seen by each pixel of a photo of ``shape``
    through ``lenses`` ((R_world_cam, circle) each), NaN outside every circle; ``halves`` as
    :func:`lens_views`."""
    h, w = int(shape[0]), int(shape[1])
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    out = np.full((h, w, 3), np.nan)
    for k, (rot, (cx, cy, rad)) in enumerate(lenses):
        d = pixel_to_camera(xx - cx, yy - cy, rad, fov) @ rot.T
        mine = np.isfinite(d[..., 0])
        if halves:
            mine &= (xx >= k * w / 2 - 0.5) & (xx < (k + 1) * w / 2 - 0.5)
        out[mine] = d[mine]
    return out
