"""Atlas figures of a two-robot design: Proposition 1 and its cost along the reference.

:func:`two_robot_figures` computes, along the reference that ``plan`` would
plan for the design:

* ``C1``, ``C2``, ``C3``: Proposition 1 (:func:`~lti_microbots.ltv.controllability.
  check_conditions` on the numeric det Gamma of the Silverman-Meadows recursion),
  always booleans: true only when checked and satisfied; ``checked`` is false
  when C3 could not be checked (no reference: see ``reason``), and then
  ``C3`` and ``controllable`` are false (not established), C1 and C2 still
  those of the coefficients;
* ``min_det_scaled``: ``min_t |det Gamma(t)| / s(t)``, with ``s`` the size of
  the terms of (13) (:func:`~lti_microbots.ltv.controllability.det_gamma_scale`):
  dimensionless, 1 when no cancellation, 0 on a critical gap;
* the whole-horizon reachability Gramian ``W_r(0, T)`` of (8), state in mm and
  mm/s: its eigenvalues with the unresolved ones ``None``
  (:func:`~lti_microbots.studies.atlas.figures.gramian_figure`,
  the one place that decides what is resolved), the smallest resolved one,
  the smallest one and the condition number (``None`` when not resolved);
* the critical gaps f* of (9) and how close the reference gap comes to them;
* ``peak_ur``: ``max_t |u_r(t)|`` [T/m] against ``u_max``;
* the minimum input energy of the standard gap change
  (:data:`~lti_microbots.studies.atlas.figures.GAP_CHANGE`):
  ``energy_gap_change``, steering the linearization (8) from the reference
  start (zero deviation at t = 0) to the deviation ``[+0.5, -0.5, 0, 0] mm``
  (gap +1 mm, centroid and velocities on the reference) at t = T, i.e.
  ``d^T W_r^-1 d``; and ``energy_gap_free``, the least energy that changes the
  gap by 1 mm at T with the rest of the final state free, ``1 / (c^T W_r c)``,
  ``c = [1, -1, 0, 0]`` (mm). Both in (T/m)^2 s.

A design whose planning or analysis fails (a gap that is not positive, an
overflowing Gramian, identical robots, ...) gets a ``reason`` and ``None``
figures; the function never raises. The grid over designs is
:mod:`lti_microbots.studies.atlas.grid_runner`; the shared settings and the Gramian rule are
:mod:`lti_microbots.studies.atlas.figures`.
"""

from __future__ import annotations

import numpy as np

from ...base.errors import ComputationError, InputError
from .figures import (
    _ERRORS,
    DOCS,
    GAP_CHANGE,
    MM_SCALING,
    AtlasSettings,
    GramianFigure,
    _contact_reason,
    _reason,
    _stage_timer,
    gramian_figure,
)

__all__ = ["gap_change_energies", "two_robot_figures"]


@DOCS
def gap_change_energies(fig: GramianFigure, *, gap_change: float = GAP_CHANGE) -> dict:
    """Minimum energies of the standard gap change from a Gramian in mm.

    ``energy_gap_change = d^T W^-1 d`` with ``d = [+g/2, -g/2, 0, 0]`` (mm), None
    unless every eigenvalue is resolved; ``energy_gap_free = g^2 / (c^T W c)``,
    ``c = [1, -1, 0, 0]``, the least energy giving the gap change with the rest of
    the final state free, None unless ``c^T W c >= 10 floor |c|^2``.

    Parameters
    ----------
    fig : GramianFigure
        The Gramian (mm units) and its floor.
    gap_change : float, optional
        The gap change g [m] (default :data:`~lti_microbots.studies.atlas.figures.GAP_CHANGE`).

    %(energies)s
    """
    g_mm = gap_change / MM_SCALING[0]
    n = fig.W.shape[0]  # states p1..pN, v1..vN: the gap p1 - p2 is the first pair
    d = np.zeros(n)
    d[:2] = [0.5 * g_mm, -0.5 * g_mm]
    c = np.zeros(n)
    c[:2] = [1.0, -1.0]
    quad = float(c @ fig.W @ c)
    free = g_mm**2 / quad if quad >= 10.0 * fig.floor * float(c @ c) and quad > 0 else None
    return {"energy_gap_change": fig.energy(d), "energy_gap_free": free}


def _state_matrix_along(coefficients, gap):
    """``A_of(t) -> (N, 4, 4)``: (8) along a gap (it depends on the reference only via f)."""
    from ...ltv.linearization import state_matrix_jet

    def A_of(t):
        return state_matrix_jet(coefficients, gap.jet(np.asarray(t, float), 0))[0]

    return A_of


def reference_input(coefficients, gap, x1_0: float, v1_0, duration: float, t, *,
                    rtol: float = 1e-10) -> np.ndarray:
    """u_r(t) [T/m] of (16) along the Lemma 1 reference, without building the whole reference.

    u_r needs only ``w = xdot_r1`` and ``w'``: for chi3 != 0, (15) is
    ``w' = (chi4 w + h(t)) / chi3``, integrated by LSODA (implicit: its rate
    chi4/chi3 reaches -1e3 1/s and beyond across a design grid) at ``rtol``;
    for chi3 = 0, ``w = -h / chi4`` (Lemma 1.2). Tested equal to
    :meth:`~lti_microbots.planning.trajectory.Reference.input` of
    :func:`~lti_microbots.planning.trajectory.plan_reference`.

    Raises
    ------
    InputError
        Identical robots (no reference), a missing v1 when chi3 != 0.
    ComputationError
        The integration failed.
    """
    from scipy.integrate import solve_ivp

    from ...planning.trajectory import Reference, _scalar_forcing

    c = coefficients
    t = np.asarray(t, float)
    proto = Reference(c, gap, duration, x1_0, 0.0 if v1_0 is None else v1_0)
    fj = gap.jet(t, 2)
    if c.same_sensitivity:
        if abs(c.chi4) <= 1e-12 * c.alpha[0] * max(c.a):
            raise InputError("gap.expr", gap.text, "identical robots: chi3 = chi4 = 0, "
                             "Lemma 1 gives no reference")
        hj = proto._h_jet(t, 1)
        w, wd = -hj[0] / c.chi4, -hj[1] / c.chi4
    else:
        if v1_0 is None:
            raise InputError("reference.v1", "<missing>", "is required when chi3 != 0")
        lam = c.chi4 / c.chi3
        if lam * duration > 700.0:  # e^700 ~ 1e304: the reference leaves double range
            raise ComputationError(
                f"internal dynamics unstable: chi4/chi3 = {lam:.4g} 1/s, the reference grows "
                f"like exp({lam * duration:.3g}) over the horizon (beyond double range)")
        h_fast = _scalar_forcing(c, gap)
        sol = solve_ivp(lambda s, y: [lam * y[0] + h_fast(s) / c.chi3], (0.0, duration),
                        [v1_0], method="LSODA", dense_output=True, rtol=rtol,
                        atol=1e-3 * rtol * max(abs(v1_0), 1e-3), jac=lambda s, y: [[lam]])
        if not sol.success:
            raise ComputationError(f"the reference ODE (15) failed: {sol.message}")
        w = sol.sol(t)[0]
        wd = lam * w + proto._h_jet(t, 0)[0] / c.chi3
    f_m4 = fj[0] ** -4.0
    return (2 * wd + (c.a[0] + c.a[1]) * w + (c.e[0] - c.e[1]) * f_m4 - fj[2]
            - c.a[1] * fj[1]) / (c.alpha[0] + c.alpha[1])


def _empty_figures(scenario) -> dict:
    c = scenario.coefficients
    return {"C1": False, "C2": False, "C3": False, "controllable": False, "checked": False,
            "min_det_scaled": None,
            "min_abs_det": None, "gramian_eigenvalues": None, "gramian_min_resolved": None,
            "gramian_min_eigenvalue": None, "gramian_condition": None,
            "gramian_condition_limit": None, "critical_gaps": None,
            "critical_gap_distance": None, "peak_ur": None,
            "u_max": scenario.controller.u_max, "ur_within_limit": None,
            "energy_gap_change": None, "energy_gap_free": None, "contact": None,
            "internal_rate": None if c.same_sensitivity else c.chi4 / c.chi3,
            "warnings": [], "reason": None}


def two_robot_figures(scenario, settings: AtlasSettings) -> dict:
    """Every atlas figure of one two-robot design (see the module notes); never raises.

    ``reason`` names the first failed stage (``gap``, ``gramian``, ``planning``;
    a reference along which the robots touch is a ``planning`` reason, its
    figures kept), ``warnings`` what ``plan`` would warn about (contact,
    unstable internal dynamics, |u_r| > u_max).

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        A validated two-robot scenario.
    settings : AtlasSettings
        Tolerances and horizons of the figures.

    Returns
    -------
    dict
        JSON-ready values (SI; None where a stage failed): C1-C3,
        ``controllable``, Gramian eigenvalues and energies, ``reason``,
        ``warnings`` and ``timing`` [s].
    """
    from ...ltv.controllability import check_conditions, critical_gaps, det_gamma_scale
    from ...ltv.linearization import input_matrix_jet, state_matrix_jet
    from ...ltv.system import silverman_meadows
    from ...planning.trajectory import describe_times

    c = scenario.coefficients
    T = scenario.simulation.duration
    out = _empty_figures(scenario)
    gaps = critical_gaps(c)
    out["critical_gaps"] = gaps if isinstance(gaps, list) else None
    out["C1"] = bool(c.e != (0.0, 0.0))
    out["C2"] = bool(c.a[0] != c.a[1] or c.alpha[0] != c.alpha[1])
    t = np.linspace(0.0, T, settings.points)
    timing = out["timing"] = {}
    lap = _stage_timer(timing)

    try:
        if scenario.reference.start == "measured":  # the joined gap of plan_scenario
            from ..controllability import plan_scenario

            ref = plan_scenario(scenario)
            gap = ref.gap
        else:
            ref, gap = None, scenario.gap
        with np.errstate(all="ignore"):
            f_jet = gap.check_finite(t, 3)
        if not np.all(f_jet[0] > 0):
            i = int(np.argmax(~(f_jet[0] > 0)))
            raise InputError("gap.expr", gap.text,
                             f"f(t) must be > 0: f({t[i]:.6g} s) = {f_jet[0][i]:.6g} m")
        gamma = silverman_meadows(state_matrix_jet(c, f_jet), input_matrix_jet(c, 3, t.size))
        det = np.linalg.det(gamma)
        cond = check_conditions(c, gap, t, det=det, gamma=gamma)
        for k in ("C1", "C2", "C3"):
            out[k] = bool(cond.satisfied[k])
        out["controllable"] = bool(cond.all)
        out["checked"] = True
        with np.errstate(divide="ignore", invalid="ignore"):
            out["min_det_scaled"] = float(np.min(np.abs(det) / det_gamma_scale(c, f_jet)))
        out["min_abs_det"] = float(np.min(np.abs(det)))
        if out["critical_gaps"]:
            out["critical_gap_distance"] = float(min(np.min(np.abs(f_jet[0] - g))
                                                     for g in out["critical_gaps"]))
        if c.contact_distance > 0:
            touch = f_jet[0] <= c.contact_distance
            out["contact"] = bool(touch.any())
            if touch.any():
                out["warnings"].append(f"contact: f(t) <= r1 + r2 = "
                                       f"{c.contact_distance * 1e3:.4g} mm at "
                                       f"{describe_times(t, touch)}")
    except _ERRORS as exc:
        out["reason"] = _reason("gap", exc)
        lap("conditions")
        return out
    lap("conditions")
    try:
        B = np.array([[0.0], [0.0], [c.alpha[0]], [c.alpha[1]]])
        fig = gramian_figure(_state_matrix_along(c, gap), B, horizon=T, settings=settings)
        out.update(fig.atlas_keys())
        out.update(gap_change_energies(fig))
    except _ERRORS as exc:
        out["reason"] = _reason("gramian", exc)
    lap("gramian")
    try:
        tu = np.linspace(0.0, T, settings.input_points)
        if ref is not None:
            ur = ref.input(tu)
        else:
            ur = reference_input(c, gap, scenario.reference.x1, scenario.reference.v1, T, tu,
                                 rtol=settings.plan_rtol)
        if not np.all(np.isfinite(ur)):
            raise ComputationError("u_r is not finite on the horizon")
        out["peak_ur"] = float(np.max(np.abs(ur)))
        rate = out["internal_rate"]
        if rate is not None and rate > 0:
            out["warnings"].append(f"internal dynamics unstable: chi4/chi3 = {rate:.4g} 1/s > 0")
        u_max = scenario.controller.u_max
        if u_max is not None:
            out["ur_within_limit"] = bool(out["peak_ur"] <= u_max)
            if not out["ur_within_limit"]:
                out["warnings"].append(f"infeasible under the actuator limit: max |u_r| = "
                                       f"{out['peak_ur']:.4g} T/m > u_max = {u_max:.4g} T/m")
    except _ERRORS as exc:
        if out["reason"] is None:
            out["reason"] = _reason("planning", exc)
    _contact_reason(out)
    lap("planning")
    return out
