"""A recording's truth composites, read and checked, and the composite's error against them.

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

import json
import math
from dataclasses import dataclass

import numpy as np

from ar_relight.core.equirect import REC709_LUMINANCE
from ar_relight.core.errors import InputError
from ar_relight.core.imageio import read_exr, read_image8
from ar_relight.core.truth import SHADOW_PIXEL_RATIO, TRUTH_FILES
from ar_relight.render.radiometry import CameraRadiometry

RADIANCE_KEYS = tuple(TRUTH_FILES)
_Y = np.asarray(REC709_LUMINANCE, np.float32)


def read_truth(recording):
    """truth.json of a recording, or None when it has none."""
    if recording.truth is None or not (recording.truth / "truth.json").is_file():
        return None
    path = recording.truth / "truth.json"
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise InputError(path, f"not valid JSON: {e}") from None


@dataclass
class TruthFrame:
    """One truth frame, cropped to ``crop`` (x, y, w, h) of the AR frame.

    cover : (h, w) float32 in [0, 1], the object's pixel coverage.
    composite : (bh, bw, 3) uint8, what the camera would have delivered (sensor noise
        included) over ``box`` (x, y, w, h), the object's box within the crop.
    radiance : {key of RADIANCE_KEYS: (h, w, 3) float32}, radiance before the sensor (on the
        object's pixels) and shadow ratios (off them); keys the recording lacks are absent (an
        older truth has none).
    """

    frame: int
    crop: tuple
    cover: np.ndarray
    composite: np.ndarray
    radiance: dict
    noise: dict
    state: int | None
    box: tuple = None

    def ratio(self, direct=False):
        """(h, w, 3) float32 per-channel truth shadow ratio, or None without it (the truth
        keeps no direct-light ratio: a direct-light comparison has no shadow)."""
        return None if direct else self.radiance.get("ratio")


def _image(path, shape, dtype_name):
    if not path.is_file():
        raise InputError(path, "missing: the truth folder does not hold what truth.json lists")
    img = read_image8(path) if dtype_name == "png" else read_exr(path)
    if img.shape[:2] != shape:
        raise InputError(path, f"is {img.shape[1]}x{img.shape[0]}, not the {shape[1]}x"
                               f"{shape[0]} its crop says")
    return img


def load_truth_frames(recording, truth=None, size=None):
    """Every truth frame of a recording, read and checked against it.

    ``size`` (w, h): the AR video's frame size, which every crop must lie in.

    Raises
    ------
    InputError
        Naming truth.json or the file: a frame number the recording does not have, a crop
        outside the frame, a render whose size is not its crop's, a missing file.
    """
    truth = read_truth(recording) if truth is None else truth
    if truth is None:
        return []
    meta = recording.truth / "truth.json"
    n = len(recording.ar_frames)
    out = []
    for c in truth.get("composites", []):
        i = c.get("frame")
        if not isinstance(i, int) or not 0 <= i < n:
            raise InputError(meta, f"composite frame {i!r}: the recording has frames 0..{n - 1}")
        x, y, w, h = (int(v) for v in c["crop_xywh"])
        if size is not None and (x < 0 or y < 0 or w < 1 or h < 1 or x + w > size[0]
                                 or y + h > size[1]):
            raise InputError(meta, f"frame {i}: crop {[x, y, w, h]} lies outside the "
                                   f"{size[0]}x{size[1]} frames")
        cover = read_image8(recording.truth / c["object_coverage"])
        cover = cover[..., 0] if cover.ndim == 3 else cover
        if size is not None and cover.shape != (size[1], size[0]):
            raise InputError(recording.truth / c["object_coverage"],
                             f"is {cover.shape[1]}x{cover.shape[0]}, not the video's "
                             f"{size[0]}x{size[1]}")
        cover = cover[y:y + h, x:x + w].astype(np.float32) / 255.0
        bx, by, bw, bh = (int(v) for v in c.get("object_box_xywh", (0, 0, w, h)))
        if bx < 0 or by < 0 or bw < 1 or bh < 1 or bx + bw > w or by + bh > h:
            raise InputError(meta, f"frame {i}: object box {[bx, by, bw, bh]} lies outside "
                                   f"its {w}x{h} crop")
        comp = _image(recording.truth / c["file"], (bh, bw), "png")
        radiance = {k: _image(recording.truth / c[k], (h, w), "exr")
                    for k in RADIANCE_KEYS if k in c}
        out.append(TruthFrame(i, (x, y, w, h), cover, comp, radiance, c.get("noise", {}),
                              c.get("state"), (bx, by, bw, bh)))
    return out


def true_response_table(recording):
    """(256, 3) float32 inverse response of the AR camera from the truth, or None."""
    path = recording.truth / "response_ar.csv" if recording.truth is not None else None
    if path is None or not path.is_file():
        return None
    table = np.loadtxt(path, delimiter=",", skiprows=1, dtype=np.float64)
    if table.shape != (256, 4):
        raise InputError(path, f"expected 256 rows of z,r,g,b, got shape {table.shape}")
    return table[:, 1:].astype(np.float32)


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


def truth_noise(frames):
    """Median per-pixel truth noise over the frames: object and shadow (None if unknown)."""
    out = {}
    for key in ("object_rel", "shadow_rel"):
        vals = [f.noise.get(key) for f in frames if f.noise.get(key) is not None]
        out[key] = float(np.median(vals)) if vals else None
    return out


def crop(img, c):
    x, y, w, h = c
    return np.ascontiguousarray(img[y:y + h, x:x + w])
