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
  the frame's exposure.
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
"""

import math

import numpy as np

from ar_relight.core.equirect import REC709_LUMINANCE
from ar_relight.core.truth import SHADOW_PIXEL_RATIO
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
    t = np.float32(exposure_s)
    meter = CameraRadiometry(table)
    ours, bare = meter.to_radiance(ours8, exposure_s), meter.to_radiance(frame8, exposure_s)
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
    row = {"frame": tf.frame, "truth": truth}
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
        row[f"{name}_rel_rms"] = _ratio(np.sqrt(np.mean((yo - yt).astype(np.float64) ** 2)),
                                        rms_t)
        mr = _ratio(yo.mean(dtype=np.float64), yt.mean(dtype=np.float64))
        row[f"{name}_mean_rel"] = None if mr is None else mr - 1.0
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
        mse = float(np.mean((ours8[both].astype(np.float64) - ref) ** 2))
        row["psnr_db"] = 10 * math.log10(255.0 ** 2 / mse) if mse > 0 else None
    else:
        row["psnr_db"] = None
    return row


def truth_levels(tf, frame8, exposure_s, table):
    """(h, w, 3) uint8: what the errors compare against, as the camera would show it without
    noise — the truth's radiance on the object, the recorded frame times the truth's ratio
    elsewhere — through the true response (for the report)."""
    t = np.float32(exposure_s)
    bare = CameraRadiometry(table).to_radiance(frame8, exposure_s)
    target = bare if tf.ratio() is None else bare * tf.ratio()
    if "radiance" in tf.radiance:
        target = np.where((tf.cover > 0)[..., None], tf.radiance["radiance"], target)
    return np.clip(np.rint(_encode(table, target * t)), 0, 255).astype(np.uint8)


def error_maps(tf, ours8, frame8, exposure_s, table):
    """Signed relative error maps of one frame for the report: object (h, w) and shadow ratio
    ours / truth (h, w), NaN off their pixels."""
    meter = CameraRadiometry(table)
    ours = meter.to_radiance(ours8, exposure_s) @ _Y
    bare = meter.to_radiance(frame8, exposure_s) @ _Y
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
                "shadow_mean_rel", "shadow_rel_rms", "shadow_bare_rel_rms", "psnr_db")


def summarise(rows):
    """Medians over frames of each error (None where no frame has it), and the frames."""
    out = {"frames": len(rows)}
    for key in SUMMARY_KEYS:
        vals = [r[key] for r in rows if r.get(key) is not None and math.isfinite(r[key])]
        out[key] = float(np.median(vals)) if vals else None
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

