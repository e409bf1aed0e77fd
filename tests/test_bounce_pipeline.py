"""The bounce in the pipeline: options and flags, ``VirtualObject.light``, the lighting worker
applying it after every shading, the table albedo estimated from the frames and applied
again, on a short replay of the bundled recording."""

import numpy as np
import pytest

import ar_relight.pipeline.replay as replay_module
import ar_relight.pipeline.session as session_module
from ar_relight.cli import build_parser
from ar_relight.core.errors import ParameterError
from ar_relight.pipeline.lighting import LightingWorker
from ar_relight.pipeline.options import SceneOptions
from ar_relight.pipeline.virtual_object import VirtualObject
from ar_relight.relight.bounce import parse_table_albedo

from conftest import RECORDING

MESH = "sphere_cluster"  # 528 vertices: spheres on the board, lit by one lamp
FRAMES = 30  # 1 s: the table albedo needs 4 tracked frames 0.2 s apart


def _replay(monkeypatch, bounces, table_albedo=None):
    """A short replay with these options; the objects it made. Replay's own calls pass the
    options' bounce settings and the object's interreflection where it does; this passes
    them where it does not yet (setdefault: what Replay gives wins)."""
    made = {}

    def obj(*a, **k):
        k.setdefault("bounces", bounces)
        k.setdefault("table_albedo", table_albedo)
        made["obj"] = VirtualObject(*a, **k)
        return made["obj"]

    def worker(*a, **k):
        k.setdefault("interreflection", made["obj"].interreflection)
        made["worker"] = LightingWorker(*a, **k)
        return made["worker"]

    with monkeypatch.context() as m:
        m.setattr(session_module, "VirtualObject", obj)
        m.setattr(session_module, "LightingWorker", worker)
        rp = replay_module.Replay(str(RECORDING), MESH, replay_module.ReplayOptions(
            max_frames=FRAMES, bounces=bounces, table_albedo=table_albedo,
            keep_frames=(FRAMES - 1,)))
        result = rp.run()
    return rp, result, made


@pytest.fixture(scope="module")
def runs():
    mp = pytest.MonkeyPatch()
    try:
        return {b: _replay(mp, b) for b in (0, 1)}
    finally:
        mp.undo()


def test_options_and_flags():
    assert SceneOptions().bounces == 4 and SceneOptions().table_albedo is None
    np.testing.assert_array_equal(SceneOptions(table_albedo=0.4).table_albedo,
                                  np.full(3, 0.4, np.float32))
    with pytest.raises(ParameterError, match="bounces"):
        SceneOptions(bounces=-1)
    with pytest.raises(ParameterError, match="table_albedo"):
        SceneOptions(table_albedo=(0.5, 2.0, 0.5))
    args = build_parser().parse_args(["replay", str(RECORDING), "--mesh", MESH, "--out", "x",
                                      "--bounces", "2", "--table-albedo", "0.3,0.4,0.5"])
    assert args.bounces == 2
    np.testing.assert_allclose(parse_table_albedo(args.table_albedo), [0.3, 0.4, 0.5])
    assert parse_table_albedo("auto") is None
    with pytest.raises(ParameterError, match="--table-albedo"):
        parse_table_albedo("grey")


def test_bounces_zero_is_todays_replay(runs):
    """bounces 0 builds no maps and the worker publishes the relighter's own arrays: the
    shading of the last version again, bit for bit, no bounce timings anywhere."""
    rp, result, made = runs[0]
    assert made["obj"].interreflection is None and made["obj"].bounces == 0
    state = made["worker"].latest()
    r = rp.relighter
    prepared = r.prepare(state.env)
    direct = r.shade(r.lighting(prepared, fidelity=state.fidelity))
    assert np.array_equal(state.radiance, direct)
    assert np.array_equal(state.shadow, rp.shadow.ratio(prepared))
    assert state.table_irradiance is None
    assert all("bounce_ms" not in v for e in result.lighting for v in e["versions"])
    radiance, ratio = made["obj"].light(state.env)
    assert np.array_equal(radiance, direct) and np.array_equal(ratio, state.shadow)


def test_table_albedo_estimated_and_applied_again(runs):
    """The truth world's table is 0.5 grey and the board under the object white 0.85 and
    black 0.04: the median over the plane lies between, near the table's (most of the plane
    is table). Radiometry (~3 % per channel) and the probe's map (a few %) set how near:
    within 0.1."""
    rp, result, made = runs[1]
    rho = made["obj"].interreflection.table_albedo
    assert rho is not None and rho.shape == (len(rp.plane.vertices), 3)
    assert np.all((rho >= 0.02) & (rho <= 1.0))
    assert np.all(np.abs(np.median(rho, axis=0) - 0.5) < 0.1)
    # Applied twice: from the first tracked frame, then from TABLE_FRAMES of them.
    table = [e for e in result.lighting if str(e.get("reason", "")).startswith("table albedo")]
    assert len(table) == 2 and all(t["versions"][0]["fidelity"] == "full" for t in table)
    assert made["worker"].latest().version == table[-1]["versions"][0]["version"]


def _sky_only(env):
    """The map with nothing below the horizon, (H, 2H, 3) float32: the table's light then
    comes only from the bounce, as on a probe that sees no table."""
    from ar_relight.core.equirect import pixel_directions

    env = env.copy()
    env[pixel_directions(env.shape[0])[..., 2] < 0] = 0.0
    return env


def _albedo_bound(obj):
    """The brightest albedo the object's light can bounce off: the spheres' 0.7 or the
    table's as estimated, per channel (3,). One bounce returns at most that fraction of the
    light that reaches the surfaces a vertex sees, and those lie under the same lamps as the
    object's lit side and partly in its shadow, so the mean change is below it."""
    return np.maximum(0.7, obj.interreflection.table_albedo.max(axis=0))


def test_bounce_changes_the_object_in_the_pipeline(runs):
    """The worker publishes what ``VirtualObject.light`` gives for its map, bounced, and the
    direct light alone under ``bounces 0`` is the run without the bounce. The recording's
    probe stands above the table, so without the bounce its map's lower hemisphere already
    lights the spheres from below with the table as the probe saw it, unshadowed; the bounce
    puts the table's light under the spheres' own shadow in its place and adds their
    interreflection, so the change may go either way, bounded by the albedo. The spheres
    light the table beside them: its ratio rises there, capped at 1.5. Every version was
    bounced."""
    s0, s1 = (runs[b][2]["worker"].latest() for b in (0, 1))
    obj = runs[1][2]["obj"]
    np.testing.assert_array_equal(s0.env, s1.env)
    bounced, ratio = obj.light(s1.env)
    np.testing.assert_allclose(s1.radiance, bounced, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(s1.shadow, ratio, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(obj.light(s1.env, bounces=0)[0], s0.radiance, rtol=1e-5,
                               atol=1e-7)
    change = s1.radiance.mean(axis=0) / s0.radiance.mean(axis=0) - 1
    assert np.all(np.abs(change) < _albedo_bound(obj)), change
    assert np.all(s1.shadow >= s0.shadow - 1e-6) and s1.shadow.max() <= 1.5
    assert s1.table_irradiance.shape == (3,) and np.all(s1.table_irradiance > 0)
    assert all("bounce_ms" in v for e in runs[1][1].lighting for v in e["versions"])


def test_bounce_brightens_the_object_plausibly(runs):
    """Under a map with nothing below the horizon one bounce only adds: albedo x (what the
    hemisphere sees of the object and table) x their radiance, a fraction of the lamp-lit
    side's. Expected: a mean gain above a few per cent (a fifth or more of each sphere's
    hemisphere is board and neighbours) and below the albedo, and the same vertices
    brightest (the lamp, not the bounce, sets the shading's shape)."""
    obj = runs[1][2]["obj"]
    env = _sky_only(runs[1][2]["worker"].latest().env)
    bounced, _ = obj.light(env)
    direct, _ = obj.light(env, bounces=0)
    gain = bounced.mean(axis=0) / direct.mean(axis=0) - 1
    assert np.all((gain > 0.02) & (gain < _albedo_bound(obj))), gain
    assert np.corrcoef(direct[:, 1], bounced[:, 1])[0, 1] > 0.95


def test_light_in_one_call(runs):
    """``VirtualObject.light``: the full version, bounced, with the table albedo given."""
    rp, _, made = runs[1]
    obj, env = made["obj"], made["worker"].latest().env
    grey, ratio = obj.light(env, table_albedo=0.5)
    white, _ = obj.light(env, table_albedo=0.85)
    assert grey.shape == (len(obj.vertices), 3) and ratio.shape == (len(rp.plane.vertices),)
    assert white.mean() > grey.mean()  # a brighter table gives more light back


@pytest.mark.parametrize("method", ["sh", "ng2003"])
def test_every_method_gets_the_bounce(runs, method):
    """The bounce reads only the shading's radiance: the peers' gain under one map equals the
    paper's to within their direct light's difference (their relative errors against each
    other are ~1-3 %, so the gain agrees within 0.01)."""
    from ar_relight.core.recording import load_recording

    env = _sky_only(runs[1][2]["worker"].latest().env)
    gains = {}
    for name in ("paper", method):
        obj = VirtualObject(MESH, load_recording(RECORDING).board, name, table_albedo=0.5)
        bounced, _ = obj.light(env)
        ir, obj.interreflection = obj.interreflection, None
        direct, _ = obj.light(env)
        obj.interreflection = ir
        gains[name] = bounced.mean(axis=0) / direct.mean(axis=0) - 1
    assert np.all(gains["paper"] > 0.02)
    np.testing.assert_allclose(gains[method], gains["paper"], atol=0.01)
