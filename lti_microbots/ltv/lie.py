"""Lie-algebraic accessibility of the row: exact brackets (sympy), their rank along states.

The row is control affine::

    x' = f(x) + g u + g_vf vf,
    f = [v; -a v + F(p)],   g = [0; alpha],   g_vf = [0; a]

(:mod:`lti_microbots.model.row`; ``F_i`` the dipole accelerations, robots in order so
``p_i - p_j > 0`` for ``i < j`` and no sign function is needed). With the
bracket ``[X, Y] = DY X - DX Y`` and ``ad_F Y = [F, Y]``, the brackets used are
the drift chain ``ad_F^k g`` (k = 0, 1, ...) of the drift ``F = f + g u + g_vf
vf`` frozen at given ``u``, ``vf`` [T/m, m/s], and optionally the brackets
``[g, ad_F^k g]`` with the input field. They are built once per N with the
coefficients as symbols (no simplification: the cse of lambdify shares the
common subexpressions; :func:`bracket_functions`, cached) and evaluated with
the row's coefficients. For N >= 4 sympy's expression trees swell (the chain of
depth 8 took 209 s for N = 4), so by default the same brackets are built as a
CasADi SX graph (exact algorithmic differentiation,
:func:`casadi_bracket_function`, cached per N and coefficients); both routes
agree to rounding for N = 2, 3 (tested).

Relation to Silverman-Meadows. Along a solution of ``x' = f + g u_r(t)`` the
linearization is ``A = Df(x)`` (``g`` is constant) and every column of
Gamma(t) depends on the state only, so ``d Gamma_k / dt = D Gamma_k x'``: the
recursion ``Gamma_{k+1} = A Gamma_k - d Gamma_k / dt`` is the bracket
``-[F_t, Gamma_k]`` with the drift frozen at ``u_r(t)``. Hence, exactly,
``Gamma_k(t) = (-1)^k ad_{F_t}^k g (x_r(t))`` and the Silverman-Meadows rank
equals the rank of the drift chain (tested along sim1 and sim2).

Rank criterion (:func:`accessibility`). The columns are taken with the state
in mm and mm/s (every component times 1e3), each column is scaled to unit
2-norm (brackets of depth k grow like a^k), and the rank is the number of
singular values above ``rel_tol`` (default 1e-9) times the largest.

Where the linear test fails. At a constant critical gap (C3, (9): ``f' = 0``
and ``f^5 = 4 chi1 chi3^2 / (chi2 chi4)``) Gamma is singular and the chain of
depth 2N = 4 has rank 3, but the depth-5 brackets restore rank 4 (sim1,
tested): the nonlinear pair stays accessible there (Remark 2 of the paper:
C3 is not necessary). The default depth 2N does not look that deep.

Consequence of the invariant (:mod:`lti_microbots.model.invariants`). The pair
reaches rank 4 at depth 4 wherever the robots interact (C1) and differ (C2):
it is accessible, the reachable set from x0 has a non-empty interior. But it is
not small-time locally controllable: ``W = q1 - (k1/k2) q2`` obeys ``W' =
-chi1 / (a1 alpha2 d^4) < 0`` (vf = 0) under every input, so every state
reached from x0 at t > 0 has ``W < W(x0)``, and no neighbourhood of x0 is
reached. The rank condition is silent about this drift-imposed direction.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..base.errors import InputError, describe_times
from ..model.row import RowCoefficients, symbolic_interaction

__all__ = [
    "MM",
    "vector_fields",
    "lie_bracket",
    "bracket_functions",
    "casadi_bracket_function",
    "bracket_matrix",
    "AccessibilityResult",
    "accessibility",
    "accessibility_along",
]

#: Scale of the rank test: the state in mm and mm/s [1/m].
MM = 1e3


def vector_fields(n: int):
    """The row's vector fields with symbolic coefficients (sympy).

    Parameters
    ----------
    n : int
        Number of robots N >= 2.

    Returns
    -------
    x : sympy.Matrix, shape (2N, 1)
        ``[p1..pN, v1..vN]``.
    f, g, g_vf : sympy.Matrix, shape (2N, 1)
        Drift, input field ``[0; alpha]`` and blood-velocity field ``[0; a]``.
    params : tuple of sympy.Symbol
        ``a1..aN, alpha1..alphaN`` then ``e_ij`` for ``i != j`` (row-major).
    """
    import sympy as sp

    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
        raise InputError("n", n, "must be an integer >= 2")
    p = sp.symbols(f"p1:{n + 1}", real=True)
    v = sp.symbols(f"v1:{n + 1}", real=True)
    a = sp.symbols(f"a1:{n + 1}", positive=True)
    al = sp.symbols(f"alpha1:{n + 1}", positive=True)
    e = {(i, j): sp.Symbol(f"e{i + 1}_{j + 1}", nonnegative=True)
         for i in range(n) for j in range(n) if i != j}
    acc = [-a[i] * v[i] + symbolic_interaction(p, e, n, i) for i in range(n)]
    x = sp.Matrix(p + v)
    f = sp.Matrix(list(v) + acc)
    g = sp.Matrix([0] * n + list(al))
    g_vf = sp.Matrix([0] * n + list(a))
    return x, f, g, g_vf, tuple(a) + tuple(al) + tuple(e[k] for k in sorted(e))


def lie_bracket(X, Y, x):
    """``[X, Y] = DY X - DX Y`` of two sympy column vector fields.

    Parameters
    ----------
    X, Y : sympy.Matrix, shape (n, 1)
        Vector fields in the variables ``x``.
    x : sympy.Matrix, shape (n, 1)
        The variables.

    Returns
    -------
    sympy.Matrix, shape (n, 1)
        The bracket (for linear ``X = A x`` and constant ``Y = b``: ``-A b``).
    """
    return Y.jacobian(x) * X - X.jacobian(x) * Y


@functools.lru_cache(maxsize=16)
def bracket_functions(n: int, depth: int, g_brackets: bool = True):
    """Lambdified brackets of the row, cached per (N, depth, g_brackets).

    Parameters
    ----------
    n : int
        Number of robots N >= 2.
    depth : int
        Length of the drift chain: ``ad_F^k g`` for ``k = 0..depth-1``, >= 1.
    g_brackets : bool
        Also ``[g, ad_F^k g]`` for ``k = 1..depth-2`` (depth ``k + 2``).

    Returns
    -------
    function : callable
        ``function(x, u, vf, params) -> list of 2N-vectors`` (numpy, SI).
    labels : tuple of str
        Each column's name (``"ad_F^2 g"``, ``"[g, ad_F^2 g]"``).
    depths : tuple of int
        Each column's bracket depth (``g`` is depth 1).
    """
    import sympy as sp

    if isinstance(depth, bool) or not isinstance(depth, (int, np.integer)) or depth < 1:
        raise InputError("depth", depth, "must be an integer >= 1")
    x, f, g, g_vf, params = vector_fields(n)
    u, vf = sp.symbols("u vf", real=True)
    drift = f + g * u + g_vf * vf
    chain = [g]
    for _ in range(depth - 1):
        chain.append(lie_bracket(drift, chain[-1], x))
    cols, labels, depths = list(chain), [f"ad_F^{k} g" for k in range(depth)], \
        list(range(1, depth + 1))
    if g_brackets:
        for k in range(1, depth - 1):
            cols.append(lie_bracket(g, chain[k], x))
            labels.append(f"[g, ad_F^{k} g]")
            depths.append(k + 2)
    mat = sp.Matrix.hstack(*cols)
    fn = sp.lambdify((list(x), u, vf, list(params)), mat, modules="numpy", cse=True)
    return fn, tuple(labels), tuple(depths)


@functools.lru_cache(maxsize=16)
def casadi_bracket_function(n: int, params: tuple[float, ...], depth: int,
                            g_brackets: bool = True):
    """The same brackets as :func:`bracket_functions`, built by CasADi (cached).

    sympy's trees swell with the depth (measured for N = 4, numeric
    coefficients: ``ad_F^6 g`` has 4e5 operations and the chain of depth 8
    takes 209 s); CasADi's SX graphs share their nodes, and ``jtimes``
    (directional derivatives, exact algorithmic differentiation, no finite
    differences) builds the chain of depth 8 for N = 4 in well under a second.

    Parameters
    ----------
    n : int
        Number of robots N >= 2.
    params : tuple of float
        ``a1..aN, alpha1..alphaN, e_ij (i != j, row-major)`` (SI).
    depth : int
        Drift chain length, >= 1.
    g_brackets : bool
        Also ``[g, ad_F^k g]`` for ``k = 1..depth-2``.

    Returns
    -------
    function : callable
        ``function(x, u, vf) -> numpy.ndarray (2N, m)`` (SI).
    labels : tuple of str
        Column names.
    depths : tuple of int
        Column depths.
    """
    import casadi as ca

    if isinstance(depth, bool) or not isinstance(depth, (int, np.integer)) or depth < 1:
        raise InputError("depth", depth, "must be an integer >= 1")
    a, al = params[:n], params[n: 2 * n]
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    e = dict(zip(pairs, params[2 * n:], strict=True))
    x = ca.SX.sym("x", 2 * n)
    u, vf = ca.SX.sym("u"), ca.SX.sym("vf")
    acc = [-a[i] * (x[n + i] - vf) + al[i] * u + symbolic_interaction(x, e, n, i)
           for i in range(n)]
    drift = ca.vertcat(x[n:], *acc)
    g = ca.DM([0.0] * n + list(al))
    chain = [ca.SX(g)]
    for _ in range(depth - 1):
        chain.append(ca.jtimes(chain[-1], x, drift) - ca.jtimes(drift, x, chain[-1]))
    cols, labels = list(chain), [f"ad_F^{k} g" for k in range(depth)]
    depths = list(range(1, depth + 1))
    if g_brackets:
        for k in range(1, depth - 1):
            cols.append(ca.jtimes(chain[k], x, ca.SX(g)))  # [g, Y] = DY g (g constant)
            labels.append(f"[g, ad_F^{k} g]")
            depths.append(k + 2)
    fn = ca.Function("brackets", [x, u, vf], [ca.horzcat(*cols)])

    def function(xv, uv, vfv):
        return np.array(fn(np.asarray(xv, float), float(uv), float(vfv)))

    return function, tuple(labels), tuple(depths)


def _evaluator(c: RowCoefficients, depth: int, g_brackets: bool, backend: str):
    """(fn(x, u, vf) -> (2N, m), labels, depths) of the chosen backend."""
    if backend == "auto":
        backend = "sympy" if c.n_robots <= 3 else "casadi"
    if backend == "sympy":
        fn, labels, depths = bracket_functions(c.n_robots, depth, g_brackets)
        params = _params(c)
        return (lambda x, u, vf: np.asarray(fn(list(x), u, vf, params), float)), labels, depths
    if backend == "casadi":
        return casadi_bracket_function(c.n_robots, tuple(_params(c)), depth, g_brackets)
    raise InputError("backend", backend, "must be 'auto', 'sympy' or 'casadi'")


def _params(c: RowCoefficients) -> list[float]:
    a, alpha, e = c.arrays()
    n = c.n_robots
    return list(a) + list(alpha) + [e[i, j] for i in range(n) for j in range(n) if i != j]


def bracket_matrix(coefficients, x, *, u: float = 0.0, vf: float = 0.0,
                   depth: int | None = None, g_brackets: bool = True,
                   backend: str = "auto") -> np.ndarray:
    """The bracket columns at one state, in SI.

    Parameters
    ----------
    coefficients : RowCoefficients or Coefficients
        The row.
    x : array_like, shape (2N,)
        State [m, m/s].
    u, vf : float
        Input [T/m] and blood velocity [m/s] frozen in the drift.
    depth : int, optional
        Drift chain length (default 2N).
    g_brackets : bool
        Include ``[g, ad_F^k g]``.
    backend : str
        ``"sympy"`` (:func:`bracket_functions`), ``"casadi"``
        (:func:`casadi_bracket_function`) or ``"auto"``: sympy up to N = 3.

    Returns
    -------
    numpy.ndarray, shape (2N, m)
        Columns in :func:`bracket_functions` order (SI units of each bracket).
    """
    c = RowCoefficients.of(coefficients)
    fn, _, _ = _evaluator(c, depth or 2 * c.n_robots, g_brackets, backend)
    x = np.asarray(x, float).reshape(-1)
    return fn(x, float(u), float(vf))


@dataclass(frozen=True, eq=False)
class AccessibilityResult:
    """Rank of the accessibility distribution at a set of states.

    Attributes
    ----------
    rank : numpy.ndarray of int, shape (K,)
        Rank of all the columns at each state.
    full_depth : numpy.ndarray of int, shape (K,)
        Smallest bracket depth whose columns (all of depth <= it) reach rank
        2N; -1 where the rank never does.
    singular_values : numpy.ndarray, shape (K, 2N)
        Of the scaled matrix (mm, unit columns), descending.
    labels : tuple of str
        Column names.
    depths : tuple of int
        Column depths.
    rel_tol : float
        Rank threshold relative to the largest singular value.
    n_states : int
        2N.
    """

    rank: np.ndarray
    full_depth: np.ndarray
    singular_values: np.ndarray
    labels: tuple[str, ...]
    depths: tuple[int, ...]
    rel_tol: float
    n_states: int

    @property
    def full(self) -> np.ndarray:
        """Where the rank is 2N (the accessibility rank condition holds)."""
        return self.rank == self.n_states

    def drops(self, t=None) -> str:
        """Where the rank is below 2N, in words.

        Parameters
        ----------
        t : array_like, shape (K,), optional
            Times of the states [s] (default: their indices).

        Returns
        -------
        str
            ``"never"``, or the runs of states (times) where it drops.
        """
        t = np.arange(self.rank.size, dtype=float) if t is None else np.asarray(t, float)
        return describe_times(t, ~self.full)


def _scaled_rank(cols, rel_tol):
    m = cols * MM
    norms = np.linalg.norm(m, axis=0)
    m = m / np.where(norms > 0, norms, 1.0)
    s = np.linalg.svd(m, compute_uv=False)
    top = s[0] if s.size and s[0] > 0 else 1.0
    return int(np.sum(s > rel_tol * top)), s


def accessibility(coefficients, states, *, u=0.0, vf: float = 0.0, depth: int | None = None,
                  g_brackets: bool = True, rel_tol: float = 1e-9,
                  backend: str = "auto") -> AccessibilityResult:
    """Rank of span{ad_F^k g, [g, ad_F^k g]} at each state (the Lie algebra rank condition).

    Parameters
    ----------
    coefficients : RowCoefficients or Coefficients
        The row.
    states : array_like, shape (K, 2N) or (2N,)
        States [m, m/s] (a trajectory or a grid, flattened).
    u : float or array_like, shape (K,)
        Input [T/m] frozen in the drift at each state.
    vf : float
        Blood velocity [m/s] in the drift.
    depth : int, optional
        Drift chain length (default 2N).
    g_brackets : bool
        Include the brackets with g.
    rel_tol : float
        Rank threshold on the singular values of the scaled matrix, in (0, 1).
    backend : str
        ``"auto"`` (sympy up to N = 3, CasADi beyond), ``"sympy"`` or ``"casadi"``.

    Returns
    -------
    AccessibilityResult
    """
    c = RowCoefficients.of(coefficients)
    if not 0 < rel_tol < 1:
        raise InputError("rel_tol", rel_tol, "must be in (0, 1)")
    n2 = c.n_states
    states = np.atleast_2d(np.asarray(states, float))
    if states.shape[-1] != n2:
        raise InputError("states", states.shape, f"must have 2N = {n2} entries per state")
    us = np.broadcast_to(np.asarray(u, float), states.shape[:1])
    fn, labels, depths = _evaluator(c, depth or n2, g_brackets, backend)
    dep = np.asarray(depths)
    ranks, full, sv = [], [], []
    for x, uk in zip(states, us, strict=True):
        cols = fn(x, float(uk), float(vf))
        r, s = _scaled_rank(cols, rel_tol)
        ranks.append(r)
        sv.append(np.pad(s, (0, max(0, n2 - s.size)))[:n2])
        first = -1
        for d in sorted(set(depths)):
            if _scaled_rank(cols[:, dep <= d], rel_tol)[0] == n2:
                first = d
                break
        full.append(first)
    return AccessibilityResult(np.array(ranks), np.array(full), np.array(sv), labels, depths,
                               float(rel_tol), n2)


def accessibility_along(reference, t, **options) -> AccessibilityResult:
    """:func:`accessibility` along a reference, the drift frozen at ``u_r(t)``.

    Parameters
    ----------
    reference : object
        With ``coefficients``, ``state(t)`` (K, 2N) and ``input(t)`` (K,), e.g.
        :func:`lti_microbots.studies.controllability.plan_scenario`'s
        ``Reference`` or a :class:`lti_microbots.planning.maneuver.ManeuverPlan`.
    t : array_like, shape (K,)
        Times [s].
    **options
        Passed to :func:`accessibility` (``vf``, ``depth``, ``g_brackets``, ``rel_tol``).

    Returns
    -------
    AccessibilityResult
        ``result.drops(t)`` says where the rank falls below 2N.
    """
    t = np.atleast_1d(np.asarray(t, float))
    x = np.asarray(reference.state(t), float).reshape(t.size, -1)
    u = np.asarray(reference.input(t), float).reshape(-1)
    return accessibility(reference.coefficients, x, u=u, **options)
