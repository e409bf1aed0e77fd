"""Sparse coefficients, the transfer file, the pools and the mesh loader."""

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.haar import haar2d
from ar_relight.prt.cache import TransferFileError, _checksum, load_transfer
from ar_relight.prt.mesh import load_mesh
from ar_relight.prt.precompute import precompute
from ar_relight.prt.sparse import assemble, sparsify

from conftest import ROOT


def test_sparse_keeps_exactly_the_nonzero_coefficients():
    rng = np.random.default_rng(6)
    vis = np.ones((5, 32, 32), np.uint8)
    vis[1, :10, :] = 0
    vis[2] = rng.integers(0, 2, (32, 32))
    vis[3, 5:9, 20:31] = 0
    t = assemble([sparsify(vis)], 32)
    assert t.open.tolist() == [True, False, False, False, True]
    dense = haar2d(vis.astype(np.float32))
    np.testing.assert_allclose(t.dense(), dense, atol=1e-5)
    np.testing.assert_allclose(t.visibility(), vis, atol=1e-5)
    for i in (1, 3):  # blocky images have few coefficients
        assert t.offsets[i + 1] - t.offsets[i] == np.count_nonzero(np.abs(dense[i]) > 1e-5)
        assert t.offsets[i + 1] - t.offsets[i] < 60
    top = assemble([sparsify(vis, topk=8)], 32)
    assert np.all(np.diff(top.offsets)[~top.open] <= 8)
    # The k largest: the error is the energy of what was dropped (Parseval).
    err = ((top.visibility() - vis) ** 2).sum(axis=(1, 2))
    kept = (top.dense() ** 2).sum(axis=(1, 2))
    np.testing.assert_allclose(err, (dense**2).sum(axis=(1, 2)) - kept, rtol=1e-4, atol=1e-3)


def test_transfer_file_cache_and_damage(tmp_path, caplog):
    mesh = load_mesh("sphere_cluster")
    out = tmp_path / "t.npz"
    first = precompute(mesh, res=16, out=out)
    assert not first.from_cache and first.stats["rays"] == len(mesh.vertices) * 256
    again = precompute(mesh, res=16, out=out)
    assert again.from_cache
    np.testing.assert_array_equal(again.transfer.value, first.transfer.value)
    with np.load(out, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        assert meta["format"] == "ar-relight.transfer" and meta["version"] == 2
        assert meta["params"]["charts"] == 2
    # Truncated: detected, recomputed, rewritten whole.
    data = out.read_bytes()
    out.write_bytes(data[: len(data) // 2])
    with pytest.raises(TransferFileError, match="unreadable"):
        load_transfer(out)
    redo = precompute(mesh, res=16, out=out)
    assert not redo.from_cache and "recomputing" in caplog.text
    np.testing.assert_array_equal(redo.transfer.value, first.transfer.value)
    # Tampered: one coefficient changed, the checksum catches it.
    with np.load(out, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["value"][3] += 1
    with open(out, "wb") as f:
        np.savez(f, **arrays)
    with pytest.raises(TransferFileError, match="checksum mismatch"):
        load_transfer(out)
    assert not precompute(mesh, res=16, out=out).from_cache
    # Other parameters: another key, not reused.
    with pytest.raises(TransferFileError, match="other inputs"):
        load_transfer(out, key="0" * 64)


def _set(name, index, value):
    def damage(arrays):
        arrays[name][index] = value
    return damage


def _shift_offsets(arrays):
    arrays["offsets"][1:] += 1  # one more coefficient than the file holds


@pytest.mark.parametrize("damage, why", [
    (_set("value", slice(None), np.nan), "entries are NaN or Inf"),
    (_set("value", 3, np.inf), "1 of"),
    (_set("vertices", (0, 2), np.nan), "vertices entries are NaN or Inf"),
    (_set("normals", (5, 0), -np.inf), "normals entries are NaN or Inf"),
    (_set("albedo", (7, 1), np.nan), "albedo entries are NaN or Inf"),
    (_set("index", 0, 16 * 16), "outside the 16x16 map"),
    (_shift_offsets, "offsets do not index"),
    (_set("faces", (0, 0), 10**6), "do not index its"),
], ids=["values-nan", "value-inf", "vertices", "normals", "albedo", "index", "offsets",
        "faces"])
def test_a_transfer_rewritten_with_its_checksum_is_checked_and_recomputed(tmp_path, caplog,
                                                                          damage, why):
    """The checksum proves only that the arrays are those it was computed from: a file whose
    arrays were replaced and checksum recomputed (as the writer computes it) is caught by the
    checks of its contents, logged with the reason and recomputed."""
    mesh = load_mesh("sphere_cluster")
    out = tmp_path / "t.npz"
    first = precompute(mesh, res=16, out=out, workers=1)
    with np.load(out, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays.pop("meta")))
    damage(arrays)
    meta["checksum"] = _checksum(arrays)
    with open(out, "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(TransferFileError, match=why):
        load_transfer(out)
    redo = precompute(mesh, res=16, out=out, workers=1)
    assert not redo.from_cache
    assert why in caplog.text and "recomputing" in caplog.text, caplog.text
    np.testing.assert_array_equal(redo.transfer.value, first.transfer.value)
    again = load_transfer(out)[0]  # the file was rewritten whole and valid
    assert np.isfinite(again.value).all()


def test_local_pool_matches_single_process(tmp_path):
    mesh = load_mesh("sphere_cluster")
    one = precompute(mesh, res=16, out=tmp_path / "a.npz", workers=1, use_cache=False)
    two = precompute(mesh, res=16, out=tmp_path / "b.npz", workers=2, use_cache=False)
    for name in ("offsets", "index", "value", "open"):
        np.testing.assert_array_equal(getattr(one.transfer, name), getattr(two.transfer, name))


def test_bad_parameters_are_named(tmp_path):
    mesh = load_mesh("sphere_cluster")
    for topk in (0, 257, 2.5, True):
        with pytest.raises(ParameterError, match=r"^topk: must be an integer in 1\.\.256"):
            precompute(mesh, res=16, topk=topk, out=tmp_path / "t.npz", use_cache=False)


def test_dask_local_cluster_matches_local_run(tmp_path):
    distributed = pytest.importorskip("distributed", reason="the 'cluster' extra")
    mesh = load_mesh("sphere_cluster")
    local = precompute(mesh, res=16, out=tmp_path / "a.npz", use_cache=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        # By address, as `--scheduler tcp://...` passes it.
        remote = precompute(mesh, res=16, out=tmp_path / "b.npz", use_cache=False,
                            scheduler=cluster.scheduler_address)
    assert remote.stats["backend"] == "dask"
    for name in ("offsets", "index", "value", "open"):
        np.testing.assert_array_equal(getattr(local.transfer, name),
                                      getattr(remote.transfer, name))


def test_loader_repairs_and_reports(tmp_path):
    box = trimesh.creation.box(extents=(1, 1, 1))
    v = np.concatenate([box.vertices, box.vertices[:2], [[5.0, 5.0, 5.0]]])  # dup + isolated
    f = box.faces.copy()
    f[:2] = np.where(f[:2] == 0, 8, f[:2])  # use the duplicates of vertices 0 and 1
    f[4:6] = np.where(f[4:6] == 1, 9, f[4:6])
    f = np.concatenate([f, [[0, 0, 1], box.faces[5]]])  # a degenerate and a duplicate face
    f[[1, 3]] = f[[1, 3], ::-1]  # inconsistent winding
    path = tmp_path / "messy.ply"
    trimesh.Trimesh(v, f, process=False).export(path)
    m = load_mesh(path)
    r = m.report
    assert r["merged_vertices"] == 2 and r["dropped_faces"] == 2
    assert r["dropped_isolated_vertices"] == 1 and not r["winding_consistent_before"]
    assert r["vertices"] == 8 and r["faces"] == 12 and r["watertight"]
    t = trimesh.Trimesh(m.vertices, m.faces, process=False)
    assert t.is_winding_consistent and t.volume > 0
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1, atol=1e-6)


def test_vertex_colours_become_linear_albedo(tmp_path):
    s = trimesh.creation.icosphere(1)
    colours = np.tile([[188, 128, 55, 255]], (len(s.vertices), 1)).astype(np.uint8)
    path = tmp_path / "coloured.ply"
    trimesh.Trimesh(s.vertices, s.faces, vertex_colors=colours, process=False).export(path)
    m = load_mesh(path)
    assert m.report["albedo_source"] == "vertex colours"
    # sRGB 188, 128, 55 → linear 0.503, 0.216, 0.0382.
    np.testing.assert_allclose(m.albedo[0], [0.5029, 0.2159, 0.0382], atol=2e-3)


def test_textured_glb_gives_albedo_from_the_texture(tmp_path):
    from PIL import Image

    s = trimesh.creation.box(extents=(1, 1, 1))
    tex = np.zeros((8, 8, 3), np.uint8)
    tex[:, :4] = [255, 0, 0]  # left half red, right half blue
    tex[:, 4:] = [0, 0, 255]
    uv = np.where(s.vertices[:, :1] < 0, 0.2, 0.8) * [1.0, 0.0] + [0.0, 0.5]
    s.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(tex))
    path = tmp_path / "textured.glb"
    s.export(path)
    m = load_mesh(path)
    assert m.report["albedo_source"] == "texture, per pixel"
    # glTF's base colour is the texture times the material's factor (trimesh writes its
    # default diffuse, 102/255, there).
    factor = np.asarray(trimesh.load(path, force="mesh").visual.material.baseColorFactor)
    f = factor[:3] / 255.0 if factor.dtype.kind in "ui" else factor[:3]
    left = m.vertices[:, 0] < 0
    np.testing.assert_allclose(m.albedo[left], np.tile([f[0], 0, 0], (left.sum(), 1)),
                               atol=1e-6)
    np.testing.assert_allclose(m.albedo[~left], np.tile([0, 0, f[2]], ((~left).sum(), 1)),
                               atol=1e-6)


def test_memory_is_estimated_before_allocating():
    from ar_relight.prt.mesh import check_memory

    with pytest.raises(ParameterError, match=r"^res: huge\.obj: 1000000000 vertices at 64x64 "
                                             r"may need"):
        check_memory(10**9, 64, "huge.obj")
    assert check_memory(1000, 64, "small.obj") < 2**30


def test_loader_errors_name_the_file(tmp_path):
    with pytest.raises(InputError, match=r"nope\.obj: mesh file not found"):
        load_mesh(tmp_path / "nope.obj")
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2")
    with pytest.raises(InputError, match=r"bad\.ply"):
        load_mesh(bad)


def test_real_meshes_load_and_precompute(shared_data, tmp_path):
    # The scanned bunny is open at the bottom: rays must cope with holes.
    bunny = load_mesh(shared_data / "meshes" / "bun_zipper_res4.ply", res=16)
    assert 400 < bunny.report["vertices"] < 460 and not bunny.report["watertight"]
    r = precompute(bunny, res=16, use_cache=False, out=tmp_path / "bunny.npz")
    assert r.stats["rays"] == bunny.report["vertices"] * 256
    vis = r.transfer.visibility()
    assert 0 < (vis < 0.5).mean() < 0.5  # some of every hemisphere blocked, most open


def test_cli_precompute(tmp_path):
    out = tmp_path / "t.npz"
    r = subprocess.run([sys.executable, "-m", "ar_relight", "precompute", "sphere_cluster",
                        "--res", "16", "--out", str(out)], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "rays in" in r.stdout and "bytes/vertex" in r.stdout and out.is_file()
    r = subprocess.run([sys.executable, "-m", "ar_relight", "precompute", "sphere_cluster",
                        "--res", "48"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--res" in r.stderr and "Traceback" not in r.stderr


def test_truncating_a_transfer_keeps_each_vertex_largest_coefficients():
    rng = np.random.default_rng(11)
    vis = (rng.random((40, 16, 16)) > 0.3).astype(np.uint8)
    vis[3] = 1  # an open vertex keeps no coefficients either way
    full = assemble([sparsify(vis)], 16)
    cut = full.truncated(7)
    want = assemble([sparsify(vis, topk=7)], 16)
    np.testing.assert_array_equal(cut.offsets, want.offsets)
    for i in range(40):
        a, b = cut.offsets[i], cut.offsets[i + 1]
        got = dict(zip(cut.index[a:b].tolist(), cut.value[a:b].tolist(), strict=True))
        a, b = want.offsets[i], want.offsets[i + 1]
        ref = dict(zip(want.index[a:b].tolist(), want.value[a:b].tolist(), strict=True))
        # Ties between equal magnitudes may pick different positions: compare magnitudes.
        assert sorted(abs(v) for v in got.values()) == sorted(abs(v) for v in ref.values())
        assert all(full.dense([i]).reshape(-1)[j] == v for j, v in got.items())
