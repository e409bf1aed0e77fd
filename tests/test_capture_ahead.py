"""The map assembled ahead (ProbeCapture.ahead / MapAhead): each view's share added as soon as
the view is merged gives capture()'s map, mask and statistics."""

import dataclasses
import logging
from types import SimpleNamespace

import numpy as np
import pytest

from ar_relight.capture import ProbeCapture
from ar_relight.core.calibration import read_calibration
from ar_relight.core.errors import InputError, ParameterError

U32 = 2.0 ** -24  # float32 unit roundoff


@pytest.fixture(scope="module")
def cap(recording, probe_response):
    """The worker's capture: a 256 x 128 map from the bundled 12-view rig."""
    return ProbeCapture(read_calibration(recording.probe_calibration), probe_response, 128)


@pytest.fixture(scope="module")
def merged(cap, probe_brackets):
    """Every view of both sequences merged: {sequence id: {view index: MergeResult}}."""
    op = cap.operator(probe_brackets["seq_000"])
    return {sid: {i: cap.merge_view(b, op) for i, b in enumerate(brackets)}
            for sid, brackets in probe_brackets.items()}


def summation_bound(op):
    """(H, 2H, 1) relative bound between the ahead and the one-product map, per pixel.

    Both sum the same float32 products a_ij x_j >= 0 of the pixel's m operator entries (in
    one run today; per view, then V partial sums, ahead). A float32 sum of non-negative
    terms is within gamma_k = k u / (1 - k u) of the exact sum S, k its longest chain of
    additions (m today, at most m + V ahead), so |ahead - today| <= 2 gamma_(m+V) S and
    S <= today / (1 - gamma_(m+V)).
    """
    k = np.diff(op.matrix.indptr) + op.n_views
    g = k * U32 / (1 - k * U32)
    return (2 * g / (1 - g)).reshape(op.height, 2 * op.height, 1)


def assert_same_result(ahead, today, op):
    bound = summation_bound(op)
    assert ahead.env.shape == today.env.shape and ahead.env.dtype == np.float32
    assert np.all(np.abs(ahead.env - today.env) <= bound * today.env)
    np.testing.assert_array_equal(ahead.lower_bound, today.lower_bound)
    np.testing.assert_array_equal(ahead.filled, today.filled)
    assert ahead.timings_ms.keys() == today.timings_ms.keys()
    assert ahead.stats.keys() == today.stats.keys()
    for key, value in today.stats.items():
        if key == "lower_bound_power_fraction":
            # A ratio of two sums of the map's power: each within max(bound) of today's.
            assert ahead.stats[key] == pytest.approx(value, rel=4 * bound.max(), abs=1e-300)
        else:
            assert ahead.stats[key] == value, key


@pytest.mark.parametrize("order", ["rig", "reversed", "shuffled"])
def test_views_added_in_any_order_give_the_captured_map(cap, probe_brackets, merged, order):
    for sid, brackets in probe_brackets.items():
        today = cap.capture(brackets, f"probe sequence {sid}", merged=merged[sid])
        views = list(range(len(brackets)))
        if order == "reversed":
            views.reverse()
        elif order == "shuffled":
            np.random.default_rng(7).shuffle(views)
        acc = cap.ahead(brackets, f"probe sequence {sid}")
        for i in views:
            acc.add(i, brackets[i], merged[sid][i])
        assert acc.added == frozenset(range(12))
        assert_same_result(acc.finish(), today, acc.operator)


def test_finish_merges_the_views_not_added_yet(cap, probe_brackets, merged):
    brackets = probe_brackets["seq_001"]
    today = cap.capture(brackets)  # every view merged here
    acc = cap.ahead(brackets)
    for i in range(9):
        acc.add(i, brackets[i], merged["seq_001"][i])
    result = acc.finish({i: brackets[i] for i in range(9, 12)})
    assert_same_result(result, today, acc.operator)
    assert result.timings_ms["operator_ms"] == 0.0
    assert acc.ahead_ms > 0


def test_the_rig_stand_ins_of_a_live_session_start_the_map(cap, probe_brackets, merged,
                                                           recording):
    """A live session knows every view's angles and the frame size before its frames."""
    seq = recording.probe_sequences[0]
    brackets = probe_brackets[seq.id]
    rig = [SimpleNamespace(yaw_deg=float(v.yaw_deg), pitch_deg=float(v.pitch_deg),
                           shape=brackets[0].shape) for v in seq.views]
    acc = cap.ahead(rig, f"probe sequence {seq.id}")
    assert acc.operator is cap.operator(brackets)  # built once, shared with capture()
    for i, b in enumerate(brackets):
        acc.add(i, b, merged[seq.id][i])
    assert_same_result(acc.finish(), cap.capture(brackets, merged=merged[seq.id]),
                       acc.operator)


def test_a_lamp_clipped_in_every_exposure_gives_the_same_lower_bound(cap, probe_brackets,
                                                                      caplog):
    """The clipped share is summed only for views with clipped pixels; the mask is the same
    bit for bit (a sum of non-negative float32 terms is > 0 iff one term is)."""
    views = list(probe_brackets["seq_000"])
    for k, (y, x) in ((4, (200, 300)), (5, (20, 600))):  # one bulb inside, one at an edge
        frames = views[k].frames.copy()
        frames[:, y:y + 16, x:x + 16] = 255
        views[k] = dataclasses.replace(views[k], frames=frames)
    with caplog.at_level(logging.WARNING, logger="ar_relight.capture.probe"):
        today = cap.capture(views, "seq_lamp")
        acc = cap.ahead(views, "seq_lamp")
        for i in (11, 5, 0, 4):
            acc.add(i, views[i], cap.merge_view(views[i], acc.operator))
        ahead = acc.finish({i: views[i] for i in range(12) if i not in acc.added})
    assert today.lower_bound.any() and today.stats["lower_bound_power_fraction"] > 0
    assert_same_result(ahead, today, acc.operator)
    assert caplog.text.count("as a lower bound") == 2  # the warning, once each


def test_empty_views_are_reported_and_all_black_refused_alike(cap, probe_brackets):
    views = list(probe_brackets["seq_000"])
    black = [dataclasses.replace(b, frames=np.zeros_like(b.frames)) for b in views]
    some = views[:3] + [black[3]] + views[4:]
    acc = cap.ahead(some, "seq_b")
    for i in range(11):
        acc.add(i, some[i], cap.merge_view(some[i], acc.operator))
    result = acc.finish({11: some[11]})
    assert result.stats["empty_views"] == cap.capture(some, "seq_b").stats["empty_views"]
    assert result.stats["empty_views"] == [{"view": 3, "file": views[3].files[0],
                                            "kind": "black"}]
    acc = cap.ahead(black, "seq_b")
    for i in range(12):
        acc.add(i, black[i], cap.merge_view(black[i], acc.operator))
    with pytest.raises(InputError, match=r"^seq_b: all 12 views are black \(levels <= 2\)"):
        acc.finish()


def test_a_view_added_twice_out_of_range_or_missing_is_refused(cap, probe_brackets, merged):
    brackets, m = probe_brackets["seq_000"], merged["seq_000"]
    acc = cap.ahead(brackets, "seq_x")
    acc.add(2, brackets[2], m[2])
    with pytest.raises(ParameterError, match=r"^index: view 2 of seq_x was added already"):
        acc.add(2, brackets[2], m[2])
    for bad in (12, -1, 1.5, "3"):
        with pytest.raises(ParameterError, match=r"^index: "):
            acc.add(bad, brackets[0], m[0])
    with pytest.raises(ParameterError, match=r"^brackets: view 2 of seq_x was added already"):
        acc.finish({2: brackets[2]})
    with pytest.raises(ParameterError, match=r"^brackets: views \[0, 1, 3, 4, 5, 6, 7, 8, 9, "
                                             r"10, 11\] of seq_x were neither added nor given"):
        acc.finish()
    # The refusals above left the sum as it was: finishing now gives the captured map.
    for i in set(range(12)) - {2}:
        acc.add(i, brackets[i], m[i])
    assert_same_result(acc.finish(), cap.capture(brackets, merged=m), acc.operator)
    with pytest.raises(RuntimeError, match="already finished"):
        acc.add(0, brackets[0], m[0])
    with pytest.raises(RuntimeError, match="already finished"):
        acc.finish()


def test_a_view_of_another_size_is_refused_naming_it(cap, probe_brackets, merged):
    brackets, m = probe_brackets["seq_000"], merged["seq_000"]
    acc = cap.ahead(brackets, "seq_x")
    small = dataclasses.replace(brackets[3], frames=brackets[3].frames[:, :240, :320])
    with pytest.raises(InputError, match=rf"^{brackets[3].files[0]}: frame is 320x240, "
                                         r"expected 640x480 like the other views of seq_x"):
        acc.add(3, small, m[3])
    with pytest.raises(InputError, match=rf"^{brackets[3].files[0]}: frame is 320x240"):
        acc.finish({3: small})
    cut = dataclasses.replace(m[3], radiance=m[3].radiance[:100])
    with pytest.raises(InputError, match=r"^views\[3\]: expected 320x240 reduced radiance, "
                                         r"got 320x100"):
        acc.add(3, brackets[3], cut)
    assert acc.added == frozenset()


def test_shares_that_do_not_fit_in_memory_are_refused(recording, probe_response,
                                                      probe_brackets, monkeypatch):
    from ar_relight.core import memory

    small = ProbeCapture(read_calibration(recording.probe_calibration), probe_response, 16)
    brackets = probe_brackets["seq_000"]
    small.operator(brackets)  # built while the memory is there
    monkeypatch.setattr(memory, "available_bytes", lambda: 2**16)
    with pytest.raises(ParameterError, match=r"^height: assembling a 32x16 map view by view "
                                             r"needs another [\d,.]+ GiB for the panorama "
                                             r"operator's per-view shares, more than 80% of "
                                             r"the 0.0 GiB available; choose a smaller map"):
        small.ahead(brackets)
