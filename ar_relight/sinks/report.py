"""A short HTML report of a replay: summary table, lighting table and plots, one
self-contained file.

The lighting table has a row per change of light (an event of
:mod:`ar_relight.pipeline.lighting`): the versions it published (``v3 coarse, v4 full``) and
two latencies from the probe sequence's availability: to the first frame showing any of its
versions (``latency_ms``) and to the first showing the full one (``full_latency_ms``).
"""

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
        if ev.get("full_first_frame") not in (None, ev.get("first_frame")):
            ax.axvline(ev["full_first_frame"], color="k", ls=":", lw=0.8)
    ax.set_xlabel("frame")
    ax.set_ylabel("ms")
    ax.set_title("Frame time per stage (dashed: first frame with new lighting; dotted: "
                 "with its full version)")
    ax.legend(fontsize=7, ncol=5, loc="upper right")
    out.append(("Frame time", _figure_png(fig)))

    changes = [ev for ev in lighting if ev.get("latency_ms") is not None]
    if changes:
        fig = Figure(figsize=(9, 0.8 + 0.45 * len(changes)))
        ax = fig.add_subplot()
        names = [f"{_versions(ev)} ({ev['sequence']})" for ev in changes]
        left = np.zeros(len(changes))
        for p in _stages(changes):  # the rebuild's stages, in the order they ran
            v = np.array([ev["timings_ms"].get(p, 0.0) for ev in changes])
            ax.barh(names, v, left=left, label=p.removesuffix("_ms"))
            left += v
        y = np.arange(len(changes))
        ax.plot([ev["latency_ms"] for ev in changes], y, "k|", ms=14, mew=2,
                label="first shown")
        full = [(ev["full_latency_ms"], i) for i, ev in enumerate(changes)
                if ev.get("full_latency_ms") is not None]
        if full:
            ax.plot(*zip(*full, strict=True), "kx", ms=8, mew=2, label="full shown")
        ax.set_xlabel("ms from probe sequence available")
        ax.legend(fontsize=7, ncol=5)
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


def _stages(events):
    """The rebuild stages' timing keys the events hold, in the order the worker runs them."""
    keys = ["capture_ms", "monitor_ms", "prepare_ms", "shadow_ms"]
    for ev in events:
        for e in ev.get("versions", ()):
            keys += [f"{e['fidelity']}_lighting_ms", f"{e['fidelity']}_shade_ms"]
    return [k for k in dict.fromkeys(keys) if any(k in ev["timings_ms"] for ev in events)]


def _versions(ev):
    """'v3 coarse, v4 full' for an event's published versions, or '–'."""
    return ", ".join(f"v{e['version']} {e['fidelity']}" for e in ev.get("versions", ())) \
        or "–"


def _ms(value):
    return "–" if value is None else f"{value:.0f} ms"


def _frame(value):
    return "–" if value is None else f"frame {value}"


def _lighting_table(lighting):
    """One row per lighting event: what it published and when it was shown."""
    head = ("sequence", "method", "reason", "versions", "first shown", "latency (first)",
            "full shown", "latency (full)", "outcome")
    rows = []
    for ev in lighting:
        outcome = next((f"{k}: {ev[k]}" for k in ("failed", "superseded", "skipped")
                        if ev.get(k)), "built" if ev.get("full_version") else "–")
        rows.append((ev.get("sequence", ""), ev.get("method", ""), ev.get("reason", ""),
                     _versions(ev), _frame(ev.get("first_frame")), _ms(ev.get("latency_ms")),
                     _frame(ev.get("full_first_frame")), _ms(ev.get("full_latency_ms")),
                     outcome))
    if not rows:
        return ""
    cells = "\n".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r)
                      + "</tr>" for r in rows)
    heads = "".join(f"<th>{h}</th>" for h in head)
    return (f'<h2>Lighting</h2>\n<table class="lighting"><tr>{heads}</tr>\n{cells}</table>'
            f"\n<p>Latencies are from the probe sequence's availability to the first "
            f"composited frame showing any version of it (first) and its full version "
            f"(full).</p>")


def write_report(path, title, summary, rows, stages, lighting, pose_errors=None):
    """Write the report.

    Parameters
    ----------
    summary : list of (label, value) pairs, shown as a table.
    rows : per-frame dicts (as for ``frames.csv``); stages : timing keys to plot.
    lighting : list of lighting events (:mod:`ar_relight.pipeline.lighting`: sequence,
        method, versions, timings_ms, first_frame, latency_ms, full_first_frame,
        full_latency_ms, skipped / superseded / failed), shown as a table and plotted.
    pose_errors : dict of arrays frame, rotation_deg, translation_m, or None.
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
{_lighting_table(lighting)}
{figs}
</body></html>
"""
    write_text(path, doc)
