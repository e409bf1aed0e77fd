"""The lighting worker's rebuilds with real relighters: one version per fidelity (coarse
first), a newer change of light superseding older rebuilds, the budget's two paths (shade
again, compute again), and the events' two latencies."""

import logging
from dataclasses import dataclass

import numpy as np
import pytest

from ar_relight.core.equirect import check_envmap
from ar_relight.core.errors import ParameterError
from ar_relight.pipeline.lighting import LightingWorker
from ar_relight.prt.mesh import load_mesh
from ar_relight.prt.plane import support_plane
from ar_relight.prt.precompute import precompute
from ar_relight.relight import worldvis
from ar_relight.relight.methods import METHODS, make_relighter
from ar_relight.relight.ng2003 import NgPRT
from ar_relight.relight.paper import GridRelighter
from ar_relight.relight.sh import SHPRT
from ar_relight.relight.shadow import ShadowRatio

H = 32  # map rows: small, the worker's bookkeeping is what is tested


@dataclass(frozen=True)
class _GridLighting:
    lighting: object  # a GridRelighter's Lighting
    fidelity: str


class TwoGridPaper:
    """The paper's method at two real grid sizes: a coarse version (G = 4) published before
    the full one (G = 16), each shaded by its own GridRelighter; a two-stage relighter with
    the protocol's names, whatever the paper's own coarse stage does."""

    name = "paper"
    fidelities = ("coarse", "full")
    budget_keeps_lighting = True

    def __init__(self, transfer, mesh, grids=(4, 16)):
        self.transfer = transfer
        self.by = {f: GridRelighter(transfer, mesh.normals, mesh.albedo, grid=g)
                   for f, g in zip(self.fidelities, grids, strict=True)}

    def prepare(self, env):
        return check_envmap(env)

    def lighting(self, prepared, fidelity=None, out=None):
        fid = fidelity or self.fidelities[-1]
        return _GridLighting(self.by[fid].lighting(prepared), fid)

    def shade(self, lighting, out=None):
        return self.by[lighting.fidelity].shade(lighting.lighting, out)

    @property
    def budget(self):
        return self.by["full"].transfer_coeffs

    def set_budget(self, k):
        for r in self.by.values():
            r.set_transfer_coeffs(k)


@pytest.fixture(scope="module")
def scene():
    """The sphere cluster with its transfer, support plane and every relighter (the peers
    sharing one cube-map visibility)."""
    mesh = load_mesh("sphere_cluster")
    transfer = precompute(mesh).transfer
    vis = worldvis.cube_visibility(mesh, worldvis.CUBE_RES, workers=1)
    prts = {"sh": SHPRT.precompute(mesh, order=8, visibility=vis),
            "ng2003": NgPRT.precompute(mesh, visibility=vis)}
    plane = support_plane(mesh.vertices, mesh.faces, res=transfer.res,
                          charts=transfer.charts)
    return {"mesh": mesh, "transfer": transfer, "prts": prts, "plane": plane, "vis": vis}


def _relighter(scene, name):
    if name == "two_grids":
        return TwoGridPaper(scene["transfer"], scene["mesh"])
    if name == "paper":  # a small grid: quick to build, the same two versions
        return make_relighter("paper", scene["mesh"], scene["transfer"], grid=8)
    return make_relighter(name, scene["mesh"], prt=scene["prts"][name])


def _map(lamp_col, power=300.0):
    """A dim grey room with one small lamp in column ``lamp_col``: (H, 2H, 3) float32.
    Lamps in different places are different lights to the monitor."""
    env = np.full((H, 2 * H, 3), 0.2, np.float32)
    env[H // 4, lamp_col] = power
    return env


class _Published:
    """Every state the worker publishes, in order; ``then(state)`` runs once, after the
    next one (on the worker's thread, before its next stage)."""

    def __init__(self, then=None):
        self.states, self.then = [], then

    def __call__(self, state):
        self.states.append(state)
        then, self.then = self.then, None
        if then is not None:
            then(state)


def _worker(scene, name, then=None, shadow=False):
    seen = _Published(then)
    ratio = ShadowRatio(scene["plane"]) if shadow else None
    return LightingWorker(None, _relighter(scene, name), ratio, keep_going=True,
                          on_publish=seen), seen


def test_each_fidelity_is_published_coarse_first_with_one_shadow(scene):
    w, seen = _worker(scene, "two_grids", shadow=True)
    try:
        env = _map(10)
        w.submit_env(env, "room")
        w.drain()
        coarse, full = seen.states
        assert [(s.version, s.fidelity) for s in seen.states] == [(1, "coarse"), (2, "full")]
        assert {s.method for s in seen.states} == {"paper"} and coarse.budget is None
        # Each is its own grid's relighting of the same map: the coarse one really coarse.
        r = w.relighter.by
        np.testing.assert_array_equal(coarse.radiance, r["coarse"].relight(env))
        np.testing.assert_array_equal(full.radiance, r["full"].relight(env))
        assert not np.array_equal(coarse.radiance, full.radiance)
        # The shadow ratio is computed once per change of light and shared by its versions.
        assert coarse.shadow is full.shadow and coarse.shadow.min() < 1.0
        ev = w.events[-1]
        assert (ev["version"], ev["full_version"], ev["method"]) == (1, 2, "paper")
        assert [e["fidelity"] for e in ev["versions"]] == ["coarse", "full"]
        assert 0 < ev["versions"][0]["ready_ms"] <= ev["versions"][1]["ready_ms"]
        for k in ("prepare_ms", "shadow_ms", "coarse_lighting_ms", "full_shade_ms"):
            assert ev["timings_ms"][k] >= 0
    finally:
        w.close()


def test_the_papers_relighter_publishes_its_coarse_then_its_full_version(scene):
    w, seen = _worker(scene, "paper", shadow=True)
    try:
        env = _map(10)
        w.submit_env(env, "room")
        w.drain()
        r = w.relighter
        assert [(s.version, s.fidelity) for s in seen.states] == [(1, "coarse"), (2, "full")]
        prepared = r.prepare(env)
        for st in seen.states:
            np.testing.assert_array_equal(st.radiance,
                                          r.shade(r.lighting(prepared, fidelity=st.fidelity)))
        assert not np.array_equal(seen.states[0].radiance, seen.states[1].radiance)
        np.testing.assert_array_equal(seen.states[0].shadow, w.shadow.ratio(prepared))
    finally:
        w.close()


def test_events_record_the_first_frame_of_each_version_and_both_latencies(scene):
    w, _ = _worker(scene, "two_grids")
    try:
        for label, col in (("a", 10), ("b", 40)):
            w.submit_env(_map(col), label)
            w.drain()
        a, b = (e for e in w.events if e.get("full_version"))
        t0 = a["available_wall"]
        assert w.shown(a["version"], 3, t0 + 0.05) == pytest.approx(50.0)
        assert w.shown(a["version"], 4, t0 + 0.06) is None  # the first frame only
        w.shown(a["full_version"], 5, t0 + 0.08)
        assert (a["first_frame"], a["full_first_frame"]) == (3, 5)
        assert a["latency_ms"] == pytest.approx(50.0)
        assert a["full_latency_ms"] == pytest.approx(80.0)
        assert a["versions"][0]["first_frame"] == 3
        # A frame that shows the full version first: both latencies are that frame's.
        w.shown(b["full_version"], 9, b["available_wall"] + 0.1)
        assert b["first_frame"] == b["full_first_frame"] == 9
        assert b["latency_ms"] == b["full_latency_ms"] == pytest.approx(100.0)
        assert b["versions"][0]["first_frame"] is None  # its coarse version never shown
    finally:
        w.close()


def _order_of(labels):
    return {label: i for i, label in enumerate(labels)}


@pytest.mark.parametrize("name", ["paper", "two_grids", "sh"])
def test_a_newer_light_supersedes_the_running_rebuild_and_drops_queued_ones(scene, caplog,
                                                                            name):
    """Maps a, then b, c, d back to back while a's rebuild runs (submitted when a's first
    version is published): b and c never run, a stops before its next stage, d is built
    in full, and the versions never go back to an older map. Each queued one is superseded
    by the next."""
    labels = ["a", "b", "c", "d"]
    maps = {k: _map(8 + 12 * i) for i, k in enumerate(labels)}

    def newer(state):
        for k in labels[1:]:
            w.submit_env(maps[k], k)

    w, seen = _worker(scene, name, then=newer)
    try:
        with caplog.at_level(logging.INFO, logger="ar_relight.pipeline.lighting"):
            w.submit_env(maps["a"], "a")
            w.drain()
        order = _order_of(labels)
        shown = [order[s.sequence] for s in seen.states]
        assert shown == sorted(shown)  # never back to an older map
        fid = w.relighter.fidelities
        assert [(s.sequence, s.fidelity) for s in seen.states] == \
            [("a", fid[0])] + [("d", f) for f in fid]
        ev = {e["sequence"]: e for e in w.events}
        assert ev["b"]["superseded"] == "by c: dropped before it started"
        assert ev["c"]["superseded"] == "by d: dropped before it started"
        assert ev["b"]["versions"] == [] and ev["b"]["version"] is None
        if len(fid) > 1:  # a published its coarse version, then stopped
            assert ev["a"]["superseded"] == "by d before the full lighting"
            assert ev["a"]["full_version"] is None and ev["a"]["version"] == 1
        assert "superseded" not in ev["d"] and ev["d"]["full_version"] == seen.states[-1].version
        np.testing.assert_array_equal(seen.states[-1].radiance,
                                      w.relighter.shade(w.relighter.lighting(maps["d"])))
        said = [r.getMessage() for r in caplog.records if "superseded" in r.getMessage()]
        assert any(m.startswith("c: superseded by d") for m in said), said
    finally:
        w.close()


def test_a_rebuild_stopped_before_its_full_version_is_owed_even_to_the_same_light(scene):
    """a's rebuild is superseded after its coarse version by a map of the same light: the
    monitor sees no change, yet the newer one is built in full (else the coarse version
    would stay)."""
    env = _map(10)

    def same_light(state):
        w.submit_env(env.copy(), "a again")

    w, seen = _worker(scene, "two_grids", then=same_light)
    try:
        w.submit_env(env, "a")
        w.drain()
        assert [(s.sequence, s.fidelity) for s in seen.states] == [
            ("a", "coarse"), ("a again", "coarse"), ("a again", "full")]
        again = w.events[-1]
        assert again["relative_change"] < 0.02 and "skipped" not in again
        assert again["reason"] == "rebuilt after the superseded a"
        # Built in full, the same light queued again is skipped as usual.
        w.submit_env(env.copy(), "a third time")
        w.drain()
        assert "no relighting" in w.events[-1]["skipped"]
    finally:
        w.close()


def test_a_queued_forced_job_passes_its_force_to_the_job_that_supersedes_it(scene):
    env = _map(10)
    w, seen = _worker(scene, "sh")
    try:
        w.submit_env(env, "first")
        w.drain()

        def gate(state):  # both come while the worker is still in this callback
            w.submit_env(env.copy(), "recaptured", force=True, reason="recapture")
            w.submit_env(env.copy(), "scheduled")

        seen.then = gate
        w.submit_env(_map(40), "moved")
        w.drain()
        ev = w.events
        assert ev[-2]["sequence"] == "recaptured" and "dropped" in ev[-2]["superseded"]
        assert ev[-1]["sequence"] == "scheduled" and ev[-1]["reason"] == "recapture"
        assert seen.states[-1].sequence == "scheduled"
    finally:
        w.close()


@pytest.mark.parametrize("name", ["paper", "two_grids", "sh", "ng2003"])
def test_a_new_budget_shades_again_or_computes_the_lighting_again(scene, name):
    """The paper's budget (transfer coefficients) keeps the lighting: shaded again; sh's
    order and ng2003's k change the lighting: computed again from the last prepared map."""
    env = _map(10)
    w, seen = _worker(scene, name)
    r = w.relighter
    budget = {"paper": 8, "two_grids": 8, "sh": 2, "ng2003": 10}[name]
    try:
        w.submit_env(env, "room")
        w.drain()
        before = seen.states[-1]
        r_lighting = w._last[1]
        w.set_budget(budget)
        w.drain()
        st = seen.states[-1]
        assert st.budget == r.budget == budget and st.sequence == "room"
        assert st.version == before.version + len(
            r.fidelities if not r.budget_keeps_lighting else (1,))
        assert st.fidelity == r.fidelities[-1] and st.env is before.env
        text = METHODS[r.name].budget.help
        assert st.reason == f"{text}: {budget}" == w.events[-1]["reason"]
        if r.budget_keeps_lighting:
            assert w._last[1] is r_lighting  # the same lighting, shaded again
            np.testing.assert_array_equal(st.radiance, r.shade(r_lighting))
        else:
            assert w._last[1] is not r_lighting
            expected = r.prt.shade(r.prt.lighting(env, order=2), order=2) if name == "sh" \
                else r.prt.shade(r.prt.lighting(env, k=10))
            np.testing.assert_array_equal(st.radiance, expected)
        assert not np.array_equal(st.radiance, before.radiance)
    finally:
        w.close()


def test_a_budget_change_superseded_by_a_light_sets_the_budget_for_it(scene):
    w, seen = _worker(scene, "sh")
    try:
        w.submit_env(_map(10), "old")
        w.drain()

        def gate(state):
            w.set_budget(3)
            w.submit_env(_map(40), "new")

        seen.then = gate
        w.submit_env(_map(25), "between")
        w.drain()
        # Between's version, then new's at order 3; no version of the old map at order 3.
        assert [(s.sequence, s.budget) for s in seen.states] == [
            ("old", 4), ("between", 4), ("new", 3)]
        budget_event = next(e for e in w.events if e.get("reason") == "SH bands (order^2 "
                                                                       "coefficients per "
                                                                       "channel): 3")
        assert budget_event["superseded"] == "by new before the full lighting"
    finally:
        w.close()


def test_the_relighters_budget_choices_and_check(scene):
    """Every value of a short range, else the powers of two, the largest and the default;
    at most what the relighter's precompute holds."""
    sh, ng = (_relighter(scene, n) for n in ("sh", "ng2003"))
    paper = TwoGridPaper(scene["transfer"], scene["mesh"], grids=(2, 2))
    assert METHODS["sh"].budget_choices(sh) == tuple((v, str(v)) for v in range(8, 0, -1))
    sh4 = make_relighter("sh", scene["mesh"], order=3, prt=SHPRT.precompute(
        scene["mesh"], order=4, visibility=scene["vis"]))
    assert [v for v, _ in METHODS["sh"].budget_choices(sh4)] == [4, 3, 2, 1]
    with pytest.raises(ParameterError, match=r"^order: must be at most 4 for this object"):
        METHODS["sh"].check_budget(sh4, 5)
    choices = METHODS["paper"].budget_choices(paper)
    assert choices[0] == (None, "all") and choices[1] == (4096, "4096")
    assert [v for v, _ in choices[1:]] == [2 ** i for i in range(12, -1, -1)]
    ks = [v for v, _ in METHODS["ng2003"].budget_choices(ng)]
    assert ks[0] == 6144 and 100 in ks and ks == sorted(ks, reverse=True)
    with pytest.raises(ParameterError, match=r"^order: must be an integer in 1\.\.8, got 9"):
        METHODS["sh"].check_budget(sh, 9)
    with pytest.raises(ParameterError, match=r"^transfer_coeffs: must be at most 4096"):
        METHODS["paper"].check_budget(paper, 5000)
    with pytest.raises(ParameterError, match=r"^k: must be an integer in 1\.\.6144, got 'x'"):
        METHODS["ng2003"].check_budget(ng, "x")
    assert METHODS["paper"].check_budget(paper, None) is None
