"""The per-frame metrics file (``frames.csv``), written atomically."""

import csv
import io

from ar_relight.core.atomic import write_text

# Columns in order; stage timings follow as ``<stage>_ms``.
BASE_COLUMNS = ("frame", "timestamp_s", "status", "lighting_version", "rvec_x", "rvec_y",
                "rvec_z", "tvec_x_m", "tvec_y_m", "tvec_z_m", "n_points", "reprojection_px",
                "composited_px")


def write_frames_csv(path, rows, stages):
    """Write one row per frame: ``rows`` are dicts with the base columns (missing: empty) and
    ``stages`` their timing keys, written as ``<stage>_ms`` with 3 decimals."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*BASE_COLUMNS, *(f"{s}_ms" for s in stages)])
    for r in rows:
        out = []
        for c in BASE_COLUMNS:
            v = r.get(c, "")
            out.append(f"{v:.6g}" if isinstance(v, float) else v)
        times = r.get("timings_ms", {})
        out += [f"{times[s]:.3f}" if s in times else "" for s in stages]
        w.writerow(out)
    write_text(path, buf.getvalue())
