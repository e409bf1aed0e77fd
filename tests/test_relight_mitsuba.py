"""External check: our per-vertex radiance against Mitsuba 3's direct lighting (truth extra)."""

import numpy as np
import pytest

from ar_relight.core.equirect import pixel_directions
from ar_relight.evaluate import ground_truth, sample_vertices
from ar_relight.prt.mesh import load_mesh
from ar_relight.prt.precompute import precompute
from ar_relight.relight.exact import ExactRelighter
from ar_relight.relight.paper import GridRelighter

from conftest import mitsuba_or_skip


def _rel(a, b):
    return float(np.sqrt(((a - b) ** 2).sum() / (b**2).sum()))


@pytest.mark.truth
def test_mitsuba_agrees_with_the_ground_truth_and_with_our_shading():
    mitsuba_or_skip()
    from ar_relight.bench.mitsuba_check import vertex_radiance

    m = load_mesh("torus_knot")
    tr = precompute(m).transfer
    rows = sample_vertices(len(m.vertices), 64, 1)
    h = 128
    d = pixel_directions(h)
    s = np.array([0.5, 0.3, 0.8]) / np.linalg.norm([0.5, 0.3, 0.8])
    # Smooth at the pixel scale (a cos^8 lobe over 1.4-degree pixels), so Mitsuba's bilinear
    # reading of the map and our piecewise-constant one differ by under 0.5 %.
    env = ((1 + 20 * np.clip(d @ s, 0, 1) ** 8 + 0.3 * (d[..., 2] + 1))[..., None]
           * np.array([1.0, 0.9, 0.8])).astype(np.float32)
    mit, se = vertex_radiance(m.vertices, m.faces, m.normals, m.albedo[0], env, rows=rows,
                              spp=8192)
    ok = np.isfinite(mit[:, 0])
    assert ok.mean() > 0.85  # vertices whose ray lands on a neighbouring face first are left out
    noise = float(np.sqrt((se[ok] ** 2).sum() / (mit[ok] ** 2).sum()))  # measured ~0.8 %
    truth = ground_truth(m.vertices, m.faces, m.normals, m.albedo, env, rows=rows)[ok]
    exact = ExactRelighter(tr, m.normals, m.albedo, rows=rows).relight(env)[ok]
    grid = GridRelighter(tr, m.normals, m.albedo).relight(env)[rows][ok]
    # Two independent renderers: sampling noise (3 sigma) and the map's reading.
    assert _rel(truth, mit[ok]) < 3 * noise + 0.005
    # Ours add their own discretisation on top: texel-centre visibility and the map at 64
    # rows (exact), and the grid's interpolation, measured at 0.5-1.5 % on smooth maps.
    assert _rel(exact, mit[ok]) < 3 * noise + 0.015
    assert _rel(grid, mit[ok]) < 3 * noise + 0.02
