"""Kalman filters of the kernel: the time-varying filter along the reference, its gains.

:class:`KalmanEstimator` is the ``lqg`` filter in the kernel's batched
estimator protocol (:mod:`lti_microbots.engine.kernel`): gains precomputed on
the grid by :func:`kalman_gains` (one process-noise rule,
:func:`lti_microbots.ltv.lqr.process_noise_covariance`), the estimate
predicted through the nonlinear model. :class:`SingleRunEstimator` adapts a
one-run estimator with the ``update(k, t, y)`` / ``predict(k, u)`` interface
(the filterpy EKF). :func:`filter_warnings` names the times where the filter
does not resolve a state.
"""

from __future__ import annotations

import numpy as np

from ..base.errors import InputError
from ..model.stepping import FEW_RUNS

__all__ = ["KalmanEstimator", "SingleRunEstimator", "accel_input", "ACCEL_INPUT",
           "kalman_gains", "filter_warnings"]


def accel_input(n_robots: int) -> np.ndarray:
    """Disturbance inputs of the filters' process noise: one acceleration per robot.

    Parameters
    ----------
    n_robots : int
        N.

    Returns
    -------
    numpy.ndarray (2N, N)
        ``[0; I]``: robot i's acceleration enters v_i' [m/s^2].
    """
    return np.vstack([np.zeros((n_robots, n_robots)), np.eye(n_robots)])


#: :func:`accel_input` of two robots.
ACCEL_INPUT = accel_input(2)


class KalmanEstimator:
    """Time-varying Kalman filter along the reference, gains precomputed (kernel protocol).

    The filter runs on the deviation ``e = x_hat - x_r`` of the linearization
    (8) discretized exactly at the controller period::

        update:   e_k+ = e_k- + L_k (y_k - H x_r,k - H e_k-)
        predict:  e_k+1- = Phi_k e_k+ + Gamma_k (u_k - u_r,k)

    so a batch of runs costs two small matrix products per sample.

    Parameters
    ----------
    x_ref : array_like (T, n)
        Reference states on the grid [m, m/s] (n = 2N).
    u_ref : array_like (T,)
        Reference input on the grid [T/m].
    Phi : array_like (T-1, n, n)
        Transition matrices of (8) over each control period.
    Gamma : array_like (T-1, n)
        Input columns of (8) over each period [SI per T/m].
    L : array_like (T, n, p)
        Kalman gains on the grid [SI state per SI measurement].
    H : array_like (p, n)
        Measurement matrix (``y = H x + v``).
    x_prior : array_like (n,), optional
        Prior mean at t = 0 [m, m/s] (the reference's start by default).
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
        n = self.x_ref.shape[1]
        self.Gamma = np.asarray(Gamma, float).reshape(self.Phi.shape[0], n)
        self.L = np.asarray(L, float)
        self.H = np.atleast_2d(np.asarray(H, float))
        self.e0 = (np.zeros(n) if x_prior is None
                   else np.asarray(x_prior, float) - self.x_ref[0])
        self.e = None
        self._stepper, self._substeps = stepper, int(substeps)
        self._advance = None if stepper is None else stepper.advance_function(substeps)

    def start(self, runs: int) -> None:
        """All runs start from the prior mean."""
        self.e = np.tile(self.e0, (runs, 1))
        stepper = self._stepper
        if stepper is not None:  # a few runs: each prediction on float lanes (same numbers)
            self._advance = (stepper.advance_runs(self._substeps, runs)
                             if runs <= FEW_RUNS and stepper.plants in (1, runs)
                             else stepper.advance_function(self._substeps))

    def reset(self, mask) -> None:
        """Put the runs in ``mask`` back on the prior (finite values for stopped runs)."""
        self.e[mask] = self.e0

    def update(self, k: int, y) -> np.ndarray:
        """Measurement update with ``y`` (R, p); returns the estimates (R, 2N)."""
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
        new = self._advance(tuple(x.T), self._stepper.forcing(u))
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
    H : array_like (p, n)
        Measurement matrix.
    Rv : array_like (p, p)
        Measurement noise covariance [m^2, (m/s)^2].
    accel_std : array_like (N,)
        Unmodelled acceleration std per robot [m/s^2].
    initial_std : array_like (n,)
        Prior std of the state [m, m/s].

    Returns
    -------
    lti_microbots.ltv.lqr.KalmanSchedule
        Gains ``L`` (T, n, p) and the prior and posterior covariances on the grid.
    """
    from ..ltv.lqr import kalman_schedule, process_noise_covariance

    Qd = process_noise_covariance(sampled.Gamma_w, accel_std=accel_std)
    return kalman_schedule(sampled.Phi, np.atleast_2d(H), Qd, np.atleast_2d(Rv),
                           np.diag(np.square(initial_std)), t=sampled.t)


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
