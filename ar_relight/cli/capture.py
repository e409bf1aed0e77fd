"""``ar-relight capture``: bracketed probe frames → HDR environment map (EXR or HDR).

The input is a recording's probe sequence (the rig: its views merged and reprojected), one
probe view's bracketed photos through a geometry (``capture.GEOMETRIES``), or the rig's views
as loose photos with a list of each photo's rig angles. Photos are files, or a folder of them
(``cli.folders``: its images, sorted); a folder with ``manifest.json`` in it or above is a
recording. Every setting is checked before a frame or photo is decoded; what needs the
photos (the bit depth, the image size) right after they are decoded, before any merge.

A response given (``--response``, ``--response-method``, ``--recover-response``) is checked
whatever the input: the file must be readable, and 16-bit photos, read as linear, refuse
all three rather than ignore them."""

import time
from pathlib import Path

from ar_relight.capture import (
    GEOMETRIES,
    MAP_HEIGHT,
    MAX_HOLE_FRACTION,
    RESPONSE_METHODS,
    ProbeCapture,
    load_sequence,
    read_response,
    recover_response,
)
from ar_relight.capture.geometry import Rig
from ar_relight.capture.photos import (
    LIST_TIMES,
    load_photos,
    merge_photos,
    read_photo_exposures,
)
from ar_relight.capture.probe import check_capture
from ar_relight.capture.response import probe_camera_response
from ar_relight.capture.rig_photos import rig_brackets
from ar_relight.cli.args import check_outputs, flag_of, number, parse_size
from ar_relight.cli.folders import folder_images
from ar_relight.core.calibration import read_calibration
from ar_relight.core.errors import InputError
from ar_relight.core.recording import MANIFEST, load_recording
from ar_relight.envmap import check_envmap_path, write_envmap, write_preview

# The rig's name in ``capture.GEOMETRIES``: the geometry of a recording's probe sequence and
# of photos taken on the rig.
RIG = Rig.name
# ``--response-method``'s default (one of ``capture.RESPONSE_METHODS``).
RESPONSE_METHOD = "debevec"


def add_parser(sub):
    cp = sub.add_parser("capture", help="bracketed probe frames → HDR environment map (EXR)")
    cp.add_argument("probe_sequence", nargs="+", metavar="INPUT",
                    help="a recording folder, or a probe sequence's folder inside one (the "
                         "rig); or bracketed photos of one probe view (JPEG/PNG 8-bit, "
                         "PNG/TIFF 16-bit linear), or a folder of them (its images, sorted), "
                         "with --geometry")
    views = ", ".join(n for n in GEOMETRIES if n != RIG)
    cp.add_argument("--geometry", help=f"photos: the probe's geometry ({views}; {RIG}: with "
                                       f"--list giving each photo's YAW PITCH and "
                                       f"--calibration)")
    cp.add_argument("--list", help="photos: exposures from a list file, 'NAME VALUE' per line "
                                   "(OpenCV's list.txt form; default: each photo's EXIF)")
    cp.add_argument("--list-times", choices=LIST_TIMES,
                    help="photos: the list's values are seconds or 1/t (OpenCV's own lists); "
                         "default: what the file says ('# times: seconds')")
    cp.add_argument("--calibration", help="photos, rig: the probe camera's calibration (.yml)")
    cp.add_argument("--no-align", action="store_true", help="photos: do not align (tripod)")
    cp.add_argument("--no-ghosts", action="store_true",
                    help="photos: keep every exposure at every pixel (no ghost rejection)")
    _add_geometry_args(cp)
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
    others = [n for n in RESPONSE_METHODS if n != RESPONSE_METHOD]
    # Default None: "not given", so that a method given where no response is recovered is
    # refused (``_check_response_flags``, ``_check_linear_photos``); RESPONSE_METHOD where
    # one is.
    cp.add_argument("--response-method", choices=tuple(RESPONSE_METHODS),
                    metavar="{" + ",".join(RESPONSE_METHODS) + "}",
                    help=f"how a response is recovered: {RESPONSE_METHOD} (default), "
                         f"{', '.join(others[:-1])} or {others[-1]}")
    cp.add_argument("--max-hole", type=number,
                    help=f"unseen share of the sphere above which to refuse (default "
                         f"{MAX_HOLE_FRACTION:g})")
    cp.add_argument("--preview", help="also write a tone-mapped sRGB preview (PNG)")
    return cp


def _add_geometry_args(cp):
    """Every geometry's settings as flags: a setting several geometries share is one flag
    (each keeps its default; differing help texts are each named with their geometries)."""
    seen = {}
    for g in GEOMETRIES.values():
        for prm in g.params:
            seen.setdefault(prm.name, {}).setdefault(prm.help_text(), (prm, []))[1].append(
                g.name)
    for name, helps in seen.items():
        prm = next(iter(helps.values()))[0]
        kind = {float: number, int: int}.get(prm.kind, str)
        cp.add_argument("--yaw" if name == "yaw_deg" else prm.flag, dest=name, type=kind,
                        choices=prm.choices or None, metavar=prm.metavar, help="; ".join(
                            f"{', '.join(owners)}: {text}" for text, (_, owners) in
                            helps.items()))


def run(args):
    check_envmap_path(args.out)
    check_outputs(args.out)
    if args.preview:
        check_outputs(args.preview, flag="--preview")
    height = parse_size(args.size)
    _check_response_flags(args)
    inputs = args.probe_sequence
    if len(inputs) > 1 or _recording_root(inputs[0]) is None:
        if args.geometry is None and Path(inputs[0]).is_dir():
            raise InputError(inputs[0], f"not inside a recording (no {MANIFEST} here or "
                                        f"above); as a folder of photos it needs --geometry "
                                        f"(one of {', '.join(GEOMETRIES)})")
        return _capture_photos(args, height, _photo_files(inputs))
    if args.geometry not in (None, RIG):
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
                                                 args.response_method or RESPONSE_METHOD)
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
    _print_coverage(st)
    for f in st["rejected_frames"]:
        print(f"    left out: {f}")
    print(f"  empty views (black or clipped in every exposure): {len(st['empty_views'])}")
    for e in st["empty_views"]:
        print(f"    {e['kind']}: view {e['view']} ({e['file']})")
    _write_preview(args, result.env)
    return 0


def _print_coverage(st):
    print(f"  rejected frames (moved): {len(st['rejected_frames'])}; clipped in every exposure "
          f"(lower bound): {st['lower_bound_sphere_fraction']:.3%} of the sphere, "
          f"{st['lower_bound_power_fraction']:.1%} of the map's power; unseen and "
          f"filled: {st['filled_sphere_fraction']:.3%}")


def _write_preview(args, env):
    if args.preview:
        write_preview(args.preview, env)
        print(f"  preview: {args.preview}")


def _check_response_flags(args):
    """Response flags that contradict each other, refused whatever the input: a response
    file given (``--response``) is neither recovered (``--recover-response``) nor made by a
    method (``--response-method``)."""
    if args.response is None:
        return
    if args.recover_response:
        raise InputError("--recover-response", f"the response is read from --response "
                                               f"{args.response}, not recovered: give one of "
                                               "the two")
    if args.response_method is not None:
        raise InputError("--response-method", f"{args.response_method} recovers a response, "
                                              f"but --response {args.response} gives it: "
                                              "give one of the two")


def _check_linear_photos(args, bracket):
    """16-bit photos are read as linear (level / 65535 is the exposure, full scale the clip
    point: a raw developer's linear output), so no response is applied or recovered: a
    response flag given with them is refused, naming it and its value, rather than ignored
    (a user who gives one expects it to matter)."""
    if bracket.bits == 8:
        return
    given = [("--response", args.response), ("--response-method", args.response_method),
             ("--recover-response", "" if args.recover_response else None)]
    for flag, value in given:
        if value is not None:
            raise InputError(flag, f"{value + ': ' if value else ''}the photos are "
                                   f"{bracket.bits}-bit ({bracket.files[0]} and the rest), "
                                   "read as linear (level / 65535 is the exposure): no "
                                   "response is applied to them or recovered; leave the "
                                   "flag out")


def _recording_root(path):
    """The recording ``path`` is or lies in (the nearest folder at or above it holding
    ``manifest.json``), or None: ``path`` is a photo or a folder of photos."""
    path = Path(path).resolve()
    if not path.is_dir():
        return None
    return next((p for p in (path, *path.parents) if (p / MANIFEST).is_file()), None)


def _photo_files(inputs):
    """The photo INPUTs as files: a folder stands for its images (``cli.folders``, the rule
    ``calibrate FOLDER`` uses); a recording's folder among photos is refused."""
    files = []
    for p in map(Path, inputs):
        if not p.is_dir():
            files.append(str(p))
        elif _recording_root(p) is not None:
            raise InputError(p, "is a recording folder (it or a folder above holds "
                                f"{MANIFEST}): capture it on its own, not with photos")
        else:
            files.extend(str(f) for f in folder_images(p))
    return files


def _resolve_sequence(path, sequence_id):
    """INPUT → (recording, sequence). Accepts a recording folder (with --sequence, default
    its first) or a sequence's frame folder inside a recording."""
    path = Path(path).resolve()
    root = _recording_root(path)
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


def _capture_photos(args, height, photos):
    """``capture PHOTOS... --geometry NAME``: one view's bracketed photos (``photos``, files)
    → exposures (EXIF or a list), aligned, merged with ghosts left out → the geometry's map.
    Every setting is checked before a photo is decoded; the response flags against the bit
    depth and the image circles against the image size once decoded, before the merge."""
    known = ", ".join(GEOMETRIES)
    if args.geometry is None:
        raise InputError("--geometry", f"photos need the probe's geometry: one of {known}")
    if args.geometry not in GEOMETRIES:
        raise InputError("--geometry", f"unknown geometry {args.geometry!r}; known: {known}")
    geom = GEOMETRIES[args.geometry]
    if geom.name == RIG:
        return _capture_rig_photos(args, height, photos)
    own = {p.name for p in geom.params}
    others = {p.name for g in GEOMETRIES.values() for p in g.params} - own
    for name in sorted(others):
        if getattr(args, name, None) is not None:
            raise InputError(flag_of(args.parser, name), f"not a setting of geometry "
                                                         f"{geom.name} (its settings: "
                                                         f"{', '.join(sorted(own)) or 'none'})")
    settings = geom.settings({n: getattr(args, n, None) for n in own})
    response = read_response(args.response) if args.response else None  # any bit depth
    t0 = time.perf_counter()
    exposures = read_photo_exposures(photos, args.list, args.list_times)
    bracket = load_photos(photos, exposures, align=not args.no_align)
    _check_linear_photos(args, bracket)
    geom.check_circles(bracket.frames.shape[1:3], settings, where=bracket.files[0])
    t1 = time.perf_counter()
    merged = merge_photos(bracket, response, ghosts=not args.no_ghosts,
                          response_method=args.response_method or RESPONSE_METHOD)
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
    if args.response:
        print(f"  response: {args.response}")
    for line in [*exposures.notes, *bracket.notes, *merged.notes, *result.notes]:
        print(f"  {line}")
    print(f"  decode+align {1e3 * (t1 - t0):.0f} ms | merge {1e3 * (t2 - t1):.0f} ms | "
          f"geometry {1e3 * (t3 - t2):.0f} ms")
    _write_preview(args, result.env)
    return 0


def _capture_rig_photos(args, height, photos):
    """``capture PHOTOS... --geometry rig --list LIST --calibration PROBE.yml``: the rig's views
    from loose photos (a list with each photo's rig angles), merged and reprojected exactly as
    a recording's probe sequence is."""
    if args.calibration is None:
        raise InputError("--calibration", "the rig needs the probe camera's calibration (.yml, "
                                          "ar-relight calibrate)")
    if args.list is None:
        raise InputError("--list", "the rig needs each photo's view: a list of NAME VALUE "
                                   "YAW_DEG PITCH_DEG")
    calib = read_calibration(args.calibration)
    max_hole = MAX_HOLE_FRACTION if args.max_hole is None else args.max_hole
    response = read_response(args.response) if args.response else None
    exposures = read_photo_exposures(photos, args.list, args.list_times)
    brackets = rig_brackets(exposures)
    method = args.response_method or RESPONSE_METHOD
    if response is None:
        response = recover_response(brackets, method)
    result = ProbeCapture(calib, response, height, max_hole_fraction=max_hole).capture(
        brackets, f"{args.list}")
    write_envmap(args.out, result.env)
    st = result.stats
    print(f"{len(brackets)} views, {st['frames']} photos (rig) → {2 * height}x{height} map "
          f"{args.out}")
    source = args.response or f"recovered from the photos ({method})"
    print(f"  response: {source}")
    _print_coverage(st)
    _write_preview(args, result.env)
    return 0
