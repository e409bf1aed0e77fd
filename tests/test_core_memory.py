"""Available memory, measured in one place (``core.memory``), and every stage's refusal of a
plan that needs more: the lighting grid, the probe capture and precompute's mesh check."""

import io
import os

import pytest

from ar_relight.capture.probe import check_memory as check_capture_memory
from ar_relight.core import memory
from ar_relight.core.calibration import read_calibration
from ar_relight.core.errors import ParameterError
from ar_relight.lighting.grid import check_grid_memory
from ar_relight.prt.mesh import check_memory as check_mesh_memory

GIB = 2**30


def _files(monkeypatch, files):
    """The module reads ``files`` ({path: text}); any other path does not exist."""
    def fake_open(path, *args, **kwargs):
        if str(path) not in files:
            raise FileNotFoundError(path)
        return io.StringIO(files[str(path)])

    monkeypatch.setattr(memory, "open", fake_open, raising=False)


def _meminfo(avail_kib):
    return f"MemTotal:       33554432 kB\nMemFree:  1 kB\nMemAvailable:   {avail_kib} kB\n"


@pytest.mark.parametrize(("files", "expected"), [
    ({"/proc/meminfo": _meminfo(8 * 2**20)}, 8 * GIB),  # no cgroup limit
    ({"/proc/meminfo": _meminfo(8 * 2**20), "/sys/fs/cgroup/memory.max": "max\n",
      "/sys/fs/cgroup/memory.current": "123\n"}, 8 * GIB),
    ({"/proc/meminfo": _meminfo(8 * 2**20), "/sys/fs/cgroup/memory.max": f"{3 * GIB}\n",
      "/sys/fs/cgroup/memory.current": f"{GIB}\n"}, 2 * GIB),  # the cgroup is lower
    ({"/proc/meminfo": _meminfo(2**20), "/sys/fs/cgroup/memory.max": f"{3 * GIB}\n",
      "/sys/fs/cgroup/memory.current": f"{GIB}\n"}, GIB),  # the machine is lower
    ({"/proc/meminfo": _meminfo(8 * 2**20), "/sys/fs/cgroup/memory.max": f"{GIB}\n",
      "/sys/fs/cgroup/memory.current": f"{2 * GIB}\n"}, 0),  # over its limit already
])
def test_available_is_memavailable_or_the_cgroup_room_where_lower(monkeypatch, files,
                                                                  expected):
    _files(monkeypatch, files)
    assert memory.available_bytes() == expected


def test_without_memavailable_the_free_pages_and_without_those_unknown(monkeypatch):
    _files(monkeypatch, {"/proc/meminfo": "MemTotal: 1 kB\n"})
    pages = {"SC_AVPHYS_PAGES": 1000, "SC_PAGE_SIZE": 4096}
    monkeypatch.setattr(os, "sysconf", pages.__getitem__)
    assert memory.available_bytes() == 4096 * 1000

    def unknown(name):
        raise ValueError(name)

    monkeypatch.setattr(os, "sysconf", unknown)
    assert memory.available_bytes() is None


@pytest.fixture(scope="module")
def capture_plan(recording):
    """A probe capture at 2048 x 1024: about 29 GiB planned."""
    cal = read_calibration(recording.probe_calibration)
    views = recording.probe_sequences[0].views
    rig = [(v.yaw_deg, v.pitch_deg) for v in views]
    return cal, (480, 640), rig, sum(len(v.frames) for v in views), 1024


# Each stage's check at a size that needs well over 3.2 GiB and well under 800 GiB: the error
# it raises, what it names and the start of its message.
STAGES = {
    "lighting grid": (lambda plan: check_grid_memory(500), ParameterError, "grid",
                      "500 would need about"),
    "probe capture": (lambda plan: check_capture_memory(*plan), ParameterError, "height",
                      "a 2048x1024 map from 12 views of 640x480 frames needs about"),
    "mesh": (lambda plan: check_mesh_memory(10**6, 64, "m.obj"), ParameterError, "res",
             "m.obj: 1000000 vertices at 64x64 may need up to"),
}


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_every_stage_refuses_with_the_one_measure_of_available_memory(monkeypatch,
                                                                     capture_plan, stage):
    check, error, what, start = STAGES[stage]
    monkeypatch.setattr(memory, "available_bytes", lambda: 4 * GIB)
    with pytest.raises(error) as e:
        check(capture_plan)
    assert e.value.what == what
    text = str(e.value)
    assert text.startswith(f"{what}: {start}"), text
    assert "GiB of memory" in text and ", more than 80% of the 4.0 GiB available; " in text


@pytest.mark.parametrize("stage", sorted(STAGES))
@pytest.mark.parametrize("available", [1024 * GIB, None])
def test_every_stage_goes_on_when_it_fits_or_memory_is_unknown(monkeypatch, capture_plan,
                                                               stage, available):
    monkeypatch.setattr(memory, "available_bytes", lambda: available)
    need = STAGES[stage][0](capture_plan)
    assert 3.2 * GIB < need < 0.8 * 1024 * GIB


def test_refuse_if_too_big_at_the_share_and_not_below():
    share = memory.MEMORY_SHARE
    assert memory.refuse_if_too_big(800, "x", "d", available=1000) == 800
    with pytest.raises(ParameterError, match=r"^x: d needs 801 B, more than 80% of the 0.0 "
                                             r"GiB available; smaller$"):
        memory.refuse_if_too_big(801, "x", "d needs 801 B", "smaller", available=1000)
    assert memory.fits(share * 1000, 1000) and not memory.fits(share * 1000 + 1, 1000)


def test_precompute_names_the_flag_to_lower(monkeypatch, capsys, tmp_path):
    """The mesh's refusal names --res, the setting the user gave, and the mesh."""
    from ar_relight.cli.main import main

    monkeypatch.setattr(memory, "available_bytes", lambda: 4 * GIB)
    assert main(["precompute", "sphere_cluster", "--res", "1024", "--out",
                 str(tmp_path / "t.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        "ar-relight precompute: error: --res: sphere_cluster: 528 vertices at 1024x1024"), err
    assert not list(tmp_path.iterdir())
