"""A short HTML report of a replay: summary table and plots, one self-contained file."""

import base64
import html
import io

import numpy as np

from ar_relight.core.atomic import write_text


def _figure_png(fig):
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _plots(rows, stages, lighting, pose_errors):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    out = []
    frames = np.array([r["frame"] for r in rows])
    fig = Figure(figsize=(9, 3.2))
    ax = fig.add_subplot()
    bottom = np.zeros(len(rows))
    for s in stages:
        v = np.array([r.get("timings_ms", {}).get(s, 0.0) for r in rows])
        ax.bar(frames, v, bottom=bottom, width=1.0, label=s)
        bottom += v
    for ev in lighting:
        if ev.get("first_frame") is not None:
            ax.axvline(ev["first_frame"], color="k", ls="--", lw=0.8)
    ax.set_xlabel("frame")
    ax.set_ylabel("ms")
    ax.set_title("Frame time per stage (dashed: first frame with new lighting)")
    ax.legend(fontsize=7, ncol=5, loc="upper right")
    out.append(("Frame time", _figure_png(fig)))

    changes = [ev for ev in lighting if ev.get("latency_ms") is not None]
    if changes:
        fig = Figure(figsize=(9, 2.4))
        ax = fig.add_subplot()
        names = [f"v{ev['version']} ({ev['sequence']})" for ev in changes]
        parts = ("capture_ms", "monitor_ms", "lighting_ms", "shade_ms", "shadow_ms")
        left = np.zeros(len(changes))
        for p in parts:
            v = np.array([ev["timings_ms"].get(p, 0.0) for ev in changes])
            ax.barh(names, v, left=left, label=p.removesuffix("_ms"))
            left += v
        ax.barh(names, [ev["latency_ms"] - s for ev, s in zip(changes, left, strict=True)],
                left=left, color="0.8", label="until shown")
        ax.set_xlabel("ms from probe sequence available to first composited frame using it")
        ax.legend(fontsize=7, ncol=6)
        out.append(("Lighting-change latency", _figure_png(fig)))

    if pose_errors is not None and len(pose_errors["frame"]):
        fig = Figure(figsize=(9, 2.8))
        ax = fig.add_subplot()
        ax.plot(pose_errors["frame"], pose_errors["rotation_deg"], ".-", label="rotation (deg)")
        ax.plot(pose_errors["frame"], np.asarray(pose_errors["translation_m"]) * 1e3, ".-",
                label="translation (mm)")
        ax.set_xlabel("frame")
        ax.set_title("Pose error against truth (rendered pose)")
        ax.legend(fontsize=8)
        out.append(("Pose error", _figure_png(fig)))
    return out


def write_report(path, title, summary, rows, stages, lighting, pose_errors=None):
    """Write the report.

    Parameters
    ----------
    summary : list of (label, value) pairs, shown as a table.
    rows : per-frame dicts (as for ``frames.csv``); stages : timing keys to plot.
    lighting : list of lighting-version dicts (version, sequence, latency_ms, timings_ms,
        first_frame). pose_errors : dict of arrays frame, rotation_deg, translation_m, or None.
    """
    plots = _plots(rows, stages, lighting, pose_errors)
    table = "\n".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>"
                      for k, v in summary)
    figs = "\n".join(f'<h2>{html.escape(t)}</h2><img alt="{html.escape(t)}" '
                     f'src="data:image/png;base64,{png}">' for t, png in plots)
    doc = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:system-ui,sans-serif;max-width:60em;margin:2em auto;color:#222}}
table{{border-collapse:collapse}}th,td{{text-align:left;padding:.2em .8em;
border-bottom:1px solid #ddd}}th{{font-weight:600}}img{{max-width:100%}}</style></head>
<body><h1>{html.escape(title)}</h1>
<table>{table}</table>
{figs}
</body></html>
"""
    write_text(path, doc)
