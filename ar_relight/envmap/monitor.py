"""The light monitor: did the room's light change enough to relight the object?

Relighting is the expensive step of the pipeline, and a captured map is never the same twice
(sensor noise, exposure jitter), so each new map is compared with the last one that was used
and only a change a viewer could see on a diffuse object triggers a relight.

Why irradiance, not a pixel difference: a diffuse surface of normal n sees
E(n) = integral L(d) max(0, n.d) d Omega, a heavy low-pass of the map. Per-pixel noise and
small features average out in E, while moving, dimming or switching a lamp changes E on a
whole range of normals. A raw pixel difference fires on noise and on a one-pixel shift of a
bright lamp's edge, and says nothing about how much the shading moves. (Shadows and
visibility see sharper detail than E; a change that keeps E(n) at every normal, rare for real
lamps, is missed.)

Why the floor: normals facing away from every light (towards a dark floor) have a small E,
and a relative change there is mostly noise; the denominator is therefore at least
``floor`` x the mean E over the normals, so those normals count relative to the scene's
typical level instead.

Why it is fast: the monitor needs E at the same normals for every map of a given height, so
the sum is regrouped once per height (:class:`IrradianceTable`). Where a whole block of
pixels lies in front of a normal, max(0, n.d) = n.d is linear over the block and the block
enters as n . (sum of its power x direction); where it lies behind, it adds nothing; only the
blocks the normal's horizon crosses are summed pixel by pixel. That is the same sum as
:func:`irradiance`'s, not an approximation of it: in float64 they agree to better than
1e-10 in the monitor's units (the bound is argued in :class:`IrradianceTable`; measured
~1e-15), so the verdicts are the same.
"""

import math
from dataclasses import dataclass

import numpy as np

from ar_relight.core.equirect import (
    REC709_LUMINANCE,
    check_envmap,
    pixel_directions,
    pixel_solid_angles,
)
from ar_relight.core.validate import check_array, check_int, check_number
from ar_relight.envmap.resample import downsample_area

# Entries of irradiance()'s reused (K, block) float64 buffer: 2 MB stays in cache; larger
# blocks measured 2-10x slower here (fresh pages for every product).
_BUFFER_ENTRIES = 262144

# Common height the monitor compares maps at (see LightMonitor's docstring for the measure).
MONITOR_HEIGHT = 128

# Side (pixels) of the blocks IrradianceTable regroups. At 128 rows and 256 normals, sides 2,
# 4, 8 and 16 measured 1.6, 0.66, 0.63 and 0.80 ms per map, tables of 18.5, 7.2, 6.6 and
# 10.9 MB (fewer blocks, more pixels on the horizons: 54 k, 161 k, 377 k and 801 k entries).
_BLOCK = 4
# Normals whose cosines IrradianceTable's build holds at once: (16, pixels) float64, 4 MB
# at 128 rows.
_BUILD_NORMALS = 16


def irradiance(env, normals, dtype=np.float32):
    """Irradiance at surface normals from an environment map, summed over every pixel.

    E(n) = sum_p L_p max(0, n . d_p) Omega_p, with d_p the pixel centre's direction and
    Omega_p its exact solid angle.

    Parameters
    ----------
    env : (H, 2H, 3) float array, scene-linear RGB radiance, world frame; finite.
    normals : (K, 3) float array, unit normals, world frame.

    dtype : of the result; the sums are float64 (the monitor keeps them so: a map near
        float32's largest value has an irradiance beyond it).

    Returns
    -------
    (K, 3) ``dtype``, irradiance in the map's relative units (radiance x sr), RGB.
    """
    env = check_envmap(check_array("env", env, (None, None, 3), finite=True))
    normals = check_array("normals", normals, (None, 3), finite=True).astype(np.float64)
    h = env.shape[0]
    # Directions transposed and contiguous, so each block's (K, B) product is one GEMM.
    dirs = np.ascontiguousarray(pixel_directions(h).reshape(-1, 3).T)
    power = (env.astype(np.float64) * pixel_solid_angles(h)[..., None]).reshape(-1, 3)
    out = np.zeros((len(normals), 3))
    block = max(1, _BUFFER_ENTRIES // max(1, len(normals)))
    buf = np.empty((len(normals), block))
    for start in range(0, power.shape[0], block):
        stop = min(start + block, power.shape[0])
        cos = buf[:, :stop - start]
        np.matmul(normals, dirs[:, start:stop], out=cos)
        np.maximum(cos, 0.0, out=cos)
        out += cos @ power[start:stop]
    return out.astype(dtype)


class IrradianceTable:
    """The luminance of irradiance at fixed normals, for maps of one height, precomputed.

    Y(E(n_k)) = sum_p y_p max(0, n_k . d_p), y_p = Y(L_p) Omega_p, is :func:`irradiance`'s sum
    (luminance taken first: both are linear), grouped by square blocks of ``_BLOCK`` pixels:

    - blocks whose every pixel centre has n_k . d_p >= 0 add n_k . m_b, with
      m_b = sum_(p in b) y_p d_p (3 numbers per block, computed once per map for all normals);
    - blocks whose every centre has n_k . d_p <= 0 add 0;
    - the others (the horizon of n_k crosses them) add their pixels' y_p max(0, n_k . d_p)
      one by one, from a sparse table.

    Every term is the reference's term, so only float64 rounding separates the two (u =
    2^-53): the pixel sums are of non-negative terms (relative error <= P u, P pixels); the
    block moments' components are signed, each at most sum_(p in b) y_p in size, so the
    three sums over C blocks err by <= 3 C u sum_p y_p. Over normals spread evenly (the
    default) the mean irradiance is ~ sum_p y_p / 4, so against the monitor's scale (at
    least ``floor`` x that mean) the error is <= 12 C u / floor: 3e-11 at 128 rows
    (P = 32768, C = 2048) and the default floor 0.1. A black hemisphere has black blocks
    in front of it: its irradiance is exactly 0 in both.

    Parameters
    ----------
    height : int >= 1, the maps' height H (width 2H).
    normals : (K, 3) float array, unit normals, world frame.

    Memory: (K, blocks) float64, 12 bytes per horizon pixel entry and 32 bytes per pixel:
    7.2 MB at 128 rows and 256 normals, built in 0.15-0.4 s; :meth:`luminance` then takes
    ~0.7 ms there, against ~10-50 ms for :func:`irradiance` (2 cores).
    """

    def __init__(self, height, normals):
        self.height = check_int(height, "height", 1)
        normals = check_array("normals", normals, (None, 3), finite=True).astype(np.float64)
        h, w, b = self.height, 2 * self.height, _BLOCK
        self._hb, self._wb = -(-h // b), -(-w // b)  # blocks down and across (last ones cut)
        dirs = pixel_directions(h)  # (h, w, 3) float64
        # Pixel index of every place of the block grid; places past the map's edge repeat its
        # last row or column, which leaves each block's min and max of n.d unchanged.
        rows = np.minimum(np.arange(self._hb * b), h - 1)
        cols = np.minimum(np.arange(self._wb * b), w - 1)
        self._pad = (self._hb * b - h, self._wb * b - w)
        self._dirs = np.zeros((3, self._hb * b, self._wb * b))  # pixel directions, 0 past edge
        self._dirs[:, :h, :w] = dirs.transpose(2, 0, 1)
        self._omega = pixel_solid_angles(h)
        self._normals = normals
        front, s_rows, s_cols, s_vals = [], [], [], []
        flat = dirs.reshape(-1, 3).T
        for start in range(0, len(normals), _BUILD_NORMALS):
            cos = (normals[start:start + _BUILD_NORMALS] @ flat).reshape(-1, h, w)
            grid = cos[:, rows][:, :, cols].reshape(-1, self._hb, b, self._wb, b)
            lo, hi = grid.min(axis=(2, 4)), grid.max(axis=(2, 4))  # (k, hb, wb)
            front.append((lo >= 0).reshape(len(cos), -1))
            horizon = np.repeat(np.repeat((lo < 0) & (hi > 0), b, axis=1), b, axis=2)
            k, i, j = np.nonzero(horizon[:, :h, :w] & (cos > 0))
            s_rows.append(k + start)
            s_cols.append(i * w + j)
            s_vals.append(cos[k, i, j])
        import scipy.sparse as sp

        self._front = np.concatenate(front).astype(np.float64)  # (K, blocks) 0 / 1
        self._horizon = sp.csr_matrix(
            (np.concatenate(s_vals), (np.concatenate(s_rows), np.concatenate(s_cols))),
            shape=(len(normals), h * w))

    def luminance(self, env):
        """Y(E(n_k)) for one map: (K,) float64, radiance x sr (the map's relative units).

        ``env``: (H, 2H, 3) float array, this table's height, scene-linear RGB, world frame,
        finite (checked by the caller).
        """
        y = (env @ REC709_LUMINANCE) * self._omega  # (h, w) float64 power, luminance
        grid = np.pad(y, ((0, self._pad[0]), (0, self._pad[1]))) if any(self._pad) else y
        b, n = _BLOCK, self._normals
        # Block sums of power x direction, rows then columns (one 5-axis sum is 2x slower).
        rows = (self._dirs * grid).reshape(3 * self._hb, b, -1).sum(axis=1)
        moments = rows.reshape(3, self._hb * self._wb, b).sum(axis=2)  # (3, blocks)
        # One product per component: 2-4x faster here than the (K, blocks) @ (blocks, 3) GEMM.
        seen = sum(n[:, a] * (self._front @ moments[a]) for a in range(3))
        return seen + self._horizon @ y.ravel()


def fibonacci_normals(k=256):
    """Unit normals spread evenly over the sphere (Fibonacci / golden-angle spiral).

    Parameters
    ----------
    k : int
        Number of normals, >= 1.

    Returns
    -------
    (k, 3) float32 unit vectors, world frame; z runs from near +1 to near -1 in equal steps
    (each normal stands for an equal area 4 pi / k).
    """
    k = check_int(k, "k", 1)
    i = np.arange(k) + 0.5
    z = 1.0 - 2.0 * i / k
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = np.pi * (3.0 - math.sqrt(5.0)) * i  # the golden angle
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1).astype(np.float32)


@dataclass(frozen=True, eq=False)  # eq on an array field would raise, not compare
class LightChange:
    """The monitor's verdict on one pair of maps.

    Attributes
    ----------
    relative_change : float
        max over the normals of |Y(E_cur) - Y(E_prev)| / max(Y(E_prev), floor x mean Y(E_prev));
        ``inf`` when there was no previous map.
    worst_normal : (3,) float32
        Unit normal, world frame, where that maximum is reached (NaN when there was no
        previous map).
    changed : bool
        ``relative_change > threshold``.
    threshold : float
        The threshold it was judged against.
    """

    relative_change: float
    worst_normal: np.ndarray
    changed: bool
    threshold: float


class LightMonitor:
    """Decides whether the light changed enough to relight.

    The luminance of the irradiance, Y(E(n)), is computed at ``len(normals)`` normals for both
    maps (see the module docstring for why irradiance and why the floor). Maps are first
    brought to a common height ``min(height, H_prev, H_cur)`` with :func:`downsample_area`:
    irradiance is a low-pass quantity, so a smaller map gives nearly the same E for less
    work. At that height the sum runs on a precomputed :class:`IrradianceTable` (the same
    sum as :func:`irradiance`'s, to float64 rounding): :meth:`update` on a 128-row map takes
    ~1 ms here, and :meth:`change` ~11 ms for two 256 x 512 maps, ~28 ms for two 512 x 1024
    ones, nearly all of it the resampling. The first map of each height builds its table
    (0.15-0.4 s at 128).

    How small the height can be was measured at the 256 Fibonacci normals against the
    full-resolution sum, on Y(E), on the bundled truth maps (256 x 512, lamp_left /
    lamp_right), both relative to max_n E_full and in the monitor's own units
    (relative to max(E_full(n), floor x mean E_full)):

    ======  =================  =====================
    height  error / max E      in the monitor's units
    ======  =================  =====================
    32      1.3 % / 0.85 %     6.3 % / 7.6 %
    64      0.26 % / 0.21 %    1.3 % / 1.6 %
    96      0.15 % / 0.08 %    0.32 % / 0.46 %
    112     0.09 % / 0.03 %    0.25 % / 0.31 %
    128     0.08 % / 0.01 %    0.25 % / 0.12 %
    ======  =================  =====================

    (the table: the recording's maps before its world was rendered again with the probe above
    the table; on today's, 128 rows give 0.05 / 0.06 % of max E and 0.31 / 0.48 % in the
    monitor's units, 144 rows 0.20 / 0.23 %, 160 rows 0.39 / 0.09 %: the monitor-unit error
    follows where the lamps fall on the grid, so the default is held to its requirement, the
    same light at two sizes well under the threshold, not to a figure of one pair of maps.)

    The error is not of the low-pass kind: a lamp smaller than a target pixel keeps its power
    but moves to the pixel's centre, shifting its whole cosine lobe by up to half a pixel,
    and the dark normals whose horizon crosses a lamp feel that most. Measured as the
    monitor measures change, 64 (enough for 0.3 % of max E) is not enough: the same light
    compared at two sizes (256 and 100 rows) read 0.020, a false relight at the 2 %
    threshold. 128 is the smallest height under 0.3 % in the monitor's units on both maps,
    and is the default; the same comparisons then read at most 0.006. Where the lamps do not
    move the two maps' errors are the same and cancel (3 % pixel noise reads 0.0025 at 64
    and at 128 alike). On ``shared/data/envmaps`` at 128 (the two 128-row maps are used as
    they are): the 1k indoor maps 0.04-0.06 % of max E, 0.09-0.56 % in the monitor's units;
    the outdoor sun of rooitou_park 0.17 % and 2.4 %: 128 rows place a sun only to 0.7 deg.

    Parameters
    ----------
    threshold : float
        Relative change above which the light counts as changed (default 0.02: 2 % in
        irradiance, near the 1-2 % Weber fraction of a just-visible step in luminance).
    floor : float
        Fraction of the mean irradiance below which a normal's own irradiance no longer sets
        the scale (default 0.1).
    height : int
        Common height the maps are compared at (default 128, see above).
    normals : (K, 3) float array, optional
        Unit normals, world frame; default ``fibonacci_normals(256)``.
    """

    def __init__(self, threshold=0.02, floor=0.1, height=MONITOR_HEIGHT, normals=None):
        self.threshold = check_number(threshold, "threshold", 0)
        self.floor = check_number(floor, "floor", 0)
        self.height = check_int(height, "height", 1)
        self.normals = (fibonacci_normals(256) if normals is None else
                        check_array("normals", normals, (None, 3), finite=True)
                        .astype(np.float32))
        self._reference = None  # the last map that triggered a relight, reduced
        self._reference_y = None  # (height, its irradiance luminance at that height)
        self._tables = {}  # height -> IrradianceTable at self.normals

    def _luminance(self, env, h):
        """Y(E) at :attr:`normals` of ``env`` brought to ``h`` rows: (K,) float64."""
        if h not in self._tables:
            self._tables[h] = IrradianceTable(h, self.normals)
        return self._tables[h].luminance(_reduce(env, h))

    def change(self, previous, current):
        """Compare two maps.

        Parameters
        ----------
        previous, current : (H, 2H, 3) float arrays, scene-linear RGB, world frame; finite.
            The sizes may differ.

        Returns
        -------
        LightChange
            A previous map that is black everywhere gives 0 when ``current`` is black too and
            ``inf`` otherwise.
        """
        previous = check_envmap(check_array("previous", previous, (None, None, 3), finite=True),
                                "previous")
        current = check_envmap(check_array("current", current, (None, None, 3), finite=True),
                               "current")
        h = min(self.height, previous.shape[0], current.shape[0])
        return self._verdict(self._luminance(previous, h), self._luminance(current, h))

    def _verdict(self, y_prev, y_cur):
        """LightChange from the luminance of irradiance at :attr:`normals`, (K,) each."""
        scale = np.maximum(y_prev, self.floor * y_prev.mean())
        diff = np.abs(y_cur - y_prev)
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(scale > 0, diff / scale, np.where(diff > 0, np.inf, 0.0))
        worst = int(np.argmax(rel))
        value = float(rel[worst])
        normal = self.normals[worst].copy()
        normal.flags.writeable = False  # the verdict is frozen, its array too
        return LightChange(value, normal, value > self.threshold, self.threshold)

    def update(self, env):
        """Judge a new map against the last one that triggered a relight.

        The first call has nothing to compare with: it returns ``changed=True`` with
        ``relative_change=inf`` and a NaN ``worst_normal``, and keeps ``env`` and its
        irradiance (the table of its height is built then, not at the next map). Later calls
        keep ``env`` as the new reference only when it is judged changed, so a slow drift is
        caught once it adds up to the threshold.

        Parameters
        ----------
        env : (H, 2H, 3) float array, scene-linear RGB, world frame; finite.

        Returns
        -------
        LightChange
        """
        env = check_envmap(check_array("env", env, (None, None, 3), finite=True))
        # Keep only the reduced map: all later comparisons happen at or below this height.
        reduced = _reduce(env, min(self.height, env.shape[0]))
        if self._reference is None:
            # Its irradiance now (the first map of a height also builds the table, 0.15-0.4 s):
            # this map is relit anyway, and the next one is then compared in ~1 ms.
            h = reduced.shape[0]
            self._reference, self._reference_y = reduced, (h, self._luminance(reduced, h))
            none = np.full(3, np.nan, np.float32)
            none.flags.writeable = False
            return LightChange(math.inf, none, True, self.threshold)
        h = min(self._reference.shape[0], reduced.shape[0])
        # The reference's irradiance is computed once, not at every comparison with it.
        if self._reference_y is None or self._reference_y[0] != h:
            self._reference_y = (h, self._luminance(self._reference, h))
        y_cur = self._luminance(reduced, h)
        result = self._verdict(self._reference_y[1], y_cur)
        if result.changed:
            self._reference = reduced
            self._reference_y = (h, y_cur) if h == reduced.shape[0] else None
        return result

    def reset(self):
        """Forget the reference map: the next :meth:`update` counts as the first."""
        self._reference = self._reference_y = None


def _reduce(env, h):
    """:func:`downsample_area` of a float32 map to ``h`` rows: a new array. A map of ``h``
    rows already is copied, not multiplied by weights that are then exactly 1 and 0 (the
    same values; the product costs ~3 ms at 128 rows)."""
    return downsample_area(env, h) if env.shape[0] != h else env.copy()
