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
    REC709_LUMINANCE,
    pixel_directions,
    pixel_solid_angles,
    to_file,
)
from ar_relight.core.errors import InputError
from ar_relight.core.imageio import write_exr, write_image8
from ar_relight.core.progress import progress
from ar_relight.core.recording import (
    ARFrame,
    CalibrationSequence,
    ExposureFrame,
    ProbeSequence,
    ProbeView,
    write_manifest,
)
from ar_relight.objects import demo_object
from ar_relight.tracking.calibrate import calibrate_charuco
from ar_relight.world.geometry import look_at, pixel_rays, project
from ar_relight.world.mitsuba_render import TABLE_EXTENT_M, TabletopRenderer
from ar_relight.world.probe import rig_angles, view_radiance
from ar_relight.world.room import default_states, render_room
from ar_relight.world.trajectory import ar_trajectory, occluder_boxes

log = logging.getLogger(__name__)

# Random stream ids, one per use, so adding a stream never shifts another.
_PROBE_NOISE, _AR_NOISE, _TRAJ, _CALIB_POSES, _CALIB_NOISE, _RESPONSE_NOISE = range(6)


def _rng(config, stream, index=0):
    return np.random.default_rng([config.seed, stream, index])


def _mitsuba_seed(config, stream, index):
    return int(np.random.default_rng([config.seed, 100 + stream, index]).integers(1 << 30))


def upper_irradiance(env):
    """Irradiance on an upward-facing plane from the upper hemisphere, (3,)."""
    h = env.shape[0]
    cos = np.clip(pixel_directions(h)[..., 2], 0, None)
    return np.einsum("hw,hwc->c", cos * pixel_solid_angles(h), env)


def _auto_exposure(config, env):
    """Exposure time (s) putting the table's radiance at the target linear signal."""
    table = np.mean(config.table_albedo) / np.pi * upper_irradiance(env).mean()
    return float(config.ar_target_exposure / table)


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
    """Frames with the board in view and unoccluded, spread evenly over the session."""
    a0, a1 = config.away_frames
    ok = [i for i in range(config.n_frames) if boxes[i] is None and not a0 <= i < a1]
    idx = np.linspace(0, len(ok) - 1, min(config.n_composites, len(ok))).round().astype(int)
    return [ok[i] for i in idx]


def _shadow_ratio(rad, rad_o, cover):
    """Radiance with the object over radiance without it, (H, W) in [0, 1]; 1 on the object.

    Both renders share the sampler seed, so paths that never meet the object are identical
    and the ratio is exactly 1 there: the shadow is where it is below 1."""
    lum = REC709_LUMINANCE
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(rad @ lum > 0, (rad_o @ lum) / (rad @ lum), 1.0)
    return np.where(cover > 0, 1.0, np.clip(ratio, 0.0, 1.0))


def _write_composite(truth_dir, i, comp, cover, ratio, margin=16):
    """Write the truth composite cropped to the object and its shadow (plus ``margin`` px),
    with full-frame object coverage and shadow ratio images; return its truth entry."""
    h, w = cover.shape
    ys, xs = np.nonzero((cover > 0) | (ratio < 0.98))
    x0, y0 = max(int(xs.min()) - margin, 0), max(int(ys.min()) - margin, 0)
    x1, y1 = min(int(xs.max()) + margin + 1, w), min(int(ys.max()) + margin + 1, h)
    name = f"composites/frame_{i:04d}"
    write_image8(truth_dir / f"{name}.png", np.ascontiguousarray(comp[y0:y1, x0:x1]))
    for suffix, img in (("coverage", cover), ("shadow", ratio)):
        write_image8(truth_dir / f"{name}_{suffix}.png",
                     np.clip(np.rint(img * 255), 0, 255).astype(np.uint8))
    return {"frame": i, "file": f"{name}.png", "crop_xywh": [x0, y0, x1 - x0, y1 - y0],
            "object_coverage": f"{name}_coverage.png", "shadow_ratio": f"{name}_shadow.png"}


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
    if config.sampler == "ldsampler" and config.spp not in (1, 4, 16, 64, 256):
        raise InputError("spp", f"the low-discrepancy sampler needs a power of 4, got "
                                f"{config.spp}")
    out = Path(out_dir)
    staging = out.with_name(f".{out.name}.partial")
    if staging.exists():
        shutil.rmtree(staging)
    (staging / "truth").mkdir(parents=True)
    calibration_dir = Path(calibration_dir)
    timings = {}

    # Lighting states, the truth of the room.
    t0 = time.perf_counter()
    states = default_states()
    envs = [render_room(s, config.env_height, config.env_supersample) for s in states]
    for s, env in zip(states, envs, strict=True):
        write_exr(staging / "truth" / f"env_{s.name}.exr", to_file(env))  # files run clockwise
    timings["room_s"] = time.perf_counter() - t0

    # Probe sequences: one per lighting state, the second right after the change.
    t0 = time.perf_counter()
    cam_p = config.probe_camera
    views = rig_angles(config.probe_yaw_steps, config.probe_pitch_deg)
    change_t = config.change_frame / config.fps
    n_probe = len(views) * len(config.probe_exposures_s)
    starts = [-(n_probe + 6) * config.probe_frame_interval_s, change_t + 0.1]
    probe_sequences, probe_states = [], []
    rays = pixel_rays(cam_p.K, cam_p.dist, cam_p.width, cam_p.height, config.probe_supersample)
    for s, (state, env) in enumerate(zip(states, envs, strict=True)):
        seq_id = f"seq_{s:03d}"
        rng = _rng(config, _PROBE_NOISE, s)
        t = starts[s]
        seq_views = []
        for v, (yaw, pitch) in enumerate(progress(views, desc=f"probe {state.name}")):
            rad = view_radiance(env, cam_p, yaw, pitch, config.probe_supersample, rays)
            frames = []
            for e, exposure in enumerate(config.probe_exposures_s):
                rel = f"probe/{seq_id}/v{v:02d}_e{e}.jpg"
                write_image8(staging / rel, cam_p.sensor.expose(rad, exposure, rng))
                frames.append(ExposureFrame(Path(rel), exposure, round(t, 6)))
                t += config.probe_frame_interval_s
            seq_views.append(ProbeView(yaw, pitch, tuple(frames)))
        probe_sequences.append(ProbeSequence(seq_id, tuple(seq_views)))
        probe_states.append(state.name)
    timings["probe_s"] = time.perf_counter() - t0

    # AR session, rendered by Mitsuba; the light changes at change_frame.
    t0 = time.perf_counter()
    cam = config.ar_camera
    poses = ar_trajectory(config, _rng(config, _TRAJ))
    boxes = occluder_boxes(config)
    composites = _composite_frames(config, boxes)
    mesh = demo_object(config.object_name)
    bw, bh = config.board.size_m
    placement = np.array([bw / 2, -bh / 2, 0.0])
    exposures = [_auto_exposure(config, env) for env in envs]
    renderers = [TabletopRenderer(env, config.board, config) for env in envs]
    for r in renderers:
        r.set_object(mesh, placement)
    frames, frame_meta, comp_meta = [], [], []
    for i in progress(range(config.n_frames), desc="AR frames", unit="frame"):
        s = 0 if i < config.change_frame else 1
        seed = _mitsuba_seed(config, _AR_NOISE, i)
        rad = renderers[s].render(poses[i], cam, seed, occluder=boxes[i])
        frames.append(cam.sensor.expose(rad, exposures[s], _rng(config, _AR_NOISE, i)))
        frame_meta.append(ARFrame(i, round(i / config.fps, 6), exposures[s]))
        if i in composites:
            rad_o = renderers[s].render(poses[i], cam, seed, with_object=True)
            comp = cam.sensor.expose(rad_o, exposures[s], _rng(config, _AR_NOISE, i))
            cover = renderers[s].render(poses[i], cam, seed, coverage_only=True)
            comp_meta.append(_write_composite(staging / "truth", i, comp, cover,
                                              _shadow_ratio(rad, rad_o, cover)))
    _write_video(staging / "ar" / "frames.avi", frames, config.fps, config.video_quality)
    timings["ar_s"] = time.perf_counter() - t0

    # Calibration sequences and the AR camera's response bracket.
    t0 = time.perf_counter()
    cboard = config.calibration_board
    calib_renderer = TabletopRenderer(envs[0], cboard, config)
    calib_seqs, calib_poses = [], {}
    for c, (camera, n, dist) in enumerate([
            (cam, config.n_calibration_ar, config.calibration_distance_ar_m),
            (cam_p, config.n_calibration_probe, config.calibration_distance_probe_m)]):
        rel_images = []
        cposes = _calibration_poses(_rng(config, _CALIB_POSES, c), n, cboard, camera, dist)
        for k, pose in enumerate(progress(cposes, desc=f"calibration {camera.name}")):
            rad = calib_renderer.render(pose, camera, _mitsuba_seed(config, _CALIB_NOISE,
                                                                    100 * c + k))
            img = camera.sensor.expose(rad, exposures[0], _rng(config, _CALIB_NOISE, 100 * c + k))
            rel = f"calibration/{camera.name}/img_{k:03d}.jpg"
            write_image8(staging / rel, img, jpeg_quality=90)
            rel_images.append(rel)
        calib_seqs.append(CalibrationSequence(camera.name, cboard, tuple(rel_images)))
        calib_poses[camera.name] = [p.tolist() for p in cposes]
    calib_renderer.close()
    response_frames = write_response_bracket(config, renderers[0], poses[0], staging)
    for r in renderers:
        r.close()
    timings["calibration_render_s"] = time.perf_counter() - t0

    # Calibrate both cameras from their images with the project's own calibration code.
    t0 = time.perf_counter()
    calib_files, calib_report = {}, {}
    for seq, model in zip(calib_seqs, ("k1k2p1p2k3", "k1k2"), strict=True):
        result = calibrate_charuco([staging / p for p in seq.images], cboard, model)
        path = calibration_dir / f"{config.name}_{seq.camera}.yml"
        write_calibration(path, result.calibration)
        calib_files[seq.camera] = path
        calib_report[seq.camera] = {"rms_px": result.rms_px, "images_used": len(result.used)}
    timings["calibrate_s"] = time.perf_counter() - t0

    truth = {
        "note": "Ground truth of the stand-in world. The pipeline never reads this folder.",
        "generator": f"ar-relight {__version__}", "seed": config.seed,
        "lighting_states": [dict(s.to_dict(), env=f"env_{s.name}.exr") for s in states],
        "change_frame": config.change_frame, "change_time_s": change_t,
        "frame_state": [0 if i < config.change_frame else 1 for i in range(config.n_frames)],
        "ar_camera": cam.to_dict(), "probe_camera": cam_p.to_dict(),
        "ar_poses_T_cam_world": [p.tolist() for p in poses],
        "occluder": [None if b is None else {"centre": b[0].tolist(), "half_size": b[1].tolist()}
                     for b in boxes],
        "away_frames": list(config.away_frames),
        "probe_sequences": [{"id": p.id, "state": state}
                            for p, state in zip(probe_sequences, probe_states, strict=True)],
        "calibration_poses_T_cam_world": calib_poses,
        "object": {"name": mesh.name, "vertices": len(mesh.vertices), "albedo": list(mesh.albedo),
                   "translation_world_m": placement.tolist(),
                   "how_to_make": f"ar_relight.objects.demo_object({mesh.name!r})"},
        "composites": comp_meta,
        "table": {"albedo": list(config.table_albedo),
                  "extent_m": [list(r) for r in TABLE_EXTENT_M], "height_m": 0.0},
        "board_albedo": {"white": config.board_white, "black": config.board_black},
        "render": {"renderer": "Mitsuba 3 scalar_rgb, path tracer", "spp": config.spp,
                   "render_scale": config.render_scale, "max_depth": config.max_depth,
                   "env_height": config.env_height, "env_supersample": config.env_supersample,
                   "probe_supersample": config.probe_supersample},
    }
    for name, camera in (("ar", cam), ("probe", cam_p)):
        table = camera.sensor.response.inverse_table()
        lines = ["z,r,g,b"] + [f"{z},{r:.9g},{g:.9g},{b:.9g}" for z, (r, g, b) in
                               enumerate(table)]
        with atomic_path(staging / "truth" / f"response_{name}.csv") as tmp:
            tmp.write_text("\n".join(lines) + "\n")
    write_json(staging / "truth" / "truth.json", truth)

    # Calibration paths relative to the final folder, which staging becomes (same parent).
    rel_calib = {k: _relpath(v, out) for k, v in calib_files.items()}
    write_manifest(
        staging, name=config.name, board=config.board,
        created_by=f"ar-relight {__version__} make-recordings (seed {config.seed})",
        ar_calibration=rel_calib["ar"], ar_video="ar/frames.avi", ar_frames=frame_meta,
        probe_calibration=rel_calib["probe"], probe_sequences=probe_sequences,
        calibration_sequences=calib_seqs, response_sequences={"ar": response_frames},
        truth="truth")
    if out.exists():
        shutil.rmtree(out)
    staging.rename(out)
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    timings["total_s"] = time.perf_counter() - t_start
    return {"recording": str(out), "frames": config.n_frames, "probe_frames": 2 * n_probe,
            "composites": len(comp_meta), "bytes": size, "calibration": calib_report,
            "timings": timings}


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
