"""The method registry: each method declares its settings, and every caller goes through it."""

import pytest

from ar_relight.cli import build_parser
from ar_relight.core.errors import ParameterError
from ar_relight.lighting.grid import GRID
from ar_relight.lighting.sources import SOURCES
from ar_relight.pipeline.options import SceneOptions
from ar_relight.prt.mesh import load_mesh
from ar_relight.relight.methods import METHODS, make_relighter, method


def test_each_method_declares_its_settings_with_defaults_in_their_domain():
    for m in METHODS.values():
        names = [p.name for p in m.params]
        assert len(names) == len(set(names)), m.name
        for p in m.params:
            assert p.check(p.default) == p.default, (m.name, p.name)
        if m.light_coeffs is not None:
            assert m.light_coeffs.param in names
    assert METHODS["paper"].needs_transfer and not METHODS["sh"].needs_transfer


def test_a_lighting_coefficient_count_means_each_methods_own_setting():
    assert method("sh").settings(light_coeffs=25) == {"order": 5}
    assert method("sh").light_coeffs_of({"order": 5}) == 25
    assert method("ng2003").settings(light_coeffs=200) == {"k": 200}
    assert method("paper").settings(light_coeffs=64)["keep"] == 64
    with pytest.raises(ParameterError, match=r"^light_coeffs: sh takes a square number"):
        method("sh").settings(light_coeffs=10)
    with pytest.raises(ParameterError, match=r"^light_coeffs: must be an integer in 1\.\.6144"):
        method("ng2003").settings(light_coeffs=10**9)
    with pytest.raises(ParameterError, match=r"^light_coeffs: method exact has no lighting"):
        method("exact").settings(light_coeffs=4)
    with pytest.raises(ParameterError, match="also given"):
        method("sh").settings(light_coeffs=16, order=4)
    with pytest.raises(ParameterError, match=r"^method: unknown method 'nope'; valid names: "
                                             r"paper, exact, sh, ng2003"):
        method("nope")


def test_make_relighter_checks_settings_before_any_precompute():
    mesh = load_mesh("sphere_cluster")
    # Refused from the declaration alone: neither visibility rays nor a transfer are needed.
    with pytest.raises(ParameterError, match=r"^grid: not a setting of method sh"):
        make_relighter("sh", mesh, grid=8)
    with pytest.raises(ParameterError, match=r"^order: must be an integer in 1\.\.8, got 9"):
        make_relighter("sh", mesh, order=9)
    with pytest.raises(ParameterError, match=r"^transfer: method 'paper' needs"):
        make_relighter("paper", mesh)


def test_the_cli_and_the_scene_options_read_their_defaults_from_the_declarations():
    p = build_parser()
    replay = p.parse_args(["replay", "rec", "--mesh", "m", "--out", "o"])
    # replay's and live's method flags, as relight's: "not given", the method fills them in.
    assert (replay.method, replay.grid, replay.sources) == ("paper", None, None)
    assert SceneOptions().grid == GRID.default and SceneOptions().sources == SOURCES.default
    assert SceneOptions().method_settings == method("paper").settings()
    relight = p.parse_args(["relight", "m", "e.exr", "--out", "o.npz"])
    # relight's method flags default to "not given": the chosen method fills its own in.
    assert relight.grid is None and relight.light_coeffs is None
    text = p._subparsers._group_actions[0].choices["relight"].format_help()
    for m in METHODS.values():
        assert m.name in text
        if m.light_coeffs:
            assert m.light_coeffs.meaning.split(" (")[0] in " ".join(text.split())
    with pytest.raises(ParameterError, match=r"^sources: "):
        SceneOptions(sources=-1)


def test_the_scene_options_check_the_method_and_its_settings_once():
    o = SceneOptions(method="sh", method_settings={"order": 3})
    assert o.method_settings == {"order": 3} and o.grid is None and o.sources is None
    assert SceneOptions(method="ng2003").method_settings == {"k": 100}
    assert SceneOptions(grid=16).method_settings["grid"] == 16
    with pytest.raises(ParameterError, match=r"^grid: not a setting of method sh"):
        SceneOptions(method="sh", grid=16)
    with pytest.raises(ParameterError, match=r"^method: exact is too slow for replay and "
                                             r"live: it integrates every vertex's own"):
        SceneOptions(method="exact")
    with pytest.raises(ParameterError, match=r"^grid: given twice"):
        SceneOptions(grid=16, method_settings={"grid": 8})
    with pytest.raises(ParameterError, match=r"^keep: must be in 1\.\.4096"):
        SceneOptions(method_settings={"keep": 5000})


def test_every_method_that_follows_the_light_declares_its_budget():
    names = {n: m.budget.name for n, m in METHODS.items() if not m.not_live}
    assert names == {"paper": "transfer_coeffs", "sh": "order", "ng2003": "k"}
    assert METHODS["exact"].not_live and METHODS["exact"].budget is None
    assert METHODS["sh"].budget is METHODS["sh"].param("order")  # one declaration


@pytest.fixture(scope="module")
def peers():
    from ar_relight.relight import worldvis
    from ar_relight.relight.ng2003 import NgPRT
    from ar_relight.relight.sh import SHPRT

    mesh = load_mesh("sphere_cluster")
    vis = worldvis.cube_visibility(mesh, worldvis.CUBE_RES, workers=1)
    return {"sh": make_relighter("sh", mesh, prt=SHPRT.precompute(mesh, visibility=vis)),
            "ng2003": make_relighter("ng2003", mesh, prt=NgPRT.precompute(mesh,
                                                                           visibility=vis))}


@pytest.mark.parametrize("name", ["sh", "ng2003"])
def test_the_peers_follow_the_relighter_protocol(peers, name):
    """prepare once, one full fidelity, lighting from the prepared or the raw map alike, a
    budget that changes the lighting."""
    import numpy as np

    r = peers[name]
    env = np.full((16, 32, 3), 0.5, np.float32)
    env[4, 9] = 50.0
    assert r.fidelities == ("full",) and r.budget_keeps_lighting is False
    prepared = r.prepare(env)
    lit = r.lighting(prepared, fidelity="full")
    assert lit.fidelity == "full" and lit.budget == r.budget
    np.testing.assert_array_equal(r.shade(lit), r.shade(r.lighting(env)))
    out = np.empty((len(r.prt.albedo), 3), np.float32)
    assert r.shade(lit, out=out) is out
    with pytest.raises(ParameterError, match=rf"^fidelity: {name} builds full, got 'coarse'"):
        r.lighting(prepared, fidelity="coarse")
    bad = env.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ParameterError, match=r"^env: 1 of 1536 values are NaN or Inf"):
        r.prepare(bad)
    before, small, shaded = r.budget, {"sh": 2, "ng2003": 5}[name], r.shade(lit)
    try:
        r.set_budget(small)
        assert r.budget == small and r.lighting(prepared).budget == small
        assert not np.array_equal(r.shade(r.lighting(prepared)), shaded)
        # A lighting is shaded at the budget it was built with.
        np.testing.assert_array_equal(r.shade(lit), shaded)
    finally:
        r.set_budget(before)
