"""What a probe photo does not see: the holes' fill, the table below an upward fisheye, and
the report of both.

Map pixels no sub-sample saw (a mirror ball's blind spot and the camera's reflection, the ring
a fisheye under 180 deg misses) get the mean of their neighbours over the sphere, growing
inwards (:func:`fill_from_neighbours`, and :func:`fill_operator` as a sparse operator for the
mappers), and are reported (``GeometryResult.filled`` and ``stats["filled"]``, one log line
per region). The lower hemisphere of ``fisheye-up`` is no hole but a model: a diffuse table lit
by the captured upper hemisphere (:func:`add_table`).

Arrays are maps in ``core.equirect``'s layout: (H, 2H) per pixel, world frame, Z up.
"""

import numpy as np

from ar_relight.capture.panorama import map_neighbours
from ar_relight.core.equirect import REC709_LUMINANCE, pixel_directions, pixel_solid_angles


def fill_from_neighbours(env, holes, exclude=None):
    """Give each hole pixel the mean of its seen 8-neighbours (wrapping in u), growing
    inwards until every hole that touches seen pixels is filled.

    Parameters
    ----------
    env : (H, 2H, C) float array; holes : (H, 2H) bool; exclude : (H, 2H) bool or None,
        pixels neither filled nor used as neighbours.

    Returns
    -------
    (H, 2H, C) float32 copy.
    """
    out = np.asarray(env, np.float64).copy()
    exclude = np.zeros(holes.shape, bool) if exclude is None else exclude
    valid = ~holes & ~exclude
    todo = holes & ~exclude
    h = out.shape[0]
    while todo.any():
        s = np.zeros_like(out)
        c = np.zeros(holes.shape)
        for di in (-1, 0, 1):
            lo, hi = max(0, -di), min(h, h - di)  # rows i whose neighbour i + di exists
            for dj in (-1, 0, 1):
                if di == dj == 0:
                    continue
                v = np.roll(valid[lo + di:hi + di], -dj, axis=1)
                s[lo:hi] += np.roll(out[lo + di:hi + di], -dj, axis=1) * v[..., None]
                c[lo:hi] += v
        front = todo & (c > 0)
        if not front.any():
            break
        out[front] = s[front] / c[front][:, None]
        valid |= front
        todo &= ~front
    return out.astype(np.float32)


def _region_note(name, what, mask, omega):
    """One log line: what was filled, its share of the sphere and where (its mean
    direction)."""
    share = float(omega[mask].sum() / (4 * np.pi))
    d = (pixel_directions(mask.shape[0])[mask] * omega[mask][:, None]).sum(axis=0)
    az = round(float(np.degrees(np.arctan2(d[1], d[0])))) % 360
    el = np.degrees(np.arctan2(d[2], np.hypot(d[0], d[1])))
    return share, (f"{name}: {what}: {share:.1%} of the sphere around azimuth {az:.0f} deg, "
                   f"elevation {el:.0f} deg")


def fill_report(name, s, holes, exclude, reasons, notes, box_px, extra, omega):
    """What the fills of a geometry cover (it depends on the geometry alone): the filled mask
    (H, 2H) bool and the result's stats (``lower_fraction`` None, set per photo); notes
    appended to ``notes``. ``reasons``: list of (label, (H, 2H) bool zone) naming why pixels
    in a zone are holes; holes outside every zone are "unseen"."""
    filled_by = {}
    left = holes.copy()
    for label, zone in reasons:
        part = left & zone
        left &= ~zone
        if part.any():
            share, line = _region_note(name, f"{label}, filled from its neighbours", part,
                                       omega)
            filled_by[label] = share
            notes.append(line)
    if left.any():
        share, line = _region_note(name, "unseen, filled from its neighbours", left, omega)
        filled_by["unseen"] = share
        notes.append(line)
    filled = holes if exclude is None else holes | exclude
    stats = {"geometry": name, "settings": dict(s),
             "filled_fraction": float(omega[filled].sum() / (4 * np.pi)),
             "filled": filled_by, "lower_fraction": None, "box_px": list(box_px)}
    stats.update(extra or {})
    return filled, stats


def table_weights(height):
    """(H, 2H) float64: each map pixel's share of the irradiance from above at +Z
    (cos theta x solid angle, 0 below the horizon)."""
    z = pixel_directions(height)[..., 2]
    return np.where(z > 0, z, 0.0) * pixel_solid_angles(height)


def add_table(res, name, below, cos, omega, albedo):
    """Model the lower hemisphere (``below``, (H, 2H) bool) of ``res`` as a diffuse table of
    ``albedo`` lit by the map above (``cos``: :func:`table_weights`), in place."""
    e_up = np.tensordot(cos, res.env.astype(np.float64), axes=([0, 1], [0, 1]))
    table = albedo / np.pi * e_up
    res.env[below] = table.astype(np.float32)
    if res.lower[~below].any():  # the table's light is a lower bound where the sky's is
        res.lower[below] = True
    share = float(omega[below].sum() / (4 * np.pi))
    res.stats["filled"]["table"] = share
    res.stats["table_radiance"] = table.tolist()
    res.notes.append(f"{name}: lower hemisphere ({share:.0%} of the sphere) modelled "
                     f"as the table: albedo {albedo:.2f} / pi x the irradiance "
                     f"from above = {float(table @ REC709_LUMINANCE):.4g} (luminance)")


def fill_operator(holes, exclude):
    """:func:`fill_from_neighbours` as a sparse operator on the map.

    Returns
    -------
    rows : (F,) int64, the flat map pixels it fills (holes it reaches), ascending.
    matrix : (F, 2 H^2) float32 CSR, their values as weights (>= 0, rows sum to 1) of the
        seen pixels: each front's mean of its known neighbours, composed front by front.
    """
    import scipy.sparse as sp

    h = holes.shape[0]
    n = holes.size
    exclude = np.zeros(holes.shape, bool) if exclude is None else exclude
    valid = (~holes & ~exclude).ravel()
    todo = (holes & ~exclude).ravel()
    done = [np.zeros(0, np.int64)]
    rep = sp.diags(valid.astype(np.float64)).tocsr()  # known pixels in terms of seen ones
    nbr = map_neighbours(h) if todo.any() else None
    while todo.any():
        idx = np.flatnonzero(todo)
        m = nbr[idx] @ sp.diags(valid.astype(np.float64))
        count = np.asarray(m.sum(axis=1)).ravel()
        front = count > 0
        if not front.any():
            break
        t = idx[front]
        new = sp.diags(1.0 / count[front]) @ m[front] @ rep
        rep = (rep + sp.csr_matrix((np.ones(t.size), (t, np.arange(t.size))),
                                   shape=(n, t.size)) @ new).tocsr()
        valid[t] = True
        todo[t] = False
        done.append(t)
    rows = np.sort(np.concatenate(done))
    return rows, rep[rows].astype(np.float32)
