"""Truth composites: what the AR camera would have seen with the object really on the table.

For each truth frame the world renders, over a crop holding the object and its shadow, the
scene with and without the object, at a noise level the composite's error can be measured
against, and keeps the linear radiance before the sensor (float16 EXR) besides the 8-bit
image the camera would have delivered. Two more renders of the object's pixels let
``bench composite`` split the error into its causes: direct light only (Mitsuba's
``max_depth`` 2) and the object alone without table or board.

Noise is measured, not assumed: the full renders are ``truth_renders`` independent renders
(their own sampler seeds) of ``truth_spp`` samples each, averaged; the spread between them
gives each pixel's standard error of the mean, reported per frame relative to the signal's
RMS over the object's pixels and to the shadow ratio over the shadow's pixels. Object-present
and object-absent renders share each seed, so paths that never meet the object are the same
in both and the shadow ratio is exact (1) where the object changes nothing.
"""

import cv2
import numpy as np

from ar_relight.core.equirect import REC709_LUMINANCE
from ar_relight.core.imageio import write_exr, write_image8
from ar_relight.core.truth import SHADOW_PIXEL_RATIO, STORED_RATIO, TRUTH_FILES

# The crop holds where a cheap pre-pass's ratio, box-filtered over this many pixels (its
# single-sample noise averaged away), is below CROP_RATIO; plus CROP_MARGIN_PX on each side.
CROP_FILTER_PX = 15
CROP_RATIO = 0.98
CROP_MARGIN_PX = 12
PREPASS_SPP = 4



def _luminance(rgb):
    return rgb @ np.asarray(REC709_LUMINANCE, np.float32)


def truth_crop(renderer, pose, camera, seed, margin=CROP_MARGIN_PX):
    """(x, y, w, h) output pixels holding the object and its shadow, and the object's
    full-frame coverage (H, W) float32 in [0, 1], from a cheap pre-pass."""
    cover = renderer.render(pose, camera, seed, coverage_only=True)
    rad = renderer.render(pose, camera, seed, spp=PREPASS_SPP)
    rad_o = renderer.render(pose, camera, seed, with_object=True, spp=PREPASS_SPP)
    k = CROP_FILTER_PX
    y, y_o = (cv2.blur(_luminance(a), (k, k)) for a in (rad, rad_o))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(y > 0, y_o / y, 1.0)
    ys, xs = np.nonzero((cover > 0) | (ratio < CROP_RATIO))
    h, w = cover.shape
    x0, y0 = max(int(xs.min()) - margin, 0), max(int(ys.min()) - margin, 0)
    x1, y1 = min(int(xs.max()) + margin + 1, w), min(int(ys.max()) + margin + 1, h)
    return (x0, y0, x1 - x0, y1 - y0), cover


def _paste(shape, part, box):
    """``part`` (h, w, 3) into zeros of ``shape`` at ``box`` (x, y, w, h) of the crop."""
    out = np.zeros(shape, np.float32)
    x, y, w, h = box
    out[y:y + h, x:x + w] = part
    return out


def object_box(cover, crop, margin=2):
    """(x, y, w, h) of the object's pixels (coverage > 0) plus ``margin``, within ``crop``
    and relative to it."""
    x0, y0, w, h = crop
    ys, xs = np.nonzero(cover[y0:y0 + h, x0:x0 + w] > 0)
    if not len(xs):
        return 0, 0, 1, 1
    a, b = max(int(xs.min()) - margin, 0), max(int(ys.min()) - margin, 0)
    c, d = min(int(xs.max()) + margin + 1, w), min(int(ys.max()) + margin + 1, h)
    return a, b, c - a, d - b


def render_truth(renderer, pose, camera, seeds, crop, cover, config):
    """The truth renders of one frame.

    The object's own pixels (a box around them) get ``truth_renders`` renders of
    ``truth_spp`` samples; the whole crop, where the shadow is, ``truth_shadow_renders``
    object-present / object-absent pairs of ``truth_shadow_spp`` (each pair sharing its seed,
    so the ratio is exact where the object changes nothing); the budget's renders of the
    object box (direct light only, the object without table) ``budget_spp``.

    Parameters
    ----------
    renderer : world.mitsuba_render.TabletopRenderer with the object set.
    pose : (4, 4) T_cam_world. camera : world.config.CameraSpec.
    seeds : sequence of at least ``max(truth_renders, truth_shadow_renders)`` sampler seeds.
    crop : (x, y, w, h) output pixels. cover : (H, W) full-frame coverage.

    Returns
    -------
    dict of (h, w, 3) float32 over the crop: ``radiance`` (the object box; 0 elsewhere),
    ``radiance_absent_pairs`` / ``radiance_present_pairs`` (n, h, w, 3) the shadow pairs,
    ``radiance_direct`` (direct light only) and ``radiance_no_table`` (the object box),
    and ``radiance_renders`` (n, bh, bw, 3) the object box's independent renders (for the
    noise) with ``object_box``.
    """
    depth = config.truth_max_depth
    x0, y0, w, h = crop
    bx, by, bw, bh = box = object_box(cover, crop)
    obj_crop = (x0 + bx, y0 + by, bw, bh)
    shape = (h, w, 3)
    renders = np.stack([renderer.render(pose, camera, s, with_object=True, crop=obj_crop,
                                        spp=config.truth_spp, max_depth=depth)
                        for s in seeds[:config.truth_renders]])
    pairs = [(renderer.render(pose, camera, s, with_object=True, crop=crop,
                              spp=config.truth_shadow_spp, max_depth=depth),
              renderer.render(pose, camera, s, crop=crop, spp=config.truth_shadow_spp,
                              max_depth=depth))
             for s in seeds[:config.truth_shadow_renders]]
    s0, bspp = seeds[0], config.budget_spp
    return {
        "radiance": _paste(shape, renders.mean(axis=0), box),
        "radiance_present_pairs": np.stack([p for p, _ in pairs]),
        "radiance_absent_pairs": np.stack([a for _, a in pairs]),
        "radiance_direct": _paste(shape, renderer.render(
            pose, camera, s0, with_object=True, crop=obj_crop, spp=bspp, max_depth=2), box),
        "radiance_no_table": _paste(shape, renderer.render(
            pose, camera, s0, with_object=True, crop=obj_crop, spp=bspp, max_depth=depth,
            table=False), box),
        "radiance_renders": renders, "object_box": box,
    }


def shadow_ratio(present, absent):
    """Per-channel radiance with / without the object, (h, w, 3) float32; 1 where there is
    no light without it."""
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(absent > 0, present / absent, 1.0)
    return r.astype(np.float32)


def truth_noise(renders, present_pairs, absent_pairs, cover, box):
    """Per-pixel standard error of the truth, relative: over the object's pixels (RMS of the
    luminance's standard error of the mean over ``renders`` (n, bh, bw, 3) of the object box
    / RMS luminance) and over the shadow's pixels (RMS standard error of the mean luminance
    ratio over the pairs / mean ratio). None where there are no such pixels or fewer than
    two renders."""
    out = {"object_rel": None, "shadow_rel": None}
    bx, by, bw, bh = box
    obj_box = cover[by:by + bh, bx:bx + bw] > 0
    n = len(renders)
    if n >= 2 and obj_box.any():
        y = _luminance(renders)
        se = y.std(axis=0, ddof=1) / np.sqrt(n)
        mean = y.mean(axis=0)
        out["object_rel"] = float(np.sqrt(np.mean(se[obj_box] ** 2))
                                  / np.sqrt(np.mean(mean[obj_box] ** 2)))
    m = len(present_pairs)
    if m >= 2:
        y, y_a = _luminance(present_pairs), _luminance(absent_pairs)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = np.where(y_a > 0, y / y_a, 1.0)
            mean_ratio = np.where(y_a.mean(axis=0) > 0, y.mean(axis=0) / y_a.mean(axis=0), 1.0)
        shadow = ~(cover > 0) & (mean_ratio < SHADOW_PIXEL_RATIO)
        if shadow.any():
            se_r = ratios.std(axis=0, ddof=1) / np.sqrt(m)
            out["shadow_rel"] = float(np.sqrt(np.mean(se_r[shadow] ** 2))
                                      / mean_ratio[shadow].mean())
    return out


def write_truth_frame(truth_dir, i, crop, cover, renders, composite8, spp):
    """Write one truth frame's files into ``truth_dir/composites/`` and return its truth.json
    entry. ``cover``: full-frame coverage (H, W); ``composite8``: the object's box
    (``renders["object_box"]``) as the camera would have delivered it, (bh, bw, 3) uint8."""
    x, y, w, h = crop
    name = f"composites/frame_{i:04d}"
    write_image8(truth_dir / f"{name}.png", np.ascontiguousarray(composite8))
    ratio_full = np.ones(cover.shape, np.float32)
    present = renders["radiance_present_pairs"].mean(axis=0)
    absent = renders["radiance_absent_pairs"].mean(axis=0)
    ratio = _luminance(shadow_ratio(present, absent))
    ratio_full[y:y + h, x:x + w] = np.clip(ratio, 0.0, 1.0)
    ratio_full[cover > 0] = 1.0
    for suffix, img in (("coverage", cover), ("shadow", ratio_full)):
        write_image8(truth_dir / f"{name}_{suffix}.png",
                     np.clip(np.rint(img * 255), 0, 255).astype(np.uint8))
    entry = {"frame": i, "file": f"{name}.png", "crop_xywh": [int(v) for v in crop],
             "object_box_xywh": [int(v) for v in renders["object_box"]],
             "object_coverage": f"{name}_coverage.png", "shadow_ratio": f"{name}_shadow.png",
             "spp": spp}
    # What the errors use, and constant runs elsewhere that the EXR's ZIP packs to nothing.
    obj = (cover[y:y + h, x:x + w] > 0)[..., None]
    stored = {"radiance": np.where(obj, renders["radiance"], 0.0),
              "radiance_direct": np.where(obj, renders["radiance_direct"], 0.0),
              "radiance_no_table": np.where(obj, renders["radiance_no_table"], 0.0)}
    r = shadow_ratio(present, absent)
    keep = ~obj & (_luminance(r) < STORED_RATIO)[..., None]
    stored["ratio"] = np.where(keep, np.clip(r, 0.0, 4.0), 1.0)
    for key, suffix in TRUTH_FILES.items():
        write_exr(truth_dir / f"{name}_{suffix}.exr", stored[key].astype(np.float32), half=True)
        entry[key] = f"{name}_{suffix}.exr"
    entry["noise"] = truth_noise(renders["radiance_renders"], renders["radiance_present_pairs"],
                                 renders["radiance_absent_pairs"], cover[y:y + h, x:x + w],
                                 renders["object_box"])
    return entry
