"""One probe sequence → an environment map: merge every view, then assemble the panorama.

The reprojection operator depends only on the camera, the rig angles and the map size, so a
:class:`ProbeCapture` keeps the ones it has built and a live session pays for it once.
"""

import functools
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from ar_relight.capture.merge import consistent_frames, merge_bracket
from ar_relight.capture.panorama import MAX_HOLE_FRACTION, assemble, build_operator
from ar_relight.core.equirect import pixel_solid_angles

log = logging.getLogger(__name__)

# Rows of the captured map (256 x 128): a pixel is 1.4 degrees, finer than the 64 x 64
# hemisphere's texels (about 2.5 degrees) that the lighting integrates it into.
MAP_HEIGHT = 128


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
    stats : dict, counts (rejected frames, clipped and dark shares, holes).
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
    height : int, map height H (width 2H).
    max_hole_fraction : float, unseen share of the sphere above which to refuse.
    """

    def __init__(self, calibration, response, height=MAP_HEIGHT,
                 max_hole_fraction=MAX_HOLE_FRACTION):
        self.calibration = calibration
        self.response = response
        self.height = int(height)
        self.max_hole_fraction = max_hole_fraction
        self._operators = {}

    def operator(self, brackets, where="probe sequence"):
        rig = tuple((b.yaw_deg, b.pitch_deg) for b in brackets)
        key = (rig, brackets[0].shape)
        if key not in self._operators:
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
        return consistent_frames(bracket.frames, bracket.times, self._table)[0]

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
            "lower_bound_sphere_fraction": float(omega[lower].sum() / (4 * np.pi)),
            "dark_pixel_fraction": float(np.mean([m.dark.mean() for m in merged])),
            "filled_sphere_fraction": op.hole_fraction,
            "reduce": op.reduce,
        }
        if lower.any():
            log.info("capture: %.3f%% of the sphere clipped in every exposure (a lower bound)",
                     100 * stats["lower_bound_sphere_fraction"])
        timings = {"operator_ms": 1e3 * (t1 - t0), "consistency_ms": 1e3 * (t1b - t1),
                   "merge_ms": 1e3 * (t2 - t1b),
                   "reproject_blend_ms": 1e3 * (t3 - t2), "total_ms": 1e3 * (t3 - t0)}
        return CaptureResult(env, lower, op.filled, timings, stats)
