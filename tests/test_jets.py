"""The jet algebra (numerics.jets) against sympy derivatives of random smooth functions.

Every operation (Leibniz products, the inverse recursion, the power
recursion, derivative / truncate / constant) is checked up to order 6 on
functions drawn from a seeded generator: sums of sines, an exponential and a
cubic with random coefficients (a pool of 32, differentiated by sympy once;
each test picks its operands from the pool with its own seed).

The independent route is sympy's differentiation. The operands' derivatives
are sympy's derivatives of the random functions. The result's derivatives
come from sympy differentiating the operation itself written on *undefined*
functions (``F0(t) * F1(t)``, ``F0(t) ** p``, ``1 / F0(t)``, ...), so that
sympy applies its own product, quotient and chain rules; the undefined
derivatives are then replaced by the operands' numeric values. (Writing the
operation on the concrete random functions and differentiating six times
gives the same numbers but expressions of ~10^5 operations: minutes per
test.) The package sees only the operands' jets.

Tolerance: the jets are exact up to rounding, so each derivative order k
is compared with ``rtol = 1e-10`` plus ``atol = 1e-11`` times the largest
magnitude of that order's sympy values (derivatives of different orders
differ by orders of magnitude; rounding scales with each).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import sympy as sp
from numpy.testing import assert_allclose

from lti_microbots.numerics import jets

T = sp.Symbol("t", real=True)
TIMES = np.linspace(-0.7, 1.3, 9)  # sample times [s]
ORDERS = list(range(7))  # 0..6
RTOL = 1e-10
ATOL_SCALE = 1e-11


def random_function(rng: np.random.Generator) -> sp.Expr:
    """A random smooth scalar function of t: sines, an exponential and a cubic.

    Bounded by 1 + 1.3 + 1.3**2 + 1.3**3 + 1 + e**1.3 + 1 < 12 on TIMES.
    """
    c = [sp.Float(v) for v in rng.uniform(-1.0, 1.0, 8)]
    w = [sp.Float(v) for v in rng.uniform(0.5, 2.0, 2)]
    return (c[0] + c[1] * T + c[2] * T**2 + c[3] * T**3
            + c[4] * sp.sin(w[0] * T + c[5]) + c[6] * sp.exp(w[1] * T / 2)
            + c[7] * sp.cos(w[1] * T))


POOL_SIZE = 32  # random functions, differentiated by sympy once for the whole file
MAX_ORDER = ORDERS[-1]


@functools.cache
def _pool():
    """POOL_SIZE seeded random functions and their sympy jets of order 6: (POOL, 7, N).

    One lambdify call for all of them: printing the expressions is what costs.
    """
    rng = np.random.default_rng(20261215)
    fs = [random_function(rng) for _ in range(POOL_SIZE)]
    exprs = []
    for f in fs:
        d = f
        for _ in range(MAX_ORDER + 1):
            exprs.append(d)
            d = sp.diff(d, T)
    vals = sp.lambdify(T, exprs, "numpy")(TIMES)
    vals = np.stack([np.broadcast_to(np.asarray(v, float), TIMES.shape) for v in vals])
    return fs, vals.reshape(POOL_SIZE, MAX_ORDER + 1, TIMES.size)


def pool_function(rng, k: int):
    """A random function of the pool and its sympy jet of order k: (expr, (k+1, N))."""
    fs, vals = _pool()
    i = int(rng.integers(POOL_SIZE))
    return fs[i], vals[i, :k + 1].copy()


def pool_matrix(rng, rows: int, cols: int, k: int) -> np.ndarray:
    """The sympy jet of order k of a matrix of distinct pool functions: (k+1, N, rows, cols)."""
    _, vals = _pool()
    idx = rng.choice(POOL_SIZE, rows * cols, replace=False)
    return np.moveaxis(vals[idx, :k + 1], 0, -1).reshape(k + 1, TIMES.size, rows, cols)


def affine(jet, offset, scale):
    """Jet of offset + scale X from the jet of X (offset: a constant, the value only)."""
    out = scale * np.asarray(jet, float)
    out[0] = out[0] + offset
    return out


def sympy_jet(expr, k: int, t=TIMES) -> np.ndarray:
    """sympy's derivatives 0..k of a concrete scalar or matrix expression at times t.

    Shape (k+1, N) for a scalar, (k+1, N, n, m) for an n x m matrix.
    """
    entries = list(expr) if isinstance(expr, sp.MatrixBase) else [expr]
    shape = expr.shape if isinstance(expr, sp.MatrixBase) else ()
    out = []
    for m in range(k + 1):
        if m:
            entries = [sp.diff(e, T) for e in entries]
        f = sp.lambdify(T, entries, "numpy")  # one call per order: lambdify is the cost
        vals = [np.broadcast_to(np.asarray(v, float), t.shape) for v in f(t)]
        out.append(np.stack(vals, axis=-1).reshape(t.shape + shape))
    return np.stack(out)


@functools.cache
def _rule(builder, n_args: int, m: int):
    """sympy's m-th derivative of ``builder(F0(t), ..., F{n-1}(t))`` as a numeric function.

    Returns f(values) where values[i][j] is the j-th derivative of operand i
    (j = 0..m), after replacing each ``Derivative(Fi, (t, j))`` by a symbol.
    """
    fs = [sp.Function(f"F{i}")(T) for i in range(n_args)]
    d = sp.diff(builder(*fs), T, m) if m else builder(*fs)
    syms = [[sp.Symbol(f"s{i}_{j}") for j in range(m + 1)] for i in range(n_args)]
    rep = {}
    for i, f in enumerate(fs):
        for j in range(m, 0, -1):
            rep[sp.Derivative(f, (T, j))] = syms[i][j]
    d = d.xreplace(rep).xreplace({f: syms[i][0] for i, f in enumerate(fs)})
    return sp.lambdify([s for row in syms for s in row], d, "numpy")


def rule_jet(builder, operands, k: int) -> np.ndarray:
    """Jet of order k of ``builder(*operands)`` for scalar operand jets (each (K+1, N), K >= k).

    The derivatives come from sympy differentiating ``builder`` on undefined
    functions (see :func:`_rule`); ``builder`` must be a module-level function
    (it is a cache key).
    """
    n = len(operands)
    out = []
    for m in range(k + 1):
        f = _rule(builder, n, m)
        args = [np.asarray(op[j], float) for op in operands for j in range(m + 1)]
        out.append(np.broadcast_to(np.asarray(f(*args), float), operands[0][0].shape))
    return np.stack(out)


def _product(a, b):
    return a * b


def _dot3(a0, a1, a2, b0, b1, b2):
    return a0 * b0 + a1 * b1 + a2 * b2


def _det2(a, b, c, d):
    return a * d - b * c


def _reciprocal(a):
    return 1 / a


def _power_rule(p):
    """A module-level builder per exponent (cached by identity)."""
    return _POWER_BUILDERS.setdefault(p, lambda a: a ** sp.nsimplify(p))


_POWER_BUILDERS: dict = {}


def assert_jet_close(actual, expected):
    """Per order: rtol plus an absolute floor scaled by that order's magnitude."""
    assert actual.shape == expected.shape
    for k in range(expected.shape[0]):
        scale = max(float(np.max(np.abs(expected[k]))), 1e-300)
        assert_allclose(actual[k], expected[k], rtol=RTOL, atol=ATOL_SCALE * scale,
                        err_msg=f"derivative order {k}")


def matrix_rule_jet(X, Y, k):
    """Jet of X @ Y (X: n x 3 or n x 2 jet, Y: matching) entry by entry from sympy's rule."""
    n, inner = X.shape[-2:]
    m = Y.shape[-1]
    out = np.empty((k + 1, X.shape[1], n, m))
    for i in range(n):
        for j in range(m):
            if inner == 3:
                ops = [X[:, :, i, q] for q in range(3)] + [Y[:, :, q, j] for q in range(3)]
                out[:, :, i, j] = rule_jet(_dot3, ops, k)
            else:
                acc = sum(rule_jet(_product, [X[:, :, i, q], Y[:, :, q, j]], k)
                          for q in range(inner))
                out[:, :, i, j] = acc
    return out


def inverse_2x2_rule_jet(X, k):
    """Jet of X^{-1} = adj(X) / det X with det, 1/det and each product by sympy's rules."""
    a, b, c, d = X[:, :, 0, 0], X[:, :, 0, 1], X[:, :, 1, 0], X[:, :, 1, 1]
    det = rule_jet(_det2, [a, b, c, d], k)
    r = rule_jet(_reciprocal, [det], k)
    adj = [[d, -b], [-c, a]]
    out = np.empty((k + 1, X.shape[1], 2, 2))
    for i in range(2):
        for j in range(2):
            out[:, :, i, j] = rule_jet(_product, [adj[i][j], r], k)
    return out


@pytest.mark.parametrize("k", ORDERS)
def test_mul_is_the_leibniz_rule(k):
    rng = np.random.default_rng(100 + k)
    (_, jf), (_, jg) = pool_function(rng, k), pool_function(rng, k)
    assert_jet_close(jets.mul(jf, jg), rule_jet(_product, [jf, jg], k))


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_rule_route_equals_differentiating_the_concrete_product(k):
    """The route of this file against sympy on the concrete product (cheap at low order)."""
    rng = np.random.default_rng(150 + k)
    (f, jf), (g, jg) = pool_function(rng, k), pool_function(rng, k)
    concrete = sympy_jet(f * g, k)
    assert_jet_close(rule_jet(_product, [jf, jg], k), concrete)
    assert_jet_close(jets.mul(jf, jg), concrete)


@pytest.mark.parametrize("k", ORDERS)
def test_mul_broadcasts_a_scalar_over_a_matrix(k):
    rng = np.random.default_rng(200 + k)
    (_, jf), jM = pool_function(rng, k), pool_matrix(rng, 2, 3, k)
    got = jets.mul(jf[..., None, None], jM)
    assert got.shape == (k + 1, TIMES.size, 2, 3)
    for i in range(2):
        for j in range(3):
            assert_jet_close(got[:, :, i, j], rule_jet(_product, [jf, jM[:, :, i, j]], k))


@pytest.mark.parametrize("k", ORDERS)
def test_matmul_is_the_leibniz_rule_for_matrices(k):
    rng = np.random.default_rng(300 + k)
    jX, jY = pool_matrix(rng, 2, 3, k), pool_matrix(rng, 3, 2, k)
    got = jets.matmul(jX, jY)
    assert got.shape == (k + 1, TIMES.size, 2, 2)
    assert_jet_close(got, matrix_rule_jet(jX, jY, k))


@pytest.mark.parametrize("k", ORDERS)
def test_matmul_order_is_the_smaller_operand_order(k):
    rng = np.random.default_rng(400 + k)
    jX, jY = pool_matrix(rng, 2, 2, k), pool_matrix(rng, 2, 2, MAX_ORDER)
    got = jets.matmul(jX, jY)
    assert jets.order(got) == k
    assert_jet_close(got, matrix_rule_jet(jX, jY, k))


def dominant(rng, n, k):
    """Jet of 8 I + M / 6, M of pool functions (|f| < 12 on TIMES): strictly diagonally
    dominant, so invertible with a bounded inverse."""
    return affine(pool_matrix(rng, n, n, k), 8 * np.eye(n), 1 / 6)


@pytest.mark.parametrize("k", ORDERS)
def test_inv_against_the_2x2_closed_form(k):
    rng = np.random.default_rng(500 + k)
    jX = dominant(rng, 2, k)
    assert_jet_close(jets.inv(jX), inverse_2x2_rule_jet(jX, k))


@pytest.mark.parametrize("k", ORDERS)
def test_inv_3x3_satisfies_the_defining_identity(k):
    """X X^{-1} = X^{-1} X = I: value I, every derivative zero (the products use the
    Leibniz rule checked above)."""
    rng = np.random.default_rng(550 + k)
    jX = dominant(rng, 3, k)
    got = jets.inv(jX)
    assert_allclose(got[0], np.linalg.inv(jX[0]), rtol=1e-13, atol=1e-15)
    for ident in (jets.matmul(jX, got), jets.matmul(got, jX)):
        assert_allclose(ident[0], np.broadcast_to(np.eye(3), ident[0].shape), rtol=0,
                        atol=1e-14)
        for m in range(1, k + 1):  # zero up to rounding relative to that order's terms
            size = max(np.max(np.abs(jX[j])) * np.max(np.abs(got[m - j])) for j in range(m + 1))
            assert_allclose(ident[m], 0.0, rtol=0, atol=1e-12 * 2**m * size,
                            err_msg=f"derivative order {m}")


def test_inv_of_a_singular_matrix_raises():
    with pytest.raises(np.linalg.LinAlgError):
        jets.inv(jets.constant(np.zeros((2, 2)), 2))


@pytest.mark.parametrize("k", ORDERS)
@pytest.mark.parametrize("p", [2, 3, 0.5, -1, -2.5, 1 / 3])
def test_power_against_sympy(k, p):
    rng = np.random.default_rng(600 + k)
    jx = affine(pool_function(rng, k)[1], 3.0, 1 / 6)  # 3 + f / 6 >= 1 on TIMES
    assert np.min(jx[0]) >= 1.0
    assert_jet_close(jets.power(jx, p), rule_jet(_power_rule(p), [jx], k))


@pytest.mark.parametrize("k", ORDERS)
@pytest.mark.parametrize("p", [-3, 4])
def test_power_of_a_negative_base_with_an_integer_exponent(k, p):
    rng = np.random.default_rng(700 + k)
    jx = affine(pool_function(rng, k)[1], -3.0, -1 / 6)  # <= -1 on TIMES
    assert np.max(jx[0]) <= -1.0
    assert_jet_close(jets.power(jx, p), rule_jet(_power_rule(p), [jx], k))


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_power_against_the_concrete_expression(k):
    rng = np.random.default_rng(750 + k)
    f, jf = pool_function(rng, k)
    x = 3 + f / 6
    assert_jet_close(jets.power(affine(jf, 3.0, 1 / 6), -1.5),
                     sympy_jet(x ** sp.Rational(-3, 2), k))


@pytest.mark.parametrize("k", ORDERS[1:])
def test_derivative_shifts_the_jet(k):
    rng = np.random.default_rng(800 + k)
    f, jf = pool_function(rng, k)
    d = jets.derivative(jf)
    assert jets.order(d) == k - 1
    assert_jet_close(d, sympy_jet(sp.diff(f, T), k - 1))


def test_derivative_of_order_zero_is_refused():
    with pytest.raises(ValueError, match="order-0"):
        jets.derivative(np.ones((1, 3)))


@pytest.mark.parametrize("k", ORDERS)
def test_truncate_keeps_the_low_orders(k):
    rng = np.random.default_rng(900 + k)
    f, jf = pool_function(rng, MAX_ORDER)
    cut = jets.truncate(jf, k)
    assert jets.order(cut) == k
    assert_jet_close(cut, sympy_jet(f, k))
    with pytest.raises(ValueError, match="cannot raise"):
        jets.truncate(cut, k + 1)


@pytest.mark.parametrize("k", ORDERS)
def test_constant_times_a_function(k):
    rng = np.random.default_rng(1000 + k)
    A = rng.uniform(-2, 2, (2, 2))
    jY = pool_matrix(rng, 2, 2, k)
    c = jets.constant(np.broadcast_to(A, (TIMES.size, 2, 2)), k)
    assert c.shape == (k + 1, TIMES.size, 2, 2) and not c[1:].any()
    # a constant factor passes through every derivative
    assert_jet_close(jets.matmul(c, jY), np.einsum("ij,knjl->knil", A, jY))


@pytest.mark.parametrize("k", ORDERS)
def test_chained_operations_match_sympy(k):
    """X^{-1} Y g^(-1/2): a chain of the three operations (the pattern of the gains)."""
    rng = np.random.default_rng(1100 + k)
    jX, jY = dominant(rng, 2, k), pool_matrix(rng, 2, 1, k)
    jg = affine(pool_function(rng, k)[1], 3.0, 1 / 6)
    got = jets.mul(jets.matmul(jets.inv(jX), jY), jets.power(jg, -0.5)[..., None, None])
    xinv_y = matrix_rule_jet(inverse_2x2_rule_jet(jX, k), jY, k)
    scale = rule_jet(_power_rule(-0.5), [jg], k)
    expected = np.stack([rule_jet(_product, [xinv_y[:, :, i, 0], scale], k)
                         for i in range(2)], axis=-1)[..., None]
    assert_jet_close(got, expected)
