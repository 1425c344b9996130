"""The extended Kalman filter of the two-robot plant, one run (filterpy) or a batch.

The EKF (:class:`TwoRobotEKF`, on :class:`filterpy.kalman.ExtendedKalmanFilter`)
runs at the controller period Ts:

* prediction of the mean through the nonlinear plant (6) with the held input,
  by the engine's integrator (:class:`~lti_microbots.model.stepping.ETDStepper`,
  same substeps, nominal coefficients);
* covariance ``P = F P F^T + Q`` with ``F = expm(A(x_hat) Ts)``, the exact
  discrete transition of the linearization at the posterior estimate
  (:func:`linearized_transition`), ``Q`` from the rule of
  :mod:`lti_microbots.estimation.filter_design` (:func:`process_noise`);
* measurement update by filterpy's ``update(z, HJacobian, Hx, R=R)``
  (Joseph form). filterpy's ``predict_update`` is never used.

Optionally the state is augmented with the blood velocity ``vf`` (a random
walk), which enters (6) as ``a_i vf``. :class:`BatchEKF` is the same filter
vectorised over R runs (Monte Carlo); :func:`nees` and :func:`chi2_bounds`
check its consistency.
"""

from __future__ import annotations

import numpy as np

from ..base.errors import ComputationError
from ..model.parameters import Coefficients
from ..model.plant import jacobian_state
from ..model.stepping import ETDStepper
from ..numerics.expm import quarter_norm_squarings
from .filter_design import FilterDesign

__all__ = ["expm_small", "linearized_transition", "process_noise", "TwoRobotEKF",
           "quadratic_form", "nees", "BatchEKF", "chi2_bounds"]


def expm_small(M, *, per_matrix: bool = False) -> np.ndarray:
    """Matrix exponential of small matrices, batched over leading axes.

    Scaling and squaring with a degree-12 Taylor polynomial at 1-norm
    <= 1/4 (truncation below 3e-18 relative): rounding-level agreement with
    :func:`scipy.linalg.expm` (tested), and far cheaper for the 4x4 to 7x7
    matrices of the filter, one or a batch per sample.

    Parameters
    ----------
    M : array_like (..., n, n)
        The matrices (dimensionless: ``A Ts``).
    per_matrix : bool, optional
        Scale each matrix by its own 1-norm (default: one scaling, from the
        largest norm of the batch). Then every matrix's exponential is the one
        it gets alone, bit for bit, whatever the other matrices of the batch
        (the independent runs of :class:`BatchEKF`).

    Returns
    -------
    numpy.ndarray (..., n, n)
        ``expm(M)``.

    Raises
    ------
    ComputationError
        A matrix with non-finite entries.
    """
    M = np.asarray(M, float)
    if per_matrix and M.ndim > 2:
        if not M.size:
            return M.copy()
        norms = np.max(np.sum(np.abs(M), axis=-2), axis=-1)
        if not np.all(np.isfinite(norms)):
            raise ComputationError("matrix exponential of a non-finite matrix (1-norm "
                                   f"{float(norms[~np.isfinite(norms)].flat[0])})")
        with np.errstate(divide="ignore"):
            s = np.where(norms > 0.25, np.ceil(np.log2(np.where(norms > 0.25, norms, 1.0)
                                                       / 0.25)), 0.0).astype(int)
        E = _taylor(M / np.ldexp(1.0, s)[..., None, None])
        for j in range(int(s.max())):
            more = (s > j)[..., None, None]
            E = np.where(more, E @ E, E)
        return E
    s = quarter_norm_squarings(M)
    E = _taylor(M / 2.0**s)
    for _ in range(s):
        E = E @ E
    return E


def _taylor(X) -> np.ndarray:
    """Degree-12 Taylor polynomial of ``expm(X)`` (Horner), batched."""
    eye = np.eye(X.shape[-1])
    E = eye + X / 12.0
    for j in range(11, 0, -1):
        E = eye + (X @ E) / j
    return E


def linearized_transition(coefficients: Coefficients, x, sample_time: float,
                          estimate_vf: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``F = expm(A(x) Ts)`` and ``Gamma = int_0^Ts expm(A s) ds G`` at the states ``x``.

    ``A`` is the Jacobian of (6) at ``x`` (augmented with the ``vf`` column
    ``[0, 0, a1, a2]`` and a zero row when ``estimate_vf``); ``G`` maps the two
    unmodelled accelerations onto the velocities. Both come from one
    exponential of ``[[A, G], [0, 0]] Ts``.

    Parameters
    ----------
    coefficients : Coefficients
        The plant model.
    x : array_like (..., n)
        States ``[p1, p2, v1, v2(, vf)]`` [m, m, m/s, m/s(, m/s)].
    sample_time : float
        Ts [s].
    estimate_vf : bool, optional
        The state carries vf (n = 5).

    Returns
    -------
    F : numpy.ndarray (..., n, n)
        Transition over one period.
    Gamma : numpy.ndarray (..., n, 2)
        Response to a held unit acceleration of each robot [s, s^2 entries].
    """
    n = 5 if estimate_vf else 4
    E = expm_small(_transition_generator(coefficients, x, estimate_vf) * sample_time)
    return E[..., :n, :n], E[..., :n, n:]


def _transition_generator(coefficients: Coefficients, x, estimate_vf: bool) -> np.ndarray:
    """``[[A(x), G], [0, 0]]`` (..., n + 2, n + 2) of :func:`linearized_transition` [SI]."""
    x = np.asarray(x, float)
    n = 5 if estimate_vf else 4
    M = np.zeros(x.shape[:-1] + (n + 2, n + 2))
    M[..., :4, :4] = jacobian_state(x[..., :4], coefficients)
    if estimate_vf:
        M[..., 2, 4] = coefficients.a[0]
        M[..., 3, 4] = coefficients.a[1]
    M[..., 2, n] = 1.0
    M[..., 3, n + 1] = 1.0
    return M


def process_noise(gamma, design: FilterDesign) -> np.ndarray:
    """``Q = Gamma diag(sigma_a^2) Gamma^T`` (+ ``vf_walk^2 Ts`` on vf), batched.

    Parameters
    ----------
    gamma : array_like (..., n, 2)
        ``Gamma`` of :func:`linearized_transition`.
    design : FilterDesign
        Gives ``accel_std`` [m/s^2] and, with vf, ``vf_walk`` and Ts.

    Returns
    -------
    numpy.ndarray (..., n, n)
        Process noise covariance of one period (SI).
    """
    var = np.square(np.asarray(design.accel_std, float))
    Q = (gamma * var) @ np.swapaxes(gamma, -1, -2)
    if design.estimate_vf:
        Q[..., 4, 4] += design.vf_walk**2 * design.sample_time
    return Q


class TwoRobotEKF:
    """Discrete-time EKF of the two-robot plant on filterpy's ``ExtendedKalmanFilter``.

    Implements the estimator interface of :func:`lti_microbots.engine.simulation.simulate`:
    ``update(k, t, y)`` returns the posterior estimate of ``[p1, p2, v1, v2]``,
    ``predict(k, u)`` propagates it over one period with the held input ``u``.

    Parameters
    ----------
    coefficients : Coefficients
        The nominal plant (the model the filter believes).
    design : FilterDesign
        Measurement model, Ts, noise rule, prior stds.
    x0 : array_like (n,), optional
        Prior mean at t = 0 [SI]; default zeros (give ``x0 = x_r(0)`` in a loop).
    P0 : array_like (n, n), optional
        Prior covariance at t = 0; default that of ``design.prior``.
    record : bool
        Keep the history (posterior means, covariances, innovations) for
        :meth:`history`.

    Attributes
    ----------
    kf : filterpy.kalman.ExtendedKalmanFilter
        The filter itself (``kf.x``, ``kf.P``, ``kf.y``, ``kf.S``, ``kf.K``).
    """

    def __init__(self, coefficients: Coefficients, design: FilterDesign, x0=None, P0=None, *,
                 record: bool = True):
        from filterpy.kalman import ExtendedKalmanFilter

        self.coefficients = coefficients
        self.design = design
        n, p = design.n, design.measurement.p
        mx, mP = design.prior(np.zeros(4))
        self.kf = ExtendedKalmanFilter(dim_x=n, dim_z=p)
        self.kf.x = np.array(mx if x0 is None else x0, float).reshape(n)
        self.kf.P = np.array(mP if P0 is None else P0, float).reshape(n, n)
        self.kf.R = design.measurement.R
        self.kf.Q = np.zeros((n, n))
        self._H = design.measurement.matrix(n)
        self._stepper = ETDStepper(coefficients, design.sample_time / design.substeps)
        self.record = record
        self._log = {"k": [], "t": [], "x": [], "P": [], "y": [], "S": []}

    # filterpy callbacks
    def _hjac(self, x):
        return self._H

    def _hx(self, x):
        return self._H @ x

    @property
    def x(self) -> np.ndarray:
        """Current mean (posterior after update, prior after predict)."""
        return self.kf.x

    @property
    def P(self) -> np.ndarray:
        """Current covariance."""
        return self.kf.P

    def update(self, k: int, t: float, y) -> np.ndarray:
        """Measurement update with ``y`` at sample ``k``.

        Parameters
        ----------
        k : int
            Sample index.
        t : float
            Sample time [s] (for the history and the error message).
        y : array_like (p,)
            Measurement [m or m/s].

        Returns
        -------
        numpy.ndarray (4,)
            Posterior estimate of ``[p1, p2, v1, v2]``.

        Raises
        ------
        ComputationError
            The estimate is not finite or has the robots crossed.
        """
        y = np.asarray(y, float).reshape(self.design.measurement.p)
        self.kf.update(y, self._hjac, self._hx, R=self.kf.R)
        x = self.kf.x
        if not (np.all(np.isfinite(x)) and x[0] - x[1] > 0):
            raise ComputationError(f"the EKF diverged at t = {t:.6g} s (estimate {x.tolist()})")
        if self.record:
            log = self._log
            log["k"].append(k)
            log["t"].append(float(t))
            log["x"].append(x.copy())
            log["P"].append(self.kf.P.copy())
            log["y"].append(np.array(self.kf.y, float).reshape(-1))
            log["S"].append(np.array(self.kf.S, float))
        return x[:4].copy()

    def predict(self, k: int, u: float) -> None:
        """Propagate over one period with the held input.

        Parameters
        ----------
        k : int
            Sample index (unused: the model is time invariant).
        u : float
            Held input [T/m].
        """
        kf, d = self.kf, self.design
        x = kf.x
        F, gamma = linearized_transition(self.coefficients, x, d.sample_time, d.estimate_vf)
        Q = process_noise(gamma, d)
        vf = float(x[4]) if d.estimate_vf else 0.0
        xs = x[None, :4]
        ua = np.array([float(u)])
        for _ in range(d.substeps):
            xs = self._stepper.step(xs, ua, vf)
        new = x.copy()
        new[:4] = xs[0]
        P = F @ kf.P @ F.T + Q
        kf.F, kf.Q = F, Q
        kf.x = new
        kf.P = 0.5 * (P + P.T)
        kf.x_prior, kf.P_prior = kf.x.copy(), kf.P.copy()

    def history(self) -> dict:
        """Recorded posteriors: ``k, t`` (M,), ``x`` (M, n), ``P`` (M, n, n), ``nis`` (M,)."""
        log = self._log
        out = {key: np.array(v) for key, v in log.items()}
        if out["y"].size:
            out["nis"] = np.einsum("ki,kij,kj->k", out["y"], np.linalg.inv(out["S"]), out["y"])
        else:
            out["nis"] = np.zeros(0)
        out["sd"] = (np.sqrt(np.maximum(np.einsum("kii->ki", out["P"]), 0.0))
                     if out["P"].size else np.zeros((0, self.design.n)))
        return out


def quadratic_form(P, e) -> np.ndarray:
    """``e^T P^-1 e`` batched over leading axes; NaN where P is singular or not finite.

    Parameters
    ----------
    P : array_like (..., n, n)
        Covariances.
    e : array_like (..., n)
        Vectors (same units as ``sqrt(P)``).

    Returns
    -------
    numpy.ndarray (...)
        The quadratic forms (dimensionless).
    """
    P, e = np.asarray(P, float), np.asarray(e, float)
    try:
        return np.einsum("...i,...i->...", e, np.linalg.solve(P, e[..., None])[..., 0])
    except np.linalg.LinAlgError:
        if P.ndim == 2:
            return np.array(np.nan)
        flat_P, flat_e = P.reshape((-1,) + P.shape[-2:]), e.reshape((-1, e.shape[-1]))
        return np.array([quadratic_form(a, b) for a, b in zip(flat_P, flat_e, strict=True)]
                        ).reshape(e.shape[:-1])


def nees(x_true, x_hat, P) -> np.ndarray:
    """Normalized estimation error squared ``e^T P^-1 e`` (batched over leading axes).

    Parameters
    ----------
    x_true : array_like (..., n)
        True states [SI].
    x_hat : array_like (..., n)
        Estimates [SI].
    P : array_like (..., n, n)
        Their covariances [SI].

    Returns
    -------
    numpy.ndarray (...)
        NEES (chi-square with n degrees of freedom for a consistent filter).
    """
    return quadratic_form(P, np.asarray(x_true, float) - np.asarray(x_hat, float))


class BatchEKF:
    """:class:`TwoRobotEKF` for R independent runs at once (same equations, numpy batched).

    Implements the kernel's estimator protocol (:mod:`lti_microbots.engine.kernel`):
    ``update(k, y)`` with ``y`` (R, p) returns the posterior means (R, n);
    ``predict(k, u)`` with ``u`` (R,). The update is filterpy's (Joseph form)
    written for a batch; tests check it against :class:`TwoRobotEKF` run by
    run.

    Parameters
    ----------
    coefficients : Coefficients
        The filter's plant model.
    design : FilterDesign
        Measurement model, Ts, noise rule.
    x0 : array_like (R, n) or (n,)
        Prior means at t = 0 [SI] (one row broadcast to every run).
    P0 : array_like (n, n) or (R, n, n)
        Prior covariance at t = 0.
    """

    def __init__(self, coefficients: Coefficients, design: FilterDesign, x0, P0):
        self.coefficients = coefficients
        self.design = design
        self.x0 = np.array(np.atleast_2d(x0), float)
        self.P0 = np.asarray(P0, float)
        self.H = design.measurement.matrix(design.n)
        self.Rm = design.measurement.R
        self._stepper = ETDStepper(coefficients, design.sample_time / design.substeps)
        self.innovation = None
        self.S = None
        self.start(self.x0.shape[0])

    def start(self, runs: int) -> None:
        """Every run from its prior (x0 broadcast to ``runs`` rows, P0).

        Parameters
        ----------
        runs : int
            Number of runs R.
        """
        n = self.design.n
        self.x = np.broadcast_to(self.x0, (runs, n)).copy()
        self.P = np.broadcast_to(self.P0, (runs, n, n)).copy()
        self._prior = (self.x.copy(), self.P.copy())

    def reset(self, mask) -> None:
        """Put the runs in ``mask`` back on their prior (finite values for stopped runs).

        Parameters
        ----------
        mask : array_like of bool (R,)
            Runs to reset.
        """
        self.x[mask], self.P[mask] = self._prior[0][mask], self._prior[1][mask]

    def update(self, k, y=None) -> np.ndarray:
        """Joseph-form update of all runs with measurements ``y`` at sample ``k``.

        Parameters
        ----------
        k : int or array_like
            Sample index; the one-argument form ``update(y)`` is accepted too.
        y : array_like (R, p), optional
            Measurements [m or m/s].

        Returns
        -------
        numpy.ndarray (R, n)
            Posterior means (NaN rows for runs whose prediction blew up).
        """
        if y is None:
            y = k
        H = self.H
        bad = ~(np.all(np.isfinite(self.x), axis=1) & np.all(np.isfinite(self.P), axis=(1, 2)))
        if bad.any():  # a prediction blew up: keep the batch's algebra finite
            self.reset(bad)
        with np.errstate(all="ignore"):
            P = self.P
            PHT = P @ H.T
            S = H @ PHT + self.Rm
            K = PHT @ np.linalg.inv(S)
            innov = y - self.x @ H.T
            self.x = self.x + np.einsum("rij,rj->ri", K, innov)
            I_KH = np.eye(self.design.n) - K @ H
            self.P = (I_KH @ P @ np.swapaxes(I_KH, -1, -2)
                      + K @ self.Rm @ np.swapaxes(K, -1, -2))
        self.innovation, self.S = innov, S
        if bad.any():
            self.x[bad] = np.nan  # the kernel stops these runs
        return self.x

    def predict(self, k, u=None) -> None:
        """Propagate all runs over one period with held inputs ``u``.

        Each run is propagated independently of the others (bit for bit the
        same as alone: :func:`expm_small` with ``per_matrix``). A run whose
        mean, covariance or linearization is not finite (a filter that
        diverged, or a Jacobian that overflows at a vanishing estimated gap)
        gets a NaN mean and covariance instead of stopping the batch; the
        next :meth:`update` returns NaN for it, so the kernel stops that run
        and keeps its data.

        Parameters
        ----------
        k : int or array_like
            Sample index; the one-argument form ``predict(u)`` is accepted too.
        u : array_like (R,), optional
            Held inputs [T/m].
        """
        if u is None:
            u = k
        d, n = self.design, self.design.n
        with np.errstate(all="ignore"):
            M = _transition_generator(self.coefficients, self.x, d.estimate_vf) * d.sample_time
            ok = (np.all(np.isfinite(M), axis=(1, 2)) & np.all(np.isfinite(self.x), axis=1)
                  & np.all(np.isfinite(self.P), axis=(1, 2)))
            if ok.all():
                E = expm_small(M, per_matrix=True)
            else:  # runs whose filter left the finite numbers: NaN, the others go on
                E = np.full_like(M, np.nan)
                if ok.any():
                    E[ok] = expm_small(M[ok], per_matrix=True)
            F, gamma = E[:, :n, :n], E[:, :n, n:]
            Q = process_noise(gamma, d)
            vf = self.x[:, 4] if d.estimate_vf else 0.0
            xs = self.x[:, :4]
            for _ in range(d.substeps):
                xs = self._stepper.step(xs, u, vf)
            new = self.x.copy()
            new[:, :4] = xs
            P = F @ self.P @ np.swapaxes(F, -1, -2) + Q
            new[~ok] = np.nan
            self.x = new
            self.P = 0.5 * (P + np.swapaxes(P, -1, -2))


def chi2_bounds(dof: int, runs: int, level: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds of the average of ``runs`` independent chi-square(dof) variables.

    Parameters
    ----------
    dof : int
        Degrees of freedom of each variable (n for NEES, p for NIS).
    runs : int
        Number of variables averaged (runs, or samples of one run).
    level : float, optional
        Probability inside the bounds (default 0.95).

    Returns
    -------
    tuple of 2 floats
        Lower and upper bound of the average.
    """
    from scipy.stats import chi2

    a = (1 - level) / 2
    return (float(chi2.ppf(a, dof * runs) / runs), float(chi2.ppf(1 - a, dof * runs) / runs))
