"""Timing and reporting helpers shared by the benchmarks."""

import platform
import time

import numpy as np

from ar_relight.core.atomic import write_json, write_text


def repeat(fn, repeats, warmup=1):
    """Call ``fn`` ``warmup`` times untimed, then ``repeats`` times; return the seconds and the
    last result."""
    result = None
    for _ in range(warmup):
        result = fn()
    seconds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        seconds.append(time.perf_counter() - t0)
    return seconds, result


def summary(seconds):
    s = np.asarray(seconds, float)
    return {"median_s": float(np.median(s)), "p95_s": float(np.percentile(s, 95)),
            "min_s": float(s.min()), "runs": len(s)}


def options_json(opts):
    """A run's options (a dataclass) as JSON values: numbers, text, lists and None as they
    are, any other value (a parsed ``--camera-scale``, a board, a mesh import) as the text
    that gives it back."""
    def plain(v):
        if v is None or isinstance(v, bool | int | float | str):
            return v
        if isinstance(v, list | tuple | set | frozenset):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {str(k): plain(x) for k, x in v.items()}
        if hasattr(v, "tolist"):
            return v.tolist()
        return str(v)
    return {k: plain(v) for k, v in vars(opts).items()}


def machine():
    import os

    from ar_relight.core.cpus import usable_cpus

    return {"python": platform.python_version(), "machine": platform.machine(),
            "cpus": os.cpu_count(), "usable_cpus": usable_cpus(),
            "processor": platform.processor() or "unknown"}


def write_report(out_dir, name, rows, columns, meta, notes=()):
    """Write ``out_dir/NAME.json`` and ``out_dir/NAME.md``; return the Markdown table.

    ``columns``: (header, row key, format) triples; a missing value prints as a dash.
    """
    write_json(out_dir / f"{name}.json", {"benchmark": name, **meta, "rows": rows})
    lines = ["| " + " | ".join(h for h, _, _ in columns) + " |",
             "|" + "|".join("---" for _ in columns) + "|"]
    for r in rows:
        cells = [fmt.format(r[key]) if r.get(key) is not None else "–" for _, key, fmt in columns]
        lines.append("| " + " | ".join(cells) + " |")
    text = "\n".join([*lines, "", *notes]) + "\n"
    write_text(out_dir / f"{name}.md", text)
    return text
