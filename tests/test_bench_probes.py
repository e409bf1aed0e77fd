"""``bench probes --quick`` runs end to end and writes what it claims."""

import json

from test_cli import run


def test_bench_probes_quick_reports_error_next_to_time(tmp_path):
    r = run("bench", "probes", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "probes.json").read_text())["rows"]
    assert [(x["geometry"], x["format"]) for x in rows] == [("equirect", "png")]
    row = rows[0]
    assert row["median_ms"] > 0 and row["merge_ms"] > 0
    # The targets hold even for the quick case's 256x128 photos (measured 0.48 / 0.91 %,
    # +0.2 %): 8-bit PNG costs quantisation and noise, well under 2 % / 5 % / 10 %.
    assert row["irr_median"] < 0.02 and row["irr_max"] < 0.05
    assert abs(row["source_power_error"]) < 0.10
    assert "| equirect | png |" in (tmp_path / "probes.md").read_text()
