"""What ``replay`` and ``live`` share: the object, lighting and rendering flags, and the
options built from them (``ReplayOptions``, ``LiveOptions``: checked there, once)."""

from pathlib import Path

from ar_relight.cli.args import (
    add_import_args,
    add_method_args,
    add_param,
    mesh_import,
    parse_xy,
    parse_xyz,
)
from ar_relight.core.gloss import SPECULAR
from ar_relight.core.normal_map import NORMAL_MAP
from ar_relight.envmap.parallax import ROOM_RADIUS
from ar_relight.pipeline.camera_scale import DEFAULT_MODE, MODES, parse_mode
from ar_relight.prt.texture import TEXTURE
from ar_relight.relight.bounce import BOUNCES, parse_table_albedo
from ar_relight.relight.methods import live_method
from ar_relight.relight.settings import method_settings
from ar_relight.render.renderer import SAMPLES
from ar_relight.tracking.tracker import HOLD_S


def add_scene_args(p):
    """The object, lighting and rendering flags that replay and live share (the relighting
    method's from the registry, as for relight)."""
    p.add_argument("--mesh", required=True, help="mesh file (read as its format means it: "
                                                 "glTF Y up in metres, others Z up in --units) "
                                                 "or a demo object name")
    p.add_argument("--at", help="where the mesh's footprint centre (with --keep-origin: its "
                                "origin) goes on the board, X,Y metres in the world frame "
                                "(default: the board's centre)")
    add_import_args(p)
    add_param(p, TEXTURE, given_only=False)
    add_param(p, SPECULAR, given_only=False)
    add_param(p, NORMAL_MAP, given_only=False)
    add_method_args(p, live=True)
    add_param(p, SAMPLES, given_only=False)
    add_param(p, HOLD_S, flag="--hold", given_only=False)
    p.add_argument("--no-filter", action="store_true", help="render raw poses (no One-Euro "
                                                            "filter)")
    p.add_argument("--no-shadow", action="store_true", help="leave out the shadow pass")
    add_param(p, BOUNCES, given_only=False)
    p.add_argument("--table-albedo", default="auto", metavar="auto|V|R,G,B",
                   help="the table's albedo for the bounce: auto (estimated from the AR "
                        "frames) or a value in (0, 1], grey or R,G,B (default auto)")
    p.add_argument("--probe-at", metavar="X,Y,Z",
                   help="where the probe stands, metres in the world frame: its map is moved "
                        "from there to the object (default: a recording's own, else the "
                        "probe is taken to stand at the object)")
    add_param(p, ROOM_RADIUS, given_only=False)
    p.add_argument("--camera-scale", default=DEFAULT_MODE, metavar="|".join(MODES),
                   help="how the probe's radiance is put in the AR camera's units: table (from "
                        "the table around the board, seen by both cameras, followed as the "
                        "session runs), grey:R (that table is a surface of reflectance R, e.g. "
                        "grey:0.18: for a probe that does not see it), none (both cameras' "
                        "responses taken to clip alike) or a fixed R,G,B (default "
                        f"{DEFAULT_MODE})")


def scene_options(args, cls, **more):
    """Replay's or live's options (``cls``) from the shared flags, with ``more`` of the
    command's own: the method's settings as for relight, a flag of another method's
    refused."""
    m = live_method(args.method)  # exact is refused before its flags are looked at
    return cls(method=m.name, method_settings=method_settings(m, vars(args), args.light_coeffs),
               shadow=not args.no_shadow, hold_s=args.hold, filter=not args.no_filter,
               samples=args.samples, placement=parse_xy(args.at, "--at") if args.at else None,
               bounces=args.bounces, table_albedo=parse_table_albedo(args.table_albedo),
               probe_at=parse_xyz(args.probe_at, "--probe-at") if args.probe_at else None,
               room_radius=args.room_radius,
               camera_scale=parse_mode(args.camera_scale, "--camera-scale"),
               mesh_import=mesh_import(args), texture=args.texture,
               specular=args.specular, normal_map=args.normal_map, **more)


def print_written(paths):
    """Name the files written (a session without frames leaves no video: it is not named)."""
    written = [str(p) for p in paths if Path(p).is_file()]
    print(f"wrote {', '.join(written)}" if written else "wrote nothing")
