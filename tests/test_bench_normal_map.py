"""``bench normal-map --quick`` runs end to end and writes what it claims."""

import json

from test_cli import run


def test_bench_normal_map_quick_reports_error_next_to_time(tmp_path):
    from conftest import mitsuba_or_skip

    mitsuba_or_skip()
    r = run("bench", "normal-map", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "normal_map.json").read_text())["rows"]
    by = {x["drawn"]: x for x in rows}
    assert set(by) == {"normal map left out", "with the normal map", "no normal map, both"}
    # Against a truth with the bumps, drawing them comes closer than leaving them out (the
    # truth's seeds are fixed: its noise is the same on every run).
    assert by["with the normal map"]["rel_rms_pct"] < by["normal map left out"]["rel_rms_pct"]
    assert all(x["render_ms"] > 0 and x["pixels"] > 1000 for x in rows)
    assert "| with the normal map |" in (tmp_path / "normal_map.md").read_text()
