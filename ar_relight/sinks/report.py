"""A short HTML report of a replay, one self-contained file: the summary table; with truth,
the composite's error (its summary, our frame / the truth / a signed error heat map side by
side for the object and for the shadow ratio, the error over time, the error budget); the
lighting table; plots of frame time, lighting-change latency and pose error.

The lighting table has a row per change of light (an event of
:mod:`ar_relight.pipeline.lighting`): the versions it published (``v3 coarse, v4 full``) and
two latencies from the probe sequence's availability: to the first frame showing any of its
versions (``latency_ms``) and to the first showing the full one (``full_latency_ms``).

Every table cell holds one value: a number, a word, or a dash where it is unknown (None,
NaN or Inf). Relative errors are shown in percent, the unit in the row or column label.
Images are PNG in ``data:`` URLs; the panels are the crops as given, not scaled.
"""

import base64
import html
import io
import math
import numbers

import numpy as np

from ar_relight.core.atomic import write_text
from ar_relight.core.errors import ParameterError
from ar_relight.core.validate import check_array

DASH = "–"
# The heat maps: signed relative error -HEAT_RANGE..+HEAT_RANGE over a diverging map (blue:
# ours darker than the truth, red: brighter; clipped beyond), pixels without an error (NaN:
# off the object or the shadow) neutral grey, which the map itself never shows.
HEAT_RANGE = 0.10
HEAT_MAP = "RdBu_r"
MISSING_RGB = (128, 128, 128)

# (key, label) of the composite's errors: the truth summary's rows and the budget's columns.
ERRORS = (("object_mean_rel", "object mean error (%, + brighter than truth)"),
          ("object_rel_rms", "object rel. RMS error (%)"),
          ("shadow_rel_rms", "shadow rel. RMS error (%)"),
          ("psnr_db", "PSNR (dB)"))


def _figure_png(fig):
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _png(rgb):
    """(h, w, 3) uint8 RGB as base64 PNG."""
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]),
                           [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise ParameterError("truth", f"an image of shape {rgb.shape} could not be encoded")
    return base64.b64encode(buf.tobytes()).decode("ascii")


def _heat_lut():
    """(256, 3) uint8 RGB of the diverging colour map, -HEAT_RANGE at 0, +HEAT_RANGE at 255."""
    import matplotlib

    rgba = matplotlib.colormaps[HEAT_MAP](np.linspace(0.0, 1.0, 256))
    return np.round(rgba[:, :3] * 255).astype(np.uint8)


def heat_rgb(error, limit=HEAT_RANGE):
    """Colour a signed relative error map.

    Parameters
    ----------
    error : (h, w) float, (ours - truth) / truth, NaN where there is none.
    limit : the error at either end of the colour map (beyond: clipped).

    Returns
    -------
    (h, w, 3) uint8 RGB: the diverging map, NaN as ``MISSING_RGB``.
    """
    e = np.asarray(error, np.float32)
    t = np.clip((e / np.float32(limit) + 1) * 0.5, 0.0, 1.0)  # NaN stays NaN; +-Inf clips
    out = _heat_lut()[np.round(np.nan_to_num(t, nan=0.5) * 255).astype(np.intp)]
    out[np.isnan(e)] = MISSING_RGB
    return out


def ratio_rgb(ratio):
    """(h, w) shadow ratio as (h, w, 3) uint8 grey: 0 black, 1 (unshadowed) white, above 1
    (light from the object) white too; NaN as ``MISSING_RGB``."""
    r = np.asarray(ratio, np.float32)
    out = np.repeat(np.round(np.clip(np.nan_to_num(r), 0, 1) * 255).astype(np.uint8)[..., None],
                    3, axis=2)
    out[np.isnan(r)] = MISSING_RGB
    return out


def _real(value, where):
    """A finite float, or None for unknown (None, NaN, Inf); anything else is refused."""
    if value is None:
        return None
    if isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)):
        return float(value) if math.isfinite(value) else None
    raise ParameterError(where, f"expected a number or None, got {type(value).__name__} "
                                f"{str(value)[:60]}")


def _pct(value, where, signed=False):
    v = _real(value, where)
    return DASH if v is None else format(100.0 * v, "+.2f" if signed else ".2f")


def _fraction(value, where):
    """A ratio shown as itself (SSIM, an energy ratio), three decimals."""
    v = _real(value, where)
    return DASH if v is None else f"{v:.3f}"


def _error_cell(key, value, where):
    """One composite error as shown: relative errors in percent, PSNR in dB."""
    if key == "psnr_db":
        v = _real(value, where)
        return DASH if v is None else f"{v:.1f}"
    return _pct(value, where, signed=key == "object_mean_rel")


def _rgb_cell(values, where):
    """A per-channel relative error (three numbers or None) as "+1.20 / -0.40 / +2.10"."""
    if values is None:
        return DASH
    if not isinstance(values, (list, tuple, np.ndarray)) or len(values) != 3:
        raise ParameterError(where, f"expected three numbers (R, G, B) or None, got "
                                    f"{str(values)[:60]}")
    return " / ".join(_pct(v, f"{where}[{k}]", signed=True) for k, v in enumerate(values))


def _cell(value, where):
    """A summary value as text: numbers (4 significant digits), text, yes/no; a dash for
    None, NaN and Inf. A list, dict or array is refused: a cell holds one value."""
    if value is None or isinstance(value, str):
        return DASH if value is None else value
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    v = _real(value, where)
    if v is None:
        return DASH
    return f"{v:.0f}" if abs(v) >= 1e4 else f"{v:.4g}"


def _rows_html(rows):
    return "\n".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r)
                     + "</tr>" for r in rows)


def _mark_lighting(ax, lighting):
    for ev in lighting:
        if ev.get("first_frame") is not None:
            ax.axvline(ev["first_frame"], color="k", ls="--", lw=0.8)
        if ev.get("full_first_frame") not in (None, ev.get("first_frame")):
            ax.axvline(ev["full_first_frame"], color="k", ls=":", lw=0.8)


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
    _mark_lighting(ax, lighting)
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

    scaled = [r for r in rows if r.get("camera_scale_r") is not None]
    if scaled:
        fig = Figure(figsize=(9, 2.8))
        ax = fig.add_subplot()
        f = np.array([r["frame"] for r in scaled])
        for c, colour in zip("rgb", ("tab:red", "tab:green", "tab:blue"), strict=True):
            v = np.array([r[f"camera_scale_{c}"] for r in scaled], float)
            s = np.array([r.get(f"camera_scale_sigma_{c}") or np.nan for r in scaled], float)
            ax.plot(f, v, "-", color=colour, lw=1.2, label=c.upper())
            ax.fill_between(f, v * (1 - 2 * s), v * (1 + 2 * s), color=colour, alpha=0.2,
                            lw=0)
        _mark_lighting(ax, lighting)
        ax.set_xlabel("frame")
        ax.set_ylabel("AR / probe")
        ax.set_title("Camera scale composited with, per channel (band: ±2 sigma)")
        ax.legend(fontsize=8, ncol=3)
        out.append(("Camera scale", _figure_png(fig)))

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


def _error_plot(frames, lighting):
    """The composite's error per truth frame against frame number, lighting changes marked."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    x = [f["frame"] for f in frames]

    def series(key, scale):
        v = [_real(f.get(key), f"truth['frames'][{i}]['{key}']") for i, f in enumerate(frames)]
        return np.array([np.nan if a is None else a * scale for a in v])

    fig = Figure(figsize=(9, 4.2))
    top, bottom = fig.subplots(2, 1, sharex=True)
    for key, label in ERRORS[:3]:
        top.plot(x, series(key, 100.0), ".-", label=label.split(" (")[0])
    top.axhline(0.0, color="0.6", lw=0.6)
    top.set_ylabel("%")
    top.legend(fontsize=7, ncol=3)
    top.set_title("Composite error against truth per truth frame (dashed: first frame with "
                  "new lighting; dotted: with its full version)")
    bottom.plot(x, series("psnr_db", 1.0), "k.-")
    bottom.set_ylabel("PSNR (dB)")
    bottom.set_xlabel("frame")
    for ax in (top, bottom):
        _mark_lighting(ax, lighting)
    return _figure_png(fig)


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
        or DASH


def _ms(value):
    return DASH if value is None else f"{value:.0f} ms"


def _frame(value):
    return DASH if value is None else f"frame {value}"


def _lighting_table(lighting):
    """One row per lighting event: what it published and when it was shown."""
    head = ("sequence", "method", "reason", "versions", "first shown", "latency (first)",
            "full shown", "latency (full)", "outcome")
    rows = []
    for ev in lighting:
        outcome = next((f"{k}: {ev[k]}" for k in ("failed", "superseded", "skipped")
                        if ev.get(k)), "built" if ev.get("full_version") else DASH)
        rows.append((ev.get("sequence", ""), ev.get("method", ""), ev.get("reason", ""),
                     _versions(ev), _frame(ev.get("first_frame")), _ms(ev.get("latency_ms")),
                     _frame(ev.get("full_first_frame")), _ms(ev.get("full_latency_ms")),
                     outcome))
    if not rows:
        return ""
    heads = "".join(f"<th>{h}</th>" for h in head)
    return (f'<h2>Lighting</h2>\n<table class="lighting"><tr>{heads}</tr>\n{_rows_html(rows)}'
            f"</table>\n<p>Latencies are from the probe sequence's availability to the first "
            f"composited frame showing any version of it (first) and its full version "
            f"(full).</p>")


def _colour_bar():
    """The heat maps' scale: a CSS gradient over the colour map with its ends labelled."""
    lut = _heat_lut()
    stops = ", ".join(f"rgb({r},{g},{b}) {100 * i / 10:.0f}%"
                      for i, (r, g, b) in enumerate(lut[np.linspace(0, 255, 11).astype(int)]))
    grey = "rgb({},{},{})".format(*MISSING_RGB)
    lim = f"{100 * HEAT_RANGE:.0f} %"
    return (f'<div class="bar"><span>−{lim}</span><span class="grad" style="background:'
            f'linear-gradient(to right, {stops})"></span><span>+{lim}</span>'
            f'<span class="grad" style="width:1.5em;background:{grey}"></span>'
            f"<span>no error (off the object / the shadow)</span></div>\n"
            f"<p>Error = (ours − truth) / truth of linear luminance, per pixel: red brighter "
            f"than the truth, blue darker, clipped at ±{lim}. Shadow ratio: 0 black, 1 "
            f"(unshadowed) white.</p>")


def _image(rgb, alt):
    a = html.escape(alt)
    return (f'<figure><img alt="{a}" src="data:image/png;base64,{_png(rgb)}">'
            f"<figcaption>{a.split(': ', 1)[-1]}</figcaption></figure>")


def _panel(p, where, times):
    """One truth frame: ours / truth / object error, then the shadow ratio likewise."""
    i = p["frame"]
    ours = check_array(f"{where}['ours']", p["ours"], (None, None, 3), np.uint8)
    h, w = ours.shape[:2]
    truth = check_array(f"{where}['truth']", p["truth"], (h, w, 3), np.uint8)
    err = check_array(f"{where}['object_error']", p["object_error"], (h, w))
    cells = [_image(ours, f"frame {i}: ours"), _image(truth, f"frame {i}: truth"),
             _image(heat_rgb(err), f"frame {i}: object error")]
    if p.get("shadow_ours") is not None:
        so = check_array(f"{where}['shadow_ours']", p["shadow_ours"], (None, None))
        st = check_array(f"{where}['shadow_truth']", p["shadow_truth"], so.shape)
        se = check_array(f"{where}['shadow_error']", p["shadow_error"], so.shape)
        cells += [_image(ratio_rgb(so), f"frame {i}: shadow ratio, ours"),
                  _image(ratio_rgb(st), f"frame {i}: shadow ratio, truth"),
                  _image(heat_rgb(se), f"frame {i}: shadow ratio error")]
    t = times.get(i)
    when = "" if _real(t, f"{where}['timestamp_s']") is None else f" (t = {t:.2f} s)"
    return f'<h3>Frame {i}{when}</h3>\n<div class="panels">{"".join(cells)}</div>'


def _truth_section(truth, lighting):
    """The composite against truth: its summary, the panels, the error over time, the budget."""
    if truth is None:
        return ('<p class="no-truth">No truth: the recording has none (or it was not '
                "compared), so no composite error is shown.</p>")
    s = truth.get("summary") or {}
    rows = [("truth frames compared", _cell(s.get("frames"), "truth['summary']['frames']"))]
    rows += [(label, _error_cell(k, s.get(k), f"truth['summary']['{k}']"))
             for k, label in ERRORS]
    rows.insert(2, ("object mean error per channel, R / G / B (%)",
                    _rgb_cell(s.get("object_mean_rel_rgb"),
                              "truth['summary']['object_mean_rel_rgb']")))
    rows += [(label, _fraction(s.get(k), f"truth['summary']['{k}']"))
             for k, label in (("interior_ssim", "detail kept: SSIM over the interior"),
                              ("interior_gradient_energy",
                               "detail kept: gradient energy / the truth's, interior"))
             if s.get(k) is not None]
    rows += [(f"truth noise, {n} (%, rel. per pixel)",
              _pct(s.get(f"truth_noise_{n}"), f"truth['summary']['truth_noise_{n}']"))
             for n in ("object", "shadow")]
    parts = ["<h2>Composite against truth</h2>",
             f'<table class="truth">{_summary_html(rows)}</table>',
             "<p>Errors over every covered pixel of every scored truth frame at once. "
             "The truth is path traced: its own per-pixel noise (last rows) is the floor "
             "of a per-pixel RMS error; the mean error is what the relighting gets right or "
             "wrong.</p>"]
    frames = truth.get("frames") or []
    times = {f["frame"]: f.get("timestamp_s") for f in frames}
    panels = truth.get("panels") or []
    if panels:
        parts += ["<h2>Ours, truth, error</h2>", _colour_bar()]
        parts += [_panel(p, f"truth['panels'][{k}]", times) for k, p in enumerate(panels)]
    if frames:
        parts += ['<h2>Error over time</h2><img alt="Error over time" '
                  f'src="data:image/png;base64,{_error_plot(frames, lighting)}">']
    parts.append(_budget_html(truth.get("budget")))
    return "\n".join(parts)


def _budget_html(budget):
    """The error budget: per row the errors with the named parts swapped for the truth."""
    if not budget:
        return "<h2>Error budget</h2>\n<p>No error budget was computed.</p>"
    head = "<th>swapped for the truth</th>" + "".join(f"<th>{html.escape(lab)}</th>"
                                                      for _, lab in ERRORS)
    rows = [(b.get("swap", ""), *(_error_cell(k, b.get(k), f"truth['budget'][{j}]['{k}']")
                                  for k, _ in ERRORS)) for j, b in enumerate(budget)]
    return (f'<h2>Error budget</h2>\n<table class="budget"><tr>{head}</tr>\n'
            f"{_rows_html(rows)}</table>\n<p>Each row replaces what it names by the truth; "
            f"its drop in error from the first row is what that part costs.</p>")


def _summary_html(pairs):
    return "\n".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(v)}</td></tr>"
                     for k, v in pairs)


def write_report(path, title, summary, rows, stages, lighting, pose_errors=None, truth=None):
    """Write the report.

    Parameters
    ----------
    summary : list of (label, value) pairs, shown as a table; the label carries the unit, the
        value is one number, text or bool (None, NaN, Inf: a dash). A list, dict or array is
        refused (``ParameterError``).
    rows : per-frame dicts (as for ``frames.csv``); stages : timing keys to plot.
    lighting : list of lighting events (:mod:`ar_relight.pipeline.lighting`: sequence,
        method, versions, timings_ms, first_frame, latency_ms, full_first_frame,
        full_latency_ms, skipped / superseded / failed), shown as a table and plotted.
    pose_errors : dict of arrays frame, rotation_deg, translation_m, or None.
    truth : the composite against truth, or None (the report says there is none). A dict:
        ``summary`` {frames, object_mean_rel, object_mean_rel_rgb (R, G, B or None),
        object_rel_rms, shadow_rel_rms, psnr_db, truth_noise_object, truth_noise_shadow}
        over every scored pixel at once; ``frames`` [{frame, timestamp_s, object_mean_rel,
        object_rel_rms, shadow_rel_rms, psnr_db}] (the error over time);
        ``panels`` [{frame, ours, truth: (h, w, 3) uint8 RGB crops, object_error: (h, w)
        float signed relative error, NaN off the object, shadow_ours, shadow_truth: (h', w')
        float shadow ratios, shadow_error: (h', w') float, NaN off the shadow (the three
        shadow keys may be None: no shadow row)}]; ``budget`` [{swap, object_mean_rel,
        object_rel_rms, shadow_rel_rms, psnr_db}] or None. Relative errors as fractions
        (0.02 is 2 %); any number may be None.
    """
    cells = [(k, _cell(v, f"summary[{k!r}]")) for k, v in summary]
    truth_html = _truth_section(truth, lighting)
    plots = _plots(rows, stages, lighting, pose_errors)
    figs = "\n".join(f'<h2>{html.escape(t)}</h2><img alt="{html.escape(t)}" '
                     f'src="data:image/png;base64,{png}">' for t, png in plots)
    doc = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:system-ui,sans-serif;max-width:60em;margin:2em auto;color:#222}}
table{{border-collapse:collapse}}th,td{{text-align:left;padding:.2em .8em;
border-bottom:1px solid #ddd}}th{{font-weight:600}}img{{max-width:100%}}
.budget td+td,.truth td{{text-align:right;font-variant-numeric:tabular-nums}}
.panels{{display:grid;grid-template-columns:repeat(3,1fr);gap:.4em}}
.panels figure{{margin:0}}.panels img{{width:100%;image-rendering:pixelated}}
figcaption{{font-size:.85em;color:#555}}.bar{{display:flex;align-items:center;gap:.5em;
font-size:.85em}}.grad{{display:inline-block;width:16em;height:1em}}</style></head>
<body><h1>{html.escape(title)}</h1>
<table class="summary">{_summary_html(cells)}</table>
{truth_html}
{_lighting_table(lighting)}
{figs}
</body></html>
"""
    write_text(path, doc)
