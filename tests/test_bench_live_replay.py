"""bench replay and bench live, the smallest runs: they finish and write what they say."""

import json

from test_cli import run


def test_bench_replay_quick_writes_its_report(tmp_path):
    r = run("bench", "replay", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "replay.json").read_text())
    configs = {row["config"] for row in data["rows"]}
    assert configs == {"default", "--bounces 0"}  # --quick: the recording's own size
    assert all(isinstance(v, dict) for v in data["options"].values())
    assert (tmp_path / "replay.md").is_file()


def test_bench_live_quick_writes_its_report(tmp_path):
    r = run("bench", "live", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    data = json.loads((tmp_path / "live.json").read_text())
    rows = [row for row in data["rows"] if row["window"] == "all"]
    assert [row["size"] for row in rows] == ["640x480"] and rows[0]["frames_sent"] > 0
    assert data["targets"]["640x480"]["first_p95_ms"] == 66
