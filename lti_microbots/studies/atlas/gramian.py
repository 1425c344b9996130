"""A fast whole-horizon reachability Gramian with a measured error, for the design atlas.

For ``x' = A(t) x + B u`` on ``[t0, t1]`` the reachability Gramian
``W_r(t0, t1) = int Phi(t1, s) B B^T Phi(t1, s)^T ds`` is the (1, 2) block of
the block-triangular linear system of Van Loan::

    X' = M(t) X,   M = [[A, B B^T], [0, -A^T]],   X(t_k) = I
    X(t_k + h) = [[Phi, Phi W_c], [0, Phi^-T]]   so   W_r(t_k, t_k + h) = X_12 X_11^T

over each step ``h``. Each step's ``X`` is ``expm(Omega)`` with the fourth-order
Magnus exponent at the two Gauss points ``t_k + (1/2 -+ sqrt(3)/6) h``::

    Omega = h/2 (M1 + M2) + sqrt(3)/12 h^2 [M2, M1]

(exact for constant A however stiff, global error O(h^4) otherwise), and the
steps combine associatively, ``(F2, W2) o (F1, W1) = (F2 F1, F2 W1 F2^T + W2)``,
by a pairwise tree (log2 K batched products). Everything is vectorized over
the K steps: A(t) is evaluated once per grid on all Gauss points.

Error control: the Gramian is computed on K and 2K steps; ``error`` is the
2-norm of their difference (an estimate of the coarser result's error, an
over-estimate of the finer one's for a fourth-order method). The error of the
symmetric Magnus scheme expands in even powers of h, so the Richardson value
``R = W_2K + (W_2K - W_K) / 15`` is of order 6; from three grids on, the
difference of two successive R is its error estimate (again an estimate of
the coarser one's). The returned Gramian is the finest Magnus result or the
finest R, whichever has the smaller error estimate, and the grid is doubled
until that estimate is ``<= rtol * ||W||``, ``max_steps`` is reached, or the
plain difference stops falling (rounding). By Weyl's inequality every eigenvalue is then known to
``+- floor``, ``floor = error + 100 n eps ||W||``;
:func:`lti_microbots.studies.atlas.figures.resolved_eigenvalues` reports only those above
``10 floor``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ...base.errors import ComputationError, InputError
from ...numerics.expm import quarter_norm_squarings

__all__ = ["MagnusGramian", "expm_batch_ps", "magnus_reachability_gramian"]

_C = math.sqrt(3.0) / 6.0
_INV_FACT = [1.0 / math.factorial(k) for k in range(13)]


def expm_batch_ps(M) -> np.ndarray:
    """Matrix exponentials of a batch: degree-12 Taylor, Paterson-Stockmeyer.

    Scaling and squaring to 1-norm <= 1/4 (truncation below 3e-18 relative, as
    :func:`lti_microbots.observer.expm_small`), the polynomial evaluated with
    5 matrix products instead of 12 (powers X^2, X^3, X^4, then Horner in X^4).

    Parameters
    ----------
    M : array_like, shape (..., n, n)
        The matrices (dimensionless: ``A h`` for a step h).

    Returns
    -------
    numpy.ndarray, shape (..., n, n)
        ``expm(M)`` for each matrix of the batch.
    """
    M = np.asarray(M, float)
    s = quarter_norm_squarings(M)
    X = M / 2.0**s
    eye = np.eye(M.shape[-1])
    X2 = X @ X
    X3 = X2 @ X
    X4 = X2 @ X2
    c = _INV_FACT

    def block(k):
        return c[k] * eye + c[k + 1] * X + c[k + 2] * X2 + c[k + 3] * X3

    E = block(0) + X4 @ (block(4) + X4 @ (block(8) + c[12] * X4))
    for _ in range(s):
        E = E @ E
    return E


@dataclass(frozen=True)
class MagnusGramian:
    """Result of :func:`magnus_reachability_gramian`.

    Attributes
    ----------
    W : ndarray, shape (n, n)
        Reachability Gramian of the scaled state (symmetrised), fine grid.
    eigenvalues : ndarray
        Its eigenvalues, ascending.
    error : float
        ``||W_coarse - W_fine||_2`` between the last two grids (same units as W).
    floor : float
        ``error + 100 n eps ||W||``: every eigenvalue is known to +- floor.
    steps : int
        Steps of the finest grid.
    method : str
        ``"magnus"`` (W is the finest grid's) or ``"richardson"`` (W is the
        extrapolation of the two finest grids, whose error estimate was smaller).
    """

    W: np.ndarray
    eigenvalues: np.ndarray
    error: float
    floor: float
    steps: int
    method: str = "magnus"


def _combine(F: np.ndarray, W: np.ndarray):
    """Fold steps ``(F_k, W_k)`` in time order into one ``(F, W)`` (pairwise tree)."""
    while F.shape[0] > 1:
        if F.shape[0] % 2:  # carry the last one to the next level
            F_last, W_last = F[-1:], W[-1:]
            F, W = F[:-1], W[:-1]
        else:
            F_last = None
        Fa, Fb = F[0::2], F[1::2]  # a first, then b
        Wa, Wb = W[0::2], W[1::2]
        W = Fb @ Wa @ np.swapaxes(Fb, -1, -2) + Wb
        F = Fb @ Fa
        if F_last is not None:
            F = np.concatenate([F, F_last])
            W = np.concatenate([W, W_last])
    return F[0], W[0]


def _gramian_on(A_of, Q, t0, t1, steps):
    with np.errstate(over="ignore", invalid="ignore"):  # overflow: refused by the caller
        return _gramian_steps(A_of, Q, t0, t1, steps)


def _gramian_steps(A_of, Q, t0, t1, steps):
    n = Q.shape[0]
    h = (t1 - t0) / steps
    left = t0 + h * np.arange(steps)
    A1 = A_of(left + (0.5 - _C) * h)
    A2 = A_of(left + (0.5 + _C) * h)
    M1 = np.zeros((steps, 2 * n, 2 * n))
    M2 = np.zeros_like(M1)
    for M, A in ((M1, A1), (M2, A2)):
        M[:, :n, :n] = A
        M[:, :n, n:] = Q
        M[:, n:, n:] = -np.swapaxes(A, -1, -2)
    omega = 0.5 * h * (M1 + M2) + (math.sqrt(3.0) / 12.0) * h * h * (M2 @ M1 - M1 @ M2)
    E = expm_batch_ps(omega)
    F = E[:, :n, :n]
    W = E[:, :n, n:] @ np.swapaxes(F, -1, -2)
    W = 0.5 * (W + np.swapaxes(W, -1, -2))
    _, total = _combine(F, W)
    return 0.5 * (total + total.T)


def magnus_reachability_gramian(A_of: Callable, B, t0: float, t1: float, *, scaling=None,
                                rtol: float = 1e-9, steps: int | None = None,
                                max_steps: int = 1 << 13) -> MagnusGramian:
    """Reachability Gramian ``W_r(t0, t1)`` by Magnus steps, with a step-halving error.

    Parameters
    ----------
    A_of : callable
        ``A_of(t) -> (N, n, n)`` for a 1-D array of N times [s] (vectorized).
    B : array_like, shape (n, m)
        Constant input matrix.
    t0, t1 : float
        Horizon [s], ``t1 > t0``.
    scaling : array_like, shape (n,), optional
        State scales s: the Gramian of ``x_s = diag(1/s) x`` (as
        :func:`lti_microbots.ltv.gramians.controllability_gramian`).
    rtol : float
        Target ``||W_K - W_2K|| <= rtol ||W||``.
    steps : int, optional
        First grid (default 128 steps; doubled until the error target is met).
    max_steps : int
        Finest grid tried; the result says what it reached (``error``).

    Returns
    -------
    MagnusGramian

    Raises
    ------
    ComputationError
        If the Gramian is not finite (overflow along a violently unstable A).
    """
    t0, t1 = float(t0), float(t1)
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
        raise InputError("t1", t1, f"must be finite and > t0 = {t0:.6g}", "s")
    B = np.atleast_2d(np.asarray(B, float))
    n = B.shape[0]
    s = np.ones(n) if scaling is None else np.asarray(scaling, float).reshape(n)

    def A_scaled(t):
        return A_of(t) * (s[None, :] / s[:, None])

    Bs = B / s[:, None]
    Q = Bs @ Bs.T
    q = float(np.linalg.norm(Q, 2))
    if not (math.isfinite(q) and q > 0):
        raise InputError("B", B.tolist(), "must be finite and nonzero")
    Q = Q / q  # W is linear in B B^T: scale it to norm 1 for the exponentials
    steps = 128 if steps is None else steps
    steps = int(min(steps, max_steps // 2))
    coarse = _gramian_on(A_scaled, Q, t0, t1, steps)
    fine_steps = 2 * steps
    prev_error = math.inf
    prev_extrap = None
    method = "magnus"
    while True:
        fine = _gramian_on(A_scaled, Q, t0, t1, fine_steps)
        if not np.all(np.isfinite(fine)):
            raise ComputationError(f"the Gramian on [{t0:.6g}, {t1:.6g}] s is not finite "
                                   "(overflow: A(t) grows too fast)")
        size = float(np.linalg.norm(fine, 2))
        error = float(np.linalg.norm(fine - coarse, 2))
        best, best_error, method = fine, error, "magnus"
        # Richardson: the symmetric Magnus error is C4 h^4 + C6 h^6 + ..., so
        # W + (W - W_coarse) / 15 is of order 6; two of them give its error estimate
        extrap = fine + (fine - coarse) / 15.0
        if prev_extrap is not None:
            extrap_error = float(np.linalg.norm(extrap - prev_extrap, 2))
            if extrap_error < error:
                best, best_error, method = extrap, extrap_error, "richardson"
        if best_error <= rtol * size or 2 * fine_steps > max_steps:
            break
        if error >= 0.5 * prev_error:  # rounding-dominated: more steps do not help
            break
        prev_error, prev_extrap = error, extrap
        coarse, fine_steps = fine, 2 * fine_steps
    steps = fine_steps
    W = 0.5 * (best + best.T) * q
    error = best_error * q
    ev = np.linalg.eigvalsh(W)
    floor = error + 100.0 * n * np.finfo(float).eps * float(np.max(np.abs(ev)))
    return MagnusGramian(W, ev, error, floor, steps, method)

