"""``ar-relight view``: a mesh relit by a map (a file, re-read when it changes, or a
recording's capture) and drawn inside it as a skybox, served to a browser and turned there
with the mouse and the keyboard (:mod:`ar_relight.pipeline.view`)."""

from ar_relight.cli.args import add_import_args, add_method_args, add_param, mesh_import
from ar_relight.core.errors import InputError
from ar_relight.core.gloss import SPECULAR
from ar_relight.core.normal_map import NORMAL_MAP
from ar_relight.envmap.io import REPAIR_HELP
from ar_relight.objects import DEMO_OBJECTS
from ar_relight.prt.texture import TEXTURE
from ar_relight.relight.methods import live_method
from ar_relight.relight.settings import method_settings
from ar_relight.render.renderer import SAMPLES
from ar_relight.sinks.web import DEFAULT_HOST, DEFAULT_PORT, JPEG_QUALITY

# The smallest and largest frame the view renders (a side, pixels).
SIZE_LIMITS = (16, 4096)


def add_parser(sub):
    vw = sub.add_parser("view", help="a mesh relit by a map and drawn inside it, turned in "
                                     "a browser (the mouse and the keyboard)")
    vw.add_argument("mesh", help=f"mesh file or a demo object name ({', '.join(DEMO_OBJECTS)})")
    vw.add_argument("env", help="environment map (.exr, .hdr; re-read when the file changes) "
                                "or a recording folder (its probe sequences, one at a time)")
    vw.add_argument("--host", default=DEFAULT_HOST, help=f"address to serve on (default "
                                                         f"{DEFAULT_HOST}: this machine only)")
    vw.add_argument("--port", type=int, default=DEFAULT_PORT,
                    help=f"TCP port (default {DEFAULT_PORT}; 0: a free one)")
    vw.add_argument("--size", default="640x480", metavar="WxH",
                    help="the view's frame size in pixels (default 640x480)")
    vw.add_argument("--duration", type=float, help="stop after this many seconds (default: "
                                                   "at Ctrl-C)")
    add_import_args(vw)
    add_param(vw, TEXTURE, given_only=False)
    add_param(vw, SPECULAR, given_only=False)
    add_param(vw, NORMAL_MAP, given_only=False)
    add_method_args(vw, live=True)
    add_param(vw, SAMPLES, given_only=False)
    add_param(vw, JPEG_QUALITY, given_only=False)
    vw.add_argument("--repair", action="store_true", help=REPAIR_HELP)
    return vw


def parse_view_size(text):
    """'640x480' → (640, 480), each side within :data:`SIZE_LIMITS`."""
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        w = h = None
    lo, hi = SIZE_LIMITS
    if w is None or not (lo <= w <= hi and lo <= h <= hi):
        raise InputError("--size", f"expected WIDTHxHEIGHT, each {lo}–{hi} pixels (e.g. "
                                   f"640x480), got {text!r}")
    return w, h


def run(args):
    from ar_relight.pipeline.view import ViewOptions, ViewSession
    from ar_relight.pipeline.view_maps import view_source
    from ar_relight.sinks import WebViewer

    if args.duration is not None and not args.duration > 0:
        raise InputError("--duration", f"expected seconds > 0, got {args.duration}")
    m = live_method(args.method)
    opts = ViewOptions(method=m.name, method_settings=method_settings(m, vars(args),
                                                                      args.light_coeffs),
                       samples=args.samples, mesh_import=mesh_import(args),
                       texture=args.texture, specular=args.specular,
                       normal_map=args.normal_map,
                       size=parse_view_size(args.size), jpeg_quality=args.jpeg_quality)
    viewer = WebViewer(args.host, args.port, title=f"ar-relight view: {args.mesh}",
                       page="view.html")
    source = view_source(args.env, repair=args.repair)
    session = ViewSession(args.mesh, source, viewer, opts)
    o = session.object
    print(f"{o.mesh.name}: {len(o.vertices):,} vertices, {o.method.name}, specular "
          f"{'on' if o.gloss is not None else 'off'}; light: {source.describe()}; set up in "
          f"{session.setup_s:.1f} s", flush=True)

    def started():
        print(f"viewer at {viewer.url} (Ctrl-C stops)", flush=True)

    summary = session.run(args.duration, on_started=started)
    print(f"stopped: {summary['frames']} frames drawn, {summary['lighting_versions']} "
          f"lighting versions", flush=True)
    return 0
