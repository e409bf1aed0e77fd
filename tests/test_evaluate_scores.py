"""The evaluation's scores on synthetic inputs: pooled figures are the figures of all pixels at
once, frames are left out only within the measured latency, and a camera-scale step is timed
from the estimate's own settled value."""

from types import SimpleNamespace

import numpy as np
import pytest

from ar_relight.evaluate.errors import pooled
from ar_relight.evaluate.replay import scale_follow, within_latency

_Y = np.array([0.2126, 0.7152, 0.0722])


def _sums(ours, truth):
    yo, yt = ours @ _Y, truth @ _Y
    return {"n": len(yo), "ours": yo.sum(), "truth": yt.sum(), "sq_diff": ((yo - yt) ** 2).sum(),
            "sq_truth": (yt ** 2).sum(), "ours_rgb": ours.sum(0).tolist(),
            "truth_rgb": truth.sum(0).tolist()}


def test_pooled_is_every_pixel_at_once():
    rng = np.random.default_rng(0)
    parts = [(rng.uniform(0.5, 2, (n, 3)), rng.uniform(0.5, 2, (n, 3))) for n in (10, 300, 45)]
    rows = [{"sums": {"object": _sums(o, t), "psnr": {"n": 3 * len(o), "sq_diff": 12.0}}}
            for o, t in parts]
    p = pooled(rows)
    o, t = (np.concatenate([x[k] for x in parts]) for k in (0, 1))
    yo, yt = o @ _Y, t @ _Y
    assert p["object_mean_rel"] == pytest.approx(yo.sum() / yt.sum() - 1)
    assert p["object_rel_rms"] == pytest.approx(np.sqrt(((yo - yt) ** 2).sum() / (yt ** 2).sum()))
    np.testing.assert_allclose(p["object_mean_rel_rgb"], o.sum(0) / t.sum(0) - 1)
    assert p["psnr_db"] == pytest.approx(10 * np.log10(255 ** 2 * 3 * 355 / 36.0))
    assert p["shadow_mean_rel"] is None and p["frames"] == 3


def test_only_frames_still_showing_another_light_are_left_out():
    truth = {"lighting_states": [{"name": "a"}, {"name": "b"}],
             "probe_sequences": [{"id": "s0", "state": "a"}, {"id": "s1", "state": "b"}],
             "frame_state": [0] * 10 + [1] * 10}
    events = [{"sequence": "s0", "versions": [{"version": 1}, {"version": 2}]},
              {"sequence": "s1", "versions": [{"version": 3}]}]
    rows = [{"frame": i, "lighting_version": 2 if i < 14 else 3} for i in range(20)]
    tframes = [SimpleNamespace(frame=i, state=None) for i in (3, 9, 12, 15, 19)]
    late = within_latency(SimpleNamespace(rows=rows, lighting=events), None, truth, tframes)
    assert late == {12}


def _rows(est):
    return [{"frame": i, **{f"camera_scale_{c}": v[k] for k, c in enumerate("rgb")}}
            for i, v in enumerate(est)]


def test_a_followed_step_is_timed_from_the_estimates_settled_value():
    n, f0, fps = 120, 30, 30.0
    true = [[1.0, 1.0, 1.0] if i < f0 else [2.0, 2.0, 2.0] for i in range(n)]
    truth = {"camera_scale": true, "ar_exposure_steps": [{"frame": f0, "factor": 2.0,
                                                          "announced": False}]}
    # The estimate takes 3 frames to flip and settles 1.5 % off the truth on one channel (the
    # recovered response's shape between the table's two levels).
    est = [[1.0, 1.0, 1.0] if i < f0 + 3 else [2.0, 2.03, 2.0] for i in range(n)]
    out = scale_follow(SimpleNamespace(rows=_rows(est)), truth, fps)
    (step,) = out["steps"]
    assert step["recovery_s"] == pytest.approx(3 / fps)
    np.testing.assert_allclose(step["settled_over_before"], [1.0, 1.015, 1.0])
    # Not followed: the estimate stays where it was.
    stuck = scale_follow(SimpleNamespace(rows=_rows([[1.0, 1.0, 1.0]] * n)), truth, fps)
    assert stuck["steps"][0]["recovery_s"] is None
    assert stuck["median_abs_error_rgb"] == pytest.approx([0.5, 0.5, 0.5])
    assert scale_follow(SimpleNamespace(rows=[]), {"camera_scale": None}, fps) is None
