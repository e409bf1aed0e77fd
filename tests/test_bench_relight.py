"""The relighting benchmarks run end to end (their --quick cases) and write what they claim."""

import csv
import json
import math

from test_cli import run


def test_bench_accuracy_quick_writes_csv_table_and_plot(tmp_path):
    r = run("bench", "accuracy", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    with (tmp_path / "accuracy.csv").open() as f:
        rows = list(csv.DictReader(f))
    methods = {row["method"] for row in rows}
    assert methods == {"paper", "exact", "sh", "ng2003"}
    err = {row["setting"]: float(row["rel_rms_error"]) for row in rows}
    assert all(math.isfinite(e) and e >= 0 for e in err.values())
    # Exact differs from the ground truth only by discretisation (texel-centre visibility,
    # the map resampled to 64 rows): measured 0.6 % on this object; the grid adds its own
    # interpolation error on top, so it cannot beat exact by much.
    assert err["exact"] < 0.02
    assert err["G=8"] > err["exact"]
    assert (tmp_path / "accuracy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| mesh | method |" in (tmp_path / "accuracy_summary.md").read_text()


def test_bench_relight_quick_reports_stages_and_error(tmp_path):
    r = run("bench", "relight", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "relight.json").read_text())["rows"]
    paper = [row for row in rows if row["method"] == "paper"]
    assert {row["method"] for row in rows} == {"paper", "sh", "ng2003"}
    # Two settings, each in both versions and as the progressive rebuild.
    assert [row["fidelity"] for row in paper] == ["coarse", "full", "coarse, then full"] * 2
    for row in paper:
        stages = ("prepare", "resample", "integrate", "haar", "shade", "total") if \
            row["fidelity"] != "coarse, then full" else ("first", "total")
        for stage in stages:
            assert row[f"{stage}_median_ms"] > 0 and row[f"{stage}_p95_ms"] >= row[
                f"{stage}_median_ms"]
    with_sources = [row for row in paper if "sources" in row["setting"]]
    assert all(row.get("shade sources_median_ms", 0) > 0 for row in with_sources[:2])
    both, full = with_sources[2], with_sources[1]
    assert both["total_median_ms"] > both["first_median_ms"]
    assert both["rel_rms_error"] == full["rel_rms_error"]
    assert all(math.isfinite(row["rel_rms_error"]) for row in rows)
    assert "| method | setting | version |" in (tmp_path / "relight.md").read_text()


def test_bench_follow_quick_reports_both_latencies_per_method(tmp_path):
    """Every method named gets a row with the latency to its first and to its full version
    (the full one cannot come first); the quick mesh is not the truth's object, so no
    composite error is claimed for it."""
    r = run("bench", "follow", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "follow.json").read_text())["rows"]
    assert [row["method"] for row in rows] == ["paper", "sh"]
    for row in rows:
        assert row["first_n"] == 1  # the recording's one change of light
        assert 0 < row["first_median_ms"] <= row["full_median_ms"] < 5000
        assert row["object_rel_rms"] is None and row["fps"] > 0
    assert "| method | setting | first median ms |" in (tmp_path / "follow.md").read_text()
