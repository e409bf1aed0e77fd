"""``ar-relight bench NAME``: one benchmark of the registry (``bench.registry.BENCHMARKS``):
median and p95, JSON and a Markdown table."""

from pathlib import Path

from ar_relight.bench import BENCHMARKS, run_benchmark
from ar_relight.cli.args import add_param, check_outputs
from ar_relight.core.hemisphere import RES

# The shared real data's usual place: beside the repository (its parent folder's shared/data).
SHARED_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"


def add_parser(sub):
    b = sub.add_parser("bench", help="benchmarks: median and p95, JSON and a Markdown table")
    b.add_argument("name", help=f"which benchmark: {', '.join(BENCHMARKS)}")
    b.add_argument("--out", default="out/bench", help="folder for the results (default "
                                                      "out/bench)")
    b.add_argument("--repeat", type=int, default=3, help="timed runs after one warm-up "
                                                         "(capture: at least 20)")
    add_param(b, RES, "precompute", given_only=False)
    b.add_argument("--shared-data", help="folder of the shared real data (default: "
                                         "../shared/data when present)")
    b.add_argument("--recording", action="append", metavar="DIR",
                   help="composite: a recording with truth to score instead of the bundled "
                        "ones (repeatable; e.g. one made by make-recordings --config)")
    b.add_argument("--quick", action="store_true", help="one small case, one run (smoke test)")
    return b


def run(args):
    out = Path(args.out)
    check_outputs(folder=out)
    if args.shared_data is None:
        args.shared_data = SHARED_DATA if SHARED_DATA.is_dir() else None
    print(run_benchmark(args.name, out, args), end="")
    print(f"(JSON and Markdown in {out})")
    return 0
