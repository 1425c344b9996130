"""Time formulas ``f(t)``: safe parsing and exact differentiation.

The reference gap ``[gap].expr`` of a scenario file is a formula in ``t``,
untrusted input: :func:`~lti_microbots.numerics.formula_parser.parse_expression`
(defined in :mod:`lti_microbots.numerics.formula_parser`, with the time symbol
:data:`~lti_microbots.numerics.formula_parser.T`, the allowed names and functions
and the limits on size, depth and exponents) turns it into a sympy expression
without ever evaluating the text.

:class:`TimeFunction` wraps a parsed expression and evaluates it and its
exact derivatives ("jets", see :mod:`lti_microbots.numerics.jets`) on numpy
arrays. The derivatives are sympy's, computed on first use, and their size is
bounded (:data:`MAX_DERIVATIVE_NODES`) before they are computed.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import sympy

from lti_microbots.base.errors import InputError

from .formula_parser import (
    ALLOWED_FUNCTIONS,
    CONSTANT_NAMES,
    MAX_DEPTH,
    MAX_EXPONENT,
    MAX_NODES,
    MAX_TEXT_LENGTH,
    T,
    parse_expression,
)

__all__ = [
    "ALLOWED_FUNCTIONS",
    "CONSTANT_NAMES",
    "MAX_DEPTH",
    "MAX_DERIVATIVE_NODES",
    "MAX_EXPONENT",
    "MAX_NODES",
    "MAX_TEXT_LENGTH",
    "T",
    "TimeFunction",
    "parse_expression",
]
# ALLOWED_FUNCTIONS, CONSTANT_NAMES, MAX_DEPTH, MAX_EXPONENT, MAX_NODES, MAX_TEXT_LENGTH, T
# and parse_expression are defined in lti_microbots.numerics.formula_parser and import from
# here as before.

#: Largest accepted (estimated) size, in sympy nodes, of a derivative expression.
MAX_DERIVATIVE_NODES = 200_000


def _diff_size_bound(expr: sympy.Expr) -> int:
    """Cheap upper estimate of the node count of ``d expr / dt`` (before simplification)."""
    memo: dict[sympy.Basic, tuple[int, int, bool]] = {}

    def walk(e: sympy.Basic) -> tuple[int, int, bool]:
        hit = memo.get(e)
        if hit is not None:
            return hit
        if not e.args:
            res = (1, 1, e == T)
        else:
            sub = [walk(a) for a in e.args]
            size = 1 + sum(s for s, _, _ in sub)
            has_t = any(h for _, _, h in sub)
            if not has_t:
                d = 1
            elif isinstance(e, sympy.Add):
                d = 1 + sum(dd for _, dd, _ in sub)
            elif isinstance(e, sympy.Mul):
                d = 1 + sum(size - s + dd for s, dd, h in sub if h)
            elif isinstance(e, sympy.Pow) and sub[1][2]:  # b**c (c' log b + c b'/b)
                d = 2 * size + 10 + sub[0][1] + sub[1][1]
            else:  # b**c with constant c, functions: f'(u) * du, f'(u) about as big as f(u)
                d = size + 10 + sum(dd for _, dd, h in sub if h)
            res = (size, d, has_t)
        memo[e] = res
        return res

    return walk(expr)[1]


def _for_numpy(expr: sympy.Expr) -> sympy.Expr:
    """Rewrite what numpy cannot take: huge exact numbers, DiracDelta."""
    big = {r: sympy.Float(r) for r in expr.atoms(sympy.Rational) if abs(r.p) > 2**53 or r.q > 2**53}
    if big:
        expr = expr.xreplace(big)
    if expr.has(sympy.DiracDelta):  # from derivatives of Abs/sign: zero except at the kink
        expr = expr.replace(
            sympy.DiracDelta,
            lambda arg, *rest: sympy.Piecewise((sympy.nan, sympy.Eq(arg, 0)), (0, True)),
        )
    return expr


def _order_name(j: int) -> str:
    return "f(t)" if j == 0 else f"d^{j}f/dt^{j}"


@dataclass(frozen=True)
class TimeFunction:
    """A scalar function of time with exact derivatives, from a parsed formula.

    Parameters
    ----------
    expr : sympy.Expr
        Expression in :data:`~lti_microbots.numerics.formula_parser.T` only (e.g. from
        :func:`~lti_microbots.numerics.formula_parser.parse_expression`).
    text : str, optional
        The formula as written, quoted in error messages.
    max_order : int, optional
        Highest derivative order available (default 6).
    key : str, optional
        Key named in error messages (default ``"gap.expr"``).

    Attributes
    ----------
    _cache : dict
        Internal: the derivatives and compiled evaluators computed so far
        (not part of equality or the repr).

    Raises
    ------
    InputError
        If ``expr`` is not a sympy expression, depends on a symbol other
        than :data:`~lti_microbots.numerics.formula_parser.T`, or ``max_order`` is not an
        integer >= 0.

    Notes
    -----
    Derivatives (sympy) and their numpy functions (``sympy.lambdify`` of the
    validated expression, never of the text) are computed on first use and
    cached. Evaluation never raises on overflow or invalid operations: the
    values are returned (possibly ``inf``/``nan``); use :meth:`check_finite`.

    Examples
    --------
    >>> from lti_microbots.numerics.expressions import TimeFunction
    >>> f = TimeFunction.from_text("t**2 + 1")
    >>> f.jet([0.0, 1.0], 2)
    array([[1., 2.],
           [0., 2.],
           [2., 2.]])
    """

    expr: sympy.Expr
    text: str = ""
    max_order: int = 6
    key: str = "gap.expr"
    _cache: dict = field(default_factory=dict, init=False, compare=False, repr=False)

    def __post_init__(self):
        if not isinstance(self.expr, sympy.Expr):
            raise InputError(self.key, type(self.expr).__name__,
                             "expr must be a sympy expression; use TimeFunction.from_text "
                             "for a formula")
        if not self.expr.free_symbols <= {T}:
            extra = sorted(map(str, self.expr.free_symbols - {T}))
            raise InputError(self.key, str(self.expr),
                             f"must depend on lti_microbots.numerics.expressions.T only, "
                             f"not {extra}")
        if (
            not isinstance(self.max_order, int | np.integer)
            or isinstance(self.max_order, bool)
            or self.max_order < 0
        ):
            raise InputError("max_order", self.max_order, "must be an integer >= 0")
        self._cache["diff"] = [self.expr]
        self._cache["num"] = {}

    @classmethod
    def from_text(
        cls,
        text: str,
        constants: Mapping[str, float] | None = None,
        *,
        key: str = "gap.expr",
        max_order: int = 6,
    ) -> TimeFunction:
        """Parse ``text`` with :func:`.formula_parser.parse_expression` and wrap it.

        Parameters
        ----------
        text : str
            Formula in ``t`` (untrusted input is fine).
        constants : mapping of str to float, optional
            Named constants the formula may use.
        key : str, optional
            Key named in error messages.
        max_order : int, optional
            Highest derivative order available.

        Returns
        -------
        TimeFunction
        """
        return cls(parse_expression(text, constants, key=key), text, max_order, key)

    def _order(self, k) -> int:
        if isinstance(k, bool) or not isinstance(k, int | np.integer):
            raise InputError("k", k, "derivative order must be an integer")
        k = int(k)
        if not 0 <= k <= self.max_order:
            raise InputError("k", k, f"derivative order must be in 0..{self.max_order} (max_order)")
        return k

    def derivative_expr(self, k: int) -> sympy.Expr:
        """Exact ``k``-th derivative ``d^k f / dt^k`` as a sympy expression.

        Parameters
        ----------
        k : int
            Order, ``0 <= k <= max_order``.

        Returns
        -------
        sympy.Expr

        Raises
        ------
        InputError
            If ``k`` is not an integer in ``0..max_order``, or if the
            derivative would be unreasonably large (the formula is too
            complex to differentiate ``k`` times).
        """
        k = self._order(k)
        chain = self._cache["diff"]
        while len(chain) <= k:
            previous = chain[-1]
            bound = _diff_size_bound(previous)
            if bound > MAX_DERIVATIVE_NODES:
                raise InputError(
                    self.key,
                    self.text,
                    f"derivative of order {len(chain)} is too large to compute "
                    f"(about {bound} > {MAX_DERIVATIVE_NODES} nodes); simplify the formula",
                )
            chain.append(sympy.diff(previous, T))
        return chain[k]

    def _function(self, k: int) -> Callable:
        functions = self._cache["num"]
        if k not in functions:
            expr = _for_numpy(self.derivative_expr(k))
            # modules=[np]: the printer and the functions of modules="numpy" (the same code
            # and the same numpy objects), without sympy's one-off "from numpy import *",
            # which loads numpy.f2py, numpy.testing, numpy.ma, ... (0.1 s at start-up)
            functions[k] = sympy.lambdify(T, expr, modules=[np], cse=True)
        return functions[k]

    def jet(self, t, k: int = 0) -> np.ndarray:
        """Values and derivatives up to order ``k`` at times ``t``.

        Parameters
        ----------
        t : float or array_like
            Time(s) [s].
        k : int, optional
            Highest order, ``0 <= k <= max_order`` (default 0).

        Returns
        -------
        numpy.ndarray
            Float array of shape ``(k + 1,) + numpy.shape(t)`` with
            ``out[j] = d^j f / dt^j (t)``; constant derivatives are broadcast.
            Non-finite values are returned as they come (no warning).
        """
        k = self._order(k)
        times = np.asarray(t, dtype=float)
        out = np.empty((k + 1,) + times.shape)
        for j in range(k + 1):
            function = self._function(j)
            with np.errstate(all="ignore"):
                try:
                    value = function(times)
                except (NameError, TypeError) as exc:  # a function numpy lacks
                    raise InputError(
                        self.key,
                        self.text,
                        f"{_order_name(j)} cannot be evaluated numerically ({exc})",
                    ) from None
            if np.iscomplexobj(value):  # not expected (expressions are real); be safe
                value = np.where(np.imag(value) == 0, np.real(value), np.nan)
            out[j] = value
        return out

    def __call__(self, t):
        """Value ``f(t)``: a numpy scalar for scalar ``t``, else an array like ``t``."""
        return self.jet(t, 0)[0]

    def check_finite(self, t, k: int = 0, key: str | None = None) -> np.ndarray:
        """Check that ``f`` and its derivatives up to ``k`` are finite at ``t``.

        Parameters
        ----------
        t : float or array_like
            Time(s) [s].
        k : int, optional
            Highest order checked (default 0).
        key : str, optional
            Key named in the error (default: this function's ``key``).

        Returns
        -------
        numpy.ndarray
            The jet, as :meth:`jet` returns it.

        Raises
        ------
        InputError
            Naming the earliest time at which some derivative is not finite,
            e.g. ``gap.expr = 'log(t)': f(t) is not finite at t = 0 s``.
        """
        out = self.jet(t, k)
        bad = ~np.isfinite(out)
        if bad.any():
            times = np.broadcast_to(np.asarray(t, dtype=float), out.shape[1:]).ravel()
            flat = bad.reshape(k + 1, -1)
            where = np.flatnonzero(flat.any(axis=0))
            i = where[np.argsort(times[where], kind="stable")[0]]  # earliest (nan last)
            j = int(np.argmax(flat[:, i]))
            raise InputError(
                key or self.key,
                self.text,
                f"{_order_name(j)} is not finite at t = {times[i]:.6g} s",
            )
        return out
