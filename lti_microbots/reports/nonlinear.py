"""The nonlinear JSON keys: ``accessibility``, ``invariants`` and ``reachability``.

``controllability`` carries the first two (along the reference), ``plan`` of a
row all three (along the planned maneuver).

* :func:`accessibility_dict`: the Lie-algebraic accessibility rank of the
  control-affine row (6) (:mod:`lti_microbots.ltv.lie`: drift ``F`` frozen at
  the trajectory's input, input field ``g``) at states along a trajectory, the
  bracket depth that first reaches full rank 2N, where the rank drops, and the
  rank of the drift chain ``ad_F^k g`` (k < 2N) alone, which equals the
  Silverman-Meadows rank exactly (:mod:`lti_microbots.ltv.lie`), set against
  the Silverman-Meadows rank the command computed on the same trajectory.
* :func:`invariants_dict`: the (N-1)-dimensional family of input-free
  combinations ``W = lambda . q`` (``q_i = p_i + v_i / a_i``,
  :mod:`lti_microbots.model.invariants`), their values and rates (I1) (and the
  closed form (I2) for two robots) at the same states, and what they imply:
  not small-time locally controllable.
* :func:`nonlinear_text`: the short text section of ``controllability``.
* :func:`maneuver_reachability`, :func:`reachability_dict`,
  :func:`reachability_text`: the verdict on a row's ``[maneuver]``
  (:func:`lti_microbots.planning.reachability.reachability`).

Reachability verdicts follow from a measured figure only: ``"reachable"`` when
a CasADi + IPOPT plan, replayed through the true model by ``solve_ivp``, meets
the target; ``"unreachable"`` only when a necessary condition fails (a proof;
for a gap target the attraction bound, see :mod:`lti_microbots.planning.reachability`);
otherwise ``"undecided"`` with the reason and the closest approach found.
IPOPT's ``Infeasible_Problem_Detected`` is a local statement, not a proof.
"""

from __future__ import annotations

import numpy as np

from ..base.docstrings import Fragments
from ..base.jsonable import json_safe
from ..ltv.lie import MM, accessibility
from ..model.invariants import (
    input_free_family,
    invariant_rates,
    invariant_values,
    pair_invariant_rate,
    pair_weights,
)
from ..model.row import RowCoefficients

__all__ = [
    "ACCESSIBILITY_POINTS",
    "sample_indices",
    "accessibility_dict",
    "invariants_dict",
    "add_nonlinear_keys",
    "nonlinear_text",
    "maneuver_reachability",
    "reachability_dict",
    "reachability_text",
]

#: Docstring fragment of the objects computed at states along a trajectory.
_DOCS = Fragments(along="""
    coefficients : Coefficients or RowCoefficients
        The pair or the row.
    t : array_like, shape (K,)
        Times of the states [s].""")

#: States along the trajectory at which the Lie rank is evaluated (at most).
ACCESSIBILITY_POINTS = 21
#: Rank threshold of :func:`lti_microbots.ltv.lie.accessibility` used here.
REL_TOL = 1e-9


def _row(coefficients) -> RowCoefficients:
    if isinstance(coefficients, RowCoefficients):
        return coefficients
    return RowCoefficients.from_coefficients(coefficients)


def sample_indices(n_samples: int, points: int = ACCESSIBILITY_POINTS) -> np.ndarray:
    """Indices of ``min(points, n_samples)`` evenly spread samples of a grid, ends included.

    Parameters
    ----------
    n_samples : int
        Length of the grid (>= 1).
    points : int
        How many to pick.

    Returns
    -------
    numpy.ndarray of int
        Increasing, distinct indices in ``[0, n_samples - 1]``.

    Examples
    --------
    >>> from lti_microbots.reports.nonlinear import sample_indices
    >>> sample_indices(501, 21)[:3].tolist(), int(sample_indices(501, 21)[-1])
    ([0, 25, 50], 500)
    """
    k = max(1, min(int(points), int(n_samples)))
    return np.unique(np.round(np.linspace(0, int(n_samples) - 1, k)).astype(int))


@_DOCS
def accessibility_dict(coefficients, t, states, inputs, *, vf: float = 0.0,
                       sm_rank=None, sm_full=None, states_note: str = "along the reference",
                       depth: int | None = None) -> dict:
    """The ``accessibility`` object: Lie rank of (6) at the states, depth, drops, linear part.

    Parameters
    ----------
    %(along)s
    states : array_like, shape (K, 2N)
        States [m, m/s].
    inputs : array_like, shape (K,)
        Input u [T/m] frozen in the drift at each state.
    vf : float
        Blood velocity [m/s] in the drift.
    sm_rank : array_like of int, shape (K,), optional
        Silverman-Meadows rank of Gamma(t) at the same times (two robots).
    sm_full : array_like of bool, shape (K,), optional
        Or only whether it is full (rows); ignored when ``sm_rank`` is given.
    states_note : str
        Where the states come from (reported).
    depth : int, optional
        Deepest bracket (default 2N + 1: one beyond the drift chain of the
        linear test, so a rank the linearization loses can be seen restored).

    Returns
    -------
    dict
        ``rank`` (smallest over the points), ``depth`` (the bracket depth by
        which the rank is full at every point; null when it is not full at
        some point), ``full_rank`` (2N), ``accessible``, ``drops`` (text),
        ``drop_times`` [s], ``points``, ``t`` [s], ``ranks``, ``depths`` (per
        point, null where never full), ``max_depth``, ``sigma_ratio`` (smallest
        over largest singular value of the scaled bracket matrix, per point),
        ``rel_tol``, ``linear_rank`` and ``linear_sigma_ratio`` (the drift
        chain of depth 2N alone, the linear test), the
        Silverman-Meadows comparison when given (``agrees_with_silverman_meadows``,
        and a ``comparison_note`` with the numbers when it disagrees), ``brackets``,
        ``bracket_depths``, ``vf`` [m/s], ``states`` and ``method``.
    """
    c = _row(coefficients)
    n2 = c.n_states
    t = np.atleast_1d(np.asarray(t, float))
    x = np.asarray(states, float).reshape(t.size, n2)
    u = np.asarray(inputs, float).reshape(t.size)
    depth = n2 + 1 if depth is None else int(depth)
    # sympy's trees grow fast with N and depth (N = 3, depth 7: seconds); CasADi's SX
    # graph gives the same exact brackets in milliseconds (both tested in test_lie.py)
    backend = "sympy" if c.n_robots == 2 else "casadi"
    try:
        if not np.all(np.isfinite(x * MM)) or not np.all(np.isfinite(u)):
            raise FloatingPointError("the states or inputs are not finite in mm, mm/s")
        with np.errstate(all="ignore"):
            res = accessibility(c, x, u=u, vf=vf, depth=depth, g_brackets=True,
                                rel_tol=REL_TOL, backend=backend)
            lin = accessibility(c, x, u=u, vf=vf, depth=n2, g_brackets=False,
                                rel_tol=REL_TOL, backend=backend)
    except (FloatingPointError, np.linalg.LinAlgError) as exc:  # brackets overflow
        return {"rank": None, "depth": None, "full_rank": int(n2), "accessible": None,
                "drops": "not evaluated", "points": int(t.size), "t": json_safe(t),
                "max_depth": depth, "states": states_note,
                "error": f"the brackets could not be evaluated: {exc}"}
    per_point = [int(d) if d > 0 else None for d in res.full_depth]
    accessible = bool(np.all(res.full))
    sv, lsv = res.singular_values, lin.singular_values
    out = {
        "rank": int(res.rank.min()),
        "depth": max(per_point) if accessible else None,
        "full_rank": int(n2),
        "accessible": accessible,
        "drops": res.drops(t),
        "drop_times": t[~res.full],
        "points": int(t.size),
        "t": t,
        "ranks": res.rank,
        "depths": per_point,
        "max_depth": depth,
        "sigma_ratio": sv[:, -1] / np.where(sv[:, 0] > 0, sv[:, 0], 1.0),
        "rel_tol": REL_TOL,
        "linear_rank": lin.rank,
        "linear_sigma_ratio": lsv[:, -1] / np.where(lsv[:, 0] > 0, lsv[:, 0], 1.0),
        "brackets": list(res.labels),
        "bracket_depths": list(res.depths),
        "vf": float(vf),
        "states": states_note,
        "method": ("exact Lie brackets of (6), ad_F^k g (k < max_depth) and [g, ad_F^k g], the "
                   "drift F = f + g u + g_vf vf frozen at the input of each state "
                   f"(lti_microbots.ltv.lie, {backend}); rank = singular values above rel_tol "
                   f"times the largest, state in mm and mm/s ({MM:g} per m), unit columns"),
    }
    if sm_rank is not None:
        sm_rank = np.asarray(sm_rank, int).reshape(t.size)
        out["silverman_meadows_rank"] = sm_rank
        out["agrees_with_silverman_meadows"] = bool(np.array_equal(sm_rank, lin.rank))
    elif sm_full is not None:
        sm_full = np.asarray(sm_full, bool).reshape(t.size)
        out["silverman_meadows_full"] = sm_full
        out["agrees_with_silverman_meadows"] = bool(np.array_equal(sm_full, lin.rank == n2))
    if out.get("agrees_with_silverman_meadows") is False:
        ratio = np.asarray(out["linear_sigma_ratio"])
        out["comparison_note"] = (
            f"the same matrix (Gamma_k = (-1)^k ad_F^k g) judged by two criteria: the drift "
            f"chain's smallest sigma ratio here is {ratio.min():.2g} to {ratio.max():.2g}, "
            f"which the Lie test counts against the fixed rel_tol {REL_TOL:g}, while the "
            "Silverman-Meadows check counts it against its measured rounding error; the "
            "linear test is marginal at these points"
            + (f", and the brackets with g give rank {n2} with sigma ratio >= "
               f"{np.min(out['sigma_ratio']):.2g}" if accessible else ""))
    return json_safe(out)


def _member_names(n: int) -> list[str]:
    if n == 2:
        return ["W = q1 - (k1/k2) q2"]
    return [f"W{m} = q{m} - (k{m}/k{m + 1}) q{m + 1}" for m in range(1, n)]


@_DOCS
def invariants_dict(coefficients, t, states, *, vf: float = 0.0) -> dict:
    """The ``invariants`` object: the input-free family, its values and rates at the states.

    Parameters
    ----------
    %(along)s
    states : array_like, shape (K, 2N)
        States [m, m/s] (robots in order, not touching).
    vf : float
        Blood velocity [m/s].

    Returns
    -------
    dict
        ``q`` and ``rate_formula`` (text), ``k`` [m/s per T/m], ``members``
        (N - 1), ``names``, ``lambda`` (N-1, N), ``monotone``,
        ``pair_weights`` c_ij [m^5/s] (N-1, N, N), ``vf_weights``, ``vf``
        [m/s], ``t`` [s], ``values`` [m] and ``rates`` [m/s] (K, N-1), for two
        robots ``rate_closed_form`` [m/s] (K,) by (I2), for N > 2
        ``front_tail`` (its lambda, values, rates), and
        ``small_time_locally_controllable`` (false, or null when the rates
        cannot show it) with its ``reason``.
    """
    c = _row(coefficients)
    n = c.n_robots
    t = np.atleast_1d(np.asarray(t, float))
    x = np.asarray(states, float).reshape(t.size, 2 * n)
    fam = input_free_family(c)
    with np.errstate(all="ignore"):  # a far-off hostile state: inf and NaN become null
        rates = invariant_rates(x, c, vf=vf)
        values = invariant_values(x, c)
        front_rates = invariant_rates(x, c, fam.front_tail, vf=vf)[:, 0]
        front_values = invariant_values(x, c, fam.front_tail)[:, 0]
        closed = pair_invariant_rate(x, c, vf=vf) if n == 2 else None
    out = {
        "q": "q_i = p_i + v_i / a_i [m], k_i = alpha_i / a_i; W = lambda . q with lambda . k = 0",
        "rate_formula": ("W' = (sum_i lambda_i) vf + sum_{i<j} c_ij / (p_i - p_j)^4, "
                         "c_ij = -lambda_i e_ij / a_i + lambda_j e_ji / a_j (I1), whatever u is"
                         + ("; two robots: W' = -(e1 + e2 alpha1/alpha2) / (a1 d^4) "
                            "+ (1 - k1/k2) vf (I2)" if n == 2 else "")),
        "k": fam.k,
        "members": n - 1,
        "names": _member_names(n),
        "lambda": fam.basis,
        "monotone": list(fam.monotone),
        "pair_weights": fam.weights,
        "vf_weights": fam.vf_weights,
        "vf": float(vf),
        "t": t,
        "values": values,
        "rates": rates,
    }
    if n == 2:
        out["rate_closed_form"] = closed
    else:
        out["front_tail"] = {"name": f"q1 - (k1/k{n}) q{n}", "lambda": fam.front_tail,
                             "values": front_values, "rates": front_rates}
    stlc, reason = _stlc(c, fam, rates, vf)
    out["small_time_locally_controllable"] = stlc
    out["reason"] = reason
    return json_safe(out)


def _stlc(c, fam, rates, vf):
    """(False or None, reason) from the input-free rates (module text of model.invariants)."""
    n = c.n_robots
    name = "W" if n == 2 else f"q1 - (k1/k{n}) q{n}"
    interacting = np.any(pair_weights(fam.front_tail, c) < 0)  # all its c_ij are <= 0
    if vf == 0.0:
        if interacting:
            return False, (f"{name} only decreases, whatever u does (every c_ij <= 0, vf = 0): "
                           f"every state reached from x0 at t > 0 has a smaller {name}, so no "
                           "neighbourhood of x0 is reached")
        if not np.any(fam.weights != 0):
            return False, ("no interaction: every member of the family is constant (vf = 0), "
                           "the reachable set lies in {W = W(x0)}")
    moving = np.any(rates != 0.0, axis=1)
    if np.all(moving):
        return False, ("at every point some member moves at a rate independent of u (vf = "
                       f"{vf:g} m/s): with bounded inputs it keeps its sign for a short time, "
                       "so no neighbourhood of the state is reached in small time")
    return None, "some member's rate vanishes at a point: the invariants cannot tell"


def add_nonlinear_keys(d: dict, coefficients, t, states, inputs, *, sm_rank=None,
                       states_note: str = "along the reference",
                       points: int = ACCESSIBILITY_POINTS) -> dict:
    """Add ``accessibility`` and ``invariants`` to a ``controllability`` object, units too.

    Parameters
    ----------
    d : dict
        The command's object (changed in place; its ``units`` recomputed).
    coefficients : Coefficients or RowCoefficients
        The pair or the row.
    t : array_like, shape (K,)
        The command's sample times [s]; ``points`` of them are used
        (:func:`sample_indices`).
    states : array_like, shape (K, 2N)
        States at those times [m, m/s].
    inputs : array_like, shape (K,)
        Input [T/m] at those times.
    sm_rank : array_like of int, shape (K,), optional
        Silverman-Meadows rank at those times.
    states_note : str
        Where the states come from.
    points : int
        How many samples to evaluate.

    Returns
    -------
    dict
        ``d``.
    """
    from ..base.json_units import CONTROLLABILITY_UNITS, units_for

    t = np.atleast_1d(np.asarray(t, float))
    i = sample_indices(t.size, points)
    x = np.asarray(states, float).reshape(t.size, -1)[i]
    u = np.asarray(inputs, float).reshape(t.size)[i]
    sm = None if sm_rank is None else np.asarray(sm_rank, int).reshape(t.size)[i]
    d["accessibility"] = accessibility_dict(coefficients, t[i], x, u, sm_rank=sm,
                                            states_note=states_note)
    d["invariants"] = invariants_dict(coefficients, t[i], x)
    d["units"] = {k: v for k, v in units_for(d, CONTROLLABILITY_UNITS).items()
                  if _has_path(d, k)}
    return d


def _has_path(d: dict, key: str) -> bool:
    """Whether the nested key ``outer.inner`` (only the ones of this module) is in ``d``."""
    head, _, rest = key.partition(".")
    if head not in ("accessibility", "invariants"):
        return True
    node = d[head]
    for part in rest.split("."):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return True


def nonlinear_text(acc: dict, inv: dict, *, linear: str,
                   linear_controllable: bool | None = None) -> str:
    """The short text section: Lie rank, the invariant, and what they imply.

    Parameters
    ----------
    acc : dict
        :func:`accessibility_dict`.
    inv : dict
        :func:`invariants_dict` at the same states.
    linear : str
        The Silverman-Meadows / Gramian verdict on the same trajectory (one line).
    linear_controllable : bool or None
        Whether that verdict is "controllable" (then the line says what it
        means next to the invariant).

    Returns
    -------
    str
        Lines ending with a newline.
    """
    n2 = acc["full_rank"]
    if "error" in acc:
        lines = [f"nonlinear (6): Lie brackets at {acc['points']} points {acc['states']}: "
                 f"not evaluated ({acc['error']})"]
    else:
        ranks = np.asarray(acc["ranks"], int)
        if acc["accessible"]:
            where = f"{n2} of {n2} at every point, full by bracket depth {acc['depth']}"
        else:
            where = (f"{ranks.min()} to {ranks.max()} of {n2}; below {n2} at {acc['drops']} "
                     f"(brackets up to depth {acc['max_depth']})")
        lines = [f"nonlinear (6), Lie brackets at {acc['points']} points {acc['states']} "
                 f"(drift frozen at u_r): accessibility rank {where}; smallest sigma ratio "
                 f"{min(acc['sigma_ratio']):.3g} (rank threshold {acc['rel_tol']:g})"]
    if "agrees_with_silverman_meadows" in acc:
        lines.append(f"  drift chain ad_F^k g, k < {n2} (the linear test): rank "
                     f"{min(acc['linear_rank'])} to {max(acc['linear_rank'])}, "
                     + ("the same as the Silverman-Meadows rank at these points"
                        if acc["agrees_with_silverman_meadows"] else
                        "not the Silverman-Meadows verdict at these points: "
                        + acc["comparison_note"]))

    def span(values):
        v = np.array([np.nan if x is None else x for x in values], float) * 1e3
        if not np.any(np.isfinite(v)):
            return "not finite"
        return f"from {np.nanmin(v):.4g} to {np.nanmax(v):.4g} mm/s"

    for m, name in enumerate(inv["names"]):
        lines.append(f"  invariant {name} ({inv['monotone'][m]}): W' "
                     f"{span([r[m] for r in inv['rates']])} at these points, whatever u does")
    if "front_tail" in inv:
        lines.append(f"  front-tail member {inv['front_tail']['name']}: W' "
                     f"{span(inv['front_tail']['rates'])}")
    stlc = inv["small_time_locally_controllable"]
    lines.append("  implies: " + {True: "accessible", False: "not accessible at every point",
                                  None: "accessibility not evaluated"}[acc["accessible"]]
                 + (", but not small-time locally controllable: " if stlc is False else
                    "; small-time local controllability not decided: ") + inv["reason"])
    lines.append("  Silverman-Meadows on the same trajectory: " + linear
                 + (" (so the linearization steers near the whole trajectory over [0, T]; "
                    "that does not make a point reachable from itself in small time)"
                    if linear_controllable else ""))
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------
# reachability of a row's [maneuver]


def maneuver_reachability(scenario, *, minimum_time: bool = False, initial_guess=None):
    """Reachability of a row scenario's ``[maneuver]`` gaps at its duration (CasADi + IPOPT).

    The problem is :func:`lti_microbots.planning.optimal_problem.maneuver_problem`
    with the ``[maneuver]``'s pieces and margin and ``[controller] u_max``.
    With ``minimum_time``, the horizon is bisected on ``[T / 200, T]`` to
    ``T / 2000`` with the same number of pieces (each step one IPOPT solve).
    The work is bounded (:data:`lti_microbots.base.limits.MAX_SHOOTING_STEPS`,
    :data:`~lti_microbots.base.limits.MAX_SHOOTING_SUBSTEPS`,
    :data:`~lti_microbots.base.limits.MAX_SHOOTING_WORK`): a larger
    transcription is not posed, and IPOPT's iterations are capped.

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        A row scenario with a ``[maneuver]`` table.
    minimum_time : bool
        Also search the shortest horizon (about a dozen solves).
    initial_guess : array_like, optional
        An input [T/m] the solve at the scenario's duration starts from (for
        instance the maneuver planner's pieces); the verdict rests on that
        solve's own replay.

    Returns
    -------
    verdict : lti_microbots.planning.reachability.ReachabilityVerdict or None
        None when it cannot be posed (then ``why`` says so).
    problem : OptimalControlProblem or None
        The problem solved.
    search : dict or None
        ``bracket`` [s] and ``tol`` [s] of the bisection (None without it).
    why : str or None
        Why it was not posed.
    """
    from ..base import limits
    from ..planning.optimal import SCALE, default_substeps
    from ..planning.optimal_problem import maneuver_problem
    from ..planning.reachability import reachability
    from ..scenario.load import MissingTable

    spec = scenario.maneuver
    ctl = scenario.controller
    if isinstance(ctl, MissingTable) or ctl.u_max is None:
        return None, None, None, ("not posed: the scenario has no [controller] u_max, and the "
                                  "optimal-control problem needs |u| <= u_max")
    if spec.settle:
        return None, None, None, ("not posed: [maneuver] settle = true asks for equal "
                                  "velocities at T, which the gap target of the optimal-control "
                                  "problem does not express")
    problem = maneuver_problem(scenario.row, spec, u_max=ctl.u_max,
                               piece=spec.duration / spec.intervals)
    if not np.all(np.isfinite(np.asarray(problem.x0) / SCALE)):
        return None, problem, None, ("not posed: the start in mm and mm/s (the solver's "
                                     "scaling) is not finite in double precision")
    substeps = default_substeps(problem)
    steps = problem.pieces * substeps
    if steps > limits.MAX_SHOOTING_STEPS or substeps > limits.MAX_SHOOTING_SUBSTEPS:
        return None, problem, None, (
            f"not posed: the transcription needs {steps} RK4 steps, {substeps} a piece "
            "(ceil(2 a_max h)), over the work limits MAX_SHOOTING_STEPS = "
            f"{limits.MAX_SHOOTING_STEPS} and MAX_SHOOTING_SUBSTEPS = "
            f"{limits.MAX_SHOOTING_SUBSTEPS} (docs/limits.md)")
    iterations = min(500, limits.MAX_SHOOTING_WORK // steps)
    if iterations < 1:
        return None, problem, None, (f"not posed: {steps} RK4 steps leave no IPOPT iteration "
                                     f"in MAX_SHOOTING_WORK = {limits.MAX_SHOOTING_WORK}")
    T = float(problem.horizon)
    search = {"bracket": [T / 200.0, T], "tol": T / 2000.0} if minimum_time else None
    try:
        verdict = reachability(problem, make_problem=lambda h: problem.replace(horizon=h),
                               initial_guess=initial_guess,
                               time_bracket=None if search is None else tuple(search["bracket"]),
                               time_tol=T / 2000.0, search_minimum_time=minimum_time,
                               max_iterations=int(iterations))
    except RuntimeError as exc:  # CasADi refuses an ill-posed NLP (bounds, NaN) by raising
        first = " ".join(str(exc).split())[:300]
        return None, problem, search, f"not solved: CasADi/IPOPT raised: {first}"
    return verdict, problem, search, None


def _solve_json(r) -> dict | None:
    if r is None:
        return None
    return {"success": bool(r.success), "status": r.status, "message": r.message,
            "horizon": r.horizon, "replay_gap_miss": r.replay_terminal_miss,
            "solver_gap_miss": r.terminal_miss, "energy": r.energy,
            "max_abs_u": float(np.max(np.abs(r.u))) if r.u.size else None,
            "replay_min_clearance": r.replay_min_clearance, "iterations": r.iterations,
            "solve_time": r.solve_time, "tolerance": r.tolerance, "t_nodes": r.t_nodes,
            "u": r.u}


def reachability_dict(verdict, problem=None, search=None, why: str | None = None) -> dict:
    """The ``reachability`` object of ``plan`` on a row (SI).

    Parameters
    ----------
    verdict : ReachabilityVerdict or None
        From :func:`maneuver_reachability` (None: not posed).
    problem : OptimalControlProblem, optional
        The problem solved.
    search : dict, optional
        The bisection's ``bracket`` and ``tol`` [s] (None: not searched).
    why : str, optional
        Why the problem was not posed.

    Returns
    -------
    dict
        ``verdict`` (``"reachable"``, ``"unreachable"`` or ``"undecided"``),
        ``reason``, ``minimum_time`` [s] or null with ``minimum_time_reason``,
        ``best_gap_miss`` [m] (smallest replayed gap miss of the solves),
        ``horizon`` [s], ``pieces``, ``u_max`` [T/m], ``margin`` [m],
        ``target_gaps`` [m], ``necessary_conditions``, ``attraction_bound``
        (``passes``, ``weights`` mu, ``needed`` and ``attainable`` [m], ``reason``;
        null when not checked), ``plan`` and
        ``closest_approach`` (solve summaries: misses [m], energy
        [T^2/m^2 s], solve time [s], replay ``tolerance`` [m], ``t_nodes``
        [s] and the input pieces ``u`` [T/m] to replay),
        ``minimum_time_search`` (bracket, tol, history and the plan at the
        minimum time) and ``method``.
    """
    if verdict is None:
        return {"verdict": "undecided", "reason": why, "minimum_time": None,
                "minimum_time_reason": "no plan at the horizon: nothing to shorten"}
    out = {"verdict": verdict.verdict, "reason": verdict.reason,
           "minimum_time": verdict.minimum_time}
    found = verdict.minimum
    if verdict.verdict != "reachable":
        out["minimum_time_reason"] = "no plan at the horizon: nothing to shorten"
    elif search is None:
        out["minimum_time_reason"] = (
            "not searched: pass --minimum-time (a bisection of about a dozen IPOPT solves)")
    elif found is None or found.minimum_time is None:
        out["minimum_time_reason"] = "no plan found in the bracket"
    elif found.infeasible_time is None:
        out["minimum_time_reason"] = ("the bracket's lower end succeeds: an upper bound only")
    else:
        out["minimum_time_reason"] = (
            f"shortest horizon at which a replayed plan with {problem.pieces} equal input "
            f"pieces was found: an upper bound on the minimum time of such inputs (the longest "
            f"failed horizon, {found.infeasible_time:.6g} s, is IPOPT's local verdict, no proof)")
    misses = [r.replay_terminal_miss for r in (verdict.plan, verdict.closest)
              if r is not None and np.isfinite(r.replay_terminal_miss)]
    out.update({
        "best_gap_miss": min(misses) if misses else None,
        "horizon": problem.horizon, "pieces": problem.pieces, "u_max": problem.u_max,
        "margin": problem.margin, "target_gaps": list(problem.target.values),
        "necessary_conditions": (
            "the attraction bound (planning.attraction_bound): a combination mu . p of the "
            "positions that the attraction only lowers moves at most what |u| <= u_max moves "
            "it; the velocities and the row's position at T are free, so the input bound and "
            "the invariants of a state target do not apply" if problem.target.kind == "gaps"
            else "input bound, invariants and the attraction bound checked first"),
        "attraction_bound": _attraction_json(verdict.attraction_bound),
        "plan": _solve_json(verdict.plan),
        "closest_approach": _solve_json(verdict.closest),
        "minimum_time_search": None if search is None else dict(
            search, infeasible_time=None if found is None else found.infeasible_time,
            history=[] if found is None else [list(h) for h in found.history],
            plan=_solve_json(None if found is None else found.best)),
        "method": ("direct multiple shooting (RK4 pieces, mm scaling), CasADi + IPOPT, "
                   "the plan replayed through (6) by solve_ivp (DOP853, rtol 1e-10): "
                   "reachable when the replay meets the gaps within plan.tolerance without "
                   "contact (lti_microbots.planning.reachability)"),
    })
    return json_safe(out)


def _attraction_json(check) -> dict | None:
    """The attraction bound of a verdict: ``weights`` mu, ``needed`` and ``attainable`` [m]."""
    if check is None:
        return None
    return {"passes": bool(check.passes),
            "weights": None if check.weights is None else [float(m) for m in check.weights],
            "needed": check.needed, "attainable": check.attainable, "reason": check.reason}


def reachability_text(d: dict) -> str:
    """One or two lines of :func:`reachability_dict`.

    Parameters
    ----------
    d : dict
        From :func:`reachability_dict`.

    Returns
    -------
    str
        Lines ending with a newline.
    """
    line = f"reachability (CasADi + IPOPT, replayed): {d['verdict']} - {d['reason']}"
    mt = d["minimum_time"]
    line += (f"\n  minimum time {mt:.4g} s ({d['minimum_time_reason']})" if mt is not None
             else f"\n  minimum time: {d['minimum_time_reason']}")
    return line + "\n"
