"""Every registered method against the relighter contract (``relight.base``)."""

import numpy as np
import pytest
import trimesh

from ar_relight.prt.mesh import load_mesh
from ar_relight.prt.precompute import precompute
from ar_relight.relight.base import Relighter
from ar_relight.relight.methods import METHODS, live_method, live_methods, make_relighter


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """An icosphere (42 vertices) with its 16 x 16 transfer: every hemisphere open."""
    tmp = tmp_path_factory.mktemp("tiny")
    trimesh.creation.icosphere(subdivisions=1).export(tmp / "tiny.ply")
    m = load_mesh(tmp / "tiny.ply", res=16)
    return m, precompute(m, res=16, out=tmp / "tiny.npz", workers=1).transfer


def test_every_method_is_a_relighter_declared_once():
    for name, m in METHODS.items():
        assert issubclass(m.relighter, Relighter) and m.relighter.name == name
        assert m.relighter.fidelities[-1] == "full"
    assert len({m.relighter for m in METHODS.values()}) == len(METHODS)


def test_the_live_methods_are_derived_from_the_declarations():
    assert live_methods() == tuple(n for n, m in METHODS.items() if m.live)
    assert "exact" not in live_methods() and METHODS["exact"].live is False
    for name in live_methods():
        assert live_method(name) is METHODS[name]


@pytest.mark.parametrize("name", list(METHODS))
def test_each_method_shades_a_tiny_mesh_as_the_contract_says(tiny, name):
    mesh, transfer = tiny
    r = make_relighter(name, mesh, transfer, **({"env_height": 16} if name in ("paper", "exact")
                                                else {}))
    assert isinstance(r, Relighter) and r.precompute_s >= 0 and r.nbytes > 0
    env = np.full((16, 32, 3), 0.5, np.float32)
    env[3, 7] = 20.0
    prepared = r.prepare(env)
    v = len(mesh.vertices)
    for fidelity in r.fidelities:
        lit = r.lighting(prepared, fidelity)
        assert lit.fidelity == fidelity
        radiance = r.shade(lit)
        assert radiance.shape == (v, 3) and radiance.dtype == np.float32
        assert np.isfinite(radiance).all()
        out = np.empty((v, 3), np.float32)
        assert r.shade(r.lighting(prepared, fidelity), out=out) is out
    assert r.relight(env).shape == (v, 3)
