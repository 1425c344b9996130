"""Sampled-data design layer: exact ZOH discretization, finite-horizon LQR, Kalman schedules.

Generic in the sizes (``n`` states, ``m`` inputs, ``p`` outputs, ``q``
extra held inputs), on numpy/scipy only. The pieces, on one sample grid
``t_0 < t_1 < ... < t_N`` [s] (uniform or not):

* :func:`discretize_ltv`: ``x_{k+1} = Phi_k x_k + Gamma_k u_k (+ Gamma_w,k w_k)``,
  the exact sampled version of ``x' = A(t) x + B(t) u (+ E(t) w)`` with ``u``
  (and ``w``) held constant over each period (zero-order hold);
* :func:`finite_horizon_lqr`: gains ``K_k`` of the discrete finite-horizon LQR;
* :func:`kalman_schedule`: gains ``L_k`` of the time-varying Kalman filter;
* :func:`lyapunov_exponents`: growth rates [1/s] of a product of per-period matrices.

Conventions
-----------
* Batches are *leading*: ``Phi`` is ``(N, n, n)``, one matrix per period
  ``[t_k, t_{k+1}]``; per-sample quantities (``P`` of the LQR, the Kalman
  covariances) are ``(N+1, ...)``.
* **Feedback sign: u_k = -K_k x_k** (as :func:`control.dlqr`); the
  closed-loop matrix is ``Phi_k - Gamma_k K_k``.
* **Kalman order at sample k: measurement update with y_k first, then the
  prediction to t_{k+1}.** ``L_k`` is the *filter* gain
  ``x^+_k = x^-_k + L_k (y_k - H_k x^-_k)``; :func:`control.dlqe` returns the
  *predictor* gain ``Phi L`` instead (see :func:`kalman_schedule`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.integrate import solve_ivp

from ..base.errors import ComputationError, InputError

__all__ = [
    "SampledLTV",
    "LQRSchedule",
    "KalmanSchedule",
    "discretize_ltv",
    "finite_horizon_lqr",
    "kalman_schedule",
    "process_noise_covariance",
    "lyapunov_exponents",
]

#: DOP853 refuses relative tolerances below 100 eps; rounding dominates there anyway.
_RTOL_FLOOR = 1e-13


def _frozen(*arrays):
    """Read-only float copies (None stays None)."""
    out = [None if a is None else np.array(a, dtype=float) for a in arrays]
    for a in out:
        if a is not None:
            a.setflags(write=False)
    return out


def _where(k: int, t) -> str:
    """Name sample/period ``k`` for an error message (its time if known)."""
    return f"t = {t[k]:.6g} s (k = {k})" if t is not None else f"k = {k}"


def _grid(t) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise InputError("t", t.shape, "must be a 1-D array of at least 2 sample times [s]")
    _finite(t, "t", "s")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        k = bad[0] + 1
        raise InputError(f"t[{k}]", float(t[k]), f"must be > t[{k - 1}] = {t[k - 1]:.6g} s", "s")
    return t


def _finite(X: np.ndarray, name: str, unit: str = "") -> None:
    """InputError naming the first non-finite entry: ``name[i, j] = nan: must be finite``."""
    bad = np.argwhere(~np.isfinite(X))
    if bad.size:
        idx = tuple(int(i) for i in bad[0])
        raise InputError(f"{name}[{', '.join(map(str, idx))}]", float(X[idx]), "must be finite",
                         unit)


def _per_step(X, name: str, count: int, shape: tuple) -> np.ndarray:
    """``X`` of shape ``shape`` or ``(count,) + shape`` as ``(count,) + shape`` (finite)."""
    X = np.asarray(X, dtype=float)
    if X.shape not in (shape, (count,) + shape):
        dims = ", ".join(map(str, shape))
        raise InputError(name, X.shape, f"must have shape ({dims}) or ({count}, {dims})")
    _finite(X, name)
    return np.broadcast_to(X, (count,) + shape)


def _symmetric(X, name: str, definite: bool) -> np.ndarray:
    """Check a stack of weights/covariances symmetric and PSD (PD if ``definite``), symmetrise."""
    asym = np.max(np.abs(X - np.swapaxes(X, -1, -2)), axis=(-2, -1))
    size = np.max(np.abs(X), axis=(-2, -1))
    bad = np.flatnonzero(asym > 1e-10 * size)
    if bad.size:
        raise InputError(f"max|{name}[{bad[0]}] - {name}'|", float(asym[bad[0]]),
                         f"must be <= 1e-10 max|{name}| (symmetric)")
    X = 0.5 * (X + np.swapaxes(X, -1, -2))
    lam = np.linalg.eigvalsh(X)
    floor = 0.0 if definite else -1e-12 * np.maximum(np.max(np.abs(lam), axis=-1), 1e-300)
    bad = np.flatnonzero(lam[:, 0] <= floor if definite else lam[:, 0] < floor)
    if bad.size:
        rule = "must be > 0 (positive definite)" if definite else "must be >= 0 (semidefinite)"
        raise InputError(f"min eig({name}[{bad[0]}])", float(lam[bad[0], 0]), rule)
    return X


def _check_spd(P, name: str, t, partial=None, backward: bool = False) -> None:
    """Raise ComputationError naming the samples where ``P`` is not finite SPD (Cholesky).

    The failures are listed in the order the recursion reached them (descending
    ``k`` if ``backward``).
    """
    try:
        if np.all(np.isfinite(np.linalg.cholesky(P))):
            return
    except np.linalg.LinAlgError:
        pass
    bad = [k for k in range(P.shape[0]) if _chol(P[k]) is None]
    bad = bad[::-1] if backward else bad
    shown = ", ".join(_where(k, t) for k in bad[:5]) + (" ..." if len(bad) > 5 else "")
    raise ComputationError(f"{name} not finite symmetric positive definite at {len(bad)} "
                           f"sample(s), in recursion order: {shown}", partial=partial)


def _chol(M):
    """Cholesky factor of the symmetric part of ``M``, or None if not (finite) positive definite."""
    try:
        C = np.linalg.cholesky(0.5 * (M + M.T))
    except np.linalg.LinAlgError:
        return None
    return C if np.all(np.isfinite(C)) else None


def _sample_times(t, count: int):
    if t is None:
        return None
    t = _grid(t)
    if t.size != count:
        raise InputError("t", t.shape, f"must have shape ({count},) (one time per sample)")
    return t


# ----------------------------------------------------------------------------
# Exact zero-order-hold discretization
# ----------------------------------------------------------------------------


@dataclass(frozen=True)
class SampledLTV:
    """Exact ZOH sampling ``x_{k+1} = Phi_k x_k + Gamma_k u_k + Gamma_w,k w_k``.

    Attributes
    ----------
    t : ndarray, shape (N+1,)
        Sample times [s].
    Phi : ndarray, shape (N, n, n)
        ``Phi_k = Phi(t_{k+1}, t_k)``, the state transition over period ``k``.
    Gamma, Gamma_w : ndarray, shapes (N, n, m) and (N, n, q) (None without ``extra``)
        ``int_{t_k}^{t_{k+1}} Phi(t_{k+1}, s) B(s) ds`` [units of B times s], same with E.
    rtol, atol, nfev : float, float, int
        Tolerances each period meets (see :func:`discretize_ltv`); right-hand-side calls.
    """

    t: np.ndarray
    Phi: np.ndarray
    Gamma: np.ndarray
    Gamma_w: np.ndarray | None
    rtol: float
    atol: float
    nfev: int

    @property
    def h(self) -> np.ndarray:
        """Period lengths ``t_{k+1} - t_k`` [s], shape (N,)."""
        return np.diff(self.t)


def _matrix_fun(M, name: str, rows: int | None, t0: np.ndarray):
    """``(callable or None, constant or None, values at t0)`` of a matrix argument."""
    if callable(M):
        fun = M
        val = np.asarray(fun(t0), dtype=float)
        const = None
    else:
        const = np.asarray(M, dtype=float)
        if const.ndim == 1:
            const = const[:, None]
        val = np.broadcast_to(const, (t0.size,) + const.shape)
        fun = None
    square = rows is None
    rows = val.shape[-1] if square else rows
    if val.ndim != 3 or val.shape[:2] != (t0.size, rows) or (square and val.shape[2] != rows):
        cols = "n" if square else "..."
        raise InputError(f"{name}(t).shape", val.shape,
                         f"must be ({t0.size}, {'n' if square else rows}, {cols}) for "
                         f"{t0.size} times (a constant 2-D array or a vectorised callable)")
    bad = np.flatnonzero(~np.all(np.isfinite(val), axis=(1, 2)))
    if bad.size:
        _finite(val[bad[0]], f"{name}(t = {t0[bad[0]]:.6g} s)")
    return fun, const, val


def _pow2(x: np.ndarray) -> np.ndarray:
    """Nearest powers of two of ``x`` (1 where ``x`` is 0): scalings exact in floating point."""
    return np.where(x > 0, 2.0 ** np.round(np.log2(np.where(x > 0, x, 1.0))), 1.0)


def discretize_ltv(A, B, t, *, extra=None, rtol: float = 1e-10, atol: float = 1e-12) -> SampledLTV:
    """Exact zero-order-hold discretization of ``x' = A(t) x + B(t) u (+ E(t) w)``.

    For every period ``[t_k, t_{k+1}]`` the variational equations
    ``X' = A(t) X + [0 | B | E]``, ``X(t_k) = [I | 0 | 0]`` give
    ``X(t_{k+1}) = [Phi_k | Gamma_k | Gamma_w,k]``. All periods are integrated
    at once in *one* DOP853 ``solve_ivp`` call, in the normalised local time
    ``tau = (t - t_k) / h_k`` in ``[0, 1]`` (so uneven periods share one
    step sequence); ``A`` is evaluated along the period, never frozen, and at
    ``t_{k+1}`` from the period's own side (its left limit: a reference that
    switches at a sample time is integrated piece by piece, not across its jump).

    Scaling (for conditioning and meaningful tolerances): the state is
    balanced by a diagonal power-of-two similarity ``D``
    (:func:`scipy.linalg.matrix_balance` of the mean ``|A(t_k)|``) and each
    input column of ``D^-1 Gamma`` is divided by a power of two near
    ``max_k h_k |D^-1 B_j(t_k)|``, so that the integrated entries are of
    comparable size (O(1) for short periods); the unscaling is exact.

    Parameters
    ----------
    A : callable or array_like
        Vectorised ``A(t) -> (M, n, n)`` for a 1-D array of ``M`` times [1/s]
        (or a constant ``(n, n)`` array).
    B : callable or array_like
        Constant ``(n, m)`` array (1-D: one column) or vectorised callable
        ``(M,) -> (M, n, m)``.
    t : array_like, shape (N+1,)
        Strictly increasing sample times [s].
    extra : callable or array_like, optional
        ``E(t)``, ``(n, q)`` or vectorised; inputs ``w`` also held per period.
    rtol, atol : float
        Relative / absolute tolerance per period on the scaled entries.
        scipy measures the error in the RMS norm over *all* stacked periods,
        which would let one hard period hide among easy ones, so both are
        divided by ``sqrt(N)`` internally (floor ``1e-13`` for ``rtol``):
        then the RMS error estimate of every single period meets them.
        Memory: DOP853 keeps ~14 copies of the ``N n (n + m + q)`` stacked state.

    Returns
    -------
    SampledLTV

    Raises
    ------
    InputError
        Bad grid, shapes, tolerances, or non-finite matrices at the sample times.
    ComputationError
        The integration failed or gave non-finite results (first bad time named).
    """
    t = _grid(t)
    for key, val in (("rtol", rtol), ("atol", atol)):
        if not (np.isfinite(val) and val > 0):
            raise InputError(key, val, "must be finite and > 0")
    N, t0, h = t.size - 1, t[:-1], np.diff(t)
    a_fun, a_const, a0 = _matrix_fun(A, "A", None, t0)
    n = a0.shape[1]
    b_fun, b_const, b0 = _matrix_fun(B, "B", n, t0)
    m = b0.shape[2]
    if extra is not None:
        e_fun, e_const, e0 = _matrix_fun(extra, "extra", n, t0)
    else:
        e_fun, e_const, e0 = None, np.zeros((n, 0)), np.zeros((N, n, 0))
    q = e0.shape[2]
    w = n + m + q

    # scalings: X = [Phi | Gamma | Gamma_w] = D Y diag(1, c), all powers of two
    d = scipy.linalg.matrix_balance(np.mean(np.abs(a0), axis=0), permute=False,
                                    separate=True)[1][0]
    col = np.concatenate([b0, e0], axis=2) / d[:, None]
    c = _pow2(np.max(h[:, None] * np.max(np.abs(col), axis=1), axis=0))
    hh = h[:, None, None]

    def scaled_A(tt):
        a = a_const if a_fun is None else np.asarray(a_fun(tt), dtype=float)
        return hh * (a * d[None, :] / d[:, None])

    def scaled_forcing(tt):
        b = b_const if b_fun is None else np.asarray(b_fun(tt), dtype=float)
        e = e_const if e_fun is None else np.asarray(e_fun(tt), dtype=float)
        be = np.concatenate([np.broadcast_to(b, (N, n, m)), np.broadcast_to(e, (N, n, q))], -1)
        return hh * (be / d[:, None] / c)

    const_a = scaled_A(t0) if a_fun is None else None
    const_f = scaled_forcing(t0) if b_fun is None and e_fun is None else None
    first_bad = []
    # the last time inside each held period [t_k, t_k+1): A is read from the period's own
    # side of t_k+1 (a reference that switches at a sample, as an optimal join does, jumps
    # there; its other side would be a step that DOP853 resolves with tiny steps)
    last = np.nextafter(t[1:], -np.inf)

    def rhs(tau, y):
        tt = np.minimum(t0 + tau * h, last)
        Y = y.reshape(N, n, w)
        dY = (const_a if const_a is not None else scaled_A(tt)) @ Y
        dY[:, :, n:] += const_f if const_f is not None else scaled_forcing(tt)
        if not first_bad and not np.all(np.isfinite(dY)):
            k = int(np.flatnonzero(~np.all(np.isfinite(dY), axis=(1, 2)))[0])
            first_bad.append(float(tt[k]))
        return dY.ravel()

    y0 = np.zeros((N, n, w))
    y0[:, :, :n] = np.eye(n)
    scale = np.sqrt(N)
    res = solve_ivp(rhs, (0.0, 1.0), y0.ravel(), method="DOP853", t_eval=[1.0],
                    rtol=max(rtol / scale, _RTOL_FLOOR), atol=atol / scale)
    where = f" (first non-finite right-hand side at t = {first_bad[0]:.6g} s)" if first_bad else ""
    if not res.success:
        raise ComputationError(f"solve_ivp (DOP853) failed: {res.message}{where}", partial=res)
    Y = res.y[:, -1].reshape(N, n, w)
    bad = np.flatnonzero(~np.all(np.isfinite(Y), axis=(1, 2)))
    if bad.size:
        k = bad[0]
        raise ComputationError(f"non-finite Phi/Gamma on period k = {k}, "
                               f"[{t[k]:.6g}, {t[k + 1]:.6g}] s{where}", partial=res)
    X = d[None, :, None] * Y
    X[:, :, :n] /= d[None, None, :]
    X[:, :, n:] *= c
    Phi, Gamma, Gw = _frozen(X[:, :, :n], X[:, :, n:n + m],
                             X[:, :, n + m:] if extra is not None else None)
    (tt,) = _frozen(t)
    return SampledLTV(tt, Phi, Gamma, Gw, float(rtol), float(atol), int(res.nfev))


# ----------------------------------------------------------------------------
# Finite-horizon LQR
# ----------------------------------------------------------------------------


@dataclass(frozen=True)
class LQRSchedule:
    """Gains of the discrete finite-horizon LQR; the control law is ``u_k = -K_k x_k``.

    Attributes
    ----------
    K : ndarray, shape (N, m, n)
        Feedback gains, **u_k = -K_k x_k** (python-control sign).
    P : ndarray, shape (N+1, n, n)
        Cost-to-go matrices: the optimal cost from sample ``k`` is ``x_k' P_k x_k``;
        ``P[N]`` is the terminal weight.
    Phi, Gamma : ndarray
        The discrete model the gains were computed for.
    t : ndarray, shape (N+1,), or None
        Sample times [s] if given.
    """

    K: np.ndarray
    P: np.ndarray
    Phi: np.ndarray
    Gamma: np.ndarray
    t: np.ndarray | None = None

    @property
    def closed_loop(self) -> np.ndarray:
        """``Phi_k - Gamma_k K_k``, shape (N, n, n): ``x_{k+1} = (Phi_k - Gamma_k K_k) x_k``."""
        return self.Phi - self.Gamma @ self.K

    def cost(self, x0) -> float:
        """Optimal cost ``x0' P_0 x0`` of the whole horizon from ``x0``."""
        x0 = np.asarray(x0, dtype=float)
        return float(x0 @ self.P[0] @ x0)


def finite_horizon_lqr(Phi, Gamma, Q, R, *, terminal="dare", S=None, t=None) -> LQRSchedule:
    """Backward Riccati recursion of the discrete finite-horizon LQR.

    Minimises ``sum_{k<N} (x_k' Q_k x_k + u_k' R_k u_k + 2 x_k' S_k u_k) + x_N' P_N x_N``
    subject to ``x_{k+1} = Phi_k x_k + Gamma_k u_k``. The optimum is
    **u_k = -K_k x_k** with ``K_k = (R_k + G' P_{k+1} G)^-1 (G' P_{k+1} Phi_k + S_k')``
    (``G = Gamma_k``), and the cost-to-go is updated in the Joseph-like form
    ``P_k = F' P_{k+1} F + [I; -K_k]' [[Q_k, S_k], [S_k', R_k]] [I; -K_k]``,
    ``F = Phi_k - G K_k`` (a sum of semidefinite terms, symmetrised every
    step), which equals the textbook form at the optimum. With ``S`` the
    joint weight ``[[Q, S], [S', R]]`` must be semidefinite.

    Parameters
    ----------
    Phi, Gamma : array_like, shapes (N, n, n) and (N, n, m)
        The sampled model ``x_{k+1} = Phi_k x_k + Gamma_k u_k`` (:func:`discretize_ltv`).
    Q, R : array_like, shapes (n, n) or (N, n, n), and (m, m) or (N, m, m)
        State weights (symmetric semidefinite), input weights (symmetric definite).
    terminal : {"dare", "Q"} or array_like (n, n)
        ``P_N``: the stabilising DARE solution of the last period's
        ``(Phi, Gamma, Q, R, S)`` (:func:`scipy.linalg.solve_discrete_are`;
        then a constant model gives the stationary :func:`control.dlqr`
        gain at every step), the last ``Q``, or the given matrix.
    S : array_like, shape (n, m) or (N, n, m), optional
        Cross weights (the cost has ``2 x' S u``, as ``N`` of :func:`control.dlqr`).
    t : array_like, shape (N+1,), optional
        Sample times [s], used in error messages and stored.

    Returns
    -------
    LQRSchedule
        Gains ``K_k`` and cost-to-go ``P_k`` (with the model used).

    Raises
    ------
    InputError
        Bad shapes, non-finite entries, ``R`` not definite, ``Q`` not semidefinite.
    ComputationError
        DARE failure, or some ``P_k`` not finite symmetric positive definite (times named).
    """
    Phi = np.asarray(Phi, dtype=float)
    if Phi.ndim != 3 or Phi.shape[1] != Phi.shape[2] or Phi.shape[0] < 1:
        raise InputError("Phi", Phi.shape, "must have shape (N, n, n) with N >= 1")
    N, n = Phi.shape[:2]
    Phi = _per_step(Phi, "Phi", N, (n, n))
    Gamma = np.asarray(Gamma, dtype=float)
    if Gamma.ndim != 3:
        raise InputError("Gamma", Gamma.shape, f"must have shape ({N}, {n}, m)")
    m = Gamma.shape[2]
    Gamma = _per_step(Gamma, "Gamma", N, (n, m))
    t = _sample_times(t, N + 1)
    Q = _symmetric(_per_step(Q, "Q", N, (n, n)), "Q", definite=False)
    R = _symmetric(_per_step(R, "R", N, (m, m)), "R", definite=True)
    S = np.zeros((N, n, m)) if S is None else _per_step(S, "S", N, (n, m))
    W = np.block([[Q, S], [np.swapaxes(S, 1, 2), R]])
    W = _symmetric(W, "[[Q, S], [S', R]]", definite=False) if np.any(S) else W
    if isinstance(terminal, str) and terminal == "dare":
        try:
            PN = scipy.linalg.solve_discrete_are(Phi[-1], Gamma[-1], Q[-1], R[-1], s=S[-1])
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise ComputationError(f"terminal DARE of the last period failed: {exc}") from exc
    elif isinstance(terminal, str) and terminal == "Q":
        PN = Q[-1]
    elif isinstance(terminal, str):
        raise InputError("terminal", terminal, "must be 'dare', 'Q' or an (n, n) array")
    else:
        PN = _symmetric(_per_step(terminal, "terminal", 1, (n, n)), "terminal", False)[0]
    K, P = np.empty((N, m, n)), np.empty((N + 1, n, n))
    P[N] = 0.5 * (PN + PN.T)
    eye = np.eye(n)
    for k in range(N - 1, -1, -1):
        F, G, Pn = Phi[k], Gamma[k], P[k + 1]
        PG = Pn @ G
        M = R[k] + G.T @ PG
        C = _chol(M)
        if C is None:
            raise ComputationError(f"R + Gamma' P Gamma not finite positive definite at "
                                   f"{_where(k, t)}", partial=(K[k + 1:], P[k + 1:]))
        K[k] = np.linalg.solve(C.T, np.linalg.solve(C, PG.T @ F + S[k].T))
        Fc, J = F - G @ K[k], np.vstack([eye, -K[k]])
        Pk = Fc.T @ Pn @ Fc + J.T @ W[k] @ J
        P[k] = 0.5 * (Pk + Pk.T)
    _check_spd(P, "LQR cost-to-go P", t, partial=(K, P), backward=True)
    K, P, Phi, Gamma = _frozen(K, P, Phi, Gamma)
    return LQRSchedule(K, P, Phi, Gamma, None if t is None else _frozen(t)[0])


# ----------------------------------------------------------------------------
# Time-varying Kalman filter
# ----------------------------------------------------------------------------


@dataclass(frozen=True)
class KalmanSchedule:
    """Gains and covariances of the time-varying Kalman filter (update, then predict).

    Attributes
    ----------
    L : ndarray, shape (N+1, n, p)
        Filter gains: ``x^+_k = x^-_k + L_k (y_k - H_k x^-_k)``.
    P_prior, P_post : ndarray, shape (N+1, n, n)
        Covariances before / after the update with ``y_k`` (``P_prior[0] = P0``).
    error_transition : ndarray, shape (N, n, n)
        ``Phi_k (I - L_k H_k)``: ``e^-_{k+1} = Phi_k (I - L_k H_k) e^-_k + noise``.
    t : ndarray, shape (N+1,), or None
        Sample times [s] (None when not given).
    """

    L: np.ndarray
    P_prior: np.ndarray
    P_post: np.ndarray
    error_transition: np.ndarray
    t: np.ndarray | None = None


def process_noise_covariance(Gamma_w, *, accel_std) -> np.ndarray:
    """``Qd_k = Gamma_w,k diag(std^2) Gamma_w,k'`` for held noise inputs.

    Model: ``w_k`` is held over period ``k`` (one random value per period,
    independent between periods, zero mean, standard deviation ``accel_std``),
    which is exactly what :func:`discretize_ltv` with ``extra`` samples. It is
    *not* the covariance of continuous white noise (that would be
    ``int Phi E W E' Phi' ds``).

    Parameters
    ----------
    Gamma_w : array_like, shape (N, n, q) or (n, q)
        Sampled noise-input matrices (state units per unit of w).
    accel_std : float or array_like, shape (q,)
        Standard deviation of each held noise input [units of w, m/s^2 for
        accelerations], >= 0.

    Returns
    -------
    numpy.ndarray, shape (N, n, n) or (n, n)
        Qd_k (state units squared).

    Raises
    ------
    InputError
        If the shapes do not match, or an entry is not finite, or a standard
        deviation is negative.
    """
    G = np.asarray(Gamma_w, dtype=float)
    if G.ndim not in (2, 3):
        raise InputError("Gamma_w", G.shape, "must have shape (N, n, q) or (n, q)")
    _finite(G, "Gamma_w")
    std = np.broadcast_to(np.asarray(accel_std, dtype=float), G.shape[-1:]) \
        if np.ndim(accel_std) == 0 else np.asarray(accel_std, dtype=float)
    if std.shape != G.shape[-1:]:
        raise InputError("accel_std", std.shape, f"must be a scalar or have shape ({G.shape[-1]},)")
    bad = np.flatnonzero(~(np.isfinite(std) & (std >= 0)))
    if bad.size:
        raise InputError(f"accel_std[{bad[0]}]", float(std[bad[0]]), "must be finite and >= 0")
    Gs = G * std
    Qd = Gs @ np.swapaxes(Gs, -1, -2)
    return 0.5 * (Qd + np.swapaxes(Qd, -1, -2))


def kalman_schedule(Phi, H, Qd, Rv, P0, *, t=None) -> KalmanSchedule:
    """Time-varying Kalman filter of ``x_{k+1} = Phi_k x_k + w_k``, ``y_k = H_k x_k + v_k``.

    At each sample ``k = 0..N``: measurement update with ``y_k``,
    ``L_k = P^-_k H' (H P^-_k H' + R_k)^-1`` and the Joseph form
    ``P^+_k = (I - L_k H) P^-_k (I - L_k H)' + L_k R_k L_k'``; then, for
    ``k < N``, the prediction ``P^-_{k+1} = Phi_k P^+_k Phi_k' + Qd_k``.
    Known inputs ``Gamma_k u_k`` do not change the covariances.

    Note on :func:`control.dlqe`: it returns the *predictor* gain
    ``L_pc = Phi P^- H' (H P^- H' + R)^-1`` of ``x_{k+1|k} = Phi x_{k|k-1} +
    L_pc (y_k - H x_{k|k-1})`` and the stationary *a priori* ``P^-``; in this
    module's terms ``L_pc = Phi L_inf`` and ``P = P_prior`` at steady state.

    Parameters
    ----------
    Phi, H : array_like, shapes (N, n, n) and (p, n) or (N+1, p, n)
        State transition per period and measurement matrix (constant or per sample).
    Qd : array_like, shape (n, n) or (N, n, n)
        Process noise covariance per period, semidefinite (:func:`process_noise_covariance`).
    Rv : array_like, shape (p, p) or (N+1, p, p)
        Measurement noise covariance per sample, positive definite.
    P0 : array_like, shape (n, n)
        Covariance at ``t_0`` before the first measurement, positive definite.
    t : array_like, shape (N+1,), optional
        Sample times [s] for error messages.

    Returns
    -------
    KalmanSchedule
        Gains ``L_k``, prior and posterior covariances, error transitions.

    Raises
    ------
    InputError
        Bad shapes, non-finite entries, covariances not (semi)definite.
    ComputationError
        A covariance lost finiteness or positive definiteness (times named).
    """
    Phi = np.asarray(Phi, dtype=float)
    if Phi.ndim != 3 or Phi.shape[1] != Phi.shape[2]:
        raise InputError("Phi", Phi.shape, "must have shape (N, n, n)")
    N, n = Phi.shape[:2]
    Phi = _per_step(Phi, "Phi", N, (n, n))
    H = np.asarray(H, dtype=float)
    if H.ndim not in (2, 3):
        raise InputError("H", H.shape, f"must have shape (p, {n}) or ({N + 1}, p, {n})")
    p = H.shape[-2]
    H = _per_step(H, "H", N + 1, (p, n))
    Qd = _symmetric(_per_step(Qd, "Qd", N, (n, n)), "Qd", definite=False)
    Rv = _symmetric(_per_step(Rv, "Rv", N + 1, (p, p)), "Rv", definite=True)
    P0 = _symmetric(_per_step(P0, "P0", 1, (n, n)), "P0", definite=True)[0]
    t = _sample_times(t, N + 1)
    L, Pm, Pp = np.empty((N + 1, n, p)), np.empty((N + 1, n, n)), np.empty((N + 1, n, n))
    Pm[0] = P0
    eye = np.eye(n)
    for k in range(N + 1):
        Hk, P = H[k], Pm[k]
        Sk = Hk @ P @ Hk.T + Rv[k]
        C = _chol(Sk)
        if C is None:
            raise ComputationError(f"innovation covariance not positive definite at {_where(k, t)}",
                                   partial=(L[:k], Pm[:k + 1], Pp[:k]))
        L[k] = np.linalg.solve(C.T, np.linalg.solve(C, Hk @ P)).T
        J = eye - L[k] @ Hk
        post = J @ P @ J.T + L[k] @ Rv[k] @ L[k].T
        Pp[k] = 0.5 * (post + post.T)
        if k < N:
            prior = Phi[k] @ Pp[k] @ Phi[k].T + Qd[k]
            Pm[k + 1] = 0.5 * (prior + prior.T)
    _check_spd(Pm, "Kalman prior covariance", t, partial=(L, Pm, Pp))
    _check_spd(Pp, "Kalman posterior covariance", t, partial=(L, Pm, Pp))
    err = Phi @ (eye - L[:-1] @ H[:-1])
    L, Pm, Pp, err = _frozen(L, Pm, Pp, err)
    return KalmanSchedule(L, Pm, Pp, err, None if t is None else _frozen(t)[0])


# ----------------------------------------------------------------------------
# Lyapunov exponents of a product of per-period matrices
# ----------------------------------------------------------------------------


def lyapunov_exponents(M, t, *, block: int = 8) -> np.ndarray:
    """Lyapunov exponents [1/s] of ``M_{N-1} ... M_1 M_0``, descending.

    The product is carried as ``Q R_j ... R_1`` with QR re-orthonormalisation
    every ``block`` periods, or earlier as soon as the running block's norm
    leaves ``[1e-100, 1e100]`` (no overflow); the exponents are
    ``sum_j log |diag R_j| / (t_N - t_0)``. A negative largest exponent
    means the product decays (e.g. a stable sampled closed loop
    ``Phi_k - Gamma_k K_k``); for a constant ``M`` the exponents tend to
    ``log |eig(M)| / h``. An exactly singular product gives ``-inf``.
    Entries of one ``M_k`` beyond ~1e200 may still overflow.

    Parameters
    ----------
    M : array_like, shape (N, r, r)
        The one-period transition matrices.
    t : array_like, shape (N+1,), or float
        Sample times [s], or the uniform period [s].
    block : int, optional
        Periods multiplied between re-orthonormalisations, >= 1.

    Returns
    -------
    numpy.ndarray, shape (r,)
        The exponents [1/s], descending.

    Examples
    --------
    For a constant M the exponents are ``log |eig(M)| / h``:

    >>> import numpy as np
    >>> from lti_microbots.ltv.lqr import lyapunov_exponents
    >>> M = np.broadcast_to(np.diag([np.exp(-0.2), np.exp(-0.5)]), (50, 2, 2))
    >>> np.round(lyapunov_exponents(M, 0.1), 9).tolist()      # [1/s], period 0.1 s
    [-2.0, -5.0]
    """
    M = np.asarray(M, dtype=float)
    if M.ndim != 3 or M.shape[1] != M.shape[2] or M.shape[0] < 1:
        raise InputError("M", M.shape, "must have shape (N, r, r) with N >= 1")
    _finite(M, "M")
    N, r = M.shape[:2]
    if np.ndim(t) == 0:
        h = float(t)
        if not (np.isfinite(h) and h > 0):
            raise InputError("t", h, "must be a positive period or (N+1,) sample times", "s")
        span = N * h
    else:
        span = float(np.ptp(_sample_times(t, N + 1)))
    if int(block) != block or block < 1:
        raise InputError("block", block, "must be an integer >= 1")
    logs = np.zeros(r)
    q, steps = np.eye(r), 0
    for k in range(N):
        q = M[k] @ q
        steps += 1
        size = np.max(np.abs(q))
        if steps >= block or k == N - 1 or not 1e-100 < size < 1e100:
            q, rr = np.linalg.qr(q)
            d = np.abs(np.diag(rr))
            with np.errstate(divide="ignore"):
                logs += np.log(d)
            steps = 0
    return np.sort(logs / span)[::-1]
