"""Extreme and bad values: sizes that cannot fit, maps at the edge of float32, the compiled
kernels' cache, non-finite numbers in output files, a placement off the board and a viewer
address that is no address of this machine. Each is refused at once with the value named, or
computed right, never a long run that dies, a NaN or a negative radiance."""

import csv
import io
import json
import logging
import math
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from test_cli import _one_line_error

from ar_relight.core import memory
from ar_relight.core.errors import ParameterError
from ar_relight.core.recording import load_recording
from ar_relight.lighting import grid as lgrid
from ar_relight.lighting.grid import (
    LightingGrid,
    check_grid_memory,
    check_normals_memory,
    grid_rows,
    lighting_bytes,
)
from ar_relight.lighting.power import F32_MAX, headroom_scale, scaled_map
from ar_relight.pipeline.live import LiveOptions
from ar_relight.pipeline.options import SceneOptions, check_placement
from ar_relight.pipeline.replay import ReplayOptions
from ar_relight.sinks.hosts import check_host
from ar_relight.sinks.metrics import write_frames_csv
from ar_relight.sinks.web import WebViewer

from conftest import RECORDING, ROOT

METHOD_NAMES = ("paper", "exact", "sh", "ng2003")


def run(*args, cache, timeout=300):
    env = {**os.environ, "AR_RELIGHT_CACHE": str(cache)}
    return subprocess.run([sys.executable, "-m", "ar_relight", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout, env=env)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One cache folder (transfers, compiled kernels) for this module's subprocesses."""
    return tmp_path_factory.mktemp("cache")


# 1. Sizes that cannot fit -------------------------------------------------------------------

def test_a_grid_that_cannot_fit_is_refused_before_anything_is_built(monkeypatch):
    def never(*args, **kwargs):
        raise AssertionError("built before the memory check")

    monkeypatch.setattr(lgrid, "grid_normals", never)
    monkeypatch.setattr(lgrid, "build_footprints", never)
    t0 = time.perf_counter()
    with pytest.raises(ParameterError) as e:
        LightingGrid(grid=10000)
    elapsed = time.perf_counter() - t0
    assert elapsed < 0.1, elapsed  # refused from the settings' arithmetic alone
    text = str(e.value)
    assert e.value.what == "grid" and text.startswith("grid: 10000 would need about")
    assert "GiB of memory" in text and "GiB available" in text


@pytest.mark.parametrize(("settings", "what", "value"), [
    ({"grid": 2000}, "grid", 2000),
    ({"env_height": 4096}, "env_height", 4096),
    ({"subsamples": 8, "env_height": 1024}, "env_height", 1024),
    ({"res": 1024}, "res", 1024),
])
def test_the_memory_check_names_the_setting_that_does_not_fit(monkeypatch, settings, what,
                                                              value):
    monkeypatch.setattr(memory, "available_bytes", lambda: 4 * 2**30)
    assert check_grid_memory(32) < 0.8 * 4 * 2**30  # the defaults fit in 4 GiB
    with pytest.raises(ParameterError) as e:
        check_grid_memory(settings.pop("grid", 32), **settings)
    assert e.value.what == what and str(e.value).startswith(f"{what}: {value} would need")
    assert "of the 4.0 GiB available" in str(e.value)


def test_exact_lighting_chunks_are_checked_too(monkeypatch):
    monkeypatch.setattr(memory, "available_bytes", lambda: 4 * 2**30)
    check_normals_memory(512)
    with pytest.raises(ParameterError, match=r"^env_height: 4096 would need"):
        check_normals_memory(512, env_height=4096)


def test_the_scene_options_refuse_a_grid_that_cannot_fit():
    for cls in (SceneOptions, ReplayOptions, LiveOptions):
        with pytest.raises(ParameterError, match=r"^grid: 10000 would need"):
            cls(grid=10000)


@pytest.mark.parametrize(("res", "env_height", "subsamples"),
                         [(64, 64, 4), (16, 32, 2), (32, 16, 8), (8, 64, 1)])
def test_the_estimate_bounds_what_is_built(res, env_height, subsamples):
    """The estimate is an upper bound of the footprints and lighting really made, and not
    far above (a refusal must not come from a wild guess)."""
    lg = LightingGrid(grid=4, res=res, env_height=env_height, subsamples=subsamples)
    assert lg.n_normals <= grid_rows(4)
    est = lighting_bytes(lg.n_normals, res, env_height, subsamples)
    fp = lg.footprints
    kept = fp.pixel.nbytes + fp.texel.nbytes + fp.weight.nbytes
    assert kept <= est["footprints"] <= 1.5 * kept
    lit = lg.compute(np.ones((env_height, 2 * env_height, 3), np.float32))
    assert est["lighting"] == lit.coefficients.nbytes


def test_grid_rows_bound_the_rows_of_both_charts():
    for g in (2, 3, 5, 8, 16, 31, 32, 33, 64):
        rows = LightingGrid(grid=g, res=2, env_height=2, subsamples=1).n_grid_rows
        assert g * g <= rows <= grid_rows(g) <= rows + 3 * g, g
        assert LightingGrid(grid=g, res=2, env_height=2, subsamples=1,
                            charts=1).n_grid_rows == grid_rows(g, charts=1)


@pytest.mark.parametrize("command", ["replay", "live", "relight"])
def test_cli_grid_that_cannot_fit_is_one_line(tmp_path, cache, command):
    out = tmp_path / "out"
    rec = str(RECORDING)
    args = {"replay": ("replay", rec, "--mesh", "sphere_cluster", "--out", str(out)),
            "live": ("live", "--camera", rec, "--probe", rec, "--mesh", "sphere_cluster",
                     "--port", "0", "--record", str(out)),
            "relight": ("relight", "sphere_cluster", str(RECORDING / "truth" /
                                                         "env_lamp_left.exr"),
                        "--out", str(out / "r.npz"))}[command]
    r = run(*args, "--grid", "10000", cache=cache)
    _one_line_error(r, "--grid", "10000", "GiB", "available")
    assert not out.exists()


# 2. Maps at the edge of float32 -------------------------------------------------------------

@pytest.fixture(scope="module")
def relighters(tmp_path_factory):
    """Every method on the sphere cluster (occluded vertices: where rounding shows)."""
    from ar_relight.prt.mesh import load_mesh
    from ar_relight.prt.precompute import precompute
    from ar_relight.relight import worldvis
    from ar_relight.relight.methods import make_relighter
    from ar_relight.relight.ng2003 import NgPRT
    from ar_relight.relight.sh import SHPRT

    mesh = load_mesh("sphere_cluster")
    tmp = tmp_path_factory.mktemp("transfer")
    transfer = precompute(mesh, out=tmp / "t.npz", workers=1).transfer
    vis = worldvis.cube_visibility(mesh, worldvis.CUBE_RES, workers=1)
    prts = {"sh": SHPRT.precompute(mesh, visibility=vis),
            "ng2003": NgPRT.precompute(mesh, visibility=vis)}
    return mesh, {m: make_relighter(m, mesh, transfer, prts.get(m)) for m in METHOD_NAMES}


def _maps(h=32):
    one = np.ones((h, 2 * h, 3), np.float32)
    pixel38, pixel3e38 = one.copy(), one.copy()
    pixel38[5, 9] = 1e38
    pixel3e38[h // 2, 21] = (3e38, 2e38, 1e38)  # at the equator: the largest pixels
    return {"a 1e38 pixel": pixel38, "a 3e38 pixel": pixel3e38,
            # 1e38 everywhere: power 4 pi 1e38 = 1.3e39 overflows float32, no pixel does
            "power over float32": np.full_like(one, 1e38),
            "3e38 everywhere": np.full_like(one, 3e38)}


@pytest.mark.parametrize("name", list(_maps()))
@pytest.mark.parametrize("method", METHOD_NAMES)
def test_extreme_maps_give_finite_radiance_proportional_to_the_map(relighters, method, name,
                                                                    rel_tol=1e-6):
    """Shading is linear in the map: the extreme map's radiance is 2^100 times that of the
    map divided by 2^100 (exact in floating point), finite, and never negative but for SH's
    ringing."""
    _, rs = relighters
    r, env = rs[method], _maps()[name]
    rad = r.shade(r.lighting(env))
    assert rad.dtype == np.float32 and np.isfinite(rad).all()
    if method != "sh":
        assert rad.min() >= 0
    small = r.shade(r.lighting(env * np.float32(2.0**-100)))
    ref = small.astype(np.float64) * 2.0**100
    assert np.abs(rad - ref).max() <= rel_tol * np.abs(ref).max()


@pytest.mark.parametrize("method", ["paper", "exact"])
def test_a_uniform_extreme_map_gives_at_most_albedo_times_its_radiance(relighters, method,
                                                                       tol=1e-3):
    """Under a uniform map L a vertex's radiance is albedo x L x its open cosine share: at
    most albedo x L (quadrature within 2e-4, tests/test_relight_paper.py)."""
    mesh, rs = relighters
    for value in (1e38, 3e38):
        rad = rs[method].relight(np.full((32, 64, 3), value, np.float32))
        ratio = rad / (mesh.albedo * value)
        assert ratio.max() <= 1 + tol and ratio.max() >= 1 - tol  # open vertices exist


@pytest.mark.parametrize("method", METHOD_NAMES)
def test_a_map_with_nan_or_inf_is_refused_with_the_count(relighters, method):
    _, rs = relighters
    env = np.ones((32, 64, 3), np.float32)
    env[3, 4, 1], env[7, 8, 0] = np.nan, np.inf
    with pytest.raises(ParameterError, match=r"^env: 2 of 6144 values are NaN or Inf"):
        rs[method].lighting(env)


def test_ordinary_maps_are_not_scaled():
    """Up to 2.6e31 (every real map) the scale is 1, so ordinary maps are shaded bit
    for bit as without the headroom scaling."""
    assert headroom_scale(np.full((4, 8, 3), 2e31, np.float32)) == 1.0
    env = np.full((4, 8, 3), 3e38, np.float32)
    scaled, s = scaled_map(env)
    assert s < 1 and math.log2(s).is_integer()
    assert np.array_equal(scaled / np.float32(s), env)  # exact: a power of two
    assert 4 * math.pi * scaled.max() * 2**20 <= F32_MAX


@pytest.mark.parametrize("method", METHOD_NAMES)
def test_cli_relight_of_a_map_with_a_3e38_pixel(tmp_path, cache, method):
    from ar_relight.envmap import write_envmap
    from ar_relight.relight.result import read_result

    env = np.ones((32, 64, 3), np.float32)
    env[16, 21] = 3e38
    write_envmap(tmp_path / "sun.exr", env)
    r = run("relight", "sphere_cluster", str(tmp_path / "sun.exr"), "--out",
            str(tmp_path / "r.npz"), "--method", method, cache=cache)
    assert r.returncode == 0, r.stderr
    arrays, meta = read_result(tmp_path / "r.npz")
    assert np.isfinite(arrays["radiance"]).all()
    if method != "sh":
        assert arrays["radiance"].min() >= 0 and meta["negative_vertices"] == 0


# 3. The compiled kernels' cache -------------------------------------------------------------

def _kernel_cache_files(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*.nb[ic]"))


def test_identical_runs_add_no_compiled_kernels_and_none_in_the_package(tmp_path,
                                                                        monkeypatch):
    """Twice the same ``relight`` (lighting and relight kernels) and ``replay`` (those, the
    HDR merge's and the compositor's): the second pair finds every kernel and adds none, and
    nothing is written inside the package."""
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)  # it would win over the user cache
    start = time.time()
    env = str(RECORDING / "truth" / "env_lamp_left.exr")
    seen = []
    for i in range(2):
        for args in (("relight", "sphere_cluster", env, "--out", str(tmp_path / f"r{i}.npz")),
                     ("replay", str(RECORDING), "--mesh", "sphere_cluster", "--out",
                      str(tmp_path / f"o{i}"), "--max-frames", "5", "--no-truth")):
            r = run(*args, cache=tmp_path / "cache")
            assert r.returncode == 0, r.stderr
        seen.append(_kernel_cache_files(tmp_path / "cache" / "numba"))
    assert seen[0] and seen[0] == seen[1]  # compiled once, found again, nothing added
    names = " ".join(seen[0])
    for kernel in ("kernels.count", "kernels.fill", "kernels.fused", "kernels.shade",
                   "kernels.composite", "kernels.encode", "merge._kernel.locals.merge_reduce"):
        assert kernel in names, names
    package = ROOT / "ar_relight"
    written = [str(p.relative_to(package)) for p in package.rglob("*.nb[ic]")
               if p.stat().st_mtime >= start]
    assert not written, written


# 4 and 6. Non-finite numbers in output files -------------------------------------------------

def test_frames_csv_writes_missing_and_non_finite_values_as_empty_fields(tmp_path):
    rows = [{"frame": 0, "timestamp_s": 0.0, "status": "tracked", "reprojection_px": 0.25,
             "n_points": np.int64(30), "timings_ms": {"detect": 1.5}},
            {"frame": 1, "timestamp_s": 1 / 30, "status": "held", "n_points": 0,
             "reprojection_px": float("nan"), "rvec_x": np.float32("nan"),
             "tvec_x_m": float("inf"), "timings_ms": {"detect": float("nan")}},
            {"frame": 2, "timestamp_s": 2 / 30, "status": "lost", "reprojection_px": None}]
    write_frames_csv(tmp_path / "frames.csv", rows, ("detect", "render"))
    text = (tmp_path / "frames.csv").read_text()
    assert "nan" not in text.lower() and "inf" not in text.lower()
    read = list(csv.DictReader(io.StringIO(text)))
    assert read[0]["reprojection_px"] == "0.25" and read[0]["n_points"] == "30"
    for row in read[1:]:
        assert row["reprojection_px"] == "" and row["render_ms"] == ""
    assert read[1]["rvec_x"] == read[1]["tvec_x_m"] == read[1]["detect_ms"] == ""
    table = np.genfromtxt(io.StringIO(text), delimiter=",", names=True, dtype=None,
                          encoding="utf-8")
    assert np.isnan(table["reprojection_px"][1:]).all()
    assert table["reprojection_px"][0] == 0.25


def test_finite_json_turns_non_finite_numbers_into_null():
    from ar_relight.core.atomic import finite_json
    from ar_relight.evaluate.errors import _ratio

    ev = {"a": float("nan"), "b": [np.float32("inf"), 1.5, np.int64(3)],
          "c": {"d": np.array([1.0, np.nan])}, "e": None, "f": "x"}
    out = finite_json(ev)
    assert out == {"a": None, "b": [None, 1.5, 3], "c": {"d": [1.0, None]}, "e": None,
                   "f": "x"}
    json.dumps(out, allow_nan=False)
    assert _ratio(1.0, 0.0) is None and _ratio(1.0, 4.0) == 0.25


def _strict_json(text):
    def refuse(token):
        raise AssertionError(f"non-finite number {token} in JSON")

    return json.loads(text, parse_constant=refuse)


def test_replay_with_more_max_frames_than_frames_writes_only_finite_numbers(tmp_path, cache):
    out = tmp_path / "out"
    r = run("replay", str(RECORDING), "--mesh", "sphere_cluster", "--out", str(out),
            "--max-frames", "100000", cache=cache)
    assert r.returncode == 0, r.stderr
    text = (out / "frames.csv").read_text()
    assert "nan" not in text.lower() and "inf" not in text.lower()
    rows = list(csv.DictReader(io.StringIO(text)))
    assert len(rows) == len(load_recording(RECORDING).ar_frames)
    # A frame without its own pose (held, lost: the recording may have none) has no
    # reprojection error, an empty field rather than a NaN.
    assert all(row["reprojection_px"] == "" for row in rows if row["status"] != "tracked")
    ev = _strict_json((out / "truth_errors.json").read_text())
    assert ev["pose_frames"] == len(rows)
    report = (out / "report.html").read_text()
    assert ">nan<" not in report and "pose_errors" not in report


# 5. A placement off the board ---------------------------------------------------------------

def test_a_placement_must_stand_within_one_board_diagonal_of_the_board():
    board = load_recording(RECORDING).board
    w, h = board.size_m
    d = math.hypot(w, h)
    assert check_placement(None, board) is None
    for ok in ((w / 2, -h / 2), (0.0, 0.0), (w + 0.99 * d, -h / 2), (-0.7 * d, 0.7 * d)):
        assert check_placement(ok, board) == ok
    for far in ((1e6, 1e6), (w + 1.01 * d, -h / 2), (w / 2, -h - 1.01 * d),
                (-0.72 * d, 0.72 * d)):
        with pytest.raises(ParameterError) as e:
            check_placement(far, board)
        assert e.value.what == "placement" and f"({far[0]:g}, {far[1]:g})" in str(e.value)
    with pytest.raises(ParameterError, match=r"^placement: must be a finite number"):
        check_placement((float("nan"), 0.0), board)


@pytest.mark.parametrize("command", ["replay", "live"])
def test_cli_placement_off_the_board_is_one_line(tmp_path, cache, command):
    out = tmp_path / "out"
    rec = str(RECORDING)
    args = ("replay", rec, "--out", str(out)) if command == "replay" else (
        "live", "--camera", rec, "--probe", rec, "--port", "0", "--record", str(out))
    r = run(*args, "--mesh", "sphere_cluster", "--at", "1e6,1e6", cache=cache)
    _one_line_error(r, "--at", "(1e+06, 1e+06)", "board diagonal")
    assert "placement" not in r.stderr and not out.exists()


# 7. The viewer's address and the live session's transfer coefficients ------------------------

@pytest.mark.parametrize(("host", "words"), [
    ("garbage", "neither an IPv4 or IPv6 address"),
    ("256.1.1.1", "neither an IPv4 or IPv6 address"),
    ("http://127.0.0.1", "is a URL"),
    ("127.0.0.1:8080", "has a port"),
    ("192.0.2.1", "not an address of this machine"),  # TEST-NET-1
    ("example.invalid", "not looked up in DNS"),
])
def test_a_host_that_is_no_address_of_this_machine_is_refused_at_once(caplog, host, words):
    with caplog.at_level(logging.WARNING, logger="ar_relight.sinks.web"), \
            pytest.raises(ParameterError) as e:
        WebViewer(host=host, port=0)
    assert e.value.what == "host" and host in str(e.value) and words in str(e.value)
    assert not caplog.records  # no "reachable from other machines" before the refusal
    with pytest.raises(ParameterError):
        check_host(host)


def test_addresses_of_this_machine_are_accepted_and_only_loopback_is_quiet(caplog):
    with caplog.at_level(logging.WARNING, logger="ar_relight.sinks.web"):
        for host in ("127.0.0.1", "localhost", " 127.0.0.1 "):
            assert WebViewer(host=host, port=0).url.startswith(f"http://{host.strip()}:")
    assert not caplog.records
    with caplog.at_level(logging.WARNING, logger="ar_relight.sinks.web"):
        WebViewer(host="0.0.0.0", port=0)  # said when made, before any set-up
    assert any("other machines" in r.getMessage() for r in caplog.records)
    with pytest.raises(ParameterError, match=r"^host: must be an address"):
        check_host(8080)


def test_an_ipv6_literal_in_brackets_is_its_address():
    try:
        with socket.socket(socket.AF_INET6) as s:
            s.bind(("::1", 0))
    except OSError:
        pytest.skip("no IPv6 loopback on this machine")
    assert check_host("[::1]") == ["::1"]
    assert WebViewer(host="[::1]", port=0).url.startswith("http://[::1]:")


@pytest.mark.parametrize("host", ["garbage", "256.1.1.1", "http://127.0.0.1", "192.0.2.1"])
def test_cli_live_bad_host_is_one_line_naming_the_host(tmp_path, cache, host):
    out, rec = tmp_path / "out", str(RECORDING)
    r = run("live", "--camera", rec, "--probe", rec, "--mesh", "sphere_cluster", "--port",
            "0", "--host", host, "--record", str(out), cache=cache)
    _one_line_error(r, "--host", host)
    assert "--port" not in r.stderr and "reachable" not in r.stderr and not out.exists()


@pytest.mark.parametrize("value", [0, -3, True, 1.5])
def test_live_transfer_coeffs_below_one_are_refused_by_the_options(value):
    with pytest.raises(ParameterError) as e:
        LiveOptions(transfer_coeffs=value)
    assert e.value.what == "transfer_coeffs" and str(e.value).endswith(f"got {value!r}")
    assert LiveOptions(transfer_coeffs=64).transfer_coeffs == 64
    assert LiveOptions().transfer_coeffs is None


def test_cli_live_transfer_coeffs_zero_is_one_line(tmp_path, cache):
    out, rec = tmp_path / "out", str(RECORDING)
    r = run("live", "--camera", rec, "--probe", rec, "--mesh", "sphere_cluster", "--port",
            "0", "--transfer-coeffs", "0", "--record", str(out), cache=cache)
    _one_line_error(r, "--transfer-coeffs", "got 0")
    assert not out.exists()


def test_replay_max_frames_below_one_is_refused_by_the_options():
    for value in (0, -1, 2.5, True):
        with pytest.raises(ParameterError, match=r"^max_frames: must be an integer >= 1"):
            ReplayOptions(max_frames=value)
    assert ReplayOptions(max_frames=10**6).max_frames == 10**6
