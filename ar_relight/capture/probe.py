"""One probe sequence → an environment map: merge every view, then assemble the panorama.

The reprojection operator depends only on the camera, the rig angles and the map size, so a
:class:`ProbeCapture` keeps the ones it has built and a live session pays for it once.

What is refused and what is reported
------------------------------------
Refused (``InputError`` / ``ParameterError``, nothing written): frames of another size than
the calibration's; a map size whose operator and merge would not fit in memory (estimated
from the geometry before anything map-sized is made, :func:`check_capture`); exposure times
that contradict the frames' brightness (``capture.merge.consistent_frames``); a sequence in
which *every* view is black in every exposure (a map of zeros would say the room is dark).
Reported (a warning, and counted in :attr:`CaptureResult.stats`): frames left out because
they moved; views black or clipped in every exposure (``empty_views``; every view clipped
gives a map that is a flagged lower bound everywhere); pixels clipped in every exposure (a
lower bound), with their share of the map's power (``lower_bound_power_fraction``: the
power that is known; the true power there is higher).
"""

import functools
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from ar_relight.capture.merge import DARK_LEVEL, consistent_frames, merge_bracket
from ar_relight.capture.panorama import (
    MAX_HOLE_FRACTION,
    assemble,
    build_operator,
    check_max_hole_fraction,
    choose_reduce,
    operator_bytes,
)
from ar_relight.core import memory
from ar_relight.core.equirect import REC709_LUMINANCE, pixel_solid_angles
from ar_relight.core.errors import InputError
from ar_relight.core.imageio import read_image8
from ar_relight.core.memory import gib
from ar_relight.core.validate import check_int

log = logging.getLogger(__name__)

# Rows of the captured map (256 x 128): a pixel is 1.4 degrees, finer than the 64 x 64
# hemisphere's texels (about 2.5 degrees) that the lighting integrates it into.
MAP_HEIGHT = 128
#: A view with at least this share of its pixel-channels black or clipped in every exposure
#: measured nothing (a covered lens, a failed camera, a frame of the sun alone).
EMPTY_VIEW_SHARE = 0.999


def check_settings(height, max_hole_fraction):
    """The capture's own settings, checked: ``height`` an integer >= 8 (the CLI's
    ``--size``), ``max_hole_fraction`` in 0..1. Raises ParameterError naming the parameter."""
    return check_int(height, "height", lo=8), check_max_hole_fraction(max_hole_fraction)


def capture_bytes(calibration, frame_shape, rig_deg, n_frames, height):
    """Peak memory (bytes) of capturing one sequence into a 2H x H map, from the geometry.

    The decoded frames (uint8) stay in memory throughout; on top of them either the
    operator's build (:func:`~ar_relight.capture.panorama.operator_bytes`) or, after it,
    the operator, every view's merge (radiance, clipped and dark shares: 3 x 3 float32 per
    reduced pixel), their concatenation for the product (3 + 1 float32) and the map's
    arrays. Returns a dict of parts and ``total``.
    """
    h, w = frame_shape
    peak, kept = operator_bytes(calibration.camera_matrix, calibration.dist_coeffs,
                                frame_shape, rig_deg, height)
    r = choose_reduce(calibration.fx, frame_shape, height)
    parts = {"frames": n_frames * h * w * 3, "operator_build": peak,
             "merge": len(rig_deg) * (h // r) * (w // r) * 52 + 2 * height ** 2 * 64}
    parts["total"] = parts["frames"] + max(peak, kept + parts["merge"])
    return parts


def check_memory(calibration, frame_shape, rig_deg, n_frames, height):
    """Refuse a map size whose capture would not fit in memory (:func:`capture_bytes`
    above :data:`ar_relight.core.memory.MEMORY_SHARE` of what is available); milliseconds,
    nothing map-sized made.

    Raises
    ------
    ParameterError
        Naming ``height`` (the CLI's ``--size``), with the memory needed and available.
    """
    need = capture_bytes(calibration, frame_shape, rig_deg, n_frames, height)
    return memory.refuse_if_too_big(
        need["total"], "height",
        f"a {2 * height}x{height} map from {len(rig_deg)} views of {frame_shape[1]}x"
        f"{frame_shape[0]} frames needs about {gib(need['total'])} of memory (panorama "
        f"operator {gib(need['operator_build'])} while built, merged views "
        f"{gib(need['merge'])}, frames {gib(need['frames'])})", "choose a smaller map")


def check_capture(calibration, sequence, height=MAP_HEIGHT, max_hole_fraction=MAX_HOLE_FRACTION,
                  where=None):
    """What can be checked of a capture before its frames are decoded (only the first is,
    for the frame size): the settings, the calibration's image size against the frames', and
    the memory the capture needs at this map size.

    Parameters
    ----------
    calibration : core.calibration.CameraCalibration, the probe camera's.
    sequence : core.recording.ProbeSequence
    height : int, map height H (width 2H).
    max_hole_fraction : float in 0..1.
    where : str, how messages name the sequence (default ``probe sequence ID``).

    Returns
    -------
    int, the bytes the capture is estimated to need.

    Raises
    ------
    ParameterError
        ``height`` or ``max_hole_fraction`` out of range, or a map that does not fit in
        memory (``height``, with the numbers).
    InputError
        Naming the calibration file when it was made for another image size (both sizes),
        the first frame when it cannot be read, or the sequence when it has no views.
    """
    height, _ = check_settings(height, max_hole_fraction)
    where = where or f"probe sequence {sequence.id}"
    if not sequence.views or not sequence.views[0].frames:
        raise InputError(where, "has no views")
    first = read_image8(sequence.views[0].frames[0].file)
    shape = first.shape[:2]
    calibration.check_image_size(shape[1], shape[0], f"the frames of {where}")
    rig = [(v.yaw_deg, v.pitch_deg) for v in sequence.views]
    return check_memory(calibration, shape, rig, sum(len(v.frames) for v in sequence.views),
                        height)


@dataclass(frozen=True)
class CaptureResult:
    """An environment map and what it took to make it.

    Attributes
    ----------
    env : (H, 2H, 3) float32, scene-linear, relative units, world frame.
    lower_bound : (H, 2H) bool, pixels fed by pixels clipped in every exposure: their
        radiance is a lower bound.
    filled : (H, 2H) bool, pixels no view saw, filled from their neighbours.
    timings_ms : dict, stage → milliseconds.
    stats : dict, counts: ``rejected_frames`` (files left out as moved), ``empty_views``
        (views black or clipped in every exposure: dicts of view index, first file, kind),
        ``lower_bound_sphere_fraction`` and ``lower_bound_power_fraction`` (the share of
        the sphere, and of the map's luminous power, in lower-bound pixels),
        ``dark_pixel_fraction``, ``filled_sphere_fraction``, ``reduce``.
    """

    env: np.ndarray
    lower_bound: np.ndarray
    filled: np.ndarray
    timings_ms: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)


class ProbeCapture:
    """Capture environment maps from probe sequences of one calibrated probe camera.

    Parameters
    ----------
    calibration : core.calibration.CameraCalibration
    response : capture.response.InverseResponse
    height : int >= 8, map height H (width 2H).
    max_hole_fraction : float in 0..1, unseen share of the sphere above which to refuse.

    Raises
    ------
    ParameterError
        ``height`` or ``max_hole_fraction`` out of range.
    """

    def __init__(self, calibration, response, height=MAP_HEIGHT,
                 max_hole_fraction=MAX_HOLE_FRACTION):
        self.calibration = calibration
        self.response = response
        self.height, self.max_hole_fraction = check_settings(height, max_hole_fraction)
        self._operators = {}

    def operator(self, brackets, where="probe sequence"):
        """The panorama operator for these views' rig and frame size (built once). Before a
        build: frames of another size than the calibration's are refused, and so is a map
        that would not fit in memory (:func:`check_memory`)."""
        rig = tuple((b.yaw_deg, b.pitch_deg) for b in brackets)
        key = (rig, brackets[0].shape)
        if key not in self._operators:
            h, w = brackets[0].shape
            self.calibration.check_image_size(w, h, f"the frames of {where}")
            check_memory(self.calibration, (h, w), rig,
                         sum(len(b.times) for b in brackets), self.height)
            t0 = time.perf_counter()
            self._operators[key] = build_operator(
                self.calibration.camera_matrix, self.calibration.dist_coeffs,
                brackets[0].shape, rig, self.height,
                max_hole_fraction=self.max_hole_fraction, where=where)
            log.info("panorama operator for %d views at %dx%d built in %.2f s", len(rig),
                     2 * self.height, self.height, time.perf_counter() - t0)
        return self._operators[key]

    def merge_view(self, bracket, op):
        """Merge one view's bracket (``capture.bracket.Bracket``) at the operator's reduction:
        a :class:`~ar_relight.capture.merge.MergeResult`. Views are independent, so a live
        session merges each as soon as its exposures are in."""
        return merge_bracket(bracket.frames, bracket.times, self._table, op.reduce,
                             active=self._consistent(bracket))

    def _consistent(self, bracket):
        if len(bracket.times) == 1:
            return np.ones(1, bool)
        return consistent_frames(bracket.frames, bracket.times, self._table,
                                 files=bracket.files)[0]

    @functools.cached_property
    def _table(self):
        return self.response.table.astype(np.float64)

    def capture(self, brackets, where="probe sequence", merged=None):
        """Merge and assemble one sequence (list of ``capture.bracket.Bracket``); views whose
        :meth:`merge_view` result is given in ``merged`` (index → result) are not merged again.
        """
        t0 = time.perf_counter()
        op = self.operator(brackets, where)
        t1 = time.perf_counter()
        merged = dict(merged or {})
        todo = [i for i in range(len(brackets)) if i not in merged]
        active = {i: self._consistent(brackets[i]) for i in todo}
        t1b = time.perf_counter()
        for i in todo:
            b = brackets[i]
            merged[i] = merge_bracket(b.frames, b.times, self._table, op.reduce,
                                      active=active[i])
        merged = [merged[i] for i in range(len(brackets))]
        empty = _empty_views(brackets, merged, where)
        t2 = time.perf_counter()
        env = assemble(op, [m.radiance for m in merged])
        if any(m.clipped.any() for m in merged):
            clipped = assemble(op, [m.clipped.max(axis=2, keepdims=True) for m in merged])
            lower = clipped[..., 0] > 0
        else:  # nothing clipped anywhere: no second product
            lower = np.zeros(env.shape[:2], bool)
        t3 = time.perf_counter()
        omega = pixel_solid_angles(self.height)
        rejected = [b.files[i] for b, m in zip(brackets, merged, strict=True)
                    for i in m.rejected]
        stats = {
            "views": len(brackets),
            "frames": int(sum(len(b.times) for b in brackets)),
            "rejected_frames": rejected,
            "empty_views": empty,
            "lower_bound_sphere_fraction": float(omega[lower].sum() / (4 * np.pi)),
            "lower_bound_power_fraction": _power_share(env, lower, omega),
            "dark_pixel_fraction": float(np.mean([m.dark.mean() for m in merged])),
            "filled_sphere_fraction": op.hole_fraction,
            "reduce": op.reduce,
        }
        if lower.any():
            log.warning("capture %s: %.3f%% of the sphere was clipped in every exposure and "
                        "holds %.1f%% of the map's power as a lower bound: the true power "
                        "there is higher (a shorter exposure would measure it)", where,
                        100 * stats["lower_bound_sphere_fraction"],
                        100 * stats["lower_bound_power_fraction"])
        timings = {"operator_ms": 1e3 * (t1 - t0), "consistency_ms": 1e3 * (t1b - t1),
                   "merge_ms": 1e3 * (t2 - t1b),
                   "reproject_blend_ms": 1e3 * (t3 - t2), "total_ms": 1e3 * (t3 - t0)}
        return CaptureResult(env, lower, op.filled, timings, stats)


def _power_share(env, lower, omega):
    """Share of the map's luminous power (luminance x solid angle) in ``lower`` pixels."""
    power = (env @ REC709_LUMINANCE.astype(np.float32)).astype(np.float64) * omega
    total = float(power.sum())
    return float(power[lower].sum() / total) if total > 0 else 0.0


def _empty_views(brackets, merged, where):
    """Views that measured nothing: black or clipped in every exposure in at least
    :data:`EMPTY_VIEW_SHARE` of their pixel-channels. They are reported (a warning each; the
    map there is 0, or a flagged lower bound). Every view black is refused: a map of zeros
    says the room is dark, while it is the camera that saw nothing (a covered lens). Every
    view clipped is not: its map is a lower bound everywhere, flagged as such.
    Returns a list of dicts: view index, first file, kind."""
    empty = []
    for i, (b, m) in enumerate(zip(brackets, merged, strict=True)):
        dark, clipped = float(m.dark.mean()), float(m.clipped.mean())
        if dark + clipped >= EMPTY_VIEW_SHARE:
            kind = "black" if dark >= EMPTY_VIEW_SHARE else (
                "clipped" if clipped >= EMPTY_VIEW_SHARE else "black or clipped")
            empty.append({"view": i, "file": b.files[0], "kind": kind})
    if sum(e["kind"] == "black" for e in empty) == len(brackets):
        raise InputError(where, f"all {len(brackets)} views are black (levels <= "
                                f"{DARK_LEVEL}) in every exposure: the camera saw nothing; "
                                "check the lens and the exposure times")
    there = {"black": "0", "clipped": "a lower bound", "black or clipped": "0 or a lower bound"}
    for e in empty:
        log.warning("capture %s: view %d (%s) is %s in every exposure: it measured nothing "
                    "and the map there is %s", where, e["view"], e["file"], e["kind"],
                    there[e["kind"]])
    return empty
