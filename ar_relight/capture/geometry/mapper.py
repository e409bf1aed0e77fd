"""The inverse mapping of a probe photo (shared by every geometry but ``equirect``), and the
mapper that holds it as sparse matrices.

Inverse mapping
---------------
Each map pixel is split into 4 x 4 sub-samples (solid-angle weighted); each is projected into
the photo and read bilinearly from the radiance box-averaged over about half a map pixel at
the photo's finest angular resolution (as ``capture.panorama`` does for the rig), weighted by
where the photo sees it best (lens overlaps blend). A map pixel is a lower bound if any pixel
it read was. A geometry describes a photo as a :class:`Source`: its size, its finest angular
step and ``views(d)``, which says where each sub-sample direction lands in the photo and how
much it is trusted there. What no sub-sample saw is filled (``geometry.holes``).

Mappers
-------
None of this depends on the photo's values, only on its size, the map's height and the
settings, image circles included. :meth:`Geometry.mapper` does it once (as
``capture.panorama.build_operator`` does for the rig): the bilinear reads of every
sub-sample, divided by each map pixel's weight, are one float32 sparse matrix; the hole
filling a second one on the map; the lower bounds the matrix's pattern as booleans.
``mapper.apply(radiance, lower)`` is then the box filter, two sparse products and the
table's sum (1..12 ms for photos up to 640 x 480 or a 512 px ball at 32..128 rows, against
0.01..2 s for the mapping itself). :meth:`Geometry.to_envmap` makes a mapper and applies it;
``to_envmap_reference`` keeps the sub-sample by sub-sample NumPy version the mappers are
tested against (equal to float32 rounding, masks identical, :func:`inverse_map`).
"""

import copy
from dataclasses import dataclass

import numpy as np

from ar_relight.capture.geometry.base import GeometryResult, check_photo
from ar_relight.capture.geometry.holes import add_table, fill_operator, fill_report, table_weights
from ar_relight.core.equirect import pixel_solid_angles, uv_to_direction
from ar_relight.core.errors import InputError

#: Sub-samples per map pixel side (as the rig's panorama).
SUBSAMPLES = 4


def smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)

def _subsamples(height, s=SUBSAMPLES):
    """Sub-samples of every map pixel: directions (n, 3), solid-angle weights (n,) (~ sin
    theta) and their map pixel (n,) int64, n = 2 H^2 s^2."""
    w = 2 * height
    o = (np.arange(s) + 0.5) / s
    u = (np.arange(w)[:, None] + o).ravel() / w
    v = (np.arange(height)[:, None] + o).ravel() / height
    d = uv_to_direction(u[None, :], v[:, None]).reshape(-1, 3)
    weight = np.repeat(np.sin(np.pi * v), w * s)
    pix = (np.arange(height * s)[:, None] // s * w + np.arange(w * s)[None, :] // s).ravel()
    return d, weight, pix


def box_size(pixel_rad, height):
    """Box-average width (photo pixels) that keeps a box at most half a map pixel wide where
    the photo is finest (``pixel_rad`` radians per photo pixel); odd, so that the box is
    centred on its pixel (an even box shifts the photo by half a pixel)."""
    k = max(1, int(0.5 * (np.pi / height) / pixel_rad))
    return k if k % 2 else k - 1


def _corners(h, w, x, y):
    """Bilinear read positions in an (h, w) image, clamped: x0, y0, x1, y1 (int64) and the
    fractions fx, fy (float64) of x1, y1."""
    x = np.clip(x, 0.0, w - 1.0)
    y = np.clip(y, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), max(w - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.int64), max(h - 2, 0))
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    return x0, y0, x1, y1, x - x0, y - y0


def _read(img, low, x, y):
    """Bilinear read of img (H, W, C) at float positions, clamped; and whether any of the four
    pixels read is flagged in ``low`` (H, W) bool."""
    x0, y0, x1, y1, fx, fy = _corners(*img.shape[:2], x, y)
    fx, fy = fx[:, None], fy[:, None]
    val = ((img[y0, x0] * (1 - fx) + img[y0, x1] * fx) * (1 - fy)
           + (img[y1, x0] * (1 - fx) + img[y1, x1] * fx) * fy)
    flag = low[y0, x0] | low[y0, x1] | low[y1, x0] | low[y1, x1]
    return val, flag


def _box(radiance, lower, k):
    """The photo box-averaged over k x k pixels (edges replicated) and its lower-bound mask
    grown by the same box."""
    if k == 1:
        return radiance, lower
    import cv2

    img = cv2.blur(radiance, (k, k), borderType=cv2.BORDER_REPLICATE)
    low = cv2.dilate(lower.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
    return img, low


@dataclass(frozen=True)
class Source:
    """One photo as the inverse mapping reads it: its (h, w), ``views(d)`` (see
    :func:`inverse_map`) and its finest angular step (radians per pixel)."""

    shape: tuple
    views: object
    pixel_rad: float


@dataclass
class Sums:
    """Weighted sums of one or more photos over map pixels (flattened H x 2H)."""

    height: int
    num: np.ndarray
    den: np.ndarray
    lower: np.ndarray
    box_px: list

    def __iadd__(self, other):
        self.num += other.num
        self.den += other.den
        self.lower |= other.lower
        self.box_px += other.box_px
        return self


def inverse_map(radiance, lower, height, views, pixel_rad):
    """Sum the photo into map pixels. ``views(d)`` gives, for sub-sample directions d (n, 3),
    a list of (x, y, weight, gain) arrays (n,): photo positions, how much the photo is
    trusted there (0: not seen) and a factor on the value read (1 / reflectance). The
    reference (pure NumPy) of :func:`build_mapper`."""
    k = box_size(pixel_rad, height)
    img, low = _box(radiance, lower, k)
    d, wt, pix = _subsamples(height)
    n = 2 * height * height
    num, den = np.zeros((n, 3)), np.zeros(n)
    flagged = np.zeros(n, bool)
    for x, y, w, gain in views(d):
        ok = np.flatnonzero((w > 0) & np.isfinite(x) & np.isfinite(y))
        val, flag = _read(img, low, x[ok], y[ok])
        ww = wt[ok] * w[ok]
        for c in range(3):
            num[:, c] += np.bincount(pix[ok], ww * gain[ok] * val[:, c], minlength=n)
        den += np.bincount(pix[ok], ww, minlength=n)
        flagged |= np.bincount(pix[ok], flag, minlength=n) > 0
    return Sums(height, num, den, flagged, [k])


def build_mapper(name, s, height, sources, notes=(), reasons=(), exclude=None,
                 extra=None, table_albedo=None):
    """The :class:`GeometryMapper` of photos read as ``sources`` (list of :class:`Source`):
    the entries of :func:`inverse_map`'s bilinear reads as one sparse matrix (photo pixels
    side by side in columns), each row divided by its weight, and the fills of
    :meth:`Geometry._finish` as operators."""
    import scipy.sparse as sp

    d, wt, pix = _subsamples(height)
    n = 2 * height * height
    rows, cols, vals = [], [], []
    den = np.zeros(n)
    boxes, offset = [], 0
    for src in sources:
        h, w = src.shape
        boxes.append(box_size(src.pixel_rad, height))
        for x, y, wv, gain in src.views(d):
            ok = np.flatnonzero((wv > 0) & np.isfinite(x) & np.isfinite(y))
            x0, y0, x1, y1, fx, fy = _corners(h, w, x[ok], y[ok])
            ww = wt[ok] * wv[ok]
            g = ww * gain[ok]
            # Every corner is kept, with weight 0 too: a lower bound spreads through any
            # pixel read, as in _read.
            for yy, xx, b in ((y0, x0, (1 - fx) * (1 - fy)), (y0, x1, fx * (1 - fy)),
                              (y1, x0, (1 - fx) * fy), (y1, x1, fx * fy)):
                rows.append(pix[ok])
                cols.append(offset + yy * w + xx)
                vals.append(g * b)
            den += np.bincount(pix[ok], ww, minlength=n)
        offset += h * w
    a = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n, offset)).tocsr()  # sums duplicates, keeps explicit zeros
    del rows, cols, vals
    holes = den <= 0
    a.data *= np.repeat(np.where(holes, 0.0, 1.0 / np.where(holes, 1.0, den)), np.diff(a.indptr))
    a = a.astype(np.float32)
    reads = sp.csr_matrix((np.ones(a.nnz, bool), a.indices, a.indptr), shape=a.shape,
                          copy=False)
    holes = holes.reshape(height, 2 * height)
    if exclude is not None:
        holes &= ~exclude
    fill_rows, fill = fill_operator(holes, exclude)
    omega = pixel_solid_angles(height)
    notes = list(notes)
    filled, stats = fill_report(name, s, holes, exclude, reasons, notes, boxes, extra, omega)
    table = None if table_albedo is None else (float(table_albedo), exclude,
                                               table_weights(height))
    return GeometryMapper(name, height, tuple(tuple(x.shape) for x in sources), tuple(boxes),
                          a, reads, fill_rows, fill, holes, filled, omega, stats,
                          tuple(notes), table)


def _check_shape(mapper, index, radiance):
    h, w = mapper.shapes[index]
    if radiance.shape[:2] != (h, w):
        what = "radiance" if len(mapper.shapes) == 1 else f"photos[{index}]"
        raise InputError(what, f"the {mapper.geometry} mapper was made for {w}x{h} photos, "
                               f"got {radiance.shape[1]}x{radiance.shape[0]}")


@dataclass(frozen=True, eq=False)
class GeometryMapper:
    """A geometry's inverse mapping for photos of one size, made once
    (:meth:`Geometry.mapper`) and applied to every photo of a fixed probe camera: a box
    filter, a sparse matrix product, the hole filling as a second small product and the
    lower bounds as a boolean sparse product. :meth:`Geometry.to_envmap` goes through it.

    Attributes
    ----------
    geometry : str; height : int, the map's rows H.
    shapes : tuple of (h, w), the photos' sizes (two for a mirror-ball pair).
    boxes : tuple of int, each photo's box-average width (pixels).
    matrix : (2 H^2, sum h w) float32 CSR, map pixel ← box-averaged photo pixels (photos side
        by side); rows sum to 1, empty for holes.
    reads : the same pattern as bool (it shares ``matrix``'s index arrays): which photo pixels
        each map pixel reads, zero weights included.
    fill_rows : (F,) int64 flat map pixels filled; fill : (F, 2 H^2) float32 CSR.
    holes, filled : (H, 2H) bool (see :class:`GeometryResult`).
    omega : (H, 2H) float64 pixel solid angles.
    stats : dict, the results' stats but ``lower_fraction`` (and the table's radiance).
    notes : tuple of str; table : None or (albedo, below (H, 2H) bool, cos weights (H, 2H)).
    """

    geometry: str
    height: int
    shapes: tuple
    boxes: tuple
    matrix: object
    reads: object
    fill_rows: np.ndarray
    fill: object
    holes: np.ndarray
    filled: np.ndarray
    omega: np.ndarray
    stats: dict
    notes: tuple
    table: object = None

    @property
    def nbytes(self):
        """Bytes held: the matrices (``reads`` adds only its bool values), masks and tables."""
        m, f = self.matrix, self.fill
        return int(m.data.nbytes + m.indices.nbytes + m.indptr.nbytes + self.reads.data.nbytes
                   + f.data.nbytes + f.indices.nbytes + f.indptr.nbytes
                   + self.fill_rows.nbytes + self.holes.nbytes + self.filled.nbytes
                   + self.omega.nbytes + (0 if self.table is None else
                                          self.table[1].nbytes + self.table[2].nbytes))

    def apply(self, radiance, lower=None):
        """One photo → GeometryResult (as :meth:`Geometry.to_envmap`).

        Parameters
        ----------
        radiance : (h, w, 3) float array, scene-linear RGB (relative units), finite, of the
            size the mapper was made for (InputError otherwise).
        lower : (h, w) bool or None, pixels clipped in every exposure.
        """
        return self.apply_photos([(radiance, lower)])

    def apply_photos(self, photos):
        """Photos [(radiance, lower), ...], one per ``shapes`` entry, → GeometryResult."""
        if len(photos) != len(self.shapes):
            raise InputError("photos", f"the {self.geometry} mapper takes {len(self.shapes)} "
                                       f"photo(s), got {len(photos)}")
        checked = []
        for i, (radiance, lower) in enumerate(photos):
            radiance, lower = check_photo(radiance, lower)
            _check_shape(self, i, radiance)
            checked.append((radiance, lower))
        return self._apply(checked)

    def _apply(self, photos):
        """Checked photos → GeometryResult."""
        imgs, lows = [], []
        for (radiance, lower), k in zip(photos, self.boxes, strict=True):
            img, low = _box(radiance, lower, k)
            imgs.append(img.reshape(-1, 3))
            lows.append(low.ravel())
        src = imgs[0] if len(imgs) == 1 else np.concatenate(imgs)
        low = lows[0] if len(lows) == 1 else np.concatenate(lows)
        env = np.asarray(self.matrix @ src, np.float32)
        if self.fill_rows.size:
            env[self.fill_rows] = self.fill @ env
        h = self.height
        env = env.reshape(h, 2 * h, 3)
        lw = np.asarray(self.reads @ low, bool).reshape(h, 2 * h) & ~self.holes
        stats = copy.deepcopy(self.stats)  # each result its own (callers may edit theirs)
        stats["lower_fraction"] = float(self.omega[lw].sum() / (4 * np.pi))
        res = GeometryResult(env, lw, self.filled.copy(), stats, list(self.notes))
        if self.table is not None:
            albedo, below, cos = self.table
            add_table(res, self.geometry, below, cos, self.omega, albedo)
        return res
