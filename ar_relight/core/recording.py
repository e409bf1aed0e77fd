"""Recorded sessions: the manifest format, its writer, loader and validator.

A recording is a folder holding ``manifest.json`` and the files it names, all paths relative to
that folder. The format is documented in ``docs/RECORDING_FORMAT.md``; this module is its
reference implementation. Ground truth lives in the folder named by ``truth`` (if any) and is
never read through this module's pipeline-facing objects.
"""

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

from ar_relight.core.atomic import write_json
from ar_relight.core.board import BoardSpec
from ar_relight.core.errors import InputError
from ar_relight.core.validate import is_integer

SCHEMA = "ar-relight.recording"
SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
#: The manifest's ``units`` field: informative, the reader does not check it.
UNITS = {"length": "m", "time": "s", "angle": "deg",
         "radiance": "relative: linear value / exposure time"}


@dataclass(frozen=True)
class ExposureFrame:
    """One 8-bit frame of a bracket: file, exposure time (s), timestamp (s).

    ``file`` is absolute in a loaded :class:`Recording`; :func:`manifest_dict` also takes it
    relative to the recording's folder."""

    file: Path
    exposure_s: float
    timestamp_s: float


@dataclass(frozen=True)
class ProbeView:
    """One rig position: yaw about world +Z from +X towards +Y, pitch above the horizon."""

    yaw_deg: float
    pitch_deg: float
    frames: tuple  # of ExposureFrame, as recorded (not necessarily sorted)


@dataclass(frozen=True)
class ProbeSequence:
    id: str
    views: tuple  # of ProbeView

    @property
    def complete_s(self):
        """Timestamp of the last frame: when the sequence is available to the pipeline."""
        return max(f.timestamp_s for v in self.views for f in v.frames)


@dataclass(frozen=True)
class ARFrame:
    index: int
    timestamp_s: float
    exposure_s: float


@dataclass(frozen=True)
class CalibrationSequence:
    camera: str
    board: BoardSpec
    images: tuple  # of Path


@dataclass(frozen=True)
class Recording:
    """A loaded, validated recording. Paths are absolute."""

    root: Path
    name: str
    board: BoardSpec
    ar_calibration: Path
    ar_video: Path
    ar_frames: tuple  # of ARFrame
    probe_calibration: Path
    probe_sequences: tuple  # of ProbeSequence
    calibration_sequences: tuple  # of CalibrationSequence
    response_sequences: dict  # camera name -> tuple of ExposureFrame
    truth: Path | None
    raw: dict
    # Where the probe stood: (x, y, z) metres, world frame; None when the manifest does not say
    # (the map is then taken as seen from the object).
    probe_position_m: tuple | None = None

    @property
    def manifest_path(self):
        """The recording's ``manifest.json`` (absolute): where an error about it points."""
        return self.root / MANIFEST


class _Fields:
    """Reads manifest fields, raising InputError naming the manifest and the field path."""

    def __init__(self, manifest_path):
        self.path = manifest_path

    def fail(self, where, problem):
        raise InputError(f"{self.path}: {where}", problem)

    def get(self, obj, key, where, kind):
        if not isinstance(obj, dict):
            self.fail(where, f"expected an object, got {type(obj).__name__}")
        if key not in obj:
            self.fail(f"{where}.{key}" if where else key, "missing")
        value = obj[key]
        name = f"{where}.{key}" if where else key
        if kind == "str" and not (isinstance(value, str) and value):
            self.fail(name, f"expected a non-empty string, got {value!r}")
        if kind == "list" and not (isinstance(value, list) and value):
            self.fail(name, f"expected a non-empty list, got {value!r}")
        if kind == "dict" and not isinstance(value, dict):
            self.fail(name, f"expected an object, got {value!r}")
        if kind in ("pos", "num"):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            ok = ok and math.isfinite(value) and (kind == "num" or value > 0)
            if not ok:
                what = "a positive number" if kind == "pos" else "a finite number"
                self.fail(name, f"expected {what}, got {value!r}")
        if kind == "int" and not (is_integer(value) and value >= 0):
            self.fail(name, f"expected a non-negative integer, got {value!r}")
        return value

    def file(self, root, obj, key, where):
        rel = self.get(obj, key, where, "str")
        path = (root / rel).resolve()
        if not path.is_file():
            self.fail(f"{where}.{key}" if where else key, f"file {rel!r} not found ({path})")
        if path.stat().st_size == 0:
            self.fail(f"{where}.{key}" if where else key, f"file {rel!r} is empty")
        return path


def _exposure_frames(f, root, items, where):
    frames = []
    for i, item in enumerate(items):
        w = f"{where}[{i}]"
        frames.append(ExposureFrame(f.file(root, item, "file", w),
                                    float(f.get(item, "exposure_s", w, "pos")),
                                    float(f.get(item, "timestamp_s", w, "num"))))
    return tuple(frames)


def load_recording(folder):
    """Load and validate the recording in ``folder``.

    Raises
    ------
    InputError
        Naming the folder, the manifest, or the first bad field (``probe_sequences[1].views[0]
        .frames[2].exposure_s: expected a positive number, got -1``) or missing file.
    """
    root = Path(folder)
    if not root.is_dir():
        raise InputError(root, "recording folder not found")
    path = root / MANIFEST
    if not path.is_file():
        raise InputError(root, f"not a recording: no {MANIFEST} in it")
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(path, f"not valid JSON ({e})") from None
    f = _Fields(path)
    if f.get(raw, "schema", "", "str") != SCHEMA:
        f.fail("schema", f"expected {SCHEMA!r}, got {raw['schema']!r}")
    version = f.get(raw, "schema_version", "", "int")
    if version != SCHEMA_VERSION:
        f.fail("schema_version", f"unknown version {version!r} (this reader knows "
                                 f"{SCHEMA_VERSION})")
    root = root.resolve()
    try:
        board = BoardSpec.from_dict(f.get(raw, "board", "", "dict"), "board")
    except InputError as e:
        raise InputError(f"{path}: {e.what}", e.problem) from None

    ar = f.get(raw, "ar_camera", "", "dict")
    ar_frames = []
    for i, item in enumerate(f.get(ar, "frames", "ar_camera", "list")):
        w = f"ar_camera.frames[{i}]"
        fr = ARFrame(f.get(item, "index", w, "int"), float(f.get(item, "timestamp_s", w, "num")),
                     float(f.get(item, "exposure_s", w, "pos")))
        if ar_frames and fr.timestamp_s <= ar_frames[-1].timestamp_s:
            f.fail(f"{w}.timestamp_s", f"{fr.timestamp_s} is not after the previous frame's "
                                       f"{ar_frames[-1].timestamp_s}")
        ar_frames.append(fr)

    probe = f.get(raw, "probe_camera", "", "dict")
    position = None
    if "position_m" in probe:
        position = probe["position_m"]
        if not (isinstance(position, list) and len(position) == 3 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in position)):
            f.fail("probe_camera.position_m", f"expected 3 finite numbers (x, y, z metres), "
                                              f"got {position!r}")
        position = tuple(float(v) for v in position)
    sequences = []
    for s, seq in enumerate(f.get(raw, "probe_sequences", "", "list")):
        ws = f"probe_sequences[{s}]"
        views = []
        for v, view in enumerate(f.get(seq, "views", ws, "list")):
            wv = f"{ws}.views[{v}]"
            frames = _exposure_frames(f, root, f.get(view, "frames", wv, "list"), f"{wv}.frames")
            views.append(ProbeView(float(f.get(view, "yaw_deg", wv, "num")),
                                   float(f.get(view, "pitch_deg", wv, "num")), frames))
        sequences.append(ProbeSequence(f.get(seq, "id", ws, "str"), tuple(views)))

    calib_seqs = []
    for c, item in enumerate(raw.get("calibration_sequences", [])):
        wc = f"calibration_sequences[{c}]"
        try:
            cboard = BoardSpec.from_dict(f.get(item, "board", wc, "dict"), f"{wc}.board")
        except InputError as e:
            raise InputError(f"{path}: {e.what}", e.problem) from None
        images = [f.file(root, {"file": rel}, "file", f"{wc}.images[{i}]")
                  for i, rel in enumerate(f.get(item, "images", wc, "list"))]
        calib_seqs.append(CalibrationSequence(f.get(item, "camera", wc, "str"), cboard,
                                              tuple(images)))

    responses = {}
    for r, item in enumerate(raw.get("response_sequences", [])):
        wr = f"response_sequences[{r}]"
        responses[f.get(item, "camera", wr, "str")] = _exposure_frames(
            f, root, f.get(item, "frames", wr, "list"), f"{wr}.frames")

    truth = raw.get("truth")
    truth_path = None
    if truth is not None:
        truth_path = (root / f.get(raw, "truth", "", "str")).resolve()
        if not truth_path.is_dir():
            f.fail("truth", f"folder {truth!r} not found")

    return Recording(
        root=root, name=f.get(raw, "name", "", "str"), board=board,
        ar_calibration=f.file(root, ar, "calibration", "ar_camera"),
        ar_video=f.file(root, ar, "video", "ar_camera"), ar_frames=tuple(ar_frames),
        probe_calibration=f.file(root, probe, "calibration", "probe_camera"),
        probe_sequences=tuple(sequences), calibration_sequences=tuple(calib_seqs),
        response_sequences=responses, truth=truth_path, raw=raw, probe_position_m=position)


def _rel(folder, path):
    """A manifest path: ``path`` relative to ``folder`` (as given when already relative)."""
    path = Path(path)
    if path.is_absolute():
        path = Path(os.path.relpath(path.resolve(), Path(folder).resolve()))
    return path.as_posix()


def _frames(folder, frames):
    return [{"file": _rel(folder, f.file), "exposure_s": float(f.exposure_s),
             "timestamp_s": float(f.timestamp_s)} for f in frames]


def manifest_dict(folder, *, name, board, ar_calibration, ar_video, ar_frames,
                  probe_calibration, probe_sequences, calibration_sequences=(),
                  response_sequences=None, truth=None, created_by=None,
                  probe_position_m=None):
    """The manifest of a recording in ``folder``, as :func:`load_recording` reads it.

    Every path (``Path`` or str) is relative to ``folder``, or absolute and then written
    relative to it; the field names are those of :class:`Recording`.

    Parameters
    ----------
    name : str, the session's name.
    board : BoardSpec, the world board.
    ar_calibration, ar_video, probe_calibration : paths of the files.
    ar_frames : sequence of ARFrame, in video order.
    probe_sequences : sequence of ProbeSequence.
    calibration_sequences : sequence of CalibrationSequence (field left out when empty).
    response_sequences : dict camera name -> sequence of ExposureFrame (left out when empty).
    truth : path of the truth folder, or None (left out).
    created_by : free text naming the tool that made it, or None (left out).
    probe_position_m : (x, y, z) metres, world frame, where the probe stood, or None (left
        out: the map is taken as seen from the object).

    Returns
    -------
    dict, JSON-ready, with ``schema`` and ``schema_version`` first.
    """
    m = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "name": name}
    if created_by is not None:
        m["created_by"] = created_by
    m["units"] = dict(UNITS)
    m["board"] = board.to_dict()
    m["ar_camera"] = {
        "calibration": _rel(folder, ar_calibration), "video": _rel(folder, ar_video),
        "frames": [{"index": int(f.index), "timestamp_s": float(f.timestamp_s),
                    "exposure_s": float(f.exposure_s)} for f in ar_frames]}
    m["probe_camera"] = {"calibration": _rel(folder, probe_calibration)}
    if probe_position_m is not None:
        m["probe_camera"]["position_m"] = [float(v) for v in probe_position_m]
    m["probe_sequences"] = [
        {"id": s.id, "views": [{"yaw_deg": float(v.yaw_deg), "pitch_deg": float(v.pitch_deg),
                                "frames": _frames(folder, v.frames)} for v in s.views]}
        for s in probe_sequences]
    if calibration_sequences:
        m["calibration_sequences"] = [
            {"camera": c.camera, "board": c.board.to_dict(),
             "images": [_rel(folder, i) for i in c.images]} for c in calibration_sequences]
    if response_sequences:
        m["response_sequences"] = [{"camera": camera, "frames": _frames(folder, frames)}
                                   for camera, frames in response_sequences.items()]
    if truth is not None:
        m["truth"] = _rel(folder, truth)
    return m


def write_manifest(folder, **fields):
    """Write ``folder/manifest.json`` atomically from :func:`manifest_dict`'s keyword
    arguments; return its path."""
    path = Path(folder) / MANIFEST
    write_json(path, manifest_dict(folder, **fields))
    return path
