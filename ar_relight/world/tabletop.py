"""The table top as the probe sees it: a diffuse rectangle at z = 0 with the marker board
printed on it, lit by the room's upper hemisphere (the same surfaces, albedos and map the
Mitsuba scene of :mod:`ar_relight.world.mitsuba_render` renders for the AR camera).

Convention
----------
World frame (ARCHITECTURE.md). The table covers ``TABLE_EXTENT_M`` (x range, y range) at
z = 0; the board lies on it at x in [0, W], y in [-H, 0], board point (x_b, y_b) at world
(x_b, -y_b, 0). A diffuse point of albedo rho under the map's upper hemisphere has radiance
``rho / pi * E_up`` (E_up (3,) the map's irradiance on an up-facing plane): with nothing
else in the scene this is what the path tracer's table converges to.
"""

import numpy as np

from ar_relight.core.equirect import pixel_directions, pixel_solid_angles, uv_to_direction

# The table top (x range, y range), metres, world frame.
TABLE_EXTENT_M = ((-0.5, 0.8), (-0.6, 0.4))


def upper_irradiance(env):
    """Irradiance (3,) float64 on an upward-facing plane from the map's upper hemisphere."""
    h = env.shape[0]
    cos = np.clip(pixel_directions(h)[..., 2], 0, None)
    return np.einsum("hw,hwc->c", cos * pixel_solid_angles(h), env.astype(np.float64))


class TableTop:
    """The table and board's radiance where rays meet them.

    Parameters
    ----------
    board : BoardSpec. config : WorldConfig (``table_albedo``, ``board_white``,
    ``board_black``, ``board_px_per_m``). env : (H, 2H, 3) float32 the map lighting the scene.
    """

    def __init__(self, board, config, env):
        img = board.image(config.board_px_per_m).astype(np.float64) / 255.0
        self.board_albedo = config.board_black + (config.board_white - config.board_black) * img
        self.px_per_m = float(config.board_px_per_m)
        self.board_m = board.size_m
        self.table_albedo = np.asarray(config.table_albedo, np.float64)
        self.e_up = upper_irradiance(env)

    def albedo(self, points):
        """(N, 3) float64 albedo at world points (N, 2 or 3) on the table (bilinear over the
        board's texels, centres at (k + 0.5) / px_per_m)."""
        x, y = points[:, 0], -points[:, 1]  # board coordinates
        out = np.repeat(self.table_albedo[None], len(points), axis=0)
        bw, bh = self.board_m
        on = (x >= 0) & (x <= bw) & (y >= 0) & (y <= bh)
        if on.any():
            tex = self.board_albedo
            h, w = tex.shape
            u = np.clip(x[on] * self.px_per_m - 0.5, 0, w - 1)
            v = np.clip(y[on] * self.px_per_m - 0.5, 0, h - 1)
            j0, i0 = np.minimum(u.astype(int), w - 2), np.minimum(v.astype(int), h - 2)
            fu, fv = u - j0, v - i0
            a = (tex[i0, j0] * (1 - fu) + tex[i0, j0 + 1] * fu) * (1 - fv) + \
                (tex[i0 + 1, j0] * (1 - fu) + tex[i0 + 1, j0 + 1] * fu) * fv
            out[on] = a[:, None]
        return out

    def hit(self, eye, d):
        """Where rays from ``eye`` (3,) along ``d`` (N, 3) meet the table top: (hit (N,) bool,
        points (N, 3) float64, valid where hit)."""
        eye = np.asarray(eye, np.float64)
        d = np.asarray(d, np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d[:, 2] < 0, -eye[2] / d[:, 2], np.inf)
        p = eye + np.where(np.isfinite(t), t, 0.0)[:, None] * d
        (x0, x1), (y0, y1) = TABLE_EXTENT_M
        hit = (eye[2] > 0) & np.isfinite(t) & (p[:, 0] >= x0) & (p[:, 0] <= x1) & \
            (p[:, 1] >= y0) & (p[:, 1] <= y1)
        return hit, p

    def radiance(self, points):
        """(N, 3) float64 radiance of the table at world points (N, 3) on it."""
        return self.albedo(points) / np.pi * self.e_up

    def view_map(self, room_env, eye, supersample=2):
        """(H, 2H, 3) float32: the map a probe at ``eye`` (3,) metres sees, the room
        ``room_env`` (H, 2H, 3) as seen from there and this table where a direction meets it;
        each pixel the mean of ``supersample``^2 sub-pixel directions (the board's print is
        finer than a pixel)."""
        h = room_env.shape[0]
        out = room_env.astype(np.float64).copy()
        s = int(supersample)
        k = (np.arange(s) + 0.5) / s
        acc = np.zeros_like(out)
        hit_any = np.zeros((h, 2 * h), bool)
        for a in k:
            for b in k:
                i, j = np.meshgrid(np.arange(h), np.arange(2 * h), indexing="ij")
                d = uv_to_direction((j + b) / (2 * h), (i + a) / h).reshape(-1, 3)
                hit, p = self.hit(eye, d)
                sub = out.reshape(-1, 3).copy()
                sub[hit] = self.radiance(p[hit])
                acc += sub.reshape(h, 2 * h, 3)
                hit_any |= hit.reshape(h, 2 * h)
        out[hit_any] = acc[hit_any] / (s * s)
        return out.astype(np.float32)
