"""``[reference] start = "optimal"``: an optimal plan from the measured x0 onto the reference.

The linear controllers track a reference; from Table I's x0 the paper's
reference starts where the linearization cannot bring the robots in time
(issue 19). :func:`optimal_join_reference` solves, on the nonlinear model (6),
the minimum-energy plan from the measured ``x0`` to the reference's own state
``x_r(T_j)`` at the join time ``T_j`` (:func:`lti_microbots.planning.optimal_problem.join_problem`,
multiple shooting with CasADi + IPOPT, :func:`lti_microbots.planning.optimal.solve_optimal`),
with

* ``|u| <= PLAN_INPUT_SHARE * u_max`` (the rest is the feedback's headroom, as
  the maneuver planner keeps it),
* every gap at least ``JOIN_MARGIN`` above contact,
* input pieces of ``JOIN_PIECE`` seconds.

The result, :class:`OptimalJoinReference`, is that plan on ``[0, T_j)`` (its
states integrated exactly through (6) with the pieces held, DOP853 dense
output) and the reference itself from ``T_j`` on. A solve that IPOPT does not
converge, or whose replay misses ``x_r(T_j)`` by more than its tolerance, is
refused (:class:`~lti_microbots.base.errors.ComputationError`): never a plan that
misses silently.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..base.errors import ComputationError, InputError
from ..model.held import integrate_held
from ..model.plant import jacobian_state

__all__ = ["PLAN_INPUT_SHARE", "JOIN_MARGIN", "JOIN_PIECE", "OptimalJoinReference",
           "optimal_join_reference", "start_summary"]

#: The plan's input bound as a share of the controller's ``u_max`` (feedback keeps the rest).
PLAN_INPUT_SHARE = 0.9
#: Clearance kept above contact on every gap during the join [m].
JOIN_MARGIN = 1e-4
#: Length of one input piece of the plan [s].
JOIN_PIECE = 0.01


def _two_pieces(t, switch: float, before, after) -> np.ndarray:
    """States (K, 4) at times ``t`` [s]: ``before(t)`` before ``switch``, ``after(t)`` from it on.

    The states of a reference that joins another (this module's, and
    :class:`~lti_microbots.planning.joining.CoastJoinReference`).
    """
    t = np.atleast_1d(np.asarray(t, float))
    out = np.empty((t.size, 4))
    first = t < switch
    if first.any():
        out[first] = before(t[first])
    if (~first).any():
        out[~first] = after(t[~first])
    return out


@dataclass(frozen=True, eq=False)
class OptimalJoinReference:
    """The optimal join from ``x0`` onto ``base`` at ``join_time``, then ``base`` itself.

    It offers what the tvlqr/lqg design and the kernel need (``state``,
    ``input``, ``state_matrix``, ``coefficients``, ``duration``,
    ``warnings``); its gap is not one formula, so backstepping (which
    differentiates the gap) is not offered on it.

    Attributes
    ----------
    coefficients : Coefficients
        Coefficients of (6) (the controller's model).
    duration : float
        Horizon [s].
    x0 : tuple of 4 floats
        The state the plan starts at [m, m, m/s, m/s].
    join_time : float
        T_j [s]: from here on the reference is ``base``.
    base : object
        The reference joined (a Lemma 1 :class:`~lti_microbots.planning.trajectory.Reference`).
    plan : lti_microbots.planning.optimal.OptimalResult
        The solved plan (input pieces, solver status and times, margins).
    warnings : tuple of str
        The base reference's warnings.
    _dense : callable
        Internal: ``t -> x(t)`` on the plan (its pieces' DOP853 dense outputs).
    """

    coefficients: object
    duration: float
    x0: tuple
    join_time: float
    base: object
    plan: object
    warnings: tuple = ()
    _dense: object = field(default=None, repr=False)

    def _piece(self, t: np.ndarray) -> np.ndarray:
        nodes = self.plan.t_nodes
        return np.clip(np.searchsorted(nodes, t, side="right") - 1, 0, self.plan.u.size - 1)

    def state(self, t) -> np.ndarray:
        """x_r(t) [m, m/s], shape (K, 4)."""
        return _two_pieces(t, self.join_time, lambda s: self._dense(s).T, self.base.state)

    def input(self, t) -> np.ndarray:
        """u_r(t) [T/m], shape (K,): the plan's held pieces, then the base's input."""
        t = np.atleast_1d(np.asarray(t, float))
        out = np.empty(t.size)
        on_plan = t < self.join_time
        out[on_plan] = self.plan.u[self._piece(t[on_plan])]
        if (~on_plan).any():
            out[~on_plan] = self.base.input(t[~on_plan])
        return out

    def state_matrix(self, t) -> np.ndarray:
        """A(t) of (8) along the reference, (K, 4, 4)."""
        return jacobian_state(self.state(t), self.coefficients)

    def gap_values(self, t) -> np.ndarray:
        """p_r1 - p_r2 [m] along the reference."""
        x = self.state(t)
        return x[:, 0] - x[:, 1]

    @property
    def join_miss(self) -> float:
        """``max |p(T_j) - p_r(T_j)|`` of the exact replay of the plan [m]."""
        return float(self.plan.replay_terminal_miss)


def optimal_join_reference(coefficients, base, x0, *, join_time: float, u_max: float,
                           duration: float, piece: float = JOIN_PIECE,
                           vf: float = 0.0) -> OptimalJoinReference:
    """Solve the minimum-energy join from ``x0`` onto ``base`` at ``join_time``.

    Parameters
    ----------
    coefficients : Coefficients
        The controller's model of (6).
    base : object
        The reference to join (``state(t)``, ``input(t)``, ``warnings``).
    x0 : sequence of 4 floats
        The measured initial state [m, m, m/s, m/s].
    join_time : float
        T_j [s], ``0 < T_j < duration``.
    u_max : float
        The controller's input bound [T/m]; the plan keeps ``PLAN_INPUT_SHARE`` of it.
    duration : float
        The horizon [s].
    piece : float, optional
        Length of one input piece [s] (default :data:`JOIN_PIECE`).
    vf : float, optional
        Blood velocity the plan assumes [m/s] (the controller's model: 0).

    Returns
    -------
    OptimalJoinReference
        The plan, then ``base``.

    Raises
    ------
    InputError
        No input bound, or a join time outside ``(0, duration)``.
    ComputationError
        IPOPT did not converge, or the replay misses ``x_r(T_j)``: the solver's
        status and miss in the message, the result as ``partial``.
    """
    from .optimal import solve_optimal
    from .optimal_problem import join_problem

    if u_max is None:
        raise InputError("controller.u_max", "<missing>", "is required by start = 'optimal' "
                         "(the plan's input bound)", "T/m")
    tj = float(join_time)
    if not 0 < tj < duration:
        raise InputError("reference.join_time", tj, f"must be in (0, duration = {duration:.6g}) "
                         "s for start = 'optimal'", "s")
    x0 = np.asarray(x0, float)
    problem = join_problem(coefficients, x0, base, tj, u_max=PLAN_INPUT_SHARE * u_max,
                           margin=JOIN_MARGIN, piece=piece, vf=vf)
    result = solve_optimal(problem)
    if not result.success:
        raise ComputationError(
            f"start = 'optimal': no join onto the reference by join_time = {tj:g} s within "
            f"|u| <= {PLAN_INPUT_SHARE:g} u_max = {PLAN_INPUT_SHARE * u_max:.4g} T/m "
            f"({result.status}: {result.message}); a longer [reference] join_time may be "
            "feasible", partial=result)
    run = integrate_held(coefficients, x0, result.t_nodes, result.u, vf=vf,
                         contact=coefficients.contact_distance, dense=True)
    if run.contact_time is not None:  # the solver's replay met the target without contact
        raise ComputationError(f"start = 'optimal': the plan's exact integration touches at "
                               f"t = {run.contact_time:.6g} s", partial=result)
    return OptimalJoinReference(coefficients, float(duration), tuple(x0.tolist()), tj, base,
                                result, tuple(getattr(base, "warnings", ())),
                                _joined_dense(run.dense))


def _joined_dense(pieces):
    """One dense output ``t -> x(t)`` of the pieces' DOP853 solutions, evaluated in one pass.

    The pieces' steps are laid end to end (a node ends one piece and starts the
    next: it is kept once) as one :class:`scipy.integrate.OdeSolution`,
    evaluated by :class:`~lti_microbots.planning.trajectory.StackedDenseOutput`
    (scipy's arithmetic, all times at once).
    """
    from scipy.integrate import OdeSolution

    from .trajectory import StackedDenseOutput

    ts = np.concatenate([pieces[0].ts] + [p.ts[1:] for p in pieces[1:]])
    interpolants = [f for p in pieces for f in p.interpolants]
    return StackedDenseOutput.of(OdeSolution(ts, interpolants))


def start_summary(reference, start: str) -> dict:
    """The run's summary fields about where its reference started.

    Parameters
    ----------
    reference : object
        The reference the loop tracked.
    start : str
        The start in force (:func:`lti_microbots.engine.simulation.reference_start`).

    Returns
    -------
    dict
        ``start`` (``"optimal"`` only when a join was planned: with x0 on the
        reference it is ``"reference"``) and, for an optimal join,
        ``join_time`` [s], ``join_solve_time`` [s] (IPOPT), ``join_max_abs_u``
        [T/m], ``join_miss`` [m] (the exact replay's miss of x_r(T_j)) and
        ``join_status`` (IPOPT's).
    """
    if not isinstance(reference, OptimalJoinReference):
        return {"start": "reference" if start == "optimal" else start}
    plan = reference.plan
    return {"start": "optimal", "join_time": reference.join_time,
            "join_solve_time": float(plan.solve_time),
            "join_max_abs_u": float(np.max(np.abs(plan.u))),
            "join_miss": reference.join_miss, "join_status": plan.status}
