"""``bench view --quick`` runs end to end and writes what it claims."""

import json

from test_cli import run


def test_bench_view_quick_reports_times_and_the_kernels_error(tmp_path):
    r = run("bench", "view", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "view.json").read_text())["rows"]
    assert [(x["case"], x["specular"]) for x in rows] == [("metal sphere", "on")]
    row = rows[0]
    # The kernel's sRGB table is within a quarter level of the curve (render.skybox).
    assert row["sky_levels"] <= 1
    assert 0 < row["render_ms"] <= row["frame_ms"] and row["new_map_ms"] > 0
    assert "| metal sphere |" in (tmp_path / "view.md").read_text()
