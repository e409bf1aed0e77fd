"""The composite's error against a recording's truth frames (read by ``evaluate.frames``; their
format is ``core.truth``, in ``core`` because the stand-in world writes it), its maps for the
report, and its medians over frames.

Convention
----------
Errors are measured in linear radiance through the AR camera's *true* response (the truth's
``response_ar.csv``): it is the meter that turns any 8-bit composite into what the camera saw,
so a wrong recovered response shows as error instead of cancelling.

- **Object pixels**: the truth's coverage > 0. Truth: the path-traced radiance with the object
  present (``radiance``). Ours: our composite's levels through the true response, divided by
  the camera's true linear signal per unit radiance on that frame (its actual exposure, gain
  and white balance: ``TruthFrame.meter``; an older truth: the manifest's exposure).
- **Shadow pixels**: coverage 0 and the truth's luminance ratio (with / without the object)
  below ``core.truth.SHADOW_PIXEL_RATIO``. Truth: the recorded frame's radiance times the
  truth's per-channel ratio — the camera's own noise and coding are then the same in truth and ours,
  and what is left is the shadow's error.
- **Interior pixels**: the object's fully covered pixels (its rim, where a pixel of
  registration moves a steep edge, left out), reported beside the object's.
- ``mean_rel``: mean luminance of ours over that of the truth, minus 1. ``rel_rms``: RMS of
  the luminance difference over the truth's RMS luminance.
- **PSNR** over object + shadow pixels, all three channels, in 8-bit levels: the truth
  radiance encoded by the true response without noise or rounding, against our levels;
  ``10 log10(255² / MSE)``.
- **Detail** over the interior pixels (:mod:`ar_relight.evaluate.detail`): SSIM of the
  luminance and the gradient energy against the truth's; pooled by pixel.
- **Pooled** (:func:`pooled`, the headline): the same figures over every pixel of every
  scored frame at once (sums carried in each row's ``sums``), so no frame or pixel is
  outvoted; :func:`summarise` gives the medians over frames beside them.
"""

import math

import numpy as np

from ar_relight.core.equirect import REC709_LUMINANCE
from ar_relight.core.truth import SHADOW_PIXEL_RATIO
from ar_relight.evaluate.detail import gradient_energy, ssim
from ar_relight.evaluate.frames import crop
from ar_relight.render.radiometry import CameraRadiometry

_Y = np.asarray(REC709_LUMINANCE, np.float32)


def _encode(table, x):
    """Continuous levels (..., 3) float of linear signal x through an inverse table."""
    out = np.empty(x.shape, np.float64)
    z = np.arange(256, dtype=np.float64)
    for c in range(3):
        out[..., c] = np.interp(x[..., c], table[:, c], z)
    return out


def _radiance(table, levels, meter):
    """(..., 3) float32 true radiance of uint8 ``levels`` through the true inverse response
    ``table`` (256, 3), divided by ``meter`` (3,) (:meth:`TruthFrame.meter`)."""
    out = np.empty(levels.shape, np.float32)
    for c in range(3):
        out[..., c] = table[:, c][levels[..., c]] / meter[c]
    return out


def _ratio(num, den):
    return float(num) / float(den) if den > 0 else None


def frame_errors(tf, ours8, frame8, exposure_s, table, truth="full"):
    """Errors of one composite crop against a truth frame.

    Parameters
    ----------
    tf : TruthFrame. ours8, frame8 : (h, w, 3) uint8 crops of our composite and of the
        recorded frame. exposure_s : the frame's exposure. table : (256, 3) true inverse
        response. truth : "full", "direct" (direct-light-only renders) or "no_table" (the
        object alone; no shadow).

    Returns a dict: object/shadow pixel counts, ``*_mean_rel``, ``*_rel_rms``, per-channel
    ``object_mean_rel_rgb``, ``psnr_db`` and the bare frame's shadow RMS (None: no pixels).
    """
    key = {"full": "radiance", "direct": "radiance_direct", "no_table": "radiance_no_table"}[truth]
    t = tf.meter(exposure_s)
    table = CameraRadiometry(table).table
    ours, bare = _radiance(table, ours8, t), _radiance(table, frame8, t)
    # Without a table the truth's partly covered pixels mix the object with the room behind
    # it, not with the frame: only fully covered pixels compare.
    obj = tf.cover > 0 if truth != "no_table" else tf.cover >= 1.0 - 1e-3
    ratio = tf.ratio(direct=truth == "direct") if truth != "no_table" else None
    if key not in tf.radiance:
        return {"frame": tf.frame, "object_px": int(obj.sum()), "truth": truth}
    target = np.array(tf.radiance[key], np.float32)
    shadow = np.zeros_like(obj)
    if ratio is not None:
        shadow = ~obj & (ratio @ _Y < SHADOW_PIXEL_RATIO)
        target = np.where(shadow[..., None], bare * ratio, target)
    row = {"frame": tf.frame, "truth": truth, "sums": {}}
    # The object's fully covered pixels apart: its rim mixes it with the table, where a
    # pixel of registration (the pose's 1-2 mm at 0.5 m) moves a steep edge.
    interior = tf.cover >= 1.0 - 1e-3
    for name, m in (("object", obj), ("interior", interior), ("shadow", shadow)):
        row[f"{name}_px"] = int(m.sum())
        if not m.any():
            row[f"{name}_mean_rel"] = row[f"{name}_rel_rms"] = None
            continue
        yo, yt = ours[m] @ _Y, target[m] @ _Y
        rms_t = float(np.sqrt(np.mean(yt.astype(np.float64) ** 2)))
        yo64, yt64 = yo.astype(np.float64), yt.astype(np.float64)
        row["sums"][name] = {"n": int(m.sum()), "ours": float(yo64.sum()),
                             "truth": float(yt64.sum()),
                             "sq_diff": float(np.sum((yo64 - yt64) ** 2)),
                             "sq_truth": float(np.sum(yt64 ** 2)),
                             "ours_rgb": ours[m].sum(axis=0, dtype=np.float64).tolist(),
                             "truth_rgb": target[m].sum(axis=0, dtype=np.float64).tolist()}
        row[f"{name}_rel_rms"] = _ratio(np.sqrt(np.mean((yo - yt).astype(np.float64) ** 2)),
                                        rms_t)
        mr = _ratio(yo.mean(dtype=np.float64), yt.mean(dtype=np.float64))
        row[f"{name}_mean_rel"] = None if mr is None else mr - 1.0
        if name == "interior":  # the detail kept (evaluate.detail)
            lo, lt = ours @ _Y, target @ _Y
            row["interior_ssim"], s_sum, s_n = ssim(lo, lt, m)
            row["interior_gradient_energy"], e_o, e_t = gradient_energy(lo, lt, m)
            row["sums"]["detail"] = {"ssim_sum": s_sum, "ssim_n": s_n, "energy_ours": e_o,
                                     "energy_truth": e_t}
        if name == "object":
            mt = target[m].mean(axis=0, dtype=np.float64)
            row["object_mean_rel_rgb"] = [None if v <= 0 else float(o / v - 1.0)
                                          for o, v in zip(ours[m].mean(axis=0), mt, strict=True)]
        else:
            yb = bare[m] @ _Y
            row["shadow_bare_rel_rms"] = _ratio(np.sqrt(np.mean((yb - yt).astype(np.float64)
                                                                ** 2)), rms_t)
    both = obj | shadow
    if both.any():
        ref = _encode(table, target[both] * t)
        sq = (ours8[both].astype(np.float64) - ref) ** 2
        mse = float(np.mean(sq))
        row["psnr_db"] = 10 * math.log10(255.0 ** 2 / mse) if mse > 0 else None
        row["sums"]["psnr"] = {"n": int(sq.size), "sq_diff": float(sq.sum())}
    else:
        row["psnr_db"] = None
    return row


def truth_levels(tf, frame8, exposure_s, table):
    """(h, w, 3) uint8: what the errors compare against, as the camera would show it without
    noise — the truth's radiance on the object, the recorded frame times the truth's ratio
    elsewhere — through the true response (for the report)."""
    t = tf.meter(exposure_s)
    bare = _radiance(CameraRadiometry(table).table, frame8, t)
    target = bare if tf.ratio() is None else bare * tf.ratio()
    if "radiance" in tf.radiance:
        target = np.where((tf.cover > 0)[..., None], tf.radiance["radiance"], target)
    return np.clip(np.rint(_encode(table, target * t)), 0, 255).astype(np.uint8)


def error_maps(tf, ours8, frame8, exposure_s, table):
    """Signed relative error maps of one frame for the report: object (h, w) and shadow ratio
    ours / truth (h, w), NaN off their pixels."""
    table, t = CameraRadiometry(table).table, tf.meter(exposure_s)
    ours = _radiance(table, ours8, t) @ _Y
    bare = _radiance(table, frame8, t) @ _Y
    obj = tf.cover > 0
    ratio = tf.ratio()
    out = {"object_error": np.full(obj.shape, np.nan, np.float32),
           "shadow_ours": np.full(obj.shape, np.nan, np.float32),
           "shadow_truth": np.full(obj.shape, np.nan, np.float32),
           "shadow_error": np.full(obj.shape, np.nan, np.float32)}
    if "radiance" in tf.radiance:
        yt = tf.radiance["radiance"] @ _Y
        with np.errstate(divide="ignore", invalid="ignore"):
            out["object_error"][obj] = (ours[obj] / yt[obj] - 1.0)
    if ratio is not None:
        ry = ratio @ _Y
        shadow = ~obj & (ry < SHADOW_PIXEL_RATIO)
        with np.errstate(divide="ignore", invalid="ignore"):
            ro = np.where(bare > 0, ours / bare, 1.0)
        out["shadow_ours"][~obj] = ro[~obj]
        out["shadow_truth"][~obj] = ry[~obj]
        out["shadow_error"][shadow] = ro[shadow] / ry[shadow] - 1.0
    return out


SUMMARY_KEYS = ("object_mean_rel", "object_rel_rms", "interior_mean_rel", "interior_rel_rms",
                "shadow_mean_rel", "shadow_rel_rms", "shadow_bare_rel_rms", "psnr_db",
                "interior_ssim", "interior_gradient_energy")


def summarise(rows):
    """Medians over frames of each error (None where no frame has it), and the frames."""
    out = {"frames": len(rows)}
    for key in SUMMARY_KEYS:
        vals = [r[key] for r in rows if r.get(key) is not None and math.isfinite(r[key])]
        out[key] = float(np.median(vals)) if vals else None
    return out


def pooled(rows):
    """The figures of :data:`SUMMARY_KEYS` (and ``object_mean_rel_rgb``) over every pixel of
    every row at once, from their ``sums``; None where no row has the pixels."""
    out = {"frames": len(rows)}
    for name in ("object", "interior", "shadow"):
        parts = [r["sums"][name] for r in rows if name in r.get("sums", {})]
        n = sum(p["n"] for p in parts)
        if not n:
            out[f"{name}_mean_rel"] = out[f"{name}_rel_rms"] = None
            continue
        o, t = sum(p["ours"] for p in parts), sum(p["truth"] for p in parts)
        out[f"{name}_mean_rel"] = o / t - 1.0 if t > 0 else None
        sq_t = sum(p["sq_truth"] for p in parts)
        out[f"{name}_rel_rms"] = (math.sqrt(sum(p["sq_diff"] for p in parts) / sq_t)
                                  if sq_t > 0 else None)
        out[f"{name}_px"] = n
        if name == "object":
            o3 = np.sum([p["ours_rgb"] for p in parts], axis=0)
            t3 = np.sum([p["truth_rgb"] for p in parts], axis=0)
            out["object_mean_rel_rgb"] = [float(a / b - 1.0) if b > 0 else None
                                          for a, b in zip(o3, t3, strict=True)]
    parts = [r["sums"]["psnr"] for r in rows if "psnr" in r.get("sums", {})]
    n = sum(p["n"] for p in parts)
    sq = sum(p["sq_diff"] for p in parts)
    out["psnr_db"] = 10 * math.log10(255.0 ** 2 * n / sq) if n and sq > 0 else None
    parts = [r["sums"]["detail"] for r in rows if "detail" in r.get("sums", {})]
    n = sum(p["ssim_n"] for p in parts)
    out["interior_ssim"] = sum(p["ssim_sum"] for p in parts) / n if n else None
    et = sum(p["energy_truth"] for p in parts)
    out["interior_gradient_energy"] = (sum(p["energy_ours"] for p in parts) / et
                                       if et > 0 else None)
    return out


def composite_rows(tframes, composites, frames_rgb, recording, table, truth="full"):
    """:func:`frame_errors` of every truth frame with a composite, in frame order.

    ``tframes``: the :class:`~ar_relight.evaluate.frames.TruthFrame` list; ``composites`` and
    ``frames_rgb``: {frame: (H, W, 3) uint8} full AR frames, ours and the recorded ones;
    ``table``: (256, 3) float32 true inverse response; ``truth`` as in :func:`frame_errors`.
    Each row also has the frame's ``timestamp_s``.
    """
    exposure = {f.index: f.exposure_s for f in recording.ar_frames}
    rows = []
    for tf in tframes:
        if tf.frame not in composites or tf.frame not in frames_rgb:
            continue
        row = frame_errors(tf, crop(composites[tf.frame], tf.crop),
                           crop(frames_rgb[tf.frame], tf.crop), exposure[tf.frame], table, truth)
        row["timestamp_s"] = recording.ar_frames[tf.frame].timestamp_s
        rows.append(row)
    return rows


def truth_noise(frames):
    """Median per-pixel truth noise over the frames: object and shadow (None if unknown)."""
    out = {}
    for key in ("object_rel", "shadow_rel"):
        vals = [f.noise.get(key) for f in frames if f.noise.get(key) is not None]
        out[key] = float(np.median(vals)) if vals else None
    return out

