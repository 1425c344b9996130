"""Joint state and parameter estimation, and the adaptive loop (``--controller adaptive``).

The filter
----------
The augmented EKF (:class:`~lti_microbots.controllers.adaptive_filter.AugmentedEKF`,
defined in :mod:`lti_microbots.controllers.adaptive_filter` with its prior
:func:`~lti_microbots.controllers.adaptive_filter.parameter_prior` and its
noise constants; the names import from here too) estimates
``z = [p1, p2, v1, v2, theta]``, ``theta`` the uncertain coefficients as **log
deviations** from the nominal model and the blood velocity in mm/s::

    a_i = a_i,nom exp(theta_a,i),  alpha_i = alpha_i,nom exp(theta_alpha,i),
    e_i = e_i,nom exp(theta_e,i),   vf = VF_UNIT theta_vf

The controller
--------------
:class:`AdaptiveController` is the tvlqr schedule with certainty equivalence
(docs/adaptive.md). The reference x_r is fixed by the gap f; at every sample
it re-plans, from the current estimate, the input and the achievable target::

    F_i(theta_hat; f + delta, u_ff + du) = F_i(nominal; f, u_ff)   (i = 1, 2)

(F_i the model acceleration of robot i at the reference velocities and
blood velocity), two Newton steps for ``(du, delta)``: the held input that
keeps the reference's accelerations under the estimated model and the gap
offset ``delta`` the estimated plant needs (one input cannot hold both
positions otherwise). The target is ``x_r + [delta/2, -delta/2, 0, 0]`` (zero
common mode: the smallest max_i |p_i - p_ri| any controller can hold),
``u = u_ff + du + K (x_hat - target)``. The gains ``K`` are the tvlqr schedule
re-designed at the estimate to first order, ``K(theta_d) = K_0 + sum_j theta_d,j dK_j``
(``dK_j`` by central differences of the tvlqr design), with the **re-design
rule**: the design point ``theta_d`` of a run jumps to the estimate when the
identifiable parameters' posterior std have all fallen below
``REDESIGN_STD`` and the estimate has moved more than ``REDESIGN_SIGMA``
standard deviations (Mahalanobis) from the last design point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..base.docstrings import Fragments
from ..base.errors import InputError
from ..base.limits import check_std_ceiling, scales_of
from ..estimation.augmented import (
    _SIGN,
    PARAMETER_NAMES,
    THETA_BOUND,
    VF_BOUND,
    VF_UNIT,
    AugmentedDesign,
    augmented_rhs_jacobian,
    augmented_step,
    check_parameters,
    coefficients_of,
)
from .adaptive_filter import (
    ACCEL_FRACTION,
    COVARIANCE_BLOWUP,
    PARAM_WALK,
    AugmentedEKF,
    FilterpyAugmentedEKF,
    parameter_prior,
)
from .gap_target import DOCS as GAP_DOCS
from .gap_target import (
    HOLD_SHARE,
    MAX_VELOCITY_SHIFT,
    SETTLE_NAMES,
    SETTLE_RAMP,
    SETTLE_STD,
    check_target,
    replan_gap,
    smallest_held_gap,
)
from .plan import DOCS as PLAN_DOCS

__all__ = [
    "PARAMETER_NAMES",
    "VF_UNIT",
    "PARAM_WALK",
    "ACCEL_FRACTION",
    "THETA_BOUND",
    "VF_BOUND",
    "COVARIANCE_BLOWUP",
    "REDESIGN_STD",
    "REDESIGN_SIGMA",
    "MAX_OFFSET",
    "AugmentedDesign",
    "parameter_prior",
    "check_parameters",
    "coefficients_of",
    "augmented_rhs_jacobian",
    "augmented_step",
    "AugmentedEKF",
    "FilterpyAugmentedEKF",
    "replan_offset",
    "AdaptiveController",
    "gain_sensitivities",
    "adaptive_estimator_data",
    "adaptive_loop",
    "adaptive_runner",
    "plan_adaptive",
    "AdaptivePlan",
    "adaptive_learned",
    "adaptive_summary",
]

#: Docstring fragments: the re-plan's and the plans' (shared), the loop's pair.
_DOCS = Fragments(GAP_DOCS, PLAN_DOCS, loop_pair="""
    Returns
    -------
    controller : AdaptiveController
        The certainty-equivalence controller.
    estimator : AugmentedEKF
        The filter it reads.""")
# PARAM_WALK, ACCEL_FRACTION, COVARIANCE_BLOWUP, parameter_prior, AugmentedEKF and
# FilterpyAugmentedEKF are defined in lti_microbots.controllers.adaptive_filter (the names
# of lti_microbots.estimation.augmented before them are re-exported as they were).

#: Re-design rule: all identifiable parameters' posterior std below this (log units) ...
REDESIGN_STD = 0.01
#: ... and the estimate this many standard deviations (Mahalanobis) from the last design.
REDESIGN_SIGMA = 3.0


#: The re-planned gap offset is used only while |delta| <= this fraction of the gap f.
MAX_OFFSET = 0.5


# ---------------------------------------------------------------------------
# the controller


@_DOCS
def replan_offset(theta, design: AugmentedDesign, x_ref, u0, *, iterations: int = 6):
    """Input change and gap offset that hold the reference's accelerations under estimates.

    Newton on ``F_i(theta; f + delta, u0 + du) = F_i(0; f, u0)``, i = 1, 2, at the
    reference state (module docstring); exact zero at theta = 0.

    Parameters
    ----------
    %(replan_inputs)s
    iterations : int, optional
        Newton iterations (default 6).

    Returns
    -------
    du : ndarray (R,)
        Input change [T/m].
    delta : ndarray (R,)
        Gap offset [m].
    """
    a, al, e, vf = coefficients_of(theta, design)
    f = x_ref[0] - x_ref[1]
    v = np.asarray(x_ref[2:4], float)
    g0 = f ** -4.0
    target = [-design.a[i] * v[i] + _SIGN[i] * design.e[i] * g0 + design.alpha[i] * u0
              for i in range(2)]
    du = np.zeros(a.shape[0])
    delta = np.zeros(a.shape[0])
    for _ in range(iterations):
        gap = f + delta
        g, dg = gap ** -4.0, -4.0 * gap ** -5.0
        r = [target[i] - (-a[:, i] * (v[i] - vf) + _SIGN[i] * e[:, i] * g
                          + al[:, i] * (u0 + du)) for i in range(2)]
        # [[al1, -e1 dg], [al2, e2 dg]] [ddu, ddelta] = r
        m11, m12 = al[:, 0], -e[:, 0] * dg
        m21, m22 = al[:, 1], e[:, 1] * dg
        det = m11 * m22 - m12 * m21
        du = du + (m22 * r[0] - m12 * r[1]) / det
        delta = delta + (m11 * r[1] - m21 * r[0]) / det
    return du, delta


def _admissible_offset(theta, design, x_ref, u0):
    """:func:`replan_offset`, zero for a run whose solution is not admissible.

    An estimate for which the force balance has no solution with a finite input and
    ``|delta| <= MAX_OFFSET f`` (early transients) gets no re-plan at this sample, so
    the input is never non-finite. Returns ``du`` [T/m] and ``delta`` [m], arrays (R,).
    """
    with np.errstate(all="ignore"):
        du, delta = replan_offset(theta, design, x_ref, u0)
    bad = ~(np.isfinite(du) & np.isfinite(delta)
            & (np.abs(delta) <= MAX_OFFSET * (x_ref[0] - x_ref[1])))
    return np.where(bad, 0.0, du), np.where(bad, 0.0, delta)


class AdaptiveController:
    """Certainty-equivalence tvlqr on the augmented filter's estimates (kernel protocol).

    Parameters
    ----------
    plan : LoopPlan
        An ``adaptive`` plan (``plan.estimator`` from :func:`adaptive_estimator_data`).
    estimator : AugmentedEKF
        The filter whose ``theta`` (posterior at sample k) the controller reads.

    Attributes
    ----------
    redesigns : ndarray of int (R,)
        Re-designs per run so far; ``design_theta`` (R, m) the current design points.
    """

    def __init__(self, plan, estimator):
        e = plan.estimator
        self.design: AugmentedDesign = e.design
        self.est = estimator
        self.x_ref = np.asarray(plan.x_ref, float)
        self.u_ff = np.asarray(plan.feedforward, float)
        self.K0 = np.asarray(plan.K, float)
        self.dK = e.dK  # (m, N, 4) or None
        self.identifiable = np.asarray(e.identifiable, bool)
        self.K_int, self.int_row = plan.K_int, plan.int_row
        self.ts = plan.sample_time
        self.u_max = plan.u_max
        self.replan = bool(e.replan)
        self.target = getattr(e, "target", "positions")  # adapt_target (gap_target.py)

    def start(self, runs: int) -> None:
        """Reset the design points, the integral state and the counters."""
        m = self.design.m
        self.design_theta = np.zeros((runs, m))
        self.redesigns = np.zeros(runs, int)
        self.xi = np.zeros(runs)
        self._last = np.zeros(runs)
        self.delta = np.zeros(runs)
        self.common = np.zeros(runs)  # adapt_target = "gap": common-mode shift [m] ...
        self.dv = np.zeros(runs)  # ... and velocity shift [m/s] of the re-planned reference
        self.settled_at = np.full(runs, np.inf)  # ... from when the estimate had settled [s]

    def _redesign(self) -> None:
        if self.dK is None or not self.identifiable.any():
            return
        th, P = self.est.theta, self.est.P[:, 4:, 4:]
        sd = np.sqrt(np.maximum(np.einsum("rii->ri", P), 0.0))
        ready = np.all(sd[:, self.identifiable] < REDESIGN_STD, axis=1)
        if not ready.any():
            return
        d = th - self.design_theta
        with np.errstate(all="ignore"):
            dist2 = np.einsum("ri,ri->r", d, np.linalg.solve(P, d[..., None])[..., 0])
        go = ready & (dist2 > REDESIGN_SIGMA ** 2) & np.all(np.isfinite(th), axis=1)
        self.design_theta[go] = th[go]
        self.redesigns += go

    def command(self, k: int, x):
        """u_cmd at sample ``k`` from the estimate lanes ``x`` (arrays (R,))."""
        th = np.nan_to_num(self.est.theta, nan=0.0, posinf=0.0, neginf=0.0)
        if self.target == "gap":
            return _gap_command(self, k, x, th)
        xr = self.x_ref[k]
        if self.replan:
            du, delta = _admissible_offset(th, self.design, xr, float(self.u_ff[k]))
        else:
            du = delta = np.zeros(th.shape[0])
        self.delta = delta
        self._redesign()
        K = self.K0[k]
        if self.dK is not None:
            K = K + self.design_theta @ self.dK[:, k, :]
        else:
            K = np.broadcast_to(K, (th.shape[0], 4))
        d0 = x[0] - (xr[0] + 0.5 * delta)
        d1 = x[1] - (xr[1] - 0.5 * delta)
        return self._law(k, K, du, (d0, d1, x[2] - xr[2], x[3] - xr[3]))

    def _law(self, k: int, K, du, d):
        """``u_ff + du + K d (+ K_int xi)`` from the four errors ``d`` to the shifted target;
        keeps ``c^T d`` for the integral (both targets' law, summed in one order)."""
        u = self.u_ff[k] + du + (d[0] * K[:, 0] + d[1] * K[:, 1] + d[2] * K[:, 2]
                                 + d[3] * K[:, 3])
        if self.K_int is not None:
            c = self.int_row
            self._last = d[0] * c[0] + d[1] * c[1] + d[2] * c[2] + d[3] * c[3]
            u = u + self.K_int[k] * self.xi
        return u

    def applied(self, k: int, u, saturated) -> None:
        """Integrate the common-mode error unless saturated (as GainScheduleController)."""
        if self.K_int is not None:
            self.xi = self.xi + self.ts * self._last * (1.0 - saturated)


def gain_sensitivities(reference, t, names, ctl, *, step: float = 0.01):
    """Sensitivities ``dK_j = dK/dtheta_j`` of the tvlqr design, by central differences.

    Each coefficient of ``names`` (vf excluded: the linearization does not
    depend on it, its row is zero) is moved by ``exp(+-step)``; the reference
    state is kept, the linearization (8) along it re-evaluated with the moved
    coefficients and the finite-horizon LQR re-solved.

    Parameters
    ----------
    reference : lti_microbots.planning.trajectory.Reference
        The planned reference.
    t : array_like (N,)
        Control grid [s].
    names : sequence of str
        Estimated parameters (order of theta).
    ctl : lti_microbots.scenario.load.ControllerSpec
        The ``[controller]`` table (its weight scales).
    step : float, optional
        Log step of the central differences (default 0.01).

    Returns
    -------
    ndarray (m, N, 4) or None
        ``dK_j`` [T/m per SI state per log unit]; None for a reference without
        one gap formula (a joined reference).
    """
    from dataclasses import replace

    from .schedule import reference_model, tvlqr_gains

    if hasattr(reference, "state_matrix"):
        return None
    c = reference.coefficients
    out = np.zeros((len(names), len(t), 4))
    kw = dict(position_scale=ctl.position_scale, velocity_scale=ctl.velocity_scale,
              input_scale=ctl.input_weight_scale)
    for j, name in enumerate(names):
        if name == "vf":
            continue
        field_, i = name[:-1], int(name[-1]) - 1
        Ks = []
        for sgn in (1.0, -1.0):
            vals = list(getattr(c, field_))
            vals[i] *= math.exp(sgn * step)
            ref = replace(reference, coefficients=c.replace(**{field_: tuple(vals)}))
            K, _ = tvlqr_gains(reference_model(ref, t), **kw)
            Ks.append(K)
        out[j] = (Ks[0] - Ks[1]) / (2 * step)
    return out


def adaptive_estimator_data(scenario, plan, *, measure=None, measure_std=None) -> AdaptivePlan:
    """The ``plan.estimator`` of an adaptive plan (built on a tvlqr plan).

    Parameters come from ``[controller]``: ``adapt`` (names, default all of
    :data:`PARAMETER_NAMES`), ``adapt_spread`` (prior relative std, default
    0.05), ``adapt_vf_std`` [m/s] (default 0.01), ``adapt_schedule`` (first-order
    gain re-design by the rule, default false: measured to destabilise a few runs at
    5 % spread on sim1, see docs/adaptive.md). The identifiability along the reference
    (:func:`lti_microbots.estimation.identifiability.identifiability`) decides which
    parameters the re-design rule waits for, and warns about the others.

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        The scenario (its ``[controller]`` table and coefficients).
    plan : lti_microbots.engine.simulation.LoopPlan
        The tvlqr plan the adaptive loop is built on.
    measure : str, optional
        Measurement model (``"full"``, ``"positions"``, ...; default the scenario's).
    measure_std : sequence of float, optional
        Measurement noise std overriding the scenario's [m, m/s].

    Returns
    -------
    AdaptivePlan
        The augmented filter's design, its measurement model, the gain
        sensitivities and the identifiability verdicts.
    """
    from ..estimation.filter_design import INITIAL_STD, actuator_limit, design_filter
    from ..estimation.identifiability import identifiability

    ctl = scenario.controller
    names = check_parameters(getattr(ctl, "adapt", None) or PARAMETER_NAMES)
    spread = getattr(ctl, "adapt_spread", None)
    spread = 0.05 if spread is None else float(spread)
    vf_std = getattr(ctl, "adapt_vf_std", None)
    vf_std = 1e-2 if vf_std is None else float(vf_std)
    if ctl.adapt_vf_std is not None:
        check_std_ceiling("controller.adapt_vf_std", vf_std, spread=vf_std, unit="m/s",
                          scales=scales_of(scenario.coefficients, scenario.gap,
                                           u_max=ctl.u_max))
    fd = design_filter(scenario, plan, measure=measure, measure_std=measure_std)
    m = fd.measurement
    cov = parameter_prior(scenario, spread=spread, names=names, vf_std=vf_std)
    n = 4 + len(names)
    P0 = np.zeros((n, n))
    P0[:4, :4] = np.diag(np.square(INITIAL_STD))
    P0[4:, 4:] = cov
    c = scenario.coefficients
    ulim = actuator_limit(scenario, plan)
    design = AugmentedDesign(names, np.array(c.a), np.array(c.alpha), np.array(c.e), m.H,
                             m.R, ACCEL_FRACTION * np.array(c.alpha) * ulim,
                             np.full(len(names), PARAM_WALK), np.asarray(plan.x_ref[0], float),
                             P0, plan.sample_time)
    ident = identifiability(design, plan.t, plan.x_ref, plan.feedforward)
    target = check_target(ctl.option("adapt_target") if hasattr(ctl, "option") else None)
    schedule = getattr(ctl, "adapt_schedule", None)
    dK = gain_sensitivities(plan.reference, plan.t, names, ctl) if schedule else None
    return AdaptivePlan(design, m.H, m.R, tuple(m.std), m.name, design.x_prior, dK,
                        tuple(bool(v) for v in ident.identifiable), ident.summary(),
                        f"augmented EKF on '{m.name}' estimating {', '.join(names)} (prior "
                        f"spread {spread:g}, vf std {vf_std:g} m/s); tvlqr re-planned at the "
                        "estimate every sample, gains re-designed by the rule",
                        tuple(ident.warnings), target=target)


@_DOCS
def adaptive_loop(plan):
    """The coupled controller and estimator of an adaptive plan (the controller reads theta).

    Parameters
    ----------
    plan : lti_microbots.controllers.plan.LoopPlan
        A plan from :func:`plan_adaptive` (``plan.estimator.design``).

    %(loop_pair)s
    """
    est = AugmentedEKF(plan.estimator.design)
    return AdaptiveController(plan, est), est


@_DOCS
def adaptive_runner(plan, substeps: int = 4):
    """The kernel's objects of an adaptive plan (the kind's ``runner``).

    Parameters
    ----------
    plan : lti_microbots.controllers.plan.LoopPlan
        The adaptive plan.
    substeps : int, optional
        ETDRK4 steps per period (the filter predicts with its own model).

    %(loop_pair)s
    """
    return adaptive_loop(plan)


@_DOCS
def plan_adaptive(request):
    """The ``adaptive`` kind's loop plan: a tvlqr plan and its augmented filter.

    Parameters
    ----------
    %(measured_request)s

    Returns
    -------
    lti_microbots.controllers.plan.LoopPlan
        The tvlqr schedule with an :class:`AdaptivePlan`.

    Raises
    ------
    InputError
        A ``[sensing]`` measurement period or delay (the filter measures at
        every control step).
    """
    from dataclasses import replace

    from ..estimation.sensing import resolve_schedule
    from .schedule import reference_model
    from .tvlqr import _schedule_plan

    scenario, ts = request.scenario, request.sample_time
    plan = _schedule_plan(request, reference_model(request.reference, request.t), "adaptive")
    if (plan.sensing is not None
            or resolve_schedule(scenario, sample_time=ts, measure="positions") is not None):
        raise InputError("sensing", "period/delay", "the adaptive filter measures at every "
                         "control step without delay (use lqg for a slower or delayed "
                         "measurement)")
    return replace(plan, estimator=adaptive_estimator_data(
        scenario, plan, measure=request.measure, measure_std=request.measure_std))


@dataclass(frozen=True, eq=False)
@_DOCS
class AdaptivePlan:
    """The estimator plan of the ``adaptive`` kind (``LoopPlan.estimator``).

    Attributes
    ----------
    design : AugmentedDesign
        The augmented filter's design (states and coefficients).
    H : ndarray (p, 4)
        Measurement matrix.
    %(measurement)s
    x_prior : ndarray (4,)
        Prior mean of the state.
    dK : ndarray (m, T, 4) or None
        Gain sensitivities of the re-design rule (None: no re-design).
    identifiable : tuple of bool
        Which estimated parameters the identifiability test resolves.
    identifiability : dict
        Its summary.
    describe : str
        One line for reports.
    warnings : tuple of str
        Parameters not identifiable along the reference.
    replan : bool
        Re-plan the feedforward at the estimate every sample.
    target : str
        ``[controller] adapt_target``: ``"positions"`` (hold the nominal
        reference's positions with a gap offset) or ``"gap"`` (hold the commanded
        gap at the estimated plant's velocity, :mod:`.gap_target`).
    """

    design: AugmentedDesign
    H: np.ndarray
    R: np.ndarray
    std: tuple
    measure: str
    x_prior: np.ndarray
    dK: np.ndarray | None
    identifiable: tuple
    identifiability: dict
    describe: str = ""
    warnings: tuple = ()
    replan: bool = True
    target: str = "positions"

    def build(self, plan, *, substeps: int = 4):
        """The augmented EKF of the plan (the controller reading it comes from the runner)."""
        return AugmentedEKF(self.design)


def adaptive_learned(plan, result, scenario, vf: float) -> dict:
    """What an adaptive run learned: each estimated parameter, its std, the truth, the error.

    The augmented EKF of the run is replayed on the run's own measurements and
    inputs (the filter is deterministic given them, so this is the filter of
    the run), up to its last sample.

    Parameters
    ----------
    plan : LoopPlan
        The adaptive plan (``plan.estimator.design``).
    result : SimulationResult
        The run (``y`` the measurements, ``u`` the applied input [T/m]).
    scenario : Scenario
        Its ``plant_coefficients`` are the truth.
    vf : float
        The true blood velocity [m/s].

    Returns
    -------
    dict
        Per parameter name (``a1`` ... ``vf``): ``estimate``, ``std``,
        ``nominal``, ``true`` (SI: 1/s, m/s^2 per T/m, m^5/s^2, m/s) and
        ``relative_error`` (estimate / true - 1; for vf the error [m/s] ``error``).
    """
    from ..estimation.augmented import VF_UNIT

    design = plan.estimator.design
    est = AugmentedEKF(design)
    est.start(1)
    m = result.t.size
    for k in range(m):
        est.update(k, np.asarray(result.y[k], float)[None])
        if k < m - 1:
            est.predict(k, np.array([float(result.u[k])]))
    th, sd = est.theta[0], est.theta_std[0]
    a, alpha, e, vf_hat = coefficients_of(th, design)
    truth = scenario.plant_coefficients
    values = {"a": (a[0], truth.a, design.a), "alpha": (alpha[0], truth.alpha, design.alpha),
              "e": (e[0], truth.e, design.e)}
    out = {}
    for j, name in enumerate(design.names):
        if name == "vf":
            out[name] = {"estimate": float(vf_hat[0]), "std": float(sd[j] * VF_UNIT),
                         "nominal": 0.0, "true": float(vf),
                         "error": float(vf_hat[0] - vf)}
            continue
        key, i = name[:-1], int(name[-1]) - 1
        hat, true, nom = values[key]
        out[name] = {"estimate": float(hat[i]), "std": float(hat[i] * sd[j]),
                     "nominal": float(nom[i]), "true": float(true[i]),
                     "relative_error": float(hat[i] / true[i] - 1) if true[i] else None}
    return out


def adaptive_summary(plan, result, scenario, vf: float) -> dict:
    """The ``adaptive`` kind's summary fields of a run: ``learned`` (:func:`adaptive_learned`).

    Parameters
    ----------
    plan : lti_microbots.controllers.plan.LoopPlan
        The adaptive plan.
    result : lti_microbots.engine.results.SimulationResult
        The run.
    scenario : lti_microbots.scenario.load.Scenario
        The scenario (its true plant).
    vf : float
        The true blood velocity [m/s].

    Returns
    -------
    dict
        ``{"learned": ...}``, or empty for a run without measurements.
    """
    if result.y is None or not result.t.size:
        return {}
    return {"learned": adaptive_learned(plan, result, scenario, vf)}


def _gap_command(ctrl, k: int, x, theta):
    """``u_cmd`` of an adaptive controller with ``adapt_target = "gap"`` (arrays (R,)).

    Until a run's estimate has settled (the posterior std of every estimated
    coefficient of :data:`SETTLE_NAMES`, the drag and input gains, below
    :data:`SETTLE_STD`) the law is the position target's
    (``x_r + [delta/2, -delta/2, 0, 0]``, :func:`replan_offset`), bit for bit
    (``s = 1`` below); from the settling sample on the position target's offset
    is dropped (``s = 0``) and, over :data:`SETTLE_RAMP`, the target moves with a
    weight ``w`` from 0 to 1 (linear in time) onto the **re-planned reference**:
    the held gap
    ``f + l``, the velocity ``v_r + dv`` and the input ``u_ff + du`` at which the
    estimated plant holds it (:func:`replan_gap`), and the common-mode position
    the pair has (``c`` the estimated mean position error: the common mode is
    not commanded, so it is not fed back)::

        u = u_ff + s du_p + w du + K (x_hat - x*),
        x* = x_r + [s delta/2 + w (c + l/2), -s delta/2 + w (c - l/2), w dv, w dv]

    with the controller's gains (and re-design rule) as in the position target.
    The lift ``l = max(0, g_min - f)`` raises the target to the smallest gap
    ``g_min`` the estimated plant holds with ``|u| <= HOLD_SHARE u_max``
    (:func:`smallest_held_gap`): zero for most plants, positive for one whose
    input moves both robots almost alike. (Measured on sim1 at 5 %
    before this law: moving only after every coefficient and vf had settled
    (about 0.4 s), over 0.5 s and without a lift, 25 of 989 holdable draws of
    1000 touched or lost the gap, most at 0.43-0.8 s, while the offset of the
    position target, from the early interaction estimates, drove the input into
    saturation; docs/adaptive.md.)

    Parameters
    ----------
    ctrl : lti_microbots.controllers.adaptive.AdaptiveController
        The controller (its state ``common`` = w c [m], ``dv`` = w dv [m/s],
        ``delta`` = s delta + w l [m], the target's gap offset, and
        ``settled_at`` [s], per run).
    k : int
        Sample index.
    x : sequence of 4 ndarray (R,)
        The estimate lanes.
    theta : ndarray (R, m)
        Finite parameter estimates.

    Returns
    -------
    ndarray (R,)
        The commanded input [T/m].
    """
    xr = ctrl.x_ref[k]
    R = theta.shape[0]
    if not hasattr(ctrl, "settled_at") or ctrl.settled_at.shape != (R,):
        ctrl.settled_at = np.full(R, np.inf)
    zero = np.zeros(R)
    if ctrl.replan:
        a, al, e, _ = coefficients_of(theta, ctrl.design)
        with np.errstate(all="ignore"):
            lift = np.maximum(0.0, smallest_held_gap(a, al, e, HOLD_SHARE * ctrl.u_max)
                              - (xr[0] - xr[1]))
            lift = np.where(np.isfinite(lift), lift, 0.0)
            du, dv = replan_gap(theta, ctrl.design, xr, float(ctrl.u_ff[k]), lift)
        du_p, delta = _admissible_offset(theta, ctrl.design, xr, float(ctrl.u_ff[k]))
        bad = ~(np.isfinite(du) & np.isfinite(dv) & (np.abs(dv) <= MAX_VELOCITY_SHIFT))
        du, dv, lift = (np.where(bad, 0.0, v) for v in (du, dv, lift))
        gate = np.isin(ctrl.design.names, SETTLE_NAMES)
        now = (np.all(ctrl.est.theta_std[:, gate] < SETTLE_STD, axis=1) & ~bad
               & ~np.isfinite(ctrl.settled_at))
        ctrl.settled_at = np.where(now, k * ctrl.ts, ctrl.settled_at)
        with np.errstate(invalid="ignore"):
            w = np.clip((k * ctrl.ts - ctrl.settled_at) / SETTLE_RAMP, 0.0, 1.0)
        w = np.where(np.isfinite(ctrl.settled_at), w, 0.0)
    else:
        du = dv = lift = w = du_p = delta = zero
    ctrl.dv = w * dv
    pre = np.where(np.isfinite(ctrl.settled_at), 0.0, 1.0)  # s: not settled yet
    ctrl.delta = pre * delta + w * lift
    ctrl._redesign()
    K = ctrl.K0[k]
    if ctrl.dK is not None:
        K = K + ctrl.design_theta @ ctrl.dK[:, k, :]
    else:
        K = np.broadcast_to(K, (R, 4))
    # the common mode is not commanded: the target follows the pair's (estimated) one
    ctrl.common = w * 0.5 * ((x[0] - xr[0]) + (x[1] - xr[1]))
    c = ctrl.common
    d0 = x[0] - (xr[0] + 0.5 * ctrl.delta + c)
    d1 = x[1] - (xr[1] - 0.5 * ctrl.delta + c)
    return ctrl._law(k, K, pre * du_p + w * du,
                     (d0, d1, x[2] - (xr[2] + ctrl.dv), x[3] - (xr[3] + ctrl.dv)))
