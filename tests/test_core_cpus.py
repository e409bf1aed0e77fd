"""The usable core count: affinity and container quota read, and a one-core session said."""

import os
import subprocess
import sys

import pytest

from ar_relight.core import cpus

from conftest import RECORDING, ROOT

ONE_CORE = hasattr(os, "sched_setaffinity")


@pytest.mark.parametrize("line, cores", [("max 100000", None), ("100000 100000", 1),
                                         ("150000 100000", 2), ("50000 100000", 1),
                                         ("400000 100000", 4), ("", None), ("a b", None),
                                         ("0 100000", None)])
def test_cgroup_quota_rounds_up(line, cores):
    assert cpus.cgroup_quota(line) == cores


def test_usable_cpus_takes_the_smaller_of_affinity_and_quota(tmp_path, monkeypatch):
    n = len(os.sched_getaffinity(0)) if ONE_CORE else (os.cpu_count() or 1)
    limit = tmp_path / "cpu.max"
    monkeypatch.setattr(cpus, "CGROUP_CPU_MAX", limit)
    assert cpus.usable_cpus() == n  # no file: the affinity
    limit.write_text("max 100000\n")
    assert cpus.usable_cpus() == n
    limit.write_text("100000 100000\n")
    assert cpus.usable_cpus() == 1
    assert cpus.one_core_note() is not None and cpus.one_core_note(2) is None


def _pinned(code):
    """Run ``code`` in a child process pinned to one core (its first allowed one)."""
    pin = f"import os; os.sched_setaffinity(0, {{min(os.sched_getaffinity(0))}}); {code}"
    return subprocess.run([sys.executable, "-c", pin], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


@pytest.mark.skipif(not ONE_CORE, reason="no sched_setaffinity on this platform")
def test_a_session_on_one_core_runs_and_says_so(tmp_path):
    r = _pinned("from ar_relight.core.cpus import usable_cpus; print(usable_cpus())")
    assert r.stdout.strip() == "1", r.stderr
    out = tmp_path / "out"
    r = _pinned("import sys; from ar_relight.cli import entry; sys.argv = ['ar-relight', "
                f"'replay', {str(RECORDING)!r}, '--mesh', 'torus_knot', '--out', "
                f"{str(out)!r}, '--max-frames', '3']; sys.exit(entry())")
    assert r.returncode == 0, r.stderr
    assert "one CPU core usable" in r.stderr
    assert (out / "frames.csv").is_file()
