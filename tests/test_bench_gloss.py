"""``bench gloss --quick`` runs end to end and writes what it claims."""

import json

from test_cli import run


def test_bench_gloss_quick_reports_error_next_to_time(tmp_path):
    from conftest import mitsuba_or_skip

    mitsuba_or_skip()
    r = run("bench", "gloss", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "gloss.json").read_text())["rows"]
    assert [(x["drawn"], x["truth"]) for x in rows] == [
        ("diffuse", "principled"), ("glossy", "principled"), ("diffuse", "glTF"),
        ("glossy", "glTF"), ("principled truth", "glTF")]
    assert {x["case"] for x in rows} == {"dielectric sphere"}
    diffuse, glossy, g_diffuse, g_glossy, _ = rows
    # A glossy dielectric drawn diffuse lacks its reflections: the lamps' highlights are
    # missing and its mean is low; with them, both come closer to the truth.
    assert glossy["rel_rms_pct"] < diffuse["rel_rms_pct"]
    assert abs(glossy["mean_pct"]) < abs(diffuse["mean_pct"])
    # the target for the highlights: within 1 px of the truth's (the truth's seeds
    # are fixed: its noise is the same on every run)
    assert glossy["highlight_px"] <= 1.0 < diffuse["highlight_px"]
    # against glTF's own BRDF too (an exact sum: no noise)
    assert g_glossy["rel_rms_pct"] < g_diffuse["rel_rms_pct"] and g_glossy["noise_pct"] == 0
    assert g_glossy["highlight_px"] <= 1.0
    assert glossy["prefilter_ms"] > 0 and glossy["render_ms"] > 0 and glossy["pixels"] > 1000
    assert "| glossy |" in (tmp_path / "gloss.md").read_text()
