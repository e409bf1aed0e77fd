"""A mesh file read as it means itself (``core.mesh_frame``): glTF's Y up turned to the table's
Z up, units, a scale or a fit, resting on the table with its footprint centred; our own GLB
coming back as written; the import in the transfer's key; bad settings refused by name."""

import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from ar_relight.cli.main import build_parser
from ar_relight.cli.scene import scene_options
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.mesh_frame import UNITS_M, Y_UP_TO_Z_UP, MeshImport, apply, is_identity
from ar_relight.objects import demo_object
from ar_relight.pipeline import ReplayOptions
from ar_relight.prt.cache import cache_key
from ar_relight.prt.mesh import load_mesh
from ar_relight.relight.result import write_result

from conftest import ROOT, one_line_error

# An asymmetric box, off its origin: extents 0.1 (x), 0.3 (y), 0.05 (z) in the file.
EXTENTS = np.array([0.1, 0.3, 0.05])
OFFSET = np.array([1.0, 2.0, -3.0])
# Two float32 steps at the box's coordinates (below 4): what storing it in a file leaves of an
# extent, in the file's units.
FILE_STEPS = 2 * float(np.spacing(np.float32(4.0)))


def _box(path):
    box = trimesh.creation.box(EXTENTS)
    box.apply_translation(OFFSET)
    box.export(path)
    return path


def _rng_vertices(seed):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(50, 3)) * rng.uniform(0.01, 3, 3) + rng.uniform(-10, 10, 3)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("fmt", ["GLB", "OBJ"])
def test_the_import_is_a_turn_and_a_scale_and_rests_the_mesh_centred(seed, fmt):
    """Whatever the settings, the matrix is a positive scale times a rotation (nothing is
    mirrored or stretched), and the mesh rests on z = 0 with its footprint centred."""
    v = _rng_vertices(seed)
    rng = np.random.default_rng(seed)
    for imp in (MeshImport(), MeshImport(up="z"), MeshImport(up="y"),
                MeshImport(scale=float(rng.uniform(0.1, 10))),
                MeshImport(fit_m=float(rng.uniform(0.05, 1))),
                MeshImport(units=str(rng.choice(list(UNITS_M))))):
        if fmt == "GLB" and imp.units is not None:
            continue
        m = imp.matrix(v, fmt)
        a = m[:3, :3]
        s = np.cbrt(np.linalg.det(a))
        assert s > 0
        np.testing.assert_allclose(a @ a.T, s * s * np.eye(3), atol=1e-12 * s * s)
        out = apply(m, v)
        lo, hi = out.min(axis=0), out.max(axis=0)
        scale = 1e-12 * np.abs(out).max()
        assert abs(lo[2]) <= scale
        np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, 0, atol=scale)
        if imp.fit_m is not None:
            assert np.max(hi - lo) == pytest.approx(imp.fit_m, rel=1e-12)


def test_kept_origin_and_demo_objects_are_not_moved():
    v = _rng_vertices(9)
    m = MeshImport(keep_origin=True, scale=2.0).matrix(v, "OBJ")
    np.testing.assert_array_equal(m[:3, 3], 0)
    np.testing.assert_array_equal(m[:3, :3], 2 * np.eye(3))
    cup = demo_object("cup")
    assert is_identity(MeshImport().matrix(cup.vertices, "demo object",
                                           authored=True))
    np.testing.assert_array_equal(load_mesh("cup").vertices, np.float32(cup.vertices))


def test_glb_is_y_up_and_our_own_glb_comes_back_as_written(tmp_path):
    path = _box(tmp_path / "box.glb")
    m = load_mesh(path)
    ext = np.ptp(m.vertices, axis=0)
    # glTF +Y (0.3) is the table's +Z; glTF +Z (0.05, the model's front) is the table's -Y.
    np.testing.assert_allclose(ext, EXTENTS[[0, 2, 1]], rtol=0, atol=FILE_STEPS)
    assert m.vertices[:, 2].min() == 0
    assert m.report["import"]["up"] == "y" and m.report["import"]["origin"] == \
        "rested and centred"
    np.testing.assert_allclose(Y_UP_TO_Z_UP @ [0, 1, 0], [0, 0, 1])
    # Written by relight's writer (Z up to Y up on its node) and read again: the same mesh.
    out = tmp_path / "relit.glb"
    rad = np.ones_like(m.vertices)
    write_result(out, m.vertices, m.normals, rad, m.albedo, {"method": "test"}, m.faces)
    back = load_mesh(out)
    np.testing.assert_array_equal(back.vertices, m.vertices)
    assert back.report["import"]["up"] == "y"
    # The same file read as Z up (a glTF that lies about its frame) keeps the file's axes.
    flat = load_mesh(path, importing=MeshImport(up="z"))
    np.testing.assert_allclose(np.ptp(flat.vertices, axis=0), EXTENTS, rtol=0, atol=FILE_STEPS)


@pytest.mark.parametrize("units", list(UNITS_M))
def test_units_scale_and_fit_set_the_size_in_metres(tmp_path, units):
    path = _box(tmp_path / "box.ply")
    u = UNITS_M[units]
    m = load_mesh(path, importing=MeshImport(units=units))
    np.testing.assert_allclose(np.ptp(m.vertices, axis=0), EXTENTS * u, rtol=0,
                               atol=FILE_STEPS * u)
    m = load_mesh(path, importing=MeshImport(units=units, scale=4.0))
    np.testing.assert_allclose(np.ptp(m.vertices, axis=0), 4 * EXTENTS * u, rtol=0,
                               atol=4 * FILE_STEPS * u)
    m = load_mesh(path, importing=MeshImport(units=units, fit_m=0.12))
    assert np.ptp(m.vertices, axis=0).max() == pytest.approx(0.12, rel=1e-6)


def test_the_import_is_part_of_the_transfer_key(tmp_path):
    path = _box(tmp_path / "box.obj")
    params = {"res": 16}
    a, b = load_mesh(path), load_mesh(path)
    fit = load_mesh(path, importing=MeshImport(fit_m=0.2))
    kept = load_mesh(path, importing=MeshImport(keep_origin=True))
    assert cache_key(a, params) == cache_key(b, params)
    assert len({cache_key(m, params) for m in (a, fit, kept)}) == 3


def test_the_duck_stands_upright_on_the_table(shared_data):
    """A real glTF (Y up, 1.6 units tall, not resting on its origin): upright, resting, at the
    size asked for."""
    path = shared_data / "meshes" / "Duck.glb"
    as_read = trimesh.load(path, force="mesh", process=False)
    file_ext = np.ptp(np.asarray(as_read.vertices), axis=0)
    m = load_mesh(path, importing=MeshImport(fit_m=0.12))
    ext = np.ptp(m.vertices, axis=0)
    s = 0.12 / file_ext.max()
    np.testing.assert_allclose(ext, s * file_ext[[0, 2, 1]], rtol=1e-5)  # its height is Z
    assert m.vertices[:, 2].min() == 0
    centre = (m.vertices.min(axis=0) + m.vertices.max(axis=0)) / 2
    np.testing.assert_allclose(centre[:2], 0, atol=1e-7)


@pytest.mark.parametrize("bad, name", [
    ({"fit_m": 0.0}, "fit_m"), ({"scale": -1.0}, "scale"), ({"scale": float("nan")}, "scale"),
    ({"fit_m": 0.1, "scale": 2.0}, "fit_m"), ({"up": "x"}, "up"), ({"units": "ft"}, "units")])
def test_bad_import_settings_are_refused_by_name(bad, name):
    with pytest.raises(ParameterError) as e:
        MeshImport(**bad)
    assert e.value.what == name


def test_a_unit_for_gltf_is_refused(tmp_path):
    path = _box(tmp_path / "box.glb")
    with pytest.raises(InputError, match="metres by its specification"):
        load_mesh(path, importing=MeshImport(units="cm"))


def _cli(*args, cache):
    env = {**os.environ, "AR_RELIGHT_CACHE": str(cache)}
    return subprocess.run([sys.executable, "-m", "ar_relight", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, env=env)


@pytest.mark.parametrize("flags, named", [
    (["--fit", "0"], "--fit"), (["--scale", "-2"], "--scale"),
    (["--scale", "2", "--fit", "0.1"], "--fit"), (["--units", "cm"], "--units"),
    (["--up", "x"], "--up")])
def test_the_cli_names_the_flag(tmp_path, flags, named):
    path = _box(tmp_path / "box.glb")
    r = _cli("precompute", str(path), "--res", "8", *flags, cache=tmp_path / "cache")
    one_line_error(r, named)
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").iterdir())


def test_the_cli_says_what_the_import_did(tmp_path):
    path = _box(tmp_path / "box.glb")
    r = _cli("precompute", str(path), "--res", "8", "--fit", "0.2", "--workers", "1",
             cache=tmp_path / "cache")
    assert r.returncode == 0, r.stderr
    assert "imported Y up turned to Z up" in r.stdout and "fit to 0.2 m" in r.stdout


def test_replay_and_live_carry_the_import():
    args = build_parser().parse_args(["replay", "rec", "--mesh", "x.glb", "--fit", "0.15",
                                      "--keep-origin", "--texture", "vertex", "--out", "o"])
    opts = scene_options(args, ReplayOptions)
    assert opts.mesh_import == MeshImport(fit_m=0.15, keep_origin=True)
    assert opts.texture == "vertex" and ReplayOptions().texture == "pixel"
    with pytest.raises(ParameterError, match="texture"):
        ReplayOptions(texture="fragment")


def test_the_world_places_a_mesh_file_as_the_pipeline_reads_it(tmp_path):
    from pathlib import Path

    from ar_relight.world.config_file import config_from_dict
    from ar_relight.world.scene import world_object

    path = _box(tmp_path / "box.glb")
    where = Path(tmp_path / "w.toml")
    config = config_from_dict({"object": {"mesh": str(path), "fit_m": 0.12}}, where)
    placed = np.asarray(world_object(config).vertices)
    read = load_mesh(path, importing=MeshImport(fit_m=0.12))
    np.testing.assert_allclose(np.sort(placed, axis=0), np.sort(read.vertices, axis=0),
                               atol=1e-7)
    for obj, key in (({"mesh": str(path), "units": "cm"}, "object.units"),
                     ({"mesh": str(path), "up": "x"}, "object.up"),
                     ({"demo": "cup", "fit_m": 0.1, "scale": 2.0}, "object.fit_m"),
                     ({"demo": "cup", "scale": -1.0}, "object.scale")):
        with pytest.raises(InputError, match=f"key '{key}'"):
            config_from_dict({"object": obj}, where)


@pytest.mark.parametrize("suffix", [".glb", ".ply"])
def test_a_result_file_loads_as_the_mesh_and_albedo_it_was_written_from(tmp_path, suffix):
    m = load_mesh("sphere_cluster")
    albedo = np.random.default_rng(3).uniform(0.05, 0.95, (len(m.vertices), 3)).astype(
        np.float32)
    out = tmp_path / f"r{suffix}"
    write_result(out, m.vertices, m.normals, albedo * 0.5, albedo, {"method": "test"}, m.faces)
    back = load_mesh(out, importing=MeshImport(keep_origin=True))
    np.testing.assert_array_equal(back.vertices, m.vertices)
    np.testing.assert_array_equal(back.albedo, albedo)
    assert back.report["albedo_source"] == "the result file's albedo"
