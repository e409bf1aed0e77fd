"""The method registry: each method declares its settings, and every caller goes through it."""

import pytest

from ar_relight.cli import build_parser
from ar_relight.core.errors import ParameterError
from ar_relight.lighting.grid import GRID
from ar_relight.lighting.sources import SOURCES
from ar_relight.pipeline.common import SceneOptions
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
    assert (replay.grid, replay.sources) == (GRID.default, SOURCES.default)
    assert SceneOptions().grid == GRID.default and SceneOptions().sources == SOURCES.default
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
