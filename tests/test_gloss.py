"""The specular term: glTF's metallic-roughness material read, the split-sum table against an
independent estimator, the GL prefilter against its exact integral, the GL shading against its
NumPy reference, the specular occlusion's visibility, and the flag."""

import logging

import numpy as np
import pytest

from ar_relight.core.equirect import pixel_directions
from ar_relight.render.brdf import (
    DIELECTRIC_F0,
    brdf_table,
    ggx_d,
    prefilter_reference,
    shade_reference,
    smith_visibility,
)


def _glb(path, metallic=None, roughness=None, base=(0.7, 0.22, 0.12), mr_image=None,
         textured=False):
    import trimesh
    from PIL import Image
    from trimesh.visual.material import PBRMaterial

    m = trimesh.creation.icosphere(3, radius=0.04)
    kw = {"baseColorFactor": [*base, 1.0]}
    if metallic is not None:
        kw["metallicFactor"] = metallic
    if roughness is not None:
        kw["roughnessFactor"] = roughness
    if mr_image is not None:
        kw["metallicRoughnessTexture"] = Image.fromarray(mr_image)
    uv = None
    if textured:
        kw["baseColorTexture"] = Image.fromarray(np.full((8, 8, 3), 200, np.uint8))
        uv = (m.vertices[:, :2] / 0.08 + 0.5)
    m.visual = trimesh.visual.TextureVisuals(uv=uv, material=PBRMaterial(**kw))
    m.export(path)
    return path


# -- the material -------------------------------------------------------------------------

def test_a_gltf_material_gives_its_gloss_and_base_colour(tmp_path):
    from ar_relight.prt.mesh import load_mesh

    m = load_mesh(_glb(tmp_path / "a.glb", metallic=1.0, roughness=0.25))
    assert (m.gloss.metallic, m.gloss.roughness) == (1.0, pytest.approx(0.25))
    assert m.report["gloss"] == {"metallic": 1.0, "roughness": pytest.approx(0.25),
                                 "texture": False}
    # glTF's factor is linear (trimesh keeps 8 bits of it): no sRGB curve on it
    np.testing.assert_allclose(m.albedo[0], [0.7, 0.22, 0.12], atol=0.5 / 255)
    assert m.report["albedo_source"] == "base colour factor"
    d = load_mesh(_glb(tmp_path / "b.glb"))  # factors left out: 1 and 1, as glTF says
    assert (d.gloss.metallic, d.gloss.roughness) == (1.0, 1.0)
    assert load_mesh("torus_knot").gloss is None  # a demo object is diffuse, as before


def test_a_metallic_roughness_texture_is_read_from_green_and_blue(tmp_path, caplog):
    from ar_relight.prt.mesh import load_mesh

    img = np.zeros((4, 4, 3), np.uint8)
    img[..., 1], img[..., 2] = 128, 255  # roughness 0.5, metal 1
    m = load_mesh(_glb(tmp_path / "t.glb", 0.5, 0.8, mr_image=img, textured=True))
    assert m.gloss.texture is not None and m.surface is not None
    np.testing.assert_allclose(m.gloss.sample([[0.3, 0.3]]), [[0.8 * 128 / 255, 0.5]],
                               atol=1e-6)
    with caplog.at_level(logging.WARNING):
        n = load_mesh(_glb(tmp_path / "n.glb", 0.5, 0.8, mr_image=img))
    assert n.gloss.texture is None and (n.gloss.metallic, n.gloss.roughness) == (
        0.5, pytest.approx(0.8))
    assert "metallic-roughness texture is left out" in caplog.text


# -- the split-sum table --------------------------------------------------------------------

def _albedo_uniform(n_v, rough, f0, n=400_000, seed=3):
    """The lobe's directional albedo by uniform hemisphere sampling (another estimator than
    the table's GGX importance sampling)."""
    rng = np.random.default_rng(seed)
    alpha = rough * rough
    u1, u2 = rng.random(n), rng.random(n)
    z = u1
    r = np.sqrt(1 - z * z)
    lz = np.c_[r * np.cos(2 * np.pi * u2), r * np.sin(2 * np.pi * u2), z]
    v = np.array([np.sqrt(1 - n_v * n_v), 0.0, n_v])
    h = lz + v
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    v_h = h @ v
    f = f0 + (1 - f0) * (1 - v_h) ** 5
    x = ggx_d(h[:, 2], alpha) * smith_visibility(lz[:, 2], n_v, alpha) * f * lz[:, 2] * 2 * np.pi
    return float(x.mean()), float(x.std() / np.sqrt(n))


@pytest.mark.parametrize("n_v, rough", [(0.9, 0.6), (0.5, 0.8), (0.3, 0.97)])
def test_the_split_sum_table_is_the_lobes_albedo(n_v, rough):
    """F0 A + B against uniform sampling of the same lobe, at texel centres of a 32² table
    (no interpolation in between), for a dielectric and a metal. The bound: five standard
    errors of the uniform estimate (its spread measured from the samples' variance; rough
    lobes only, where uniform sampling converges)."""
    size = 32
    i, j = int(n_v * size), int(rough * size)
    n_v, rough = (i + 0.5) / size, (j + 0.5) / size
    a, b = brdf_table()[j, i]
    for f0 in (DIELECTRIC_F0, 1.0):
        want, se = _albedo_uniform(n_v, rough, f0)
        assert abs(f0 * a + b - want) <= 5 * se + 0.005 * want, (f0, f0 * a + b, want, se)


def test_the_table_never_reflects_more_than_comes_in():
    t = brdf_table()
    assert np.all(t >= 0) and np.all(t.sum(axis=-1) <= 1.001)  # 0.1 %: 1024 samples' spread
    assert t[0, -1].sum() > 0.95  # a smooth mirror facing the eye reflects nearly all


# -- the GL prefilter -----------------------------------------------------------------------

def _lamps_map(h=64, seed=11):
    """A map unlike the one the prefilter's constants were chosen on: a dim gradient sky, two
    small lamps and a window, seeded."""
    rng = np.random.default_rng(seed)
    d = pixel_directions(h)
    env = 0.15 + 0.1 * (d[..., 2:3] > 0) + 0.05 * d[..., 1:2]
    for size, power in ((0.9995, 40.0), (0.999, 15.0), (0.97, 2.0)):
        c = rng.normal(size=3)
        c /= np.linalg.norm(c)
        env = env + power * (d @ c > size)[..., None] * rng.uniform(0.5, 1.0, 3)
    return env.astype(np.float32)


@pytest.fixture(scope="module")
def specular():
    import moderngl

    from ar_relight.render.context import open_context
    from ar_relight.render.specular import SpecularLight

    ctx, _ = open_context(False, 16, 16, moderngl)
    with ctx:
        s = SpecularLight(ctx)
        yield ctx, s
        s.release()
    ctx.release()


def test_a_constant_map_stays_constant_at_every_roughness(specular):
    ctx, s = specular
    env = np.full((32, 64, 3), 0.4, np.float32) * np.array([1.0, 0.5, 0.25], np.float32)
    with ctx:
        s.set_env(env)
        for k in range(s.levels):
            np.testing.assert_allclose(s.read_level(k), np.broadcast_to(
                env[0, 0], s.read_level(k).shape), rtol=1e-4)


def test_the_sources_and_the_rest_are_the_map():
    """The split keeps every watt: rest + sources is the map, pixel by pixel (after it is
    brought to the sources' rows, power kept), and the lamps are among the sources."""
    from ar_relight.core.equirect import pixel_solid_angles
    from ar_relight.envmap.resample import downsample_area
    from ar_relight.render.specular import SOURCE_HEIGHT, SPECULAR_SOURCES, split_specular

    for h in (64, 2 * SOURCE_HEIGHT):
        env = _lamps_map(h)
        rest, dirs, power, width2 = split_specular(env)
        hr = min(h, SOURCE_HEIGHT)
        assert rest.shape == (hr, 2 * hr, 3) and len(dirs) == SPECULAR_SOURCES
        small = env if h <= SOURCE_HEIGHT else downsample_area(env, SOURCE_HEIGHT)
        om = pixel_solid_angles(hr)[..., None]
        np.testing.assert_allclose((rest * om).sum((0, 1)) + power.sum(0),
                                   (small * om).sum((0, 1)), rtol=1e-5)
        assert np.all(width2 > 0) and np.all(width2 <= (np.pi / hr) ** 2 / 24)
        lamp = np.unravel_index(np.argmax(small.sum(-1) * om[..., 0]), small.shape[:2])
        d = pixel_directions(hr)[lamp]
        assert np.max(dirs @ d) > 1 - 1e-6  # the brightest pixel is a source


def test_the_prefiltered_chain_is_its_exact_integral(specular):
    """Each level against the exact integral over every pixel of the map's rest (what is
    left after the sources, ``render.specular``; ``render.brdf``).
    Level 0 is the map itself, to float precision. The bound for the others: 8 %, the
    prefilter's share of the metal's 10 % target (a metal's radiance is all prefiltered map),
    with the rest left to the lobe's interpolation between levels and the geometry."""
    ctx, s = specular
    env = _lamps_map()
    with ctx:
        s.set_env(env)
        levels = [s.read_level(k) for k in range(s.levels)]
    for k, got in enumerate(levels):
        want = prefilter_reference(s.rest, k / (s.levels - 1), got.shape[0])
        rel = np.sqrt(np.mean((got - want) ** 2) / np.mean(want ** 2))
        assert rel <= (1e-5 if k == 0 else 0.08), (k, rel)


@pytest.mark.parametrize("lo, hi", [(0.0, 0.0), (0.2, 0.2), (0.3, 0.3), (0.999, 1.0),
                                     (0.15, 0.61), (0.0, 1.0), (0.4, 0.4 + 1e-6)])
def test_the_levels_prefiltered_are_every_level_a_lookup_weighs(lo, hi):
    """For every roughness in [lo, hi] the program's trilinear lookup at lod r (levels - 1)
    weighs levels floor and floor + 1 by 1 - frac and frac: each level weighed by more than
    the floor is among ``chain_levels``, and no level outside [lo, hi]'s two ends is."""
    from ar_relight.render.specular import CHAIN_LEVELS, LEVEL_WEIGHT_FLOOR, chain_levels

    got = chain_levels(lo, hi)
    top = CHAIN_LEVELS - 1
    for r in np.linspace(lo, hi, 1001):
        x = r * top
        k = min(int(np.floor(x)), top)
        frac = x - k
        if 1 - frac > LEVEL_WEIGHT_FLOOR:
            assert k in got, (r, k, got)
        if frac > LEVEL_WEIGHT_FLOOR:
            assert k + 1 in got, (r, k + 1, got)
    assert got.start >= np.floor(lo * top) and got.stop - 1 <= np.ceil(hi * top)


def test_a_material_s_levels_draw_what_every_level_draws():
    """A glossy sphere whose roughness texture spans 0.3 to 0.5 (levels 1 to 3 read) in the
    lamps' map: drawn with only its levels prefiltered, and with every level (the chain
    before the rule), the same image to float precision; a roughness change after the map
    was given prefilters the levels it adds at once."""
    import trimesh

    from ar_relight.render.renderer import Renderer
    from ar_relight.render.specular import GlossInputs, roughness_range

    w, h, f = 96, 72, 90.0
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    s = trimesh.creation.icosphere(4, radius=0.05)
    v = np.asarray(s.vertices, np.float32)
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    tex = np.ones((16, 16, 2), np.float32)
    tex[..., 0] = np.linspace(0.3, 0.5, 16, dtype=np.float32)  # roughness along u
    uv = 0.5 + 0.5 * n[:, :2]
    gloss = GlossInputs(n, np.tile([0.8, 0.6, 0.2], (len(v), 1)), 0.5, 1.0, tex)
    assert roughness_range(gloss) == pytest.approx((0.3, 0.5))
    T = np.eye(4)
    T[2, 3] = 0.3
    env = _lamps_map(32)
    out = {}
    with Renderer(w, h, K, None, samples=0) as r:
        r.set_mesh(v, np.asarray(s.faces, np.int32), True, uv=uv,
                   texture=np.ones((1, 1, 3), np.float32), gloss=gloss)
        assert list(r._specular.needed) == [1, 2, 3]
        r.set_radiance(np.full((len(v), 3), 0.2, np.float32))
        r.set_specular_env(env)
        out["needed"] = r.render(T).radiance
        r._specular.set_levels(range(6))
        out["every"] = r.render(T).radiance
        r.set_specular_env(env)  # prefiltered at every level from the start
        out["fresh"] = r.render(T).radiance
    assert out["needed"].max() > 0
    np.testing.assert_allclose(out["needed"], out["every"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(out["every"], out["fresh"], rtol=1e-5, atol=1e-6)


# -- the shading ----------------------------------------------------------------------------

def _occlusion(p):
    """A smooth occlusion over the 5 cm sphere's points p (N, 3): 0.2 to 1."""
    return 0.6 + 0.4 * np.sin(p[:, 0] / 0.05 * 2.0)


@pytest.mark.parametrize("metallic, rough, lamp, ao", [
    (0.0, 0.3, False, 1.0), (1.0, 0.2, False, 1.0), (0.5, 0.7, False, 1.0),
    (1.0, 0.2, True, 1.0), (0.0, 0.3, True, 1.0), (1.0, 0.4, False, 0.4)])
def test_the_glossy_shader_is_its_numpy_reference(metallic, rough, lamp, ao):
    """A sphere in a constant map, where the prefiltered map is that constant, and with a
    lamp in one pixel of the horizon's row (where the pixels are largest, so that the split
    leaves the rest exactly the constant and the lamp's excess a source, its highlight on the
    side the camera sees), and with the reflections occluded in part, smoothly over the
    sphere: the GL fragment shader against ``shade_reference`` at the analytic sphere's
    normals, over the pixels facing the eye (n·v > 0.5). The bound: 1 %, the table's
    steepest slope (|dE/d(n·v)| under 1 there) times the subdivided sphere's normal error
    (its vertex normals and the sphere's differ by under 0.6° between vertices: n·v by under
    0.01)."""
    import trimesh

    from ar_relight.render.renderer import Renderer
    from ar_relight.render.specular import GlossInputs

    w, h, f = 160, 120, 150.0
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    s = trimesh.creation.icosphere(5, radius=0.05)
    v = np.asarray(s.vertices, np.float32)
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    sky = np.array([1.0, 0.5, 0.25], np.float32)
    env = np.ones((32, 64, 3), np.float32) * sky
    if lamp:
        env[16, 0] = 400.0 * sky  # direction (1, 0.05, -0.05): lit from the camera's right
    T = np.eye(4)
    T[2, 3] = 0.3
    base, light = np.array([0.8, 0.6, 0.2]), np.array([0.3, 0.25, 0.2])
    with Renderer(w, h, K, None, samples=0) as r:
        r.set_mesh(v, np.asarray(s.faces, np.int32), True, gloss=GlossInputs(
            n, np.tile(base, (len(v), 1)), metallic, rough))
        if ao < 1:  # the reflections' occlusion, varying over the sphere
            r.set_specular_occlusion(_occlusion(v))
        r.set_radiance(np.tile(light, (len(v), 1)))
        assert r.set_specular_env(env) > 0
        sources = r._specular.sources
        np.testing.assert_allclose(r._specular.rest, np.broadcast_to(sky, (32, 64, 3)),
                                   rtol=1e-5)
        assert len(sources[0]) == (1 if lamp else 0)
        out = r.render(T)
        if lamp:  # hidden from every vertex: the lamp's highlight goes, the rest stays
            r.set_source_visibility(np.zeros((len(v), 1), np.float32))
            hidden = r.render(T)
    ys, xs = np.nonzero(out.alpha > 0.999)
    d = np.c_[(xs - w / 2) / f, (ys - h / 2) / f, np.ones(len(xs))]  # OpenCV: centres at integers
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.array([0.0, 0.0, -0.3])
    b, c = d @ o, o @ o - 0.05 ** 2
    hit = b * b - c > 0
    t = -b - np.sqrt(np.where(hit, b * b - c, 0))
    p = o + t[:, None] * d
    nn = p / np.linalg.norm(p, axis=1, keepdims=True)
    keep = hit & (np.einsum("ij,ij->i", nn, -d) > 0.5)
    k = keep.sum()
    assert k > 1000
    want = shade_reference(np.tile(light, (k, 1)), np.tile(base, (k, 1)), nn[keep], -d[keep],
                           np.full(k, metallic), np.full(k, rough),
                           np.ones(k) if ao == 1 else _occlusion(0.05 * nn[keep]),
                           lambda r_, _: np.tile(sky, (len(r_), 1)), brdf_table(), sources)
    got = out.radiance[ys[keep], xs[keep]]
    # The occlusion is interpolated from the vertices, the reference's taken at the sphere's
    # point: 0.8 per radius, over under 0.6° between vertices: under 1 % of the reflection.
    slack = 0.0 if ao == 1 else 0.01 * want.max()
    assert np.all(np.abs(got - want) <= 0.01 * want + slack)
    if lamp:
        want = shade_reference(np.tile(light, (k, 1)), np.tile(base, (k, 1)), nn[keep],
                               -d[keep], np.full(k, metallic), np.full(k, rough), np.ones(k),
                               lambda r_, _: np.tile(sky, (len(r_), 1)), brdf_table(), sources,
                               np.zeros((k, 1)))
        got = hidden.radiance[ys[keep], xs[keep]]
        assert np.max(np.abs(got - want) / want) <= 0.01
        assert np.max(out.radiance) > 2 * np.max(hidden.radiance)  # the highlight was there


def _knot_glb(tmp_path):
    """The demo knot as a metal glTF (Y up, as glTF has it)."""
    import trimesh
    from trimesh.visual.material import PBRMaterial

    from ar_relight.core.mesh_frame import Y_UP_TO_Z_UP
    from ar_relight.objects import demo_object

    d = demo_object("torus_knot")
    m = trimesh.Trimesh(d.vertices, d.faces, process=False)
    t = np.eye(4)
    t[:3, :3] = np.linalg.inv(np.asarray(Y_UP_TO_Z_UP, float))[:3, :3]
    m.apply_transform(t)
    m.visual = trimesh.visual.TextureVisuals(material=PBRMaterial(
        baseColorFactor=[0.9, 0.9, 0.9, 1.0], metallicFactor=1.0, roughnessFactor=0.2))
    m.export(tmp_path / "knot.glb")
    return tmp_path / "knot.glb"


def test_a_source_is_seen_where_the_visibility_image_is_open(tmp_path):
    """The kernel's visibility of directions from each vertex against its NumPy reference:
    the vertex's frame, the octahedral texel (``core.hemisphere``) of its decoded image;
    below the horizon nothing is seen. The knot hides many directions from itself."""
    from ar_relight.core.board import DEFAULT_BOARD
    from ar_relight.core.frame import frame
    from ar_relight.core.haar import ihaar2d
    from ar_relight.core.hemisphere import direction_to_texel
    from ar_relight.pipeline.virtual_object import VirtualObject

    path = _knot_glb(tmp_path)
    obj = VirtualObject(path, DEFAULT_BOARD, bounces=0, shadow=False)
    assert obj.gloss is not None
    t = obj.relighter.transfer
    rng = np.random.default_rng(2)
    dirs = rng.normal(size=(16, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    vis = obj.source_visibility(dirs)
    rows = np.arange(0, len(obj.vertices), 53)
    fr = frame(obj.mesh.normals[rows], t.charts)
    local = np.einsum("vij,sj->vsi", fr, dirs)
    r, c = direction_to_texel(local, t.res)
    img = np.stack([ihaar2d(x) for x in t.dense(rows)]) > 0.5
    want = img[np.arange(len(rows))[:, None], r, c] & (local[..., 2] > 0)
    np.testing.assert_array_equal(vis[rows] > 0.5, want)
    above = local[..., 2] > 0
    assert 0.05 < 1 - want[above].mean() < 0.95  # it hides some of what is above


def test_the_reflection_lobe_is_seen_where_the_visibility_image_is_open(tmp_path):
    """The kernel's share of each vertex's reflection lobe left open (``lobe_kernel``)
    against NumPy: the same GGX half vectors about the normal, the view reflected in each,
    the texel of each direction above the horizon looked up in the decoded image. The knot
    hides part of its reflections from itself; a vertex seen from behind counts as open."""
    from ar_relight.core.board import DEFAULT_BOARD
    from ar_relight.core.haar import ihaar2d
    from ar_relight.core.hemisphere import direction_to_texel
    from ar_relight.pipeline.virtual_object import LOBE_SAMPLES, VirtualObject
    from ar_relight.render.brdf import ggx_half_vectors, hammersley

    obj = VirtualObject(_knot_glb(tmp_path), DEFAULT_BOARD, bounces=0, shadow=False)
    frames, _, res = obj._visibility
    t = obj.relighter.transfer
    eye = obj.centre_m + np.array([0.2, -0.25, 0.15])
    got = obj.reflection_occlusion(eye)
    rows = np.arange(0, len(obj.vertices), 61)
    alpha = obj.gloss.roughness ** 2
    c, phi = ggx_half_vectors(hammersley(LOBE_SAMPLES), alpha)
    s = np.sqrt(1 - c * c)
    h = np.c_[s * np.cos(phi), s * np.sin(phi), c]
    img = np.stack([ihaar2d(x) for x in t.dense(rows)]) > 0.5
    for k, vtx in enumerate(rows):
        w = eye - obj.vertices[vtx]
        v = frames[vtx] @ (w / np.linalg.norm(w))
        if v[2] <= 0:
            assert got[vtx] == 1.0
            continue
        ld = 2 * (h @ v)[:, None] * h - v
        up = ld[:, 2] > 0
        r, col = direction_to_texel(ld[up], res)
        want = img[k][r, col].mean() if up.any() else 1.0
        assert got[vtx] == pytest.approx(want, abs=1e-6), vtx
    assert 0.05 < 1 - got.mean() < 0.9


def test_the_specular_flag(tmp_path, caplog):
    from ar_relight.cli.main import build_parser
    from ar_relight.cli.scene import scene_options
    from ar_relight.core.errors import ParameterError
    from ar_relight.pipeline.replay import ReplayOptions

    args = build_parser().parse_args(["replay", "rec", "--mesh", "x.glb", "--specular", "off",
                                      "--out", "o"])
    assert scene_options(args, ReplayOptions).specular == "off"
    assert ReplayOptions().specular == "on"
    with pytest.raises(ParameterError, match="specular"):
        ReplayOptions(specular="shiny")


def test_a_replay_draws_the_reflections_of_its_map(tmp_path):
    """A short replay of the bundled recording with a metal sphere: the pipeline hands the
    lighting's map to the renderer (prefiltered once per map), so the metal shows its
    reflections; with ``specular off`` it is drawn diffuse, its base colour an albedo. The
    kept frame's object pixels differ between the two by far more than an 8-bit level, and
    are lit."""
    import ar_relight.pipeline.replay as rp

    from conftest import RECORDING

    path = _glb(tmp_path / "metal.glb", metallic=1.0, roughness=0.2, base=(0.95, 0.64, 0.54))
    frames = 12
    out = {}
    for spec in ("on", "off"):
        r = rp.Replay(str(RECORDING), str(path), rp.ReplayOptions(
            max_frames=frames, keep_frames=(frames - 1,), specular=spec, bounces=0))
        out[spec] = r.run().kept[frames - 1].astype(float)
        if spec == "on":
            assert r.session.object.gloss is not None
    diff = np.abs(out["on"] - out["off"]).max(axis=-1)
    assert (diff > 8).sum() > 200, (diff > 8).sum()
    # and it reflects the room: a metal with no map given to the renderer would be black
    assert out["on"][diff > 8].mean() > 16
