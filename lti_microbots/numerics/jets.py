"""Exact time derivatives carried through matrix algebra ("jets").

A *jet* of order ``K`` of a time function ``X(t)`` is an array ``J`` whose
leading axis holds the derivatives: ``J[k] = d^k X / dt^k`` for
``k = 0..K``. The remaining axes are free: a batch of sample times and then
the matrix dimensions, e.g. ``(K+1, N, n, m)`` for an ``n x m`` matrix
function sampled at ``N`` times.

Products follow the Leibniz rule, inverses and powers the recursions obtained
by differentiating ``A X = I`` and ``a y' = p a' y``. Nothing here uses finite
differences: given exact derivatives of the inputs (e.g. from sympy), every
result is exact up to floating-point rounding. The order of a result is the
smallest order of its operands (``derivative`` lowers it by one).

These few operations are what the time-varying algorithms of this toolbox
(Silverman-Meadows matrices, triangular transformations, backstepping gains)
need, written once and generically.
"""

from __future__ import annotations

from math import comb

import numpy as np

from ..base.errors import InputError

__all__ = [
    "order",
    "constant",
    "derivative",
    "truncate",
    "mul",
    "matmul",
    "inv",
    "power",
]


def order(a: np.ndarray) -> int:
    """Return the derivative order ``K`` of jet ``a`` (``a.shape[0] - 1``).

    Parameters
    ----------
    a : array_like, shape (K+1, ...)
        A jet.

    Returns
    -------
    int
        K.
    """
    return np.shape(a)[0] - 1


def constant(value, k: int) -> np.ndarray:
    """Jet of order ``k`` of a constant: the value, then ``k`` zero derivatives.

    Parameters
    ----------
    value : array_like
        The constant (any shape; units of the quantity).
    k : int
        Order of the jet, >= 0.

    Returns
    -------
    numpy.ndarray, shape ``(k+1,) + value.shape``
        ``[value, 0, ..., 0]``.
    """
    value = np.asarray(value, dtype=float)
    out = np.zeros((k + 1,) + value.shape)
    out[0] = value
    return out


def derivative(a: np.ndarray) -> np.ndarray:
    """Jet of ``dX/dt``: drop the value, order goes down by one.

    Parameters
    ----------
    a : array_like, shape (K+1, ...)
        Jet of X, K >= 1.

    Returns
    -------
    numpy.ndarray, shape (K, ...)
        Jet of dX/dt (units of X per second).

    Raises
    ------
    InputError
        If ``a`` has order 0.
    """
    if order(a) < 1:
        raise InputError("order(a)", order(a),
                         "must be >= 1: an order-0 jet has no derivative information left")
    return np.asarray(a)[1:]


def truncate(a: np.ndarray, k: int) -> np.ndarray:
    """Keep derivatives ``0..k`` of jet ``a``.

    Parameters
    ----------
    a : array_like, shape (K+1, ...)
        A jet.
    k : int
        New order, ``k <= K``.

    Returns
    -------
    numpy.ndarray, shape (k+1, ...)
        The first ``k + 1`` entries of ``a``.

    Raises
    ------
    InputError
        If ``k`` exceeds the order of ``a`` (a jet cannot gain derivatives).
    """
    if k > order(a):
        raise InputError("k", k, f"must be <= order(a) = {order(a)}: truncate cannot raise "
                         "the order of a jet")
    return np.asarray(a)[: k + 1]


#: Result entries per order from which _leibniz looks for all-zero factors (below, the
#: scans cost more than the products they save).
_SKIP_FROM = 4096


def _vanishing(a, k: int) -> list[bool]:
    """For each order j <= k: whether ``a[j]`` is exactly zero everywhere."""
    return [not np.any(a[j]) for j in range(k + 1)]


def _leibniz(a, b, op):
    """``out[m] = sum_j C(m, j) op(a[j], b[m - j])``, the terms with an all-zero factor skipped.

    Jets of constants (``constant``, the input matrix of (8), identity jets)
    carry zero derivatives; a product with such a factor adds exactly zero
    to the sum, so it is not formed (the other factor finite: a zero times
    inf or NaN is kept). The remaining terms are added in the same order as
    the full sum, so the result is the full sum's, bit for bit, up to the
    sign of an exact zero.
    """
    k = min(order(a), order(b))
    first = op(a[0], b[0])
    out = np.empty((k + 1,) + np.shape(first), dtype=np.result_type(first))
    out[0] = first
    if k == 0:
        return out
    if np.size(first) < _SKIP_FROM:  # small batches: checking costs more than the products
        zero_a = zero_b = finite_a = finite_b = [False] * (k + 1)
    else:
        zero_a, zero_b = _vanishing(a, k), _vanishing(b, k)
        finite_a = [bool(np.isfinite(a[j]).all()) for j in range(k + 1)]
        finite_b = [bool(np.isfinite(b[j]).all()) for j in range(k + 1)]
    for m in range(1, k + 1):
        acc = None
        for j in range(m + 1):
            i = m - j
            if (zero_a[j] and finite_b[i]) or (zero_b[i] and finite_a[j]):
                continue  # adds exactly zero
            term = op(a[j], b[i])
            if j:
                term = comb(m, j) * term
            acc = term if acc is None else acc + term
        out[m] = 0.0 if acc is None else acc
    return out


def mul(a, b) -> np.ndarray:
    """Jet of the elementwise (broadcast) product ``X * Y`` (Leibniz rule).

    Parameters
    ----------
    a, b : array_like, shapes (K+1, ...) and (L+1, ...)
        Jets of X and Y; the trailing axes broadcast.

    Returns
    -------
    numpy.ndarray, shape (min(K, L)+1, ...)
        Jet of X * Y.

    Examples
    --------
    ``t * t`` at t = 2 from the jets ``[2, 1, 0]``: ``t^2 = 4``, ``2t = 4``, ``2``:

    >>> import numpy as np
    >>> from lti_microbots.numerics import jets
    >>> t = np.array([2.0, 1.0, 0.0])
    >>> jets.mul(t, t).tolist()
    [4.0, 4.0, 2.0]
    """
    return _leibniz(np.asarray(a, float), np.asarray(b, float), np.multiply)


def matmul(a, b) -> np.ndarray:
    """Jet of the matrix product ``X @ Y`` (batched over leading axes).

    Parameters
    ----------
    a, b : array_like, shapes (K+1, ..., n, m) and (L+1, ..., m, p)
        Jets of the matrix functions X and Y.

    Returns
    -------
    numpy.ndarray, shape (min(K, L)+1, ..., n, p)
        Jet of X @ Y.
    """
    return _leibniz(np.asarray(a, float), np.asarray(b, float), np.matmul)


def inv(a) -> np.ndarray:
    """Jet of the matrix inverse ``X^{-1}``.

    From ``X Y = I``: ``Y^{(m)} = -Y sum_{j=1}^{m} C(m, j) X^{(j)} Y^{(m-j)}``.

    Parameters
    ----------
    a : array_like, shape (K+1, ..., n, n)
        Jet of the square matrix function X.

    Returns
    -------
    numpy.ndarray, shape (K+1, ..., n, n)
        Jet of X^{-1}.

    Raises
    ------
    numpy.linalg.LinAlgError
        If ``X`` is singular at some sample.
    """
    a = np.asarray(a, float)
    k = order(a)
    y0 = np.linalg.inv(a[0])
    out = np.empty_like(a)
    out[0] = y0
    for m in range(1, k + 1):
        acc = np.zeros_like(y0)
        for j in range(1, m + 1):
            acc = acc + comb(m, j) * (a[j] @ out[m - j])
        out[m] = -y0 @ acc
    return out


def power(a, p: float) -> np.ndarray:
    """Jet of the elementwise power ``x ** p`` of a scalar-valued jet.

    Uses ``x y' = p x' y`` differentiated ``m`` times, so it needs ``x != 0``
    wherever ``p`` is not a non-negative integer.

    Parameters
    ----------
    a : array_like, shape (K+1, ...)
        Jet of x (elementwise).
    p : float
        Exponent.

    Returns
    -------
    numpy.ndarray, shape (K+1, ...)
        Jet of x ** p.

    Examples
    --------
    The dipole term ``f^-4`` of (6) along ``f(t) = 1 + t`` at t = 0:
    ``f^-4 = 1``, ``-4 f^-5 f' = -4``, ``20 f^-6 f'^2 = 20``:

    >>> import numpy as np
    >>> from lti_microbots.numerics import jets
    >>> jets.power(np.array([1.0, 1.0, 0.0]), -4.0).tolist()
    [1.0, -4.0, 20.0]
    """
    a = np.asarray(a, float)
    k = order(a)
    out = np.empty_like(a)
    out[0] = a[0] ** p
    for m in range(k):
        # a0 y^{(m+1)} = p sum_j C(m,j) a^{(j+1)} y^{(m-j)} - sum_{j>=1} C(m,j) a^{(j)} y^{(m+1-j)}
        acc = np.zeros_like(a[0])
        for j in range(m + 1):
            acc = acc + p * comb(m, j) * a[j + 1] * out[m - j]
        for j in range(1, m + 1):
            acc = acc - comb(m, j) * a[j] * out[m + 1 - j]
        out[m + 1] = acc / a[0]
    return out
