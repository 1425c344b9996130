"""Controllers and estimators of the closed-loop kernel (:mod:`lti_microbots.kernel`).

Every controller of the toolbox is, on the sample grid, the schedule ::

    u_k = u_r(t_k) + K_k (x_hat_k - x_r(t_k)) + K_i,k xi_k
    xi_{k+1} = xi_k + Ts c^T (x_hat_k - x_r(t_k))     (only while not saturated)

with precomputed rows ``K_k`` (and, with integral action, gains ``K_i,k`` on
the integral ``xi`` of a combination ``c`` of the state errors):

* ``backstepping``: ``K = delta^T T_z`` of (23), the paper's law;
* ``tvlqr``: ``K = -K_lqr`` of the finite-horizon discrete LQR on the exact
  sampled-data discretization of (8) (:mod:`lti_microbots.lqr`);
* ``lqg``: the ``tvlqr`` schedule fed by :class:`KalmanEstimator`, a
  time-varying Kalman filter along the reference with gains precomputed on
  the grid.

:class:`GainScheduleController` implements the controller protocol and
:class:`KalmanEstimator` the estimator protocol of the kernel, batched over
runs. :class:`SingleRunEstimator` adapts a one-run estimator with the
``update(k, t, y)`` / ``predict(k, u)`` interface (the filterpy EKF).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "GainScheduleController",
    "KalmanEstimator",
    "SingleRunEstimator",
    "ACCEL_INPUT",
    "COMMON_MODE",
    "reference_model",
    "lqr_weights",
    "tvlqr_gains",
    "kalman_gains",
    "sampled_feedforward",
    "filter_warnings",
]


class GainScheduleController:
    """``u_k = u_r,k + K_k (x_k - x_r,k) [+ K_i,k xi_k]`` on the sample grid (kernel protocol).

    Parameters
    ----------
    u_ref : array_like (N,)
        u_r(t_k) [T/m].
    x_ref : array_like (N, 4)
        x_r(t_k) [m, m, m/s, m/s].
    K : array_like (N, 4)
        Feedback rows [T/m per state unit].
    K_int : array_like (N,), optional
        Gain on the integral state [T/m per (m s)].
    int_row : array_like (4,), optional
        The combination ``c`` of the state errors that is integrated.
    sample_time : float
        Ts [s] (integration step of xi).

    Notes
    -----
    The sum runs in a fixed order, ``((d1 K1 + d2 K2) + d3 K3) + d4 K4``, on
    floats or on arrays of runs alike, so a run's numbers do not depend on
    the batch it is in. The integral is frozen while the input saturates
    (conditional integration, the anti-windup rule).
    """

    def __init__(self, u_ref, x_ref, K, *, K_int=None, int_row=None, sample_time=None):
        self.u_ref = np.asarray(u_ref, float)
        self.x_ref = np.asarray(x_ref, float)
        self.K = np.asarray(K, float)
        self._uref = self.u_ref.tolist()
        self._xref = self.x_ref.tolist()
        self._K = self.K.tolist()
        self.integral = K_int is not None
        if self.integral:
            if int_row is None or sample_time is None:
                raise ValueError("integral action needs int_row and sample_time")
            self._Ki = np.asarray(K_int, float).tolist()
            self._c = [float(v) for v in np.asarray(int_row, float)]
            self._ts = float(sample_time)
        self.xi = 0.0
        self._last = None

    def start(self, runs: int) -> None:
        """Reset the integral state for ``runs`` runs."""
        self.xi = 0.0
        self._last = None

    def command(self, k: int, x):
        """u_cmd at sample ``k`` from the state lanes ``x = (p1, p2, v1, v2)``."""
        r, kk = self._xref[k], self._K[k]
        d0, d1, d2, d3 = x[0] - r[0], x[1] - r[1], x[2] - r[2], x[3] - r[3]
        u = self._uref[k] + (d0 * kk[0] + d1 * kk[1] + d2 * kk[2] + d3 * kk[3])
        if self.integral:
            c = self._c
            self._last = d0 * c[0] + d1 * c[1] + d2 * c[2] + d3 * c[3]
            u = u + self._Ki[k] * self.xi
        return u

    def applied(self, k: int, u, saturated) -> None:
        """Integrate the error of sample ``k`` unless the input saturated (anti-windup)."""
        if self.integral:
            self.xi = self.xi + self._ts * self._last * (1.0 - saturated)


class KalmanEstimator:
    """Time-varying Kalman filter along the reference, gains precomputed (kernel protocol).

    The filter runs on the deviation ``e = x_hat - x_r`` of the linearization
    (8) discretized exactly at the controller period::

        update:   e_k+ = e_k- + L_k (y_k - H x_r,k - H e_k-)
        predict:  e_k+1- = Phi_k e_k+ + Gamma_k (u_k - u_r,k)

    so a batch of runs costs two small matrix products per sample.

    Parameters
    ----------
    x_ref : array_like (N, 4)
    u_ref : array_like (N,)
    Phi : array_like (N-1, 4, 4)
    Gamma : array_like (N-1, 4)
    L : array_like (N, 4, p)
        Kalman gains on the grid.
    H : array_like (p, 4)
    x_prior : array_like (4,)
        Prior mean at t = 0 (the reference's start by default).
    stepper : ETDStepper, optional
        With it the prediction propagates the estimate through the nonlinear
        model (6) (``substeps`` ETDRK4 steps, the held input), a constant-gain
        extended filter that stays right far from the reference; without it,
        the linear prediction above.
    """

    def __init__(self, x_ref, u_ref, Phi, Gamma, L, H, x_prior=None, *, stepper=None,
                 substeps: int = 4):
        self.x_ref = np.asarray(x_ref, float)
        self.u_ref = np.asarray(u_ref, float)
        self.Phi = np.asarray(Phi, float)
        self.Gamma = np.asarray(Gamma, float).reshape(self.Phi.shape[0], 4)
        self.L = np.asarray(L, float)
        self.H = np.atleast_2d(np.asarray(H, float))
        self.e0 = (np.zeros(4) if x_prior is None
                   else np.asarray(x_prior, float) - self.x_ref[0])
        self.e = None
        self._stepper = stepper
        self._advance = None if stepper is None else stepper.advance_function(substeps)

    def start(self, runs: int) -> None:
        """All runs start from the prior mean."""
        self.e = np.tile(self.e0, (runs, 1))

    def reset(self, mask) -> None:
        """Put the runs in ``mask`` back on the prior (finite values for stopped runs)."""
        self.e[mask] = self.e0

    def update(self, k: int, y) -> np.ndarray:
        """Measurement update with ``y`` (R, p); returns the estimates (R, 4)."""
        xr = self.x_ref[k]
        innov = y - (xr + self.e) @ self.H.T
        self.e = self.e + innov @ self.L[k].T
        return xr + self.e

    def predict(self, k: int, u) -> None:
        """Prediction over period ``k`` with the applied input ``u`` (R,)."""
        u = np.asarray(u, float)
        if self._advance is None:
            du = u - self.u_ref[k]
            self.e = self.e @ self.Phi[k].T + du[:, None] * self.Gamma[k]
            return
        x = self.x_ref[k] + self.e
        c1, c2 = self._stepper.forcing(u)
        new = self._advance(x[:, 0], x[:, 1], x[:, 2], x[:, 3], c1, c2)
        self.e = np.stack(new, -1) - self.x_ref[k + 1]


class SingleRunEstimator:
    """A one-run estimator with ``update(k, t, y) -> x_hat`` and ``predict(k, u)`` (e.g.
    :class:`lti_microbots.observer.TwoRobotEKF`) seen through the kernel's batched protocol."""

    def __init__(self, estimator, t):
        self.estimator = estimator
        self.t = np.asarray(t, float)

    def start(self, runs: int) -> None:
        if runs != 1:
            raise ValueError("a single-run estimator runs one closed loop (R = 1)")

    def update(self, k: int, y) -> np.ndarray:
        return np.asarray(self.estimator.update(k, self.t[k], np.asarray(y)[0]), float)[None]

    def predict(self, k: int, u) -> None:
        self.estimator.predict(k, float(np.asarray(u).reshape(-1)[0]))


# ---------------------------------------------------------------------------
# design along the reference (tvlqr, lqg)

#: Disturbance inputs of the filter's process noise: one acceleration per robot.
ACCEL_INPUT = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])

#: The integrated combination of the errors: the mean position error (p1 + p2)/2 - (r1 + r2)/2.
#: Under a constant blood velocity the gap error cannot vanish with one input (the steady
#: state of (8) fixes it), but the common mode can: this row is the one integral action
#: can zero, and it minimises max_i |p_i - p_ri| in steady state.
COMMON_MODE = np.array([0.5, 0.5, 0.0, 0.0])


def reference_model(reference, t, *, accel: bool = False):
    """The exact zero-order-hold discretization of (8) along ``reference`` on the grid ``t``.

    ``Phi_k``, ``Gamma_k`` over each period come from the variational equations
    of A(t) (not frozen at t_k): :func:`lti_microbots.lqr.discretize_ltv`.
    With ``accel``, ``Gamma_w`` maps a held acceleration on each robot
    (:data:`ACCEL_INPUT`), for the filter's process noise.
    """
    from .linearization import state_matrix_jet
    from .lqr import discretize_ltv

    c = reference.coefficients
    if hasattr(reference, "state_matrix"):  # a reference without one gap formula (coast + join)
        A = reference.state_matrix
    else:
        gap = reference.gap

        def A(tt):
            return state_matrix_jet(c, gap.jet(np.atleast_1d(tt), 0))[0]

    b = np.array([[0.0], [0.0], [c.alpha[0]], [c.alpha[1]]])
    return discretize_ltv(A, b, np.asarray(t, float), extra=ACCEL_INPUT if accel else None)


def lqr_weights(position_scale: float, velocity_scale: float, input_scale: float,
                integral_scale: float | None = None):
    """Bryson-style weights ``Q = diag(1/scale^2)``, ``R = 1/input_scale^2`` (per sample)."""
    q = [position_scale**-2] * 2 + [velocity_scale**-2] * 2
    if integral_scale is not None:
        q.append(integral_scale**-2)
    return np.diag(q), np.array([[input_scale**-2]])


def tvlqr_gains(sampled, *, position_scale: float, velocity_scale: float, input_scale: float,
                integral_scale: float | None = None, int_row=COMMON_MODE):
    """Finite-horizon discrete LQR gains along the reference, in the kernel's sign.

    Returns ``(K, K_int)``: rows ``K`` (N+1, 4) and integral gains (N+1,) or
    None, for ``u = u_r + K (x - x_r) + K_int xi`` (``K = -K_lqr``). With
    ``integral_scale`` [m s] the state is augmented with
    ``xi_{k+1} = xi_k + Ts c^T (x_k - x_r,k)``. The last sample repeats the
    last period's gains (it is never applied over a period).
    """
    from .lqr import finite_horizon_lqr

    Phi, Gam = sampled.Phi, sampled.Gamma
    N = Phi.shape[0]
    if integral_scale is not None:
        h = np.diff(sampled.t)
        Pa = np.zeros((N, 5, 5))
        Pa[:, :4, :4] = Phi
        Pa[:, 4, :4] = h[:, None] * np.asarray(int_row, float)
        Pa[:, 4, 4] = 1.0
        Ga = np.zeros((N, 5, 1))
        Ga[:, :4] = Gam
        Phi, Gam = Pa, Ga
    Q, R = lqr_weights(position_scale, velocity_scale, input_scale, integral_scale)
    sched = finite_horizon_lqr(Phi, Gam, Q, R, terminal="dare", t=sampled.t)
    K = -sched.K[:, 0, :]
    K = np.vstack([K, K[-1:]])
    if integral_scale is None:
        return K, None
    return np.ascontiguousarray(K[:, :4]), np.ascontiguousarray(K[:, 4])


def kalman_gains(sampled, H, Rv, accel_std, initial_std):
    """Time-varying Kalman gains on the grid with the EKF's Q/R rule.

    ``Q_k = Gamma_w,k diag(accel_std^2) Gamma_w,k^T`` (a piecewise-constant
    unmodelled acceleration on each robot), ``R = Rv``, prior covariance
    ``diag(initial_std^2)``. Returns the :class:`lti_microbots.lqr.KalmanSchedule`.
    """
    from .lqr import kalman_schedule, process_noise_covariance

    Qd = process_noise_covariance(sampled.Gamma_w, accel_std)
    return kalman_schedule(sampled.Phi, np.atleast_2d(H), Qd, np.atleast_2d(Rv),
                           np.diag(np.square(initial_std)), t=sampled.t)


def sampled_feedforward(coefficients, x_ref, u_ref, Gamma, sample_time: float, *,
                        scales=(1e-3, 1e-3, 1e-2, 1e-2), substeps: int = 4,
                        iterations: int = 2) -> np.ndarray:
    """The held input that best carries the plant from x_r(t_k) to x_r(t_{k+1}).

    The reference input u_r(t) varies within a period; holding u_r(t_k)
    leaves a per-period residual of order Ts^2 u_r' that the feedback then
    fights (at Ts = 10 ms it keeps the error above 10 um for seconds).
    Gauss-Newton on the period map: ``u_k <- u_k + argmin_du |W (Gamma_k du - r_k)|``
    with ``r_k = x_r(t_{k+1}) - F(x_r(t_k), u_k)``, F the ETDRK4 map of (6) with
    the input held, W = diag(1/scales). Returns u_ff (N+1,) [T/m]; the last
    sample keeps u_r.
    """
    from .stepping import ETDStepper

    x_ref = np.asarray(x_ref, float)
    u = np.array(u_ref, float)
    G = np.asarray(Gamma, float).reshape(-1, 4)
    w = 1.0 / np.asarray(scales, float)
    stepper = ETDStepper(coefficients, sample_time / substeps)
    advance = stepper.advance_function(substeps)
    xs = x_ref[:-1]
    g = G * w
    gg = np.sum(g * g, axis=1)
    for _ in range(iterations):
        c1, c2 = stepper.forcing(u[:-1])
        pred = np.stack(advance(xs[:, 0], xs[:, 1], xs[:, 2], xs[:, 3], c1, c2), -1)
        r = (x_ref[1:] - pred) * w
        u[:-1] += np.sum(g * r, axis=1) / gg
    return u


def filter_warnings(schedule, t, initial_std, *, labels=("p1", "p2", "v1", "v2"),
                    fraction: float = 0.5, settle: float = 0.2) -> list[str]:
    """Warnings naming the times where the Kalman filter does not resolve a state.

    Criterion: after ``settle`` of the horizon, a state whose posterior std
    (sqrt of the diagonal of ``P_post``) stays above ``fraction`` of its prior
    std is not resolved by the measurements there (unobservable or nearly so
    along the reference).
    """
    from .trajectory import describe_times

    t = np.asarray(t, float)
    sd = np.sqrt(np.maximum(np.einsum("kii->ki", np.asarray(schedule.P_post)), 0.0))
    late = t >= t[0] + settle * (t[-1] - t[0])
    out = []
    for i, name in enumerate(labels):
        bad = late & (sd[:, i] > fraction * float(initial_std[i]))
        if bad.any():
            out.append(f"the lqg filter does not resolve {name} (posterior std above "
                       f"{fraction:g} x its prior std {initial_std[i]:.3g}) at "
                       f"{describe_times(t, bad)}: the measurement model does not observe "
                       "it along the reference")
    return out
