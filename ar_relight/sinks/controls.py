"""The viewer's controls as one table: what the page shows, what the server takes, what runs.

A session declares its controls once, as a sequence of :class:`Control` entries in the order
the page shows them. From that table the page builds its widgets (it fetches
:func:`describe_controls` from ``/api/controls``), the server accepts only those names
(:func:`find_control`) and a posted value is checked and applied by its entry
(:meth:`Control.run`). Nothing else lists the controls.

Kinds
-----
``button``
    An action; the page sends ``null``.
``switch``
    A boolean the session holds; the page shows the current value from the stats'
    ``controls`` field and sends ``true`` or ``false``.
``select``
    One of ``choices`` (pairs of a value and its label); the page sends the value.
``page``
    A switch the page keeps to itself (remembered in the browser), never sent to the server.
``orbit``
    The picture itself, turned by a drag, the wheel and the keys (``view``'s page); the page
    sends ``{"yaw": deg, "pitch": deg, "zoom": factor}``, the turn since its last post
    (:func:`check_orbit`). The live page shows no widget for it.
"""

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ar_relight.core.errors import ParameterError

KINDS = ("button", "switch", "select", "page", "orbit")
# The largest turn one orbit post may ask for: a page posts at most every animation frame,
# so anything larger is not a drag (degrees; a zoom factor's bounds).
ORBIT_MAX_DEG = 360.0
ORBIT_ZOOM = (0.1, 10.0)


def check_bool(value, what):
    """A JSON boolean, returned as is; anything else (1, "true", null) is a ParameterError."""
    if not isinstance(value, bool):
        raise ParameterError(what, f"must be true or false, got {value!r}")
    return value


def check_orbit(value, what):
    """An orbit post ``{"yaw": deg, "pitch": deg, "zoom": factor}`` (each optional: 0, 0, 1)
    as (yaw, pitch, zoom) floats; anything else is a ParameterError naming ``what``.

    >>> check_orbit({"yaw": 5, "zoom": 0.5}, "view")
    (5.0, 0.0, 0.5)
    """
    if not isinstance(value, dict) or set(value) - {"yaw", "pitch", "zoom"}:
        raise ParameterError(what, f"expected {{\"yaw\": deg, \"pitch\": deg, \"zoom\": "
                                   f"factor}}, got {value!r}")
    out = []
    for key, default, lo, hi in (("yaw", 0.0, -ORBIT_MAX_DEG, ORBIT_MAX_DEG),
                                 ("pitch", 0.0, -ORBIT_MAX_DEG, ORBIT_MAX_DEG),
                                 ("zoom", 1.0, *ORBIT_ZOOM)):
        v = value.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
            raise ParameterError(what, f"{key} must be a number in [{lo:g}, {hi:g}], got {v!r}")
        out.append(float(v))
    return tuple(out)


@dataclass(frozen=True)
class Control:
    """One entry of a viewer's control table.

    Parameters
    ----------
    name : str
        What the page posts and the stats' ``controls`` field is keyed by.
    kind : str
        One of :data:`KINDS`.
    label : str
        The widget's text on the page.
    apply : callable or None
        ``apply(value) -> dict | None``, run on an executor thread with the checked value; an
        :class:`~ar_relight.core.errors.ArRelightError` it raises is a 400. None (and only
        None) for a ``page`` control.
    check : callable or None
        ``check(value) -> value``, raising a ParameterError that names the control and the
        value; None passes the value through (a button's is ignored).
    current : callable or None
        ``current() -> value``, the value the session holds now (switches and selects); the
        session puts it in its stats under ``controls``.
    choices : tuple of (value, label) pairs
        What a ``select`` offers.
    enabled : bool
        False: the page shows the widget disabled, with ``note`` as its tooltip, and the
        server refuses it, saying ``note``.
    note : str
        Why the control is disabled.
    """

    name: str
    kind: str
    label: str
    apply: Callable[[Any], dict | None] | None = None
    check: Callable[[Any], Any] | None = None
    current: Callable[[], Any] | None = None
    choices: tuple = ()
    enabled: bool = True
    note: str = ""

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"a control's name must be a non-empty string, got {self.name!r}")
        if self.kind not in KINDS:
            raise ValueError(f"control {self.name!r}: kind must be one of {', '.join(KINDS)}, "
                             f"got {self.kind!r}")
        if (self.apply is None) != (self.kind == "page"):
            raise ValueError(f"control {self.name!r}: a {self.kind} control "
                             + ("runs nothing on the server" if self.kind == "page"
                                else "needs apply"))
        if (self.kind == "select") != bool(self.choices):
            raise ValueError(f"control {self.name!r}: choices are for a select, and a select "
                             f"needs them")

    def run(self, value):
        """Check ``value`` and apply it; the answer's fields for the page (a dict)."""
        if self.kind == "page":
            raise ParameterError(self.name, "is a setting of the page alone; the server has "
                                            "nothing to do for it")
        if not self.enabled:
            raise ParameterError(self.name, self.note or "not available in this session")
        if self.check is not None:
            value = self.check(value)
        return self.apply(value) or {}

    def describe(self):
        """What the page needs to build this control's widget (JSON-able)."""
        return {"name": self.name, "kind": self.kind, "label": self.label,
                "choices": [{"value": v, "label": str(label)} for v, label in self.choices],
                "enabled": self.enabled, "note": self.note}


def check_controls(controls):
    """``controls`` as a tuple of :class:`Control` with distinct names (else TypeError or
    ValueError: a table is written by a program, not typed by a user)."""
    table = tuple(controls)
    for c in table:
        if not isinstance(c, Control):
            raise TypeError(f"controls must be Control entries, got {c!r}")
    names = [c.name for c in table]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"control names must be distinct; repeated: {', '.join(repeated)}")
    return table


def describe_controls(controls):
    """The table as the page reads it from ``/api/controls``: one dict per control, in
    order."""
    return [c.describe() for c in controls]


def find_control(controls, name):
    """The entry called ``name``; an unknown name is a ParameterError listing those the
    server takes."""
    for c in controls:
        if c.name == name:
            return c
    valid = [c.name for c in controls if c.kind != "page"]
    raise ParameterError("name", f"unknown control {name!r}; valid: "
                                 f"{', '.join(valid) if valid else 'none'}")


def run_control(controls, name, value):
    """Check and apply ``value`` for the control called ``name``; its answer (a dict)."""
    return find_control(controls, name).run(value)


def control_values(controls):
    """``{name: current value}`` of the controls that hold one (the stats' ``controls``)."""
    return {c.name: c.current() for c in controls if c.current is not None}
