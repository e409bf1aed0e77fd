"""Physically rendered light-probe photos of a scene given as an environment map.

Each function returns a :class:`ProbePhoto`: the radiance a camera would record (scene-linear,
relative units, (H, W, 3) float32, RGB, row 0 on top) and the truth it shows. The scene is an
environment map in the array convention of ``core.equirect`` (world frame, Z up, u = atan2(y,
x) / 2 pi), seen from the probe's position (at infinity). The renders are written from the
cameras' geometry here, independently of ``capture.geometry``'s models, so that a test of one
against the other means something.

Camera frames are OpenCV's (x right, y down, z forward). A camera whose forward is the world
azimuth ``yaw`` (from +X towards +Y) and whose image up is +Z has

    forward F = (cos yaw, sin yaw, 0),  right = F x Z = (sin yaw, -cos yaw, 0),  down = -Z.

Every pixel is the mean of ``supersample`` x ``supersample`` stratified sub-pixel rays, each a
bilinear lookup of the map.
"""

from dataclasses import dataclass, field

import numpy as np

from ar_relight.core.equirect import (
    REC709_LUMINANCE,
    check_envmap,
    pixel_directions,
    pixel_solid_angles,
    sample_bilinear,
)

#: Radiance of the photographer and camera seen in a mirror ball, relative to the scene's mean.
CAMERA_DARKNESS = 0.02


@dataclass
class ProbePhoto:
    """One rendered probe photo.

    Attributes
    ----------
    radiance : (H, W, 3) float32, scene-linear radiance recorded by each pixel.
    truth : (h, 2h, 3) float32, the environment map the photo shows (array convention);
        for the upward fisheye, with the table below the horizon.
    circles : list of (cx, cy, r) pixels: the ball's outline or the lens circles, in the order
        the geometry reads them (front lens first).
    info : dict, the render's settings and derived quantities.
    """

    radiance: np.ndarray
    truth: np.ndarray
    circles: list
    info: dict = field(default_factory=dict)


def _frame(yaw_deg):
    """forward, right, down of a level camera looking along azimuth yaw: three (3,) arrays."""
    y = np.radians(yaw_deg)
    fwd = np.array([np.cos(y), np.sin(y), 0.0])
    right = np.array([np.sin(y), -np.cos(y), 0.0])
    return fwd, right, np.array([0.0, 0.0, -1.0])


def _subpixels(h, w, s):
    """Sub-pixel positions (h, s, w, s) each for x and y: pixel centres at integers."""
    o = (np.arange(s) + 0.5) / s - 0.5
    x = (np.arange(w)[:, None] + o[None, :]).reshape(1, 1, w, s)
    y = (np.arange(h)[:, None] + o[None, :]).reshape(h, s, 1, 1)
    return np.broadcast_to(x, (h, s, w, s)), np.broadcast_to(y, (h, s, w, s))


def _mean_pixels(values, h, w, s):
    return values.reshape(h, s, w, s, 3).mean(axis=(1, 3)).astype(np.float32)


def _size(image_size):
    if np.ndim(image_size) == 0:
        return int(image_size), int(image_size)
    return int(image_size[0]), int(image_size[1])


def render_mirror_ball(env, image_size, ball_px_radius, distance_m=1.5, fov_deg=40.0,
                       yaw_deg=0.0, reflectance=0.7, camera_hides_deg=8.0, fresnel=True,
                       supersample=3):
    """A chrome ball photographed by a level pinhole camera looking along azimuth ``yaw``.

    The ball is centred on the optical axis at ``distance_m`` from the camera; its radius
    follows from its apparent size: the tangent rays make the angle alpha with the axis,
    tan alpha = ball_px_radius / f (f the focal length in pixels from the horizontal
    ``fov_deg``), so the radius is distance * sin alpha. Each sub-pixel ray is intersected
    with the sphere; a hit is reflected (r = d - 2 (d.n) n) and looks the map up, times the
    chrome's reflectance: Schlick's F0 + (1 - F0)(1 - cos i)^5 with F0 = ``reflectance``
    (``fresnel=False``: F0 at every angle). Reflected rays within ``camera_hides_deg`` of the
    direction back to the camera (azimuth yaw + 180) see the photographer and camera: a dark
    disc (``CAMERA_DARKNESS`` x the map's mean luminance, grey). A ray that misses the ball
    sees the map directly.

    Returns
    -------
    ProbePhoto with ``circles = [(cx, cy, r)]``, the ball's outline in pixels (image centre,
    ``ball_px_radius``).
    """
    env = check_envmap(env)
    h, w = _size(image_size)
    s = int(supersample)
    f = 0.5 * w / np.tan(np.radians(fov_deg) / 2)
    cx, cy = (w - 1) / 2, (h - 1) / 2
    alpha = np.arctan(ball_px_radius / f)
    rho = distance_m * np.sin(alpha)
    fwd, right, down = _frame(yaw_deg)
    x, y = _subpixels(h, w, s)
    d = (fwd + ((x - cx) / f)[..., None] * right + ((y - cy) / f)[..., None] * down)
    d = d.reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    origin = -distance_m * fwd  # the ball's centre is the world origin
    b = d @ origin
    disc = b * b - (origin @ origin - rho * rho)
    hit = disc > 0
    out = sample_bilinear(env, d).astype(np.float64)
    t = -b[hit] - np.sqrt(disc[hit])
    n = (origin + t[:, None] * d[hit]) / rho
    cos_i = -np.sum(d[hit] * n, axis=1)
    r = d[hit] + 2 * cos_i[:, None] * n
    refl = reflectance + (1 - reflectance) * (1 - np.clip(cos_i, 0, 1)) ** 5 if fresnel else \
        np.full(cos_i.shape, float(reflectance))
    seen = sample_bilinear(env, r).astype(np.float64)
    mean_y = float((env @ REC709_LUMINANCE * pixel_solid_angles(env.shape[0])).sum() / (4 * np.pi))
    hides = r @ -fwd > np.cos(np.radians(camera_hides_deg))
    seen[hides] = CAMERA_DARKNESS * mean_y
    out[hit] = refl[:, None] * seen
    info = {"focal_px": f, "alpha_deg": float(np.degrees(alpha)), "ball_radius_m": rho,
            "distance_m": distance_m, "fov_deg": fov_deg, "yaw_deg": yaw_deg,
            "reflectance": reflectance, "camera_hides_deg": camera_hides_deg}
    return ProbePhoto(_mean_pixels(out, h, w, s), env.copy(), [(cx, cy, float(ball_px_radius))],
                      info)


def render_360_equirect(env, height, yaw_deg=0.0, supersample=4):
    """The equirect image a level 360 camera writes, its forward along azimuth ``yaw``.

    Such a camera puts its forward at the image's centre column and turns clockwise (seen
    from above) towards the right: file pixel (row i, column j) of a (H, 2H) image looks at
    the polar angle theta = pi (i + 0.5) / H and at the angle a = 2 pi (0.5 - (j + 0.5) / W)
    counter-clockwise from forward (so the right half of the image is the camera's right):

        d = sin(theta) (cos(a) F + sin(a) L) + cos(theta) Z,   L = Z x F (the camera's left).

    Sub-pixels are stratified in (a, theta) and weighted by sin(theta) (their solid angle).
    """
    env = check_envmap(env)
    h, w, s = int(height), 2 * int(height), int(supersample)
    fwd, right, _ = _frame(yaw_deg)
    left = -right
    x, y = _subpixels(h, w, s)
    a = 2 * np.pi * (0.5 - (x + 0.5) / w)
    theta = np.pi * (y + 0.5) / h
    st = np.sin(theta)[..., None]
    d = st * (np.cos(a)[..., None] * fwd + np.sin(a)[..., None] * left) \
        + np.cos(theta)[..., None] * np.array([0.0, 0.0, 1.0])
    rad = sample_bilinear(env, d.reshape(-1, 3)).reshape(h, s, w, s, 3).astype(np.float64)
    wgt = np.sin(theta)[..., None]
    img = (rad * wgt).sum(axis=(1, 3)) / wgt.sum(axis=(1, 3))
    return ProbePhoto(img.astype(np.float32), env.copy(), [], {"yaw_deg": yaw_deg})


def _fisheye(env, h, w, circle, fov_deg, axes, s):
    """Sum over sub-pixels of one equidistant circular fisheye: (h s w s, 3) float64 radiance
    (zero outside the circle) for the lens whose camera axes (right, down, forward) are
    ``axes``; r = f theta with f = R / (fov / 2)."""
    cx, cy, rad = circle
    f = rad / (np.radians(fov_deg) / 2)
    x, y = _subpixels(h, w, s)
    dx, dy = (x - cx).ravel(), (y - cy).ravel()
    r = np.hypot(dx, dy)
    inside = r <= rad
    theta = r[inside] / f
    st = np.sin(theta) / np.maximum(r[inside], 1e-12)
    right, down, fwd = axes
    d = ((st * dx[inside])[:, None] * right + (st * dy[inside])[:, None] * down
         + np.cos(theta)[:, None] * fwd)
    out = np.zeros((r.size, 3))
    out[inside] = sample_bilinear(env, d)
    return out, inside


def render_dual_fisheye(env, size, yaw_deg=0.0, fov_deg=190.0, supersample=3):
    """Two back-to-back equidistant circular fisheyes side by side in one (size, 2 size) image.

    The left circle is the front lens (axis = azimuth yaw), the right circle the back lens
    (axis yaw + 180); both are level with image up = +Z, so the back lens's right is the front
    lens's left. Circles centred in each half, radius 0.47 size; black outside.
    """
    env = check_envmap(env)
    h, w, s = int(size), 2 * int(size), int(supersample)
    fwd, right, down = _frame(yaw_deg)
    rad = 0.47 * h
    front = ((h - 1) / 2, (h - 1) / 2, rad)
    back = (h + (h - 1) / 2, (h - 1) / 2, rad)
    a, _ = _fisheye(env, h, w, front, fov_deg, (right, down, fwd), s)
    b, _ = _fisheye(env, h, w, back, fov_deg, (-right, down, -fwd), s)
    left = np.arange(w) < h  # each lens only exposes its own half of the sensor
    mask = np.broadcast_to(np.repeat(left, s)[None, None, :], (h, s, w * s)).reshape(-1)
    out = np.where(mask[:, None], a, b)
    return ProbePhoto(_mean_pixels(out, h, w, s), env.copy(), [front, back],
                      {"yaw_deg": yaw_deg, "fov_deg": fov_deg})


def table_radiance(env, albedo):
    """Radiance of a diffuse table of ``albedo`` lit by the map's upper hemisphere:
    albedo / pi * E_up, E_up = sum over pixels above the horizon of L cos(theta) Omega (3,)."""
    env = check_envmap(env)
    h = env.shape[0]
    z = pixel_directions(h)[..., 2]
    cos = np.where(z > 0, z, 0.0) * pixel_solid_angles(h)
    e_up = np.tensordot(cos, env.astype(np.float64), axes=([0, 1], [0, 1]))
    return albedo / np.pi * e_up


def render_fisheye_up(env, size, yaw_deg=0.0, fov_deg=180.0, table_albedo=0.3, supersample=3):
    """An equidistant circular fisheye lying on the table, looking up (axis +Z).

    The image's top (row 0's direction, -y of the camera) points to azimuth ``yaw``: down =
    -F, forward = Z, right = down x forward = (-sin yaw, cos yaw, 0) (so at yaw 0 the image's
    right is +Y). Circle centred, radius 0.47 size. Directions below the horizon (seen when
    ``fov_deg`` > 180) are the table: :func:`table_radiance` (uniform, diffuse). The truth is
    the map with its lower hemisphere replaced by that table.
    """
    env = check_envmap(env)
    h = w = int(size)
    s = int(supersample)
    fwd = np.array([np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg)), 0.0])
    down, axis = -fwd, np.array([0.0, 0.0, 1.0])
    right = np.cross(down, axis)
    table = table_radiance(env, table_albedo)
    truth = env.astype(np.float64).copy()
    truth[pixel_directions(env.shape[0])[..., 2] < 0] = table
    truth = truth.astype(np.float32)
    circle = ((w - 1) / 2, (h - 1) / 2, 0.47 * h)
    out, _ = _fisheye(truth, h, w, circle, fov_deg, (right, down, axis), s)
    return ProbePhoto(_mean_pixels(out, h, w, s), truth, [circle],
                      {"yaw_deg": yaw_deg, "fov_deg": fov_deg, "table_albedo": table_albedo,
                       "table_radiance": table.tolist()})
