"""One probe sequence → an environment map: merge every view, then assemble the panorama.

The reprojection operator depends only on the camera, the rig angles and the map size, so a
:class:`ProbeCapture` keeps the ones it has built and a live session pays for it once.

The map is linear in the merged views, so a live session need not wait for the last view to
start it: :meth:`ProbeCapture.ahead` gives a :class:`MapAhead` that adds each view's share of
the map as soon as the view is merged, and at the sequence's end only the last view's share
and the statistics remain (:meth:`MapAhead.finish`). Its map equals :meth:`ProbeCapture.capture`'s
up to float32 rounding (``capture.panorama.add_view``); its lower-bound mask and statistics
other than the power share are the same values.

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
    add_view,
    assemble,
    build_operator,
    check_max_hole_fraction,
    choose_reduce,
    operator_bytes,
    view_shares_bytes,
)
from ar_relight.core import memory
from ar_relight.core.equirect import REC709_LUMINANCE, pixel_solid_angles
from ar_relight.core.errors import InputError, ParameterError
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
        views = [_summary(b, m) for b, m in zip(brackets, merged, strict=True)]
        empty = _empty_views(views, where)
        t2 = time.perf_counter()
        env = assemble(op, [m.radiance for m in merged])
        if any(m.clipped.any() for m in merged):
            clipped = assemble(op, [m.clipped.max(axis=2, keepdims=True) for m in merged])
            lower = clipped[..., 0] > 0
        else:  # nothing clipped anywhere: no second product
            lower = np.zeros(env.shape[:2], bool)
        t3 = time.perf_counter()
        timings = {"operator_ms": 1e3 * (t1 - t0), "consistency_ms": 1e3 * (t1b - t1),
                   "merge_ms": 1e3 * (t2 - t1b),
                   "reproject_blend_ms": 1e3 * (t3 - t2), "total_ms": 1e3 * (t3 - t0)}
        return CaptureResult(env, lower, op.filled, timings,
                             _stats(op, env, lower, views, empty, where))

    def ahead(self, brackets, where="probe sequence"):
        """Start one sequence's map before its views are merged: a :class:`MapAhead`.

        ``brackets`` stands for every view of the sequence, in rig order: only their rig
        angles and frame size are read (:meth:`operator`), so stand-ins do and a live
        session can start at its first view. The operator's per-view shares are made here
        the first time (tens of ms; another copy of its entries, refused like the
        operator when it would not fit in memory).
        """
        op = self.operator(brackets, where)
        if "view_shares" not in op.__dict__:  # not made yet (a cached property)
            need = view_shares_bytes(op)
            memory.refuse_if_too_big(
                need, "height", f"assembling a {2 * self.height}x{self.height} map view by "
                f"view needs another {gib(need)} for the panorama operator's per-view "
                "shares", "choose a smaller map")
            _ = op.view_shares  # made now, not at the first view
        return MapAhead(self, op, tuple(brackets[0].shape), where)


class MapAhead:
    """One sequence's map, summed view by view as each view is merged.

    Made by :meth:`ProbeCapture.ahead`. Each :meth:`add` applies one merged view's share of
    the panorama operator (its columns) to the running sum, and keeps of the view only what
    the statistics need (its files, counts, dark and clipped shares); :meth:`finish` merges
    and adds the views not added yet and returns what :meth:`ProbeCapture.capture` would
    have (see the module docstring for how close).

    Attributes
    ----------
    operator : capture.panorama.PanoramaOperator
    where : str, how messages name the sequence.
    ahead_ms : float, milliseconds spent in :meth:`add` so far (work done before the
        sequence's end).
    """

    def __init__(self, capture, operator, frame_shape, where):
        self._capture, self.operator, self.where = capture, operator, where
        self._frame_shape = frame_shape
        n = operator.height * 2 * operator.height
        self._env = np.zeros((n, 3), np.float32)  # (H * 2H, 3) running sum of radiance
        self._clipped = None  # (H * 2H, 1) float32, made at the first view with clipping
        self._views = {}  # view index -> _ViewSummary
        self.ahead_ms = 0.0

    @property
    def added(self):
        """Indices of the views added so far (frozenset of int)."""
        return frozenset(self._views)

    def add(self, index, bracket, merged):
        """Add view ``index``'s share of the map now.

        Parameters
        ----------
        index : int, the view's place in the rig.
        bracket : capture.bracket.Bracket, the view's frames (only its files, frame count
            and size are kept).
        merged : capture.merge.MergeResult, :meth:`ProbeCapture.merge_view`'s result.

        Raises
        ------
        ParameterError
            ``index`` out of range or added already.
        InputError
            Naming the view's first frame when its size is not the sequence's, or the view
            when its merged radiance is not the operator's reduced size.
        RuntimeError
            After :meth:`finish` (the map is handed over).
        """
        t0 = time.perf_counter()
        self._check(index, bracket)
        self._add(index, bracket, merged)
        self.ahead_ms += 1e3 * (time.perf_counter() - t0)

    def _open(self):
        if self._env is None:
            raise RuntimeError(f"the map of {self.where} is already finished")

    def _check(self, index, bracket, what="index"):
        self._open()
        index = check_int(index, what, 0, self.operator.n_views - 1)
        if index in self._views:
            raise ParameterError(what, f"view {index} of {self.where} was added already")
        if tuple(bracket.shape) != self._frame_shape:
            h, w = self._frame_shape
            raise InputError(bracket.files[0], f"frame is {bracket.shape[1]}x"
                                               f"{bracket.shape[0]}, expected {w}x{h} like the "
                                               f"other views of {self.where}")
        return index

    def _add(self, index, bracket, merged):
        add_view(self.operator, self._env, index, merged.radiance)
        if merged.clipped.any():  # a view without clipping adds exact zeros: skipped
            if self._clipped is None:
                self._clipped = np.zeros((self._env.shape[0], 1), np.float32)
            add_view(self.operator, self._clipped, index,
                     merged.clipped.max(axis=2, keepdims=True))
        self._views[index] = _summary(bracket, merged)

    def finish(self, brackets=None):
        """Merge and add the views not added yet, and return the sequence's map.

        Parameters
        ----------
        brackets : dict {view index: capture.bracket.Bracket}, optional, the views not
            added yet (every view must be added or given here).

        Returns
        -------
        CaptureResult, with the timings and statistics keys of
        :meth:`ProbeCapture.capture`; the timings count the work done here (``operator_ms``
        is 0: the operator was ready when the map was started), ``merge_ms`` the views
        given here, ``reproject_blend_ms`` their shares and the lower-bound mask.

        Raises
        ------
        ParameterError
            ``brackets`` leaves views out or gives one added already.
        InputError
            Like :meth:`ProbeCapture.capture` (inconsistent exposure times, every view
            black) and :meth:`add`.
        RuntimeError
            When called a second time.
        """
        t0 = time.perf_counter()
        self._open()
        rest = {self._check(i, b, "brackets"): b for i, b in (brackets or {}).items()}
        missing = sorted(set(range(self.operator.n_views)) - self.added - set(rest))
        if missing:
            raise ParameterError("brackets", f"views {missing} of {self.where} were neither "
                                             "added nor given")
        active = {i: self._capture._consistent(b) for i, b in rest.items()}
        t1 = time.perf_counter()
        merged = {i: merge_bracket(b.frames, b.times, self._capture._table,
                                   self.operator.reduce, active=active[i])
                  for i, b in rest.items()}
        views = dict(self._views)
        views.update({i: _summary(rest[i], m) for i, m in merged.items()})
        views = [views[i] for i in range(self.operator.n_views)]
        empty = _empty_views(views, self.where)
        t2 = time.perf_counter()
        for i, m in merged.items():
            self._add(i, rest[i], m)
        h = self.operator.height
        env = self._env.reshape(h, 2 * h, 3)
        lower = (np.zeros((h, 2 * h), bool) if self._clipped is None
                 else self._clipped.reshape(h, 2 * h) > 0)
        self._env = self._clipped = None  # handed over: no view can be added to it now
        t3 = time.perf_counter()
        timings = {"operator_ms": 0.0, "consistency_ms": 1e3 * (t1 - t0),
                   "merge_ms": 1e3 * (t2 - t1), "reproject_blend_ms": 1e3 * (t3 - t2),
                   "total_ms": 1e3 * (t3 - t0)}
        return CaptureResult(env, lower, self.operator.filled, timings,
                             _stats(self.operator, env, lower, views, empty, self.where))


@dataclass(frozen=True)
class _ViewSummary:
    """What the statistics need of one merged view (kept instead of its arrays)."""

    files: tuple  # the bracket's files, sorted by exposure
    frames: int
    rejected: tuple  # indices into ``files`` of frames left out as moved
    dark: np.floating  # share of pixel-channels black in every exposure (float32 mean)
    clipped: np.floating  # share clipped in every exposure


def _summary(bracket, merged):
    return _ViewSummary(tuple(bracket.files), len(bracket.times), tuple(merged.rejected),
                        merged.dark.mean(), merged.clipped.mean())


def _stats(op, env, lower, views, empty, where):
    """CaptureResult.stats of a map (H, 2H, 3) float32 with its lower-bound mask (H, 2H)
    bool, from its views' summaries (rig order); warns when part of it is a lower bound."""
    omega = pixel_solid_angles(op.height)
    stats = {
        "views": len(views),
        "frames": int(sum(v.frames for v in views)),
        "rejected_frames": [v.files[i] for v in views for i in v.rejected],
        "empty_views": empty,
        "lower_bound_sphere_fraction": float(omega[lower].sum() / (4 * np.pi)),
        "lower_bound_power_fraction": _power_share(env, lower, omega),
        "dark_pixel_fraction": float(np.mean([v.dark for v in views])),
        "filled_sphere_fraction": op.hole_fraction,
        "reduce": op.reduce,
    }
    if lower.any():
        log.warning("capture %s: %.3f%% of the sphere was clipped in every exposure and "
                    "holds %.1f%% of the map's power as a lower bound: the true power "
                    "there is higher (a shorter exposure would measure it)", where,
                    100 * stats["lower_bound_sphere_fraction"],
                    100 * stats["lower_bound_power_fraction"])
    return stats


def _power_share(env, lower, omega):
    """Share of the map's luminous power (luminance x solid angle) in ``lower`` pixels."""
    power = (env @ REC709_LUMINANCE.astype(np.float32)).astype(np.float64) * omega
    total = float(power.sum())
    return float(power[lower].sum() / total) if total > 0 else 0.0


def _empty_views(views, where):
    """Views that measured nothing: black or clipped in every exposure in at least
    :data:`EMPTY_VIEW_SHARE` of their pixel-channels. They are reported (a warning each; the
    map there is 0, or a flagged lower bound). Every view black is refused: a map of zeros
    says the room is dark, while it is the camera that saw nothing (a covered lens). Every
    view clipped is not: its map is a lower bound everywhere, flagged as such.
    ``views``: the views' :class:`_ViewSummary`, rig order.
    Returns a list of dicts: view index, first file, kind."""
    empty = []
    for i, v in enumerate(views):
        dark, clipped = float(v.dark), float(v.clipped)
        if dark + clipped >= EMPTY_VIEW_SHARE:
            kind = "black" if dark >= EMPTY_VIEW_SHARE else (
                "clipped" if clipped >= EMPTY_VIEW_SHARE else "black or clipped")
            empty.append({"view": i, "file": v.files[0], "kind": kind})
    if sum(e["kind"] == "black" for e in empty) == len(views):
        raise InputError(where, f"all {len(views)} views are black (levels <= "
                                f"{DARK_LEVEL}) in every exposure: the camera saw nothing; "
                                "check the lens and the exposure times")
    there = {"black": "0", "clipped": "a lower bound", "black or clipped": "0 or a lower bound"}
    for e in empty:
        log.warning("capture %s: view %d (%s) is %s in every exposure: it measured nothing "
                    "and the map there is %s", where, e["view"], e["file"], e["kind"],
                    there[e["kind"]])
    return empty
