"""The ``ar-relight`` command line: one entry point, a subcommand per job.

User errors (bad arguments, missing or malformed files) print one line naming the argument or
file and exit with status 2; they never show a traceback. ``--verbose`` turns on logging.
"""

import argparse
import json
import logging
import sys
from pathlib import Path

from ar_relight import __version__
from ar_relight.core.errors import ArRelightError, InputError

log = logging.getLogger("ar_relight")

# Subcommands whose stage is not in this version yet: they parse their arguments (so --help
# documents them) and then say plainly that the stage is missing.
_PLANNED = {
    "capture": "bracketed probe frames → HDR environment map",
    "precompute": "per-vertex visibility transfer (Embree rays, 2D Haar, sparse cache)",
    "relight": "lighting wavelet grid and per-vertex shading",
    "replay": "track, render and composite a recorded session",
    "live": "live camera in, browser viewer out",
    "bench": "benchmarks (median and p95, JSON and a table)",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        # One line, exit status 2, as for every other user error.
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def _parse_board(text):
    """'charuco:DICT_4X4_100:9x6:0.03:0.022' → BoardSpec."""
    from ar_relight.core.board import BoardSpec

    parts = text.split(":")
    if len(parts) != 5 or "x" not in parts[2]:
        raise InputError("--board", f"expected KIND:DICTIONARY:NXxNY:SQUARE_M:MARKER_M, got "
                                    f"{text!r}")
    try:
        nx, ny = (int(v) for v in parts[2].split("x"))
        square, marker = float(parts[3]), float(parts[4])
    except ValueError:
        raise InputError("--board", f"cannot read numbers in {text!r}") from None
    return BoardSpec.from_dict({"kind": parts[0], "dictionary": parts[1], "squares_x": nx,
                                "squares_y": ny, "square_length_m": square,
                                "marker_length_m": marker}, "--board")


def _cmd_calibrate(args):
    from ar_relight.core.calibration import write_calibration
    from ar_relight.core.recording import MANIFEST, load_recording
    from ar_relight.tracking.calibrate import calibrate_charuco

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


def _cmd_make_recordings(args):
    from ar_relight.world.config import WorldConfig
    from ar_relight.world.generate import make_recording

    config = WorldConfig.small(args.seed) if args.small else WorldConfig(seed=args.seed)
    out = Path(args.out or f"recordings/{config.name}")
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


def _cmd_planned(args):
    raise ArRelightError(f"'{args.command}' ({_PLANNED[args.command]}) is not in ar-relight "
                         f"{__version__} yet")


def build_parser():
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

    m = sub.add_parser("make-recordings", help="render a recorded session of the stand-in world "
                                               "(needs the 'truth' extra: Mitsuba 3)")
    m.add_argument("--out", help="recording folder (default: recordings/NAME)")
    m.add_argument("--calibration-dir", default="calibration",
                   help="where the calibration YAML files go (default: calibration)")
    m.add_argument("--seed", type=int, default=7, help="random seed (default: 7)")
    m.add_argument("--small", action="store_true",
                   help="a few low-resolution frames, for tests of the generator")
    m.add_argument("--summary", help="also write the run's summary as JSON here")
    m.set_defaults(func=_cmd_make_recordings)

    for name, what in _PLANNED.items():
        s = sub.add_parser(name, help=f"{what} (not in this version yet)")
        s.add_argument("args", nargs="*", help="arguments of the stage, when it exists")
        s.set_defaults(func=_cmd_planned)
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    level = {0: logging.WARNING, 1: logging.INFO}.get(args.verbose, logging.DEBUG)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except ArRelightError as e:
        print(f"ar-relight {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ar-relight {args.command}: interrupted", file=sys.stderr)
        return 130
