"""Probe geometries (capture.geometry) against physically rendered probe photos
(world.probe_photos, written independently from the cameras' geometry).

Targets (the light probes' accuracy, BENCHMARKS.md): luminance of irradiance at 256 Fibonacci
normals within 2 % median and 5 % max of the truth; the brightest source's power within
10 %; a mirror ball's per-pixel radiance within 5 % median away from its blind spot. Maps
are 64 rows (2.8 deg pixels), photos 192..256 px: a few seconds each.
"""

import numpy as np
import pytest

from ar_relight.capture.geometry import GEOMETRIES, GeometryResult, find_circle
from ar_relight.core.equirect import (
    REC709_LUMINANCE,
    pixel_directions,
    pixel_solid_angles,
    sample_bilinear,
)
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.params import Param
from ar_relight.envmap import downsample_area, read_envmap
from ar_relight.envmap.monitor import fibonacci_normals, irradiance
from ar_relight.world import probe_photos as pp
from ar_relight.world.room import default_states, render_room

from conftest import SHARED_DATA

H = 64
NORMALS = fibonacci_normals(256)


@pytest.fixture(scope="module")
def room():
    """The asymmetric room: one lamp at azimuth -43 deg, elevation 27 deg; a window at +Y."""
    return render_room(default_states()[0], 128)


@pytest.fixture(scope="module")
def grace():
    path = SHARED_DATA / "envmaps" / "ict_grace_256x128.hdr"
    if not path.is_file():
        pytest.skip(f"shared test data not present at {path}")
    return read_envmap(path)


def _smooth(h=32):
    """A smooth, colourful, asymmetric map (no convention looks right by chance)."""
    d = pixel_directions(h)
    base = 1.0 + 0.6 * d[..., 0] + 0.3 * d[..., 1] + 0.25 * d[..., 2] ** 2
    env = np.stack([base, base * (1.1 - 0.2 * d[..., 1]), base * (0.9 + 0.2 * d[..., 2])], -1)
    return env.astype(np.float32)


def _lum(a):
    return np.asarray(a, np.float64) @ REC709_LUMINANCE


def irradiance_errors(env, truth):
    """|Y(E(n)) / Y(E_truth(n)) - 1| at the 256 normals."""
    return np.abs(_lum(irradiance(env, NORMALS)) / _lum(irradiance(truth, NORMALS)) - 1)


def brightest(env):
    """Direction of the brightest pixel (3,)."""
    y = _lum(env)
    return pixel_directions(env.shape[0])[np.unravel_index(np.argmax(y), y.shape)]


def source_power(env, centre, radius_deg=10.0):
    """Luminous power (luminance x sr) within ``radius_deg`` of ``centre``."""
    d = pixel_directions(env.shape[0])
    cap = d @ centre > np.cos(np.radians(radius_deg))
    return float((_lum(env) * pixel_solid_angles(env.shape[0]))[cap].sum())


def azimuth_deg(d):
    return float(np.degrees(np.arctan2(d[1], d[0])))


def check_truth(env, truth, label, e_med=0.02, e_max=0.05):
    """The three accuracy targets; returns the numbers for the message."""
    e = irradiance_errors(env, truth)
    c = brightest(truth)
    power = source_power(env, c) / source_power(truth, c) - 1
    msg = f"{label}: E median {np.median(e):.4f} max {e.max():.4f}, source power {power:+.4f}"
    assert np.median(e) < e_med and e.max() < e_max, msg
    assert abs(power) < 0.10, msg
    # The brightest source lands where it is (within a pixel and a half).
    assert np.degrees(np.arccos(min(1.0, brightest(env) @ c))) < 1.5 * 180 / H, msg
    return msg


# --- declarations and forward models ------------------------------------------------------

def test_registry_declares_its_settings():
    assert set(GEOMETRIES) == {"equirect", "dual-fisheye", "mirror-ball", "fisheye-up", "rig"}
    for g in GEOMETRIES.values():
        assert g.help and all(isinstance(p, Param) and p.help for p in g.params)
    with pytest.raises(ParameterError, match="table_albedo"):
        GEOMETRIES["mirror-ball"].settings({"table_albedo": 0.3})
    with pytest.raises(ParameterError, match="circle"):
        GEOMETRIES["mirror-ball"].settings({"circle": "12,x,4"})
    assert GEOMETRIES["mirror-ball"].settings({"circle": "1,2,3"})["circle"] == (1.0, 2.0, 3.0)
    with pytest.raises(ParameterError, match="ProbeCapture"):
        GEOMETRIES["rig"].to_envmap(np.zeros((8, 8, 3), np.float32), None, H)


RENDERS = {
    # name: (render(env) -> ProbePhoto, the geometry's settings for that photo)
    "equirect": (lambda env: pp.render_360_equirect(env, 96, yaw_deg=30), {"yaw_deg": 30}),
    "dual-fisheye": (lambda env: pp.render_dual_fisheye(env, 160, yaw_deg=-60), {"yaw_deg": -60}),
    "fisheye-up": (lambda env: pp.render_fisheye_up(env, 160, yaw_deg=30, fov_deg=180),
                   {"yaw_deg": 30}),
    "mirror-ball": (lambda env: pp.render_mirror_ball(env, 160, 64, yaw_deg=30, reflectance=1.0,
                                                      fresnel=False, camera_hides_deg=0),
                    {"yaw_deg": 30, "reflectance": 1.0, "fresnel": "constant"}),
}


def _with_circles(name, photo, settings):
    s = dict(settings)
    if photo.circles:
        s["circle"] = photo.circles[0]
    if name == "dual-fisheye":
        s["circle_back"] = photo.circles[1]
    return s


@pytest.mark.parametrize("name", sorted(RENDERS))
def test_rays_agree_with_the_physical_render(name):
    """The forward model and the independent render see the same direction at each pixel:
    on a smooth map, the pixel's radiance equals the map at its ray. The render averages
    3 x 3 sub-pixels, the lookup takes the centre: on this map (gradient <= 0.6 per radian,
    pixels <= 1.3 deg) they differ by < 0.1 %; a mirrored or turned axis differs by 10 % or
    more. Pixels at a circle's or the ball's edge (partly outside) are left out."""
    env = _smooth()
    render, settings = RENDERS[name]
    photo = render(env)
    s = _with_circles(name, photo, settings)
    rays = GEOMETRIES[name].rays(photo.radiance.shape, **s)
    seen = np.isfinite(rays[..., 0])
    inner = seen.copy()
    for axis in (0, 1):
        for step in (-2, -1, 1, 2):
            inner &= np.roll(seen, step, axis=axis)
    assert inner.sum() > 0.3 * seen.sum()
    want = sample_bilinear(photo.truth, rays[inner])  # fisheye-up: the table below
    got = photo.radiance[inner]
    err = np.abs(got / want - 1)
    assert np.percentile(err, 99) < 0.01, np.percentile(err, 99)


@pytest.mark.parametrize("name", sorted(RENDERS))
def test_round_trip_on_a_smooth_map(name):
    """rays → photo → to_envmap gives the map back where seen. Bilinear reads of a photo of
    a smooth map (measured <= 0.06 % median); the worst pixel (measured 2.2 %) is one the
    ball's camera reflection cuts in part: its seen part's mean differs from the whole
    pixel's by the map's gradient (0.6 / rad) over a degree or two."""
    env = _smooth(64)
    g = GEOMETRIES[name]
    shape = (96, 192) if name in ("equirect", "dual-fisheye") else (160, 160)
    settings = {"yaw_deg": 20.0}
    if name == "mirror-ball":
        settings.update(reflectance=1.0, fresnel="constant")
    rays = g.rays(shape, **settings)
    img = np.where(np.isfinite(rays), 0, 0).astype(np.float32)
    seen = np.isfinite(rays[..., 0])
    img[seen] = sample_bilinear(env, rays[seen])
    res = g.to_envmap(img, None, 32, **settings, **(
        {"circle": ((shape[1] - 1) / 2, (shape[0] - 1) / 2, min(shape) / 2)}
        if name in ("mirror-ball", "fisheye-up") else {}))
    assert isinstance(res, GeometryResult)
    assert res.env.shape == (32, 64, 3) and res.env.dtype == np.float32
    truth = downsample_area(env, 32)
    keep = ~res.filled
    err = np.abs(_lum(res.env) / _lum(truth) - 1)[keep]
    assert np.median(err) < 0.002 and err.max() < 0.03, (np.median(err), err.max())


def test_fisheye_up_orientation_is_pinned():
    """Looking up, yaw 0: the image's top sees +X at the horizon, its right +Y."""
    rays = GEOMETRIES["fisheye-up"].rays((101, 101), fov_deg=180)
    np.testing.assert_allclose(rays[50, 50], [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(rays[0, 50], [1, 0, 0], atol=0.02)
    np.testing.assert_allclose(rays[50, 100], [0, 1, 0], atol=0.02)


# --- against truth --------------------------------------------------------------------------

def _photo_to_map(name, photo, settings):
    s = _with_circles(name, photo, settings)
    return GEOMETRIES[name].to_envmap(photo.radiance, None, H, **s)


TRUTH_CASES = {
    "equirect": (lambda env: pp.render_360_equirect(env, 128, yaw_deg=30), {"yaw_deg": 30}),
    "dual-fisheye": (lambda env: pp.render_dual_fisheye(env, 192, yaw_deg=30),
                     {"yaw_deg": 30}),
    # Finer photo and sub-pixels: the table's light is the whole upper hemisphere's, so a
    # bright source undersampled by the photo shifts every downward normal.
    "fisheye-up": (lambda env: pp.render_fisheye_up(env, 256, yaw_deg=30, supersample=4),
                   {"yaw_deg": 30}),
}


@pytest.mark.parametrize("scene", ["room", "grace"])
@pytest.mark.parametrize("name", sorted(TRUTH_CASES))
def test_against_truth(name, scene, request):
    """Irradiance, source power and position against the map the photo was rendered from
    (for fisheye-up, its truth: the map with the table below the horizon, the table's
    albedo / pi x E_up; every normal is compared)."""
    env = request.getfixturevalue(scene)
    render, settings = TRUTH_CASES[name]
    photo = render(env)
    res = _photo_to_map(name, photo, settings)
    check_truth(res.env, downsample_area(photo.truth, H), f"{name} {scene}")
    if name == "fisheye-up":
        assert res.stats["filled"]["table"] == pytest.approx(0.5)
        assert any("table" in n and "albedo 0.30" in n for n in res.notes)
    else:
        assert res.stats["filled_fraction"] == 0


def _ball_pair(env, yaw=0.0):
    a = pp.render_mirror_ball(env, 256, 100, yaw_deg=yaw)
    b = pp.render_mirror_ball(env, 256, 100, yaw_deg=yaw + 90)
    return a, b


@pytest.mark.parametrize("scene", ["room", "grace"])
def test_mirror_ball_pair_against_truth(scene, request):
    """Two photos 90 deg apart, outlines found in the photos: the whole sphere, within the
    irradiance and source targets (measured with the found outlines 0.20 / 2.95 % room,
    0.26 / 1.76 % Grace, median / max; the outlines within 0.4 px)."""
    env = request.getfixturevalue(scene)
    a, b = _ball_pair(env)
    res = GEOMETRIES["mirror-ball"].to_envmap_pair(a.radiance, None, b.radiance, None, H)
    assert not res.filled.any()
    np.testing.assert_allclose(res.stats["circles"], [a.circles[0], b.circles[0]], atol=0.5)
    check_truth(res.env, downsample_area(env, H), f"ball pair {scene}")


@pytest.mark.parametrize("scene", ["room", "grace"])
def test_mirror_ball_single_photo(scene, request):
    """One photo: the camera's reflection and the blind spot are filled and said; away from
    them per-pixel radiance within 5 % median (measured 0.4 % room, 3 % Grace: its detail
    is finer than the ball's rim resolves); irradiance targets for the normals that do not
    see the blind spot (whose cap, ~37 deg around +X, a normal sees when n.x > -0.6)."""
    env = request.getfixturevalue(scene)
    photo = pp.render_mirror_ball(env, 256, 100, yaw_deg=0)
    res = GEOMETRIES["mirror-ball"].to_envmap(photo.radiance, None, H, circle=photo.circles[0])
    truth = downsample_area(env, H)
    blind = res.stats["filled"]["the blind spot behind the ball"]
    assert 0.05 < blind < 0.15
    assert 0 < res.stats["filled"]["the camera's reflection"] < 0.02
    assert any("blind spot" in n and "azimuth 0 deg" in n for n in res.notes)
    assert any("camera's reflection" in n and "azimuth 180 deg" in n for n in res.notes)
    d = pixel_directions(H)
    assert res.filled[d[..., 0] > 0.95].all() and res.filled[d[..., 0] < -0.995].all()
    away = ~res.filled
    for axis in (0, 1):
        for step in (-2, -1, 1, 2):
            away &= ~np.roll(res.filled, step, axis=axis)
    y = _lum(truth)
    ok = away & (y > 0)
    err = np.abs(_lum(res.env)[ok] / y[ok] - 1)
    assert np.median(err) < 0.05, np.median(err)
    facing_away = NORMALS[:, 0] < -0.6
    e = irradiance_errors(res.env, truth)[facing_away]
    assert np.median(e) < 0.02 and e.max() < 0.05, (np.median(e), e.max())


# --- the convention test --------------------------------------------------------------------

def test_mirror_ball_and_360_camera_agree(room):
    """Two physical photos of the asymmetric room, with nothing about map conventions in
    either: a chrome ball photographed along +X (its outline as measured) and a 360 camera
    turned to yaw 50. Through their geometries they give the same map: the lamp (truly at
    azimuth -43 deg) at the same place in both — a mirrored map would put it at +43 — and
    the same irradiance for the normals that do not see the ball's blind spot. The lamp is
    also where it is with the outline found in the photo."""
    lamp = np.asarray(default_states()[0].lamps[0].centre)
    lamp /= np.linalg.norm(lamp)
    ball = pp.render_mirror_ball(room, 256, 100, yaw_deg=0)
    cam = pp.render_360_equirect(room, 128, yaw_deg=50)
    a = GEOMETRIES["mirror-ball"].to_envmap(ball.radiance, None, H, circle=ball.circles[0])
    found = GEOMETRIES["mirror-ball"].to_envmap(ball.radiance, None, H, where="ball.exr")
    b = GEOMETRIES["equirect"].to_envmap(cam.radiance, None, H, yaw_deg=50)
    for res in (a, b, found):
        assert np.degrees(np.arccos(brightest(res.env) @ lamp)) < 4.0
    assert abs(azimuth_deg(brightest(a.env)) - azimuth_deg(brightest(b.env))) < 3.0
    e = np.abs(_lum(irradiance(a.env, NORMALS)) / _lum(irradiance(b.env, NORMALS)) - 1)
    facing_away = NORMALS[:, 0] < -0.6
    assert np.median(e[facing_away]) < 0.02 and e[facing_away].max() < 0.05
    mirrored = b.env[:, ::-1]
    assert np.degrees(np.arccos(brightest(mirrored) @ lamp)) > 60


# --- circles, errors, lower bounds ------------------------------------------------------------

def test_ball_outline_found(room):
    """Found to a fraction of a pixel: within 0.5 px in centre and radius (measured <= 0.2 px
    on these; <= 0.3 px on the 28 of 40 renders of radius 60..200 px in four rooms whose
    coarse circle is found; the edge estimate's spread across scenes is 0.1 px sd, see
    find_ball), and the radius not biased small as the half-level crossing alone is
    (0.3..0.8 px)."""
    errs = []
    for yaw, r in ((0, 100), (200, 70), (45, 120)):
        photo = pp.render_mirror_ball(room, 256, r, yaw_deg=yaw)
        got = np.array(find_circle(photo.radiance, "ball.png"))
        errs.append(got - photo.circles[0])
        assert np.abs(errs[-1]).max() < 0.5, (yaw, got, photo.circles[0])
    assert abs(np.mean([e[2] for e in errs])) < 0.2, errs


def _map(scene, room):
    if scene == "room":
        return room
    path = SHARED_DATA / "envmaps" / f"{scene}.hdr"
    if not path.is_file():
        pytest.skip(f"shared test data not present at {path}")
    return read_envmap(path)


def _ball_off_centre(env, size, r, yaw, shift):
    """A ball of radius ``r`` px in a (size, size) photo, ``shift`` px (x, y) from its
    centre (rendered centred in a larger photo, then cropped: same lens): (radiance, true
    circle)."""
    sx, sy = shift
    big = size + 2 * max(abs(sx), abs(sy))
    photo = pp.render_mirror_ball(env, big, r, yaw_deg=yaw)
    x0, y0 = (big - size) // 2 + sx, (big - size) // 2 + sy
    cx, cy, _ = photo.circles[0]
    return photo.radiance[y0:y0 + size, x0:x0 + size], (cx - x0, cy - y0, float(r))


@pytest.mark.parametrize("scene, size, r, yaw, shift", [
    ("ict_pisa_256x128", 160, 60, 186, (0, 0)),     # plain walls, small ball
    ("room", 288, 120, 147, (5, 2)),                # plain room: no ball was found
    ("ict_grace_256x128", 288, 120, 101, (0, 0)),   # busy church: no ball was found
])
def test_ball_outline_found_on_hard_photos(scene, size, r, yaw, shift, room):
    """Photos on which the strongest Hough circle is several pixels off or missing (the ball
    fills 75..85 % of the photo, its rim against a busy or a plain background): the outline
    within 0.5 px (measured <= 0.3 px on these; on 76 renders of seven maps, 74 found,
    <= 0.75 px in centre, 0.4 px in radius, the other two refused)."""
    img, truth = _ball_off_centre(_map(scene, room), size, r, yaw, shift)
    got = np.array(find_circle(img, "ball.exr"))
    assert np.abs(got - truth).max() < 0.5, (got, truth)


def test_no_ball_is_one_line_input_error(room):
    """No ball: a plain photo of the room, its 360 photo (round lamps and a window's
    edges, but no rim; the best circle scores at most 0.26 of the 0.35 needed on 14 such
    photos of seven maps) and a black frame."""
    for img in (pp.render_mirror_ball(room, 200, 0.01, yaw_deg=30).radiance,
                pp.render_360_equirect(room, 128).radiance,
                np.zeros((120, 160, 3), np.float32)):
        with pytest.raises(InputError) as e:
            GEOMETRIES["mirror-ball"].to_envmap(img, None, H, where="shots/ball_0001.jpg")
        msg = str(e.value)
        assert msg.startswith("shots/ball_0001.jpg: no ball found") and "\n" not in msg


def test_fisheye_circles_found(room):
    """Image circles found within 0.3 px (the edge's half-level crossing, 0.1 px steps)."""
    photo = pp.render_dual_fisheye(room, 160, fov_deg=190)
    res = GEOMETRIES["dual-fisheye"].to_envmap(photo.radiance, None, 32)
    np.testing.assert_allclose(res.stats["circles"], photo.circles, atol=0.3)
    with pytest.raises(InputError, match="front lens circle"):
        GEOMETRIES["dual-fisheye"].to_envmap(np.zeros((60, 120, 3), np.float32), None, 32)


def test_narrow_fisheyes_leave_a_ring_filled(room):
    """Two 170 deg lenses miss a 10 deg ring around their common horizon: filled and said."""
    photo = pp.render_dual_fisheye(room, 160, fov_deg=170)
    res = GEOMETRIES["dual-fisheye"].to_envmap(photo.radiance, None, 32, fov_deg=170,
                                               circle=photo.circles[0],
                                               circle_back=photo.circles[1])
    share = res.stats["filled"]["unseen"]
    assert 0.05 < share < 0.12  # the band of 10 deg around a great circle: sin(5 deg) = 8.7 %
    assert any("unseen" in n for n in res.notes)


@pytest.mark.parametrize("name", ["equirect", "dual-fisheye"])
def test_clipped_source_is_a_lower_bound(name, room):
    """A lamp clipped in every exposure (radiance cut at 50, the lamp is ~4000): the map is
    made, the lamp's pixels flagged lower bound with less than the true power, the rest
    not flagged."""
    render, settings = TRUTH_CASES[name]
    photo = render(room)
    clip = 50.0
    lower = _lum(photo.radiance) > clip
    radiance = np.minimum(photo.radiance, clip)
    s = _with_circles(name, photo, settings)
    res = GEOMETRIES[name].to_envmap(radiance, lower, H, **s)
    truth = downsample_area(room, H)
    lamp = brightest(truth)
    near = pixel_directions(H) @ lamp > np.cos(np.radians(2.0))
    assert res.lower[near].all()
    assert 0 < res.stats["lower_fraction"] < 0.005
    assert source_power(res.env, lamp) < 0.5 * source_power(truth, lamp)
    far = pixel_directions(H) @ lamp < np.cos(np.radians(15.0))
    assert not res.lower[far].any()


def test_ball_cut_by_the_photo_edge_is_unseen_not_blind(room):
    """A ball whose left quarter (48 of 200 px) is outside the photo: what it would have
    shown is filled and reported as unseen, apart from the blind spot and the camera's
    reflection (measured 3.0 % of the sphere: most of that strip's rim directions lie in the
    blind spot anyway; a whole ball leaves nothing unseen)."""
    photo = pp.render_mirror_ball(room, 256, 100, yaw_deg=0)
    cx, cy, r = photo.circles[0]
    res = GEOMETRIES["mirror-ball"].to_envmap(photo.radiance[:, 48:], None, 32,
                                              circle=(cx - 48, cy, r))
    assert res.stats["filled"]["unseen"] > 0.015
    assert any("unseen" in n for n in res.notes)
    whole = GEOMETRIES["mirror-ball"].to_envmap(photo.radiance, None, 32, circle=(cx, cy, r))
    assert "unseen" not in whole.stats["filled"]
