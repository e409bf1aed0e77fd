"""The ``ar-relight`` command line: one entry point, a subcommand per job.

User errors (bad arguments, missing or malformed files) print one line naming the argument or
file and exit with status 2; they never show a traceback. ``--verbose`` turns on logging.
"""

import logging
import os
import signal
import sys
import threading

from ar_relight import __version__
from ar_relight.cli import (
    bench,
    board,
    calibrate,
    calibrate_response,
    capture,
    live,
    make_recordings,
    precompute,
    relight,
    replay,
    view,
)
from ar_relight.cli.args import Parser, as_flag
from ar_relight.core.errors import ArRelightError, InputError, one_line

# The subcommands, in the order --help lists them: each module declares its parser
# (``add_parser(subparsers)`` → the subcommand's parser) and runs it (``run(args)`` → exit
# status).
COMMANDS = (calibrate, calibrate_response, board, make_recordings, precompute, capture,
            relight, replay, bench, live, view)


def build_parser():
    p = Parser(prog="ar-relight", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"ar-relight {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0,
                   help="log progress (-v) or details (-vv) to stderr")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    for command in COMMANDS:
        sp = command.add_parser(sub)
        # ``parser`` maps a library parameter's name to this command's flag (``as_flag``).
        sp.set_defaults(func=command.run, parser=sp)
    return p


def main(argv=None):
    return _run(build_parser().parse_args(argv))


def _run(args):
    level = {0: logging.WARNING, 1: logging.INFO}.get(args.verbose, logging.DEBUG)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    # SIGTERM (a service manager, `timeout`, a closing terminal) stops every command as Ctrl-C
    # does: KeyboardInterrupt unwinds through the same clean-ups (temporaries removed, pools
    # shut down, a video finished or removed).
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler) if main_thread else None
    try:
        return args.func(args)
    except ArRelightError as e:
        if isinstance(e, InputError) and getattr(args, "parser", None) is not None:
            e = as_flag(e, args.parser)
        print(f"ar-relight {args.command}: error: {one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ar-relight {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


def entry(argv=None):
    """The ``ar-relight`` program: :func:`main`, then the process's exit.

    Once its output is flushed the process leaves with ``os._exit``: by then every file is
    closed and every thread and pool of the command joined, but the native thread pools it
    used (oneTBB under Embree, llvmpipe's rasteriser, numba's, OpenCV's) are torn down by
    static destructors at interpreter exit, which was seen to abort the process
    ("terminate called without an active exception", status 134) after a live session on a
    loaded machine and after a replay stopped by SIGTERM (2 of 6 runs; 0 of 8 with
    ``os._exit``), turning a clean stop into a crash.
    """
    args = build_parser().parse_args(argv)
    code = _run(args)
    sys.stdout.flush()
    sys.stderr.flush()
    logging.shutdown()
    os._exit(code)
