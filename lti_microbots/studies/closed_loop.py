"""One sampled-data closed-loop run as ``simulate`` makes it: controller, observer, verdicts.

:func:`run_closed_loop` plans the loop of a scenario (reference, gains, and
the lqg filter or the EKF of :mod:`lti_microbots.observer`), simulates it on
the true plant, measures the sampled loop's largest Lyapunov exponent, and
states its verdicts with their criteria: ``converged``
(:data:`lti_microbots.engine.simulation.CONVERGED_RULE`), an unstable sampled loop
(exponent > 0) with what would fix it (:func:`unstable_loop_advice`), and a
reference that cannot be tracked as planned (:func:`infeasible_warnings`).
Nothing here prints or writes files; :mod:`lti_microbots.reports.closed_loop`
renders a :class:`ClosedLoopRun`.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..base.errors import ComputationError, InputError
from ..engine.simulation import (
    CONVERGED_RULE,
    LoopPlan,
    SimulationResult,
    converged,
    final_position_error,
    prepare_loop,
    sampled_loop_exponents,
    simulate,
)
from ..estimation.consistency import observer_summary
from ..estimation.ekf import TwoRobotEKF
from ..estimation.filter_design import FilterDesign, resolve_observer
from ..scenario.load import Scenario

__all__ = [
    "INFEASIBLE_PREFIXES",
    "ClosedLoopRun",
    "infeasible_warnings",
    "unstable_loop_advice",
    "run_closed_loop",
]

#: Planner warnings that make a reference impossible to track as planned (their prefixes).
INFEASIBLE_PREFIXES = ("infeasible under the actuator limit", "contact:",
                       "internal dynamics unstable", "C1 fails", "C2 fails", "C3 fails")


@dataclass(frozen=True, eq=False)
class ClosedLoopRun:
    """A closed-loop run with what it was run with and its verdicts.

    Attributes
    ----------
    scenario : Scenario
        The scenario as run (command-line overrides applied).
    plan : LoopPlan
        Reference, gains and (lqg) filter of the loop.
    result : SimulationResult
        The run; ``result.extra`` holds the keys of ``simulate --json`` beyond
        the contract (``controller``, ``converged``, ``converged_rule``,
        ``sampled_loop_exponent`` [1/s], ``vf`` [m/s], ``observer``,
        ``measure``, observer figures, ``warnings``, ``units``).
    design : FilterDesign or None
        The EKF design (None: no EKF).
    ekf : TwoRobotEKF or None
        The EKF after the run (None: no EKF).
    exponent : float
        Largest Lyapunov exponent of the loop linearized along the reference
        and sampled at Ts [1/s] (> 0: unstable).
    converged : bool
        The verdict of :data:`lti_microbots.engine.simulation.CONVERGED_RULE`.
    warnings : tuple of str
        Everything the user should know, most important first.
    """

    scenario: Scenario
    plan: LoopPlan
    result: SimulationResult
    design: FilterDesign | None
    ekf: TwoRobotEKF | None
    exponent: float
    converged: bool
    warnings: tuple


def infeasible_warnings(warnings) -> list:
    """The planner's warnings that say the reference itself cannot be tracked.

    Parameters
    ----------
    warnings : sequence of str
        The planner's warnings (``reference.warnings``).

    Returns
    -------
    list of str
        Those starting with one of :data:`INFEASIBLE_PREFIXES`, in order.
    """
    return [w for w in warnings if w.startswith(INFEASIBLE_PREFIXES)]


def unstable_loop_advice(scenario: Scenario, plan: LoopPlan, infeasible) -> str:
    """What to do about an unstable sampled loop, from the measured causes.

    A smaller sample time is advised only when the loop measured at Ts / 5
    (backstepping: gains re-derived there) is stable; an infeasible reference
    (the planner's warnings) is named as the cause whatever the period.

    Parameters
    ----------
    scenario : Scenario
        The scenario as run.
    plan : LoopPlan
        The loop found unstable.
    infeasible : sequence of str
        :func:`infeasible_warnings` of its reference.

    Returns
    -------
    str
        The advice, its parts joined by "; ".
    """
    parts = []
    if infeasible:
        parts.append("the reference itself cannot be tracked as planned (" + "; ".join(
            w.split(":")[0] for w in infeasible) + ", see below), which no sample time "
            "fixes: change the gap, the horizon or u_max")
    if plan.kind == "backstepping":
        ts = plan.sample_time / 5
        lam_small = sampled_loop_exponents(
            prepare_loop(scenario, kind=plan.kind, reference=plan.reference,
                         sample_time=ts)).exponents[0]
        parts.append(
            (f"at Ts = {ts:g} s the same loop is stable (exponent {lam_small:.3g} 1/s), so a "
             "smaller --sample-time fixes the instability") if lam_small < 0 else
            (f"at Ts = {ts:g} s it is still unstable (exponent {lam_small:.3g} 1/s): a smaller "
             "--sample-time does not help"))
    else:
        parts.append("the finite-horizon design does not make this reference's loop contract "
                     "at this weighting (try other [controller] scales, or start = 'measured')")
    return "; ".join(parts)


def run_closed_loop(scenario: Scenario, *, controller: str | None = None,
                    vf: float | None = None, observer: str | None = None,
                    measure: str | None = None, measure_std: float | None = None
                    ) -> ClosedLoopRun:
    """Plan, simulate and judge the closed loop of ``scenario`` (what ``simulate`` runs).

    Without an observer (``observer="none"``, or no ``[observer]`` table) the
    controller feeds back the noisy full state (docs/contract.md section 2).
    With ``observer="ekf"`` (or a scenario ``[observer]`` table) it feeds back
    the estimate of :class:`lti_microbots.observer.TwoRobotEKF` from the
    measurement model ``measure`` with noise std ``measure_std``; the lqg and
    adaptive controllers run their own filter on ``measure``.

    Parameters
    ----------
    scenario : Scenario
        The scenario (with any overrides of sample time, noise, seed and
        sensing already applied).
    controller : str, optional
        ``backstepping``, ``tvlqr``, ``lqg`` or ``adaptive`` (default the
        scenario's ``[controller] kind``).
    vf : float, optional
        Constant blood velocity on the true plant [m/s] (default the scenario's).
    observer : str, optional
        ``"none"`` or ``"ekf"`` (default: the EKF when the scenario has an
        ``[observer]`` table).
    measure : str, optional
        Measurement model (``full``, ``positions``, ``single``, ``centroid``).
    measure_std : float, optional
        Measurement noise std of the observer's outputs [m].

    Returns
    -------
    ClosedLoopRun
        The run, its plan, EKF, exponent, verdict and warnings.

    Raises
    ------
    InputError
        An EKF with lqg/adaptive, or with a ``[sensing]`` period or delay; bad
        observer settings.
    ComputationError
        A diverging filter (the message adds the warnings known before).
    """
    kind = controller or scenario.controller.kind
    vf = scenario.simulation.vf if vf is None else vf
    if kind in ("lqg", "adaptive"):
        if observer == "ekf":
            raise InputError("--observer", observer, "lqg has its own Kalman filter: drop "
                             "--observer or choose --controller backstepping/tvlqr")
        if measure is None and "observer" in scenario.extensions:
            measure = scenario.extensions["observer"].get("model")
        plan = prepare_loop(scenario, kind=kind, measure=measure, measure_std=measure_std)
        design = None
    else:
        plan = prepare_loop(scenario, kind=kind)
        design = resolve_observer(scenario, plan, observer=observer, measure=measure,
                                  measure_std=measure_std)
        if design is not None and plan.sensing is not None:
            raise InputError("--observer", "ekf", "runs on every control step without delay: "
                             "with a [sensing] period or delay use --controller lqg (or "
                             "full-state feedback, predicted through the model)")
    warnings, ekf = list(plan.reference.warnings), None
    if plan.estimator is not None:
        warnings += list(plan.estimator.get("warnings", ()))
    if design is None:
        result = simulate(scenario, plan=plan, vf=vf)
        m = plan.estimator["measure"] if plan.estimator is not None else "full"
        result.extra.update({"observer": "kalman" if plan.estimator is not None else "none",
                             "measure": m})
    else:
        from ..estimation.observability import observer_warnings  # Gramians: python-control

        warnings += observer_warnings(plan.reference, design)
        x0, P0 = design.prior(plan.x_ref[0])
        ekf = TwoRobotEKF(scenario.coefficients, design, x0, P0)
        try:
            result = simulate(scenario, plan=plan, estimator=ekf,
                              measurement=design.measurement.H,
                              measurement_std=design.measurement.std, vf=vf)
        except ComputationError as exc:  # a diverging filter: say what was known before
            raise ComputationError("; ".join([str(exc)] + [f"warning: {w}" for w in warnings]),
                                   partial=exc.partial) from None
        result.extra.update({"observer": "ekf", "measure": design.measurement.name,
                             "measure_std": design.measurement.std.tolist(),
                             "estimate_vf": design.estimate_vf,
                             "accel_std": list(design.accel_std)})
        result.extra.update(observer_summary(result, ekf, result.stats_window))

    from ..estimation.sensing import sensing_summary

    result.extra.update(sensing_summary(plan))
    lam = sampled_loop_exponents(plan).exponents[0]
    result.extra["sampled_loop_exponent"] = lam
    infeasible = infeasible_warnings(plan.reference.warnings)
    if lam > 0:
        warnings.insert(0,
            f"the loop linearized along the reference and sampled at Ts = "
            f"{plan.sample_time:g} s is unstable (largest Lyapunov exponent {lam:.3g} 1/s): "
            + unstable_loop_advice(scenario, plan, infeasible))
    elif infeasible and not result.completed:
        warnings.insert(0,
            f"{result.message.split(';')[0]} with the input saturated "
            f"{result.saturation_fraction:.0%} of the samples, while the sampled loop "
            f"linearized along the reference is stable (exponent {lam:.3g} 1/s): the cause is "
            f"the reference ({infeasible[0].split(':')[0]}), not the sample time")
    conv = converged(result)
    result.extra.update({"controller": plan.kind, "converged": conv, "vf": vf,
                         "converged_rule": CONVERGED_RULE})
    if not conv:
        warnings.append(f"did not converge: {CONVERGED_RULE} fails ("
                        + ("the run stopped early" if not result.completed else
                           f"final max |p_i - p_ri| = {final_position_error(result) * 1e3:.4g} mm")
                        + ")")
    result.extra["warnings"] = warnings
    from ..base.json_units import SIMULATE_UNITS, units_for

    result.extra["units"] = units_for(result.summary(), SIMULATE_UNITS)
    return ClosedLoopRun(scenario=scenario, plan=plan, result=result, design=design, ekf=ekf,
                         exponent=float(lam), converged=bool(conv), warnings=tuple(warnings))
