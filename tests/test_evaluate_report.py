"""The lines ``ar-relight replay`` prints for an evaluation (``evaluate.report.summary_lines``)."""

import pytest

from ar_relight.evaluate import summary_lines

EV = {"pose_frames": 120, "rotation_median_deg": 0.1234, "translation_median_m": 0.00123,
      "within_latency": [3, 17], "composites": [{}, {}], "truth_noise": {"object_rel": 0.0045},
      "object_mean_rel_median": -0.0123, "object_rel_rms_median": 0.06,
      "shadow_rel_rms_median": 0.1, "shadow_bare_rel_rms_median": 0.3, "psnr_db_median": 34.56}


def test_every_section_in_order():
    assert summary_lines(EV) == [
        "  pose vs truth (120 frames): rotation median 0.123 deg, translation median 1.23 mm",
        "  truth frames 3, 17 left out: shown while the light's change was still on its way "
        "(latency)",
        "  composite vs truth (2 frames, median): object mean -1.2%, 6.0% rel. RMS; shadow "
        "10.0% rel. RMS (bare frame 30.0%); PSNR 34.6 dB; truth noise 0.4%"]


def test_a_value_the_evaluation_could_not_give_is_a_dash():
    ev = {**EV, "psnr_db_median": None, "truth_noise": {}, "within_latency": []}
    del ev["rotation_median_deg"]
    assert summary_lines(ev) == [
        "  composite vs truth (2 frames, median): object mean -1.2%, 6.0% rel. RMS; shadow "
        "10.0% rel. RMS (bare frame 30.0%); PSNR – dB; truth noise –"]


def test_no_evaluation_prints_nothing():
    assert summary_lines(None) == [] and summary_lines({}) == []


def test_pooled_figures_and_the_camera_scale_lead():
    ev = {**EV, "pooled": {"frames": 2, "object_mean_rel": 0.004, "object_rel_rms": 0.031,
                           "object_mean_rel_rgb": [0.01, None, -0.02],
                           "interior_mean_rel": -0.001, "interior_rel_rms": 0.02,
                           "shadow_rel_rms": 0.025, "psnr_db": 36.04},
          "camera_scale": {"steps": [{"frame": 30, "factor": 2.0, "announced": False,
                                      "recovery_s": 0.1}, {"frame": 90, "factor": 0.5,
                                                           "announced": True,
                                                           "recovery_s": None}]}}
    lines = summary_lines(ev)
    assert lines[2] == ("  composite vs truth (all 2 scored frames, every covered pixel): "
                        "object mean +0.4% (R/G/B +1.0%/–/-2.0%), 3.1% rel. RMS; interior "
                        "(fully covered pixels) mean -0.1%, 2.0% rel. RMS; shadow 2.5% rel. "
                        "RMS; PSNR 36.0 dB over object and shadow")
    ev["pooled"].update(interior_ssim=0.9589, interior_gradient_energy=0.9113)
    assert summary_lines(ev)[3] == ("  detail kept (interior): SSIM 0.959, gradient energy "
                                    "0.911 of the truth's")
    assert lines[3:5] == [
        "  camera scale: unannounced 2x exposure step at frame 30 followed, within 2 % of its "
        "settled value in 0.10 s",
        "  camera scale: announced 0.5x exposure step at frame 90 not followed"]


def test_the_reports_truth_summary_is_over_every_pixel_at_once_and_per_channel():
    """report.html's headline pools the frames' pixels (a small frame weighs by its pixels, not
    as one of the frames' median), and says the mean per channel."""
    from types import SimpleNamespace

    from ar_relight.evaluate.report import report_truth

    def row(frame, n, ours, truth, rgb):
        sums = {"n": n, "ours": ours, "truth": truth, "sq_diff": 0.0, "sq_truth": 1.0,
                "ours_rgb": rgb, "truth_rgb": [truth / 3] * 3}
        return {"frame": frame, "object_mean_rel": ours / truth - 1, "sums": {"object": sums}}

    rows = [row(0, 100, 110.0, 100.0, [40.0, 35.0, 35.0]),
            row(1, 10, 9.0, 10.0, [3.0, 3.0, 3.0]), row(2, 10, 9.0, 10.0, [3.0, 3.0, 3.0])]
    rec = SimpleNamespace(ar_frames=())
    s = report_truth([], rows, {}, {}, rec, None, {"object_rel": 0.01, "shadow_rel": 0.02})[
        "summary"]
    assert s["object_mean_rel"] == pytest.approx((110 + 9 + 9) / 120 - 1)  # median: -10 %
    assert s["object_mean_rel_rgb"] == pytest.approx([46 / 40 - 1, 41 / 40 - 1, 41 / 40 - 1])
