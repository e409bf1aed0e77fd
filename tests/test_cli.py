import subprocess
import sys

import numpy as np
import pytest

from conftest import RECORDING, ROOT, one_line_error


def run(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "ar_relight", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("sub", [None, "calibrate", "make-recordings", "precompute", "bench",
                                 "capture", "relight", "replay", "live"])
def test_help(sub):
    r = run(*([sub] if sub else []), "--help")
    assert r.returncode == 0 and "usage: ar-relight" in r.stdout
    if sub == "bench":  # the list is the registry's, not a hand-written one
        from ar_relight.bench.registry import BENCHMARKS

        assert all(name in " ".join(r.stdout.split()) for name in BENCHMARKS)


def test_a_library_parameter_error_is_shown_under_the_flag_that_set_it(tmp_path):
    # The tracker checks hold_s, the renderer its samples, the scene the placement: none of
    # them knows the CLI, which names its own flags.
    rec = str(RECORDING)
    for flags, words in ((("--hold", "-1"), ("--hold", "-1")),
                         (("--samples", "3"), ("--samples", "3")),
                         (("--at", "nan,0"), ("--at", "nan")),
                         (("--grid", "1"), ("--grid", "1"))):
        r = run("replay", rec, "--mesh", "sphere_cluster", "--out", str(tmp_path / "o"), *flags)
        _one_line_error(r, *words)
        assert "hold_s" not in r.stderr and "placement" not in r.stderr
    assert not (tmp_path / "o").exists()


_one_line_error = one_line_error


def test_user_errors_are_one_line_exit_2(tmp_path):
    _one_line_error(run("calibrate", str(tmp_path / "missing"), "--out", "x.yml"),
                    "missing", "not a recording or a folder of images")
    _one_line_error(run("calibrate", str(tmp_path)), "--out")
    _one_line_error(run("calibrate", str(tmp_path), "--board", "charuco:9x6", "--out", "x.yml"),
                    "--board", "KIND:DICTIONARY")
    _one_line_error(run("calibrate", str(tmp_path), "--out", "x.yml"), "--board")
    _one_line_error(run("nonsense"), "invalid choice")
    (tmp_path / "rec").mkdir()
    (tmp_path / "rec" / "manifest.json").write_text('{"schema": "ar-relight.recording", '
                                                    '"schema_version": 99}')
    _one_line_error(run("calibrate", str(tmp_path / "rec"), "--out", "x.yml"),
                    "schema_version", "unknown version 99")


def test_bench_precompute_smoke(tmp_path):
    import json

    r = run("bench", "precompute", "--quick", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "precompute.json").read_text())["rows"]
    assert rows[0]["mesh"] == "sphere_cluster" and rows[0]["median_s"] > 0
    assert np.isfinite(rows[0]["ratio_to_bare"]) and rows[0]["ratio_to_bare"] > 0
    assert "| mesh |" in (tmp_path / "precompute.md").read_text()
    _one_line_error(run("bench", "nope"), "unknown benchmark 'nope'", "valid names: precompute")


def test_bench_recording_refused_where_it_cannot_be_read(tmp_path):
    """``--recording`` names a folder scored by ``bench composite``: a missing one, one that
    is not a recording, one without truth, or a benchmark that reads none are refused in one
    line, before anything runs or is written."""
    out = tmp_path / "out"
    _one_line_error(run("bench", "composite", "--recording", str(tmp_path / "none"), "--out",
                        str(out)), "--recording", "no recording folder at")
    _one_line_error(run("bench", "composite", "--recording", str(tmp_path), "--out", str(out)),
                    "not a recording", str(tmp_path))
    _one_line_error(run("bench", "relight", "--recording", str(tmp_path), "--out", str(out)),
                    "--recording", "not by bench relight")
    assert not out.exists()


def test_import_has_no_side_effects():
    code = ("import sys, ar_relight, ar_relight.core, ar_relight.world, ar_relight.objects; "
            "print(sorted(m for m in ('moderngl', 'mitsuba', 'embreex', 'glcontext') "
            "if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "[]"


def test_calibrate_reproduces_the_committed_calibration(tmp_path, recording):
    from ar_relight.core.calibration import read_calibration

    out = tmp_path / "ar.yml"
    r = run("calibrate", str(RECORDING), "--camera", "ar", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "RMS reprojection error" in r.stdout
    mine, committed = read_calibration(out), read_calibration(recording.ar_calibration)
    assert abs(mine.fx - committed.fx) < 1e-6 * committed.fx
    _one_line_error(run("calibrate", str(RECORDING), "--camera", "thermal", "--out",
                        str(out)), "--camera", "has: ar, probe")


def test_replay_missing_arguments_one_line():
    _one_line_error(run("replay"), "recording", "--mesh", "--out")


@pytest.mark.parametrize(("cmd", "flags", "words"), [
    ("replay", ("--method", "exact"), ("--method", "exact is too slow", "use paper, sh")),
    ("live", ("--method", "exact"), ("--method", "exact is too slow", "30 s per change")),
    ("replay", ("--method", "sh", "--grid", "16"),
     ("--grid", "not a setting of method sh", "--light-coeffs")),
    ("live", ("--method", "ng2003", "--cap-deg", "10"),
     ("--cap-deg", "not a setting of method ng2003")),
    ("live", ("--method", "sh", "--transfer-coeffs", "8"),
     ("--transfer-coeffs", "not a setting of method sh", "--light-coeffs", "'8'")),
    ("replay", ("--method", "sh", "--shading", "gl"),
     ("--shading", "not a setting of method sh")),
    ("live", ("--shading", "vulkan"), ("--shading", "invalid choice: 'vulkan'", "cpu")),
    ("replay", ("--method", "sh", "--light-coeffs", "10"),
     ("--light-coeffs", "square number", "got 10")),
    ("live", ("--method", "paper", "--light-coeffs", "5000"),
     ("--light-coeffs", "1..4096", "got 5000")),
])
def test_replay_and_live_take_each_methods_own_settings_only(tmp_path, cmd, flags, words):
    """Every method in replay and live through the registry: a flag of another method, a
    method too slow to follow the light, or a bad setting is one line before any set-up,
    and nothing is written."""
    rec, out = str(RECORDING), tmp_path / "o"
    where = ["--out", str(out), rec] if cmd == "replay" else [
        "--camera", rec, "--probe", rec, "--port", "0", "--record", str(out)]
    _one_line_error(run(cmd, "--mesh", "sphere_cluster", *where, *flags), *words)
    assert not out.exists()


def test_a_refusal_is_one_line_even_when_its_text_has_line_breaks(tmp_path):
    """A file name may hold a line break, and a library's quoted text may too: the refusal
    still prints on one line (``core.errors.one_line``)."""
    from ar_relight.core.errors import one_line

    assert one_line(ValueError("a\n\n  b  c\n")) == "a | b c"
    assert one_line(ValueError("")) == "ValueError"
    assert one_line("x" * 50, limit=10) == "x" * 7 + "..."
    r = run("relight", "sphere_cluster", str(tmp_path / "two\nlines.exr"), "--out",
            str(tmp_path / "r.npz"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "two | lines.exr: EXR file not found" in r.stderr
