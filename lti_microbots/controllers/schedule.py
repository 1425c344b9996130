"""Controllers and estimators of the closed-loop kernel (:mod:`lti_microbots.engine.kernel`).

Every controller of the toolbox is, on the sample grid, the schedule ::

    u_k = u_r(t_k) + K_k (x_hat_k - x_r(t_k)) + K_i,k xi_k
    xi_{k+1} = xi_k + Ts c^T (x_hat_k - x_r(t_k))     (only while not saturated)

with precomputed rows ``K_k`` (and, with integral action, gains ``K_i,k`` on
the integral ``xi`` of a combination ``c`` of the state errors):

* ``backstepping``: ``K = delta^T T_z`` of (23), the paper's law;
* ``tvlqr``: ``K = -K_lqr`` of the finite-horizon discrete LQR on the exact
  sampled-data discretization of (8) (:mod:`lti_microbots.ltv.lqr`);
* ``lqg``: the ``tvlqr`` schedule fed by :class:`KalmanEstimator`, a
  time-varying Kalman filter along the reference with gains precomputed on
  the grid.

:class:`GainScheduleController` implements the controller protocol and
:class:`KalmanEstimator` the estimator protocol of the kernel, batched over
runs. :class:`SingleRunEstimator` adapts a one-run estimator with the
``update(k, t, y)`` / ``predict(k, u)`` interface (the filterpy EKF).
"""

from __future__ import annotations

import weakref

import numpy as np

from ..base.errors import InputError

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
                raise InputError("int_row" if int_row is None else "sample_time", None,
                                 "integral action (K_int) needs int_row and sample_time")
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
        Reference states on the grid [m, m, m/s, m/s].
    u_ref : array_like (N,)
        Reference input on the grid [T/m].
    Phi : array_like (N-1, 4, 4)
        Transition matrices of (8) over each control period.
    Gamma : array_like (N-1, 4)
        Input columns of (8) over each period [SI per T/m].
    L : array_like (N, 4, p)
        Kalman gains on the grid [SI state per SI measurement].
    H : array_like (p, 4)
        Measurement matrix (``y = H x + v``).
    x_prior : array_like (4,), optional
        Prior mean at t = 0 [m, m, m/s, m/s] (the reference's start by default).
    stepper : ETDStepper, optional
        With it the prediction propagates the estimate through the nonlinear
        model (6) (``substeps`` ETDRK4 steps, the held input), a constant-gain
        extended filter that stays right far from the reference; without it,
        the linear prediction above.
    substeps : int, optional
        ETDRK4 steps per control period of the nonlinear prediction (default 4;
        used only with ``stepper``).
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
    """A one-run estimator seen through the kernel's batched estimator protocol.

    The wrapped object has ``update(k, t, y) -> x_hat`` and ``predict(k, u)``
    (e.g. :class:`lti_microbots.observer.TwoRobotEKF`); this adapter gives it
    the batch shapes of the kernel (one run, ``R = 1``).

    Parameters
    ----------
    estimator : object
        The one-run estimator (``update(k, t, y)``, ``predict(k, u)``).
    t : array_like (N,)
        Sample times [s] (``t[k]`` is passed to ``estimator.update``).

    Raises
    ------
    InputError
        From :meth:`start`, when asked to run more than one closed loop.
    """

    def __init__(self, estimator, t):
        self.estimator = estimator
        self.t = np.asarray(t, float)

    def start(self, runs: int) -> None:
        if runs != 1:
            raise InputError("runs", runs, "a single-run estimator runs one closed loop (R = 1)")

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
    of A(t) (not frozen at t_k): :func:`lti_microbots.ltv.lqr.discretize_ltv`.
    With ``accel``, ``Gamma_w`` maps a held acceleration on each robot
    (:data:`ACCEL_INPUT`), for the filter's process noise. The last few
    results are kept (per reference object, grid and ``accel``): designing
    tvlqr and lqg along one reference on one grid discretizes (8) once; the
    shared arrays are read-only.

    Parameters
    ----------
    reference : lti_microbots.planning.trajectory.Reference
        The planned reference (its jets give A(t), B(t) of (8)).
    t : array_like (N,)
        Control grid [s], increasing.
    accel : bool, optional
        Also discretize the acceleration noise input (default False).

    Returns
    -------
    lti_microbots.ltv.lqr.SampledLTV
        ``t``, ``Phi`` (N-1, 4, 4), ``Gamma`` (N-1, 4, 1) [SI per T/m] and,
        with ``accel``, ``Gamma_w`` (N-1, 4, 2) [SI per m/s^2].
    """
    from ..ltv.linearization import state_matrix_jet
    from ..ltv.lqr import discretize_ltv

    c = reference.coefficients
    if hasattr(reference, "state_matrix"):  # a reference without one gap formula (coast + join)
        A = reference.state_matrix
    else:
        gap = reference.gap

        def A(tt):
            return state_matrix_jet(c, gap.jet(np.atleast_1d(tt), 0))[0]

    b = np.array([[0.0], [0.0], [c.alpha[0]], [c.alpha[1]]])
    t = np.asarray(t, float)
    key = (id(reference), bool(accel), t.size, float(t[0]), float(t[-1]))
    hit = _MODELS.get(key)
    if hit is not None and hit[0]() is reference and np.array_equal(hit[1], t):
        return hit[2]  # the same reference on the same grid (compare's lqg rows, tvlqr + lqg)
    sampled = discretize_ltv(A, b, t, extra=ACCEL_INPUT if accel else None)
    for arr in (sampled.t, sampled.Phi, sampled.Gamma, sampled.Gamma_w):
        if arr is not None:
            arr.setflags(write=False)  # shared between plans: never written in place
    try:
        ref = weakref.ref(reference)
    except TypeError:  # not weak-referenceable: not cached
        return sampled
    if len(_MODELS) >= _MODELS_KEPT:
        _MODELS.pop(next(iter(_MODELS)))
    _MODELS[key] = (ref, t.copy(), sampled)
    return sampled


#: reference_model's last results (weak reference to the reference, grid, result): a study
#: that designs several controllers along one reference on one grid discretizes (8) once.
_MODELS: dict = {}
_MODELS_KEPT = 8


def lqr_weights(*, position_scale: float, velocity_scale: float, input_scale: float,
                integral_scale: float | None = None):
    """Bryson-style weights ``Q = diag(1/scale^2)``, ``R = 1/input_scale^2`` (per sample).

    Parameters
    ----------
    position_scale : float
        Acceptable position error [m] (weight of p1, p2).
    velocity_scale : float
        Acceptable velocity error [m/s] (weight of v1, v2).
    input_scale : float
        Acceptable input deviation [T/m].
    integral_scale : float or None, optional
        Acceptable integral of the common-mode error [m s]; with it ``Q`` is
        5 x 5 (the integral state appended).

    Returns
    -------
    Q : ndarray (4, 4) or (5, 5)
        State weight [1/SI^2].
    R : ndarray (1, 1)
        Input weight [(T/m)^-2].

    Examples
    --------
    >>> from lti_microbots.controllers.schedule import lqr_weights
    >>> Q, R = lqr_weights(position_scale=1e-3, velocity_scale=1e-2, input_scale=0.5)
    >>> float(Q[0, 0]), float(Q[2, 2]), float(R[0, 0])
    (1000000.0, 10000.0, 4.0)
    """
    q = [position_scale**-2] * 2 + [velocity_scale**-2] * 2
    if integral_scale is not None:
        q.append(integral_scale**-2)
    return np.diag(q), np.array([[input_scale**-2]])


def tvlqr_gains(sampled, *, position_scale: float, velocity_scale: float, input_scale: float,
                integral_scale: float | None = None, int_row=COMMON_MODE):
    """Finite-horizon discrete LQR gains along the reference, in the kernel's sign.

    With ``integral_scale`` the state is augmented with
    ``xi_{k+1} = xi_k + Ts c^T (x_k - x_r,k)``. The last sample repeats the
    last period's gains (it is never applied over a period).

    Parameters
    ----------
    sampled : lti_microbots.ltv.lqr.SampledLTV
        The discretized model along the reference (:func:`reference_model`).
    position_scale : float
        Acceptable position error [m].
    velocity_scale : float
        Acceptable velocity error [m/s].
    input_scale : float
        Acceptable input deviation [T/m].
    integral_scale : float or None, optional
        Acceptable integral error [m s]; None (default) for no integral action.
    int_row : array_like (4,), optional
        The row ``c`` of the integrated error (default :data:`COMMON_MODE`,
        the mean position).

    Returns
    -------
    K : ndarray (N+1, 4)
        State gains for ``u = u_r + K (x - x_r) + K_int xi`` (``K = -K_lqr``)
        [T/m per SI state].
    K_int : ndarray (N+1,) or None
        Integral gains [T/m per m s], None without ``integral_scale``.
    """
    from ..ltv.lqr import finite_horizon_lqr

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
    Q, R = lqr_weights(position_scale=position_scale, velocity_scale=velocity_scale,
                       input_scale=input_scale, integral_scale=integral_scale)
    sched = finite_horizon_lqr(Phi, Gam, Q, R, terminal="dare", t=sampled.t)
    K = -sched.K[:, 0, :]
    K = np.vstack([K, K[-1:]])
    if integral_scale is None:
        return K, None
    return np.ascontiguousarray(K[:, :4]), np.ascontiguousarray(K[:, 4])


def kalman_gains(sampled, H, Rv, *, accel_std, initial_std):
    """Time-varying Kalman gains on the grid with the EKF's Q/R rule.

    ``Q_k = Gamma_w,k diag(accel_std^2) Gamma_w,k^T`` (a piecewise-constant
    unmodelled acceleration on each robot), ``R = Rv``, prior covariance
    ``diag(initial_std^2)``.

    Parameters
    ----------
    sampled : lti_microbots.ltv.lqr.SampledLTV
        The discretized model with ``Gamma_w`` (:func:`reference_model` with
        ``accel=True``).
    H : array_like (p, 4)
        Measurement matrix.
    Rv : array_like (p, p)
        Measurement noise covariance [m^2, (m/s)^2].
    accel_std : array_like (2,)
        Unmodelled acceleration std per robot [m/s^2].
    initial_std : array_like (4,)
        Prior std of the state [m, m, m/s, m/s].

    Returns
    -------
    lti_microbots.ltv.lqr.KalmanSchedule
        Gains ``L`` (N, 4, p) and the prior and posterior covariances on the grid.
    """
    from ..ltv.lqr import kalman_schedule, process_noise_covariance

    Qd = process_noise_covariance(sampled.Gamma_w, accel_std=accel_std)
    return kalman_schedule(sampled.Phi, np.atleast_2d(H), Qd, np.atleast_2d(Rv),
                           np.diag(np.square(initial_std)), t=sampled.t)


def sampled_feedforward(coefficients, x_ref, u_ref, Gamma, *, sample_time: float,
                        scales=(1e-3, 1e-3, 1e-2, 1e-2), substeps: int = 4,
                        iterations: int = 2) -> np.ndarray:
    """The held input that best carries the plant from x_r(t_k) to x_r(t_{k+1}).

    The reference input u_r(t) varies within a period; holding u_r(t_k)
    leaves a per-period residual of order Ts^2 u_r' that the feedback then
    fights (at Ts = 10 ms it keeps the error above 10 um for seconds).
    Gauss-Newton on the period map: ``u_k <- u_k + argmin_du |W (Gamma_k du - r_k)|``
    with ``r_k = x_r(t_{k+1}) - F(x_r(t_k), u_k)``, F the ETDRK4 map of (6) with
    the input held, W = diag(1/scales).

    Parameters
    ----------
    coefficients : lti_microbots.model.parameters.Coefficients
        The model's coefficients (the plant the map F integrates).
    x_ref : array_like (N+1, 4)
        Reference states on the grid [m, m, m/s, m/s].
    u_ref : array_like (N+1,)
        Reference input on the grid [T/m] (the starting guess).
    Gamma : array_like (N, 4, 1) or (N, 4)
        Input columns of the discretized (8) [SI per T/m].
    sample_time : float
        Control period Ts [s].
    scales : sequence of 4 floats, optional
        Residual scales of ``p1, p2, v1, v2`` [m, m, m/s, m/s].
    substeps : int, optional
        ETDRK4 steps per period of the map F (default 4).
    iterations : int, optional
        Gauss-Newton iterations (default 2).

    Returns
    -------
    ndarray (N+1,)
        Feedforward u_ff [T/m]; the last sample keeps u_r.
    """
    from ..model.stepping import ETDStepper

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


def filter_warnings(schedule, t, *, initial_std, labels=("p1", "p2", "v1", "v2"),
                    fraction: float = 0.5, settle: float = 0.2) -> list[str]:
    """Warnings naming the times where the Kalman filter does not resolve a state.

    Criterion: after ``settle`` of the horizon, a state whose posterior std
    (sqrt of the diagonal of ``P_post``) stays above ``fraction`` of its prior
    std is not resolved by the measurements there (unobservable or nearly so
    along the reference).

    Parameters
    ----------
    schedule : lti_microbots.ltv.lqr.KalmanSchedule
        The filter's covariances on the grid (:func:`kalman_gains`).
    t : array_like (N,)
        Times of the schedule's samples [s].
    initial_std : array_like (4,)
        Prior std of the state [m, m, m/s, m/s].
    labels : sequence of 4 str, optional
        Names of the states in the messages.
    fraction : float, optional
        Posterior-to-prior std ratio above which a state is unresolved (default 0.5).
    settle : float, optional
        Fraction of the horizon ignored at the start (default 0.2).

    Returns
    -------
    list of str
        One warning per unresolved state, naming its times; empty if all resolve.
    """
    from ..planning.trajectory import describe_times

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
