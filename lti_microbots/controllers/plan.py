"""The typed plan of a closed loop: what depends only on time, on the sample grid.

:class:`LoopPlan` holds the reference, the feedforward and the gain schedule
on the grid ``t_k = k Ts`` for two or N robots; its ``estimator`` is a typed
estimator plan (:class:`KalmanPlan` for ``lqg``; the adaptive loop has its
own, :class:`lti_microbots.controllers.adaptive.AdaptivePlan`) that builds the
kernel's estimator object. Every controller kind of the registry
(:mod:`lti_microbots.controllers.registry`) makes one; the engine runs it.
A plan holds arrays only (plus the reference), so it pickles to worker
processes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..base.docstrings import Fragments

__all__ = ["LoopPlan", "KalmanPlan", "frozen_array"]

#: Docstring fragments of the kinds' plan builders and the estimator plans.
DOCS = Fragments(
    request="""
        request : lti_microbots.controllers.registry.PlanRequest
            Scenario, reference, grid and sample time.""",
    measured_request="""
        request : lti_microbots.controllers.registry.PlanRequest
            Scenario, reference, grid, sample time and measurement model.""",
    measurement="""
        R : ndarray (p, p)
            Measurement noise covariance.
        std : tuple of float
            Measurement noise std per output [m or m/s].
        measure : str
            The measurement model's name.""",
)


def frozen_array(value, dtype=float) -> np.ndarray | None:
    """A read-only copy of ``value``, float by default (None stays None).

    Parameters
    ----------
    value : array_like or None
        The data.
    dtype : data-type or None, optional
        Of the copy (default float; None: the one :func:`numpy.array` infers,
        e.g. bool for the saturation flags of a run).

    Returns
    -------
    numpy.ndarray or None
        A copy whose ``flags.writeable`` is False.
    """
    if value is None:
        return None
    out = np.array(value, dtype)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
@DOCS
class KalmanPlan:
    """The ``lqg`` filter's schedule on the grid: a time-varying Kalman filter along the reference.

    Attributes
    ----------
    Phi : ndarray (T-1, n, n)
        Transition matrices of (8) over each control period.
    Gamma : ndarray (T-1, n)
        Input columns of (8) over each period [SI per T/m].
    L : ndarray (T, n, p)
        Kalman gains on the grid (zero between measurements with a schedule).
    H : ndarray (p, n)
        Measurement matrix.
    %(measurement)s
    x_prior : ndarray (n,)
        Prior mean of the state at t = 0.
    P_post : ndarray (T, n, n)
        Posterior covariances on the filter's grid.
    coefficients : object
        The model the filter predicts with (its ETDRK4 steps).
    describe : str
        One line for reports.
    warnings : tuple of str
        Where the filter does not resolve a state.
    """

    Phi: np.ndarray
    Gamma: np.ndarray
    L: np.ndarray
    H: np.ndarray
    R: np.ndarray
    std: tuple
    measure: str
    x_prior: np.ndarray
    P_post: np.ndarray
    coefficients: object
    describe: str = ""
    warnings: tuple = ()

    def build(self, plan: LoopPlan, *, substeps: int = 4):
        """The kernel's estimator (:class:`~lti_microbots.estimation.kalman.KalmanEstimator`,
        or :class:`~lti_microbots.estimation.sensing.SampledKalmanEstimator` with a
        measurement schedule)."""
        from ..estimation.kalman import KalmanEstimator
        from ..model.stepping import ETDStepper

        stepper = ETDStepper(self.coefficients, plan.sample_time / substeps)
        if plan.sensing is not None:  # images every stride steps, lag steps late
            from ..estimation.sensing import SampledKalmanEstimator

            return SampledKalmanEstimator(plan.x_ref, plan.feedforward, self.L, self.H,
                                          self.x_prior, plan.sensing, stepper=stepper,
                                          substeps=substeps)
        return KalmanEstimator(plan.x_ref, plan.feedforward, self.Phi, self.Gamma, self.L,
                               self.H, self.x_prior, stepper=stepper, substeps=substeps)


@dataclass(frozen=True)
class LoopPlan:
    """What the closed loop needs that depends only on time, on the sample grid.

    Attributes
    ----------
    reference : object
        The planned reference (a Lemma 1 :class:`~lti_microbots.planning.trajectory.Reference`,
        a joined reference, or an N-robot maneuver): ``state(t)``, ``input(t)``,
        ``coefficients``.
    t : ndarray (T,)
        Sample times t_k = k Ts [s].
    x_ref : ndarray (T, 2N)
        Reference state at the samples [m, m/s].
    u_ref : ndarray (T,)
        u_r(t_k) [T/m].
    K : ndarray (T, 2N)
        Feedback row at the samples [T/m per SI state] (``u = u_ff + K (x - x_r)``).
    sample_time : float
        Ts [s].
    u_max : float or None
        Actuator limit [T/m].
    gains : tuple
        Backstepping gains k_1..k_4 the plan was made with (empty otherwise).
    kind : str
        The registered controller kind that made the plan.
    K_int : ndarray (T,) or None
        Gain on the integral state (integral action) [T/m per m s].
    int_row : ndarray (2N,) or None
        The combination of state errors that is integrated.
    estimator : KalmanPlan or None
        The estimator plan (it builds the kernel's estimator); None: full-state feedback.
    u_ff : ndarray (T,) or None
        The held feedforward [T/m] (None: ``u_ref``).
    sensing : lti_microbots.estimation.sensing.Schedule or None
        Measurement period and delay (``[sensing]``); None: every step, no delay.
    model : lti_microbots.ltv.lqr.SampledLTV or None
        The exact sampled-data discretization of (8) the plan was designed on
        (tvlqr, lqg); None when the design did not use one (backstepping).
    law : object or None
        Kind-specific data of a controller beyond the gain schedule (typed by its kind).
    notes : tuple of str
        Warnings of the planning (carried into the run's summary).
    """

    reference: object
    t: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray
    K: np.ndarray
    sample_time: float
    u_max: float | None
    gains: tuple = ()
    kind: str = "backstepping"
    K_int: np.ndarray | None = None
    int_row: np.ndarray | None = None
    estimator: object | None = None
    u_ff: np.ndarray | None = None
    sensing: object | None = None
    model: object | None = None
    law: object | None = None
    notes: tuple = field(default=())

    def __post_init__(self):
        for name in ("t", "x_ref", "u_ref", "K", "K_int", "int_row", "u_ff"):
            object.__setattr__(self, name, frozen_array(getattr(self, name)))

    @property
    def feedforward(self) -> np.ndarray:
        """The held feedforward input [T/m] on the grid."""
        return self.u_ref if self.u_ff is None else self.u_ff

    @property
    def n_robots(self) -> int:
        """Number of robots N."""
        return self.x_ref.shape[1] // 2

    @property
    def measurement(self):
        """``(H, std)`` of what the estimator sees, or None for full-state feedback."""
        if self.estimator is None:
            return None
        return self.estimator.H, tuple(self.estimator.std)
