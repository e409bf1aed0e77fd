"""``ar-relight make-recordings``: a recorded session of the stand-in world (``world``),
rendered with Mitsuba 3 (the 'truth' extra), or its truth frames rendered again or refined."""

import json
import logging
from dataclasses import replace
from pathlib import Path

from ar_relight.cli.args import check_outputs
from ar_relight.core.atomic import write_json
from ar_relight.core.errors import InputError

log = logging.getLogger("ar_relight")


def add_parser(sub):
    m = sub.add_parser("make-recordings", help="render a recorded session of the stand-in world "
                                               "(needs the 'truth' extra: Mitsuba 3)")
    m.add_argument("--out", help="recording folder (default: recordings/NAME)")
    m.add_argument("--calibration-dir", default="calibration",
                   help="where the calibration YAML files go (default: calibration)")
    m.add_argument("--seed", type=int, default=None,
                   help="random seed (default: the world's own, 7 for the default world)")
    m.add_argument("--world", default=None,
                   help="a bundled world by name: default (the torus knot on the board's "
                        "centre; the default) or second (the cup off the centre, coloured "
                        "lamps, the probe elsewhere)")
    m.add_argument("--config", metavar="FILE",
                   help="a world file (TOML or JSON; keys in docs/WORLD_CONFIG.md) instead of "
                        "a bundled world")
    m.add_argument("--truth-only", action="store_true",
                   help="render only the truth frames of an existing recording of that world "
                        "again (replaces its truth composites)")
    m.add_argument("--refine-noise", type=float, metavar="F",
                   help="average more renders into the truth frames of an existing recording "
                        "whose object noise per pixel is above F (e.g. 0.01)")
    m.add_argument("--small", action="store_true",
                   help="a few low-resolution frames, for tests of the generator")
    m.add_argument("--summary", help="also write the run's summary as JSON here")
    return m


def run(args):
    # The stand-in world loads its renderer's modules: only when a recording is made.
    from ar_relight.world.config import WorldConfig
    from ar_relight.world.config_file import WORLDS, load_world, read_world_config
    from ar_relight.world.generate import make_recording, make_truth, refine_truth

    if args.summary:
        check_outputs(args.summary, flag="--summary")
    if args.small and (args.world or args.config):
        raise InputError("--small", "is a small world of its own; not with --world or --config")
    if args.world and args.config:
        raise InputError("--config", "a world file or --world, not both")
    if args.world is not None and args.world not in WORLDS:
        raise InputError("--world", f"unknown world {args.world!r}; valid: {', '.join(WORLDS)}")
    if args.small:
        config = WorldConfig.small(7 if args.seed is None else args.seed)
    elif args.config:
        config = read_world_config(args.config)
        if args.seed is not None:
            config = replace(config, seed=args.seed)
    else:
        config = load_world(args.world or "default", args.seed)
    out = Path(args.out or f"recordings/{config.name}")
    if args.refine_noise is not None:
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
    summary["responses"] = write_responses(out)
    if args.summary:
        write_json(args.summary, summary)
    t = summary["timings"]
    print(f"wrote {out}: {summary['frames']} AR frames, {summary['probe_frames']} probe frames, "
          f"{summary['composites']} ground-truth composites, {summary['bytes'] / 1e6:.1f} MB, "
          f"in {t['total_s']:.0f} s")
    for cam, rep in summary["calibration"].items():
        print(f"  {cam} camera calibrated: RMS {rep['rms_px']:.3f} px from "
              f"{rep['images_used']} images")
    for cam, source in summary["responses"].items():
        print(f"  {cam} camera response {source}")
    log.info("timings: %s", json.dumps(t))
    return 0


def write_responses(recording_dir):
    """Both cameras' inverse responses recovered from the recording as the pipeline recovers
    them (``capture.response``) and stored beside their calibrations, so every file under the
    calibration folder is what the code makes. Returns camera -> where it came from."""
    from ar_relight.capture.response import ar_camera_response, probe_camera_response
    from ar_relight.core.recording import load_recording

    rec = load_recording(recording_dir)
    return {"AR": ar_camera_response(rec, recover=True)[1],
            "probe": probe_camera_response(rec, recover=True)[1]}
