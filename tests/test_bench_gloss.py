"""``bench gloss --quick`` runs end to end and writes what it claims."""

import json

from test_cli import run


def test_bench_gloss_quick_reports_error_next_to_time(tmp_path):
    from conftest import mitsuba_or_skip

    mitsuba_or_skip()
    r = run("bench", "gloss", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "gloss.json").read_text())["rows"]
    assert [(x["case"], x["drawn"]) for x in rows] == [("dielectric sphere", "diffuse"),
                                                       ("dielectric sphere", "glossy")]
    diffuse, glossy = rows
    # A glossy dielectric drawn diffuse lacks its reflections: the lamps' highlights are
    # missing and its mean is low; with them, both come closer to the truth.
    assert glossy["rel_rms_pct"] < diffuse["rel_rms_pct"]
    assert abs(glossy["mean_pct"]) < abs(diffuse["mean_pct"])
    # the target for the highlights: within 1 px of the truth's (the truth's seeds
    # are fixed: its noise is the same on every run)
    assert glossy["highlight_px"] <= 1.0 < diffuse["highlight_px"]
    assert glossy["prefilter_ms"] > 0 and glossy["render_ms"] > 0 and glossy["pixels"] > 1000
    assert "| glossy |" in (tmp_path / "gloss.md").read_text()
