"""``ar-relight precompute``: a mesh's per-vertex visibility transfer (Embree rays, 2D Haar,
sparse coefficients), cached."""

from pathlib import Path

from ar_relight.cli.args import (
    add_import_args,
    add_param,
    check_outputs,
    mesh_import,
    parse_albedo,
    print_import,
)
from ar_relight.core.hemisphere import RES, check_resolution
from ar_relight.objects import DEMO_OBJECTS


def add_parser(sub):
    pc = sub.add_parser("precompute", help="per-vertex visibility transfer (Embree rays, 2D Haar, "
                                           "sparse coefficients), cached")
    pc.add_argument("mesh", help="mesh file (OBJ, PLY, STL, GLB/glTF) or a demo object name "
                                 f"({', '.join(DEMO_OBJECTS)})")
    add_param(pc, RES, given_only=False)
    pc.add_argument("--topk", type=int, help="keep only the K largest coefficients per vertex")
    pc.add_argument("--out", help="transfer file to write (default: the cache folder, "
                                  "$AR_RELIGHT_CACHE or ~/.cache/ar-relight)")
    pc.add_argument("--albedo", help="constant diffuse albedo R,G,B (default: from the mesh)")
    add_import_args(pc)
    pc.add_argument("--workers", type=int, help="local processes (default: all cores)")
    pc.add_argument("--scheduler", help="Dask scheduler address, e.g. tcp://host:8786")
    pc.add_argument("--no-cache", action="store_true", help="recompute even if a valid file "
                                                            "exists")
    return pc


def run(args):
    # Embree and the mesh loaders: only when a transfer is computed.
    from ar_relight.prt.mesh import load_mesh
    from ar_relight.prt.precompute import precompute

    if args.out:
        check_outputs(args.out)
    albedo = parse_albedo(args.albedo)
    check_resolution(args.res)
    mesh = load_mesh(args.mesh, albedo=albedo, res=args.res, importing=mesh_import(args))
    print_import(mesh)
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
