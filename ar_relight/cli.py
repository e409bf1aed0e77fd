"""The ``ar-relight`` command line: one entry point, a subcommand per job.

User errors (bad arguments, missing or malformed files) print one line naming the argument or
file and exit with status 2; they never show a traceback. ``--verbose`` turns on logging.
"""

import argparse
import json
import logging
import math
import os
import signal
import sys
import threading
from pathlib import Path

from ar_relight import __version__
from ar_relight.core.errors import ArRelightError, InputError, ParameterError

log = logging.getLogger("ar_relight")

class _Parser(argparse.ArgumentParser):
    def error(self, message):
        # One line, exit status 2, as for every other user error.
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def _number(text):
    """A float flag's value: NaN and Inf are refused here, for every such flag."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


# Library parameters whose flag has another name (the rest are their own flag, dashed).
_FLAG_OF = {"placement": "at", "hold_s": "hold", "keep": "light_coeffs", "k": "light_coeffs",
            "order": "light_coeffs", "height": "size", "max_hole_fraction": "max_hole",
            "exposure_s": "exposure", "method": "response_method"}


def _as_flag(error, parser):
    """A library's :class:`ParameterError` under the flag of ``parser`` that set it, when the
    value came from one (the library names its own parameters, the CLI its flags): the flag
    of the same name, else the one ``_FLAG_OF`` names."""
    flags = {a.dest: a.option_strings[-1] for a in parser._actions if a.option_strings}
    for dest in (error.what, _FLAG_OF.get(error.what)):
        if dest in flags:
            return InputError(flags[dest], error.problem)
    return error


def _check_outputs(*targets, folder=None, flag="--out"):
    """Every file a command will write, checked before any work: a folder in the way, a file
    where its folder should be, a folder that cannot be written (``core.atomic``). ``folder``:
    the output folder the ``targets`` (names) go into."""
    from ar_relight.core.atomic import check_folder, check_target

    if folder is not None:
        check_folder(folder, flag)
        targets = [Path(folder) / t for t in targets]
    for t in targets:
        if t is not None:
            check_target(t, flag)


def _add_param(parser, param, owner=None, flag=None, given_only=True):
    """A flag for a declared parameter: its name, type, metavar and help from the
    declaration. Its default is None ("not given", the declaration fills it in where the
    value is checked) unless ``given_only`` is False."""
    text = param.help_text()
    kind = {float: _number, int: int, str: str}[param.kind]
    parser.add_argument(flag or param.flag, type=kind, choices=param.choices or None,
                        default=None if given_only else param.default,
                        metavar=param.metavar, help=f"{owner}: {text}" if owner else text)


def _add_method_args(parser, live=False):
    """``--method``, ``--light-coeffs`` and every method's own settings as flags, from the
    registry (a setting several methods share is one flag); ``live``: for replay and live,
    whose help names only the methods that can follow a changing light."""
    from ar_relight.relight.methods import METHODS

    shown = [m for m in METHODS.values() if not (live and m.not_live)]
    parser.add_argument("--method", default="paper", choices=tuple(METHODS), help="; ".join(
        f"{m.name}: {m.summary}" for m in shown) + " (default paper)")
    parser.add_argument("--light-coeffs", type=int, metavar="K", help="lighting "
                        "coefficients: " + "; ".join(f"{m.name}: {m.light_coeffs.meaning}"
                                                     for m in shown if m.light_coeffs))
    seen = {}
    for m in shown:
        for prm in _cli_params(m):
            seen.setdefault(prm.name, (prm, []))[1].append(m.name)
    for prm, owners in seen.values():
        _add_param(parser, prm, ", ".join(owners))


def _parse_board(text):
    """'charuco:DICT_4X4_100:9x6:0.03:0.022' → BoardSpec."""
    from ar_relight.core.board import parse_board_spec

    return parse_board_spec(text, "--board")


def _cmd_calibrate(args):
    from ar_relight.core.calibration import check_calibration_path, write_calibration
    from ar_relight.core.recording import MANIFEST, load_recording
    from ar_relight.tracking.calibrate import calibrate_charuco

    check_calibration_path(args.out)  # .yml or .yaml, before any image is read
    _check_outputs(args.out)
    source = Path(args.source)
    if (source / MANIFEST).is_file():
        rec = load_recording(source)
        seqs = [s for s in rec.calibration_sequences if s.camera == args.camera]
        if not seqs:
            cams = sorted({s.camera for s in rec.calibration_sequences}) or ["none"]
            raise InputError("--camera", f"recording {source} has no calibration sequence "
                                         f"for {args.camera!r} (has: {', '.join(cams)})")
        images, board = list(seqs[0].images), seqs[0].board
    elif source.is_dir():
        if args.board is None:
            raise InputError("--board", f"needed when {source} is a folder of images")
        board = _parse_board(args.board)
        images = sorted(p for p in source.iterdir()
                        if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp", ".tif"))
        if not images:
            raise InputError(source, "no images (.png, .jpg, .bmp, .tif) in this folder")
    else:
        raise InputError(source, "not a recording or a folder of images")
    result = calibrate_charuco(images, board, args.dist_model)
    write_calibration(args.out, result.calibration)
    c = result.calibration
    print(f"calibrated from {len(result.used)} of {len(images)} images "
          f"({len(result.skipped)} without enough corners): RMS reprojection error "
          f"{result.rms_px:.3f} px; fx {c.fx:.2f}, fy {c.fy:.2f}, principal point "
          f"({c.principal_point[0]:.2f}, {c.principal_point[1]:.2f}) → {args.out}")
    return 0


def _cmd_board(args):
    from ar_relight.core.board import DEFAULT_BOARD
    from ar_relight.tracking.printable import check_board_path, write_board

    board = DEFAULT_BOARD if args.board is None else _parse_board(args.board)
    check_board_path(args.out)  # .png or .pdf, writable: before the board is drawn
    info = write_board(args.out, board, args.dpi, args.margin_mm)
    print(f"board {board.spec}: {info.board_mm[0]:.1f} x {info.board_mm[1]:.1f} mm on a "
          f"{info.page_mm[0]:.1f} x {info.page_mm[1]:.1f} mm page at {info.dpi} dpi "
          f"({info.pixels[0]}x{info.pixels[1]} px); print at actual size → {args.out}")
    return 0


def _cmd_calibrate_response(args):
    """A live UVC camera's inverse response (``capture.device.calibrate_response``): a UVC
    webcam whose driver exposes manual exposure (V4L2 ``auto_exposure`` and
    ``exposure_time_absolute``; DirectShow/Media Foundation exposure), pointed at a static
    scene with bright and dark parts; written as recordings store responses."""
    from ar_relight.capture.device import (
        MAINS,
        calibrate_response,
        lock_white_balance,
        open_camera,
    )
    from ar_relight.capture.response import write_response

    _check_outputs(args.out)
    mains = MAINS.check(MAINS.default if args.mains is None else args.mains)
    where = f"camera {args.camera}"
    cap = open_camera(args.camera, where)
    try:
        refused = lock_white_balance(cap, where)
        if refused:
            print(refused, file=sys.stderr)
        response = calibrate_response(cap, where, mains)
    finally:
        cap.release()
    write_response(args.out, response)
    print(f"{where}: response from {len(response.info['times_s'])} exposures "
          f"{response.info['times_s'][0] * 1e3:.3g}..{response.info['times_s'][-1] * 1e3:.3g} "
          f"ms ({response.method}) → {args.out}")
    return 0


def _cmd_make_recordings(args):
    from ar_relight.world.config import WORLDS, WorldConfig
    from ar_relight.world.generate import make_recording, make_truth

    if args.summary:
        _check_outputs(args.summary, flag="--summary")
    if args.small and args.world != "default":
        raise InputError("--small", f"is a small default world; not with --world {args.world}")
    if args.world not in WORLDS:
        raise InputError("--world", f"unknown world {args.world!r}; valid: {', '.join(WORLDS)}")
    config = WorldConfig.small(7 if args.seed is None else args.seed) if args.small else (
        WORLDS[args.world]() if args.seed is None else WORLDS[args.world](seed=args.seed))
    out = Path(args.out or f"recordings/{config.name}")
    if args.refine_noise is not None:
        from ar_relight.world.generate import refine_truth

        if not 0 < args.refine_noise < 1:
            raise InputError("--refine-noise", f"expected a fraction in (0, 1), got "
                                               f"{args.refine_noise}")
        done = refine_truth(config, out, args.refine_noise)
        print(f"{len(done)} truth frames refined: " + ", ".join(
            f"{i}: {a:.2%} -> {b:.2%}" for i, (a, b) in done.items()))
        return 0
    if args.truth_only:
        summary = make_truth(config, out)
        print(f"wrote {summary['composites']} truth frames into {out / 'truth'} in "
              f"{summary['seconds']:.0f} s")
        return 0
    summary = make_recording(config, out, args.calibration_dir)
    if args.summary:
        from ar_relight.core.atomic import write_json

        write_json(args.summary, summary)
    t = summary["timings"]
    print(f"wrote {out}: {summary['frames']} AR frames, {summary['probe_frames']} probe frames, "
          f"{summary['composites']} ground-truth composites, {summary['bytes'] / 1e6:.1f} MB, "
          f"in {t['total_s']:.0f} s")
    for cam, rep in summary["calibration"].items():
        print(f"  {cam} camera calibrated: RMS {rep['rms_px']:.3f} px from "
              f"{rep['images_used']} images")
    log.info("timings: %s", json.dumps(t))
    return 0


def _parse_albedo(text):
    """'R,G,B' in [0, 1] → list, or None."""
    if text is None:
        return None
    try:
        albedo = [float(v) for v in text.split(",")]
    except ValueError:
        albedo = []
    if len(albedo) != 3 or not all(0 <= a <= 1 for a in albedo):
        raise InputError("--albedo", f"expected R,G,B in [0, 1], got {text!r}")
    return albedo


def _cmd_precompute(args):
    from ar_relight.core.hemisphere import check_resolution
    from ar_relight.prt.mesh import load_mesh
    from ar_relight.prt.precompute import precompute

    if args.out:
        _check_outputs(args.out)
    albedo = _parse_albedo(args.albedo)
    check_resolution(args.res)
    mesh = load_mesh(args.mesh, albedo=albedo, res=args.res)
    rep = mesh.report
    print(f"{mesh.name}: {rep['vertices']:,} vertices, {rep['faces']:,} faces "
          f"(merged {rep['merged_vertices']} duplicate vertices, dropped {rep['dropped_faces']} "
          f"degenerate faces and {rep['dropped_isolated_vertices']} isolated vertices, "
          f"{rep['non_manifold_edges']} non-manifold edges; albedo: {rep['albedo_source']})")
    if rep.get("recentred_by_m"):
        print(f"  far from the origin: moved by {rep['recentred_by_m']} (metres) before the "
              f"float32 cast; the transfer's vertices are the moved ones")
    result = precompute(mesh, res=args.res, topk=args.topk,
                        out=Path(args.out) if args.out else None, use_cache=not args.no_cache,
                        workers=args.workers, scheduler=args.scheduler)
    st = result.stats
    if result.from_cache:
        print(f"cached transfer is valid, nothing computed: {result.path}")
        return 0
    if st.get("skipped"):
        print(f"skipped rays: {st['skipped']}")
    print(f"{st['rays']:,} rays in {st['seconds']:.2f} s ({st['rays_per_s'] / 1e6:.1f} M rays/s"
          f"), {st['open_vertices']:,} fully open vertices, {st['coefficients']:,} coefficients, "
          f"{st['bytes_per_vertex']:.0f} bytes/vertex → {result.path}")
    return 0


def _parse_size(text):
    """'256x128' or '256' (the width) → map height."""
    try:
        parts = [int(v) for v in text.lower().split("x")]
    except ValueError:
        parts = []
    if len(parts) == 1:
        parts.append(parts[0] // 2)
    if len(parts) != 2 or parts[0] != 2 * parts[1] or parts[1] < 8:
        raise InputError("--size", f"expected WIDTHxHEIGHT with WIDTH = 2 HEIGHT >= 16 (e.g. "
                                   f"256x128), got {text!r}")
    return parts[1]


def _resolve_sequence(path, sequence_id):
    """PROBE_SEQUENCE argument → (recording, sequence). Accepts a recording folder (with
    --sequence, default its first) or a sequence's frame folder inside a recording."""
    from ar_relight.core.recording import MANIFEST, load_recording

    path = Path(path).resolve()
    root = next((p for p in (path, *path.parents) if (p / MANIFEST).is_file()), None)
    if root is None:
        raise InputError(path, f"not inside a recording (no {MANIFEST} here or above)")
    rec = load_recording(root)
    if sequence_id is None and path != root:
        sequence_id = path.name
    ids = [s.id for s in rec.probe_sequences]
    if sequence_id is None:
        return rec, rec.probe_sequences[0]
    if sequence_id not in ids:
        raise InputError("--sequence", f"no probe sequence {sequence_id!r} in {root}; it has "
                                       f"{', '.join(ids)}")
    return rec, rec.probe_sequences[ids.index(sequence_id)]


def _capture_rig_photos(args, height):
    """``capture PHOTOS... --geometry rig --list LIST --calibration PROBE.yml``: the rig's views
    from loose photos (a list with each photo's rig angles), merged and reprojected exactly as
    a recording's probe sequence is."""
    from ar_relight.capture import MAX_HOLE_FRACTION, ProbeCapture, read_response
    from ar_relight.capture.photos import read_photo_exposures
    from ar_relight.capture.response import recover_response
    from ar_relight.capture.rig_photos import rig_brackets
    from ar_relight.core.calibration import read_calibration
    from ar_relight.envmap import write_envmap, write_preview

    if args.calibration is None:
        raise InputError("--calibration", "the rig needs the probe camera's calibration (.yml, "
                                          "ar-relight calibrate)")
    if args.list is None:
        raise InputError("--list", "the rig needs each photo's view: a list of NAME VALUE "
                                   "YAW_DEG PITCH_DEG")
    calib = read_calibration(args.calibration)
    max_hole = MAX_HOLE_FRACTION if args.max_hole is None else args.max_hole
    response = read_response(args.response) if args.response else None
    exposures = read_photo_exposures(args.probe_sequence, args.list, args.list_times)
    brackets = rig_brackets(exposures)
    if response is None:
        response = recover_response(brackets, args.response_method)
    result = ProbeCapture(calib, response, height, max_hole_fraction=max_hole).capture(
        brackets, f"{args.list}")
    write_envmap(args.out, result.env)
    st = result.stats
    print(f"{len(brackets)} views, {st['frames']} photos (rig) → {2 * height}x{height} map "
          f"{args.out}")
    source = args.response or f"recovered from the photos ({args.response_method})"
    print(f"  response: {source}")
    print(f"  rejected frames (moved): {len(st['rejected_frames'])}; clipped in every exposure "
          f"(lower bound): {st['lower_bound_sphere_fraction']:.3%} of the sphere, "
          f"{st['lower_bound_power_fraction']:.1%} of the map's power; unseen and "
          f"filled: {st['filled_sphere_fraction']:.3%}")
    if args.preview:
        write_preview(args.preview, result.env)
        print(f"  preview: {args.preview}")
    return 0


def _capture_photos(args, height):
    """``capture PHOTOS... --geometry NAME``: one view's bracketed photos → exposures (EXIF
    or a list), aligned, merged with ghosts left out → the geometry's map. Every setting is
    checked before a photo is decoded."""
    import time

    from ar_relight.capture import read_response
    from ar_relight.capture.geometry import GEOMETRIES
    from ar_relight.capture.photos import load_photos, merge_photos, read_photo_exposures
    from ar_relight.envmap import write_envmap, write_preview

    known = ", ".join(GEOMETRIES)
    if args.geometry is None:
        raise InputError("--geometry", f"photos need the probe's geometry: one of {known}")
    if args.geometry not in GEOMETRIES:
        raise InputError("--geometry", f"unknown geometry {args.geometry!r}; known: {known}")
    geom = GEOMETRIES[args.geometry]
    if geom.name == "rig":
        return _capture_rig_photos(args, height)
    own = {p.name for p in geom.params}
    flags = {a.dest: a.option_strings[-1] for a in args.parser._actions if a.option_strings}
    others = {p.name for g in GEOMETRIES.values() for p in g.params} - own
    for name in sorted(others):
        if getattr(args, name, None) is not None:
            raise InputError(flags[name], f"not a setting of geometry {geom.name} (its "
                                          f"settings: {', '.join(sorted(own)) or 'none'})")
    settings = geom.settings({n: getattr(args, n, None) for n in own})
    t0 = time.perf_counter()
    exposures = read_photo_exposures(args.probe_sequence, args.list, args.list_times)
    bracket = load_photos(args.probe_sequence, exposures, align=not args.no_align)
    t1 = time.perf_counter()
    response = read_response(args.response) if args.response and bracket.bits == 8 else None
    merged = merge_photos(bracket, response, ghosts=not args.no_ghosts,
                          response_method=args.response_method)
    t2 = time.perf_counter()
    result = geom.to_envmap(merged.radiance, merged.lower, height, where=bracket.files[0],
                            **settings)
    t3 = time.perf_counter()
    write_envmap(args.out, result.env)
    print(f"{len(bracket.files)} photos ({bracket.bits}-bit), geometry {geom.name} → "
          f"{2 * height}x{height} map {args.out}")
    for e in exposures:
        print(f"    {Path(e.path).name}: {e.time_s:.6g} s" + (
            f" f/{e.f_number:g}" if e.f_number else "") + (f" ISO {e.iso:g}" if e.iso else "")
            + f" → relative {e.relative:.6g} s")
    if args.response and bracket.bits == 8:
        print(f"  response: {args.response}")
    for line in [*exposures.notes, *bracket.notes, *merged.notes, *result.notes]:
        print(f"  {line}")
    print(f"  decode+align {1e3 * (t1 - t0):.0f} ms | merge {1e3 * (t2 - t1):.0f} ms | "
          f"geometry {1e3 * (t3 - t2):.0f} ms")
    if args.preview:
        write_preview(args.preview, result.env)
        print(f"  preview: {args.preview}")
    return 0


def _cmd_capture(args):
    import time

    from ar_relight.capture import MAX_HOLE_FRACTION, ProbeCapture, load_sequence, read_response
    from ar_relight.capture.probe import check_capture
    from ar_relight.capture.response import probe_camera_response
    from ar_relight.core.calibration import read_calibration
    from ar_relight.core.recording import MANIFEST
    from ar_relight.envmap import check_envmap_path, write_envmap, write_preview

    check_envmap_path(args.out)
    _check_outputs(args.out)
    if args.preview:
        _check_outputs(args.preview, flag="--preview")
    height = _parse_size(args.size)
    inputs = args.probe_sequence
    if len(inputs) > 1 or not Path(inputs[0]).is_dir():
        return _capture_photos(args, height)
    if args.geometry not in (None, "rig"):
        raise InputError("--geometry", f"{inputs[0]} is a recording folder (the rig); "
                                       f"--geometry {args.geometry} needs photos")
    max_hole = MAX_HOLE_FRACTION if args.max_hole is None else args.max_hole
    rec, seq = _resolve_sequence(inputs[0], args.sequence)
    calib = read_calibration(rec.probe_calibration)
    where = f"{rec.root / MANIFEST}: probe sequence {seq.id}"
    # Settings, the calibration's image size and the memory at this size, before decoding.
    check_capture(calib, seq, height, max_hole, where)
    t0 = time.perf_counter()
    brackets = load_sequence(seq)
    decode_ms = 1e3 * (time.perf_counter() - t0)
    if args.response:
        response = read_response(args.response)
        source = args.response
    else:
        response, source = probe_camera_response(rec, brackets, args.recover_response,
                                                 args.response_method)
    cap = ProbeCapture(calib, response, height, max_hole_fraction=max_hole)
    result = cap.capture(brackets, where)
    write_envmap(args.out, result.env)
    st, tm = result.stats, result.timings_ms
    print(f"{seq.id}: {st['views']} views, {st['frames']} frames → {2 * height}x{height} map "
          f"{args.out}")
    print(f"  response: {source}")
    print(f"  decode {decode_ms:.0f} ms | operator {tm['operator_ms']:.0f} ms (once per rig) | "
          f"consistency {tm['consistency_ms']:.0f} ms | merge {tm['merge_ms']:.0f} ms | "
          f"reprojection+blend {tm['reproject_blend_ms']:.0f} ms")
    print(f"  rejected frames (moved): {len(st['rejected_frames'])}; clipped in every exposure "
          f"(lower bound): {st['lower_bound_sphere_fraction']:.3%} of the sphere, "
          f"{st['lower_bound_power_fraction']:.1%} of the map's power; unseen and "
          f"filled: {st['filled_sphere_fraction']:.3%}")
    for f in st["rejected_frames"]:
        print(f"    left out: {f}")
    print(f"  empty views (black or clipped in every exposure): {len(st['empty_views'])}")
    for e in st["empty_views"]:
        print(f"    {e['kind']}: view {e['view']} ({e['file']})")
    if args.preview:
        write_preview(args.preview, result.env)
        print(f"  preview: {args.preview}")
    return 0


def _method_settings(args, m):
    """The settings of method ``m`` given as flags, checked by its declaration; a flag of
    another method's setting is refused, naming the ones this method has."""
    from ar_relight.relight.methods import METHODS

    own = {p.name for p in m.params}
    flags = {p.name: p for meth in METHODS.values() for p in _cli_params(meth)}
    given = {name: getattr(args, name) for name in flags if getattr(args, name) is not None}
    for name in given:
        if name not in own:
            valid = [p.flag for p in _cli_params(m)] + (["--light-coeffs"] if m.light_coeffs
                                                        else [])
            raise InputError(flags[name].flag, f"not a setting of method {m.name} (its "
                                               f"settings: {', '.join(valid) or 'none'})")
    return m.settings(args.light_coeffs, **given)


def _cli_params(m):
    """A method's settings that are flags of their own: all but the one a lighting
    coefficient count sets (``--light-coeffs`` sets it, whatever the method calls it)."""
    skip = m.light_coeffs.param if m.light_coeffs else None
    return [p for p in m.params if p.name != skip]


def _cmd_relight(args):
    import time

    import numpy as np

    from ar_relight.core.equirect import REC709_LUMINANCE
    from ar_relight.core.hemisphere import check_resolution
    from ar_relight.envmap import read_envmap
    from ar_relight.lighting.grid import check_grid_memory, check_keep
    from ar_relight.prt.mesh import load_mesh
    from ar_relight.prt.precompute import precompute
    from ar_relight.relight.methods import method
    from ar_relight.relight.result import check_result_path, write_result

    # Every flag is checked before any file is read or transfer computed.
    res = check_resolution(args.res)
    check_result_path(args.out)
    _check_outputs(args.out)
    m = method(args.method)
    settings = _method_settings(args, m)
    if settings.get("keep") is not None:
        check_keep(settings["keep"], res, "light_coeffs")
    if "grid" in settings:  # a grid that cannot fit is refused now, not after precompute
        check_grid_memory(settings["grid"], res, settings["env_height"],
                          settings["subsamples"])
    env = read_envmap(args.env)
    mesh = load_mesh(args.mesh, albedo=_parse_albedo(args.albedo), res=res)
    transfer = None
    if m.needs_transfer:
        result = precompute(mesh, res=res)
        transfer = result.transfer
        print(f"{mesh.name}: {len(mesh.vertices):,} vertices, transfer "
              f"{'from cache' if result.from_cache else 'computed'} ({result.path})")
    t0 = time.perf_counter()
    relighter = m.make(mesh, transfer, None, **settings)
    if not hasattr(relighter, "precompute_s"):
        relighter.precompute_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    lighting = relighter.lighting(env)
    t1 = time.perf_counter()
    radiance = relighter.shade(lighting)
    t2 = time.perf_counter()
    negative = int((radiance < 0).any(axis=1).sum())
    meta = {"method": m.name, "light_coeffs": m.light_coeffs_of(settings),
            "settings": settings, "mesh": str(args.mesh), "env": str(args.env),
            "env_size": list(env.shape[:2]), "res": res, "negative_vertices": negative,
            "recentred_by_m": mesh.report.get("recentred_by_m"),
            "timings_ms": {"lighting": (t1 - t0) * 1e3, "shade": (t2 - t1) * 1e3,
                           "precompute_s": relighter.precompute_s}}
    write_result(args.out, mesh.vertices, mesh.normals, radiance, mesh.albedo, meta,
                 faces=mesh.faces)
    lum = radiance.astype(np.float64) @ REC709_LUMINANCE  # float32 sums overflow near 3e38
    print(f"{m.name}: lighting {meta['timings_ms']['lighting']:.0f} ms, shading "
          f"{meta['timings_ms']['shade']:.0f} ms (one cold call: compiled kernels load and "
          f"buffers fault in; see bench relight for steady state)")
    print(f"  radiance (luminance) min {lum.min():.4g} "
          f"median {np.median(lum):.4g} max {lum.max():.4g}")
    if negative:
        print(f"  {negative} vertices have a negative channel (ringing; not clipped)")
    print(f"wrote {args.out}")
    return 0


def _parse_xy(text, flag):
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(flag, f"expected X,Y in metres, got {text!r}") from None
    return x, y  # finite or not, the options check it


def _parse_xyz(text, flag):
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(flag, f"expected X,Y,Z in metres, got {text!r}") from None
    return x, y, z  # finite or not, the options check it


def _cmd_replay(args):
    from ar_relight.bench.replay import evaluate, truth_frames
    from ar_relight.core.recording import load_recording
    from ar_relight.pipeline import Replay, ReplayOptions, write_outputs
    from ar_relight.sinks import VideoSink

    opts = _scene_options(args, ReplayOptions, max_frames=args.max_frames)
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError("--max-frames", f"expected at least 1, got {args.max_frames}")
    out = Path(args.out)
    _check_outputs(*REPLAY_OUTPUTS, folder=out)
    rec = load_recording(args.recording)
    opts.keep_frames = truth_frames(rec) if not args.no_truth else ()
    replay = Replay(rec, args.mesh, opts)
    print(f"{rec.name}: {len(rec.ar_frames)} frames at {replay.size[0]}x{replay.size[1]}, "
          f"{len(rec.probe_sequences)} probe sequences; {replay.mesh.name} "
          f"{len(replay.vertices):,} vertices; shadow "
          f"{'on' if replay.plane is not None else 'skipped'}; set up in "
          f"{replay.setup_s:.1f} s")
    bar = None
    if sys.stderr.isatty():
        from ar_relight.core.progress import progress

        bar = progress(total=opts.max_frames or len(rec.ar_frames), desc="replay",
                       unit="frame")
    with VideoSink(out / "composite.mp4", replay.fps, replay.size) as sink:
        result = replay.run(sink, on_frame=(lambda i, n: bar.update(1)) if bar else None)
    if bar is not None:
        bar.close()
    ev = None if args.no_truth else evaluate(replay, result)
    write_outputs(result, out, f"ar-relight replay: {rec.name}", truth=result.truth_report)
    s = result.summary
    print(f"  {s['frames_written']} frames in {s['wall_s']:.1f} s ({s['fps']:.1f} fps); "
          f"tracked {s['tracked']}, held {s['held']}, lost {s['lost']}, behind the camera "
          f"{s['behind_camera']}, not decodable {s['decode_failed']}")
    for e in result.lighting:
        if e.get("skipped") or (e.get("superseded") and not e.get("version")):
            print(f"  {e['sequence']}: {e.get('skipped') or 'superseded ' + e['superseded']}")
        elif e.get("version") and str(e.get("reason", "")).startswith("table albedo"):
            print(f"  {_lighting_line(e)} ({e['reason']} found in the frames: the bounce "
                  f"applied again)")
        elif e.get("version"):
            t = e["timings_ms"]
            print(f"  {_lighting_line(e)} (capture {t.get('capture_ms', 0):.0f} ms, lighting "
                  f"{t.get('lighting_ms', 0):.0f} ms, shading {t.get('shade_ms', 0):.0f} ms)")
    if not args.no_truth and ev is None:
        print("  no truth in this recording: no composite error to report")
    if ev:
        def f(key, spec, scale=1.0):  # a value the evaluation could not give is "–"
            v = ev.get(key)
            return "–" if v is None else format(v * scale, spec)

        if "rotation_median_deg" in ev:
            print(f"  pose vs truth ({ev['pose_frames']} frames): rotation median "
                  f"{f('rotation_median_deg', '.3f')} deg, translation median "
                  f"{f('translation_median_m', '.2f', 1e3)} mm")
        if ev.get("light_not_seen"):
            print(f"  truth frames {', '.join(map(str, ev['light_not_seen']))} left out: taken "
                  f"before the probe had seen their light")
        if ev.get("composites"):
            noise = ev.get("truth_noise", {}).get("object_rel")
            print(f"  composite vs truth ({len(ev['composites'])} frames, median): object "
                  f"mean {f('object_mean_rel_median', '+.1%')}, "
                  f"{f('object_rel_rms_median', '.1%')} rel. RMS; shadow "
                  f"{f('shadow_rel_rms_median', '.1%')} rel. RMS (bare frame "
                  f"{f('shadow_bare_rel_rms_median', '.1%')}); PSNR "
                  f"{f('psnr_db_median', '.1f')} dB; truth noise "
                  f"{'–' if noise is None else format(noise, '.1%')}")
        from ar_relight.core.atomic import write_json

        write_json(out / "truth_errors.json", ev)
    _print_written(out / n for n in REPLAY_OUTPUTS)
    return 0


# What replay writes into its --out folder.
REPLAY_OUTPUTS = ("composite.mp4", "frames.csv", "report.html", "truth_errors.json")


def _print_written(paths):
    """Name the files written (a session without frames leaves no video: it is not named)."""
    written = [str(p) for p in paths if Path(p).is_file()]
    print(f"wrote {', '.join(written)}" if written else "wrote nothing")


def _cmd_bench(args):
    from ar_relight.bench import run_benchmark

    out = Path(args.out)
    _check_outputs(folder=out)
    if args.shared_data is None:
        guess = Path(__file__).resolve().parents[1].parent / "shared" / "data"
        args.shared_data = guess if guess.is_dir() else None
    print(run_benchmark(args.name, out, args), end="")
    print(f"(JSON and Markdown in {out})")
    return 0


def _cmd_live(args):

    from ar_relight.pipeline.live import LIVE_STAGES, Live, LiveOptions
    from ar_relight.sinks import VideoSink, WebViewer, write_frames_csv

    if args.duration is not None and not args.duration > 0:
        raise InputError("--duration", f"expected seconds > 0, got {args.duration}")
    board = None if args.board is None else _parse_board(args.board)  # before any camera
    _paper_budget_only(args)
    transfer_coeffs = None if args.transfer_coeffs in (None, "all") else _parse_int(
        args.transfer_coeffs, "--transfer-coeffs")
    record = Path(args.record) if args.record else None
    if record is not None:
        _check_outputs("composite.mp4", "frames.csv", folder=record, flag="--record")
    opts = _scene_options(args, LiveOptions, loop=args.loop, jpeg_quality=args.jpeg_quality,
                          transfer_coeffs=transfer_coeffs, exposure_s=args.exposure,
                          calibration=args.calibration, probe_fallback=args.probe_fallback,
                          keep_history=record is not None, board=board,
                          device_probe=_device_probe_options(args))
    viewer = WebViewer(args.host, args.port, title=f"ar-relight live: {args.mesh}")
    live = Live(args.camera, args.probe, args.mesh, viewer, opts)
    print(f"{live.camera.describe()} {live.size[0]}x{live.size[1]}; probe "
          f"{live.probe.describe()}; {live.object.mesh.name} {len(live.object.vertices):,} "
          f"vertices; shadow {'on' if live.object.plane is not None else 'skipped'}; set up "
          f"in {live.setup_s:.1f} s", flush=True)

    def started():
        print(f"viewer at {viewer.url} (Ctrl-C stops)", flush=True)

    live.on_started = started
    if record is None:
        summary = live.run(duration_s=args.duration)
    else:
        with VideoSink(record / "composite.mp4", live.fps, live.size) as sink:
            summary = live.run(sink, duration_s=args.duration)
        rows = [{**r, "timings_ms": {**r["timings_ms"], "latency": r["latency_ms"]}}
                for r in live.frame_rows]
        write_frames_csv(record / "frames.csv", rows, (*LIVE_STAGES, "latency"))
    g = summary["glass_to_glass_ms"]
    print(f"stopped in {summary['stop_s']:.2f} s: {summary['frames']} frames composited, "
          f"{summary['dropped']} dropped as stale, {summary['sent']} sent; capture to sent "
          + (f"median {g['median']:.0f} ms, p95 {g['p95']:.0f} ms" if g["median"] is not None
             else "-"), flush=True)
    for ev in summary["lighting"]:
        if ev.get("version"):
            print(f"  {_lighting_line(ev, 'sent')}")
    if record is not None:
        _print_written((record / "composite.mp4", record / "frames.csv"))
    return 0


def _add_probe_device_args(p):
    """The flags of a probe camera (``--probe camera:N``): its geometry and settings, the
    mains, its calibration, the bracket's budget, and the rig's driver and views."""
    from ar_relight.capture.device import BRACKET_BUDGET_S, MAINS
    from ar_relight.pipeline.probe_device import PROBE_GEOMETRY, PROBE_REFRESH_S

    _add_param(p, PROBE_GEOMETRY, "probe camera")
    p.add_argument("--probe-set", action="append", metavar="NAME=VALUE",
                   help="probe camera: a setting of its geometry (repeatable), e.g. fov_deg=185 "
                        "or circle=320,240,236")
    _add_param(p, MAINS, "probe camera")
    p.add_argument("--bracket-budget", dest=BRACKET_BUDGET_S.name, type=_number,
                   metavar="S", help=f"probe camera: {BRACKET_BUDGET_S.help_text()}")
    p.add_argument("--probe-calibration", help="probe camera: its calibration (.yml); its "
                   "response is read from beside it (else sRGB is assumed); the rig needs it")
    _add_param(p, PROBE_REFRESH_S, "probe camera")
    p.add_argument("--rig-views", help="rig: YAW,PITCH;YAW,PITCH;... degrees, or a recording "
                                       "whose views to take (default: the bundled rig's 12)")
    rig = p.add_mutually_exclusive_group()
    rig.add_argument("--rig-command", metavar="TEMPLATE", help="rig: a command that turns "
                     "it, e.g. 'rotator --yaw {yaw} --pitch {pitch}' (default: by hand, "
                     "confirmed on the page)")
    rig.add_argument("--rig-serial", metavar="PORT", help="rig: a serial line (/dev/ttyUSB0) "
                                                          "that turns it, see --rig-line")
    p.add_argument("--rig-line", default="MOVE {yaw} {pitch}", metavar="TEMPLATE",
                   help="rig: the line --rig-serial writes per view, answered 'ok' (default "
                        "'MOVE {yaw} {pitch}')")


def _device_probe_options(args):
    """``live``'s probe camera options, checked; None when the probe is not a camera (a
    probe camera's flag given then is refused)."""
    from ar_relight.capture.device import BRACKET_BUDGET_S
    from ar_relight.pipeline.probe_device import (
        PROBE_GEOMETRY,
        PROBE_REFRESH_S,
        DeviceProbeOptions,
        geometry_settings,
    )
    from ar_relight.pipeline.rig import CommandRig, SerialRig, parse_rig_views

    given = {f: getattr(args, d) for f, d in (
        ("--probe-geometry", "probe_geometry"), ("--probe-set", "probe_set"),
        ("--mains", "mains"), ("--bracket-budget", BRACKET_BUDGET_S.name),
        ("--probe-calibration", "probe_calibration"), ("--probe-refresh", "probe_refresh"),
        ("--rig-views", "rig_views"),
        ("--rig-command", "rig_command"), ("--rig-serial", "rig_serial"))}
    if not str(args.probe).startswith("camera:"):
        for flag, value in given.items():
            if value is not None:
                raise InputError(flag, f"is a setting of a probe camera (--probe camera:N), "
                                       f"not of --probe {args.probe}; got {value!r}")
        return None
    geometry = args.probe_geometry or PROBE_GEOMETRY.default
    rig = None
    if args.rig_command is not None:
        rig = CommandRig(args.rig_command)
    elif args.rig_serial is not None:
        rig = SerialRig(args.rig_serial, args.rig_line)
    return DeviceProbeOptions(
        geometry=geometry, settings=geometry_settings(geometry, args.probe_set or ()),
        calibration=args.probe_calibration, mains_hz=args.mains,
        budget_s=getattr(args, BRACKET_BUDGET_S.name), rig=rig,
        refresh_s=PROBE_REFRESH_S.default if args.probe_refresh is None else args.probe_refresh,
        rig_views=None if args.rig_views is None else parse_rig_views(args.rig_views))


def _paper_budget_only(args):
    """``--transfer-coeffs`` is the paper's budget: with another method, refused naming how
    that method's budget is set."""
    from ar_relight.relight.methods import METHODS

    b = METHODS[args.method].budget
    if args.transfer_coeffs is not None and b is not None and b.name != "transfer_coeffs":
        raise InputError("--transfer-coeffs", f"not a setting of method {args.method} (its "
                                              f"budget, {b.help}, starts from "
                                              f"--light-coeffs), got {args.transfer_coeffs!r}")


def _lighting_line(ev, shown="shown"):
    """One change of light: the first of its versions shown (a later one may be the first:
    frames take the newest) and when its full version was."""
    def at(frame, ms):
        return f"frame {frame}, {ms:.0f} ms"

    seen = [e for e in ev["versions"] if e["first_frame"] is not None]
    if not seen:
        return f"{ev['sequence']}: lighting v{ev['version']} never {shown}"
    first = seen[0]
    text = (f"{ev['sequence']}: lighting v{first['version']} ({first['fidelity']}) first "
            f"{shown} at {at(first['first_frame'], first['latency_ms'])}")
    if first["version"] != ev.get("full_version"):
        if ev.get("full_first_frame") is not None:
            text += f"; full v{ev['full_version']} at " \
                    f"{at(ev['full_first_frame'], ev['full_latency_ms'])}"
        elif ev.get("full_version"):
            text += f"; full v{ev['full_version']} never {shown}"
        else:
            text += "; no full version (superseded)"
    return text + " after the input was available"


def _parse_int(text, flag):
    try:
        return int(text)
    except ValueError:
        raise InputError(flag, f"expected a whole number or 'all', got {text!r}") from None


def _add_scene_args(p):
    """The object, lighting and rendering flags that replay and live share (the relighting
    method's from the registry, as for relight)."""
    from ar_relight.envmap.parallax import ROOM_RADIUS
    from ar_relight.relight.bounce import BOUNCES
    from ar_relight.render.renderer import SAMPLES
    from ar_relight.tracking.tracker import HOLD_S

    p.add_argument("--mesh", required=True, help="mesh file (metres, Z up, resting on z = 0) "
                                                 "or a demo object name")
    p.add_argument("--at", help="where the mesh's origin goes on the board, X,Y metres in the "
                                "world frame (default: the board's centre)")
    _add_method_args(p, live=True)
    _add_param(p, SAMPLES, given_only=False)
    _add_param(p, HOLD_S, flag="--hold", given_only=False)
    p.add_argument("--no-filter", action="store_true", help="render raw poses (no One-Euro "
                                                            "filter)")
    p.add_argument("--no-shadow", action="store_true", help="leave out the shadow pass")
    _add_param(p, BOUNCES, given_only=False)
    p.add_argument("--table-albedo", default="auto", metavar="auto|V|R,G,B",
                   help="the table's albedo for the bounce: auto (estimated from the AR "
                        "frames) or a value in (0, 1], grey or R,G,B (default auto)")
    p.add_argument("--probe-at", metavar="X,Y,Z",
                   help="where the probe stands, metres in the world frame: its map is moved "
                        "from there to the object (default: a recording's own, else the "
                        "probe is taken to stand at the object)")
    _add_param(p, ROOM_RADIUS, given_only=False)


def _scene_options(args, cls, **more):
    """Replay's or live's options from the shared flags (checked by the options, once): the
    method's settings as for relight, a flag of another method's refused."""
    from ar_relight.relight.bounce import parse_table_albedo
    from ar_relight.relight.methods import live_method

    m = live_method(args.method)  # exact is refused before its flags are looked at
    return cls(method=m.name, method_settings=_method_settings(args, m),
               shadow=not args.no_shadow, hold_s=args.hold, filter=not args.no_filter,
               samples=args.samples, placement=_parse_xy(args.at, "--at") if args.at else None,
               bounces=args.bounces, table_albedo=parse_table_albedo(args.table_albedo),
               probe_at=_parse_xyz(args.probe_at, "--probe-at") if args.probe_at else None,
               room_radius=args.room_radius, **more)


def build_parser():
    from ar_relight.bench.registry import BENCHMARKS
    from ar_relight.capture.probe import MAP_HEIGHT
    from ar_relight.core.board import DEFAULT_BOARD
    from ar_relight.core.hemisphere import RES
    from ar_relight.render.radiometry import EXPOSURE_S
    from ar_relight.sinks.web import DEFAULT_HOST, DEFAULT_PORT, JPEG_QUALITY
    from ar_relight.tracking.printable import DPI, MARGIN_MM

    p = _Parser(prog="ar-relight", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"ar-relight {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0,
                   help="log progress (-v) or details (-vv) to stderr")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    c = sub.add_parser("calibrate", help="camera intrinsics from ChArUco images")
    c.add_argument("source", help="a recording folder, or a folder of board images")
    c.add_argument("--camera", default="ar", help="which camera of a recording (default: ar)")
    c.add_argument("--board", help="board of a folder of images: "
                                   "KIND:DICTIONARY:NXxNY:SQUARE_M:MARKER_M")
    c.add_argument("--dist-model", choices=("k1k2p1p2k3", "k1k2"), default="k1k2p1p2k3",
                   help="distortion coefficients to estimate (default: all five)")
    c.add_argument("--out", required=True, help="calibration YAML to write")
    c.set_defaults(func=_cmd_calibrate)

    cr = sub.add_parser("calibrate-response", help="a live UVC camera's response curve from "
                                                   "static exposure brackets")
    cr.add_argument("--camera", type=int, required=True, metavar="N",
                    help="OpenCV camera index (/dev/videoN on Linux); the driver must allow "
                         "manual exposure")
    cr.add_argument("--out", required=True, help="response CSV to write (z,r,g,b)")
    cr.add_argument("--mains", type=int, choices=(50, 60),
                    help="mains frequency of the room's lamps, Hz (default 50)")
    cr.set_defaults(func=_cmd_calibrate_response)

    bd = sub.add_parser("board", help="a marker board to print at true size (PNG or PDF)")
    bd.add_argument("--board", help="KIND:DICTIONARY:NXxNY:SQUARE_M:MARKER_M, e.g. OpenCV's "
                                    "tutorial board charuco:DICT_6X6_250:5x7:0.04:0.02; for a "
                                    "grid SQUARE_M is the marker pitch, marker side plus "
                                    f"separation (default: the board live tracks, "
                                    f"{DEFAULT_BOARD.spec})")
    bd.add_argument("--out", required=True, help="file to write: .png (its DPI stated) or .pdf "
                                                 "(page of the board and margins)")
    _add_param(bd, DPI, given_only=False)
    _add_param(bd, MARGIN_MM, given_only=False)
    bd.set_defaults(func=_cmd_board)

    m = sub.add_parser("make-recordings", help="render a recorded session of the stand-in world "
                                               "(needs the 'truth' extra: Mitsuba 3)")
    m.add_argument("--out", help="recording folder (default: recordings/NAME)")
    m.add_argument("--calibration-dir", default="calibration",
                   help="where the calibration YAML files go (default: calibration)")
    m.add_argument("--seed", type=int, default=None,
                   help="random seed (default: the world's own, 7 for the default world)")
    m.add_argument("--world", default="default",
                   help="which stand-in world: default (torus knot on the board's centre) or "
                        "second (a cup off the centre, coloured lamps, the probe elsewhere)")
    m.add_argument("--truth-only", action="store_true",
                   help="render only the truth frames of an existing recording of that world "
                        "again (replaces its truth composites)")
    m.add_argument("--refine-noise", type=float, metavar="F",
                   help="average more renders into the truth frames of an existing recording "
                        "whose object noise per pixel is above F (e.g. 0.01)")
    m.add_argument("--small", action="store_true",
                   help="a few low-resolution frames, for tests of the generator")
    m.add_argument("--summary", help="also write the run's summary as JSON here")
    m.set_defaults(func=_cmd_make_recordings)

    pc = sub.add_parser("precompute", help="per-vertex visibility transfer (Embree rays, 2D Haar, "
                                           "sparse coefficients), cached")
    pc.add_argument("mesh", help="mesh file (OBJ, PLY, STL, GLB/glTF) or a demo object name "
                                 "(sphere_cluster, cup, torus_knot)")
    _add_param(pc, RES, given_only=False)
    pc.add_argument("--topk", type=int, help="keep only the K largest coefficients per vertex")
    pc.add_argument("--out", help="transfer file to write (default: the cache folder, "
                                  "$AR_RELIGHT_CACHE or ~/.cache/ar-relight)")
    pc.add_argument("--albedo", help="constant diffuse albedo R,G,B (default: from the mesh)")
    pc.add_argument("--workers", type=int, help="local processes (default: all cores)")
    pc.add_argument("--scheduler", help="Dask scheduler address, e.g. tcp://host:8786")
    pc.add_argument("--no-cache", action="store_true", help="recompute even if a valid file "
                                                            "exists")
    pc.set_defaults(func=_cmd_precompute)

    cp = sub.add_parser("capture", help="bracketed probe frames → HDR environment map (EXR)")
    cp.add_argument("probe_sequence", nargs="+", metavar="INPUT",
                    help="a recording folder, or a probe sequence's folder inside one (the "
                         "rig); or bracketed photos of one probe view (JPEG/PNG 8-bit, "
                         "PNG/TIFF 16-bit linear) with --geometry")
    cp.add_argument("--geometry", help="photos: the probe's geometry (equirect, dual-fisheye, "
                                       "mirror-ball, fisheye-up; rig: with --list giving each "
                                       "photo's YAW PITCH and --calibration)")
    cp.add_argument("--list", help="photos: exposures from a list file, 'NAME VALUE' per line "
                                   "(OpenCV's list.txt form; default: each photo's EXIF)")
    cp.add_argument("--list-times", choices=("seconds", "inverse"),
                    help="photos: the list's values are seconds or 1/t (OpenCV's own lists); "
                         "default: what the file says ('# times: seconds')")
    cp.add_argument("--calibration", help="photos, rig: the probe camera's calibration (.yml)")
    cp.add_argument("--no-align", action="store_true", help="photos: do not align (tripod)")
    cp.add_argument("--no-ghosts", action="store_true",
                    help="photos: keep every exposure at every pixel (no ghost rejection)")
    from ar_relight.capture.geometry import GEOMETRIES

    seen = {}  # a setting several geometries share is one flag (each keeps its default)
    for g in GEOMETRIES.values():
        for prm in g.params:
            seen.setdefault(prm.name, {}).setdefault(prm.help_text(), (prm, []))[1].append(
                g.name)
    for name, helps in seen.items():
        prm = next(iter(helps.values()))[0]
        kind = {float: _number, int: int}.get(prm.kind, str)
        cp.add_argument("--yaw" if name == "yaw_deg" else prm.flag, dest=name, type=kind,
                        choices=prm.choices or None, metavar=prm.metavar, help="; ".join(
                            f"{', '.join(owners)}: {text}" for text, (_, owners) in
                            helps.items()))
    cp.add_argument("--sequence", help="probe sequence id (default: the folder's name, or the "
                                       "recording's first)")
    cp.add_argument("--out", required=True, help="environment map to write: .exr (float32) or "
                                                  ".hdr (Radiance RGBE, ~1 %% precision)")
    cp.add_argument("--size", default=f"{2 * MAP_HEIGHT}x{MAP_HEIGHT}",
                    help=f"map size WIDTHxHEIGHT, WIDTH = 2 HEIGHT (default "
                         f"{2 * MAP_HEIGHT}x{MAP_HEIGHT})")
    cp.add_argument("--response", help="inverse response CSV (default: the one stored next to "
                                       "the probe calibration, recovered and stored if absent)")
    cp.add_argument("--recover-response", action="store_true",
                    help="recover the response from this sequence even if one is stored")
    cp.add_argument("--response-method", default="debevec",
                    help="debevec (default), opencv-debevec or opencv-robertson")
    cp.add_argument("--max-hole", type=_number,
                    help="unseen share of the sphere above which to refuse (default 0.02)")
    cp.add_argument("--preview", help="also write a tone-mapped sRGB preview (PNG)")
    cp.set_defaults(func=_cmd_capture)

    rl = sub.add_parser("relight", help="per-vertex radiance of a mesh under an environment map "
                                        "(.npz, .ply or .glb)")
    rl.add_argument("mesh", help="mesh file or a demo object name (sphere_cluster, cup, "
                                 "torus_knot)")
    rl.add_argument("env", help="environment map (equirect EXR or HDR, world frame, Z up)")
    rl.add_argument("--out", required=True, help="result file to write: .npz (every array, "
                    "NumPy), .ply or .glb (the mesh with linear radiance as float vertex "
                    "attributes and display colours for viewers)")
    _add_method_args(rl)
    rl.add_argument("--albedo", help="constant diffuse albedo R,G,B (default: from the mesh)")
    _add_param(rl, RES, given_only=False)
    rl.set_defaults(func=_cmd_relight)

    rp = sub.add_parser("replay", help="track, relight, render and composite a recorded "
                                       "session → composite.mp4, frames.csv, report.html")
    rp.add_argument("recording", help="recording folder (with manifest.json)")
    rp.add_argument("--out", required=True, help="output folder")
    _add_scene_args(rp)
    rp.add_argument("--no-truth", action="store_true",
                    help="do not compare with the recording's truth/ even if it has one")
    rp.add_argument("--max-frames", type=int, help="replay only the first N frames")
    rp.set_defaults(func=_cmd_replay)

    b = sub.add_parser("bench", help="benchmarks: median and p95, JSON and a Markdown table")
    b.add_argument("name", help=f"which benchmark: {', '.join(BENCHMARKS)}")
    b.add_argument("--out", default="out/bench", help="folder for the results (default "
                                                      "out/bench)")
    b.add_argument("--repeat", type=int, default=3, help="timed runs after one warm-up "
                                                         "(capture: at least 20)")
    _add_param(b, RES, "precompute", given_only=False)
    b.add_argument("--shared-data", help="folder of the shared real data (default: "
                                         "../shared/data when present)")
    b.add_argument("--quick", action="store_true", help="one small case, one run (smoke test)")
    b.set_defaults(func=_cmd_bench)

    lv = sub.add_parser("live", help="live demo: AR camera in, relit composite out to a "
                                      "browser, lighting rebuilt when the light changes")
    lv.add_argument("--camera", default="0",
                    help="AR camera: a device index, a video file or a recording folder "
                         "(default 0)")
    lv.add_argument("--probe", required=True,
                    help="light probe: a recording folder (its probe sequences on their "
                         "timestamps), an environment map (.exr, .hdr) or camera:N")
    lv.add_argument("--probe-fallback", help="recording or environment map to use when the "
                                             "probe camera cannot bracket")
    _add_probe_device_args(lv)
    _add_scene_args(lv)
    lv.add_argument("--calibration", help="the AR camera's calibration (.yml), for a device "
                                          "or a video file (a recording names its own)")
    lv.add_argument("--board", help="the board the AR camera sees, for a device or a video file: "
                                    f"KIND:DICTIONARY:NXxNY:SQUARE_M:MARKER_M (default "
                                    f"{DEFAULT_BOARD.spec}, ar-relight board prints it; a "
                                    f"recording names its own, another is refused)")
    _add_param(lv, EXPOSURE_S, flag="--exposure", given_only=False)
    lv.add_argument("--transfer-coeffs", metavar="K", help="each vertex's K largest transfer "
                    "(visibility) coefficients to shade with, or 'all' (default all); also a "
                    "control in the viewer")
    lv.add_argument("--loop", action="store_true", help="start a video file or recording "
                                                        "over when it ends")
    lv.add_argument("--host", default=DEFAULT_HOST,
                    help=f"address the viewer listens on (default {DEFAULT_HOST}, this "
                         f"machine only)")
    lv.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"viewer port (default "
                                                                   f"{DEFAULT_PORT}; 0 picks "
                                                                   f"a free one)")
    _add_param(lv, JPEG_QUALITY, given_only=False)
    lv.add_argument("--record", help="also write composite.mp4 and frames.csv into this "
                                     "folder (finished on Ctrl-C)")
    lv.add_argument("--duration", type=_number, help="stop after this many seconds")
    lv.set_defaults(func=_cmd_live)
    for sp in sub.choices.values():
        sp.set_defaults(parser=sp)  # maps a library parameter's name to this command's flag
    return p


def main(argv=None):
    return _run(build_parser().parse_args(argv))


def _run(args):
    level = {0: logging.WARNING, 1: logging.INFO}.get(args.verbose, logging.DEBUG)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    # SIGTERM (a service manager, `timeout`, a closing terminal) stops every command as Ctrl-C
    # does: KeyboardInterrupt unwinds through the same clean-ups (temporaries removed, pools
    # shut down, a video finished or removed).
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler) if main_thread else None
    try:
        return args.func(args)
    except ArRelightError as e:
        if isinstance(e, ParameterError) and getattr(args, "parser", None) is not None:
            e = _as_flag(e, args.parser)
        print(f"ar-relight {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ar-relight {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


def entry(argv=None):
    """The ``ar-relight`` program: :func:`main`, then the process's exit.

    Once its output is flushed the process leaves with ``os._exit``: by then every file is
    closed and every thread and pool of the command joined, but the native thread pools it
    used (oneTBB under Embree, llvmpipe's rasteriser, numba's, OpenCV's) are torn down by
    static destructors at interpreter exit, which was seen to abort the process
    ("terminate called without an active exception", status 134) after a live session on a
    loaded machine and after a replay stopped by SIGTERM (2 of 6 runs; 0 of 8 with
    ``os._exit``), turning a clean stop into a crash.
    """
    args = build_parser().parse_args(argv)
    code = _run(args)
    sys.stdout.flush()
    sys.stderr.flush()
    logging.shutdown()
    os._exit(code)
