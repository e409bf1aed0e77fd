"""What an evaluation shows: the HTML report's truth sections (``sinks.report`` draws them) and
the lines ``ar-relight replay`` prints."""

import numpy as np

from ar_relight.evaluate.errors import error_maps, pooled, truth_levels
from ar_relight.evaluate.frames import crop

# Truth frames shown side by side in the report (the first, middle and last).
REPORT_PANELS = 3


def report_truth(tframes, rows, composites, frames_rgb, recording, table, noise, budget=None):
    """The report's truth sections (``sinks.report``): summary (over every pixel of every
    scored frame at once, :func:`~ar_relight.evaluate.errors.pooled`, per channel too),
    error over time, a few frames side by side, and the budget when one was measured.

    ``tframes``: the truth frames; ``rows``: their :func:`~ar_relight.evaluate.errors.
    composite_rows`; ``composites``, ``frames_rgb``: {frame: (H, W, 3) uint8} full AR frames,
    ours and the recorded ones; ``table``: (256, 3) float32 true inverse response; ``noise``:
    :func:`~ar_relight.evaluate.errors.truth_noise`. None without rows.
    """
    if not rows:
        return None
    exposure = {f.index: f.exposure_s for f in recording.ar_frames}
    shown = [tf for tf in tframes if tf.frame in composites and tf.frame in frames_rgb]
    pick = {shown[k].frame for k in
            np.linspace(0, len(shown) - 1, min(REPORT_PANELS, len(shown))).round().astype(int)}
    panels = []
    for tf in shown:
        if tf.frame in pick:
            ours, bare = crop(composites[tf.frame], tf.crop), crop(frames_rgb[tf.frame], tf.crop)
            panels.append({"frame": tf.frame, "ours": ours,
                           "truth": truth_levels(tf, bare, exposure[tf.frame], table),
                           **error_maps(tf, ours, bare, exposure[tf.frame], table)})
    return {"summary": {**pooled(rows), "truth_noise_object": noise["object_rel"],
                        "truth_noise_shadow": noise["shadow_rel"]},
            "frames": [{k: r.get(k) for k in ("frame", "timestamp_s", "object_mean_rel",
                                              "object_mean_rel_rgb", "object_rel_rms",
                                              "shadow_rel_rms", "psnr_db")}
                       for r in rows],
            "panels": panels, "budget": budget}


def summary_lines(ev):
    """The lines ``ar-relight replay`` prints for an evaluation (``evaluate.evaluate``'s
    dict; none for None or an empty one): pose vs truth, the truth frames left out because
    the probe had not seen their light, composite vs truth. A value the evaluation could not
    give is "–"."""
    if not ev:
        return []

    def f(key, spec, scale=1.0):
        v = ev.get(key)
        return "–" if v is None else format(v * scale, spec)

    lines = []
    if "rotation_median_deg" in ev:
        lines.append(f"  pose vs truth ({ev['pose_frames']} frames): rotation median "
                     f"{f('rotation_median_deg', '.3f')} deg, translation median "
                     f"{f('translation_median_m', '.2f', 1e3)} mm")
    if ev.get("within_latency"):
        lines.append(f"  truth frames {', '.join(map(str, ev['within_latency']))} left out: "
                     f"shown while the light's change was still on its way (latency)")
    p = ev.get("pooled")
    if ev.get("composites") and p:
        def g(key, spec):
            v = p.get(key)
            return "–" if v is None else format(v, spec)
        rgb = "/".join("–" if v is None else format(v, "+.1%")
                       for v in p.get("object_mean_rel_rgb") or [None] * 3)
        lines.append(f"  composite vs truth (all {p['frames']} scored frames, every covered "
                     f"pixel): object mean {g('object_mean_rel', '+.1%')} (R/G/B {rgb}), "
                     f"{g('object_rel_rms', '.1%')} rel. RMS; interior (fully covered pixels) "
                     f"mean {g('interior_mean_rel', '+.1%')}, {g('interior_rel_rms', '.1%')} "
                     f"rel. RMS; shadow {g('shadow_rel_rms', '.1%')} rel. RMS; PSNR "
                     f"{g('psnr_db', '.1f')} dB over object and shadow")
        if p.get("interior_ssim") is not None:
            lines.append(f"  detail kept (interior): SSIM {g('interior_ssim', '.3f')}, "
                         f"gradient energy {g('interior_gradient_energy', '.3f')} of the "
                         "truth's")
    cs = ev.get("camera_scale")
    if cs and cs.get("steps"):
        for s in cs["steps"]:
            kind = "announced" if s["announced"] else "unannounced"
            if s["recovery_s"] is None:
                lines.append(f"  camera scale: {kind} {s['factor']:g}x exposure step at frame "
                             f"{s['frame']} not followed")
            else:
                lines.append(f"  camera scale: {kind} {s['factor']:g}x exposure step at frame "
                             f"{s['frame']} followed, within 2 % of its settled value in "
                             f"{s['recovery_s']:.2f} s")
    if ev.get("composites"):
        noise = ev.get("truth_noise", {}).get("object_rel")
        lines.append(f"  composite vs truth ({len(ev['composites'])} frames, median): object "
                     f"mean {f('object_mean_rel_median', '+.1%')}, "
                     f"{f('object_rel_rms_median', '.1%')} rel. RMS; shadow "
                     f"{f('shadow_rel_rms_median', '.1%')} rel. RMS (bare frame "
                     f"{f('shadow_bare_rel_rms_median', '.1%')}); PSNR "
                     f"{f('psnr_db_median', '.1f')} dB; truth noise "
                     f"{'–' if noise is None else format(noise, '.1%')}")
    return lines
