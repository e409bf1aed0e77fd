"""Files, paths, caches and signals: nothing partial left behind, nothing stale trusted.

Every command runs as the user runs it (``python -m ar_relight`` in a subprocess) with the
transfer cache (``AR_RELIGHT_CACHE``) in the test's folder, and is checked for what it leaves:
the exit status, one stderr line, no temporary (``.*.part*``) and no file under the final
name when it failed, no process of its own still running.
"""

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from ar_relight.core import atomic
from ar_relight.core.atomic import atomic_path, check_folder, check_target, write_json, write_text
from ar_relight.core.errors import InputError

from conftest import RECORDING, ROOT, one_line_error

# The one numba cache of this session's commands (it follows AR_RELIGHT_CACHE otherwise, and
# every test's own cache would compile the kernels again).
NUMBA_CACHE = Path(tempfile.gettempdir()) / "ar-relight-tests-numba"


def _env(cache, **more):
    env = {**os.environ, "AR_RELIGHT_CACHE": str(cache), "NUMBA_CACHE_DIR": str(NUMBA_CACHE)}
    env.update(more)
    return env


def run(*args, cache, prefix=(), timeout=300):
    """``ar-relight ARGS`` (after ``prefix``, a wrapper command) with the cache ``cache``."""
    return subprocess.run([*prefix, sys.executable, "-m", "ar_relight", *args], cwd=ROOT,
                          env=_env(cache), capture_output=True, text=True, timeout=timeout)


_one_line_error = one_line_error


class Launched:
    """The commands a test started and the processes it saw below them (``seen``). At the
    test's end, passed or failed, any still running is killed and every pipe closed: nothing
    outlives its test."""

    def __init__(self):
        self.procs, self.seen = [], set()

    def popen(self, argv, env=None):
        proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        self.procs.append(proc)
        return proc

    def start(self, *args, cache):
        """``ar-relight ARGS`` with the cache ``cache``, running."""
        return self.popen([sys.executable, "-m", "ar_relight", *args], _env(cache))

    def close(self):
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            for pipe in (proc.stdout, proc.stderr):
                pipe.close()
        for pid, _ in running(self.seen):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


@pytest.fixture
def launched():
    commands = Launched()
    yield commands
    commands.close()


def temporaries(folder):
    """Every atomic writer's temporary under ``folder``."""
    return sorted(p for p in Path(folder).rglob(".*.part*") if p.is_file())


def _wait_for(condition, timeout_s, poll_s=0.02):
    """``condition()``'s first true value within ``timeout_s``, else None."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if value := condition():
            return value
        time.sleep(poll_s)
    return None


# -- processes, from /proc ------------------------------------------------------------------

def _processes():
    """{pid: (ppid, start time in clock ticks, state)} of every process on the machine."""
    table = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rpartition(")")[2].split()
        except OSError:
            continue
        table[int(d.name)] = (int(fields[1]), fields[19], fields[0])
    return table


def descendants(pid):
    """The processes below ``pid`` (children, their children...), as (pid, start time): the
    start time tells a process from a later one given the same id."""
    table = _processes()
    found, frontier = set(), [pid]
    while frontier:
        parent = frontier.pop()
        for p, (ppid, start, _) in table.items():
            if ppid == parent and (p, start) not in found:
                found.add((p, start))
                frontier.append(p)
    return found


def running(procs):
    """Those of ``procs`` still running (a zombie has exited)."""
    table = _processes()
    return {(p, s) for p, s in procs if p in table and table[p][1] == s and table[p][2] != "Z"}


def stop(proc, sig=signal.SIGTERM, timeout_s=10):
    """Send ``sig``; returns (exit status, stdout, stderr, seconds to exit). The output is
    what was written by then: a process left behind may hold the pipes open."""
    t0 = time.monotonic()
    proc.send_signal(sig)
    code = proc.wait(timeout_s)
    stop_s = time.monotonic() - t0
    try:
        out, err = proc.communicate(timeout=1.0)
    except subprocess.TimeoutExpired:
        out, err = "", "(its output is held open by a process left behind)"
    return code, out, err, stop_s


def _interrupted(code, err, stop_s, command, within_s=5.0):
    """Ctrl-C's outcome: status 130 within ``within_s`` of the signal, one line."""
    assert code == 130, (code, err)
    assert stop_s < within_s, stop_s
    assert err.strip().splitlines() == [f"ar-relight {command}: interrupted"], err


# -- paths in the way -----------------------------------------------------------------------

def test_check_target_refuses_each_unwritable_path(tmp_path):
    a_file = tmp_path / "a.txt"
    a_file.write_text("x")
    cases = {tmp_path: "it is an existing folder",
             Path(os.devnull): "not a regular file",
             a_file / "b.npz": f"{a_file} is a file, not a folder",
             a_file / "deeper" / "b.npz": f"{a_file} is a file, not a folder"}
    for path, words in cases.items():
        with pytest.raises(InputError, match="--out") as e:
            check_target(path, "--out")
        assert e.value.what == str(path) and words in e.value.problem, e.value
    # A missing folder that can be made is fine, and checking writes nothing.
    assert check_target(tmp_path / "new" / "x.npz") == tmp_path / "new" / "x.npz"
    with pytest.raises(InputError, match=r"AR_RELIGHT_CACHE: .* is a file, not a folder"):
        check_folder(a_file, "AR_RELIGHT_CACHE")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def _proc_says_writable():
    """A folder where ``access`` says yes and creating a file fails: ``/proc`` as root."""
    return os.path.isdir("/proc") and os.access("/proc", os.W_OK | os.X_OK)


@pytest.mark.skipif(not _proc_says_writable(), reason="needs /proc writable by access()")
def test_check_target_proves_a_folder_writable_by_creating_the_file():
    for path in (Path("/proc/x.png"), Path("/proc/new/deeper/x.hdr")):
        with pytest.raises(InputError, match="not writable") as e:
            check_target(path, "--out")
        assert e.value.what == str(path)


def test_check_target_leaves_no_temporary(tmp_path):
    (tmp_path / "sub").mkdir()
    for target in (tmp_path / "x.png", tmp_path / "sub" / "y.npz", tmp_path / "new" / "z"):
        check_target(target)
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["sub"]


@pytest.mark.skipif(not _proc_says_writable(), reason="needs /proc writable by access()")
@pytest.mark.parametrize("args", [
    ("board", "--out", "/proc/board.png"),
    ("relight", "sphere_cluster", "ENV", "--method", "exact", "--out", "/proc/x.ply"),
    ("capture", str(RECORDING), "--out", "/proc/sub/x.hdr"),
], ids=["board", "relight", "capture"])
def test_outputs_under_proc_are_one_line_before_any_work(tmp_path, env_map, args):
    r = run(*[str(env_map) if a == "ENV" else a for a in args], cache=tmp_path / "cache")
    _one_line_error(r, args[-1], "not writable")


@pytest.mark.parametrize("write", [
    lambda p: write_text(p, "text"),
    lambda p: write_json(p, {"a": 1}),
    lambda p: atomic_path(p).__enter__(),
], ids=["text", "json", "atomic_path"])
def test_every_atomic_writer_checks_its_target_first(tmp_path, write):
    (tmp_path / "folder.json").mkdir()
    (tmp_path / "file").write_text("x")
    for target in (tmp_path / "folder.json", tmp_path / "file" / "sub" / "x.json"):
        with pytest.raises(InputError) as e:
            write(target)
        assert e.value.what == str(target)
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["file", "folder.json"]


def _cache_file_of(mesh_name, cache, monkeypatch, res=16):
    """The cache file ``precompute`` writes for ``mesh_name`` at ``res`` (made, then gone)."""
    from ar_relight.prt.mesh import load_mesh
    from ar_relight.prt.precompute import precompute

    monkeypatch.setenv("AR_RELIGHT_CACHE", str(cache))
    path = precompute(load_mesh(mesh_name), res=res, workers=1).path
    path.unlink()
    return path


def test_precompute_refuses_paths_in_the_way_before_any_ray(tmp_path, monkeypatch):
    """A folder where the transfer goes, a file as the cache folder or above it: one line
    naming it, before the work (no rays cast), nothing written."""
    cache = tmp_path / "cache"
    in_the_way = _cache_file_of("sphere_cluster", cache, monkeypatch)
    in_the_way.mkdir()
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "out.npz").mkdir()
    cases = [  # (flags, cache, words in the line)
        ((), cache, (str(in_the_way), "existing folder")),
        (("--out", str(tmp_path / "out.npz")), cache, (str(tmp_path / "out.npz"), "folder")),
        (("--out", str(tmp_path / "a_file" / "t.npz")), cache, (str(tmp_path / "a_file"),
                                                                 "is a file, not a folder")),
        ((), tmp_path / "a_file", (str(tmp_path / "a_file"), "AR_RELIGHT_CACHE",
                                   "is a file, not a folder")),
        ((), tmp_path / "a_file" / "cache", ("AR_RELIGHT_CACHE", "is a file, not a folder")),
    ]
    for flags, cache_dir, words in cases:
        r = run("precompute", "sphere_cluster", "--res", "16", *flags, cache=cache_dir)
        _one_line_error(r, *words)
        assert "rays" not in r.stdout, r.stdout
    assert temporaries(tmp_path) == []
    assert sorted(p.name for p in cache.iterdir()) == [in_the_way.name]


@pytest.fixture
def env_map(tmp_path):
    from ar_relight.core.imageio import write_exr

    path = tmp_path / "env.exr"
    write_exr(path, np.full((16, 32, 3), 0.5, np.float32))
    return path


@pytest.mark.parametrize("out, words", [
    ("r.npz/", ("r.npz", "existing folder")),
    ("a_file/r.ply", ("a_file", "is a file, not a folder")),
])
def test_relight_out_in_the_way_is_one_line(tmp_path, env_map, out, words):
    if out.endswith("/"):
        (tmp_path / out).mkdir()
    (tmp_path / "a_file").write_text("x")
    r = run("relight", "sphere_cluster", str(env_map), "--method", "exact", "--out",
            str(tmp_path / out.rstrip("/")), cache=tmp_path / "cache")
    _one_line_error(r, *words)
    assert temporaries(tmp_path) == []


def test_replay_video_in_the_way_is_one_line(tmp_path):
    out = tmp_path / "out"
    (out / "composite.mp4").mkdir(parents=True)
    r = run("replay", str(RECORDING), "--mesh", "sphere_cluster", "--out", str(out),
            "--max-frames", "2", "--no-truth", cache=tmp_path / "cache")
    _one_line_error(r, str(out / "composite.mp4"), "existing folder")
    assert temporaries(tmp_path) == [] and sorted(p.name for p in out.iterdir()) == [
        "composite.mp4"]


# -- signals --------------------------------------------------------------------------------

# torus_knot at 32x32: ~5 s of rays on two workers, an 18 MB transfer file.
TORUS = ("precompute", "torus_knot", "--res", "32", "--workers", "2", "--no-cache")


def _wait_for_pool(proc, timeout_s=60):
    """The process's descendants once its pool is up (fork server, two workers, resource
    tracker): from then on it is casting rays."""
    procs = _wait_for(lambda: d if len(d := descendants(proc.pid)) >= 4 else None, timeout_s)
    assert procs, f"no pool appeared: {proc.poll()}"
    return procs


def test_sigterm_while_casting_rays_stops_the_pool(tmp_path, launched):
    cache = tmp_path / "cache"
    proc = launched.start(*TORUS, cache=cache)
    procs = _wait_for_pool(proc)
    launched.seen |= procs
    time.sleep(0.5)
    code, out, err, stop_s = stop(proc)
    _interrupted(code, err, stop_s, "precompute")
    assert "rays in" not in out
    assert _wait_for(lambda: not running(procs), 3.0), running(procs)
    assert temporaries(tmp_path) == [] and not list(cache.glob("*.npz"))


def test_sigterm_while_saving_leaves_no_temporary(tmp_path, launched):
    cache = tmp_path / "cache"
    proc = launched.start(*TORUS, cache=cache)
    launched.seen |= _wait_for_pool(proc)
    # The temporary exists from the save's start: the signal lands while it is written.
    assert _wait_for(lambda: temporaries(cache), 120, poll_s=0.001), proc.communicate()
    code, _, err, stop_s = stop(proc)
    _interrupted(code, err, stop_s, "precompute")
    assert not list(cache.glob("*.npz")), "the signal came after the save"
    assert temporaries(tmp_path) == []


def test_a_killed_run_leaves_no_process(tmp_path, launched):
    """SIGKILL cannot be handled: the workers notice their caller is gone and end, and with
    them the fork server and the resource tracker."""
    proc = launched.start(*TORUS, cache=tmp_path / "cache")
    procs = _wait_for_pool(proc)
    launched.seen |= procs
    stop(proc, signal.SIGKILL)
    assert _wait_for(lambda: not running(procs), 5.0), running(procs)


def test_a_killed_save_is_swept_by_the_next_run(tmp_path, launched):
    cache = tmp_path / "cache"
    proc = launched.start(*TORUS, cache=cache)
    launched.seen |= _wait_for_pool(proc)
    left = _wait_for(lambda: temporaries(cache), 120, poll_s=0.001)
    stop(proc, signal.SIGKILL)
    assert len(left) == 1 and left[0].exists(), "the kill came after the save"
    assert f".{proc.pid}-" in left[0].name  # named after its writer
    r = run("precompute", "sphere_cluster", "--res", "16", cache=cache)
    assert r.returncode == 0, r.stderr
    assert temporaries(cache) == []


def test_only_temporaries_whose_writer_is_gone_are_swept(tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir()
    done = subprocess.Popen(["true"])
    done.wait()
    host, dead, live = atomic._HOST, done.pid, os.getpid()
    day = 24 * 3600
    planted = {  # name: (age in seconds, kept)
        f".torus_knot-0123.{host}.{dead}-abcdefgh.part.npz": (0, False),
        f".torus_knot-0123.{host}.{live}-abcdefgh.part.npz": (0, True),
        f".torus_knot-0123.{host}.{live}-abcdefgh.part.mp4": (2 * day, False),
        f".torus_knot-0123.elsewhere.{dead}-abcdefgh.part.npz": (0, True),
        f".torus_knot-0123.elsewhere.{dead}-abcdefgh.part.exr": (2 * day, False),
        ".torus_knot-0123.abcdefgh.part.npz": (2 * day, False),
        ".torus_knot-0123.ijklmnop.part.npz": (0, True),
        "notes.part.txt": (2 * day, True),
    }
    now = time.time()
    for name, (age, _) in planted.items():
        (cache / name).write_text("x")
        os.utime(cache / name, (now - age, now - age))
    r = run("precompute", "sphere_cluster", "--res", "16", cache=cache)
    assert r.returncode == 0, r.stderr
    for name, (_, kept) in planted.items():
        assert (cache / name).exists() == kept, name


def test_an_atomic_write_sweeps_its_folder(tmp_path):
    done = subprocess.Popen(["true"])
    done.wait()
    stale = tmp_path / f".frames.{atomic._HOST}.{done.pid}-abcdefgh.part.csv"
    mine = tmp_path / f".frames.{atomic._HOST}.{os.getpid()}-abcdefgh.part.csv"
    stale.write_text("half")
    mine.write_text("being written")
    write_text(tmp_path / "frames.csv", "whole")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["frames.csv", mine.name])


_DEFERRED = """
import os, signal, sys, time
from ar_relight.core.atomic import interrupts_deferred
signal.signal(signal.SIGTERM, signal.default_int_handler)  # as the CLI does
done = []
try:
    with interrupts_deferred():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.2)  # the signal has arrived by now: held, not raised
        done.append("the block")
    done.append("after it")
except KeyboardInterrupt:
    print(" and ".join(done) + ", then interrupted")
    sys.exit(130)
"""


def test_interrupts_deferred_hold_sigterm_to_the_end_of_the_block():
    r = subprocess.run([sys.executable, "-c", _DEFERRED], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 130 and r.stdout.strip() == "the block, then interrupted", r


_VIDEO_UNTIL_SIGNALLED = """
import signal, sys
import numpy as np
from ar_relight.sinks import VideoSink
signal.signal(signal.SIGTERM, signal.default_int_handler)  # as the CLI does
frame = np.random.default_rng(0).integers(0, 255, (240, 320, 3), np.uint8)
try:
    with VideoSink(sys.argv[1], 30, (320, 240)) as sink:
        while True:
            sink.write(frame)
except KeyboardInterrupt:
    sys.exit(130)
"""


def test_sigterm_while_writing_a_video_leaves_nothing(tmp_path, launched):
    proc = launched.popen([sys.executable, "-c", _VIDEO_UNTIL_SIGNALLED,
                           str(tmp_path / "composite.mp4")])
    assert _wait_for(lambda: any(p.stat().st_size > 100_000 for p in temporaries(tmp_path)),
                     60), proc.communicate()
    code, _, err, _ = stop(proc)
    assert code == 130, err
    assert list(tmp_path.iterdir()) == []


def test_sigterm_during_replay_leaves_no_video(tmp_path, launched):
    out = tmp_path / "out"
    proc = launched.start("replay", str(RECORDING), "--mesh", "sphere_cluster", "--out", str(out),
                 "--no-truth", cache=tmp_path / "cache")
    video = _wait_for(lambda: [p for p in temporaries(out) if p.stat().st_size > 50_000], 120)
    assert video, proc.communicate()
    launched.seen |= descendants(proc.pid)
    code, _, err, stop_s = stop(proc)
    _interrupted(code, err, stop_s, "replay")
    assert not out.exists() or list(out.iterdir()) == []
    assert _wait_for(lambda: not running(launched.seen), 3.0), running(launched.seen)


def test_video_without_frames_or_writer_leaves_nothing(tmp_path):
    from ar_relight.sinks import VideoSink

    with VideoSink(tmp_path / "empty.mp4", 30, (64, 48)):
        pass  # a session stopped before its first frame: an .mp4 without frames does not open
    with pytest.raises(InputError, match="cannot open"), VideoSink(tmp_path / "none.mp4", 30,
                                                                   (0, 0)):
        pass
    assert list(tmp_path.iterdir()) == []


# -- faults: a full disk, a read-only cache -------------------------------------------------

# RLIMIT_FSIZE with SIGXFSZ ignored stands in for a full disk: past the limit write() fails
# with EFBIG, as it fails with ENOSPC when the disk is full, at the same point of the same
# writer, and nothing else on the machine is disturbed.
_FILE_SIZE_LIMIT = """
import resource, runpy, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), resource.RLIM_INFINITY))
sys.argv = [sys.argv[2], *sys.argv[3:]]
runpy.run_path(sys.argv[0], run_name="__main__") if sys.argv[0].endswith(".py") else \\
    runpy.run_module(sys.argv[0], run_name="__main__", alter_sys=True)
"""


def _size_limited(limit, *argv, cache):
    """Run ``argv`` (a module and its arguments, or a script) under a file size limit."""
    return subprocess.run([sys.executable, "-c", _FILE_SIZE_LIMIT, str(limit), *argv],
                          cwd=ROOT, env=_env(cache), capture_output=True, text=True,
                          timeout=300)


def test_disk_full_while_precompute_saves_is_one_line(tmp_path):
    """The disk fills (stand-in: the file size limit) while the transfer file is written."""
    out = tmp_path / "out" / "t.npz"
    r = _size_limited(20_000, "ar_relight", "precompute", "sphere_cluster", "--res", "16",
                      "--out", str(out), cache=tmp_path / "cache")
    _one_line_error(r, str(out), "cannot write the transfer file", "File too large")
    assert "rays in" not in r.stdout
    assert list((tmp_path / "out").iterdir()) == []


_WRITERS = {
    "exr": "from ar_relight.core.imageio import write_exr; write_exr(path, noise)",
    "png": "from ar_relight.core.imageio import write_image8; "
           "write_image8(path, (noise * 255).astype(np.uint8))",
    "json": "from ar_relight.core.atomic import write_json; write_json(path, noise.tolist())",
    "yml": "from ar_relight.core.calibration import CameraCalibration, write_calibration; "
           "write_calibration(path, CameraCalibration(np.eye(3), np.zeros(5), 640, 480, "
           "{f'x{i}': float(i) for i in range(200)}))",
    "mp4": "from ar_relight.sinks import VideoSink\n"
           "with VideoSink(path, 30, (512, 256)) as sink:\n"
           "    for _ in range(30): sink.write((noise * 255).astype(np.uint8))",
}
_WRITER_SCRIPT = """
import sys
import numpy as np
from ar_relight.core.errors import ArRelightError
path = sys.argv[1]
noise = np.random.default_rng(0).random((256, 512, 3)).astype(np.float32)
try:
{body}
except ArRelightError as e:
    print(f"{{type(e).__name__}}: {{e}}", file=sys.stderr)
    sys.exit(2)
"""


@pytest.mark.parametrize("suffix", list(_WRITERS))
def test_disk_full_while_writing_each_format_leaves_nothing(tmp_path, suffix):
    """Each writer, stopped by a full disk (stand-in: the file size limit, 2 KB), raises an
    InputError naming its file, whatever its library does then (an OSError from Python, a
    RuntimeError from OpenEXR, a False from OpenCV's video writer, a silently short file from
    its FileStorage); no file, no temporary is left."""
    script = tmp_path / "write.py"
    body = "\n".join("    " + line for line in _WRITERS[suffix].splitlines())
    script.write_text(_WRITER_SCRIPT.format(body=body))
    folder = tmp_path / "out"
    folder.mkdir()
    target = folder / f"result.{suffix}"
    r = _size_limited(2_000, str(script), str(target), cache=tmp_path / "cache")
    _one_line_error(r, "InputError", str(target), "File too large")
    assert list(folder.iterdir()) == []


def _can_mount_read_only():
    if os.geteuid() != 0:
        return True  # permission bits do it
    if shutil.which("unshare") is None:
        return False
    return subprocess.run(["unshare", "-m", "true"], capture_output=True).returncode == 0


@contextlib.contextmanager
def read_only(folder):
    """Yield a command prefix that runs its command with ``folder`` read-only. As root,
    permission bits stop nothing, so the folder is bind-mounted read-only in a mount namespace
    of the command's own (the kernel refuses writes with EROFS, as on a read-only disk, and
    nothing outside the command sees it); as another user its write bits are cleared."""
    if os.geteuid() == 0:
        script = 'mount --bind "$0" "$0" && mount -o remount,bind,ro "$0" "$0" && exec "$@"'
        yield ("unshare", "-m", "sh", "-c", script, str(folder))
        return
    mode = folder.stat().st_mode
    folder.chmod(0o555)
    try:
        yield ()
    finally:
        folder.chmod(mode)


def run_read_only(folder, *args, cache):
    with read_only(folder) as prefix:
        return run(*args, cache=cache, prefix=prefix)


@pytest.mark.skipif(not _can_mount_read_only(), reason="no way to make a folder read-only")
def test_read_only_cache_is_one_line_before_any_ray_and_still_serves(tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir()
    args = ("precompute", "sphere_cluster", "--res", "16")
    r = run_read_only(cache, *args, cache=cache)
    _one_line_error(r, str(cache), "AR_RELIGHT_CACHE", "not writable")
    assert "rays" not in r.stdout
    out = tmp_path / "ro" / "t.npz"
    out.parent.mkdir()
    r = run_read_only(out.parent, *args, "--out", str(out), cache=cache)
    _one_line_error(r, str(out), "not writable")
    assert "rays" not in r.stdout
    # A read-only cache still serves the transfers it holds.
    assert run(*args, cache=cache).returncode == 0
    r = run_read_only(cache, *args, cache=cache)
    assert r.returncode == 0 and "cached transfer is valid" in r.stdout, r.stderr
    assert temporaries(tmp_path) == []
