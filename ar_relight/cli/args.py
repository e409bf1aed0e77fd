"""What every command's parser shares: the parser class whose errors are one line, flags from
declared parameters (:class:`~ar_relight.core.params.Param`), the relighting method's flags,
library errors named by their flag, the output check, and the parsers of values given as
text (``--board``, ``--size``, ``--at``, ``--probe-at``, ``--albedo``...)."""

import argparse
import math
import sys
from pathlib import Path

from ar_relight.core.atomic import check_folder, check_target
from ar_relight.core.board import parse_board_spec
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.mesh_frame import (
    FIT,
    SCALE,
    UNITS,
    UP,
    MeshImport,
    describe_text,
    is_identity,
)
from ar_relight.relight.methods import DEFAULT_METHOD, METHODS, live_methods
from ar_relight.relight.settings import shared_flags


class Parser(argparse.ArgumentParser):
    def error(self, message):
        # One line, exit status 2, as for every other user error.
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def number(text):
    """A float flag's value: NaN and Inf are refused here, for every such flag."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


# ``--method``'s default (``SceneOptions.method``'s too).

# Library parameters whose flag has another name (the rest are their own flag, dashed).
_FLAG_OF = {"placement": "at", "hold_s": "hold", "fit_m": "fit", "keep": "light_coeffs",
            "k": "light_coeffs", "order": "light_coeffs", "height": "size",
            "max_hole_fraction": "max_hole",
            "exposure_s": "exposure", "method": "response_method"}


def as_flag(error, parser):
    """A library's :class:`ParameterError` under the flag of ``parser`` that set it, when the
    value came from one (the library names its own parameters, the CLI its flags): the flag
    of the same name, else the one ``_FLAG_OF`` names. The options any InputError names as a
    way out (``error.options``) are written as their flags, where ``parser`` has them."""
    flags = {a.dest: a.option_strings[-1] for a in parser._actions if a.option_strings}
    problem = error.problem
    for name, text in error.options:  # a way out the problem names: by its flag
        flag = flags.get(_FLAG_OF.get(name, name))
        if flag is not None:
            problem = problem.replace(text, flag)
    what = error.what
    if isinstance(error, ParameterError):
        what = next((flags[d] for d in (error.what, _FLAG_OF.get(error.what)) if d in flags),
                    what)
    return error if (what, problem) == (error.what, error.problem) else InputError(what, problem)


def flag_of(parser, dest):
    """The flag of ``parser`` that sets ``dest`` (its last spelling)."""
    return next(a.option_strings[-1] for a in parser._actions if a.dest == dest)


def check_outputs(*targets, folder=None, flag="--out"):
    """Every file a command will write, checked before any work: a folder in the way, a file
    where its folder should be, a folder that cannot be written (``core.atomic``). ``folder``:
    the output folder the ``targets`` (names) go into."""
    if folder is not None:
        check_folder(folder, flag)
        targets = [Path(folder) / t for t in targets]
    for t in targets:
        if t is not None:
            check_target(t, flag)


def add_param(parser, param, owner=None, flag=None, given_only=True):
    """A flag for a declared parameter: its name, type, metavar and help from the
    declaration. Its default is None ("not given", the declaration fills it in where the
    value is checked) unless ``given_only`` is False."""
    text = param.help_text()
    kind = {float: number, int: int, str: str}[param.kind]
    parser.add_argument(flag or param.flag, type=kind, choices=param.choices or None,
                        default=None if given_only else param.default,
                        metavar=param.metavar, help=f"{owner}: {text}" if owner else text)


def add_import_args(parser):
    """How a mesh file is read (``core.mesh_frame``): ``--up``, ``--units``, ``--scale``,
    ``--fit``, ``--keep-origin``."""
    add_param(parser, UP)
    add_param(parser, UNITS)
    add_param(parser, SCALE)
    add_param(parser, FIT, flag="--fit")
    parser.add_argument("--keep-origin", action="store_true",
                        help="the file's origin is where the mesh rests and stands (default: "
                             "its lowest point on the table, its footprint centred)")


def mesh_import(args):
    """The :class:`~ar_relight.core.mesh_frame.MeshImport` of ``add_import_args``' flags."""
    return MeshImport(up=args.up, units=args.units, scale=args.scale, fit_m=args.fit,
                      keep_origin=args.keep_origin)


def print_import(mesh, indent="", flush=False):
    """Say how a mesh file was brought into the table's frame, when it was moved at all."""
    d = mesh.report.get("import")
    if d is not None and not is_identity(d["matrix"]):
        print(f"{indent}{mesh.name}: imported {describe_text(d)}", flush=flush)


def add_method_args(parser, live=False):
    """``--method``, ``--light-coeffs`` and every method's own settings as flags, from the
    registry (a setting several methods share is one flag); ``live``: for replay and live,
    whose help names only the methods that can follow a changing light (any name is taken:
    ``relight.methods.live_method`` refuses the others, saying why)."""
    names = live_methods() if live else tuple(METHODS)
    shown = [METHODS[n] for n in names]
    parser.add_argument("--method", default=DEFAULT_METHOD, choices=tuple(METHODS),
                        metavar="{" + ",".join(names) + "}",
                        help="; ".join(f"{m.name}: {m.summary}" for m in shown)
                        + f" (default {DEFAULT_METHOD})")
    parser.add_argument("--light-coeffs", type=int, metavar="K", help="lighting "
                        "coefficients: " + "; ".join(f"{m.name}: {m.light_coeffs.meaning}"
                                                     for m in shown if m.light_coeffs))
    for prm, owners in shared_flags(shown):
        add_param(parser, prm, ", ".join(owners))


def parse_board(text):
    """'charuco:DICT_4X4_100:9x6:0.03:0.022' → BoardSpec."""
    return parse_board_spec(text, "--board")


def parse_albedo(text):
    """'R,G,B' in [0, 1] → list, or None."""
    if text is None:
        return None
    try:
        albedo = [float(v) for v in text.split(",")]
    except ValueError:
        albedo = []
    if len(albedo) != 3 or not all(0 <= a <= 1 for a in albedo):
        raise InputError("--albedo", f"expected R,G,B in [0, 1], got {text!r}")
    return albedo


def parse_size(text):
    """'256x128' or '256' (the width) → map height."""
    try:
        parts = [int(v) for v in text.lower().split("x")]
    except ValueError:
        parts = []
    if len(parts) == 1:
        parts.append(parts[0] // 2)
    if len(parts) != 2 or parts[0] != 2 * parts[1] or parts[1] < 8:
        raise InputError("--size", f"expected WIDTHxHEIGHT with WIDTH = 2 HEIGHT >= 16 (e.g. "
                                   f"256x128), got {text!r}")
    return parts[1]


def parse_xy(text, flag):
    """'X,Y' metres → (x, y); finite or not, the options that take it check it."""
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(flag, f"expected X,Y in metres, got {text!r}") from None
    return x, y


def parse_xyz(text, flag):
    """'X,Y,Z' metres → (x, y, z); finite or not, the options that take it check it."""
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(flag, f"expected X,Y,Z in metres, got {text!r}") from None
    return x, y, z


def parse_count(text, flag):
    """A whole number, or an error naming ``flag`` that says 'all' is the other choice."""
    try:
        return int(text)
    except ValueError:
        raise InputError(flag, f"expected a whole number or 'all', got {text!r}") from None
