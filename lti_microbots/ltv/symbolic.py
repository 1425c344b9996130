"""Exact derivative jets and LTV systems from sympy formulas.

A user with a linear time-varying system of their own writes its matrices
as sympy expressions of a time symbol; :func:`ltv_from_matrices` turns them
into an :class:`~lti_microbots.ltv.system.LTVSystem` whose ``jet(t, k)`` gives the
exact derivatives (``sympy.diff``, then ``sympy.lambdify`` of the
*expressions*), so :meth:`~lti_microbots.ltv.system.LTVSystem.controllability_matrix`
(Silverman-Meadows), :meth:`~lti_microbots.ltv.system.LTVSystem.observability_matrix`,
the triangular form and the Gramians work with no hand-written derivative::

    import sympy as sp
    from lti_microbots.ltv.symbolic import ltv_from_matrices

    t = sp.Symbol("t")
    sys = ltv_from_matrices(sp.Matrix([[0, t], [0, 0]]), sp.Matrix([0, 1]), t=t)
    sys.controllability_matrix(2.0)        # [[0, 2], [1, 0]]: det = -t

:func:`ltv_from_model` linearizes a nonlinear model ``x' = f(x, u, t)``
along a trajectory ``x_r(t), u_r(t)`` given as sympy expressions:
``A(t) = df/dx``, ``B(t) = df/du`` (and ``C(t) = dh/dx`` for an output map
``h``) at ``(x_r(t), u_r(t))``, then calls :func:`ltv_from_matrices`.

Nothing is parsed: the inputs are sympy objects built in the user's own
code (a Python ``str`` anywhere is refused, so ``sympy.sympify`` never
runs on text). Units are whatever the formulas imply (SI in this package).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import sympy

from ..base.errors import InputError
from .system import LTVSystem

__all__ = ["SymbolicJet", "as_matrix", "ltv_from_matrices", "ltv_from_model"]


def _refuse_text(obj, key: str):
    if isinstance(obj, str):
        raise InputError(key, repr(obj)[:40],
                         "must be a sympy object, not text (nothing is parsed)")
    if isinstance(obj, (list, tuple)):
        for item in obj:
            _refuse_text(item, key)


def as_matrix(obj, key: str, *, column: bool = False) -> sympy.Matrix:
    """A sympy ``Matrix`` from a Matrix, a nested list of sympy expressions or numbers.

    Parameters
    ----------
    obj : sympy.Matrix or sequence
        The matrix; a flat sequence is a column when ``column`` else a row.
    key : str
        Name in error messages.
    column : bool
        Read a flat sequence as a column vector.

    Returns
    -------
    sympy.Matrix
        The 2-D matrix.

    Raises
    ------
    InputError
        Text anywhere, or not a 2-D matrix of scalars.
    """
    _refuse_text(obj, key)
    if isinstance(obj, sympy.MatrixBase):
        M = sympy.Matrix(obj)
    elif isinstance(obj, (list, tuple)):
        if obj and not isinstance(obj[0], (list, tuple)):
            obj = [[v] for v in obj] if column else [list(obj)]
        try:
            M = sympy.Matrix(obj)
        except (TypeError, ValueError, sympy.SympifyError) as exc:
            raise InputError(key, type(obj).__name__,
                             f"must be a matrix of scalars ({exc})") from None
    elif isinstance(obj, (sympy.Expr, int, float)):
        M = sympy.Matrix([[obj]])
    else:
        raise InputError(key, type(obj).__name__, "must be a sympy Matrix or a nested list")
    for v in M:
        if not isinstance(v, sympy.Expr):
            raise InputError(key, type(v).__name__, "entries must be sympy expressions or numbers")
    return M


@dataclass
class SymbolicJet:
    """Exact jets of matrix functions of one time symbol (derivatives cached per order).

    Calling ``jet(times, k)`` returns one array of shape ``(k+1, N, r, c)``
    per matrix, ``[j]`` being the ``j``-th derivative at the ``N`` times.

    Parameters
    ----------
    matrices : sequence of sympy.Matrix
        The matrices (e.g. ``A, B`` or ``A, B, C``), functions of ``t`` only.
    t : sympy.Symbol
        The time symbol [s].

    Attributes
    ----------
    _diff : list
        Internal cache: the symbolic derivatives computed so far, per order.
    _num : dict
        Internal cache: their numeric (lambdified) forms, per order.
    """

    matrices: Sequence
    t: sympy.Symbol
    _diff: list = field(default_factory=list, init=False, repr=False)
    _num: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self):
        self.matrices = tuple(self.matrices)
        self._diff = [[M] for M in self.matrices]

    def derivative(self, i: int, k: int) -> sympy.Matrix:
        """``d^k M_i / dt^k`` as a sympy matrix."""
        chain = self._diff[i]
        while len(chain) <= k:
            chain.append(chain[-1].diff(self.t))
        return chain[k]

    def _numeric(self, i: int, k: int):
        key = (i, k)
        if key not in self._num:
            M = self.derivative(i, k)
            # floats become arguments: lambdify would print them with 15 digits only
            floats = sorted(M.atoms(sympy.Float), key=float)
            dummies = [sympy.Dummy() for _ in floats]
            expr = M.xreplace(dict(zip(floats, dummies, strict=True)))
            # lambdify of the sympy expressions (code generated from the expression tree)
            g = sympy.lambdify([self.t, *dummies], list(expr), modules="numpy")
            values = [float(v) for v in floats]

            def f(times, g=g, values=values):
                return g(times, *values)

            self._num[key] = (f, M.shape)
        return self._num[key]

    def evaluate(self, i: int, k: int, times: np.ndarray) -> np.ndarray:
        """``d^k M_i / dt^k`` at ``times``: shape ``(N, r, c)``; refuses non-finite values."""
        f, (r, c) = self._numeric(i, k)
        with np.errstate(all="ignore"):
            vals = f(times)
        out = np.empty((times.size, r * c))
        for j, v in enumerate(vals):
            arr = np.asarray(v)
            if np.iscomplexobj(arr):
                if np.any(arr.imag != 0):
                    raise InputError(f"d^{k}M{i}/dt^{k}", "complex", "must be real at the times")
                arr = arr.real
            out[:, j] = np.broadcast_to(arr.astype(float), times.shape)
        if not np.all(np.isfinite(out)):
            bad = times[~np.all(np.isfinite(out), axis=1)]
            raise InputError(f"matrix {i} (derivative {k})", "not finite",
                             f"must be finite; it is not at t = {bad[0]:.6g} s", "")
        return out.reshape(times.size, r, c)

    def __call__(self, times, k: int):
        times = np.atleast_1d(np.asarray(times, float))
        k = int(k)
        return tuple(np.stack([self.evaluate(i, j, times) for j in range(k + 1)])
                     for i in range(len(self.matrices)))


def _time_symbol(mats, t):
    free = set().union(*(M.free_symbols for M in mats))
    if t is None:
        if len(free) > 1:
            raise InputError("t", None, f"must name the time symbol: the formulas use "
                             f"{sorted(map(str, free))}")
        t = next(iter(free)) if free else sympy.Symbol("t")
    if not isinstance(t, sympy.Symbol):
        raise InputError("t", type(t).__name__, "must be a sympy Symbol")
    extra = free - {t}
    if extra:
        raise InputError("symbols", sorted(map(str, extra)),
                         f"the matrices may depend on the time symbol {t} only")
    return t


def ltv_from_matrices(A, B, C=None, *, t=None, name: str | None = None, states=None,
                      inputs=None, outputs=None) -> LTVSystem:
    """An :class:`~lti_microbots.ltv.system.LTVSystem` with exact jets from sympy matrices.

    Parameters
    ----------
    A : sympy.Matrix, shape (n, n)
        ``A(t)`` [1/s for states of one unit].
    B : sympy.Matrix, shape (n, m)
        ``B(t)``; a flat sequence is one column.
    C : sympy.Matrix, shape (p, n), optional
        ``C(t)``; default the identity (``y = x``).
    t : sympy.Symbol, optional
        The time symbol [s]; found automatically when the formulas use one
        symbol only.
    name, states, inputs, outputs : optional
        As for :class:`~lti_microbots.ltv.system.LTVSystem`.

    Returns
    -------
    LTVSystem
        ``A(t)``, ``B(t)``, ``C(t)`` evaluated from the formulas and
        ``jet(t, k) -> (A_jet, B_jet, C_jet)`` exact to rounding; its
        ``symbolic`` attribute is the :class:`SymbolicJet`.

    Raises
    ------
    InputError
        Text instead of sympy objects, wrong shapes, other free symbols, or
        a matrix that is not finite where it is evaluated.
    """
    A = as_matrix(A, "A")
    B = as_matrix(B, "B", column=True)
    n = A.shape[0]
    if A.shape != (n, n) or n < 1:
        raise InputError("A", A.shape, "must be square (n x n)")
    if B.shape[0] != n:
        raise InputError("B", B.shape, f"must have {n} rows")
    C = sympy.eye(n) if C is None else as_matrix(C, "C")
    if C.shape[1] != n:
        raise InputError("C", C.shape, f"must have {n} columns")
    t = _time_symbol((A, B, C), t)
    jet = SymbolicJet((A, B, C), t)

    def at(i):
        def fun(s):
            s = np.asarray(s, float)
            out = jet.evaluate(i, 0, np.atleast_1d(s))
            return out[0] if s.ndim == 0 else out
        return fun

    m, p = B.shape[1], C.shape[0]
    sys = LTVSystem(at(0), at(1), at(2), jet=jet, states=n if states is None else states,
                    inputs=m if inputs is None else inputs,
                    outputs=p if outputs is None else outputs, name=name)
    sys.symbolic = jet
    return sys


def _symbols(seq, key):
    _refuse_text(seq, key)
    out = list(seq) if isinstance(seq, (list, tuple, sympy.MatrixBase)) else [seq]
    for s in out:
        if not isinstance(s, sympy.Symbol):
            raise InputError(key, type(s).__name__, "must be sympy Symbols")
    return out


def ltv_from_model(f, x, u, x_r, u_r, *, t, h=None, name: str | None = None, states=None,
                   inputs=None, outputs=None) -> LTVSystem:
    """Linearize ``x' = f(x, u, t)`` (and ``y = h(x, t)``) along ``x_r(t), u_r(t)``.

    Parameters
    ----------
    f : sympy.Matrix, shape (n, 1)
        Right-hand side in the symbols ``x``, ``u`` and ``t``.
    x, u : sequence of sympy.Symbol
        State (n) and input (m) symbols.
    x_r, u_r : sympy.Matrix or sequence
        The trajectory: expressions of ``t`` (n and m of them).
    t : sympy.Symbol
        The time symbol [s].
    h : sympy.Matrix, shape (p, 1), optional
        Output map; default ``y = x``.
    name, states, inputs, outputs : optional
        As for :class:`~lti_microbots.ltv.system.LTVSystem`.

    Returns
    -------
    LTVSystem
        The deviation system ``dx' = A(t) dx + B(t) du``, ``dy = C(t) dx``
        with ``A = df/dx``, ``B = df/du``, ``C = dh/dx`` at the trajectory,
        exact jets; ``residual(times)`` on it gives ``x_r' - f(x_r, u_r)``
        (shape (N, n)): zero when the trajectory solves the model.
    """
    if not isinstance(t, sympy.Symbol):
        raise InputError("t", type(t).__name__, "must be a sympy Symbol")
    xs, us = _symbols(x, "x"), _symbols(u, "u")
    f = as_matrix(f, "f", column=True)
    if f.shape != (len(xs), 1):
        raise InputError("f", f.shape, f"must be a column of {len(xs)} expressions")
    xr = as_matrix(x_r, "x_r", column=True)
    ur = as_matrix(u_r, "u_r", column=True)
    if xr.shape != (len(xs), 1):
        raise InputError("x_r", xr.shape, f"must have {len(xs)} entries")
    if ur.shape != (len(us), 1):
        raise InputError("u_r", ur.shape, f"must have {len(us)} entries")
    allowed = set(xs) | set(us) | {t}
    for key, M in (("f", f), ("h", None if h is None else as_matrix(h, "h", column=True))):
        if M is not None and not M.free_symbols <= allowed:
            extra = sorted(map(str, M.free_symbols - allowed))
            raise InputError(key, extra, "may use the state, input and time symbols only")
    for key, M in (("x_r", xr), ("u_r", ur)):
        if not M.free_symbols <= {t}:
            raise InputError(key, sorted(map(str, M.free_symbols - {t})),
                             f"must depend on {t} only")
    sub = dict(zip(xs, xr, strict=True)) | dict(zip(us, ur, strict=True))
    A = f.jacobian(xs).subs(sub)
    B = f.jacobian(us).subs(sub)
    C = None if h is None else as_matrix(h, "h", column=True).jacobian(xs).subs(sub)
    sys = ltv_from_matrices(A, B, C, t=t, name=name, states=states, inputs=inputs,
                            outputs=outputs)
    res = SymbolicJet((xr.diff(t) - f.subs(sub),), t)

    def residual(times):
        times = np.atleast_1d(np.asarray(times, float))
        return res.evaluate(0, 0, times)[..., 0]

    sys.residual = residual
    return sys
