"""Atlas figures of a row of N >= 3 robots, along a fixed open-loop probe.

There is no Lemma 1 or Proposition 1 for N > 2, so a row is evaluated along a
fixed, documented open-loop probe (:data:`ROW_PROBE_INPUT`, the input of
``analysis/nrobots_report.py``: pieces [0.02, -0.01, 0.016, -0.02, 0.01] T/m
over :data:`ROW_PROBE_DURATION` = 1 s from rest, robot 1 at 0, neighbour gaps
:data:`ROW_PROBE_GAP` = 20 mm) and the keys of :func:`row_figures` are the
N-robot analogues of the pair's
(:func:`~lti_microbots.studies.atlas.pair.two_robot_figures`):

* ``C1``: interaction present (some ``e_ij > 0``), necessary: without it the
  N-1 differences of ``w_i = (v_i + a_i p_i)/alpha_i`` are invariant;
* ``C2``: not all robots identical (not all ``a_i`` equal, or not all
  ``alpha_i`` equal), necessary: identical robots have an autonomous relative
  motion;
* ``C3``: the probe's Gramian has rank 2N at the stated resolution (all 2N
  eigenvalues resolved by :func:`~lti_microbots.studies.atlas.figures.gramian_figure`),
  sufficient for controllability of the linearization along the probe;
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

The grid over designs is :mod:`lti_microbots.studies.atlas.grid_runner`; the shared settings and
the Gramian rule are :mod:`lti_microbots.studies.atlas.figures`.
"""

from __future__ import annotations

import math

import numpy as np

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

__all__ = [
    "ROW_PROBE_INPUT",
    "ROW_PROBE_GAP",
    "ROW_PROBE_DURATION",
    "row_probe",
    "row_state_matrix",
    "row_gap_change_energies",
    "row_figures",
]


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
    :func:`~lti_microbots.planning.maneuver.maneuver_from_input` (DOP853, rtol 1e-12),
    integrated once (``maneuver_from_input`` integrates twice; tested equal),
    ``min_clearance`` on the same 20 samples per piece, ``target_gaps`` the gaps
    reached.

    Parameters
    ----------
    coefficients : lti_microbots.model.row.RowCoefficients
        The row of N robots.

    Returns
    -------
    lti_microbots.planning.maneuver.ManeuverPlan
        The probe's exact reference.

    Raises
    ------
    ComputationError
        The integration failed (typically the robots collide: the interaction
        diverges as the gap closes).
    """
    from ...model import row as rowmod
    from ...planning.maneuver import ManeuverPlan, reference_segments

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

    from ...model import row as rowmod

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
    plan : lti_microbots.planning.maneuver.ManeuverPlan
        A plan with its exact reference (e.g. :func:`row_probe`).

    Returns
    -------
    callable
        ``A_of(t) -> ndarray (K, 2N, 2N)`` at K times ``t`` [s] (SI units).
    """
    from ...model import row as rowmod

    c = plan.coefficients

    def A_of(t):
        return rowmod.jacobian_state(plan.state(np.atleast_1d(np.asarray(t, float))), c)

    return A_of


@DOCS
def row_gap_change_energies(fig: GramianFigure, n_robots: int, *,
                            gap_change: float = GAP_CHANGE) -> dict:
    """Minimum energies of the row's standard gap change (every gap + ``gap_change``).

    ``energy_gap_change = d^T W^-1 d``, ``d_p,i = g ((N-1)/2 - i)`` (mm; mean
    position and velocities unchanged), None unless every eigenvalue is
    resolved; ``energy_gap_free = g^T (C W C^T)^-1 g`` with ``C`` the (N-1) x 2N
    gap operator (``p_i - p_{i+1}``) and ``g`` = ``gap_change`` per gap: the least
    energy with the rest of the final state free, None unless the smallest
    eigenvalue of ``C W C^T`` is ``>= 10 floor ||C||_2^2`` (Weyl). For N = 2 both
    equal :func:`~lti_microbots.studies.atlas.pair.gap_change_energies`.

    Parameters
    ----------
    fig : GramianFigure
        The row's Gramian (mm units) and its floor.
    n_robots : int
        Number of robots N.
    gap_change : float, optional
        Change of every gap [m] (default :data:`~lti_microbots.studies.atlas.figures.GAP_CHANGE`).

    %(energies)s
    """
    g_mm = gap_change / MM_SCALING[0]
    n = int(n_robots)
    d = np.zeros(2 * n)
    d[:n] = g_mm * ((n - 1) / 2.0 - np.arange(n))
    C = np.zeros((n - 1, 2 * n))
    C[np.arange(n - 1), np.arange(n - 1)] = 1.0
    C[np.arange(n - 1), np.arange(1, n)] = -1.0
    G = C @ fig.W @ C.T
    gv, gV = np.linalg.eigh(0.5 * (G + G.T))
    free = None
    if gv[0] > 0 and gv[0] >= 10.0 * fig.floor * np.linalg.norm(C, 2) ** 2:
        g = np.full(n - 1, g_mm)
        free = float(np.sum((gV.T @ g) ** 2 / gv))
    return {"energy_gap_change": fig.energy(d), "energy_gap_free": free}


def row_figures(scenario, settings: AtlasSettings) -> dict:
    """Every atlas figure of one row of N >= 3 robots along the probe (module notes); never raises.

    Keys as :func:`~lti_microbots.studies.atlas.pair.two_robot_figures` (C1-C3 the N-robot
    analogues, ``None`` where there is no closed form) plus ``n_robots``, ``gramian_rank`` and
    ``min_clearance``. ``reason`` names the first failed stage (``planning``:
    the probe could not be integrated, or the robots touch along it, figures
    kept; ``gramian``).

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        A validated scenario with a row.
    settings : AtlasSettings
        Tolerances of the figures.

    Returns
    -------
    dict
        JSON-ready values (SI; None where a stage failed).
    """
    from ...model import row as rowmod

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
        out.update(fig.atlas_keys())
        out["gramian_rank"] = int(np.sum(fig.resolved))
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
    _contact_reason(out)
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

