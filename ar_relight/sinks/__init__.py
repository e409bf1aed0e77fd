"""Sinks: where composited frames and their metrics go (video file, metrics CSV, report)."""

from ar_relight.sinks.controls import Control
from ar_relight.sinks.metrics import write_frames_csv
from ar_relight.sinks.report import write_report
from ar_relight.sinks.video import VideoSink
from ar_relight.sinks.web import WebViewer

__all__ = ["Control", "VideoSink", "WebViewer", "write_frames_csv", "write_report"]
