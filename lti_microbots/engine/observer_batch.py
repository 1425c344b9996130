"""Many sampled-data closed loops with EKF feedback at once (the Monte Carlo runner).

:func:`run_batch` runs R loops through the engine's kernel
(:func:`lti_microbots.engine.kernel.run_loop`) with the vectorised filter
(:class:`~lti_microbots.estimation.ekf.BatchEKF`), recording estimates, their std and
the NEES/NIS consistency figures (:class:`BatchResult`); optionally with the
acceleration noise of the Q model applied to the true plant.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..estimation.ekf import BatchEKF, nees, quadratic_form
from ..estimation.filter_design import FilterDesign
from ..model.parameters import Coefficients
from ..model.stepping import ETDStepper
from .kernel import run_loop
from .loop_plan import LoopPlan, loop_controller

__all__ = ["BatchResult", "run_batch"]


@dataclass(frozen=True, eq=False)
class BatchResult:
    """R closed-loop runs on one grid (NaN after a run stopped).

    Attributes
    ----------
    t : numpy.ndarray (N,)
        Sample times [s].
    x : numpy.ndarray (R, N, 4)
        True states [m, m, m/s, m/s].
    x_ref : numpy.ndarray (N, 4)
        Reference state at the samples.
    x_hat : numpy.ndarray (R, N, n) or None
        Posterior estimates (None for full-state feedback).
    sd : numpy.ndarray (R, N, n) or None
        Posterior std (sqrt diag P) [SI].
    nees : numpy.ndarray (R, N) or None
        Normalized estimation error squared per sample.
    nis : numpy.ndarray (R, N) or None
        Normalized innovation squared per sample.
    u : numpy.ndarray (R, N)
        Applied input [T/m].
    saturated : numpy.ndarray of bool (R, N)
        Whether the limit was active.
    alive_until : numpy.ndarray of int (R,)
        Samples each run reached.
    status : list of str
        "completed", "contact at t = ... s" or "estimator diverged at t = ... s".
    vf : float
        Blood velocity of the true plant [m/s].
    extra : dict
        Further JSON-safe figures a caller attaches.
    """

    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    x_hat: np.ndarray | None
    sd: np.ndarray | None
    nees: np.ndarray | None
    nis: np.ndarray | None
    u: np.ndarray
    saturated: np.ndarray
    alive_until: np.ndarray
    status: list[str]
    vf: float = 0.0
    extra: dict = field(default_factory=dict)

    @property
    def completed(self) -> np.ndarray:
        """Runs that reached the last sample."""
        return self.alive_until == self.t.size


def run_batch(plan: LoopPlan, coefficients: Coefficients, x0, noise,
              design: FilterDesign | None = None, *,
              accel_noise=None, vf: float = 0.0, substeps: int = 4,
              contact_distance: float = 0.0, x_prior=None, P_prior=None) -> BatchResult:
    """R sampled-data closed loops at once, with EKF feedback or noisy full-state feedback.

    The loop is the engine's (:func:`lti_microbots.engine.kernel.run_loop`,
    observer path): at ``t_k`` the measurement ``y_k = H x_k + noise_k``, the
    filter's posterior ``x_hat`` (or, without ``design``, ``x_k + noise_k``)
    into the control law (23), the limit, the held input, ETDRK4 substeps of
    the true plant, the filter's prediction. A test checks it reproduces the
    engine with :class:`TwoRobotEKF` run by run.

    Parameters
    ----------
    plan : LoopPlan
        Reference, gains and grid of the loop.
    coefficients : Coefficients
        The true plants' coefficients (also the filter's model).
    x0 : array_like (R, 4)
        True initial states.
    noise : array_like (R, N, p)
        Measurement noise (already scaled); p = 4 without ``design``.
    design : FilterDesign, optional
        EKF feedback; None: noisy full-state feedback (the paper's loop).
    accel_noise : array_like (R, N, 2), optional
        Unmodelled accelerations [m/s^2] applied to the true plant, held over
        each period (the Q model made real; default none).
    vf : float
        Blood velocity of the true plant [m/s].
    substeps : int
        ETDRK4 steps per period (plant and filter prediction).
    contact_distance : float
        Gap [m] at or below which a run stops.
    x_prior : array_like (R, n), optional
        Prior means of the filter; default ``design.prior(x_r(0))``.
    P_prior : array_like (n, n), optional
        Prior covariance of the filter; default ``design.prior``'s.

    Returns
    -------
    BatchResult
        The R runs (NaN after a run stopped).
    """
    x = np.array(np.atleast_2d(x0), float)
    R, n_t = x.shape[0], plan.t.size
    stepper = ETDStepper(coefficients, plan.sample_time / substeps)
    controller = loop_controller(plan)
    if design is None:
        out = run_loop(plan.t, stepper, controller, x, noise, u_max=plan.u_max, vf=vf,
                       substeps=substeps, contact_distance=contact_distance, accel=accel_noise)
        return BatchResult(plan.t, out.x, plan.x_ref, None, None, None, None, out.u,
                           out.saturated, out.alive_until, out.status, vf)
    nx = design.n
    mx, mP = design.prior(plan.x_ref[0])
    x_prior = np.broadcast_to(mx, (R, nx)) if x_prior is None else x_prior
    ekf = BatchEKF(coefficients, design, x_prior, mP if P_prior is None else P_prior)
    xh = np.full((R, n_t, nx), np.nan)
    sd = np.full((R, n_t, nx), np.nan)
    ne = np.full((R, n_t), np.nan)
    ni = np.full((R, n_t), np.nan)
    truth_aug = np.zeros((R, nx))
    if design.estimate_vf:
        truth_aug[:, 4] = vf

    def record(k, x_true, post):
        xh[:, k], sd[:, k] = post, np.sqrt(np.einsum("rii->ri", ekf.P))
        truth_aug[:, :4] = x_true
        ne[:, k] = nees(truth_aug, post, ekf.P)
        ni[:, k] = quadratic_form(ekf.S, ekf.innovation)

    out = run_loop(plan.t, stepper, controller, x, noise, estimator=ekf,
                   measurement=design.measurement.H, u_max=plan.u_max, vf=vf,
                   substeps=substeps, contact_distance=contact_distance, accel=accel_noise,
                   on_update=record)
    for r in range(R):
        m = out.alive_until[r]
        for arr in (xh, sd, ne, ni):
            arr[r, m:] = np.nan
    return BatchResult(plan.t, out.x, plan.x_ref, xh, sd, ne, ni, out.u, out.saturated,
                       out.alive_until, out.status, vf)
