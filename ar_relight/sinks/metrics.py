"""The per-frame metrics file (``frames.csv``), written atomically.

Convention
----------
Every field is a finite number or empty: a value that is missing (a held frame has no
reprojection error), None, NaN or infinite is written as an empty field, which CSV readers
take as missing (pandas: NaN, ``numpy.genfromtxt``: its filling value); ``nan`` or ``inf``
would be read back as numbers by some and as text by others.
"""

import csv
import io
import math
import numbers

from ar_relight.core.atomic import write_text

# Columns in order; stage timings follow as ``<stage>_ms``. ``lighting_fidelity`` is which of
# the method's versions of one change of light the frame shows (``coarse``, ``full``; empty
# with no lighting), ``lighting_method`` the relighting method. ``camera_scale_*`` is the
# probe → AR radiance scale the object was composited with (``pipeline.camera_scale``): per
# channel, its relative uncertainty, the shared points read on the frame and its status.
# ``probe_*`` is where the probe stood for the parallax (metres, world frame; empty when its
# maps are used as seen), a located position's largest one-sigma, and what said so
# (``--probe-at``, ``manifest``, ``located``, ``none``).
BASE_COLUMNS = ("frame", "timestamp_s", "status", "lighting_version", "lighting_fidelity",
                "lighting_method", "rvec_x", "rvec_y", "rvec_z", "tvec_x_m", "tvec_y_m",
                "tvec_z_m", "n_points", "reprojection_px", "composited_px", "camera_scale_r",
                "camera_scale_g", "camera_scale_b", "camera_scale_sigma_r",
                "camera_scale_sigma_g", "camera_scale_sigma_b", "camera_scale_points",
                "camera_scale_status", "probe_x_m", "probe_y_m", "probe_z_m", "probe_sigma_m",
                "probe_position_from")


def cell(value, spec=".6g"):
    """One CSV field: a real number formatted with ``spec``, empty when it is missing (None)
    or not finite; integers as they are; anything else as text."""
    if value is None or isinstance(value, bool):
        return "" if value is None else str(value)
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):  # Python and NumPy floats alike
        return format(float(value), spec) if math.isfinite(value) else ""
    return value


def write_frames_csv(path, rows, stages):
    """Write one row per frame: ``rows`` are dicts with the base columns (missing: empty) and
    ``stages`` their timing keys, written as ``<stage>_ms`` with 3 decimals."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*BASE_COLUMNS, *(f"{s}_ms" for s in stages)])
    for r in rows:
        out = [cell(r.get(c)) for c in BASE_COLUMNS]
        times = r.get("timings_ms", {})
        out += [cell(times.get(s), ".3f") for s in stages]
        w.writerow(out)
    write_text(path, buf.getvalue())
