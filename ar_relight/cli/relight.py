"""``ar-relight relight``: per-vertex radiance of a mesh under an environment map, by any
method of the registry (``relight.methods.METHODS``), written as .npz, .ply or .glb."""

import time

import numpy as np

from ar_relight.cli.args import (
    add_import_args,
    add_method_args,
    add_param,
    check_outputs,
    mesh_import,
    parse_albedo,
    print_import,
)
from ar_relight.core.equirect import REC709_LUMINANCE
from ar_relight.core.hemisphere import RES, check_resolution
from ar_relight.envmap import read_envmap
from ar_relight.envmap.io import REPAIR_HELP
from ar_relight.objects import DEMO_OBJECTS
from ar_relight.relight.methods import method
from ar_relight.relight.result import check_result_path, write_result
from ar_relight.relight.settings import check_fit, method_settings


def add_parser(sub):
    rl = sub.add_parser("relight", help="per-vertex radiance of a mesh under an environment map "
                                        "(.npz, .ply or .glb)")
    rl.add_argument("mesh", help=f"mesh file or a demo object name ({', '.join(DEMO_OBJECTS)})")
    rl.add_argument("env", help="environment map (equirect EXR or HDR, world frame, Z up)")
    rl.add_argument("--out", required=True, help="result file to write: .npz (every array, "
                    "NumPy), .ply or .glb (the mesh with linear radiance as float vertex "
                    "attributes and display colours for viewers)")
    add_method_args(rl)
    rl.add_argument("--albedo", help="constant diffuse albedo R,G,B (default: from the mesh)")
    add_import_args(rl)
    add_param(rl, RES, given_only=False)
    rl.add_argument("--repair", action="store_true", help=REPAIR_HELP)
    return rl


def run(args):
    # Embree and the mesh loaders: only when a mesh is relit.
    from ar_relight.prt.mesh import load_mesh
    from ar_relight.prt.precompute import precompute

    # Every flag is checked before any file is read or transfer computed.
    res = check_resolution(args.res)
    check_result_path(args.out)
    check_outputs(args.out)
    m = method(args.method)
    settings = method_settings(m, vars(args), args.light_coeffs)
    check_fit(settings, res, "light_coeffs")  # a grid that cannot fit: now, not after precompute
    env = read_envmap(args.env, repair=args.repair)
    importing = mesh_import(args)
    mesh = load_mesh(args.mesh, albedo=parse_albedo(args.albedo), res=res, importing=importing)
    print_import(mesh)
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
            "import": mesh.report.get("import"),
            "timings_ms": {"lighting": (t1 - t0) * 1e3, "shade": (t2 - t1) * 1e3,
                           "precompute_s": relighter.precompute_s}}
    write_result(args.out, mesh.vertices, mesh.normals, radiance, mesh.albedo, meta,
                 faces=mesh.faces, surface=mesh.surface, material=mesh.material)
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
