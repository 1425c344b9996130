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

from dataclasses import dataclass, replace

from ..base.errors import ComputationError, InputError
from ..controllers.plan import KalmanPlan
from ..controllers.registry import get_kind
from ..engine.loop_stability import estimator_loop_exponents
from ..engine.simulation import (
    CONVERGED_RULE,
    LoopPlan,
    SimulationResult,
    final_position_error,
    prepare_loop,
    sampled_loop_exponents,
    simulate,
)
from ..engine.verdicts import CONVERGED, DIVERGED_RULE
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
        Largest Lyapunov exponent of the loop that ran (controller and
        estimator: the lqg Kalman filter, the EKF with its gains as run),
        linearized along the reference and sampled at Ts [1/s] (> 0: unstable).
    converged : bool
        The verdict of :data:`lti_microbots.engine.simulation.CONVERGED_RULE`.
    warnings : tuple of str
        Everything the user should know, most important first.
    verdict : str
        ``converged``, ``not converged``, ``diverged``, ``estimator diverged``
        or ``contact`` (:mod:`lti_microbots.engine.verdicts`).
    exponent_of : str
        What loop ``exponent`` is the exponent of.
    full_state_exponent : float
        The same controller's loop on the full state [1/s].
    """

    scenario: Scenario
    plan: LoopPlan
    result: SimulationResult
    design: FilterDesign | None
    ekf: TwoRobotEKF | None
    exponent: float
    converged: bool
    warnings: tuple
    verdict: str = "not converged"
    exponent_of: str = ""
    full_state_exponent: float = float("nan")


class _StoppingEKF:
    """A :class:`TwoRobotEKF` whose divergence stops the run instead of raising.

    Its ``update`` returns a NaN estimate when the filter raises (non-finite or
    crossed estimate); the kernel then stops the run with "estimator
    diverged at t = ..." and keeps the samples up to there.
    """

    def __init__(self, ekf, progress=None):
        self.ekf, self.error, self.progress = ekf, None, progress

    def update(self, k, t, y):
        if self.progress is not None and k % 100 == 0:
            self.progress(100)
        if self.error is None:
            try:
                return self.ekf.update(k, t, y)
            except ComputationError as exc:
                self.error = str(exc)
        import numpy as np

        return np.full(4, np.nan)

    def predict(self, k, u):
        if self.error is None:
            self.ekf.predict(k, u)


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
    (the controller planned again there) is stable; an infeasible reference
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
    ts = plan.sample_time / 5  # the same kind, planned again at a fifth of the period
    try:
        small = prepare_loop(scenario, kind=plan.kind, reference=plan.reference, sample_time=ts)
    except InputError as exc:  # Ts / 5 past the work limit of samples: not measured
        if exc.key != "simulation.sample_time":
            raise
        parts.append(f"at Ts = {ts:g} s the loop was not measured ({exc.rule})")
        return "; ".join(parts)
    lam_small = sampled_loop_exponents(small).exponents[0]
    parts.append(
        (f"at Ts = {ts:g} s the same loop is stable (exponent {lam_small:.3g} 1/s), so a "
         "smaller --sample-time fixes the instability") if lam_small < 0 else
        (f"at Ts = {ts:g} s it is still unstable (exponent {lam_small:.3g} 1/s): a smaller "
         "--sample-time does not help (try other [controller] settings, or start = "
         "'measured')"))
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
    if get_kind(kind).measures:  # the kind runs its own filter on the measurement model
        if observer == "ekf":
            raise InputError("observer", observer, f"the {kind} controller has its own filter: "
                             "drop the EKF or choose a full-state controller")
        if measure is None and "observer" in scenario.extensions:
            measure = scenario.extensions["observer"].get("model")
        plan = prepare_loop(scenario, kind=kind, measure=measure, measure_std=measure_std)
        design = None
    else:
        plan = prepare_loop(scenario, kind=kind)
        design = resolve_observer(scenario, plan, observer=observer, measure=measure,
                                  measure_std=measure_std)
        if design is not None and plan.sensing is not None:
            raise InputError("observer", "ekf", "runs on every control step without delay: "
                             "with a [sensing] period or delay use --controller lqg (or "
                             "full-state feedback, predicted through the model)")
    warnings, ekf = list(getattr(plan.reference, "warnings", ())), None
    if plan.estimator is not None:
        warnings += list(plan.estimator.warnings)
    extra = {}
    if design is None:
        result = simulate(scenario, plan=plan, vf=vf)
        m = plan.estimator.measure if plan.estimator is not None else "full"
        extra.update({"observer": "kalman" if plan.estimator is not None else "none",
                      "measure": m})
    else:
        from ..base.warnings import ObservabilityWarning, warn
        from ..estimation.observability import observer_warnings  # Gramians: python-control

        for w in observer_warnings(plan.reference, design):  # scripts see them too
            warn(w, ObservabilityWarning)
            warnings.append(w)
        x0, P0 = design.prior(plan.x_ref[0])
        ekf = TwoRobotEKF(scenario.coefficients, design, x0, P0)
        from ..base.progress import progress_bar

        with progress_bar(plan.t.size, unit="sample", desc="EKF closed loop") as bar:
            stopping = _StoppingEKF(ekf, bar)  # a diverging filter stops the run
            result = simulate(scenario, plan=plan, estimator=stopping,
                              measurement=design.measurement.H,
                              measurement_std=design.measurement.std, vf=vf)
        if stopping.error is not None:
            warnings.insert(0, stopping.error)
        extra.update({"observer": "ekf", "measure": design.measurement.name,
                      "measure_std": design.measurement.std.tolist(),
                      "estimate_vf": design.estimate_vf, "accel_std": list(design.accel_std)})
        extra.update(observer_summary(result, ekf, result.stats_window))

    from ..estimation.sensing import sensing_summary

    extra.update(sensing_summary(plan))
    from ..engine.simulation import reference_start
    from ..planning.optimal_join import start_summary

    extra.update(start_summary(plan.reference, reference_start(scenario, plan.kind)))
    spec = get_kind(plan.kind)
    if spec.summary is not None:  # what the kind adds to a run's summary (adaptive: learned)
        extra.update(spec.call("summary", plan, result, scenario, vf))
    lam, lam_full, loop_of, verdict = _judge(scenario, plan, design, ekf, result, warnings, vf,
                                             extra)
    conv = verdict == CONVERGED
    extra["warnings"] = warnings
    from ..base.json_units import SIMULATE_UNITS, units_for

    result = result.with_extra(**extra)
    result = result.with_extra(units=units_for(result.summary(), SIMULATE_UNITS))
    return ClosedLoopRun(scenario=scenario, plan=plan, result=result, design=design, ekf=ekf,
                         exponent=float(lam), converged=bool(conv), warnings=tuple(warnings),
                         verdict=verdict, exponent_of=loop_of, full_state_exponent=lam_full)


def _judge(scenario, plan, design, ekf, result, warnings: list, vf, extra: dict) -> tuple:
    """Stability of the loop that ran, the verdict and their warnings (into ``warnings``,
    the summary fields into ``extra``)."""
    lam, lam_full, loop_of = _loop_exponent(plan, design, ekf)
    extra.update({"sampled_loop_exponent": lam, "sampled_loop_exponent_of": loop_of,
                  "full_state_loop_exponent": lam_full})
    infeasible = infeasible_warnings(plan.reference.warnings)
    if lam > 0:
        warnings.insert(0,
            f"the loop that ran ({loop_of}), linearized along the reference and sampled at "
            f"Ts = {plan.sample_time:g} s, is unstable (largest Lyapunov exponent {lam:.3g} "
            "1/s): " + (unstable_loop_advice(scenario, plan, infeasible) if lam_full > 0 else
                        f"the same controller on the full state is stable ({lam_full:.3g} 1/s): "
                        "the estimator is the cause (measure more, or a smaller sample time)"))
    elif infeasible and not result.completed:
        warnings.insert(0,
            f"{result.message.split(';')[0]} with the input saturated "
            f"{result.saturation_fraction:.0%} of the samples, while the sampled loop "
            f"linearized along the reference is stable (exponent {lam:.3g} 1/s): the cause is "
            f"the reference ({infeasible[0].split(':')[0]}), not the sample time")
    verdict = result.verdict
    conv = verdict == CONVERGED
    extra.update({"controller": plan.kind, "converged": conv, "vf": vf,
                  "converged_rule": CONVERGED_RULE, "diverged_rule": DIVERGED_RULE})
    if not conv:
        warnings.append(f"{verdict}: the rule of converged ({CONVERGED_RULE}) fails ("
                        + ("the run stopped early: " + result.message.split(";")[0]
                           if not result.completed else
                           f"final max |p_i - p_ri| = {final_position_error(result) * 1e3:.4g} mm")
                        + ")")
    if ekf is not None and extra.get("nees_verdict") not in (None, "consistent"):
        from ..base.warnings import ObservabilityWarning, warn

        warnings.append(f"the EKF is {extra['nees_verdict']} (NEES mean "
                        f"{extra['nees_mean']:.3g} outside its 95 % bounds "
                        f"{extra['nees_bounds_95'][0]:.3g}-"
                        f"{extra['nees_bounds_95'][1]:.3g})")
        warn(warnings[-1], ObservabilityWarning)
    return lam, lam_full, loop_of, verdict


def _loop_exponent(plan: LoopPlan, design, ekf) -> tuple:
    """(exponent of the loop that ran, of the full-state loop, what the first is of) [1/s]."""
    kalman = isinstance(plan.estimator, KalmanPlan)
    # the same law on the full state (the plan keeps the discretization it was designed on)
    full = replace(plan, estimator=None) if kalman else plan
    lam_full = float(sampled_loop_exponents(full).exponents[0])
    if kalman:
        lam = float(sampled_loop_exponents(plan).exponents[0])
        return lam, lam_full, (f"{plan.kind}: its gains + its Kalman filter on "
                               f"{plan.estimator.measure}")
    if ekf is not None:
        h = ekf.history()
        if h["P"].shape[0] >= 1:
            lam = float(estimator_loop_exponents(plan, h["P"], design.measurement.matrix(
                design.n), design.measurement.R).exponents[0])
            return lam, lam_full, (f"{plan.kind} + EKF on {design.measurement.name}, the "
                                   "EKF's gains as run" + (" (vf state left out)"
                                                          if design.estimate_vf else ""))
    if plan.estimator is not None:  # a filter the linearized loop does not include
        return lam_full, lam_full, f"{plan.kind}: its law on the full state, filter left out"
    if plan.sensing is not None:
        return lam_full, lam_full, f"{plan.kind} on the full state every sample (the sensing " \
                                   "period, delay and predictor left out)"
    return lam_full, lam_full, f"{plan.kind} on the full state"
