"""``make-recordings``: write one recorded session of the stand-in world, with its truth.

Deterministic from ``config.seed``: every random stream is ``default_rng([seed, stream,
index])``, and Mitsuba's sampler seeds are derived the same way.
"""

import logging
import os
import shutil
import time
from pathlib import Path

import cv2
import numpy as np

from ar_relight import __version__
from ar_relight.core.atomic import atomic_path, write_json
from ar_relight.core.calibration import write_calibration
from ar_relight.core.equirect import (
    to_file,
)
from ar_relight.core.errors import InputError
from ar_relight.core.imageio import read_image8, write_exr, write_image8
from ar_relight.core.progress import progress
from ar_relight.core.recording import (
    ARFrame,
    CalibrationSequence,
    ExposureFrame,
    ProbeSequence,
    ProbeView,
    write_manifest,
)
from ar_relight.tracking.calibrate import calibrate_charuco
from ar_relight.world.geometry import look_at, pixel_rays, project
from ar_relight.world.mitsuba_render import TABLE_EXTENT_M, TabletopRenderer
from ar_relight.world.probe import rig_angles, view_radiance
from ar_relight.world.room import render_room
from ar_relight.world.scene import world_object, write_probe_views
from ar_relight.world.tabletop import TableTop, upper_irradiance
from ar_relight.world.trajectory import ar_trajectory, occluder_boxes
from ar_relight.world.truth import render_truth, truth_crop, truth_noise, write_truth_frame

log = logging.getLogger(__name__)

# Random stream ids, one per use, so adding a stream never shifts another.
_PROBE_NOISE, _AR_NOISE, _TRAJ, _CALIB_POSES, _CALIB_NOISE, _RESPONSE_NOISE, _TRUTH = range(7)


def _rng(config, stream, index=0):
    return np.random.default_rng([config.seed, stream, index])


def _mitsuba_seed(config, stream, index):
    return int(np.random.default_rng([config.seed, 100 + stream, index]).integers(1 << 30))


def _auto_exposure(config, env):
    """Exposure time (s) putting the table's mean linear signal at the target, as the AR
    camera's own metering sees it (its gain and white balance included); or the config's
    fixed exposure."""
    if config.ar_exposure_s is not None:
        return float(config.ar_exposure_s)
    table = np.asarray(config.table_albedo) / np.pi * upper_irradiance(env)
    per_s = config.ar_camera.sensor.signal_per_radiance(1.0)
    return float(config.ar_target_exposure / np.mean(table * per_s))


def _calibration_poses(rng, n, board, camera, distance, min_visible=0.85):
    """Board views as a person calibrating takes them: varied tilt, roll and placement in the
    image, with most of the board's corners inside the frame."""
    bw, bh = board.size_m
    centre = np.array([bw / 2, -bh / 2, 0.0])
    corners = board.corner_points_world()
    poses = []
    for _ in range(200 * max(n, 1)):
        if len(poses) == n:
            break
        az = rng.uniform(0, 2 * np.pi)
        el = np.radians(rng.uniform(40, 80))
        r = rng.uniform(*distance)
        eye = centre + r * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        target = centre + np.r_[rng.uniform(-0.35, 0.35, 2) * [bw, bh], 0]
        pose = look_at(eye, target, rng.uniform(-0.5, 0.5))
        px = project(corners, pose, camera.K, camera.dist)
        inside = ((px[:, 0] > 8) & (px[:, 0] < camera.width - 8) & (px[:, 1] > 8)
                  & (px[:, 1] < camera.height - 8))
        if inside.mean() >= min_visible:
            poses.append(pose)
    return poses


def _write_video(path, frames, fps, quality):
    """Motion-JPEG AVI (every frame a key frame: exact seeking), written atomically."""
    h, w = frames[0].shape[:2]
    with atomic_path(path) as tmp:
        vw = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
        vw.set(cv2.VIDEOWRITER_PROP_QUALITY, quality)
        for f in frames:
            vw.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        vw.release()


def _composite_frames(config, boxes):
    """Truth frames: the board in view and unoccluded, half in each lighting state, spread
    evenly over each state's frames, none before ``WorldConfig.settle_frame`` (where the
    composite still shows the old light: latency, which ``bench replay`` measures); a world
    file whose session ends before it is refused (``WorldConfig.check_scored``)."""
    a0, a1 = config.away_frames
    ok = [i for i in range(config.n_frames) if boxes[i] is None and not a0 <= i < a1]
    settle = config.settle_frame()
    before = [i for i in ok if i < config.change_frame]
    after = [i for i in ok if i >= settle]
    if not after:  # a world made in code (WorldConfig.small): world files are refused
        log.warning("truth frames of %s's second light fall before it can be shown (from "
                    "frame %d of %d)", config.name, settle, config.n_frames)
        after = [i for i in ok if i >= config.change_frame]
    n_after = config.n_composites // 2 if before else config.n_composites
    picked = []
    for frames, n in ((before, config.n_composites - n_after), (after, n_after)):
        if frames and n > 0:
            idx = np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int)
            picked += [frames[k] for k in idx]
    return sorted(set(picked))


def make_recording(config, out_dir, calibration_dir):
    """Render and write one recording (and its camera calibration files).

    Parameters
    ----------
    config : WorldConfig
    out_dir : folder of the recording (replaced if it exists).
    calibration_dir : folder for the calibration YAML files the manifest refers to.

    Returns
    -------
    dict : a summary (counts, timings, sizes).
    """
    t_start = time.perf_counter()
    check_samples(config)
    out = Path(out_dir)
    staging = out.with_name(f".{out.name}.partial")
    if staging.exists():
        shutil.rmtree(staging)
    (staging / "truth").mkdir(parents=True)
    calibration_dir = Path(calibration_dir)
    timings = {}

    t0 = time.perf_counter()
    w = world_setup(config)
    _write_room_maps(config, w, staging)
    timings["room_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    probe_sequences, probe_states = _write_probe_sequences(config, w, staging)
    timings["probe_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    renderers = _renderers(config, w)
    frame_meta = _write_ar_session(config, w, renderers, staging)
    timings["ar_s"] = time.perf_counter() - t0

    # Truth composites: the object really there, at low noise, over a crop.
    t0 = time.perf_counter()
    comp_meta = truth_composites(config, w, renderers, staging / "truth")
    timings["truth_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    calib_seqs, calib_poses = _write_calibration_images(config, w, staging)
    response_frames = write_response_bracket(config, renderers[0], w["poses"][0], staging)
    for r in renderers:
        r.close()
    timings["calibration_render_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    calib_files, calib_report = _calibrate_cameras(config, calib_seqs, staging, calibration_dir)
    timings["calibrate_s"] = time.perf_counter() - t0

    truth = _truth_entry(config, w, probe_sequences, probe_states, calib_poses, comp_meta)
    _write_true_responses(config, staging)
    write_json(staging / "truth" / "truth.json", truth)

    # Calibration paths relative to the final folder, which staging becomes (same parent).
    rel_calib = {k: _relpath(v, out) for k, v in calib_files.items()}
    write_manifest(
        staging, name=config.name, board=config.board,
        created_by=f"ar-relight {__version__} make-recordings (seed {config.seed})",
        ar_calibration=rel_calib["ar"], ar_video="ar/frames.avi", ar_frames=frame_meta,
        probe_calibration=rel_calib["probe"], probe_sequences=probe_sequences,
        calibration_sequences=calib_seqs, response_sequences={"ar": response_frames},
        truth="truth", probe_position_m=config.probe_at if config.probe_in_manifest else None)
    if out.exists():
        shutil.rmtree(out)
    staging.rename(out)
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    timings["total_s"] = time.perf_counter() - t_start
    n_probe = len(rig_angles(config.probe_yaw_steps, config.probe_pitch_deg)) * \
        len(config.probe_exposures_s)
    return {"recording": str(out), "frames": config.n_frames, "probe_frames": 2 * n_probe,
            "composites": len(comp_meta), "bytes": size, "calibration": calib_report,
            "timings": timings}


def _write_room_maps(config, w, staging):
    """The truth of the room: each lighting state's map (float32: tests re-render it bit for
    bit), the probe's where it stands elsewhere and what the probe sees
    (:func:`write_probe_views`; float16 where every value fits, as the recordings' budget
    asks), as files run clockwise."""
    states, envs = w["states"], w["envs"]
    for s, env in zip(states, envs, strict=True):
        write_exr(staging / "truth" / f"env_{s.name}.exr", to_file(env))
    if w["probe_envs"] is not envs:
        for s, env in zip(states, w["probe_envs"], strict=True):
            write_exr(staging / "truth" / f"env_{s.name}_probe.exr", to_file(env), half=True)
    write_probe_views(config, w, staging / "truth")


def _write_probe_sequences(config, w, staging):
    """Probe sequences: one per lighting state, the second right after the change. Returns
    (the manifest's ProbeSequence entries, the lighting state's name of each)."""
    cam_p = config.probe_camera
    views = rig_angles(config.probe_yaw_steps, config.probe_pitch_deg)
    starts, _ = config.probe_starts()
    probe_sequences, probe_states = [], []
    rays = pixel_rays(cam_p.K, cam_p.dist, cam_p.width, cam_p.height, config.probe_supersample)
    for s, (state, env) in enumerate(zip(w["states"], w["probe_envs"], strict=True)):
        seq_id = f"seq_{s:03d}"
        rng = _rng(config, _PROBE_NOISE, s)
        t = starts[s]
        seq_views = []
        for v, (yaw, pitch) in enumerate(progress(views, desc=f"probe {state.name}")):
            rad = view_radiance(env, cam_p, yaw, pitch, config.probe_supersample, rays,
                                w["tables"][s], config.probe_at)
            frames = []
            for e, exposure in enumerate(config.probe_exposures_s):
                rel = f"probe/{seq_id}/v{v:02d}_e{e}.jpg"
                write_image8(staging / rel, cam_p.sensor.expose(rad, exposure, rng))
                frames.append(ExposureFrame(Path(rel), exposure, round(t, 6)))
                t += config.probe_frame_interval_s
            seq_views.append(ProbeView(yaw, pitch, tuple(frames)))
        probe_sequences.append(ProbeSequence(seq_id, tuple(seq_views)))
        probe_states.append(state.name)
    return probe_sequences, probe_states


def _write_ar_session(config, w, renderers, staging):
    """The AR session, rendered by Mitsuba; the light changes at ``change_frame``. Returns the
    manifest's ARFrame entries."""
    cam = config.ar_camera
    poses, boxes = w["poses"], w["boxes"]
    actual, reported = w["ar_actual_s"], w["ar_reported_s"]
    frames, frame_meta = [], []
    for i in progress(range(config.n_frames), desc="AR frames", unit="frame"):
        s = 0 if i < config.change_frame else 1
        seed = _mitsuba_seed(config, _AR_NOISE, i)
        rad = renderers[s].render(poses[i], cam, seed, occluder=boxes[i])
        frames.append(cam.sensor.expose(rad, actual[i], _rng(config, _AR_NOISE, i)))
        frame_meta.append(ARFrame(i, round(i / config.fps, 6), float(reported[i])))
    _write_video(staging / "ar" / "frames.avi", frames, config.fps, config.video_quality)
    return frame_meta


def _write_calibration_images(config, w, staging):
    """Each camera's ChArUco calibration images. Returns (the manifest's
    CalibrationSequence entries, camera name -> its true poses as lists)."""
    cboard = config.calibration_board
    calib_renderer = TabletopRenderer(w["envs"][0], cboard, config)
    calib_seqs, calib_poses = [], {}
    cam, cam_p = config.ar_camera, config.probe_camera
    for c, (camera, n, dist) in enumerate([
            (cam, config.n_calibration_ar, config.calibration_distance_ar_m),
            (cam_p, config.n_calibration_probe, config.calibration_distance_probe_m)]):
        rel_images = []
        cposes = _calibration_poses(_rng(config, _CALIB_POSES, c), n, cboard, camera, dist)
        for k, pose in enumerate(progress(cposes, desc=f"calibration {camera.name}")):
            rad = calib_renderer.render(pose, camera, _mitsuba_seed(config, _CALIB_NOISE,
                                                                    100 * c + k))
            img = camera.sensor.expose(rad, w["exposures"][0],
                                       _rng(config, _CALIB_NOISE, 100 * c + k))
            rel = f"calibration/{camera.name}/img_{k:03d}.jpg"
            write_image8(staging / rel, img, jpeg_quality=90)
            rel_images.append(rel)
        calib_seqs.append(CalibrationSequence(camera.name, cboard, tuple(rel_images)))
        calib_poses[camera.name] = [p.tolist() for p in cposes]
    calib_renderer.close()
    return calib_seqs, calib_poses


# The lens model each camera's calibration fits (tracking.calibrate.DIST_MODELS): the AR
# camera's full Brown model, the probe's wide lens k1 k2 only.
CALIBRATION_MODELS = {"ar": "k1k2p1p2k3", "probe": "k1k2"}


def _calibrate_cameras(config, calib_seqs, staging, calibration_dir):
    """Both cameras calibrated from their images with the project's own calibration code.
    Returns (camera name -> calibration file, camera name -> fit report)."""
    calib_files, calib_report = {}, {}
    for seq in calib_seqs:
        model = CALIBRATION_MODELS[seq.camera]
        result = calibrate_charuco([staging / p for p in seq.images], config.calibration_board,
                                   model)
        path = calibration_dir / f"{config.name}_{seq.camera}.yml"
        write_calibration(path, result.calibration)
        calib_files[seq.camera] = path
        calib_report[seq.camera] = {"rms_px": result.rms_px, "images_used": len(result.used)}
    return calib_files, calib_report


def _truth_entry(config, w, probe_sequences, probe_states, calib_poses, comp_meta):
    """``truth/truth.json``: everything the world knows that the pipeline must find."""
    cam, cam_p = config.ar_camera, config.probe_camera
    boxes = w["boxes"]
    return {
        "note": "Ground truth of the stand-in world. The pipeline never reads this folder.",
        "generator": f"ar-relight {__version__}", "seed": config.seed,
        "lighting_states": [dict(s.to_dict(), env=f"env_{s.name}.exr",
                                 **({"probe_view_env": f"env_{s.name}_probe_view.exr"}
                                    if config.probe_at is not None and config.probe_at[2] > 0
                                    else {}))
                            for s in w["states"]],
        "change_frame": config.change_frame, "change_time_s": config.change_frame / config.fps,
        "frame_state": [0 if i < config.change_frame else 1 for i in range(config.n_frames)],
        "ar_camera": cam.to_dict(), "probe_camera": cam_p.to_dict(),
        "ar_poses_T_cam_world": [p.tolist() for p in w["poses"]],
        "occluder": [None if b is None else {"centre": b[0].tolist(), "half_size": b[1].tolist()}
                     for b in boxes],
        "away_frames": list(config.away_frames),
        "probe_sequences": [{"id": p.id, "state": state}
                            for p, state in zip(probe_sequences, probe_states, strict=True)],
        "calibration_poses_T_cam_world": calib_poses,
        "object": _object_entry(config, w),
        "ar_exposure_actual_s": [float(t) for t in w["ar_actual_s"]],
        "ar_exposure_steps": [{"frame": int(f), "factor": float(k), "announced": bool(a)}
                              for f, k, a in config.ar_exposure_steps],
        "camera_scale": _camera_scales(config, w),
        "probe_at_m": None if config.probe_at is None else list(config.probe_at),
        "truth_eye_m": None if config.truth_eye is None else list(config.truth_eye),
        "composites": comp_meta,
        "table": {"albedo": list(config.table_albedo),
                  "extent_m": [list(r) for r in TABLE_EXTENT_M], "height_m": 0.0},
        "board_albedo": {"white": config.board_white, "black": config.board_black},
        "render": _render_entry(config),
    }


def _write_true_responses(config, staging):
    """Each camera's true inverse response, ``truth/response_NAME.csv``."""
    for name, camera in (("ar", config.ar_camera), ("probe", config.probe_camera)):
        table = camera.sensor.response.inverse_table()
        lines = ["z,r,g,b"] + [f"{z},{r:.9g},{g:.9g},{b:.9g}" for z, (r, g, b) in
                               enumerate(table)]
        with atomic_path(staging / "truth" / f"response_{name}.csv") as tmp:
            tmp.write_text("\n".join(lines) + "\n")


def world_setup(config):
    """What the generator and the truth re-render share, all deterministic from the config:
    lighting states, the maps the scene is lit by (``envs``, seen from ``truth_eye``) and the
    probe sees (``probe_envs``, from ``probe_at``; the same list when both are the origin),
    the AR camera's poses, occluder boxes, auto exposures, the object and its placement."""
    states = config.lights
    envs = [render_room(s, config.env_height, config.env_supersample, eye=config.truth_eye)
            for s in states]
    if config.probe_at is None and config.truth_eye is None:
        probe_envs = envs
    else:
        probe_envs = [render_room(s, config.env_height, config.env_supersample,
                                  eye=config.probe_at) for s in states]
    exposures = [_auto_exposure(config, env) for env in envs]
    actual, reported = config.ar_exposures(exposures)
    return {"states": states, "envs": envs, "probe_envs": probe_envs,
            "tables": [TableTop(config.board, config, env) for env in envs],
            "poses": ar_trajectory(config, _rng(config, _TRAJ)),
            "boxes": occluder_boxes(config),
            "exposures": exposures, "ar_actual_s": actual, "ar_reported_s": reported,
            "mesh": world_object(config),
            "placement": np.asarray(config.placement, float)}


def _renderers(config, w):
    renderers = [TabletopRenderer(env, config.board, config) for env in w["envs"]]
    for r in renderers:
        r.set_object(w["mesh"], w["placement"])
    return renderers


def _object_entry(config, w):
    mesh = w["mesh"]
    how = (f"ar_relight.objects.demo_object({mesh.name!r})" if config.object_mesh is None
           else f"the mesh file {config.object_mesh}")
    entry = {"name": mesh.name, "vertices": len(mesh.vertices), "albedo": list(mesh.albedo),
             "translation_world_m": w["placement"].tolist(),
             "placement_xy_m": w["placement"][:2].tolist(), "how_to_make": how}
    if config.object_mesh is not None:  # how the file was read: replay it with these flags
        imp = config.mesh_import
        entry["import"] = {"up": imp.up, "units": imp.units, "scale": imp.scale,
                           "fit_m": imp.fit_m, "keep_origin": imp.keep_origin}
    return entry


def _camera_scales(config, w):
    """Per AR frame, the true per-channel scale (n_frames, 3) from the probe's radiance units
    to the AR camera's as the manifest's exposures read them: AR signal per unit radiance at
    its actual exposure over its reported one, divided by the probe's per second."""
    ar, probe = config.ar_camera.sensor, config.probe_camera.sensor
    per_s = probe.signal_per_radiance(1.0)
    return [(ar.signal_per_radiance(a) / r / per_s).tolist()
            for a, r in zip(w["ar_actual_s"], w["ar_reported_s"], strict=True)]


def _render_entry(config):
    return {"renderer": "Mitsuba 3 scalar_rgb, path tracer", "spp": config.spp,
            "render_scale": config.render_scale, "max_depth": config.max_depth,
            "env_height": config.env_height, "env_supersample": config.env_supersample,
            "probe_supersample": config.probe_supersample,
            "truth": {"object_spp": config.truth_spp, "object_renders": config.truth_renders,
                      "shadow_spp": config.truth_shadow_spp,
                      "shadow_renders": config.truth_shadow_renders,
                      "max_depth": config.truth_max_depth, "budget_spp": config.budget_spp,
                      "direct_max_depth": 2}}


def truth_composites(config, w, renderers, truth_dir):
    """Render and write every truth frame (``world.truth``); returns their truth entries."""
    cam = config.ar_camera
    out = []
    for i in progress(_composite_frames(config, w["boxes"]), desc="truth frames",
                      unit="frame"):
        s = 0 if i < config.change_frame else 1
        pose = w["poses"][i]
        seed = _mitsuba_seed(config, _AR_NOISE, i)
        crop, cover = truth_crop(renderers[s], pose, cam, seed)
        n_seeds = max(config.truth_renders, config.truth_shadow_renders)
        seeds = [_mitsuba_seed(config, _TRUTH, 16 * i + k) for k in range(n_seeds)]
        renders = render_truth(renderers[s], pose, cam, seeds, crop, cover, config)
        bx, by, bw, bh = renders["object_box"]
        comp = cam.sensor.expose(renders["radiance"][by:by + bh, bx:bx + bw],
                                 w["ar_actual_s"][i], _rng(config, _AR_NOISE, i))
        entry = write_truth_frame(Path(truth_dir), i, crop, cover, renders, comp,
                                  {"object": config.truth_spp * config.truth_renders,
                                   "shadow": config.truth_shadow_spp
                                   * config.truth_shadow_renders, "budget": config.budget_spp})
        entry["state"] = s
        entry["signal_per_radiance"] = cam.sensor.signal_per_radiance(
            w["ar_actual_s"][i]).tolist()
        log.info("truth frame %d: crop %s, noise object %.2f %%, shadow %s", i, crop,
                 100 * (entry["noise"]["object_rel"] or 0),
                 "–" if entry["noise"]["shadow_rel"] is None
                 else f"{100 * entry['noise']['shadow_rel']:.2f} %")
        out.append(entry)
    return out


def refine_truth(config, recording_dir, max_noise):
    """Average more renders into the object's pixels of every truth frame whose measured noise
    is above ``max_noise`` (relative, per pixel), enough to bring it below: with n renders
    averaged at noise s, m more give s * sqrt(n / (n + m)). The new renders' own spread is
    measured and the stored noise combined from both. Returns {frame: (old, new noise)}."""
    import json

    from ar_relight.core.imageio import read_exr

    check_samples(config)
    truth_dir = Path(recording_dir) / "truth"
    meta_path = truth_dir / "truth.json"
    meta = json.loads(meta_path.read_text())
    w = world_setup(config)
    renderers = _renderers(config, w)
    done = {}
    try:
        for c in meta["composites"]:
            s0 = c["noise"]["object_rel"]
            if s0 is None or s0 <= max_noise:
                continue
            i, n0 = c["frame"], c["spp"]["object"] // config.truth_spp
            m = max(2, int(np.ceil(n0 * (s0 ** 2 / max_noise ** 2 - 1) * 1.1)))
            x, y, cw, ch = c["crop_xywh"]
            bx, by, bw, bh = c["object_box_xywh"]
            seeds = [_mitsuba_seed(config, _TRUTH, 16 * i + k) for k in range(n0, n0 + m)]
            new = np.stack([renderers[c["state"]].render(
                w["poses"][i], config.ar_camera, sd, with_object=True,
                crop=(x + bx, y + by, bw, bh), spp=config.truth_spp,
                max_depth=config.truth_max_depth) for sd in seeds])
            path = truth_dir / c["radiance"]
            old = read_exr(path)
            full = read_image8(truth_dir / c["object_coverage"])
            cover = (full[..., 0] if full.ndim == 3 else full)[y:y + ch, x:x + cw] / 255.0
            s_new = truth_noise(new, new[:0], new[:0], cover, (bx, by, bw, bh))["object_rel"]
            merged = old.copy()
            box = (slice(by, by + bh), slice(bx, bx + bw))
            merged[box] = (n0 * old[box] + m * new.mean(axis=0)) / (n0 + m)
            merged = np.where((cover > 0)[..., None], merged, 0.0)
            write_exr(path, merged.astype(np.float32), half=True)
            s1 = float(np.hypot(n0 * s0, m * s_new) / (n0 + m))
            c["spp"]["object"] = (n0 + m) * config.truth_spp
            c["noise"]["object_rel"] = s1
            done[i] = (s0, s1)
            log.info("truth frame %d: %d more renders, object noise %.2f %% -> %.2f %%", i, m,
                     100 * s0, 100 * s1)
    finally:
        for r in renderers:
            r.close()
    write_json(meta_path, meta)
    return done


def check_samples(config):
    """Mitsuba's low-discrepancy sampler rounds a sample count that is not a power of 4 (and
    says so only in its log): refuse one, naming the setting."""
    if config.sampler != "ldsampler":
        return
    for name in ("spp", "truth_spp", "truth_shadow_spp", "budget_spp"):
        n = getattr(config, name)
        if n < 1 or 4 ** round(np.log(n) / np.log(4)) != n:
            raise InputError(name, f"the low-discrepancy sampler needs a power of 4, got {n}")


def make_truth(config, recording_dir):
    """Render the truth composites of an existing recording of ``config`` again, replacing
    its ``truth/composites`` and their entries in ``truth.json`` (everything else of the
    recording is left as it is: its frames are what the config makes). Returns a summary."""
    import json

    t0 = time.perf_counter()
    check_samples(config)
    truth_dir = Path(recording_dir) / "truth"
    meta_path = truth_dir / "truth.json"
    if not meta_path.is_file():
        raise InputError(recording_dir, "has no truth/truth.json: make the whole recording")
    meta = json.loads(meta_path.read_text())
    w = world_setup(config)
    if not np.allclose(np.asarray(meta["ar_poses_T_cam_world"]), w["poses"], atol=1e-9):
        raise InputError(meta_path, f"its camera poses are not those the '{config.name}' "
                                    f"world (seed {config.seed}) makes")
    staging = truth_dir / ".composites.partial"
    if staging.exists():
        shutil.rmtree(staging)
    (staging / "composites").mkdir(parents=True)
    renderers = _renderers(config, w)
    try:
        entries = truth_composites(config, w, renderers, staging)
    finally:
        for r in renderers:
            r.close()
    old = truth_dir / "composites"
    if old.exists():
        shutil.rmtree(old)
    (staging / "composites").rename(old)
    staging.rmdir()
    meta.update(composites=entries, object=_object_entry(config, w),
                render=_render_entry(config))
    write_json(meta_path, meta)
    return {"recording": str(recording_dir), "composites": len(entries),
            "seconds": time.perf_counter() - t0}


def _relpath(target, start):
    return os.path.relpath(Path(target).resolve(), Path(start).resolve())


def write_response_bracket(config, renderer, pose, folder):
    """Render the AR camera's static response bracket into ``folder/response/ar/``.

    One view of the board (the first frame's pose, lighting state 0) exposed at every
    ``config.response_exposures_s``; the longest exposures clip the table and the board's
    white, which is what fixes the recovered curve's scale at the clip point. Returns the
    frames (ExposureFrame, paths relative to ``folder``).
    """
    cam = config.ar_camera
    rad = renderer.render(pose, cam, _mitsuba_seed(config, _RESPONSE_NOISE, 0))
    frames = []
    for e, exposure in enumerate(config.response_exposures_s):
        rel = f"response/ar/e{e}.png"
        write_image8(Path(folder) / rel, cam.sensor.expose(rad, exposure,
                                                           _rng(config, _RESPONSE_NOISE, e)))
        frames.append(ExposureFrame(Path(rel), exposure, -10.0 + e))
    return tuple(frames)
