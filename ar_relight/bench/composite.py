"""``ar-relight bench composite``: the composite against the truth, and where its error comes from.

Per recording with truth: the replay runs once as the pipeline runs (tracked pose, maps
captured by the probe, the recovered AR response, the table albedo found in the frames) and
its composites on the truth frames are scored (``evaluate``). Then each truth frame is
composited again from the same pieces, replacing one piece at a time with its true value:

- *true pose*: the camera's true pose and intrinsics instead of the tracked pose and the
  calibration;
- *true map*: the truth's environment map, seen from where the object stands, instead of the
  probe's capture (which is seen from the probe, elsewhere on the table in a world with near
  lamps, and moved to the object by ``envmap.parallax`` when the recording says where);
- *probe's map not moved*: where the pipeline moves the probe's maps to the object, the
  captured map as the probe saw it instead (what the parallax buys);
- *true response*: the AR camera's true response in the compositor, with the true camera
  scale (the pipeline's own scale is measured through the recovered response and takes its
  scale error in);
- *true camera scale*: the truth's probe → AR radiance scale of each frame (both cameras'
  gains, white balances and the AR camera's actual exposure over the one its manifest says)
  instead of the one the pipeline estimated from the table (``pipeline.camera_scale``);
- *cameras not aligned*: scale 1, each camera's units as its response gives them (the
  composite before the alignment existed);
- *true table albedo*: the table's and board's true albedo under the object (for the bounce);
- *direct-light truth*: our object without interreflection (``bounces`` 0) against a truth
  rendered with direct light only (Mitsuba ``max_depth`` 2) — what interreflection costs;
- *no table*: our object without bounce or shadow against a truth with neither table nor board;
- *all true*: pose, map, response, camera scale and albedo together: what is left is the
  method's own.

Each row gives the object's mean and RMS error, the shadow's RMS and the PSNR (over every
pixel of every scored truth frame at once, ``evaluate.pooled``) and the change from the first
offline row. Rows whose piece the recording or object does not have (no shadow plane: no
table albedo) are left out and logged.
"""

import logging
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from ar_relight.bench.timing import machine, write_report
from ar_relight.core.atomic import finite_json
from ar_relight.core.errors import InputError
from ar_relight.evaluate import (
    composite_rows,
    decode_frames,
    evaluate,
    load_truth_frames,
    pooled,
    read_truth,
    report_truth,
    tracked_poses,
    true_response_table,
    truth_frames,
    truth_noise,
    within_latency,
)

log = logging.getLogger(__name__)

RECORDINGS = ("recordings/tabletop_default", "recordings/tabletop_cup")


def true_calibration(truth):
    from ar_relight.core.calibration import CameraCalibration

    cam = truth["ar_camera"]
    return CameraCalibration(np.asarray(cam["camera_matrix"], float),
                             np.asarray(cam["distortion_coefficients"], float),
                             int(cam["width"]), int(cam["height"]))


def true_plane_albedo(truth, board, plane_vertices, px_per_m=2000.0):
    """(M, 3) float32 true albedo at each plane vertex (world x, y): the board's print where
    the board lies (box-averaged over the plane's spacing), the table's elsewhere."""
    import cv2

    v = np.asarray(plane_vertices, np.float64)
    table = np.asarray(truth["table"]["albedo"], np.float32)
    white, black = truth["board_albedo"]["white"], truth["board_albedo"]["black"]
    img = board.image(px_per_m).astype(np.float32) / 255.0
    spacing = float(np.median(np.diff(np.unique(np.round(v[:, 0], 6))))) if len(v) > 1 else 0
    k = max(round(spacing * px_per_m), 1)
    img = cv2.blur(img, (k, k)) if k > 1 else img
    a = black + (white - black) * img
    col = np.floor(v[:, 0] * px_per_m).astype(int)
    row = np.floor(-v[:, 1] * px_per_m).astype(int)
    inside = (col >= 0) & (row >= 0) & (col < img.shape[1]) & (row < img.shape[0])
    out = np.tile(table, (len(v), 1))
    out[inside] = a[row[inside], col[inside]][:, None]
    return out.astype(np.float32)


def _load_env(recording, name):
    from ar_relight.envmap import read_envmap

    return read_envmap(recording.truth / name)


class _Offline:
    """Composites truth frames from chosen pieces, with the replay's object and cameras."""

    def __init__(self, replay, truth, table):
        from ar_relight.render.composite import Compositor
        from ar_relight.render.radiometry import CameraRadiometry

        self.replay, self.obj = replay, replay.object
        self.compositors = {"ours": replay.compositor,
                            "true": Compositor(CameraRadiometry(table))}
        self.calibrations = {"ours": replay.calibration, "true": true_calibration(truth)}
        self.renderers = {}
        self._reflected = {}  # camera → the map its renderer's reflections were made of
        self._light = {}

    def light(self, key, env, albedo, bounces):
        k = (key, None if albedo is None else id(albedo), bounces)
        if k not in self._light:
            self._light[k] = self.obj.light(env, table_albedo=albedo, bounces=bounces)
        return self._light[k]

    def render(self, frame_rgb, exposure, T, camera, response, radiance, ratio, shadow=True,
               gain=None, env=None):
        r = self.renderers.get(camera)
        if r is None:
            r = self.renderers[camera] = self.obj.renderer(self.replay.size,
                                                          self.calibrations[camera],
                                                          self.replay.options.samples)
        r.set_radiance(self.obj.render_radiance(radiance))
        if env is not None and self._reflected.get(camera) is not env:
            self.obj.set_reflections(r, env)  # the map the object was lit by (if glossy)
            self._reflected[camera] = env
        self.obj.set_view(r, T)
        if ratio is not None and self.obj.plane is not None:
            r.update_shadow_ratio(ratio)
        out = r.render(T)
        if out.bbox is None:
            return frame_rgb.copy()
        comp, _ = self.compositors[response].composite(
            frame_rgb, exposure, out.radiance, out.alpha,
            out.shadow if shadow and self.obj.plane is not None else None, out.bbox, gain=gain)
        return comp

    def close(self):
        for r in self.renderers.values():
            r.release()


def _rows_spec(has_plane, bounces, has_parallax=False):
    """(label, pose, map, response, albedo, bounces, truth, shadow, scale) per budget row."""
    b = bounces
    rows = [("ours (offline, cameras aligned as the pipeline does)", "ours", "ours", "ours",
             "ours", b, "full", True, "ours"),
            ("the true camera scale", "ours", "ours", "ours", "ours", b, "full", True, "true"),
            ("cameras not aligned (scale 1)", "ours", "ours", "ours", "ours", b, "full", True,
             "none"),
            ("true pose and intrinsics", "true", "ours", "ours", "ours", b, "full", True,
             "ours"),
            ("true map (seen from the object)", "ours", "true", "ours", "ours", b, "full", True,
             "ours")]
    if has_parallax:
        rows.append(("the probe's map not moved to the object", "ours", "seen", "ours", "ours",
                     b, "full", True, "ours"))
    rows += [("true AR camera response (with the true scale it needs)", "ours", "ours",
              "true", "ours", b, "full", True, "true")]
    if has_plane and b:
        rows.append(("true table albedo", "ours", "ours", "ours", "true", b, "full", True,
                     "ours"))
    if b:
        rows.append(("ours with --bounces 0", "ours", "ours", "ours", "ours", 0, "full", True,
                     "ours"))
    rows += [("direct-light truth, ours --bounces 0", "ours", "ours", "ours", "ours", 0,
              "direct", True, "ours"),
             ("no table in the truth, ours --bounces 0, no shadow", "ours", "ours", "ours",
              "ours", 0, "no_table", False, "ours"),
             ("all true (pose, map, response, scale, albedo)", "true", "true", "true", "true",
              b, "full", True, "true")]
    if b:
        rows.append(("all true, --bounces 0", "true", "true", "true", "true", 0, "full", True,
                     "true"))
    return rows


def probe_units(truth):
    """(3,) float32: the probe's radiance units per unit of true radiance (its gain times its
    white balance; 1 for an older truth). A true map is in true radiance, the probe's maps and
    the camera scale in the probe's units: a true map's scale is the scale times these."""
    sensor = truth["probe_camera"]["sensor"]
    return (float(sensor.get("gain", 1.0)) *
            np.asarray(sensor.get("white_balance", (1.0, 1.0, 1.0)), np.float32))


def frame_scales(result, truth):
    """{"ours": {frame: (3,)} the scale the replay composited each frame with, "true": the
    truth's (``camera_scale``; 1 where an older truth has none), "none": 1}."""
    ours = {}
    for r in result.rows:
        v = [r.get(f"camera_scale_{c}") for c in "rgb"]
        if all(x is not None for x in v):
            ours[r["frame"]] = np.asarray(v, np.float32)
    n = len(truth["frame_state"])
    true = truth.get("camera_scale") or [[1.0, 1.0, 1.0]] * n
    return {"ours": ours, "true": {i: np.asarray(v, np.float32) for i, v in enumerate(true)},
            "none": {i: np.ones(3, np.float32) for i in range(n)}}


def budget(replay, result, truth=None, tframes=None):
    """The error budget of a finished replay: rows as the module says, and the truth frames'
    scores per row (``tframes``: the recording's, read once by the caller, or None to read
    them). Returns (rows, per-row frame errors)."""
    rec = replay.rec
    truth = truth or read_truth(rec)
    if tframes is None:
        tframes = load_truth_frames(rec, truth, replay.size)
    table = true_response_table(rec)
    frames = decode_frames(rec.ar_video, {tf.frame for tf in tframes})
    poses = {"ours": tracked_poses(result.rows),
             "true": {i: np.asarray(T) for i, T in enumerate(truth["ar_poses_T_cam_world"])}}
    # Every row scores the same frames as the replay: those it rendered at a tracked pose,
    # less those within the measured latency of a change (still lit by the old light, and
    # their camera scale read against the old map, which would light the new one wrongly).
    late = within_latency(result, rec, truth, tframes)
    tframes = [tf for tf in tframes if tf.frame in poses["ours"] and tf.frame not in late]
    exposure = {f.index: f.exposure_s for f in rec.ar_frames}
    seq_state = {p["id"]: p["state"] for p in truth["probe_sequences"]}
    names = [s["name"] for s in truth["lighting_states"]]
    seen, captured = {}, {}
    from ar_relight.capture import load_sequence

    obj = replay.object
    for seq in rec.probe_sequences:
        state = names.index(seq_state[seq.id])
        seen[state] = replay.probe.capture(load_sequence(seq), f"probe sequence {seq.id}").env
        # As the pipeline lights it: moved from the probe to the object (if they differ).
        captured[state] = seen[state] if obj.parallax is None else obj.parallax(seen[state])
    envs = {"ours": captured, "seen": seen,
            "true": {k: _load_env(rec, s["env"]) for k, s in enumerate(truth["lighting_states"])}}
    albedos = {"ours": (obj.interreflection.table_albedo if obj.interreflection is not None
                        else None),
               "true": (true_plane_albedo(truth, rec.board, obj.plane.vertices)
                        if obj.plane is not None else None)}
    bounces = obj.bounces
    scales, units = frame_scales(result, truth), probe_units(truth)
    off = _Offline(replay, truth, table)
    out, per_row = [], []
    try:
        for label, pose, env, resp, alb, b, kind, shadow, scale in _rows_spec(
                obj.plane is not None, bounces, obj.parallax is not None):
            t0 = time.perf_counter()
            comps = {}
            for tf in tframes:
                T = poses[pose].get(tf.frame)
                state = tf.state if tf.state is not None else truth["frame_state"][tf.frame]
                if T is None or state not in envs[env] or tf.frame not in frames:
                    continue
                radiance, ratio = off.light((env, state), envs[env][state], albedos[alb], b)
                gain = scales[scale].get(tf.frame)
                if env == "true" and gain is not None:  # the map in true radiance
                    gain = gain * units
                comps[tf.frame] = off.render(frames[tf.frame], exposure[tf.frame], T, pose, resp,
                                             radiance, ratio, shadow, gain, envs[env][state])
            rows = composite_rows(tframes, comps, frames, rec, table, kind)
            s = pooled(rows)
            out.append({"swap": label, **s, "seconds": time.perf_counter() - t0})
            per_row.append(rows)
    finally:
        off.close()
    base = out[0]
    for r in out:
        for key in ("object_mean_rel", "object_rel_rms", "shadow_rel_rms"):
            a, b = r.get(key), base.get(key)
            r[f"{key}_change"] = None if a is None or b is None else a - b
    return out, per_row


PARALLAX_REPEATS = 20
# Room radii (m) the parallax's accuracy is also reported at: how much the proxy's one
# distance matters.
RADIUS_SWEEP_M = (1.0, 1.5, 2.0, 3.0, 5.0)


def parallax_figures(replay, truth, repeats=PARALLAX_REPEATS):
    """What moving the probe's maps to the object costs and buys, or None where the replay
    moves nothing: the move's time on a map of the pipeline's size (median, p95 of
    ``repeats`` after a warm-up) and the irradiance over 300 upper-hemisphere normals of the
    truth's map rendered at the probe, as seen and moved (also through spheres of
    :data:`RADIUS_SWEEP_M`), against the one rendered at the object (the worst state's)."""
    from ar_relight.bench.timing import repeat, summary
    from ar_relight.envmap import downsample_area, fibonacci_normals, irradiance

    p = replay.object.parallax
    if p is None:
        return None
    h = replay.options.env_height
    normals = fibonacci_normals(600)
    normals = normals[normals[:, 2] > 0]
    from ar_relight.envmap import Parallax

    radii = RADIUS_SWEEP_M
    rms = {"seen": [], "moved": [], **{r: [] for r in radii}}
    env = None
    for s in truth["lighting_states"]:
        at_object = downsample_area(_load_env(replay.rec, s["env"]), h)
        name = s["env"].replace(".exr", "_probe.exr")
        if not (replay.rec.truth / name).is_file():
            continue
        env = downsample_area(_load_env(replay.rec, name), h)
        e0 = irradiance(at_object, normals, np.float64)
        maps = [("seen", env), ("moved", p(env))]
        maps += [(r, Parallax(p.probe_m, p.target_m, r)(env)) for r in radii]
        for k, m in maps:
            rel = irradiance(m, normals, np.float64) / e0 - 1
            rms[k].append(float(np.sqrt(np.mean(rel**2))))
    if env is None:
        env = np.ones((h, 2 * h, 3), np.float32)
    seconds, _ = repeat(lambda: p(env), repeats)
    return {"distance_m": p.distance_m, "room_radius_m": p.room_radius, "rows": h,
            "normals": len(normals), **summary(seconds),
            "seen_rel_rms": max(rms["seen"], default=None),
            "moved_rel_rms": max(rms["moved"], default=None),
            "room_radius_sweep": {f"{r:g}": max(rms[r], default=None) for r in radii}}


def _replay(rec, mesh, placement, bounces=None, camera_scale=None):
    from ar_relight.pipeline import Replay, ReplayOptions
    from ar_relight.sinks import VideoSink

    kw = {} if bounces is None else {"bounces": bounces}
    if camera_scale is not None:
        kw["camera_scale"] = camera_scale
    opts = ReplayOptions(placement=placement, **kw)
    opts.keep_frames = truth_frames(rec)
    replay = Replay(rec, mesh, opts)
    with tempfile.TemporaryDirectory(prefix="ar-relight-bench-") as tmp:
        with VideoSink(Path(tmp) / "composite.mp4", replay.fps, replay.size) as sink:
            result = replay.run(sink)
    return replay, result


def _check_given(recordings):
    """Refuse a named recording that is not a folder or has no truth (one line naming it)."""
    from ar_relight.core.recording import load_recording

    for path in recordings:
        if not Path(path).is_dir():
            raise InputError("--recording", f"no recording folder at {str(path)!r}")
        if read_truth(load_recording(path)) is None:
            raise InputError("--recording", f"{str(path)!r} has no truth/truth.json to score "
                                            f"against")


def run(out_dir, repeats=1, quick=False, recordings=RECORDINGS, given=False):
    """``ar-relight bench composite`` on every recording given that has truth (``given``:
    the recordings were named by the user, so one that is missing or has no truth is refused
    before anything runs; the bundled ones are skipped, said in the log)."""
    from ar_relight.core.recording import load_recording

    out_dir = Path(out_dir)
    if given:
        _check_given(recordings)
    table_rows, meta, notes = [], {"machine": machine(), "recordings": {}}, []
    for path in recordings[:1] if quick else recordings:
        if not Path(path).is_dir():
            log.info("%s: not here, skipped", path)
            continue
        rec = load_recording(path)
        truth = read_truth(rec)
        if truth is None:
            notes.append(f"{rec.name}: no truth, no budget.")
            continue
        mesh = truth["object"]["name"]
        xy = truth["object"].get("placement_xy_m")
        placement = tuple(xy) if xy is not None else None
        runs = {}
        # Without the bounce, without the camera scale (each camera's own units), then as the
        # pipeline runs by default.
        for key, b, cs in (("off", 0, None), ("unaligned", None, "none"), ("on", None, None)):
            t0 = time.perf_counter()
            replay, result = _replay(rec, mesh, placement, b, cs)
            ev = evaluate(replay, result)
            runs[key] = (replay, result, ev, time.perf_counter() - t0)
        replay, result, _, _ = runs["on"]
        tframes = load_truth_frames(rec, truth, replay.size)
        rows, per_row = budget(replay, result, truth, tframes)
        noise = truth_noise(tframes)
        for label, key in (("replay, --bounces 0", "off"),
                           ("replay, --camera-scale none", "unaligned"), ("replay", "on")):
            _, rs, e, w = runs[key]
            s = e["pooled"]
            table_rows.append({"recording": rec.name, "swap": label, **s,
                               "fps": rs.summary["fps"], "seconds": w})
        for r in rows:
            table_rows.append({"recording": rec.name, **r})
        moved = parallax_figures(replay, truth)
        if moved is not None:
            notes.append(f"{rec.name}: the probe's maps moved {moved['distance_m']:.3f} m to the "
                         f"object in {moved['median_s'] * 1e3:.1f} ms (p95 "
                         f"{moved['p95_s'] * 1e3:.1f}) at {moved['rows']} rows; irradiance over "
                         f"{moved['normals']} normals against the map rendered at the object: "
                         f"{_fmt(moved['seen_rel_rms'])} RMS as seen, "
                         f"{_fmt(moved['moved_rel_rms'])} moved (the true maps from the probe); "
                         f"by room radius: " + ", ".join(
                             f"{r} m {_fmt(v)}" for r, v in moved["room_radius_sweep"].items())
                         + ".")
        meta["recordings"][rec.name] = {
            "mesh": mesh, "placement": placement, "truth_noise": noise, "parallax": moved,
            "truth_frames": [tf.frame for tf in tframes], "bounces": replay.object.bounces,
            "replay": {k: {"summary": v[2]["summary"], "fps": v[1].summary["fps"],
                           "setup_s": v[0].setup_s, "lighting": v[1].lighting}
                       for k, v in runs.items()},
            "budget_frames": per_row}
        notes.append(f"{rec.name}: {mesh}, {len(tframes)} truth frames; truth noise per pixel "
                     f"{_fmt(noise['object_rel'])} over the object, {_fmt(noise['shadow_rel'])} "
                     f"over the shadow (median over frames).")
        frames = decode_frames(rec.ar_video, set(result.kept))
        truth_sections = report_truth(tframes, ev["composites"], result.kept, frames, rec,
                                      true_response_table(rec), noise, rows)
        from ar_relight.pipeline import write_outputs

        folder = Path(out_dir) / rec.name
        folder.mkdir(parents=True, exist_ok=True)
        write_outputs(result, folder, f"ar-relight bench composite: {rec.name}",
                      truth=truth_sections)
        meta["recordings"][rec.name]["report"] = str(folder / "report.html")
    for r in table_rows:  # the mean per channel, its own columns (a colour shift hides in Y)
        rgb = r.get("object_mean_rel_rgb") or (None, None, None)
        r.update({f"object_mean_{c}": v for c, v in zip("rgb", rgb, strict=True)})
    columns = [("recording", "recording", "{}"), ("swap", "swap", "{}"),
               ("object mean %", "object_mean_rel", "{:+.2%}"),
               ("R", "object_mean_r", "{:+.2%}"), ("G", "object_mean_g", "{:+.2%}"),
               ("B", "object_mean_b", "{:+.2%}"),
               ("object rel. RMS", "object_rel_rms", "{:.2%}"),
               ("interior mean %", "interior_mean_rel", "{:+.2%}"),
               ("interior rel. RMS", "interior_rel_rms", "{:.2%}"),
               ("shadow rel. RMS", "shadow_rel_rms", "{:.2%}"),
               ("PSNR dB", "psnr_db", "{:.1f}"), ("s", "seconds", "{:.1f}")]
    return write_report(out_dir, "composite", finite_json(table_rows), columns,
                        finite_json(meta), notes)


def _fmt(v):
    return "–" if v is None or not math.isfinite(v) else f"{v:.2%}"
