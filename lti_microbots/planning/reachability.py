"""Reachability verdicts: fast necessary conditions first, then nonlinear optimal control.

:func:`reachability` decides whether the target of an
:class:`~lti_microbots.planning.optimal_problem.OptimalControlProblem` can be
met at its horizon:

1. **Input bound** (:func:`input_bound_check`, state targets): ``q_i = p_i +
   v_i/a_i`` moves at ``q_i' = k_i u + vf + F_i/a_i``, so over ``[0, T]``
   ``q_i(T) - q_i(0) - vf T`` lies in ``[(-k_i u_max + F_i^-/a_i) T, (k_i u_max
   + F_i^+/a_i) T]``, with ``F_i^-, F_i^+`` the attraction's extremes when
   every gap keeps its floor (robot 1 is only pulled back, robot N only forward).
2. **Invariants** (:func:`lti_microbots.model.invariants.invariant_verdict`,
   state targets): the input-free ``W = lambda . q`` must change by what the
   attraction can pay over ``[0, T]``.
3. **Attraction bound** (:func:`lti_microbots.planning.attraction_bound.attraction_bound_check`,
   state and gap targets at a fixed horizon): a combination ``mu . p`` of the
   positions that the attraction can only lower (robot 1 is only pulled back,
   robot N only forward, and the pairs weighted so that every pull lowers
   it) moves at most what the input alone can move it.
4. **Optimal control** (:func:`lti_microbots.planning.optimal.solve_optimal`):
   a plan whose replay meets the target is a certificate of reachability;
   then :func:`lti_microbots.planning.optimal.minimum_time` bisects for the
   shortest horizon.

Verdicts: ``"unreachable"`` only when a necessary condition (1, 2 or 3) fails
(a proof); ``"reachable"`` when a replayed plan meets the target; otherwise
``"undecided"``: IPOPT's ``Infeasible_Problem_Detected`` is a local
certificate (a stationary point of the constraint violation), not a proof, and
is reported with the closest approach found (the weighted terminal-cost
problem). A gap target (a ``[maneuver]``) fixes no input-free combination (the
gap family of :func:`lti_microbots.model.invariants.gap_subfamily` is
indefinite for the row3 and row4 designs), so steps 1-2 apply to state targets
only; step 3 applies to both. On row4 (+2 mm on every gap in 2 s) step 3
proves nothing at 2 s (the best ``mu`` asks 4.6 mm of an input that can give
220 mm): the sign conditions leave the input much room, and the closest
approach IPOPT finds still misses by more than 0.1 mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.invariants import InvariantVerdict, invariant_verdict, q_coordinates
from .attraction_bound import AttractionBoundCheck, attraction_bound_check
from .optimal import MinimumTime, OptimalResult, minimum_time, solve_optimal
from .optimal_problem import OptimalControlProblem, TerminalTarget

__all__ = [
    "InputBoundCheck",
    "input_bound_check",
    "ReachabilityVerdict",
    "reachability",
]


@dataclass(frozen=True, eq=False)
class InputBoundCheck:
    """The box that ``q(T) - q(0)`` must lie in under ``|u| <= u_max``.

    From :func:`input_bound_check`; a target outside the box is a proof.

    Attributes
    ----------
    needed : numpy.ndarray, shape (N,)
        ``q_i(x_T) - q_i(x0)`` [m].
    lower, upper : numpy.ndarray, shape (N,)
        Attainable bounds [m].
    passes : bool
        Every robot's needed change is inside its bounds.
    reason : str
        The first robot outside, with the numbers, or ``"inside the bounds"``.
    """

    needed: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    passes: bool
    reason: str


def _force_bounds(c, margin):
    """(F^-, F^+) [m/s^2] per robot with every gap at or above contact + margin."""
    n = c.n_robots
    _, _, e = c.arrays()
    floor = np.asarray(c.contact_distances) + margin
    cum = np.concatenate([[0.0], np.cumsum(floor)])
    lo, hi = np.zeros(n), np.zeros(n)
    for i in range(n):
        for j in range(n):
            if j == i:
                continue
            d = abs(cum[j] - cum[i])
            if j > i:  # robot j behind pulls robot i back
                lo[i] -= e[i, j] / d**4
            else:
                hi[i] += e[i, j] / d**4
    return lo, hi


def input_bound_check(problem: OptimalControlProblem) -> InputBoundCheck:
    """Necessary condition of the input bound on a state target (module text, step 1).

    Parameters
    ----------
    problem : OptimalControlProblem
        With a ``"state"`` target and a fixed horizon.

    Returns
    -------
    InputBoundCheck
    """
    c = problem.coefficients
    a, alpha, _ = c.arrays()
    k = alpha / a
    T = problem.guess_horizon() if not problem.free_time else problem.time_bounds[1]
    need = q_coordinates(np.asarray(problem.target.values), c) - \
        q_coordinates(np.asarray(problem.x0), c) - problem.vf * T
    flo, fhi = _force_bounds(c, problem.margin)
    lower = (-k * problem.u_max + flo / a) * T
    upper = (k * problem.u_max + fhi / a) * T
    bad = np.flatnonzero((need < lower) | (need > upper))
    if bad.size:
        i = int(bad[0])
        why = (f"q{i + 1} must move by {need[i] * 1e3:.6g} mm, the input bound allows "
               f"[{lower[i] * 1e3:.6g}, {upper[i] * 1e3:.6g}] mm in {T:.6g} s")
        return InputBoundCheck(need, lower, upper, False, why)
    return InputBoundCheck(need, lower, upper, True, "inside the bounds")


@dataclass(frozen=True, eq=False)
class ReachabilityVerdict:
    """Is the target reachable at the horizon, and how fast at best?

    Attributes
    ----------
    verdict : str
        ``"reachable"``, ``"unreachable"`` (proved by a necessary condition) or
        ``"undecided"`` (no plan found, nothing proved).
    reason : str
        Why, with the numbers.
    minimum_time : float or None
        Shortest horizon [s] at which a plan was found (bisection), None when
        not searched or not found.
    input_bound : InputBoundCheck or None
        Step 1 (state targets).
    invariant : InvariantVerdict or None
        Step 2 (state targets).
    plan : OptimalResult or None
        The optimal-control solve at the horizon.
    closest : OptimalResult or None
        When the plan fails: the weighted terminal-cost solve (closest approach).
    minimum : MinimumTime or None
        The bisection record.
    attraction_bound : AttractionBoundCheck or None
        Step 3 (state and gap equality targets at a fixed horizon).
    """

    verdict: str
    reason: str
    minimum_time: float | None
    input_bound: InputBoundCheck | None
    invariant: InvariantVerdict | None
    plan: OptimalResult | None
    closest: OptimalResult | None
    minimum: MinimumTime | None
    attraction_bound: AttractionBoundCheck | None = None


def _closest(problem, plan, **solve_options):
    """The weighted terminal-cost problem from the failed plan (1/mm^2 weights)."""
    n = len(problem.target.values)
    soft = TerminalTarget(problem.target.kind, problem.target.values, weights=(1.0,) * n)
    return solve_optimal(problem.replace(target=soft, objective="terminal"),
                         initial_guess=plan.u, **solve_options)


def reachability(problem: OptimalControlProblem, *, make_problem=None,
                 time_bracket: tuple[float, float] | None = None, time_tol: float = 0.01,
                 search_minimum_time: bool = True, initial_guess=None,
                 **solve_options) -> ReachabilityVerdict:
    """Verdict on ``problem``'s target: necessary conditions, then optimal control.

    Parameters
    ----------
    problem : OptimalControlProblem
        Fixed horizon T [s], energy objective (the plan's cost).
    make_problem : callable, optional
        ``T -> OptimalControlProblem`` for the minimum-time bisection
        (default: ``problem`` with horizon T and the same piece length).
    time_bracket : tuple of 2 floats, optional
        ``(t_low, t_high)`` [s] of the bisection (default ``(T / 20, T)``);
        searched only when the horizon is reachable.
    time_tol : float
        Bisection resolution [s].
    search_minimum_time : bool
        Bisect for the shortest horizon once the horizon is reachable (each
        step is one IPOPT solve); False leaves ``minimum_time`` None.
    initial_guess : array_like, shape (K,), optional
        The input [T/m] the fixed-horizon solve starts from
        (:func:`~lti_microbots.planning.optimal.solve_optimal`); default zero.
    **solve_options
        Passed to :func:`~lti_microbots.planning.optimal.solve_optimal`.

    Returns
    -------
    ReachabilityVerdict
    """
    T = float(problem.horizon)
    bound = inv = None
    if problem.target.kind == "state":
        bound = input_bound_check(problem)
        if not bound.passes:
            return ReachabilityVerdict("unreachable", f"input bound: {bound.reason}", None,
                                       bound, None, None, None, None)
        inv = invariant_verdict(problem.x0, problem.target.values, T, problem.coefficients,
                                u_max=problem.u_max, margin=problem.margin, vf=problem.vf)
        if inv.verdict == "unreachable":
            return ReachabilityVerdict("unreachable", f"invariant: {inv.reason}", None, bound,
                                       inv, None, None, None)
    attraction = None
    if problem.target.weights is None and not problem.free_time:
        attraction = attraction_bound_check(problem)
        if not attraction.passes:
            return ReachabilityVerdict("unreachable", f"attraction bound: {attraction.reason}",
                                       None, bound, inv, None, None, None, attraction)
    plan = solve_optimal(problem, initial_guess=initial_guess, **solve_options)
    checked = ("necessary conditions pass" if problem.target.kind == "state" else
               "the attraction bound, the necessary condition of a gap target, passes")
    if not plan.success:
        closest = _closest(problem, plan, **solve_options)
        misses = [r.replay_terminal_miss for r in (plan, closest)
                  if np.isfinite(r.replay_terminal_miss)]
        best = f"{min(misses) * 1e3:.4g} mm" if misses else "none (both replays stopped)"
        near = (f"misses by {closest.replay_terminal_miss * 1e3:.4g} mm"
                if np.isfinite(closest.replay_terminal_miss) else
                f"does not get there either ({closest.message})")
        return ReachabilityVerdict(
            "undecided", f"{checked}; no plan found at T = {T:.6g} s ({plan.message}); the "
            f"weighted terminal-cost solve (closest approach) {near}; smallest replayed miss "
            f"found: {best}", None, bound, inv, plan, closest, None, attraction)
    if not search_minimum_time:
        return ReachabilityVerdict(
            "reachable", f"a plan meets the target at T = {T:.6g} s ({plan.message}); "
            "shortest horizon not searched", None, bound, inv, plan, None, None, attraction)
    if make_problem is None:
        piece = T / problem.pieces

        def make_problem(t):
            return problem.replace(horizon=t, pieces=max(1, round(t / piece)))

    lo, hi = time_bracket if time_bracket is not None else (T / 20.0, T)
    found = minimum_time(make_problem, lo, hi, tol=time_tol, **solve_options)
    if found.minimum_time is None:
        shortest = "none in the bracket"
    elif found.infeasible_time is None:
        shortest = f"<= {found.minimum_time:.6g} s (the bracket's lower end succeeds)"
    else:
        shortest = (f"{found.minimum_time:.6g} s (longest failed "
                    f"{found.infeasible_time:.6g} s)")
    return ReachabilityVerdict(
        "reachable", f"a plan meets the target at T = {T:.6g} s ({plan.message}); shortest "
        f"horizon found: {shortest}", found.minimum_time, bound, inv, plan, None, found,
        attraction)
