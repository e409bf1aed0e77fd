"""``bench texture --quick`` runs end to end and writes what it claims."""

import json

from test_cli import run


def test_bench_texture_quick_reports_error_next_to_time(tmp_path):
    r = run("bench", "texture", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "texture.json").read_text())["rows"]
    assert [x["drawn"] for x in rows] == ["per vertex", "per pixel"]
    vertex, pixel = rows
    # The target for a textured object's error (6 %), met per pixel; a 16x16 vertex
    # grid cannot hold a 256² texture, so per vertex it keeps less detail and misses it.
    assert pixel["rel_rms_pct"] <= 6.0 < vertex["rel_rms_pct"]
    assert pixel["energy"] > vertex["energy"]
    assert pixel["median_ms"] > 0 and pixel["change_ms"] > 0 and pixel["ratio"] > 0
    assert "| per pixel |" in (tmp_path / "texture.md").read_text()
