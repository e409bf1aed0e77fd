"""Geometry mappers (capture.geometry.Geometry.mapper): made once per photo size, height and
settings, they give the plain-NumPy reference's map (to_envmap_reference) to float32
rounding, with the same lower-bound and filled masks, stats and notes, for every geometry."""

import numpy as np
import pytest

from ar_relight.capture.geometry import GEOMETRIES
from ar_relight.core.equirect import pixel_directions, sample_bilinear
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.world import probe_photos as pp

U = 2.0 ** -24  # float32 unit roundoff


def _inscribed(shape):
    h, w = shape
    return ((w - 1) / 2, (h - 1) / 2, min(h, w) / 2)


CASES = {
    # name: (photo shape, settings): each with what its mapper must reproduce: a lens blend
    # and an unseen ring (dual 175 deg), the table and a 3 x 3 box filter at 16 rows
    # (fisheye-up), the camera reflection and blind spot (ball), the area resampling.
    "dual-fisheye": ((80, 160), {"yaw_deg": 20.0, "fov_deg": 175.0, "circle": (39.5, 39.5, 40),
                                 "circle_back": (119.5, 39.5, 40)}),
    "fisheye-up": ((120, 160), {"yaw_deg": 20.0, "circle": _inscribed((120, 160))}),
    "mirror-ball": ((128, 128), {"yaw_deg": 20.0, "circle": (63.0, 64.5, 60.0),
                                 "camera_radius_deg": 20.0}),
    "equirect": ((48, 96), {"yaw_deg": 20.0}),
}


def _photo(name, shape, settings, seed):
    """A smooth asymmetric map seen through the geometry, times a random texture (so that
    every weight of the bilinear reads matters), and a lower-bound mask of scattered pixels
    and one clipped blob."""
    rng = np.random.default_rng(seed)
    d = pixel_directions(32)
    base = 1.0 + 0.6 * d[..., 0] + 0.3 * d[..., 1] + 0.25 * d[..., 2] ** 2
    env = np.stack([base, base * (1.1 - 0.2 * d[..., 1]), base * 0.9], -1).astype(np.float32)
    rays = GEOMETRIES[name].rays(shape, **settings)
    seen = np.isfinite(rays[..., 0])
    img = np.zeros(shape + (3,), np.float32)
    img[seen] = sample_bilinear(env, rays[seen])
    img *= rng.uniform(0.2, 3.0, img.shape).astype(np.float32)
    low = rng.random(shape) < 0.005
    low[shape[0] // 3:shape[0] // 3 + 5, shape[1] // 4:shape[1] // 4 + 5] = True
    return img, low


def _bound(mapper):
    """Relative error allowed between the mapper's float32 map and the float64 reference
    rounded to float32. A map pixel is a sum of m >= 0 terms w_i x_i with w_i rounded to
    float32 (relative u each) and summed in float32: within gamma_(m+1) ~ (m + 1) u of the
    exact sum; a filled pixel averages such pixels with f float32 weights, adding (f + 1) u;
    the reference's own rounding to float32 adds u / 2. The table's radiance is a float64
    sum of those pixels, rounded once: within the same bound."""
    if hasattr(mapper, "matrix"):
        m = int(np.diff(mapper.matrix.indptr).max())
        f = int(np.diff(mapper.fill.indptr).max()) if mapper.fill.shape[0] else 0
    else:  # two passes of separable weights (rows, then columns)
        m = int(np.diff(mapper.rows.indptr).max()) + int(np.diff(mapper.cols.indptr).max())
        f = 0
    return (m + f + 3) * U


def _assert_same(got, ref, rtol):
    a, b = got.env.astype(np.float64), ref.env.astype(np.float64)
    assert got.env.dtype == np.float32 and got.env.shape == ref.env.shape
    err = np.abs(a - b)
    worst = float((err / np.maximum(b, 1e-30)).max())
    assert np.all(err <= rtol * b), (worst, rtol)
    np.testing.assert_array_equal(got.lower, ref.lower)
    np.testing.assert_array_equal(got.filled, ref.filled)
    gs, rs = dict(got.stats), dict(ref.stats)
    if "table_radiance" not in rs:
        assert got.notes == ref.notes
    else:  # the table's note ends with its luminance, to 4 digits: may differ in the last
        assert got.notes[:-1] == ref.notes[:-1]
        assert got.notes[-1].split("=")[0] == ref.notes[-1].split("=")[0]
        # a float64 sum of the map: the same bound
        np.testing.assert_allclose(gs.pop("table_radiance"), rs.pop("table_radiance"),
                                   rtol=rtol, atol=0)
    assert gs == rs


@pytest.mark.parametrize("height", [16, 32])
@pytest.mark.parametrize("name", sorted(CASES))
def test_mapper_equals_the_reference(name, height):
    """The mapper, made once, applied to two photos: each equals the reference to the
    float32 bound, masks, stats and notes identical."""
    shape, s = CASES[name]
    mapper = GEOMETRIES[name].mapper(shape, height, **s)
    rtol = _bound(mapper)
    assert rtol < 1e-4
    seen_lower = 0
    for seed in (1, 2):
        img, low = _photo(name, shape, s, seed)
        ref = GEOMETRIES[name].to_envmap_reference(img, low, height, **s)
        got = mapper.apply(img, low)
        _assert_same(got, ref, rtol)
        seen_lower += int(ref.lower.sum())
        # to_envmap goes through the same mapper code.
        via = GEOMETRIES[name].to_envmap(img, low, height, **s)
        np.testing.assert_array_equal(via.env, got.env)
    assert seen_lower > 0  # the masks compared are not all empty
    if name == "dual-fisheye":
        assert ref.stats["filled"]["unseen"] > 0
    if name == "mirror-ball":
        assert set(ref.stats["filled"]) == {"the camera's reflection",
                                            "the blind spot behind the ball"}
    if name == "fisheye-up":
        assert ref.stats["filled"]["table"] == pytest.approx(0.5) and ref.lower[
            pixel_directions(height)[..., 2] < 0].all()
        assert mapper.boxes == ((3,) if height == 16 else (1,))  # a 3 x 3 box is reproduced


@pytest.mark.parametrize("name", ["mirror-ball", "fisheye-up"])
def test_circles_found_once_then_given(name):
    """to_envmap with the circle left to be found equals the mapper made with the circle
    find_circles gives (what a live probe keeps from its first photo); the result says the
    setting was not given and which circle was used, as the reference does."""
    from ar_relight.world.room import default_states, render_room

    g = GEOMETRIES[name]
    env = render_room(default_states()[0], 64)
    photo = (pp.render_mirror_ball(env, 160, 60, yaw_deg=0) if name == "mirror-ball"
             else pp.render_fisheye_up(env, 160, yaw_deg=30))
    with pytest.raises(ParameterError, match="circle"):
        g.mapper(photo.radiance.shape, 16)
    s = g.find_circles(photo.radiance, "probe.exr")
    np.testing.assert_allclose(s["circle"], photo.circles[0], atol=0.5)  # see find_circle
    got = g.mapper(photo.radiance.shape, 16, **s).apply(photo.radiance)
    res = g.to_envmap(photo.radiance, None, 16, where="probe.exr")
    np.testing.assert_array_equal(res.env, got.env)
    assert res.stats["settings"]["circle"] is None and res.stats["circles"] == [s["circle"]]
    ref = g.to_envmap_reference(photo.radiance, None, 16, where="probe.exr")
    if name == "mirror-ball":
        assert res.notes[0].startswith("mirror-ball: ball found in probe.exr")
        assert res.notes == ref.notes and res.stats == ref.stats


def test_mirror_ball_pair_equals_the_reference():
    g = GEOMETRIES["mirror-ball"]
    shape, s = CASES["mirror-ball"]
    a, la = _photo("mirror-ball", shape, s, 3)
    s_b = dict(s, yaw_deg=s["yaw_deg"] + 90.0)
    b, lb = _photo("mirror-ball", shape, s_b, 4)
    mapper = g.pair_mapper(shape, shape, 16, 90.0, circle_b=s["circle"], **s)
    ref = g.to_envmap_pair_reference(a, la, b, lb, 16, 90.0, circle_b=s["circle"], **s)
    _assert_same(mapper.apply_photos([(a, la), (b, lb)]), ref, _bound(mapper))
    res = g.to_envmap_pair(a, la, b, lb, 16, 90.0, circle_b=s["circle"], **s)
    assert not res.filled.any() and res.notes == ref.notes
    with pytest.raises(InputError, match="takes 2 photo"):
        mapper.apply(a, la)


def test_mapper_refuses_another_photo_size():
    shape, s = CASES["fisheye-up"]
    mapper = GEOMETRIES["fisheye-up"].mapper(shape, 16, **s)
    with pytest.raises(InputError) as e:
        mapper.apply(np.zeros((60, 80, 3), np.float32))
    assert str(e.value) == ("radiance: the fisheye-up mapper was made for 160x120 photos, "
                            "got 80x60")
    with pytest.raises(InputError, match="2:1"):
        GEOMETRIES["equirect"].mapper((40, 60), 16)
    with pytest.raises(ParameterError, match="ProbeCapture"):
        GEOMETRIES["rig"].mapper((40, 80), 16)
    assert 0 < mapper.nbytes < 2**20
