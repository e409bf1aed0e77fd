"""``ar-relight live``: the live demo. An AR camera in (a device, a video file or a
recording), the composite relit by the probe's light out to a browser, the lighting rebuilt
when the light changes; the probe a recording, an environment map or a probe camera
(``--probe camera:N``, with its geometry, bracket and rig)."""

from pathlib import Path

from ar_relight.capture.device import BRACKET_BUDGET_S, MAINS
from ar_relight.cli.args import (
    add_param,
    check_outputs,
    number,
    parse_board,
    parse_count,
    print_import,
)
from ar_relight.cli.scene import add_scene_args, print_written, scene_options
from ar_relight.core.board import DEFAULT_BOARD
from ar_relight.core.errors import InputError
from ar_relight.envmap.io import REPAIR_HELP
from ar_relight.pipeline.probe_device import (
    PROBE_GEOMETRY,
    PROBE_REFRESH_S,
    DeviceProbeOptions,
    geometry_settings,
)
from ar_relight.pipeline.rig import CommandRig, SerialRig, parse_rig_views
from ar_relight.pipeline.summary import live_lighting_lines
from ar_relight.relight.methods import method
from ar_relight.relight.settings import check_transfer_coeffs
from ar_relight.render.radiometry import EXPOSURE_S
from ar_relight.sinks.web import DEFAULT_HOST, DEFAULT_PORT, JPEG_QUALITY

# What --record writes into its folder.
RECORD_OUTPUTS = ("composite.mp4", "frames.csv")


def add_parser(sub):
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
    lv.add_argument("--repair", action="store_true",
                    help=f"--probe or --probe-fallback, a map file: {REPAIR_HELP}")
    _add_probe_device_args(lv)
    add_scene_args(lv)
    lv.add_argument("--calibration", help="the AR camera's calibration (.yml), for a device "
                                          "or a video file (a recording names its own)")
    lv.add_argument("--board", help="the board the AR camera sees, for a device or a video file: "
                                    f"KIND:DICTIONARY:NXxNY:SQUARE_M:MARKER_M (default "
                                    f"{DEFAULT_BOARD.spec}, ar-relight board prints it; a "
                                    f"recording names its own, another is refused)")
    add_param(lv, EXPOSURE_S, flag="--exposure", given_only=False)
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
    add_param(lv, JPEG_QUALITY, given_only=False)
    lv.add_argument("--record", help="also write composite.mp4 and frames.csv into this "
                                     "folder (finished on Ctrl-C)")
    lv.add_argument("--duration", type=number, help="stop after this many seconds")
    return lv


def _add_probe_device_args(p):
    """The flags of a probe camera (``--probe camera:N``): its geometry and settings, the
    mains, its calibration, the bracket's budget, and the rig's driver and views."""
    add_param(p, PROBE_GEOMETRY, "probe camera")
    p.add_argument("--probe-set", action="append", metavar="NAME=VALUE",
                   help="probe camera: a setting of its geometry (repeatable), e.g. fov_deg=185 "
                        "or circle=320,240,236")
    add_param(p, MAINS, "probe camera")
    p.add_argument("--bracket-budget", dest=BRACKET_BUDGET_S.name, type=number,
                   metavar="S", help=f"probe camera: {BRACKET_BUDGET_S.help_text()}")
    p.add_argument("--probe-calibration", help="probe camera: its calibration (.yml); its "
                   "response is read from beside it (else sRGB is assumed); the rig needs it")
    add_param(p, PROBE_REFRESH_S, "probe camera")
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


def run(args):
    # The viewer's web server and the video encoder: only when the demo runs.
    from ar_relight.pipeline.live import LIVE_STAGES, Live, LiveOptions
    from ar_relight.sinks import VideoSink, WebViewer, write_frames_csv

    if args.duration is not None and not args.duration > 0:
        raise InputError("--duration", f"expected seconds > 0, got {args.duration}")
    board = None if args.board is None else parse_board(args.board)  # before any camera
    check_transfer_coeffs(method(args.method), args.transfer_coeffs)
    transfer_coeffs = None if args.transfer_coeffs in (None, "all") else parse_count(
        args.transfer_coeffs, "--transfer-coeffs")
    record = Path(args.record) if args.record else None
    if record is not None:
        check_outputs(*RECORD_OUTPUTS, folder=record, flag="--record")
    opts = scene_options(args, LiveOptions, loop=args.loop, jpeg_quality=args.jpeg_quality,
                         transfer_coeffs=transfer_coeffs, exposure_s=args.exposure,
                         calibration=args.calibration, probe_fallback=args.probe_fallback,
                         repair_maps=args.repair,
                         keep_history=record is not None, board=board,
                         device_probe=_device_probe_options(args))
    viewer = WebViewer(args.host, args.port, title=f"ar-relight live: {args.mesh}")
    live = Live(args.camera, args.probe, args.mesh, viewer, opts)
    print(f"{live.camera.describe()} {live.size[0]}x{live.size[1]}; probe "
          f"{live.probe.describe()}; {live.object.mesh.name} {len(live.object.vertices):,} "
          f"vertices; shadow {'on' if live.object.plane is not None else 'skipped'}; set up "
          f"in {live.setup_s:.1f} s", flush=True)
    print(f"  {live.session.describe_probe_position()}", flush=True)
    print_import(live.object.mesh, "  ", flush=True)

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
    for line in live_lighting_lines(summary["lighting"]):
        print(f"  {line}")
    if record is not None:
        print_written(record / n for n in RECORD_OUTPUTS)
    return 0


def _device_probe_options(args):
    """``live``'s probe camera options, checked; None when the probe is not a camera (a
    probe camera's flag given then is refused)."""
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

