"""Tests of lti_microbots.ltv.lqr, each against an independent route.

* ZOH discretization: scipy.linalg.expm of the augmented matrix, closed-form
  transition matrices of time-varying systems, the semigroup property.
* Finite-horizon LQR: control.dlqr far from the horizon's end, the batch
  least-squares solution of the same finite-horizon problem, simulated costs.
* Kalman schedule: control.dlqe at steady state, filterpy's KalmanFilter on
  a time-varying model, a small Monte Carlo run.

python-control conventions, checked here (control 0.10, scipy DARE backend):

* ``control.dlqr(A, B, Q, R[, N])`` returns ``K`` for ``u = -K x`` and the
  DARE solution ``S`` (the stationary cost-to-go), cost ``... + 2 x' N u``.
* ``control.dlqe(A, G, C, QN, RN)`` solves the DARE of ``(A', C', G QN G', RN)``
  and returns the *predictor* gain ``L = A P C' (C P C' + RN)^-1`` of
  ``x_e[n+1] = A x_e[n] + B u + L (y[n] - C x_e[n])``, the *a priori*
  covariance ``P`` and ``eig(A - L C)``. Its docstring shows the
  continuous-time Riccati equation, which is not what it solves. The filter
  gain of the update-then-predict filter is ``A^-1 L``: so the comparison
  below is ``Phi @ L_inf == L_dlqe`` and ``P_prior[inf] == P_dlqe``.
"""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg
from filterpy.kalman import KalmanFilter
from numpy.testing import assert_allclose

from lti_microbots.base.errors import ComputationError, InputError
from lti_microbots.ltv.lqr import (
    discretize_ltv,
    finite_horizon_lqr,
    kalman_schedule,
    lyapunov_exponents,
    process_noise_covariance,
)

RNG_SEED = 20240611


def uneven_grid(t0, t1, N, rng):
    """N periods on [t0, t1] with lengths varying by a factor ~3."""
    w = rng.uniform(0.5, 1.5, N)
    return t0 + (t1 - t0) * np.concatenate([[0.0], np.cumsum(w) / w.sum()])


def expm_zoh(A, B, h):
    n, m = B.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = A, B
    ex = scipy.linalg.expm(aug * h)
    return ex[:n, :n], ex[:n, n:]


def rel_err(X, Y):
    return np.max(np.abs(X - Y)) / np.max(np.abs(Y))


# ----------------------------------------------------------------------------
# discretize_ltv
# ----------------------------------------------------------------------------


def test_constant_system_matches_expm_of_augmented_matrix():
    rng = np.random.default_rng(RNG_SEED)
    A = rng.normal(size=(3, 3))
    B = rng.normal(size=(3, 2))
    E = rng.normal(size=(3, 1))
    t = uneven_grid(0.0, 1.5, 12, rng)
    sys = discretize_ltv(A, B, t, extra=E)
    assert sys.Phi.shape == (12, 3, 3) and sys.Gamma.shape == (12, 3, 2)
    assert sys.Gamma_w.shape == (12, 3, 1)
    assert_allclose(sys.h, np.diff(t), rtol=0, atol=0)
    for k, h in enumerate(np.diff(t)):
        Phi, G = expm_zoh(A, np.hstack([B, E]), h)
        assert rel_err(sys.Phi[k], Phi) < 1e-10
        assert rel_err(sys.Gamma[k], G[:, :2]) < 1e-10
        assert rel_err(sys.Gamma_w[k], G[:, 2:]) < 1e-10


def test_badly_scaled_constant_system_matches_expm():
    """Microrobot-like magnitudes (e g ~ 1e6 1/s^2, alpha ~ 1e4): the scaling keeps 1e-10."""
    g, a, al = 1e6, 1e3, 1e4
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [g, -g, -a, 0], [-2 * g, 2 * g, 0, -0.5 * a]])
    B = np.array([[0.0], [0.0], [al], [2 * al]])
    t = np.linspace(0.0, 2e-2, 21)
    sys = discretize_ltv(lambda tt: np.broadcast_to(A, (tt.size, 4, 4)), B, t)
    Phi, G = expm_zoh(A, B, 1e-3)
    # column by column: the columns have units (and sizes) of their own
    for j in range(4):
        assert rel_err(sys.Phi[:, :, j], np.broadcast_to(Phi[:, j], (20, 4))) < 1e-10
    assert rel_err(sys.Gamma, np.broadcast_to(G, (20, 4, 1))) < 1e-10


def test_triangular_time_varying_closed_form():
    """A = [[-1, e^2t], [0, -1]]: Phi(t, s) = e^-(t-s) [[1, (e^2t - e^2s)/2], [0, 1]]."""
    rng = np.random.default_rng(RNG_SEED + 1)

    def A(tt):
        out = np.zeros((tt.size, 2, 2))
        out[:, 0, 0] = out[:, 1, 1] = -1.0
        out[:, 0, 1] = np.exp(2 * tt)
        return out

    t = uneven_grid(0.0, 2.0, 15, rng)
    sys = discretize_ltv(A, np.array([0.0, 1.0]), t)
    t0, t1 = t[:-1], t[1:]
    h = t1 - t0
    Phi = np.zeros((15, 2, 2))
    Phi[:, 0, 0] = Phi[:, 1, 1] = np.exp(-h)
    Phi[:, 0, 1] = np.exp(-h) * (np.exp(2 * t1) - np.exp(2 * t0)) / 2
    G = np.zeros((15, 2, 1))
    G[:, 1, 0] = 1 - np.exp(-h)
    G[:, 0, 0] = (np.exp(2 * t1) / 2 * (1 - np.exp(-h))
                  - np.exp(-t1) * (np.exp(3 * t1) - np.exp(3 * t0)) / 6)
    assert_allclose(sys.Phi, Phi, rtol=1e-10, atol=1e-12)
    assert_allclose(sys.Gamma, G, rtol=1e-10, atol=1e-12)


def test_nilpotent_time_varying_closed_form_with_time_varying_input():
    """A = [[0, t], [0, 0]], B = [0, cos t]: Phi(t, s) = [[1, (t^2 - s^2)/2], [0, 1]]."""
    rng = np.random.default_rng(RNG_SEED + 2)

    def A(tt):
        out = np.zeros((tt.size, 2, 2))
        out[:, 0, 1] = tt
        return out

    def B(tt):
        out = np.zeros((tt.size, 2, 1))
        out[:, 1, 0] = np.cos(tt)
        return out

    t = uneven_grid(-1.0, 3.0, 10, rng)
    sys = discretize_ltv(A, B, t, extra=B)
    assert_allclose(sys.Gamma_w, sys.Gamma, rtol=1e-15)
    t0, t1 = t[:-1], t[1:]
    Phi = np.broadcast_to(np.eye(2), (10, 2, 2)).copy()
    Phi[:, 0, 1] = (t1**2 - t0**2) / 2

    def F(s):  # antiderivative of s^2 cos s
        return s**2 * np.sin(s) + 2 * s * np.cos(s) - 2 * np.sin(s)

    sin_int = np.sin(t1) - np.sin(t0)
    G = np.zeros((10, 2, 1))
    G[:, 1, 0] = sin_int
    G[:, 0, 0] = (t1**2 * sin_int - (F(t1) - F(t0))) / 2
    assert_allclose(sys.Phi, Phi, rtol=1e-10, atol=1e-12)
    assert_allclose(sys.Gamma, G, rtol=1e-10, atol=1e-12)


def test_two_periods_compose_to_one():
    """Phi_{k+1} Phi_k and Phi_{k+1} Gamma_k + Gamma_{k+1} equal the map over [t_k, t_{k+2}]."""
    rng = np.random.default_rng(RNG_SEED + 3)

    def A(tt):
        tt = np.asarray(tt)[:, None, None]
        return np.array([[0.0, 1.0], [-2.0, -0.3]]) + np.sin(3 * tt) * np.array([[0.4, 0], [1, 0]])

    B = np.array([[0.2], [1.0]])
    t = uneven_grid(0.0, 2.0, 8, rng)
    sys = discretize_ltv(A, B, t)
    long = discretize_ltv(A, B, t[::2])
    assert_allclose(sys.Phi[1::2] @ sys.Phi[0::2], long.Phi, rtol=1e-10, atol=1e-12)
    assert_allclose(sys.Phi[1::2] @ sys.Gamma[0::2] + sys.Gamma[1::2], long.Gamma,
                    rtol=1e-10, atol=1e-12)


def test_a_reference_that_switches_at_a_sample_is_read_from_each_period_side():
    """A(t) = A1 before t_s, A2 from t_s on, with t_s a sample time (an optimal join
    switches onto its reference so): each period is the matrix exponential of its own
    piece, and A is never evaluated at or past the end of the period it integrates."""
    rng = np.random.default_rng(RNG_SEED + 4)
    A1, A2 = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    B = rng.normal(size=(3, 1))
    t = np.linspace(0.0, 1.0, 11)
    ts = t[6]
    past = []

    def A(tt):
        tt = np.asarray(tt, float)
        if tt.size == t.size - 1:  # the stacked periods: how far past its period's end
            past.append(float(np.max(tt - t[1:])))
        return np.where((tt < ts)[:, None, None], A1, A2)

    sys = discretize_ltv(A, B, t)
    for k, h in enumerate(np.diff(t)):
        Phi, G = expm_zoh(A1 if t[k] < ts else A2, B, h)
        assert rel_err(sys.Phi[k], Phi) < 1e-10
        assert rel_err(sys.Gamma[k], G) < 1e-10
    assert past and max(past) < 0.0
    # one step sequence as smooth as either piece (the jump is never crossed)
    smooth = discretize_ltv(lambda tt: np.broadcast_to(A1, (np.size(tt), 3, 3)), B, t)
    assert sys.nfev <= 2 * smooth.nfev


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"t": [0.0, 0.2, 0.2, 0.5]}, r"t\[2\] = 0.2 s: must be > t\[1\]"),
        ({"t": [0.0]}, "at least 2"),
        ({"t": [0.0, np.nan]}, r"t\[1\] = nan s: must be finite"),
        ({"A": lambda tt: np.zeros((2, 2))}, r"A\(t\).shape"),
        ({"A": np.zeros((2, 3))}, r"A\(t\).shape"),
        ({"B": np.zeros((3, 1))}, r"B\(t\).shape"),
        ({"extra": np.zeros((1, 2))}, r"extra\(t\).shape"),
        ({"A": lambda tt: np.where(tt[:, None, None] > 0.05, [[0, np.inf], [0, 0]], 0.0)},
         r"A\(t = 0.1 s\)\[0, 1\] = inf: must be finite"),
        ({"rtol": 0.0}, "rtol = 0: must be finite and > 0"),
    ],
)
def test_discretize_refuses_bad_input(kwargs, match):
    args = {"A": np.eye(2), "B": np.ones((2, 1)), "t": [0.0, 0.1, 0.2]} | kwargs
    t = args.pop("t")
    with pytest.raises(InputError, match=match):
        discretize_ltv(args.pop("A"), args.pop("B"), t, **args)


def test_discretize_names_first_non_finite_time():
    def A(tt):
        return np.where(((tt > 0.25) & (tt < 0.3))[:, None, None], np.nan, -np.eye(2))

    with pytest.raises(ComputationError, match=r"t = 0.2[5-9]\d* s"):
        discretize_ltv(A, np.ones((2, 1)), [0.0, 0.2, 0.3, 0.4])


# ----------------------------------------------------------------------------
# finite_horizon_lqr
# ----------------------------------------------------------------------------


def random_lti(rng, n=4, m=1):
    A = rng.normal(size=(n, n))
    A *= 1.2 / np.max(np.abs(np.linalg.eigvals(A)))  # open-loop unstable
    B = rng.normal(size=(n, m))
    assert np.linalg.matrix_rank(control.ctrb(A, B)) == n
    X = rng.normal(size=(n, n))
    return A, B, X @ X.T + 0.1 * np.eye(n)


def stack(M, N):
    return np.broadcast_to(M, (N,) + np.shape(M))


def test_lqr_constant_system_converges_to_dlqr():
    rng = np.random.default_rng(RNG_SEED + 4)
    A, B, Q = random_lti(rng)
    R = np.array([[0.5]])
    K_inf, S_inf, E = control.dlqr(A, B, Q, R)
    assert np.max(np.abs(E)) < 0.95  # so 400 steps are far from the end
    sch = finite_horizon_lqr(stack(A, 400), stack(B, 400), Q, R, terminal="Q")
    assert sch.K.shape == (400, 1, 4) and sch.P.shape == (401, 4, 4)
    # this DARE is well conditioned: n eps kappa = 1e-14 for K (gain_condition of
    # test_controllers), |E| < 0.95 leaves 0.95^200 of the terminal's error: 1e-8 is room
    assert_allclose(sch.K[:100], stack(K_inf, 100), rtol=1e-8)
    assert_allclose(sch.P[0], S_inf, rtol=1e-8)
    assert_allclose(sch.P[-1], Q, rtol=0, atol=0)
    # convention u = -K x: the closed loop is A - B K, stable
    assert np.max(np.abs(np.linalg.eigvals(sch.closed_loop[0]))) < 1
    # terminal DARE: stationary from the start
    sch = finite_horizon_lqr(stack(A, 20), stack(B, 20), Q, R)
    assert_allclose(sch.K, stack(K_inf, 20), rtol=1e-8)


def test_lqr_double_integrator_and_cross_term_match_dlqr():
    sys = discretize_ltv(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([0.0, 1.0]),
                         np.linspace(0.0, 20.0, 401))
    Ad, Bd = sys.Phi[0], sys.Gamma[0]
    assert_allclose(Ad, [[1, 0.05], [0, 1]], rtol=1e-14)
    assert_allclose(Bd, [[0.05**2 / 2], [0.05]], rtol=1e-12)
    Q, R, S = np.diag([1.0, 0.1]), np.array([[0.01]]), np.array([[0.02], [0.005]])
    # well conditioned (n eps kappa = 2e-14 without the cross term): 1e-8 is rounding room
    for cross in (None, S):
        args = () if cross is None else (cross,)
        K_inf, S_inf, _ = control.dlqr(Ad, Bd, Q, R, *args)
        sch = finite_horizon_lqr(sys.Phi, sys.Gamma, Q, R, S=cross, terminal="Q", t=sys.t)
        assert_allclose(sch.K[:50], stack(K_inf, 50), rtol=1e-8)
        assert_allclose(sch.P[:50], stack(S_inf, 50), rtol=1e-8)


def time_varying_model(N=60, T=6.0, seed=RNG_SEED + 5):
    """Open-loop unstable periodic system x'' = (2 + sin 3t) x - 0.2 x' + (1 + 0.5 cos t) u."""

    def A(tt):
        out = np.zeros((tt.size, 2, 2))
        out[:, 0, 1] = 1.0
        out[:, 1, 0] = 2.0 + np.sin(3 * tt)
        out[:, 1, 1] = -0.2
        return out

    def B(tt):
        out = np.zeros((tt.size, 2, 1))
        out[:, 1, 0] = 1.0 + 0.5 * np.cos(tt)
        return out

    rng = np.random.default_rng(seed)
    return discretize_ltv(A, B, uneven_grid(0.0, T, N, rng)), rng


def test_lqr_time_varying_matches_batch_least_squares():
    """x0' P_0 x0 and u_0 = -K_0 x0 equal the minimum of the stacked quadratic program."""
    sys, rng = time_varying_model(N=30, T=3.0)
    N, n, m = 30, 2, 1
    Q = np.array([np.diag([1.0 + k / N, 0.1]) for k in range(N)])
    R = np.array([[[0.05 + 0.01 * np.sin(k)]] for k in range(N)])
    S = rng.normal(scale=0.01, size=(N, n, m))
    PN = np.diag([5.0, 1.0])
    sch = finite_horizon_lqr(sys.Phi, sys.Gamma, Q, R, S=S, terminal=PN, t=sys.t)
    # x_k = Sx[k] x0 + Su[k] U  for k = 0..N
    Sx = np.zeros((N + 1, n, n))
    Su = np.zeros((N + 1, n, N * m))
    Sx[0] = np.eye(n)
    for k in range(N):
        Sx[k + 1] = sys.Phi[k] @ Sx[k]
        Su[k + 1] = sys.Phi[k] @ Su[k]
        Su[k + 1][:, k * m:(k + 1) * m] = sys.Gamma[k]
    # cost = U' H U + 2 x0' F U + x0' W x0
    Hq = scipy.linalg.block_diag(*R)
    F = np.zeros((n, N * m))
    W = Sx[N].T @ PN @ Sx[N]
    Hq = Hq + Su[N].T @ PN @ Su[N]
    F += Sx[N].T @ PN @ Su[N]
    for k in range(N):
        Ek = np.zeros((m, N * m))
        Ek[:, k * m:(k + 1) * m] = np.eye(m)
        Hq += Su[k].T @ Q[k] @ Su[k] + Su[k].T @ S[k] @ Ek + Ek.T @ S[k].T @ Su[k]
        F += Sx[k].T @ Q[k] @ Su[k] + Sx[k].T @ S[k] @ Ek
        W += Sx[k].T @ Q[k] @ Sx[k]
    x0 = rng.normal(size=n)
    U = -np.linalg.solve(Hq, F.T @ x0)
    J = U @ Hq @ U + 2 * x0 @ F @ U + x0 @ W @ x0
    assert_allclose(sch.cost(x0), J, rtol=1e-9)
    assert_allclose(-sch.K[0] @ x0, U[:m], rtol=1e-9)
    # the closed loop realises the optimal sequence
    x, cost = x0, 0.0
    for k in range(N):
        u = -sch.K[k] @ x
        assert_allclose(u, U[k * m:(k + 1) * m], rtol=1e-8, atol=1e-10 * np.abs(U).max())
        cost += x @ Q[k] @ x + u @ R[k] @ u + 2 * x @ S[k] @ u
        x = sys.Phi[k] @ x + sys.Gamma[k] @ u
    assert_allclose(cost + x @ PN @ x, J, rtol=1e-9)


def test_lqr_time_varying_closed_loop_is_stable():
    sys, _ = time_varying_model(N=400, T=40.0)
    sch = finite_horizon_lqr(sys.Phi, sys.Gamma, np.eye(2), np.array([[0.1]]), t=sys.t)
    # P symmetric positive definite at every step
    assert_allclose(sch.P, np.swapaxes(sch.P, 1, 2), rtol=0, atol=0)
    assert np.all(np.linalg.eigvalsh(sch.P)[:, 0] > 0)
    open_loop = lyapunov_exponents(sys.Phi, sys.t)
    closed = lyapunov_exponents(sch.closed_loop, sys.t)
    assert open_loop[0] > 0.5 and closed[0] < -0.5
    # the exponents of a product sum to log|det| / span
    span = sys.t[-1] - sys.t[0]
    assert_allclose(closed.sum(), np.sum(np.log(np.abs(np.linalg.det(sch.closed_loop)))) / span,
                    rtol=1e-10)
    # spectral radius of the product over the first half (< 1: cost finite, loop decays)
    prod = np.eye(2)
    for M in sch.closed_loop[:200]:
        prod = M @ prod
    assert np.max(np.abs(np.linalg.eigvals(prod))) < 1e-6


@pytest.mark.parametrize(
    "change, exc, match",
    [
        ({"Phi": np.zeros((5, 2, 3))}, InputError, r"Phi = \(5, 2, 3\)"),
        ({"Gamma": np.zeros((4, 2, 1))}, InputError, r"Gamma = \(4, 2, 1\): must have shape"),
        ({"R": np.array([[0.0]])}, InputError, r"min eig\(R\[0\]\) = 0: must be > 0"),
        ({"R": np.zeros((5, 2, 2))}, InputError, r"R = \(5, 2, 2\)"),
        ({"Q": np.array([[1.0, 1.0], [0.0, 1.0]])}, InputError, "symmetric"),
        ({"Q": -np.eye(2)}, InputError, r"min eig\(Q\[0\]\) = -1: must be >= 0"),
        ({"Phi": np.full((5, 2, 2), np.nan)}, InputError, r"Phi\[0, 0, 0\] = nan: must be finite"),
        ({"terminal": "lqr"}, InputError, "terminal = 'lqr'"),
        ({"t": np.arange(5.0)}, InputError, r"t = \(5,\): must have shape \(6,\)"),
        ({"S": np.array([[10.0], [0.0]])}, InputError,
         r"min eig\(\[\[Q, S\], \[S', R\]\]\[0\]\) = -9: must be >= 0"),
        ({"terminal": -np.eye(2)}, InputError, r"min eig\(terminal\[0\]\) = -1"),
        ({"Phi": stack(2 * np.eye(2), 5), "Gamma": np.zeros((5, 2, 1))}, ComputationError,
         "terminal DARE of the last period failed"),
        ({"Q": np.zeros((2, 2)), "terminal": "Q"}, ComputationError,
         r"cost-to-go P not finite .* 6 sample\(s\), in recursion order: t = 0.5 s \(k = 5\)"),
    ],
)
def test_lqr_refuses_bad_input(change, exc, match):
    args = {"Phi": stack(np.array([[1.0, 0.1], [0.0, 1.0]]), 5),
            "Gamma": stack(np.array([[0.005], [0.1]]), 5),
            "Q": np.eye(2), "R": np.eye(1), "t": np.linspace(0.0, 0.5, 6)} | change
    with pytest.raises(exc, match=match):
        finite_horizon_lqr(args.pop("Phi"), args.pop("Gamma"), args.pop("Q"), args.pop("R"),
                           **args)


# ----------------------------------------------------------------------------
# Lyapunov exponents
# ----------------------------------------------------------------------------


def test_lyapunov_exponents_of_constant_and_huge_matrices():
    rng = np.random.default_rng(RNG_SEED + 6)
    V = rng.normal(size=(3, 3))
    lam = np.array([1.5, -0.7, 0.2])
    M = V @ np.diag(lam) @ np.linalg.inv(V)
    ex = lyapunov_exponents(stack(M, 4000), 0.01)
    assert_allclose(ex, np.log(np.abs(lam)) / 0.01, rtol=2e-3)
    # a product that overflows as a float product (1e30^4000), with sample times
    t = np.linspace(0.0, 1.0, 4001)
    ex = lyapunov_exponents(stack(np.diag([1e30, 1e-30]), 4000), t, block=50)
    assert_allclose(ex, [4000 * np.log(1e30), -4000 * np.log(1e30)], rtol=1e-12)
    assert lyapunov_exponents(stack(np.diag([2.0, 0.0]), 3), 1.0)[1] == -np.inf
    with pytest.raises(InputError, match=r"t = \(3,\)"):
        lyapunov_exponents(stack(M, 4), [0.0, 1.0, 2.0])


# ----------------------------------------------------------------------------
# kalman_schedule
# ----------------------------------------------------------------------------


def test_kalman_constant_system_converges_to_dlqe():
    sys = discretize_ltv(np.array([[0, 1.0, 0], [0, 0, 1], [-1, -2, -0.5]]), np.zeros((3, 1)),
                         np.linspace(0.0, 30.0, 601), extra=np.array([0.0, 0.0, 1.0]))
    H = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    Rv = np.diag([1e-2, 4e-2])
    Qd = process_noise_covariance(sys.Gamma_w, accel_std=0.3)
    ks = kalman_schedule(sys.Phi, H, Qd, Rv, np.eye(3), t=sys.t)
    assert ks.L.shape == (601, 3, 2) and ks.P_prior.shape == ks.P_post.shape == (601, 3, 3)
    A, G = sys.Phi[0], sys.Gamma_w[0]
    L_pc, P_pc, E_pc = control.dlqe(A, G, H, np.array([[0.09]]), Rv)
    # python-control: predictor gain A P H' (H P H' + R)^-1 and a priori P; the filter's
    # DARE is well conditioned (dual n eps kappa = 5e-14), 600 steps converge: 1e-8 is room
    assert_allclose(ks.P_prior[-1], P_pc, rtol=1e-8)
    assert_allclose(A @ ks.L[-1], L_pc, rtol=1e-8)
    assert_allclose(np.sort_complex(np.linalg.eigvals(ks.error_transition[-1])),
                    np.sort_complex(E_pc), rtol=1e-8)
    # SPD throughout; posterior = prior - L S L'
    for P in (ks.P_prior, ks.P_post):
        assert np.all(np.linalg.eigvalsh(P)[:, 0] > 0)
    Sk = H @ ks.P_prior @ H.T + Rv
    assert_allclose(ks.P_post, ks.P_prior - ks.L @ Sk @ np.swapaxes(ks.L, 1, 2), atol=1e-14)


def test_kalman_time_varying_matches_filterpy():
    sys, rng = time_varying_model(N=40, T=4.0)
    N = 40
    H = np.array([[[1.0, 0.1 * np.sin(k)]] for k in range(N + 1)])
    Rv = np.array([[[0.01 * (1 + 0.5 * np.cos(k))]] for k in range(N + 1)])
    Qd = np.array([np.diag([1e-4, 1e-3 * (1 + k / N)]) for k in range(N)])
    P0 = np.diag([1.0, 0.5])
    ks = kalman_schedule(sys.Phi, H, Qd, Rv, P0)
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.P = P0.copy()
    for k in range(N + 1):
        assert_allclose(ks.P_prior[k], kf.P, rtol=1e-12)
        kf.update(np.zeros(1), R=Rv[k], H=H[k])
        assert_allclose(ks.L[k], kf.K, rtol=1e-12)
        assert_allclose(ks.P_post[k], kf.P, rtol=1e-12)
        if k < N:
            kf.predict(F=sys.Phi[k], Q=Qd[k])


def test_kalman_monte_carlo_error_covariance():
    """Errors of the filter run on sampled trajectories have covariance P_post (update, predict)."""
    sys, rng = time_varying_model(N=30, T=3.0)
    N, runs = 30, 4000
    H = np.array([[1.0, 0.0]])
    Rv, Qd, P0 = np.array([[0.04]]), np.diag([1e-3, 1e-2]), np.diag([0.5, 0.5])
    ks = kalman_schedule(sys.Phi, H, Qd, Rv, P0)
    x = rng.multivariate_normal(np.zeros(2), P0, size=runs)
    xhat = np.zeros((runs, 2))
    for k in range(N + 1):
        y = x @ H.T + rng.normal(scale=0.2, size=(runs, 1))
        xhat = xhat + (y - xhat @ H.T) @ ks.L[k].T
        if k < N:
            x = x @ sys.Phi[k].T + rng.multivariate_normal(np.zeros(2), Qd, size=runs)
            xhat = xhat @ sys.Phi[k].T
    err = x - xhat
    assert_allclose(err.T @ err / runs, ks.P_post[-1], rtol=0.1)


def test_process_noise_covariance():
    rng = np.random.default_rng(RNG_SEED + 7)
    G = rng.normal(size=(5, 3, 2))
    std = np.array([0.5, 2.0])
    Qd = process_noise_covariance(G, accel_std=std)
    assert_allclose(Qd, [g @ np.diag(std**2) @ g.T for g in G], rtol=1e-14)
    assert_allclose(process_noise_covariance(G[0], accel_std=1.5), 2.25 * G[0] @ G[0].T, rtol=1e-14)
    with pytest.raises(InputError, match=r"accel_std\[1\] = -1: must be finite and >= 0"):
        process_noise_covariance(G, accel_std=[1.0, -1.0])


@pytest.mark.parametrize(
    "change, exc, match",
    [
        ({"H": np.zeros((1, 3))}, InputError, r"H = \(1, 3\)"),
        ({"Rv": np.array([[-1.0]])}, InputError, r"min eig\(Rv\[0\]\) = -1: must be > 0"),
        ({"P0": np.diag([1.0, 0.0])}, InputError, r"min eig\(P0\[0\]\) = 0: must be > 0"),
        ({"Qd": np.full((2, 2), np.inf)}, InputError, r"Qd\[0, 0\] = inf: must be finite"),
        ({"Phi": np.zeros((4, 2, 2)), "Qd": np.zeros((2, 2))}, ComputationError,
         r"prior covariance not .* at 4 sample\(s\), in recursion order: t = 0.1 s \(k = 1\)"),
    ],
)
def test_kalman_refuses_bad_input(change, exc, match):
    args = {"Phi": stack(np.array([[1.0, 0.1], [0.0, 1.0]]), 4), "H": np.array([[1.0, 0.0]]),
            "Qd": 1e-3 * np.eye(2), "Rv": np.eye(1), "P0": np.eye(2),
            "t": np.linspace(0.0, 0.4, 5)} | change
    with pytest.raises(exc, match=match):
        kalman_schedule(args.pop("Phi"), args.pop("H"), args.pop("Qd"), args.pop("Rv"),
                        args.pop("P0"), **args)
