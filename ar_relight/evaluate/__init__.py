"""Evaluation against the truth: what the stand-in world knows and the pipeline never reads.

Not a stage: it may import every stage and ``core``; ``bench`` and ``cli`` import it, nothing
else does, and it imports neither of them nor ``world``. The truth frames' file format is
``core.truth``, kept in ``core`` because ``world`` writes it and may import only ``core``,
``objects`` and ``tracking``.

- ``frames``: a recording's truth read and checked, the true AR response, the recorded frames.
- ``errors``: one composite's error against a truth frame, its maps, medians over frames.
- ``pose``: the replay's rendered poses against the true ones.
- ``report``: the HTML report's truth sections and the replay command's printed lines.
- ``replay``: :func:`evaluate`, a finished replay against its truth.
- ``vertex_truth``: the independent per-vertex ground truth (Embree rays) that the relighting
  methods are measured against.
"""

from ar_relight.evaluate.errors import (
    SUMMARY_KEYS,
    composite_rows,
    error_maps,
    frame_errors,
    pooled,
    summarise,
    truth_levels,
    truth_noise,
)
from ar_relight.evaluate.frames import (
    RADIANCE_KEYS,
    TruthFrame,
    capture_truth,
    crop,
    decode_frames,
    load_truth_frames,
    probe_view_truth,
    read_truth,
    true_response_table,
    truth_frames,
)
from ar_relight.evaluate.pose import pose_errors, tracked_poses
from ar_relight.evaluate.replay import evaluate, scale_follow, within_latency
from ar_relight.evaluate.report import REPORT_PANELS, report_truth, summary_lines
from ar_relight.evaluate.vertex_truth import ground_truth, sample_vertices

__all__ = [
    "RADIANCE_KEYS",
    "REPORT_PANELS",
    "SUMMARY_KEYS",
    "TruthFrame",
    "capture_truth",
    "composite_rows",
    "crop",
    "decode_frames",
    "error_maps",
    "evaluate",
    "frame_errors",
    "ground_truth",
    "load_truth_frames",
    "pooled",
    "pose_errors",
    "probe_view_truth",
    "read_truth",
    "report_truth",
    "sample_vertices",
    "scale_follow",
    "summarise",
    "summary_lines",
    "tracked_poses",
    "true_response_table",
    "truth_frames",
    "truth_levels",
    "truth_noise",
    "within_latency",
]
