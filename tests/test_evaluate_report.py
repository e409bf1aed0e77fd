"""The lines ``ar-relight replay`` prints for an evaluation (``evaluate.report.summary_lines``)."""

from ar_relight.evaluate import summary_lines

EV = {"pose_frames": 120, "rotation_median_deg": 0.1234, "translation_median_m": 0.00123,
      "light_not_seen": [3, 17], "composites": [{}, {}], "truth_noise": {"object_rel": 0.0045},
      "object_mean_rel_median": -0.0123, "object_rel_rms_median": 0.06,
      "shadow_rel_rms_median": 0.1, "shadow_bare_rel_rms_median": 0.3, "psnr_db_median": 34.56}


def test_every_section_in_order():
    assert summary_lines(EV) == [
        "  pose vs truth (120 frames): rotation median 0.123 deg, translation median 1.23 mm",
        "  truth frames 3, 17 left out: taken before the probe had seen their light",
        "  composite vs truth (2 frames, median): object mean -1.2%, 6.0% rel. RMS; shadow "
        "10.0% rel. RMS (bare frame 30.0%); PSNR 34.6 dB; truth noise 0.4%"]


def test_a_value_the_evaluation_could_not_give_is_a_dash():
    ev = {**EV, "psnr_db_median": None, "truth_noise": {}, "light_not_seen": []}
    del ev["rotation_median_deg"]
    assert summary_lines(ev) == [
        "  composite vs truth (2 frames, median): object mean -1.2%, 6.0% rel. RMS; shadow "
        "10.0% rel. RMS (bare frame 30.0%); PSNR – dB; truth noise –"]


def test_no_evaluation_prints_nothing():
    assert summary_lines(None) == [] and summary_lines({}) == []
