"""The ``tvlqr`` and ``lqg`` kinds: their loop plans along a reference (two or N robots).

``tvlqr`` is the finite-horizon discrete LQR on the exact sampled-data
discretization of (8) along the reference (:func:`~.schedule.reference_model`,
:func:`~.schedule.tvlqr_gains`), with the held feedforward that carries the
plant from one reference sample to the next (:func:`~.schedule.sampled_feedforward`)
and optional integral action on the mean position error. ``lqg`` feeds it a
time-varying Kalman filter of the measurement model along the same
discretization (:func:`lti_microbots.estimation.kalman.kalman_gains`, one
process-noise rule), on the control grid or, with a ``[sensing]`` schedule,
on the measurement grid.

Terminal weight: the last period's DARE solution for two robots; for N > 2
the state weight ``Q`` itself. The gap directions of a row of N > 2 robots are
barely controllable, their DARE solution is huge and its gains blow the error
up in the last periods (measured on the three-robot example: 60-80 um final
error with the DARE terminal against 5-17 um with ``Q``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .plan import DOCS, KalmanPlan, LoopPlan
from .schedule import common_mode, reference_model, sampled_feedforward, tvlqr_gains

__all__ = ["held_reference_input", "tvlqr_plan", "plan_tvlqr", "plan_lqg"]


def held_reference_input(reference, t) -> np.ndarray:
    """u_r on the grid; for a piecewise-constant reference, the value held over each period.

    A maneuver's input is constant on its pieces, whose nodes are whole
    numbers of periods; ``k Ts`` may round just below a node, so the value of
    period k is read at its middle.

    Parameters
    ----------
    reference : object
        The reference (``input(t)``; ``t_nodes`` when piecewise constant).
    t : array_like (T,)
        The sample grid [s].

    Returns
    -------
    numpy.ndarray (T,)
        u_r(t_k) [T/m] (the last sample repeats the last period's value).
    """
    t = np.asarray(t, float)
    if not hasattr(reference, "t_nodes") or t.size < 2:
        return np.asarray(reference.input(t), float)
    ts = t[1] - t[0]
    u = np.asarray(reference.input(t[:-1] + 0.5 * ts), float)
    return np.append(u, u[-1])


def tvlqr_plan(reference, t, *, sample_time: float, u_max: float | None,
               position_scale: float, velocity_scale: float, input_scale: float,
               integral_scale: float | None = None, kind: str = "tvlqr", sampled=None,
               gains: tuple = ()) -> LoopPlan:
    """The TV-LQR gain schedule and held feedforward along ``reference`` on the grid ``t``.

    Parameters
    ----------
    reference : object
        The reference (two robots or an N-robot maneuver).
    t : array_like (T,)
        The sample grid [s].
    sample_time : float
        Ts [s].
    u_max : float or None
        Actuator limit [T/m].
    position_scale, velocity_scale, input_scale : float
        Weight scales [m], [m/s], [T/m] (:func:`~.schedule.lqr_weights`).
    integral_scale : float, optional
        Scale of the integral state [m s]; None: no integral action.
    kind : str, optional
        The kind the plan is for (default ``"tvlqr"``).
    sampled : lti_microbots.ltv.lqr.SampledLTV, optional
        The discretization along the reference (default :func:`~.schedule.reference_model`).
    gains : tuple, optional
        Backstepping gains to carry along (for reports).

    Returns
    -------
    LoopPlan
        Gains, feedforward and integral action on the grid (no estimator, no sensing).
    """
    t = np.asarray(t, float)
    if sampled is None:
        sampled = reference_model(reference, t)
    n = sampled.Phi.shape[1] // 2
    K, K_int = tvlqr_gains(sampled, position_scale=position_scale,
                           velocity_scale=velocity_scale, input_scale=input_scale,
                           integral_scale=integral_scale, terminal="dare" if n == 2 else "Q")
    x_ref, u_ref = reference.state(t), held_reference_input(reference, t)
    u_ff = sampled_feedforward(reference.coefficients, x_ref, u_ref, sampled.Gamma,
                               sample_time=sample_time,
                               scales=(position_scale,) * n + (velocity_scale,) * n)
    return LoopPlan(reference, t, x_ref, u_ref, K, sample_time, u_max, tuple(gains), kind,
                    K_int, None if K_int is None else common_mode(n), u_ff=u_ff, model=sampled)


def _schedule_plan(request, sampled, kind: str) -> LoopPlan:
    """:func:`tvlqr_plan` with the scenario's ``[controller]`` weights and ``[sensing]``."""
    from ..estimation.sensing import resolve_schedule

    ctl = request.scenario.controller
    plan = tvlqr_plan(request.reference, request.t, sample_time=request.sample_time,
                      u_max=ctl.u_max, position_scale=ctl.position_scale,
                      velocity_scale=ctl.velocity_scale, input_scale=ctl.input_weight_scale,
                      integral_scale=ctl.integral_weight_scale, kind=kind, sampled=sampled,
                      gains=tuple(ctl.gains or ()))
    return replace(plan, sensing=resolve_schedule(request.scenario,
                                                  sample_time=request.sample_time,
                                                  measure="full"))


@DOCS
def plan_tvlqr(request) -> LoopPlan:
    """The ``tvlqr`` plan (the kind's plan builder).

    :func:`tvlqr_plan` with the ``[controller]`` weights (``position_scale``,
    ``velocity_scale``, ``u_max``) and the optional integral action.

    Parameters
    ----------
    %(request)s

    Returns
    -------
    LoopPlan
        Gains, feedforward and (optional) integral action on the grid.
    """
    return _schedule_plan(request, reference_model(request.reference, request.t), "tvlqr")


@DOCS
def plan_lqg(request) -> LoopPlan:
    """The ``lqg`` plan: the ``tvlqr`` schedule and its Kalman filter's schedule.

    The filter's measurement model and noise come from ``request.measure`` /
    ``measure_std`` (default ``[observer]``), its process noise from the EKF's
    rule (:func:`lti_microbots.estimation.filter_design.design_filter`).

    Parameters
    ----------
    %(measured_request)s

    Returns
    -------
    LoopPlan
        The schedule with a :class:`~lti_microbots.controllers.plan.KalmanPlan`.
    """
    from ..estimation.filter_design import design_filter
    from ..estimation.kalman import filter_warnings, kalman_gains
    from ..estimation.sensing import resolve_schedule

    scenario, t, ts = request.scenario, request.t, request.sample_time
    sampled = reference_model(request.reference, t, accel=True)
    plan = _schedule_plan(request, sampled, "lqg")
    design = design_filter(scenario, plan, measure=request.measure,
                           measure_std=request.measure_std)
    m = design.measurement
    x_prior, _ = design.prior(plan.x_ref[0])
    schedule = resolve_schedule(scenario, sample_time=ts, measure=m.name)
    t_filter = t
    if schedule is None:
        ks = kalman_gains(sampled, m.H, m.R, accel_std=design.accel_std,
                          initial_std=design.initial_std)
        L = ks.L
    else:  # gains on the measurement grid (estimation.sensing)
        from ..estimation.sensing import centroid_jacobian, measurement_grid_gains

        Hm = m.H
        if schedule.artifact is not None:
            d1, d2 = schedule.artifact
            Hm = centroid_jacobian(plan.x_ref[:: schedule.stride], d1=d1, d2=d2)
            Hm = Hm[: (t.size - 1) // schedule.stride + 1]
        L, ks, t_filter = measurement_grid_gains(
            sampled, Hm, m.R, accel_std=design.accel_std, initial_std=design.initial_std,
            stride=schedule.stride)
    kalman = KalmanPlan(
        sampled.Phi, sampled.Gamma[:, :, 0], L, m.H, m.R, tuple(m.std), m.name, x_prior[:4],
        ks.P_post, request.reference.coefficients,
        design.describe().replace("EKF", "Kalman filter (lqg)"),
        tuple(filter_warnings(ks, t_filter, initial_std=design.initial_std)))
    return replace(plan, sensing=schedule, estimator=kalman)
