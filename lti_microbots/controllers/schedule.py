"""The gain-schedule controller of the kernel and the TV-LQR design along a reference.

Every controller of the toolbox but NMPC is, on the sample grid, the schedule ::

    u_k = u_ff,k + K_k (x_hat_k - x_r(t_k)) + K_i,k xi_k
    xi_{k+1} = xi_k + Ts c^T (x_hat_k - x_r(t_k))     (only while not saturated)

with precomputed rows ``K_k`` (and, with integral action, gains ``K_i,k`` on
the integral ``xi`` of a combination ``c`` of the state errors), for two or N
robots:

* ``backstepping``: ``K = delta^T T_z`` of (23), the paper's law;
* ``tvlqr``: ``K = -K_lqr`` of the finite-horizon discrete LQR on the exact
  sampled-data discretization of (8) along the reference
  (:func:`reference_model`, :func:`tvlqr_gains`, :mod:`lti_microbots.ltv.lqr`);
* ``lqg``: the ``tvlqr`` schedule fed by a time-varying Kalman filter
  (:mod:`lti_microbots.estimation.kalman`).

:class:`GainScheduleController` implements the controller protocol of the
kernel (:mod:`lti_microbots.engine.kernel`), batched over runs.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from ..base.errors import InputError

__all__ = [
    "GainScheduleController",
    "ScheduleArrays",
    "COMMON_MODE",
    "common_mode",
    "reference_model",
    "lqr_weights",
    "tvlqr_gains",
    "sampled_feedforward",
]


@dataclass(frozen=True, eq=False)
class ScheduleArrays:
    """A :class:`GainScheduleController`'s schedule as arrays (the kernel's compiled loop).

    From :meth:`GainScheduleController.schedule_arrays`, contiguous for numba.

    Attributes
    ----------
    u_ref : ndarray (T,)
        Feedforward [T/m].
    x_ref : ndarray (T, 2N)
        Reference states [m, m/s].
    K : ndarray (T, 2N)
        Feedback rows.
    K_int : ndarray (T,)
        Gains on the integral (zeros without integral action).
    int_row : ndarray (2N,)
        The integrated combination (zeros without).
    integral : bool
        Integral action.
    sample_time : float
        Ts [s] of the integral (0 without).
    """

    u_ref: np.ndarray
    x_ref: np.ndarray
    K: np.ndarray
    K_int: np.ndarray
    int_row: np.ndarray
    integral: bool
    sample_time: float


class GainScheduleController:
    """``u_k = u_ff,k + K_k (x_k - x_r,k) [+ K_i,k xi_k]`` on the sample grid (kernel protocol).

    Parameters
    ----------
    u_ref : array_like (T,)
        The held feedforward u_ff(t_k) [T/m].
    x_ref : array_like (T, 2N)
        x_r(t_k) [m, m/s].
    K : array_like (T, 2N)
        Feedback rows [T/m per state unit].
    K_int : array_like (T,), optional
        Gain on the integral state [T/m per (m s)].
    int_row : array_like (2N,), optional
        The combination ``c`` of the state errors that is integrated.
    sample_time : float
        Ts [s] (integration step of xi).

    Notes
    -----
    The sum runs in a fixed order, ``((d1 K1 + d2 K2) + d3 K3) + ...``, on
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
        self._n = range(1, self.x_ref.shape[1])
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

    def schedule_arrays(self) -> ScheduleArrays | None:
        """The schedule as arrays, for the kernel's compiled loop (None for a subclass that
        changes :meth:`command` or :meth:`applied`: its law is not this one)."""
        cls = type(self)
        if (cls.command is not GainScheduleController.command
                or cls.applied is not GainScheduleController.applied):
            return None
        n2 = self.x_ref.shape[1]
        T = self.u_ref.shape[0]
        return ScheduleArrays(
            np.ascontiguousarray(self.u_ref), np.ascontiguousarray(self.x_ref),
            np.ascontiguousarray(self.K),
            np.array(self._Ki, float) if self.integral else np.zeros(T),
            np.array(self._c, float) if self.integral else np.zeros(n2),
            bool(self.integral), float(self._ts) if self.integral else 0.0)

    def start(self, runs: int) -> None:
        """Reset the integral state for ``runs`` runs."""
        self.xi = 0.0
        self._last = None

    def command(self, k: int, x):
        """u_cmd at sample ``k`` from the state lanes ``x = (p1..pN, v1..vN)``."""
        r, kk = self._xref[k], self._K[k]
        d = [x[0] - r[0]]
        fb = d[0] * kk[0]
        for i in self._n:
            d.append(x[i] - r[i])
            fb = fb + d[i] * kk[i]
        u = self._uref[k] + fb
        if self.integral:
            c = self._c
            last = d[0] * c[0]
            for i in self._n:
                last = last + d[i] * c[i]
            self._last = last
            u = u + self._Ki[k] * self.xi
        return u

    def applied(self, k: int, u, saturated) -> None:
        """Integrate the error of sample ``k`` unless the input saturated (anti-windup)."""
        if self.integral:
            self.xi = self.xi + self._ts * self._last * (1.0 - saturated)


def common_mode(n_robots: int) -> np.ndarray:
    """The integrated combination of the errors: the mean position error.

    Under a constant blood velocity the gap errors cannot vanish with one
    input (the steady state of (8) fixes them), but the common mode can: this
    row is the one integral action can zero, and it minimises
    max_i |p_i - p_ri| in steady state.

    Parameters
    ----------
    n_robots : int
        N.

    Returns
    -------
    numpy.ndarray (2N,)
        ``[1/N, ..., 1/N, 0, ..., 0]``.
    """
    return np.concatenate([np.full(n_robots, 1.0 / n_robots), np.zeros(n_robots)])


#: :func:`common_mode` of two robots: (p1 + p2)/2 - (r1 + r2)/2.
COMMON_MODE = common_mode(2)


def reference_model(reference, t, *, accel: bool = False):
    """The exact zero-order-hold discretization of (8) along ``reference`` on the grid ``t``.

    ``Phi_k``, ``Gamma_k`` over each period come from the variational equations
    of A(t) (not frozen at t_k): :func:`lti_microbots.ltv.lqr.discretize_ltv`.
    A(t) comes from the reference: the exact jets of a Lemma 1 reference's gap
    formula, or the reference's own ``state_matrix(t)`` (a joined reference, an
    N-robot maneuver). ``Gamma_w`` maps a held acceleration on each robot
    (:func:`lti_microbots.estimation.kalman.accel_input`), for the filter's
    process noise; it is always integrated with ``Phi`` and ``Gamma`` (two
    more columns of the same variational equations), so that tvlqr and lqg
    along one reference on one grid share one discretization, bit for bit.
    The last few results are kept (per reference object and grid); the
    shared arrays are read-only.

    Parameters
    ----------
    reference : object
        The planned reference: a :class:`~lti_microbots.planning.trajectory.Reference`
        (its jets give A(t) of (8)), or any reference with ``state_matrix(t)``.
    t : array_like (T,)
        Control grid [s], increasing.
    accel : bool, optional
        Kept for callers that ask for ``Gamma_w`` explicitly: it is always
        there (the result does not depend on this flag).

    Returns
    -------
    lti_microbots.ltv.lqr.SampledLTV
        ``t``, ``Phi`` (T-1, 2N, 2N), ``Gamma`` (T-1, 2N, 1) [SI per T/m] and
        ``Gamma_w`` (T-1, 2N, N) [SI per m/s^2].
    """
    from ..estimation.kalman import accel_input
    from ..ltv.lqr import discretize_ltv
    from ..model.row import input_matrix

    c = reference.coefficients
    if hasattr(reference, "state_matrix"):  # a joined reference, an N-robot maneuver
        A = reference.state_matrix
    else:
        from ..ltv.linearization import state_matrix_jet

        gap = reference.gap

        def A(tt):
            return state_matrix_jet(c, gap.jet(np.atleast_1d(tt), 0))[0]

    b = input_matrix(c)[:, :1]
    t = np.asarray(t, float)

    def discretize():
        sampled = discretize_ltv(A, b, t, extra=accel_input(b.shape[0] // 2))
        for arr in (sampled.t, sampled.Phi, sampled.Gamma, sampled.Gamma_w):
            arr.setflags(write=False)  # shared between plans: never written in place
        return sampled

    # the same reference on the same grid: compare's lqg rows, tvlqr + lqg
    return _MODELS.get(reference, (t.size, t.tobytes()), discretize)


class _Kept:
    """The last few results of a computation, per owner object (held weakly) and key.

    A study that designs several controllers along one reference on one grid
    discretizes (8) once (:func:`reference_model`) and solves each Riccati
    recursion once (:func:`tvlqr_gains`). An owner that is not
    weak-referenceable is not cached.
    """

    def __init__(self, kept: int = 8):
        self.kept, self._store = kept, {}

    def get(self, owner, key: tuple, compute):
        """``compute()``, or its kept result for ``(owner, key)``."""
        full = (id(owner), *key)
        hit = self._store.get(full)
        if hit is not None and hit[0]() is owner:
            return hit[1]
        value = compute()
        try:
            ref = weakref.ref(owner)
        except TypeError:
            return value
        if len(self._store) >= self.kept:
            self._store.pop(next(iter(self._store)))
        self._store[full] = (ref, value)
        return value


#: reference_model's last results, per reference object and grid.
_MODELS = _Kept()
#: tvlqr_gains' last results, per discretized model and weights.
_GAINS = _Kept()


def lqr_weights(*, position_scale: float, velocity_scale: float, input_scale: float,
                integral_scale: float | None = None, n_robots: int = 2):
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
        (2N+1) x (2N+1) (the integral state appended).
    n_robots : int, optional
        N (default 2).

    Returns
    -------
    Q : ndarray (2N, 2N) or (2N+1, 2N+1)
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
    q = [position_scale**-2] * n_robots + [velocity_scale**-2] * n_robots
    if integral_scale is not None:
        q.append(integral_scale**-2)
    return np.diag(q), np.array([[input_scale**-2]])


def tvlqr_gains(sampled, *, position_scale: float, velocity_scale: float, input_scale: float,
                integral_scale: float | None = None, int_row=None, terminal="dare"):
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
    int_row : array_like (2N,), optional
        The row ``c`` of the integrated error (default :func:`common_mode`,
        the mean position).
    terminal : "dare", "Q" or array_like, optional
        Terminal weight of the recursion (:func:`lti_microbots.ltv.lqr.finite_horizon_lqr`;
        default the last period's DARE solution).

    Returns
    -------
    K : ndarray (T, 2N)
        State gains for ``u = u_r + K (x - x_r) + K_int xi`` (``K = -K_lqr``)
        [T/m per SI state].
    K_int : ndarray (T,) or None
        Integral gains [T/m per m s], None without ``integral_scale``.
    """
    row = None if int_row is None else np.asarray(int_row, float)
    key = (position_scale, velocity_scale, input_scale, integral_scale,
           None if row is None else row.tobytes(),
           terminal if isinstance(terminal, str) else np.asarray(terminal, float).tobytes())
    K, K_int = _GAINS.get(sampled, key, lambda: _tvlqr_gains(
        sampled, position_scale, velocity_scale, input_scale, integral_scale, row, terminal))
    return K.copy(), None if K_int is None else K_int.copy()  # the plan's own arrays


def _tvlqr_gains(sampled, position_scale, velocity_scale, input_scale, integral_scale,
                 int_row, terminal):
    """:func:`tvlqr_gains` computed (not kept)."""
    from ..ltv.lqr import finite_horizon_lqr

    Phi, Gam = sampled.Phi, sampled.Gamma
    T, n = Phi.shape[:2]
    if integral_scale is not None:
        row = common_mode(n // 2) if int_row is None else int_row
        h = np.diff(sampled.t)
        Pa = np.zeros((T, n + 1, n + 1))
        Pa[:, :n, :n] = Phi
        Pa[:, n, :n] = h[:, None] * row
        Pa[:, n, n] = 1.0
        Ga = np.zeros((T, n + 1, 1))
        Ga[:, :n] = Gam
        Phi, Gam = Pa, Ga
    Q, R = lqr_weights(position_scale=position_scale, velocity_scale=velocity_scale,
                       input_scale=input_scale, integral_scale=integral_scale,
                       n_robots=n // 2)
    sched = finite_horizon_lqr(Phi, Gam, Q, R, terminal=terminal, t=sampled.t)
    K = -sched.K[:, 0, :]
    K = np.vstack([K, K[-1:]])
    if integral_scale is None:
        return K, None
    return np.ascontiguousarray(K[:, :n]), np.ascontiguousarray(K[:, n])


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
    n = x_ref.shape[1]
    G = np.asarray(Gamma, float).reshape(-1, n)
    w = 1.0 / np.broadcast_to(np.asarray(scales, float), (n,))
    stepper = ETDStepper(coefficients, sample_time / substeps)
    advance = stepper.advance_function(substeps)
    xs = x_ref[:-1]
    g = G * w
    gg = np.sum(g * g, axis=1)
    for _ in range(iterations):
        pred = np.stack(advance(tuple(xs.T), stepper.forcing(u[:-1])), -1)
        r = (x_ref[1:] - pred) * w
        u[:-1] += np.sum(g * r, axis=1) / gg
    return u
