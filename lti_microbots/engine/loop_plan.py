"""The closed loop's plan: what depends only on time, on the sample grid, and the
controller and estimator objects built from it.

:class:`LoopPlan` holds the reference, the feedforward and the gain schedule
on the grid ``t_k = k Ts``; :func:`loop_controller` and :func:`loop_estimator`
turn a plan into the kernel's controller and estimator protocol objects
(:mod:`lti_microbots.engine.kernel`). The plan is made by
:func:`lti_microbots.engine.simulation.prepare_loop`; the python-control blocks of
:mod:`lti_microbots.blocks.sampled` and the engine both read it, so it sits below
both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..controllers.schedule import GainScheduleController, KalmanEstimator
from ..model.stepping import ETDStepper
from ..planning.trajectory import Reference

if TYPE_CHECKING:
    from ..estimation.sensing import Schedule

__all__ = ["LoopPlan", "loop_controller", "loop_estimator"]


@dataclass(frozen=True)
class LoopPlan:
    """What the closed loop needs that depends only on time, on the sample grid.

    Attributes
    ----------
    reference : Reference
        The planned reference.
    t : ndarray (N+1,)
        Sample times t_k = k Ts [s].
    x_ref : ndarray (N+1, 4)
        Reference state at the samples.
    u_ref : ndarray (N+1,)
        u_r(t_k) [T/m].
    K : ndarray (N+1, 4)
        Feedback row delta^T T_z at the samples.
    sample_time : float
        Ts [s].
    u_max : float or None
        Actuator limit [T/m].
    gains : tuple
        Backstepping gains k_1..k_4 the plan was made with (empty otherwise).
    kind : str
        The controller: ``"backstepping"``, ``"tvlqr"`` or ``"lqg"``.
    K_int : ndarray (N+1,) or None
        Gain on the integral state (integral action) [T/m per m s].
    int_row : ndarray (4,) or None
        The combination of state errors that is integrated.
    estimator : dict or None
        For ``lqg``: the Kalman schedule on the grid (``Phi``, ``Gamma``, ``L``,
        ``H``, ``x_prior``, ``measure``), arrays only (picklable).
    u_ff : ndarray (N+1,) or None
        The held feedforward [T/m] (tvlqr/lqg: :func:`controllers.sampled_feedforward`;
        None: ``u_ref``).
    sensing : lti_microbots.estimation.sensing.Schedule or None
        Measurement period and delay (``[sensing]``); None: every step, no delay.
    """

    reference: Reference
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
    estimator: dict | None = None
    u_ff: np.ndarray | None = None
    sensing: Schedule | None = None

    @property
    def feedforward(self) -> np.ndarray:
        """The held feedforward input [T/m] on the grid."""
        return self.u_ref if self.u_ff is None else self.u_ff



def loop_controller(plan: LoopPlan) -> GainScheduleController:
    """The controller protocol object of ``plan`` (its gain schedule and integral action).

    Parameters
    ----------
    plan : LoopPlan
        The plan.

    Returns
    -------
    GainScheduleController
        The kernel's controller (output ``u_cmd`` [T/m]).
    """
    return GainScheduleController(plan.feedforward, plan.x_ref, plan.K, K_int=plan.K_int,
                                  int_row=plan.int_row, sample_time=plan.sample_time)



def loop_estimator(plan: LoopPlan, *, substeps: int = 4):
    """The estimator of ``plan`` (the lqg Kalman filter), or None for full-state feedback.

    Parameters
    ----------
    plan : LoopPlan
        The plan (``plan.estimator`` holds the filter's data).
    substeps : int, optional
        ETDRK4 steps per period of the filter's prediction.

    Returns
    -------
    object or None
        The kernel's estimator (:class:`~lti_microbots.controllers.schedule.KalmanEstimator`,
        :class:`~lti_microbots.estimation.sensing.SampledKalmanEstimator` with a
        measurement schedule, :class:`~lti_microbots.controllers.adaptive.AugmentedEKF`
        for the adaptive plan), or None.
    """
    e = plan.estimator
    if e is None:
        return None
    if e.get("kind") == "adaptive":
        from ..controllers.adaptive import AugmentedEKF

        return AugmentedEKF(e["design"])
    stepper = ETDStepper(e["coefficients"], plan.sample_time / substeps)
    if plan.sensing is not None:  # images every stride steps, lag steps late
        from ..estimation.sensing import SampledKalmanEstimator

        return SampledKalmanEstimator(plan.x_ref, plan.feedforward, e["L"], e["H"],
                                      e["x_prior"], plan.sensing, stepper=stepper,
                                      substeps=substeps)
    return KalmanEstimator(plan.x_ref, plan.feedforward, e["Phi"], e["Gamma"], e["L"], e["H"],
                           e["x_prior"], stepper=stepper, substeps=substeps)
