"""The computations behind ``plan`` and ``controllability``: the reference and its checks.

* :func:`plan_scenario`: the admissible reference of Lemma 1 for a scenario.
* :func:`replay_open_loop`: an independent check of the plan, the nonlinear
  model (6) integrated from x_r(0) with u = u_r(t) (:class:`OpenLoopReplay`).
* :func:`scaled_gramians`: the Gramians of (8) in scaled coordinates (mm,
  mm/s) (:class:`ScaledGramians`).
* :func:`gramian_cross_check`: the whole-horizon Gramian by several
  integrators and tolerances (:class:`CrossCheckRun`).
* :func:`frozen_growth_rate` and :func:`default_replay_horizon`: how long the
  open-loop replay may run before rounding is amplified past e^5.

Nothing here writes files or formats text; the reports of
:mod:`lti_microbots.reports.controllability` render these results.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..base.errors import ComputationError, InputError
from ..ltv.controllability import ControllabilityResult
from ..ltv.gramians import (
    GramianResult,
    SlidingGramianResult,
    controllability_gramian,
    sliding_gramian,
)
from ..ltv.linearization import ReferenceMatrices, linearize_reference
from ..model.plant import dynamics, jacobian_state
from ..planning.trajectory import Reference, plan_reference
from ..scenario.load import Scenario
from .atlas.figures import MM_SCALING

__all__ = [
    "MM_SCALING",
    "CROSS_CHECK_RUNS",
    "plan_scenario",
    "OpenLoopReplay",
    "replay_open_loop",
    "ScaledGramians",
    "scaled_gramians",
    "CrossCheckRun",
    "gramian_cross_check",
    "frozen_growth_rate",
    "default_replay_horizon",
]

#: Integrators and tolerances of the whole-horizon cross-check (the first is the main run).
CROSS_CHECK_RUNS = (("LSODA", 1e-13), ("LSODA", 1e-12), ("Radau", 1e-9), ("DOP853", 1e-12))


# ---------------------------------------------------------------------------
# planning


def plan_scenario(scenario: Scenario, *, duration: float | None = None) -> Reference:
    """Plan the reference of ``scenario`` (Lemma 1) on ``[0, duration]``.

    Parameters
    ----------
    scenario : Scenario
        The scenario (coefficients, gap f(t), ``[reference]`` x1 [m] and v1
        [m/s], u_max [T/m]).
    duration : float, optional
        Horizon [s] (default: the scenario's ``[simulation] duration``).

    Returns
    -------
    Reference
        The admissible reference; its warnings (contact, unstable internal
        dynamics, ``|u_r| > u_max``, C1-C3) are in ``reference.warnings``. With
        ``[reference] start = "measured"`` the coast from x0 joined to f(t)
        (:func:`lti_microbots.engine.simulation.scenario_reference`).
    """
    T = scenario.simulation.duration if duration is None else duration
    if scenario.reference.start == "measured":  # coast from x0, then join f(t)
        from ..engine.simulation import scenario_reference

        return scenario_reference(scenario, T)
    return plan_reference(scenario.coefficients, scenario.gap, x1_0=scenario.reference.x1,
                          v1_0=scenario.reference.v1, duration=T, u_max=scenario.controller.u_max)


# ---------------------------------------------------------------------------
# the open-loop replay of the plan


@dataclass(frozen=True, eq=False)
class OpenLoopReplay:
    """The nonlinear model (6) integrated from x_r(0) with u = u_r(t), beside x_r(t).

    Attributes
    ----------
    horizon : float
        Length of the replay [s].
    t : ndarray (points,)
        Sample times [s] on ``[0, horizon]``.
    x : ndarray (points, 4)
        The integrated state [m, m, m/s, m/s].
    max_abs_error : ndarray (4,)
        Largest ``|x - x_r|`` per state over the samples [m, m, m/s, m/s].
    max_rel_error : ndarray (4,)
        ``max_abs_error`` relative to ``max |x_r|`` per state over the horizon [-].
    """

    horizon: float
    t: np.ndarray
    x: np.ndarray
    max_abs_error: np.ndarray
    max_rel_error: np.ndarray


def replay_open_loop(reference: Reference, horizon: float, *, points: int = 201,
                     rtol: float = 1e-12) -> OpenLoopReplay:
    """Integrate the nonlinear (6) from x_r(0) with u = u_r(t); compare with x_r(t).

    An independent check of the plan (solve_ivp with LSODA and the exact
    Jacobian of (6), not the planner's algebra). The open loop is only
    marginally stable (a zero mode, and an unstable relative mode along
    sim1), so keep ``horizon`` short.

    Parameters
    ----------
    reference : Reference
        The planned reference (x_r, u_r of Lemma 1).
    horizon : float
        Replay length [s], clipped to the reference's duration.
    points : int
        Number of samples on ``[0, horizon]`` (>= 2).
    rtol : float
        Relative tolerance of solve_ivp [-] (the absolute tolerance is
        ``1e-6 rtol max |x_r|`` per state).

    Returns
    -------
    OpenLoopReplay
        The integrated state and its largest absolute and relative errors.

    Raises
    ------
    InputError
        ``points < 2`` or ``horizon <= 0``.
    ComputationError
        The integrator failed.
    """
    from scipy.integrate import solve_ivp

    if isinstance(points, bool) or not isinstance(points, (int, np.integer)) or points < 2:
        raise InputError("points", points, "must be an integer >= 2")
    if not (isinstance(horizon, (int, float, np.floating)) and math.isfinite(horizon)
            and horizon > 0):
        raise InputError("horizon", horizon, "must be a number > 0", "s")
    c = reference.coefficients
    horizon = float(min(horizon, reference.duration))
    t = np.linspace(0.0, horizon, int(points))
    xr = reference.state(t)

    def rhs(s, x):
        return dynamics(s, x, reference.input(np.array([s]))[0], c)

    scale = np.max(np.abs(xr), axis=0)
    # LSODA with the exact Jacobian: (6) is stiff (drag rates a_i of a few hundred 1/s)
    sol = solve_ivp(rhs, (0.0, horizon), xr[0], method="LSODA", t_eval=t, rtol=rtol,
                    atol=1e-6 * rtol * scale, jac=lambda s, x: jacobian_state(x, c))
    if not sol.success:
        raise ComputationError(f"open-loop replay of (6) failed: {sol.message}")
    err = np.abs(sol.y.T - xr)
    return OpenLoopReplay(horizon=horizon, t=t, x=sol.y.T, max_abs_error=err.max(axis=0),
                          max_rel_error=err.max(axis=0) / np.where(scale > 0, scale, 1.0))


def frozen_growth_rate(reference: Reference, *, points: int = 201) -> float:
    """Largest real part of the eigenvalues of the frozen-time A(t) of (8) [1/s].

    Parameters
    ----------
    reference : Reference
        The planned reference.
    points : int
        Number of instants on ``[0, duration]`` where A(t) is evaluated.

    Returns
    -------
    float
        ``max_t max Re eig A(t)`` [1/s] (an open-loop growth rate, not a bound).
    """
    frozen = linearize_reference(reference).A(np.linspace(0, reference.duration, points))
    return float(np.max(np.real(np.linalg.eigvals(frozen))))


def default_replay_horizon(reference: Reference, growth: float) -> float:
    """``min(duration, 5 / max(growth, 1/duration))`` [s]: rounding amplified at most ~e^5.

    Parameters
    ----------
    reference : Reference
        The planned reference (its duration [s]).
    growth : float
        The frozen-time growth rate [1/s] (:func:`frozen_growth_rate`).

    Returns
    -------
    float
        The replay horizon [s].
    """
    T = reference.duration
    return min(T, 5.0 / max(growth, 1.0 / T))


# ---------------------------------------------------------------------------
# Gramians in scaled coordinates and their cross-check


@dataclass(frozen=True, eq=False)
class ScaledGramians:
    """Gramians of the scaled state ``diag(1/s) x`` (e.g. mm, mm/s).

    Attributes
    ----------
    scaling : tuple of 4 floats
        The state scales s [m, m, m/s, m/s] (:data:`MM_SCALING`: mm and mm/s).
    gramian : GramianResult
        The whole-horizon reachability Gramian W(0, T) in scaled units.
    sliding_t : ndarray or None
        Window starts [s] of the sliding-window Gramians (None: not computed).
    sliding_eigenvalues : ndarray or None
        Their eigenvalues (windows x 4), scaled units.
    sliding_condition : ndarray or None
        Their condition numbers [-] (inf where not resolved).
    sliding : SlidingGramianResult or None
        The sliding-window result itself.
    """

    scaling: tuple
    gramian: GramianResult
    sliding_t: np.ndarray | None = None
    sliding_eigenvalues: np.ndarray | None = None
    sliding_condition: np.ndarray | None = None
    sliding: SlidingGramianResult | None = None


def scaled_gramians(reference: Reference, result: ControllabilityResult,
                    scaling=MM_SCALING, *, sliding: bool = True, ivp_method: str = "LSODA",
                    rtol: float = 1e-13, sliding_rtol: float = 1e-10) -> ScaledGramians:
    """Whole-horizon (and, if ``sliding``, sliding-window) Gramians in scaled coordinates.

    Same horizon, windows and integrator as ``result`` (see
    :func:`~lti_microbots.ltv.controllability.analyze_controllability`).

    Parameters
    ----------
    reference : Reference
        The planned reference; (8) is linearized along it.
    result : ControllabilityResult
        The SI analysis (its sliding window starts and length are reused).
    scaling : sequence of 4 floats
        State scales [m, m, m/s, m/s] (default mm and mm/s).
    sliding : bool
        Also compute the sliding-window Gramians.
    ivp_method : str
        solve_ivp method of the transition matrix.
    rtol : float
        Relative tolerance [-] of the whole-horizon Gramian.
    sliding_rtol : float
        Relative tolerance [-] of each sliding window.

    Returns
    -------
    ScaledGramians
        The scaled Gramians (sliding fields None without ``sliding``).
    """
    sys_ = ReferenceMatrices(reference)  # no python-control block for the Gramians
    T = reference.duration
    full = controllability_gramian(sys_, 0.0, T, scaling=scaling, rtol=rtol,
                                   ivp_method=ivp_method)
    if not sliding:
        return ScaledGramians(tuple(scaling), full)
    sl = sliding_gramian(sys_, result.sliding_t, window=result.window, scaling=scaling, t_end=T,
                         rtol=sliding_rtol, ivp_method=ivp_method)
    return ScaledGramians(tuple(scaling), full, np.asarray(sl.t), np.asarray(sl.eigenvalues),
                          np.asarray(sl.condition_numbers), sl)


@dataclass(frozen=True)
class CrossCheckRun:
    """One integration of the whole-horizon Gramian in the cross-check.

    Attributes
    ----------
    method : str
        solve_ivp method (``LSODA``, ``Radau``, ``DOP853``, ...).
    rtol : float
        Its relative tolerance [-].
    gramian : GramianResult
        The Gramian it gives, with its own error bounds and resolution.
    """

    method: str
    rtol: float
    gramian: GramianResult


def gramian_cross_check(reference: Reference, scaling=None, *, runs=CROSS_CHECK_RUNS,
                        main: GramianResult | None = None) -> tuple[CrossCheckRun, ...]:
    """The whole-horizon Gramian by several integrators, each with its own resolution.

    Parameters
    ----------
    reference : Reference
        The planned reference; (8) is linearized along it.
    scaling : sequence of 4 floats, optional
        State scales [m, m, m/s, m/s] (None: SI units).
    runs : sequence of (str, float)
        ``(method, rtol)`` pairs (default :data:`CROSS_CHECK_RUNS`).
    main : GramianResult, optional
        An already computed Gramian standing for the first run (not recomputed).

    Returns
    -------
    tuple of CrossCheckRun
        One per ``(method, rtol)`` of ``runs``, in order.
    """
    sys_ = linearize_reference(reference)
    out = []
    if main is not None:
        out.append(CrossCheckRun(runs[0][0], runs[0][1], main))
        runs = runs[1:]
    for method, rtol in runs:
        g = controllability_gramian(sys_, 0.0, reference.duration, scaling=scaling, rtol=rtol,
                                    ivp_method=method)
        out.append(CrossCheckRun(method, rtol, g))
    return tuple(out)
