"""The error budget (``bench composite``) on both recordings' first two truth frames: each
row replaces one piece with its true value, and what the rows say about the physics holds."""

import json
from pathlib import Path

import pytest

from ar_relight.bench.composite import budget
from ar_relight.core.recording import load_recording
from ar_relight.pipeline import Replay, ReplayOptions

ROOT = Path(__file__).resolve().parents[1] / "recordings"


@pytest.fixture(scope="module", params=["tabletop_default", "tabletop_cup"])
def budget_rows(request):
    rec = load_recording(ROOT / request.param)
    truth = json.loads((rec.truth / "truth.json").read_text())
    frames = sorted(c["frame"] for c in truth["composites"])[:2]
    xy = truth["object"]["placement_xy_m"]
    opts = ReplayOptions(max_frames=frames[-1] + 1, placement=tuple(xy))
    opts.keep_frames = tuple(frames)
    replay = Replay(rec, truth["object"]["name"], opts)
    result = replay.run()
    rows, per_row = budget(replay, result, truth)
    return {r["swap"]: r for r in rows}, per_row, rec


def test_every_row_scores_both_frames(budget_rows):
    rows, per_row, rec = budget_rows
    # Both recordings say where their probe stood: a row with its map not moved.
    assert rec.probe_position_m is not None
    assert "the probe's map not moved to the object" in rows
    assert len(rows) == 13
    for r in per_row:
        assert len(r) == 2 and all(x["object_px"] > 1000 for x in r)


def test_the_rows_say_what_the_physics_says(budget_rows):
    rows, _, _ = budget_rows
    ours = rows["ours (offline, cameras aligned as the pipeline does)"]
    off = rows["ours with --bounces 0"]
    direct = rows["direct-light truth, ours --bounces 0"]
    # The truth's own indirect share, from its direct-light renders: ours --bounces 0 against
    # both truths gives full / direct = (1 + direct error) / (1 + full error).
    indirect_gain = (1 + direct["object_mean_rel"]) / (1 + off["object_mean_rel"]) - 1
    # Interreflection to find: more than the direct light's own 5 % tolerance (below).
    assert indirect_gain > 0.05, (direct, off)
    # The bounce puts indirect light back: the gain is a ratio of our own two runs, so the
    # direct light's scale cancels. The probe stands above the table, so --bounces 0 is
    # already lit from below by the table as the probe saw it (its map's lower hemisphere,
    # unshadowed): the bounce adds the object's own interreflection and the table's shadow in
    # place of that, less than the truth's whole indirect share; it must still add light and
    # bring the object nearer the full truth than --bounces 0.
    gain = (1 + ours["object_mean_rel"]) / (1 + off["object_mean_rel"]) - 1
    assert 0 < gain < indirect_gain, (ours, off, direct)
    assert abs(ours["object_mean_rel"]) < abs(off["object_mean_rel"]), (ours, off)
    # --bounces 0 holds more than the direct light (the map's table below the object) and
    # less than every bounce: brighter than the direct-light truth, darker than the full one.
    assert direct["object_mean_rel"] > 0 > off["object_mean_rel"], (direct, off)
    # With every piece true, what is left is the method's: within the 2 % target.
    assert abs(rows["all true (pose, map, response, scale, albedo)"]["object_mean_rel"]) < 0.02
    # The two cameras disagree by far more than any target (the worlds' AR cameras are 2.5x
    # and 0.45x their probes): with scale 1 the object is off by more than 30 %, the aligned
    # composite is not.
    unaligned = rows["cameras not aligned (scale 1)"]
    assert abs(unaligned["object_mean_rel"]) > 0.3 > abs(ours["object_mean_rel"]), unaligned
    # Where the probe stood beside the object, its map moved to the object puts the lamps
    # where the object sees them: the shadow falls nearer the truth's than with the map as
    # the probe saw it (the figures are in BENCHMARKS.md).
    unmoved = rows.get("the probe's map not moved to the object")
    if unmoved is not None:
        assert unmoved["shadow_rel_rms"] > ours["shadow_rel_rms"], (unmoved, ours)
    # The true pose moves the rim, not the light: the tracked pose is within its targets
    # (0.5 deg), and turning the light by 0.5 deg changes a cosine by at most
    # sin(0.5 deg) = 0.9 % of the irradiance: the interior's mean within 1 %.
    pose = rows["true pose and intrinsics"]
    assert abs(pose["interior_mean_rel"] - ours["interior_mean_rel"]) < 0.01
