"""The lighting worker's capture step: a probe sequence's map, summed view by view as the views
come (``capture.MapAhead``) or captured whole, or a given map; each moved from the probe to
the object by the parallax before anything else sees it."""

import time
from types import SimpleNamespace

import numpy as np

from ar_relight.capture import load_sequence
from ar_relight.capture.bracket import load_view


class ProbeMaps:
    """Maps from ``capture`` (capture.ProbeCapture, or None when only given maps come), moved
    by ``parallax`` (envmap.Parallax or None). :attr:`views`: sequence key -> its map being
    summed view by view."""

    def __init__(self, capture, parallax=None):
        self.capture, self.parallax = capture, parallax
        self.views = {}

    def merge_view(self, key, seq, index):
        """Decode and merge view ``index`` of ``seq`` into its sum; returns the status
        message."""
        bracket = load_view(seq.views[index], threads=2)  # the last one delays the rebuild
        acc = self.views.get(key)
        if acc is None:  # the operator needs every view's angles: all are in the manifest
            acc = self.views[key] = self.capture.ahead(_rig_brackets(seq, bracket),
                                                       f"probe sequence {seq.id}")
        if index not in acc.added:  # a view submitted twice is merged once
            acc.add(index, bracket, self.capture.merge_view(bracket, acc.operator))
        return f"{key}: view {len(acc.added)} of {len(seq.views)} merged"

    def input_map(self, job, t, t0):
        """(the probe's own map, the map moved to the object), each (H, 2H, 3) float32 (the
        same array without a parallax): given, or captured from its sequence; stage times
        into ``t`` (ms since ``t0``, perf_counter)."""
        if job.kind == "env":
            env = np.asarray(job.payload, np.float32)
        else:
            seq, key = job.payload, job.key
            where = f"probe sequence {seq.id}"
            acc = self.views.pop(key, None)
            if acc is None:  # nothing merged ahead
                brackets = load_sequence(seq)
                t["decode_ms"] = (time.perf_counter() - t0) * 1e3
                cap = self.capture.capture(brackets, where)
                t["merged_ahead"] = 0
            else:  # the map is summed view by view: only the views not in yet remain
                rest = {i: load_view(seq.views[i], threads=2) for i in range(len(seq.views))
                        if i not in acc.added}
                t["decode_ms"] = (time.perf_counter() - t0) * 1e3
                t["merged_ahead"] = len(seq.views) - len(rest)
                cap = acc.finish(rest)
            env = cap.env
        t["capture_ms"] = (time.perf_counter() - t0) * 1e3
        raw = env
        if self.parallax is not None:
            a = time.perf_counter()
            env = self.parallax(env)
            t["parallax_ms"] = (time.perf_counter() - a) * 1e3
        return raw, env


def _rig_brackets(seq, bracket):
    """Stand-ins for every view of ``seq`` with its angles, its exposure times (from the
    manifest) and ``bracket``'s frame size: all that :meth:`ProbeCapture.operator` reads,
    its memory check included, before the other views' frames exist."""
    return [SimpleNamespace(yaw_deg=float(v.yaw_deg), pitch_deg=float(v.pitch_deg),
                            times=[f.exposure_s for f in v.frames], shape=bracket.shape)
            for v in seq.views]
