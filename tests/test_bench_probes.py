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


def test_bench_probe_live_quick_follows_every_switch(tmp_path):
    r = run("bench", "probe-live", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    report = json.loads((tmp_path / "probe-live.json").read_text())
    row = report["rows"][0]
    # Every switch of the lamp reached a composited frame (no recapture asked for).
    assert row["switches"] == 2 and row["shown"] == 2 and row["missed"] == 0
    assert len(report["latencies_s"]) == 2 and all(t > 0 for t in report["latencies_s"])
    assert row["maps"] >= 3 and row["exposures"] >= 2 and row["frames"] > 0


def test_bench_probe_pose_quick_reports_error_next_to_time(tmp_path):
    r = run("bench", "probe-pose", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "probe-pose.json").read_text())["rows"]
    # one sequence of each bundled recording, two probes of the benchmark's own (the last
    # with its rig turned)
    assert len(rows) == 4 and "rig turned 3°" in rows[-1]["case"]
    for row in rows:  # the targets: 1 cm, 1°
        assert row["error_mm"] <= 10 and row["rig_turn_error_deg"] <= 1, row
        assert row["median_ms"] > 0 and row["sigma_mm"] > 0
    assert "| tabletop_cup seq_000 | 1 of 12 |" in (tmp_path / "probe-pose.md").read_text()
