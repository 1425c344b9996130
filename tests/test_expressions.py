"""Tests of the safe formula parser and of TimeFunction jets."""

from __future__ import annotations

import builtins
import dataclasses
import math
import os
import warnings

import mpmath
import numpy as np
import pytest
import sympy
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from lti_microbots.base.errors import InputError
from lti_microbots.numerics.expressions import (
    ALLOWED_FUNCTIONS,
    CONSTANT_NAMES,
    MAX_TEXT_LENGTH,
    T,
    TimeFunction,
    parse_expression,
)

SIM1 = "1e-3*(12 - exp(0.01*chi4/chi3*t))"
SIM2 = "1.25e-2*(1 + (-0.75)*sin(3*t)*exp(-0.5*t))**(-1/4)"

CONSTANTS = {
    "a1": 255.3,
    "a2": 174.6,
    "alpha1": 151.0,
    "alpha2": 163.0,
    "e1": 3.01e-8,
    "e2": 1.65e-8,
    "chi1": -81.0,
    "chi2": 12.5,
    "chi3": 2.0,
    "chi4": 60.0,
}
C_SIM1 = 0.01 * CONSTANTS["chi4"] / CONSTANTS["chi3"]  # exponent rate of sim1 [1/s]

TIMES = [0.0, 0.3, 1.1, 2.7, 4.9]


# ---------------------------------------------------------------- the paper gaps


def test_api_constants():
    assert CONSTANT_NAMES == (
        "a1", "a2", "alpha1", "alpha2", "e1", "e2", "chi1", "chi2", "chi3", "chi4"
    )  # fmt: skip
    assert set(ALLOWED_FUNCTIONS) == {
        "exp", "log", "sqrt", "sin", "cos", "tan", "tanh", "sinh", "cosh", "atan"
    }  # fmt: skip
    assert T.name == "t" and T.is_real


def test_sim1_parses_to_an_expression_in_t():
    expr = parse_expression(SIM1, CONSTANTS)
    assert isinstance(expr, sympy.Expr)
    assert expr.free_symbols == {T}


def test_sim1_against_closed_form():
    f = TimeFunction.from_text(SIM1, CONSTANTS)
    t = np.linspace(0.0, 5.0, 11)
    jet = f.jet(t, 6)
    assert jet.shape == (7, 11)
    growth = np.exp(C_SIM1 * t)
    assert_allclose(jet[0], 1e-3 * (12.0 - growth), rtol=1e-13)
    for k in range(1, 7):
        assert_allclose(jet[k], -1e-3 * C_SIM1**k * growth, rtol=1e-12, err_msg=f"order {k}")


def _mp_sim1(s):
    c = mpmath.mpf("0.01") * CONSTANTS["chi4"] / CONSTANTS["chi3"]
    return mpmath.mpf("1e-3") * (12 - mpmath.exp(c * s))


def _mp_sim2(s):
    return mpmath.mpf("1.25e-2") * (
        1 - mpmath.mpf("0.75") * mpmath.sin(3 * s) * mpmath.exp(-s / 2)
    ) ** mpmath.mpf("-0.25")


@pytest.mark.parametrize(("text", "reference"), [(SIM1, _mp_sim1), (SIM2, _mp_sim2)])
def test_paper_gaps_against_mpmath_differentiation(text, reference):
    """Independent route: hand-written mpmath function, high-precision numerical diff."""
    f = TimeFunction.from_text(text, CONSTANTS)
    jet = f.jet(TIMES, 6)
    with mpmath.workdps(40):
        expected = np.array(
            [[float(mpmath.diff(reference, mpmath.mpf(s), k)) for s in TIMES] for k in range(7)]
        )
    for k in range(7):
        assert_allclose(jet[k], expected[k], rtol=1e-10, atol=0, err_msg=f"order {k}")


def test_sim2_against_independent_sympy_expression():
    """Independent route: the formula retyped with exact rationals, diff by sympy."""
    s = sympy.Symbol("s")
    g = sympy.Rational(125, 10_000) * (
        1 - sympy.Rational(3, 4) * sympy.sin(3 * s) * sympy.exp(-s / 2)
    ) ** sympy.Rational(-1, 4)
    f = TimeFunction.from_text(SIM2)
    jet = f.jet(np.array(TIMES), 6)
    for k in range(7):
        dk = sympy.diff(g, s, k)
        expected = [float(dk.evalf(30, subs={s: sympy.Float(x, 30)})) for x in TIMES]
        assert_allclose(jet[k], expected, rtol=1e-11, err_msg=f"order {k}")
        # and the sympy derivative itself agrees pointwise
        mine = f.derivative_expr(k)
        assert float(mine.subs(T, 0.3)) == pytest.approx(float(dk.subs(s, 0.3)), rel=1e-11)


def test_sim2_values_at_zero():
    f = TimeFunction.from_text(SIM2)
    assert float(f(0.0)) == pytest.approx(1.25e-2, rel=1e-15)


@pytest.mark.parametrize(
    "text",
    [
        "atan(t)*tanh(2*t)",
        "sqrt(t + 1)*log(t + 2)",
        "cosh(t)/sinh(t + 1)",
        "tan(t/3)**2 - cos(pi*t)",
        "(1 + t**2)**(-3/2)",
        "a1*exp(-alpha1*t/100) + e1*1e8",
    ],
)
def test_all_functions_against_mpmath(text):
    f = TimeFunction.from_text(text, CONSTANTS)
    # the same formula for mpmath, written independently of the parser
    namespace = {name: getattr(mpmath, name) for name in ALLOWED_FUNCTIONS}
    namespace.update(pi=mpmath.pi, **{k: mpmath.mpf(v) for k, v in CONSTANTS.items()})
    reference = {
        "atan(t)*tanh(2*t)": lambda s: mpmath.atan(s) * mpmath.tanh(2 * s),
        "sqrt(t + 1)*log(t + 2)": lambda s: mpmath.sqrt(s + 1) * mpmath.log(s + 2),
        "cosh(t)/sinh(t + 1)": lambda s: mpmath.cosh(s) / mpmath.sinh(s + 1),
        "tan(t/3)**2 - cos(pi*t)": lambda s: mpmath.tan(s / 3) ** 2 - mpmath.cos(mpmath.pi * s),
        "(1 + t**2)**(-3/2)": lambda s: (1 + s**2) ** mpmath.mpf(-1.5),
        "a1*exp(-alpha1*t/100) + e1*1e8": lambda s: (
            namespace["a1"] * mpmath.exp(-namespace["alpha1"] * s / 100)
            + namespace["e1"] * mpmath.mpf(10) ** 8
        ),
    }[text]
    times = [0.1, 0.6, 1.7]
    jet = f.jet(times, 4)
    with mpmath.workdps(40):
        for k in range(5):
            expected = [float(mpmath.diff(reference, mpmath.mpf(x), k)) for x in times]
            assert_allclose(jet[k], expected, rtol=1e-10, atol=1e-300, err_msg=f"order {k}")


def test_integer_literal_exponents_stay_exact():
    assert parse_expression("t**3") == T**3
    f = TimeFunction.from_text("t**3")
    assert f.derivative_expr(2) == 6 * T
    assert f.derivative_expr(4) == 0


def test_constants_are_substituted_as_floats():
    expr = parse_expression("chi3*t", {"chi3": 2.5})
    assert expr == sympy.Float(2.5) * T
    assert parse_expression("pi") == sympy.Float(math.pi) or parse_expression("pi") == sympy.pi


def test_whitespace_and_newlines_are_fine():
    assert parse_expression("  t +\n 1 ") == parse_expression("t + 1")
    assert parse_expression("(t\n + 1)") == parse_expression("t + 1")


# ---------------------------------------------------------------- refusals


REFUSED = [
    # code execution attempts
    ("__import__('os').system('x')", "attribute access"),
    ("__import__('os')", "'__import__' is not allowed"),
    ("os.system('x')", "attribute access"),
    ("t.real", "attribute access"),
    ("exec('1')", "'exec' is not allowed"),
    ("eval('1')", "'eval' is not allowed"),
    ("open('/etc/passwd')", "'open' is not allowed"),
    ("(lambda: 1)()", "only these functions may be called"),
    ("lambda: t", "lambda"),
    ("t[0]", "subscripts"),
    ("[t for t in (1, 2)]", "comprehensions"),
    ("(x for x in t)", "comprehensions"),
    ("{x: 1 for x in t}", "comprehensions"),
    ("exp(*t)", "starred"),
    ("exp(t=1)", "keyword arguments"),
    ("exp(x=t)", "keyword arguments"),
    ("exp(t, t)", "exactly one argument (2 given)"),
    ("exp()", "exactly one argument (0 given)"),
    ("t < 1", "comparisons"),
    ("1 < t < 2", "comparisons"),
    ("t and 1", "boolean operators"),
    ("t or 1", "boolean operators"),
    ("not t", "'not'"),
    ("t if t else 1", "conditional"),
    ("(x := 1)", "assignment expressions"),
    ("f'{t}'", "f-strings"),
    ("'abc'", "strings"),
    ("b'abc'", "strings"),
    ("1j", "complex"),
    ("t + 2j", "complex"),
    ("True", "booleans"),
    ("None", "None"),
    ("...", "Ellipsis"),
    ("[t]", "lists"),
    ("(t, t)", "tuples"),
    ("{t}", "sets"),
    ("{1: t}", "dicts"),
    ("t // 2", "'//'"),
    ("t % 2", "'%'"),
    ("t @ t", "'@'"),
    ("t | 1", "bitwise operator '|'"),
    ("t & 1", "bitwise operator '&'"),
    ("t ^ 1", "bitwise operator '^'"),
    ("t << 1", "bitwise operator '<<'"),
    ("t >> 1", "bitwise operator '>>'"),
    ("~t", "bitwise operator '~'"),
    # names and calls
    ("os", "name 'os' is not allowed (allowed: t, pi"),
    ("x + t", "name 'x' is not allowed"),
    ("chi3*t", "constant 'chi3' has no value here"),
    ("exp", "function 'exp' must be called"),
    ("t(1)", "function 't' is not allowed (allowed functions: exp, log"),
    ("abs(t)", "function 'abs' is not allowed"),
    ("sympy.exp(t)", "attribute access"),
    # syntax
    ("t +", "invalid syntax"),
    ("x = 1", "invalid syntax"),
    ("import os", "invalid syntax"),
    ("t; t", "invalid syntax"),
    ("(" * 300 + "t" + ")" * 300, "invalid syntax"),
    ("", "empty"),
    ("   ", "empty"),
    # numbers and resources
    ("9**9**9", "exponent 3.8742e+08 is too large"),
    ("t**101", "exponent 101 is too large"),
    ("t**-101", "exponent -101 is too large"),
    ("t**1e300", "too large"),
    ("2**(99 + 2)", "exponent 101 is too large"),
    ("1e999", "too large"),
    ("1" + "0" * 400, "too large"),
    ("1e300*1e300", "not a finite real number"),
    ("(1e300*t)**100", "overflows double precision"),
    ("exp(t)*exp(exp(t)*exp(1e300 - t) - t)", "overflows double precision"),
    ("exp(exp(exp(exp(100))))", "not a finite real number"),
    ("1/0", "division by zero"),
    ("t/(t - t)", "division by zero"),
    ("log(0)", "not a finite real number"),
    ("sqrt(-1)", "not a finite real number"),
    ("sqrt(-t**2)", "not real-valued"),
    ("t+" * 600 + "t", "too long"),
    ("+".join(["t"] * 300), "too large"),
    ("sin(" * 101 + "t" + ")" * 101, "nested too deeply"),
]


@pytest.mark.parametrize(("text", "fragment"), REFUSED)
def test_refused(text, fragment):
    with pytest.raises(InputError) as info:
        parse_expression(text, {"a1": 1.0})
    error = info.value
    assert isinstance(error, ValueError)
    assert error.key == "gap.expr"
    assert error.value == text
    assert str(error).startswith("gap.expr = ")
    assert fragment in error.rule, error.rule


def test_refusal_message_names_the_offending_piece():
    with pytest.raises(InputError) as info:
        parse_expression("1 + t*__import__('os').getcwd()")
    assert "attribute access is not allowed: \"__import__('os').getcwd\"" in str(info.value)


def test_unknown_name_lists_allowed_names():
    with pytest.raises(InputError) as info:
        parse_expression("foo*t", dict.fromkeys(CONSTANT_NAMES, 1.0))
    assert "(allowed: t, pi, a1, a2, alpha1, alpha2, e1, e2, chi1, chi2, chi3, chi4)" in str(
        info.value
    )


def test_custom_key_and_long_value_truncated():
    text = "t + " * 30 + "os"
    with pytest.raises(InputError) as info:
        parse_expression(text, key="scenario.gap")
    message = str(info.value)
    assert message.startswith("scenario.gap = ")
    assert "..." in message and len(message) < 300
    assert "name 'os' is not allowed" in message


def test_non_string_text():
    with pytest.raises(InputError, match="must be a string"):
        parse_expression(3.0)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("constants", "fragment"),
    [
        ({"chi3": float("nan")}, "finite"),
        ({"chi3": float("inf")}, "finite"),
        ({"chi3": "abc"}, "finite"),
        ({"chi3": True}, "finite"),
        ({"t": 1.0}, "reserved"),
        ({"pi": 3.0}, "reserved"),
        ({"exp": 1.0}, "reserved"),
        ({"not a name": 1.0}, "identifiers"),
    ],
)
def test_bad_constants(constants, fragment):
    with pytest.raises(InputError) as info:
        parse_expression("t", constants)
    assert fragment in info.value.rule


def test_text_length_limit_is_inclusive():
    text = "t" + " " * (MAX_TEXT_LENGTH - 1)
    assert parse_expression(text) == T
    with pytest.raises(InputError, match="too long"):
        parse_expression(text + " ")


def test_nothing_is_executed(tmp_path, monkeypatch):
    target = tmp_path / "pwned"
    calls = []
    monkeypatch.setattr(os, "system", lambda *a, **k: calls.append(("system", a)))
    real_open = builtins.open

    def spy_open(file, *args, **kwargs):
        if str(file) == str(target):
            calls.append(("open", file))
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", spy_open)
    payloads = [
        f"__import__('os').system('touch {target}')",
        f"open({str(target)!r}, 'w').write('x')",
        f"exec(\"open({str(target)!r}, 'w')\")",
        f"eval(\"__import__('os').system('touch {target}')\")",
        f"__import__('pathlib').Path({str(target)!r}).touch()",
        f"t + (lambda: open({str(target)!r}, 'w'))()",
        f"[open({str(target)!r}, 'w') for _ in (1,)]",
        "().__class__.__base__.__subclasses__()",
        f"exp(t)*__import__('os').system('touch {target}')",
    ]
    for payload in payloads:
        with pytest.raises(InputError):
            TimeFunction.from_text(payload)
    assert not target.exists()
    assert calls == []


# ---------------------------------------------------------------- property tests

ALLOWED_TOKENS = [
    "t", "pi", "a1", "chi3", "1", "2", "0", "2.5", "1e-3", "1e3", "+", "-", "*", "/", "**",
    "(", ")", " ", *(f"{name}(" for name in ALLOWED_FUNCTIONS),
]  # fmt: skip
DISALLOWED_TOKENS = [
    "__import__", "os", ".", "[", "]", "lambda", ":", "//", "%", "@", " if ", " else ", "==",
    " and ", "'x'", ",", "=", "9**9**9", "~", "|", "1j", "True", "None", "x", "abs(", "**100",
    "1e999", "\\", "\n", "#", "{", "}", "*", "exp(t=", "0",
]  # fmt: skip
SOUP_CONSTANTS = {"a1": 2.0, "chi3": -0.5}


def _assert_parse_is_clean(text: str):
    try:
        expr = parse_expression(text, SOUP_CONSTANTS)
    except InputError:
        return None
    assert isinstance(expr, sympy.Expr)
    assert expr.free_symbols <= {T}
    return expr


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=80))
def test_random_text_parses_or_refuses_cleanly(text):
    _assert_parse_is_clean(text)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.sampled_from(ALLOWED_TOKENS + DISALLOWED_TOKENS), max_size=25))
def test_token_soup_parses_or_refuses_cleanly(tokens):
    text = "".join(tokens)
    expr = _assert_parse_is_clean(text)
    if expr is not None:
        f = TimeFunction(expr, text, max_order=2)
        try:
            jet = f.jet(np.array([-0.5, 0.0, 0.7]), 2)
        except InputError:  # only the derivative size guard may refuse
            return
        assert jet.shape == (3, 3) and jet.dtype == float


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(ALLOWED_TOKENS), max_size=25))
def test_allowed_token_soup_parses_or_refuses_cleanly(tokens):
    _assert_parse_is_clean("".join(tokens))


# Random well-formed formulas, with an independent evaluator next to the text.
def _leaf():
    return st.one_of(
        st.just(("t", lambda s, lib: s)),
        st.just(("pi", lambda s, lib: lib.pi)),
        st.sampled_from(sorted(SOUP_CONSTANTS)).map(
            lambda n: (n, lambda s, lib, n=n: lib.mpf(SOUP_CONSTANTS[n]))
        ),
        st.sampled_from(["1", "2", "3", "0.5", "1.5e-1", "7"]).map(
            lambda x: (x, lambda s, lib, x=x: lib.mpf(x))
        ),
    )


def _combine(children):
    def binary(args):
        (a, fa), op, (b, fb) = args
        ops = {
            "+": lambda x, y: x + y,
            "-": lambda x, y: x - y,
            "*": lambda x, y: x * y,
            "/": lambda x, y: x / y,
        }
        return f"({a}){op}({b})", lambda s, lib: ops[op](fa(s, lib), fb(s, lib))

    def power(args):
        (a, fa), n = args
        return f"({a})**{n}", lambda s, lib: lib.power(fa(s, lib), n)

    def call(args):
        name, (a, fa) = args
        return f"{name}({a})", lambda s, lib: getattr(lib, name)(fa(s, lib))

    def negate(child):
        a, fa = child
        return f"-({a})", lambda s, lib: -fa(s, lib)

    return st.one_of(
        st.tuples(children, st.sampled_from("+-*/"), children).map(binary),
        st.tuples(children, st.integers(-3, 3)).map(power),
        st.tuples(st.sampled_from(ALLOWED_FUNCTIONS), children).map(call),
        children.map(negate),
    )


def _reference(fn, s):
    """Evaluate at 40 digits; None where undefined, complex or huge."""
    try:
        with mpmath.workdps(40):
            value = fn(mpmath.mpf(s), mpmath)
            if not isinstance(value, mpmath.mpf) or not mpmath.isfinite(value):
                return None
            if abs(value) > 1e8:
                return None
            return float(value)
    except (ZeroDivisionError, ValueError, OverflowError):
        return None


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.recursive(_leaf(), _combine, max_leaves=6))
def test_random_formulas_match_independent_evaluation(formula):
    text, fn = formula
    expr = _assert_parse_is_clean(text)
    s = 0.7
    expected = _reference(fn, s)
    if expected is None:
        event("undefined at t = 0.7")
        return  # undefined or huge at s: only the clean parse/refusal matters
    # well-conditioned? (a nearby point gives nearly the same value)
    nearby = _reference(fn, s * (1 + 1e-12))
    if nearby is None or abs(nearby - expected) > 1e-6 * abs(expected) + 1e-9:
        event("ill-conditioned at t = 0.7")
        return
    event("compared")
    assert expr is not None, f"{text!r} was refused although finite at t = {s}"
    value = float(TimeFunction(expr, text, max_order=0)(s))
    assert value == pytest.approx(expected, rel=1e-7, abs=1e-9), text


# ---------------------------------------------------------------- jets, shapes, caching


@pytest.mark.parametrize("shape", [(), (1,), (5,), (2, 3), (0,)])
def test_jet_shape_and_broadcasting(shape):
    f = TimeFunction.from_text(SIM2)
    t = np.linspace(0.0, 1.0, math.prod(shape)).reshape(shape)
    jet = f.jet(t, 3)
    assert jet.shape == (4,) + shape
    assert jet.dtype == np.float64
    assert f(t).shape == shape
    if shape:
        flat = np.ravel(t)
        assert_allclose(np.ravel(jet[2]), [f.jet(x, 2)[2] for x in flat], rtol=1e-14)


def test_scalar_and_list_inputs():
    f = TimeFunction.from_text("t**2")
    assert f.jet(2.0, 2).shape == (3,)
    assert_allclose(f.jet(2.0, 2), [4.0, 4.0, 2.0])
    assert_allclose(f.jet([1.0, 2.0], 1), [[1.0, 4.0], [2.0, 4.0]])
    value = f(3.0)
    assert np.ndim(value) == 0 and float(value) == 9.0


def test_constant_derivatives_are_broadcast():
    t = np.arange(6.0).reshape(2, 3)
    f = TimeFunction.from_text("3*t**2 + 2")
    jet = f.jet(t, 6)
    assert jet.shape == (7, 2, 3)
    assert_allclose(jet[0], 3 * t**2 + 2)
    assert_allclose(jet[1], 6 * t)
    assert_allclose(jet[2], np.full((2, 3), 6.0))
    assert_allclose(jet[3:], 0.0)
    constant = TimeFunction.from_text("2.5")
    jet = constant.jet(t, 2)
    assert_allclose(jet[0], np.full((2, 3), 2.5))
    assert_allclose(jet[1:], 0.0)
    assert constant(t).shape == (2, 3)


def test_order_limits():
    f = TimeFunction.from_text("sin(t)", max_order=2)
    f.jet(0.0, 2)
    for bad in (3, -1, 1.5, True):
        with pytest.raises(ValueError):
            f.jet(0.0, bad)
    with pytest.raises(ValueError):
        f.derivative_expr(3)
    g = TimeFunction.from_text("sin(t)")
    assert g.max_order == 6
    assert g.jet(0.0, 6).shape == (7,)
    with pytest.raises(ValueError):
        g.jet(0.0, 7)


def test_derivatives_are_cached_and_exact():
    f = TimeFunction.from_text("exp(2*t)*sin(t)")
    d3 = f.derivative_expr(3)
    assert f.derivative_expr(3) is d3
    assert sympy.simplify(d3 - sympy.diff(f.expr, T, 3)) == 0
    assert f._function(2) is f._function(2)


def test_time_function_is_frozen_hashable_and_validated():
    f = TimeFunction.from_text("t + 1")
    g = TimeFunction(parse_expression("t + 1"), "t + 1")
    assert f == g and hash(f) == hash(g)
    f.jet(0.0, 3)  # caches do not take part in equality
    assert f == g
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.text = "x"  # type: ignore[misc]
    with pytest.raises(InputError, match="must be a sympy expression"):
        TimeFunction("t + 1")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        TimeFunction(sympy.Symbol("x") * T)
    with pytest.raises(ValueError):
        TimeFunction(T, "t", -1)


def test_numpy_warnings_do_not_escape():
    f = TimeFunction.from_text("exp(1000*t) + log(t) + sqrt(t)")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jet = f.jet(np.array([-1.0, 0.0, 10.0]), 2)
    assert not np.isfinite(jet).all()


def test_check_finite_names_the_first_bad_time():
    f = TimeFunction.from_text("log(t)")
    with pytest.raises(InputError) as info:
        f.check_finite([1.0, 0.5, 0.0, -1.0])
    assert str(info.value) == "gap.expr = 'log(t)': f(t) is not finite at t = -1 s"
    g = TimeFunction.from_text("sqrt(t)")
    jet = g.check_finite([0.0, 1.0], 0)
    assert jet.shape == (1, 2)
    with pytest.raises(InputError) as info:
        g.check_finite([2.0, 0.0, 1.0], 1, key="scenario.gap")
    assert info.value.key == "scenario.gap"
    assert "d^1f/dt^1 is not finite at t = 0 s" in str(info.value)
    h = TimeFunction.from_text("1/(t - 0.123)")
    with pytest.raises(InputError, match=r"not finite at t = 0\.123 s"):
        h.check_finite(np.array([0.5, 0.123, 0.2]), 2)


def test_kink_derivatives_evaluate():
    f = TimeFunction.from_text("sqrt(t**2)")  # sympy: Abs(t)
    jet = f.jet([-1.0, 1.0], 3)
    assert_allclose(jet, [[1, 1], [-1, 1], [0, 0], [0, 0]])


def test_derivative_size_guard():
    text = "*".join(f"sin({i}*t)" for i in range(1, 40))
    f = TimeFunction.from_text(text)
    f.jet(0.3, 1)
    with pytest.raises(InputError, match="too large to compute"):
        f.jet(0.3, 6)


def test_huge_integer_exponents_evaluate():
    f = TimeFunction.from_text("((t**100)**100)**100")
    assert f.expr == T**1_000_000
    jet = f.jet([0.5, 1.0], 1)
    assert_allclose(jet, [[0.0, 1.0], [0.0, 1e6]])
