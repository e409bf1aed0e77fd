"""Benchmarks: ``ar-relight bench NAME``. Each warms up, repeats, reports median and p95 with
fixed seeds, and writes JSON plus a Markdown table."""

from ar_relight.bench.registry import BENCHMARKS, run_benchmark

__all__ = ["BENCHMARKS", "run_benchmark"]
