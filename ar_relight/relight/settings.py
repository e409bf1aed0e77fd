"""A method's settings from the values a user gave by name, as the command line takes them.

Every method declares its settings (:mod:`.methods`); a command offers one flag per setting
name across the methods it shows (a setting several methods share is one flag), plus one
count of lighting coefficients, ``--light-coeffs``, which sets whichever setting the method
counts its light with (``LightCoeffs.param``). A value given for a setting that the chosen
method does not have is refused, naming the ones it has, rather than silently ignored. The
settings are checked against the transfer's resolution before any transfer is computed.
"""

from ar_relight.core.errors import InputError
from ar_relight.lighting.grid import check_grid_memory, check_keep
from ar_relight.relight.methods import METHODS


def flag_params(m):
    """Method ``m``'s settings that are flags of their own: all but the one a lighting
    coefficient count sets (``--light-coeffs`` sets it, whatever the method calls it)."""
    skip = m.light_coeffs.param if m.light_coeffs else None
    return [p for p in m.params if p.name != skip]


def shared_flags(methods):
    """One entry per setting name among ``methods``' flags, in declaration order:
    ``[(param, [names of the methods that have it]), ...]`` (the first method's declaration
    of a shared setting stands for all)."""
    seen = {}
    for m in methods:
        for prm in flag_params(m):
            seen.setdefault(prm.name, (prm, []))[1].append(m.name)
    return list(seen.values())


def method_settings(m, given, light_coeffs=None):
    """Every setting of method ``m``, checked by its declaration, defaults filled in.

    ``given``: a mapping holding, under each method setting's name, the value given for it
    (None: not given; other keys are ignored); ``light_coeffs``: the count ``--light-coeffs``
    gave, or None. A value for another method's setting is refused, naming the flags this
    method has.
    """
    flags = {p.name: p for meth in METHODS.values() for p in flag_params(meth)}
    values = {name: given[name] for name in flags if given.get(name) is not None}
    own = {p.name for p in m.params}
    for name in values:
        if name not in own:
            valid = [p.flag for p in flag_params(m)] + (["--light-coeffs"] if m.light_coeffs
                                                        else [])
            raise InputError(flags[name].flag, f"not a setting of method {m.name} (its "
                                               f"settings: {', '.join(valid) or 'none'})")
    return m.settings(light_coeffs, **values)


def check_fit(settings, res, what="keep"):
    """A method's settings (:func:`method_settings`'s) against the transfer resolution
    ``res``, before any transfer is computed: the lighting coefficients kept per grid normal
    (at most res * res; a ParameterError names ``what``) and whether the grid fits in memory.
    Settings without a grid (the peers', exact's) pass."""
    if settings.get("keep") is not None:
        check_keep(settings["keep"], res, what)
    if "grid" in settings:
        check_grid_memory(settings["grid"], res, settings["env_height"],
                          settings["subsamples"])


def check_transfer_coeffs(m, transfer_coeffs):
    """``--transfer-coeffs`` is the paper's budget: given with a method whose budget is
    another setting, it is refused, naming how that method's budget is set."""
    b = m.budget
    if transfer_coeffs is not None and b is not None and b.name != "transfer_coeffs":
        raise InputError("--transfer-coeffs", f"not a setting of method {m.name} (its "
                                              f"budget, {b.help}, starts from "
                                              f"--light-coeffs), got {transfer_coeffs!r}")
