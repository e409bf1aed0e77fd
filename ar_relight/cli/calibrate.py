"""``ar-relight calibrate``: a camera's intrinsics from ChArUco images (a recording's
calibration sequence, or a folder of board images)."""

from pathlib import Path

from ar_relight.cli.args import check_outputs, parse_board
from ar_relight.cli.folders import folder_images
from ar_relight.core.calibration import check_calibration_path, write_calibration
from ar_relight.core.errors import InputError
from ar_relight.core.recording import MANIFEST, load_recording
from ar_relight.tracking.calibrate import DEFAULT_DIST_MODEL, DIST_MODELS, calibrate_charuco


def add_parser(sub):
    c = sub.add_parser("calibrate", help="camera intrinsics from ChArUco images")
    c.add_argument("source", help="a recording folder, or a folder of board images")
    c.add_argument("--camera", default="ar", help="which camera of a recording (default: ar)")
    c.add_argument("--board", help="board of a folder of images: "
                                   "KIND:DICTIONARY:NXxNY:SQUARE_M:MARKER_M")
    c.add_argument("--dist-model", choices=tuple(DIST_MODELS), default=DEFAULT_DIST_MODEL,
                   help="distortion coefficients to estimate (default: all five)")
    c.add_argument("--out", required=True, help="calibration YAML to write")
    return c


def run(args):
    check_calibration_path(args.out)  # .yml or .yaml, before any image is read
    check_outputs(args.out)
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
        board = parse_board(args.board)
        images = folder_images(source)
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
