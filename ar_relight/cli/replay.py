"""``ar-relight replay``: a recorded session tracked, relit, rendered and composited →
composite.mp4, frames.csv, report.html, and the errors against the recording's truth."""

import sys
from pathlib import Path

from ar_relight.cli.args import check_outputs, print_import
from ar_relight.cli.scene import add_scene_args, print_written, scene_options
from ar_relight.core.atomic import write_json
from ar_relight.core.errors import InputError
from ar_relight.core.progress import progress
from ar_relight.core.recording import load_recording
from ar_relight.pipeline.summary import replay_lighting_lines

# What replay writes into its --out folder.
REPLAY_OUTPUTS = ("composite.mp4", "frames.csv", "report.html", "truth_errors.json")


def add_parser(sub):
    rp = sub.add_parser("replay", help="track, relight, render and composite a recorded "
                                       "session → composite.mp4, frames.csv, report.html")
    rp.add_argument("recording", help="recording folder (with manifest.json)")
    rp.add_argument("--out", required=True, help="output folder")
    add_scene_args(rp)
    rp.add_argument("--no-truth", action="store_true",
                    help="do not compare with the recording's truth/ even if it has one")
    rp.add_argument("--max-frames", type=int, help="replay only the first N frames")
    return rp


def run(args):
    # The renderer's OpenGL, Embree, the video encoder: only when a session is replayed.
    from ar_relight.evaluate import evaluate, summary_lines, truth_frames
    from ar_relight.pipeline import Replay, ReplayOptions, write_outputs
    from ar_relight.sinks import VideoSink

    opts = scene_options(args, ReplayOptions, max_frames=args.max_frames)
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError("--max-frames", f"expected at least 1, got {args.max_frames}")
    out = Path(args.out)
    check_outputs(*REPLAY_OUTPUTS, folder=out)
    rec = load_recording(args.recording)
    opts.keep_frames = truth_frames(rec) if not args.no_truth else ()
    replay = Replay(rec, args.mesh, opts)
    print(f"{rec.name}: {len(rec.ar_frames)} frames at {replay.size[0]}x{replay.size[1]}, "
          f"{len(rec.probe_sequences)} probe sequences; {replay.mesh.name} "
          f"{len(replay.vertices):,} vertices; shadow "
          f"{'on' if replay.plane is not None else 'skipped'}; set up in "
          f"{replay.setup_s:.1f} s")
    print(f"  {replay.session.describe_probe_position()}")
    print_import(replay.mesh, "  ")
    bar = None
    if sys.stderr.isatty():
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
    for line in replay_lighting_lines(result.lighting):
        print(f"  {line}")
    if not args.no_truth and ev is None:
        print("  no truth in this recording: no composite error to report")
    for line in summary_lines(ev):
        print(line)
    if ev:
        write_json(out / "truth_errors.json", ev)
    print_written(out / n for n in REPLAY_OUTPUTS)
    return 0
