"""Design atlas: Proposition 1 and its cost over a grid of robot designs.

``lti-microbots atlas SCENARIO --vary KEY=LO:HI[:N] [--vary ...]`` takes the
scenario's parsed TOML document, sets the varied keys (``design.radius[1]``,
``design.magnetic_ratio[0]``, ``design.viscosity``, ``normalized.alpha[1]``,
...) to every point of the grid, validates each modified document with the
scenario loader's own rules (:func:`~lti_microbots.scenario.scenario_from_dict`)
and computes, along the reference that ``plan`` would plan for that design:

* ``C1``, ``C2``, ``C3``: Proposition 1 (:func:`~lti_microbots.controllability.
  check_conditions` on the numeric det Gamma of the Silverman-Meadows recursion),
  always booleans: true only when checked and satisfied; ``checked`` is false
  when C3 could not be checked (no reference: see ``reason``), and then
  ``C3`` and ``controllable`` are false (not established), C1 and C2 still
  those of the coefficients;
* ``min_det_scaled``: ``min_t |det Gamma(t)| / s(t)``, with ``s`` the size of
  the terms of (13) (:func:`~lti_microbots.controllability.det_gamma_scale`):
  dimensionless, 1 when no cancellation, 0 on a critical gap;
* the whole-horizon reachability Gramian ``W_r(0, T)`` of (8), state in mm and
  mm/s: its eigenvalues with the unresolved ones ``None`` (:func:`gramian_figure`,
  the one place that decides what is resolved), the smallest resolved one,
  the smallest one and the condition number (``None`` when not resolved);
* the critical gaps f* of (9) and how close the reference gap comes to them;
* ``peak_ur``: ``max_t |u_r(t)|`` [T/m] against ``u_max``;
* the minimum input energy of the standard gap change (:data:`GAP_CHANGE`):
  ``energy_gap_change``, steering the linearization (8) from the reference
  start (zero deviation at t = 0) to the deviation ``[+0.5, -0.5, 0, 0] mm``
  (gap +1 mm, centroid and velocities on the reference) at t = T, i.e.
  ``d^T W_r^-1 d``; and ``energy_gap_free``, the least energy that changes the
  gap by 1 mm at T with the rest of the final state free, ``1 / (c^T W_r c)``,
  ``c = [1, -1, 0, 0]`` (mm). Both in (T/m)^2 s.

A design whose planning or analysis fails (a gap that is not positive, an
overflowing Gramian, identical robots, ...) gets a ``reason`` and ``None``
figures; it never stops the atlas. The grid points run in chunks on any
:class:`concurrent.futures.Executor` through the Monte Carlo study's executor
helper.

:data:`ROW_EVALUATORS` maps a number of robots to its figure function:
:func:`two_robot_figures` for N = 2 (above) and :func:`row_figures` for any
N >= 3. There is no Lemma 1 or Proposition 1 for N > 2, so a row is evaluated
along a fixed, documented open-loop probe (:data:`ROW_PROBE_INPUT`, the input of
``analysis/nrobots_report.py``: pieces [0.02, -0.01, 0.016, -0.02, 0.01] T/m
over :data:`ROW_PROBE_DURATION` = 1 s from rest, robot 1 at 0, neighbour gaps
:data:`ROW_PROBE_GAP` = 20 mm) and its keys are the N-robot analogues:

* ``C1``: interaction present (some ``e_ij > 0``), necessary: without it the
  N-1 differences of ``w_i = (v_i + a_i p_i)/alpha_i`` are invariant;
* ``C2``: not all robots identical (not all ``a_i`` equal, or not all
  ``alpha_i`` equal), necessary: identical robots have an autonomous relative
  motion;
* ``C3``: the probe's Gramian has rank 2N at the stated resolution (all 2N
  eigenvalues resolved by :func:`gramian_figure`), sufficient for
  controllability of the linearization along the probe;
* ``controllable`` = C1 and C2 and C3, ``checked`` = the Gramian was computed;
* ``gramian_rank``: resolved eigenvalues; ``min_clearance``: the probe's
  smallest ``gap - (r_i + r_{i+1})`` [m]; ``peak_ur``: the probe's ``max |u|``;
  ``min_det_scaled``, ``critical_gaps``, ``internal_rate``: ``None`` (no closed
  form for N > 2);
* the standard gap change of a row: every gap +1 mm, mean position and
  velocities on the probe (``d_p,i = 1 mm ((N-1)/2 - i)``; for N = 2 the pair's
  ``[+0.5, -0.5]``), ``energy_gap_change = d^T W^-1 d``; ``energy_gap_free =
  g^T (C W C^T)^-1 g`` with ``C`` the gap operator and ``g`` 1 mm per gap
  (:func:`row_gap_change_energies`).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field

import numpy as np

from .atlas_grid import (
    DEFAULT_POINTS_PER_AXIS,
    MAX_POINTS,
    VaryAxis,
    check_axes,
    grid_values,
    parse_vary,
    resolve_axis,
    scenario_data,
    set_value,
)
from .errors import ComputationError, InputError
from .scenario import scenario_from_dict

__all__ = [
    "GAP_CHANGE",
    "MM_SCALING",
    "DEFAULT_POINTS_PER_AXIS",
    "MAX_POINTS",
    "ROW_EVALUATORS",
    "AtlasSettings",
    "VaryAxis",
    "GramianFigure",
    "AtlasChunk",
    "AtlasResult",
    "scenario_data",
    "parse_vary",
    "resolve_axis",
    "check_axes",
    "grid_values",
    "resolved_eigenvalues",
    "gramian_figure",
    "gap_change_energies",
    "two_robot_figures",
    "ROW_PROBE_INPUT",
    "ROW_PROBE_GAP",
    "ROW_PROBE_DURATION",
    "row_probe",
    "row_state_matrix",
    "row_gap_change_energies",
    "row_figures",
    "evaluate_point",
    "evaluate_chunk",
    "run_atlas",
]

#: The standard gap change [m]: +1 mm on p1 - p2, split evenly (p1 +0.5 mm, p2 -0.5 mm).
GAP_CHANGE = 1e-3
#: Gramian state scales [m, m, m/s, m/s]: the state in mm and mm/s.
MM_SCALING = (1e-3, 1e-3, 1e-3, 1e-3)


# ---------------------------------------------------------------------------
# the grid


@dataclass(frozen=True)
class AtlasSettings:
    """How each design is evaluated.

    Attributes
    ----------
    points : int
        Samples of det Gamma and the conditions on [0, T] (as ``controllability``).
    input_points : int
        Samples of u_r on [0, T] for its peak.
    gramian_rtol : float
        Target of the Gramian's step-halving error, relative to ``||W||``
        (:func:`~lti_microbots.atlas_gramian.magnus_reachability_gramian`).
    plan_rtol : float
        Relative tolerance of the reference ODE (15) (``plan`` uses 1e-13; the
        atlas needs only the peak of u_r, tested equal to ``plan``'s).
    row_gramian_rtol : float
        ``gramian_rtol`` for rows of N >= 3 robots: their Gramian's condition
        along the probe is 1e9-1e11 (reports/design/nrobots.md), beyond what
        1e-8 resolves.
    """

    points: int = 501
    input_points: int = 2001
    gramian_rtol: float = 1e-8
    plan_rtol: float = 1e-6
    row_gramian_rtol: float = 1e-12


# ---------------------------------------------------------------------------
# figures of one design


@dataclass(frozen=True)
class GramianFigure:
    """What the atlas reports of a Gramian.

    Attributes
    ----------
    eigenvalues : ndarray
        All eigenvalues, ascending (scaled state: mm^2 / ((T/m)^2 s) per pair).
    resolved : ndarray of bool
        Which of them the computation resolves.
    condition_limit : float
        Largest condition number the computation resolves (``lambda_max / (10 floor)``).
    floor : float
        Bound on the error of every eigenvalue (same units).
    steps : int
        Steps of the finest grid.
    W : ndarray
        The Gramian (scaled state).
    criterion : str
        The rule that decided ``resolved``.
    """

    eigenvalues: np.ndarray
    resolved: np.ndarray
    condition_limit: float
    W: np.ndarray
    criterion: str
    floor: float = 0.0
    steps: int = 0

    @property
    def min_resolved(self) -> float | None:
        """Smallest resolved eigenvalue (None if none is)."""
        ev = self.eigenvalues[self.resolved]
        return float(ev[0]) if ev.size else None

    @property
    def min_eigenvalue(self) -> float | None:
        """The smallest eigenvalue when resolved, else None."""
        return float(self.eigenvalues[0]) if self.resolved[0] else None

    @property
    def condition(self) -> float | None:
        """lambda_max / lambda_min when lambda_min is resolved, else None."""
        lo = self.min_eigenvalue
        return None if lo is None else float(self.eigenvalues[-1] / lo)


def resolved_eigenvalues(eigenvalues, *, floor: float) -> np.ndarray:
    """Mask of the eigenvalues ``lambda >= 10 floor`` (and finite).

    ``floor`` bounds the error of every eigenvalue (Weyl: ``|d lambda| <=
    ||dW||_2``), so a resolved eigenvalue is known to 10 % or better; one below
    is not reported.

    Parameters
    ----------
    eigenvalues : array_like (n,)
        Gramian eigenvalues [units of the Gramian, here mm^2 (T/m)^-2 s^-1 ...].
    floor : float
        Error bound of every eigenvalue, same units.

    Returns
    -------
    ndarray of bool (n,)
        True where the eigenvalue is resolved.

    Examples
    --------
    >>> from lti_microbots.atlas import resolved_eigenvalues
    >>> resolved_eigenvalues([1e-3, 1.0, float("nan")], floor=1e-2).tolist()
    [False, True, False]
    """
    ev = np.asarray(eigenvalues, float)
    if not (np.isfinite(floor) and floor >= 0):
        return np.zeros(ev.shape, bool)
    return np.isfinite(ev) & (ev >= 10.0 * floor) & (ev > 0)


def _criterion(settings: AtlasSettings, rtol: float | None = None) -> str:
    rtol = settings.gramian_rtol if rtol is None else rtol
    return ("resolved: lambda >= 10 x the error floor, floor = the 2-norm difference of the "
            "last two grids (Magnus steps, or their Richardson values, doubled until "
            f"<= {rtol:.0e} ||W||) + 100 n eps ||W||")


def gramian_figure(A_of, B, *, horizon: float, settings: AtlasSettings,
                   rtol: float | None = None) -> GramianFigure:
    """The whole-horizon reachability Gramian of (8) in mm, mm/s and what of it is resolved.

    The one function that decides "resolved" (:mod:`lti_microbots.atlas_gramian`,
    step-halving error, Weyl bound): swap it for another Gramian with a stated
    error floor and every atlas figure follows.

    Parameters
    ----------
    A_of : callable
        ``A_of(t) -> (K, n, n)``, the state matrix of (8) at K times [s] (n = 4 for
        two robots; any n = 2N with the states p1..pN, v1..vN).
    B : ndarray, shape (n, 1)
        Input matrix.
    horizon : float
        T [s]: the Gramian is W_r(0, T).
    settings : AtlasSettings
        Tolerances and horizons of the figures.
    rtol : float, optional
        Step-doubling target instead of ``settings.gramian_rtol``.

    Returns
    -------
    GramianFigure
        Eigenvalues in mm and mm/s units, their error floor and the resolved mask.
    """
    from .atlas_gramian import magnus_reachability_gramian

    rtol = settings.gramian_rtol if rtol is None else rtol
    B = np.atleast_2d(np.asarray(B, float))
    g = magnus_reachability_gramian(A_of, B, 0.0, horizon,
                                    scaling=np.full(B.shape[0], MM_SCALING[0]),
                                    rtol=rtol)
    mask = resolved_eigenvalues(g.eigenvalues, floor=g.floor)
    top = float(g.eigenvalues[-1])
    limit = top / (10.0 * g.floor) if g.floor > 0 else math.inf
    return GramianFigure(np.asarray(g.eigenvalues), mask, limit, np.asarray(g.W),
                         _criterion(settings, rtol), float(g.floor), int(g.steps))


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
        The gap change g [m] (default :data:`GAP_CHANGE`).

    Returns
    -------
    dict
        ``energy_gap_change`` and ``energy_gap_free`` [(T/m)^2 s], each None
        when not resolved.
    """
    g_mm = gap_change / MM_SCALING[0]
    n = fig.W.shape[0]  # states p1..pN, v1..vN: the gap p1 - p2 is the first pair
    d = np.zeros(n)
    d[:2] = [0.5 * g_mm, -0.5 * g_mm]
    c = np.zeros(n)
    c[:2] = [1.0, -1.0]
    W = fig.W
    full = None
    if fig.resolved.all():
        vals, vecs = np.linalg.eigh(W)
        full = float(np.sum((vecs.T @ d) ** 2 / vals))
    quad = float(c @ W @ c)
    free = g_mm**2 / quad if quad >= 10.0 * fig.floor * float(c @ c) and quad > 0 else None
    return {"energy_gap_change": full, "energy_gap_free": free}


def _state_matrix_along(coefficients, gap):
    """``A_of(t) -> (N, 4, 4)``: (8) along a gap (it depends on the reference only via f)."""
    from .linearization import state_matrix_jet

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
    :meth:`~lti_microbots.trajectory.Reference.input` of
    :func:`~lti_microbots.trajectory.plan_reference`.

    Raises
    ------
    InputError
        Identical robots (no reference), a missing v1 when chi3 != 0.
    ComputationError
        The integration failed.
    """
    from scipy.integrate import solve_ivp

    from .trajectory import Reference, _scalar_forcing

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


def _reason(stage: str, exc: Exception) -> str:
    return f"{stage}: {exc}".replace("\n", " ")


_ERRORS = (InputError, ComputationError, FloatingPointError, ValueError, ZeroDivisionError,
           OverflowError, np.linalg.LinAlgError)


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


def _stage_timer(timing: dict):
    """``lap(stage)``: store the seconds since the previous lap (or creation) under ``stage``."""
    clock = [time.perf_counter()]

    def lap(stage):
        now = time.perf_counter()
        timing[stage] = now - clock[0]
        clock[0] = now

    return lap


def two_robot_figures(scenario, settings: AtlasSettings) -> dict:
    """Every atlas figure of one two-robot design (see the module notes); never raises.

    ``reason`` names the first failed stage (``gap``, ``gramian``, ``planning``;
    a reference along which the robots touch is a ``planning`` reason, its
    figures kept), ``warnings`` what ``plan`` would warn about (contact,
    unstable internal dynamics, |u_r| > u_max).

    Parameters
    ----------
    scenario : lti_microbots.scenario.Scenario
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
    from .controllability import check_conditions, critical_gaps, det_gamma_scale
    from .linearization import input_matrix_jet, state_matrix_jet
    from .ltv import silverman_meadows
    from .trajectory import describe_times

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
            from .controllability_study import plan_scenario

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
        out["gramian_eigenvalues"] = [float(v) if ok else None
                                      for v, ok in zip(fig.eigenvalues, fig.resolved,
                                                       strict=True)]
        out["gramian_min_resolved"] = fig.min_resolved
        out["gramian_min_eigenvalue"] = fig.min_eigenvalue
        out["gramian_condition"] = fig.condition
        out["gramian_condition_limit"] = fig.condition_limit
        out["gramian_steps"] = fig.steps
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
    if out["contact"] and out["reason"] is None:  # the robots would touch: no usable plan
        out["reason"] = "planning: " + next(w for w in out["warnings"]
                                            if w.startswith("contact"))
    lap("planning")
    return out


def _robots(scenario) -> int:
    return int(scenario.n_robots)


# ---------------------------------------------------------------------------
# rows of N >= 3 robots (no Lemma 1: a fixed open-loop probe)

#: The row's probe input [T/m], piecewise constant on equal pieces (the input of
#: ``analysis/nrobots_report.py``).
ROW_PROBE_INPUT = (0.02, -0.01, 0.016, -0.02, 0.01)
#: Neighbour gaps [m] of the probe's start (from rest, robot 1 at 0).
ROW_PROBE_GAP = 20e-3
#: Probe horizon T [s].
ROW_PROBE_DURATION = 1.0


def row_probe(coefficients):
    """The exact response of the row to the probe input.

    From rest, ``p_i(0) = -i ROW_PROBE_GAP`` [m], input :data:`ROW_PROBE_INPUT`
    [T/m] on equal pieces of ``[0, ROW_PROBE_DURATION]``: the dense solutions of
    :func:`~lti_microbots.maneuver.maneuver_from_input` (DOP853, rtol 1e-12),
    integrated once (``maneuver_from_input`` integrates twice; tested equal),
    ``min_clearance`` on the same 20 samples per piece, ``target_gaps`` the gaps
    reached.

    Parameters
    ----------
    coefficients : lti_microbots.row.RowCoefficients
        The row of N robots.

    Returns
    -------
    lti_microbots.maneuver.ManeuverPlan
        The probe's exact reference.

    Raises
    ------
    ComputationError
        The integration failed (typically the robots collide: the interaction
        diverges as the gap closes).
    """
    from . import row as rowmod
    from .maneuver import ManeuverPlan, reference_segments

    c = coefficients
    n = c.n_robots
    x0 = np.concatenate([-ROW_PROBE_GAP * np.arange(n), np.zeros(n)])
    u = np.asarray(ROW_PROBE_INPUT, float)
    t_nodes = np.linspace(0.0, ROW_PROBE_DURATION, u.size + 1)
    segs = reference_segments(c, x0, t_nodes, u)
    plan = ManeuverPlan(c, t_nodes, u, x0, np.zeros(n - 1), None, 0.0,
                        float(np.sum(u**2 * np.diff(t_nodes))), np.zeros(n - 1),
                        np.zeros(n - 1), math.nan, True, "probe", 0, segs)
    dense = np.linspace(0.0, ROW_PROBE_DURATION, 20 * u.size + 1)
    xs = plan.state(dense)
    clearance = float(np.min(rowmod.gaps(xs) - np.asarray(c.contact_distances)))
    xT = xs[-1]
    return ManeuverPlan(c, t_nodes, u, x0, rowmod.gaps(xT), None, 0.0, plan.energy,
                        np.zeros(n - 1), xT[n:-1] - xT[n + 1:], clearance, clearance > 0,
                        "probe", 0, segs)


def row_probe_contact(coefficients) -> float | None:
    """First time [s] at which neighbours touch along the probe (None if they do not).

    A terminal event on ``min_i (p_i - p_{i+1} - (r_i + r_{i+1}))`` (DOP853, rtol
    1e-9), used to explain a probe that :func:`row_probe` cannot integrate.
    """
    from scipy.integrate import solve_ivp

    from . import row as rowmod

    c = coefficients
    n = c.n_robots
    contact = np.asarray(c.contact_distances)
    x = np.concatenate([-ROW_PROBE_GAP * np.arange(n), np.zeros(n)])
    u = np.asarray(ROW_PROBE_INPUT, float)
    nodes = np.linspace(0.0, ROW_PROBE_DURATION, u.size + 1)

    def touch(t, y):
        return float(np.min(rowmod.gaps(y) - contact))

    touch.terminal = True
    for k in range(u.size):
        sol = solve_ivp(lambda t, y, uk=float(u[k]): rowmod.dynamics(t, y, uk, c),
                        (nodes[k], nodes[k + 1]), x, method="DOP853", rtol=1e-9,
                        atol=1e-12, events=touch)
        if sol.t_events[0].size:
            return float(sol.t_events[0][0])
        if not sol.success:
            return None
        x = sol.y[:, -1]
    return None


def row_state_matrix(plan):
    """The row's analytic Jacobian along a plan's exact state, as a function of time.

    Parameters
    ----------
    plan : lti_microbots.maneuver.ManeuverPlan
        A plan with its exact reference (e.g. :func:`row_probe`).

    Returns
    -------
    callable
        ``A_of(t) -> ndarray (K, 2N, 2N)`` at K times ``t`` [s] (SI units).
    """
    from . import row as rowmod

    c = plan.coefficients

    def A_of(t):
        return rowmod.jacobian_state(plan.state(np.atleast_1d(np.asarray(t, float))), c)

    return A_of


def row_gap_change_energies(fig: GramianFigure, n_robots: int, *,
                            gap_change: float = GAP_CHANGE) -> dict:
    """Minimum energies of the row's standard gap change (every gap + ``gap_change``).

    ``energy_gap_change = d^T W^-1 d``, ``d_p,i = g ((N-1)/2 - i)`` (mm; mean
    position and velocities unchanged), None unless every eigenvalue is
    resolved; ``energy_gap_free = g^T (C W C^T)^-1 g`` with ``C`` the (N-1) x 2N
    gap operator (``p_i - p_{i+1}``) and ``g`` = ``gap_change`` per gap: the least
    energy with the rest of the final state free, None unless the smallest
    eigenvalue of ``C W C^T`` is ``>= 10 floor ||C||_2^2`` (Weyl). For N = 2 both
    equal :func:`gap_change_energies`.

    Parameters
    ----------
    fig : GramianFigure
        The row's Gramian (mm units) and its floor.
    n_robots : int
        Number of robots N.
    gap_change : float, optional
        Change of every gap [m] (default :data:`GAP_CHANGE`).

    Returns
    -------
    dict
        ``energy_gap_change`` and ``energy_gap_free`` [(T/m)^2 s], each None
        when not resolved.
    """
    g_mm = gap_change / MM_SCALING[0]
    n = int(n_robots)
    W = fig.W
    d = np.zeros(2 * n)
    d[:n] = g_mm * ((n - 1) / 2.0 - np.arange(n))
    C = np.zeros((n - 1, 2 * n))
    C[np.arange(n - 1), np.arange(n - 1)] = 1.0
    C[np.arange(n - 1), np.arange(1, n)] = -1.0
    full = None
    if fig.resolved.all():
        vals, vecs = np.linalg.eigh(W)
        full = float(np.sum((vecs.T @ d) ** 2 / vals))
    G = C @ W @ C.T
    gv, gV = np.linalg.eigh(0.5 * (G + G.T))
    free = None
    if gv[0] > 0 and gv[0] >= 10.0 * fig.floor * np.linalg.norm(C, 2) ** 2:
        g = np.full(n - 1, g_mm)
        free = float(np.sum((gV.T @ g) ** 2 / gv))
    return {"energy_gap_change": full, "energy_gap_free": free}


def row_figures(scenario, settings: AtlasSettings) -> dict:
    """Every atlas figure of one row of N >= 3 robots along the probe (module notes); never raises.

    Keys as :func:`two_robot_figures` (C1-C3 the N-robot analogues, ``None``
    where there is no closed form) plus ``n_robots``, ``gramian_rank`` and
    ``min_clearance``. ``reason`` names the first failed stage (``planning``:
    the probe could not be integrated, or the robots touch along it, figures
    kept; ``gramian``).

    Parameters
    ----------
    scenario : lti_microbots.scenario.Scenario
        A validated scenario with a row.
    settings : AtlasSettings
        Tolerances of the figures.

    Returns
    -------
    dict
        JSON-ready values (SI; None where a stage failed).
    """
    from . import row as rowmod

    c = scenario.row
    n = c.n_robots
    a, alpha, e = c.arrays()
    out = _empty_figures_row(scenario)
    timing = out["timing"] = {}
    lap = _stage_timer(timing)

    out["C1"] = bool(np.any(e > 0))
    out["C2"] = bool(np.any(a != a[0]) or np.any(alpha != alpha[0]))
    peak = float(max(abs(u) for u in ROW_PROBE_INPUT))
    out["peak_ur"] = peak
    u_max = scenario.controller.u_max if scenario.controller is not None else None
    out["u_max"] = u_max
    if u_max is not None:
        out["ur_within_limit"] = bool(peak <= u_max)
        if not out["ur_within_limit"]:
            out["warnings"].append(f"the probe exceeds the actuator limit: max |u| = "
                                   f"{peak:.4g} T/m > u_max = {u_max:.4g} T/m")
    lap("conditions")
    try:
        plan = row_probe(c)
        out["min_clearance"] = float(plan.min_clearance)
        out["contact"] = bool(not plan.min_clearance > 0)
        if out["contact"]:
            out["warnings"].append(f"contact: the robots touch along the probe (clearance "
                                   f"{plan.min_clearance * 1e3:.4g} mm)")
    except _ERRORS as exc:
        t_touch = row_probe_contact(c)
        if t_touch is not None:
            out["contact"] = True
            out["reason"] = (f"planning: contact: the robots touch along the probe at t = "
                             f"{t_touch:.4g} s (the interaction diverges as a gap closes)")
        else:
            out["reason"] = _reason("planning", exc)
        lap("planning")
        return out
    lap("planning")
    try:
        B = rowmod.input_matrix(c)[:, :1]
        fig = gramian_figure(row_state_matrix(plan), B, horizon=plan.duration, settings=settings,
                             rtol=settings.row_gramian_rtol)
        out["gramian_eigenvalues"] = [float(v) if ok else None
                                      for v, ok in zip(fig.eigenvalues, fig.resolved,
                                                       strict=True)]
        out["gramian_rank"] = int(np.sum(fig.resolved))
        out["gramian_min_resolved"] = fig.min_resolved
        out["gramian_min_eigenvalue"] = fig.min_eigenvalue
        out["gramian_condition"] = fig.condition
        out["gramian_condition_limit"] = fig.condition_limit
        out["gramian_steps"] = fig.steps
        out.update(row_gap_change_energies(fig, n))
        out["C3"] = bool(fig.resolved.all())
        out["checked"] = True
        out["controllable"] = bool(out["C1"] and out["C2"] and out["C3"])
        if out["C3"] and not (out["C1"] and out["C2"]):
            out["warnings"].append("inconsistent: Gramian rank 2N resolved although C1 or C2 "
                                   "fails (an error floor too small?)")
    except _ERRORS as exc:
        out["reason"] = _reason("gramian", exc)
    lap("gramian")
    if out["contact"] and out["reason"] is None:
        out["reason"] = "planning: " + next(w for w in out["warnings"]
                                            if w.startswith("contact"))
    return out


def _empty_figures_row(scenario) -> dict:
    return {"n_robots": int(scenario.n_robots), "C1": False, "C2": False, "C3": False,
            "controllable": False, "checked": False, "min_det_scaled": None,
            "min_abs_det": None, "gramian_eigenvalues": None, "gramian_rank": None,
            "gramian_min_resolved": None, "gramian_min_eigenvalue": None,
            "gramian_condition": None, "gramian_condition_limit": None,
            "critical_gaps": None, "critical_gap_distance": None, "peak_ur": None,
            "u_max": None, "ur_within_limit": None, "energy_gap_change": None,
            "energy_gap_free": None, "contact": None, "min_clearance": None,
            "internal_rate": None, "warnings": [], "reason": None}


class _RowEvaluators(dict):
    """``ROW_EVALUATORS[N]``: the registered function, else :func:`row_figures` for N >= 3."""

    def get(self, key, default=None):
        if key in self:
            return self[key]
        if isinstance(key, (int, np.integer)) and key >= 3:
            return row_figures
        return default


#: Figure function per number of robots: ``f(scenario, settings) -> dict``:
#: :func:`two_robot_figures` for 2, :func:`row_figures` for 3 (and, through
#: ``get``, any N >= 3).
ROW_EVALUATORS: dict[int, Callable] = _RowEvaluators({2: two_robot_figures, 3: row_figures})


def evaluate_point(data: dict, axes, values, settings: AtlasSettings) -> dict:
    """One grid point: set ``values`` on a copy of ``data``, validate, compute the figures.

    Parameters
    ----------
    data : dict
        The parsed scenario document (not modified).
    axes : sequence of VaryAxis
        The varied keys.
    values : sequence of float
        One SI value per axis.
    settings : AtlasSettings
        Tolerances of the figures.

    Returns
    -------
    dict
        ``values``, the figures of :func:`two_robot_figures` or
        :func:`row_figures` (or a ``reason`` when the point is not a valid
        scenario), ``seconds`` and ``cpu_seconds`` [s].
    """
    start, cpu = time.perf_counter(), time.process_time()
    trial = copy.deepcopy(data)
    for ax, v in zip(axes, values, strict=True):
        set_value(trial, ax, value=v)
    try:
        scenario = scenario_from_dict(trial, "<atlas>")
    except InputError as exc:
        out = {"C1": False, "C2": False, "C3": False, "controllable": False, "checked": False,
               "reason": _reason("scenario", exc), "warnings": []}
    else:
        loaded = time.perf_counter() - start
        evaluator = ROW_EVALUATORS.get(_robots(scenario))
        if evaluator is None:
            out = {"C1": False, "C2": False, "C3": False, "controllable": False,
                   "checked": False, "warnings": [],
                   "reason": f"no atlas figures for {_robots(scenario)} robots"}
        else:
            out = evaluator(scenario, settings)
            out.setdefault("timing", {})["scenario"] = loaded
    out = {"values": [float(v) for v in values], **out}
    out["seconds"] = time.perf_counter() - start
    out["cpu_seconds"] = time.process_time() - cpu
    return out


@dataclass(frozen=True)
class AtlasChunk:
    """Grid points for one worker (``start`` and ``inputs``, as the executor helper needs).

    Attributes
    ----------
    start : int
        Index of the chunk's first point in the grid.
    inputs : tuple of tuple of float
        The points' values (one SI value per axis).
    data : dict
        The parsed scenario document.
    axes : tuple of VaryAxis
        The varied keys.
    settings : AtlasSettings
        Tolerances of the figures.
    """

    start: int
    inputs: tuple
    data: dict
    axes: tuple
    settings: AtlasSettings

    def __len__(self) -> int:
        return len(self.inputs)


def evaluate_chunk(task: AtlasChunk) -> list[dict]:
    """Evaluate every point of a chunk (runs in a worker).

    Parameters
    ----------
    task : AtlasChunk
        The chunk.

    Returns
    -------
    list of dict
        :func:`evaluate_point` of each point, in order.
    """
    return [evaluate_point(task.data, task.axes, v, task.settings) for v in task.inputs]


# ---------------------------------------------------------------------------
# the atlas


@dataclass(frozen=True)
class AtlasResult:
    """An atlas: the axes, the scenario's own design and one figure dict per point.

    Attributes
    ----------
    scenario : str
        Scenario name.
    axes : tuple of VaryAxis
        The varied keys.
    nominal : tuple of float
        The scenario's own values of the varied keys (SI).
    points : tuple of dict
        Per grid point (first axis slowest): ``values`` and the figures.
    settings : AtlasSettings
        Tolerances and horizons of the figures.
    elapsed : float
        Wall time [s] of the whole atlas (validation, workers, assembly).
    workers : int
        Worker processes used.
    chunk_size : int
        Points per chunk.
    criterion : str
        The Gramian resolution rule.
    notes : tuple of str
        Free notes (the report puts the machine's load here).
    n_robots : int
        N of the scenario (2: Proposition 1 along the reference; >= 3: the probe).
    """

    scenario: str
    axes: tuple
    nominal: tuple
    points: tuple
    settings: AtlasSettings
    elapsed: float
    workers: int
    chunk_size: int
    criterion: str = ""
    notes: tuple = field(default=())
    n_robots: int = 2

    @property
    def keys(self) -> list[str]:
        """The varied keys, in axis order."""
        return [ax.key for ax in self.axes]

    @property
    def cpu_seconds_per_point(self) -> float:
        """Mean evaluation time of one point [s] (in its worker)."""
        return float(np.mean([p["seconds"] for p in self.points]))

    @property
    def cpu_time_per_point(self) -> float:
        """Mean CPU time of one point [s] (its worker's process time: not the machine's load)."""
        return float(np.mean([p.get("cpu_seconds", math.nan) for p in self.points]))

    def to_dict(self) -> dict:
        """JSON object (docs/atlas.md): ``keys``, ``points`` and the definitions; SI units."""
        from .jsonable import json_safe

        return json_safe({
            "scenario": self.scenario,
            "keys": self.keys,
            "axes": [{"key": a.key, "lo": a.lo, "hi": a.hi, "n": a.n,
                      "values": a.values.tolist()} for a in self.axes],
            "nominal": list(self.nominal),
            "points": list(self.points),
            "gap_change": GAP_CHANGE,
            "gramian": {"t0": 0.0, "kind": "reachability", "scaling": list(MM_SCALING),
                        "units": "mm^2/((T/m)^2 s)", "criterion": self.criterion},
            "units": {"min_det_scaled": "1", "min_abs_det": "SI (det of Gamma of (8))",
                      "gramian_eigenvalues": "mm^2/((T/m)^2 s)", "critical_gaps": "m",
                      "critical_gap_distance": "m", "peak_ur": "T/m", "u_max": "T/m",
                      "energy_gap_change": "(T/m)^2 s", "energy_gap_free": "(T/m)^2 s",
                      "internal_rate": "1/s", "seconds": "s", "cpu_seconds": "s",
                      "timing": "s"},
            "settings": {"points": self.settings.points,
                         "input_points": self.settings.input_points,
                         "gramian_rtol": self.settings.gramian_rtol,
                         "plan_rtol": self.settings.plan_rtol,
                         "row_gramian_rtol": self.settings.row_gramian_rtol},
            "n_robots": self.n_robots,
            "probe": None if self.n_robots == 2 else {
                "input": list(ROW_PROBE_INPUT), "gap": ROW_PROBE_GAP,
                "duration": ROW_PROBE_DURATION, "units": {"input": "T/m", "gap": "m",
                                                          "duration": "s"}},
            "elapsed_s": self.elapsed,
            "cpu_seconds_per_point": self.cpu_seconds_per_point,
            "cpu_time_per_point": self.cpu_time_per_point,
            "workers": self.workers,
            "chunk_size": self.chunk_size,
            "notes": list(self.notes),
        })


def _chunk_size(points: int, workers: int) -> int:
    """Points per chunk: about four chunks per worker (the cost varies across designs)."""
    return max(1, math.ceil(points / (4 * max(1, workers))))


def run_atlas(scenario, axes, *, settings: AtlasSettings | None = None,
              executor: Executor | None = None, workers: int = 1,
              chunk_size: int | None = None,
              progress: Callable[[int], None] | None = None) -> AtlasResult:
    """Compute an atlas over the grid of ``axes`` (see the module notes).

    Parameters
    ----------
    scenario : str, Path or dict
        Built-in name, path to a ``.toml`` file, or an already parsed document.
    axes : sequence of VaryAxis or str
        The axes (``"KEY=LO:HI[:N]"`` strings are parsed).
    settings : AtlasSettings, optional
        Tolerances and horizons of the figures (default ``AtlasSettings()``).
    executor : concurrent.futures.Executor, optional
        Where the chunks run (a process pool, a dask client's executor, ...);
        default: this process when ``workers == 1``, else a process pool.
    workers : int
        Worker processes when no executor is given.
    chunk_size : int, optional
        Points per chunk (never changes a result).
    progress : callable, optional
        Called with the number of points of each finished chunk.

    Raises
    ------
    InputError
        Bad axes (see :func:`check_axes`) or scenario.

    Returns
    -------
    AtlasResult
        The grid, one dict of figures per point, the settings and timings.
    """
    from .montecarlo import execute_chunks

    t_start = time.perf_counter()
    settings = settings or AtlasSettings()
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise InputError("workers", workers, "must be an integer >= 1")
    if isinstance(scenario, dict):
        data, source = copy.deepcopy(scenario), "<dict>"
    else:
        data, source = scenario_data(scenario)
    base = scenario_from_dict(copy.deepcopy(data), source)  # the scenario itself is valid
    axes = tuple(parse_vary(a) if isinstance(a, str) else a for a in axes)
    nominal = check_axes(data, axes)
    values = grid_values(axes)
    size = chunk_size or _chunk_size(len(values), workers)
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
        raise InputError("chunk_size", size, "must be an integer >= 1")
    tasks = [AtlasChunk(s, tuple(values[s:s + size]), data, axes, settings)
             for s in range(0, len(values), size)]
    parts = execute_chunks(tasks, executor, workers, progress, run=evaluate_chunk, what="points")
    points = tuple(p for task in tasks for p in parts[task.start])
    n_robots = _robots(base)
    rtol = settings.gramian_rtol if n_robots == 2 else settings.row_gramian_rtol
    return AtlasResult(base.name, axes, nominal, points, settings,
                       time.perf_counter() - t_start, int(workers), int(size),
                       _criterion(settings, rtol), n_robots=n_robots)
