"""Scalar checks and declared parameters: one rule per value, the parameter named."""

import math

import numpy as np
import pytest

from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.params import Param, resolve
from ar_relight.core.validate import check_int, check_number, is_integer


def test_integers_are_integers_and_bools_are_not():
    assert all(is_integer(v) for v in (0, -3, np.int16(4), np.uint64(7)))
    assert not any(is_integer(v) for v in (True, False, np.bool_(True), 2.0, "2", None))
    assert check_int(np.int64(5), "n", 1, 5) == 5 and type(check_int(np.int64(5), "n")) is int
    for bad in (True, 2.5, "3", None, 0, 6):
        with pytest.raises(ParameterError, match=r"^n: must be an integer in 1\.\.5, got "):
            check_int(bad, "n", 1, 5)
    assert check_int(None, "n", 1, allow_none=True) is None
    with pytest.raises(ParameterError, match=r"^n: must be an integer >= 1 \(or none\), got 0"):
        check_int(0, "n", 1, allow_none=True)


def test_numbers_are_finite_and_in_range():
    assert check_number(np.float32(0.5), "x", 0, 1) == 0.5
    for bad in (math.nan, math.inf, -math.inf, True, "1", None):
        with pytest.raises(ParameterError, match=r"^x: must be a finite number"):
            check_number(bad, "x")
    with pytest.raises(ParameterError, match=r"^x: must be a finite number > 0 and < 90, got 90"):
        check_number(90, "x", 0, 90, lo_open=True, hi_open=True)
    assert check_number(0, "x", 0, 90, hi_open=True) == 0.0


def test_a_parameter_error_is_an_input_error_naming_the_parameter():
    e = ParameterError("grid", "must be an integer >= 2, got 1")
    assert isinstance(e, InputError) and e.what == "grid" and str(e).startswith("grid: ")


def test_a_declaration_checks_its_type_domain_and_rule():
    def even(v, what):
        if v % 2:
            raise ParameterError(what, f"must be even, got {v}")
        return v

    p = Param("count", 4, "how many", lo=2, hi=10, rule=even)
    assert p.flag == "--count" and p.check(6) == 6 and "default 4" in p.help_text()
    for bad, words in ((1, "2..10"), (7, "even"), (True, "integer"), (4.0, "integer")):
        with pytest.raises(ParameterError, match=words):
            p.check(bad)
    with pytest.raises(ParameterError, match=r"^light: "):
        p.check(3, "light")  # a caller may check it under another name
    f = Param("cap_deg", 0.0, "cap", kind=float, lo=0, hi=90, hi_open=True)
    assert f.flag == "--cap-deg" and f.check(np.float32(10)) == 10.0
    with pytest.raises(ParameterError, match="nan"):
        f.check(math.nan)
    # A parameter whose default is None takes None as "not set".
    assert Param("keep", None, "kept", lo=1).check(None) is None


def test_resolve_fills_defaults_and_refuses_names_nobody_declared():
    params = (Param("grid", 32, "g", lo=2), Param("sources", 16, "s", lo=0))
    assert resolve(params, {}, "method paper") == {"grid": 32, "sources": 16}
    assert resolve(params, {"grid": 8, "sources": None}, "x") == {"grid": 8, "sources": 16}
    with pytest.raises(ParameterError, match=r"^order: not a setting of method paper \(its "
                                             r"settings: grid, sources\)"):
        resolve(params, {"order": 3}, "method paper")
    with pytest.raises(ParameterError, match=r"^grid: "):
        resolve(params, {"grid": 1}, "x")


def test_a_str_setting_takes_only_its_choices():
    p = Param("shading", "cpu", "where shading runs", kind=str, choices=("cpu", "gl"))
    assert p.check("gl") == "gl"
    with pytest.raises(ParameterError, match=r"shading: must be one of cpu, gl, got 'vulkan'"):
        p.check("vulkan")
