"""Declared parameters: a name, a default, a domain and a help line, written once.

A module that owns a concept declares its settings as :class:`Param` entries next to it (the
lighting grid its ``grid``, the source split its ``sources``); registries (the relighting
methods, the benchmarks) list them, and every caller — the library's entry points, the CLI,
the benchmarks — reads the default and runs the check from the declaration, so a value has
one home and one rule.

Convention
----------
``Param.check(value)`` returns the value in its canonical type or raises
:class:`~ar_relight.core.errors.ParameterError` naming the parameter (``grid: must be an
integer >= 2, got 1``); the CLI maps that name to its flag (``--grid``). The flag of a
parameter is ``--`` + its name with ``_`` as ``-``.
"""

from collections.abc import Callable
from dataclasses import dataclass

from ar_relight.core.validate import check_int, check_number


@dataclass(frozen=True)
class Param:
    """One setting.

    Attributes
    ----------
    name : the keyword it is passed as, and (dashed) its flag.
    default : used when it is not given; None may mean "all" or "off" (say so in ``help``).
    help : one line for ``--help`` (the default is appended).
    kind : ``int``, ``float`` or ``str`` (a ``str`` setting names one of ``choices``).
    lo, hi : bounds (inclusive unless ``lo_open``/``hi_open``), None for none.
    allow_none : None is a valid value (not only the default).
    rule : an extra check ``rule(value, name) -> value`` after the type and bounds, for
        domains a range does not describe (a square number, a power of two).
    metavar : what ``--help`` shows for the value.
    choices : the valid values of a ``str`` setting, in the order ``--help`` lists them.
    """

    name: str
    default: object
    help: str
    kind: type = int
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    allow_none: bool = False
    rule: Callable | None = None
    metavar: str | None = None
    choices: tuple = ()

    @property
    def flag(self):
        return "--" + self.name.replace("_", "-")

    def check(self, value, what=None):
        """``value`` checked against this declaration (see the module's convention)."""
        what = what or self.name
        if value is None and (self.allow_none or self.default is None):
            return None
        if self.kind is str:
            if value not in self.choices:
                from ar_relight.core.errors import ParameterError

                raise ParameterError(what, f"must be one of {', '.join(self.choices)}, "
                                           f"got {value!r}")
        elif self.kind is int:
            value = check_int(value, what, self.lo, self.hi)
        else:
            value = check_number(value, what, self.lo, self.hi, self.lo_open, self.hi_open)
        return value if self.rule is None else self.rule(value, what)

    def help_text(self):
        shown = "none" if self.default is None else (
            f"{self.default:.4g}" if isinstance(self.default, float) else self.default)
        return f"{self.help} (default {shown})"


def resolve(params, given, owner):
    """``given`` (a dict of name → value, None meaning "not given") checked against the
    declarations ``params`` and completed with their defaults; a name none declares is
    refused, naming ``owner`` and the valid names."""
    by_name = {p.name: p for p in params}
    unknown = sorted(set(given) - set(by_name))
    if unknown:
        from ar_relight.core.errors import ParameterError

        valid = ", ".join(by_name) or "none"
        raise ParameterError(unknown[0], f"not a setting of {owner} (its settings: {valid})")
    out = {}
    for p in params:
        v = given.get(p.name)
        out[p.name] = p.default if v is None else p.check(v)
    return out
