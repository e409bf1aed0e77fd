"""The support plane's transfer and the shadow ratio, against an analytic occluder."""

import numpy as np
import pytest

from ar_relight.core.equirect import pixel_solid_angles
from ar_relight.core.errors import InputError
from ar_relight.prt.plane import plane_grid, rests_on_table, support_plane
from ar_relight.relight.shadow import ShadowRatio


def _disc(radius, height, segments=128):
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    rim = np.c_[radius * np.cos(ang), radius * np.sin(ang), np.full(segments, height)]
    verts = np.vstack([[0.0, 0.0, height], rim]).astype(np.float32)
    faces = np.array([[0, 1 + i, 1 + (i + 1) % segments] for i in range(segments)])
    return verts, faces


def test_plane_grid_covers_the_shadow_reach():
    obj = np.array([[0.0, 0.0, 0.0], [0.1, 0.1, 0.05]], np.float32)
    v, f = plane_grid(obj, n=8)
    assert v.shape == (64, 3) and f.shape == (2 * 49, 3)
    assert np.all(v[:, 2] == 0)
    # Reach: half the footprint plus the height over tan(20 deg).
    reach = 0.05 + 0.05 / np.tan(np.radians(20))
    assert v[:, 0].max() - 0.05 == pytest.approx(reach, rel=1e-5)
    # Faces counter-clockwise seen from +Z.
    tri = v[f]
    assert np.all(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2] > 0)
    with pytest.raises(InputError, match=r"plane vertices.*1"):
        plane_grid(obj, n=1)


def test_rests_on_table():
    v = np.array([[0, 0, 0.0], [0, 0, 0.1]])
    assert rests_on_table(v)
    assert not rests_on_table(v + [0, 0, 0.05])


def test_disc_shadow_under_uniform_sky():
    # A disc of angular radius theta seen from the point below its centre blocks sin^2(theta)
    # of a uniform sky's irradiance (the cosine-weighted solid angle of a cap, over pi).
    # theta = 45 deg: ratio 0.5. The 64 x 64 hemisphere's texels are ~2.8 deg: the rim's
    # texels are half in, half out, which moves the ratio by ~ 2 x 2.8/57 x sin(2 theta)/2.
    verts, faces = _disc(0.05, 0.05)
    plane = support_plane(verts, faces, n=9)
    env = np.ones((64, 128, 3), np.float32)
    ratio = ShadowRatio(plane).ratio(env)
    centre = np.argmin(np.linalg.norm(plane.vertices[:, :2], axis=1))
    assert np.linalg.norm(plane.vertices[centre, :2]) < 1e-6
    assert ratio[centre] == pytest.approx(0.5, abs=0.03)
    assert np.all((ratio >= 0) & (ratio <= 1))
    # Further from the centre the disc covers less of the sky.
    far = np.argmax(np.linalg.norm(plane.vertices[:, :2], axis=1))
    assert ratio[far] > ratio[centre]


def test_shadow_follows_a_point_light():
    # One bright pixel at the zenith: directly below the disc is dark, outside it is lit.
    verts, faces = _disc(0.05, 0.05)
    plane = support_plane(verts, faces, n=11)
    env = np.full((64, 128, 3), 1e-3, np.float32)
    env[0, :] = 1e4 / pixel_solid_angles(64)[0, 0] * 1e-3  # the zenith row
    ratio = ShadowRatio(plane).ratio(env)
    r = np.linalg.norm(plane.vertices[:, :2], axis=1)
    assert np.all(ratio[r < 0.03] < 0.05)
    assert np.all(ratio[r > 0.07] > 0.95)
