"""Planning a maneuver of N robots in a row: direct single shooting, warm start, verdict.

For N > 2 robots there is no Lemma 1 (no flat output that turns a gap formula
into a reference). A maneuver is planned instead as an optimal control
problem, by direct single shooting (:func:`plan_maneuver`):

* the input is piecewise constant on ``M`` equal intervals of ``[0, T]``
  (``[maneuver] intervals``), bounded by ``|u| <= u_max``;
* the cost is the input energy ``int u^2 dt`` [T^2/m^2 s];
* at ``T`` every neighbour gap has changed by ``gap_change`` and the robots
  move together (``v_i(T) = v_{i+1}(T)``);
* along the way every gap keeps ``contact + margin`` (at the interval nodes
  only; the final reference is checked densely).

Each shot integrates the row's model and its variational equations (the
analytic Jacobian of :mod:`lti_microbots.model.row`) with ``solve_ivp`` (DOP853),
so SLSQP (:func:`scipy.optimize.minimize`) gets exact gradients, from a
warm start (the best constant input, improved by a bounded Gauss-Newton). The
reference is then the exact solution (rtol 1e-12) of the nonlinear model
under the optimal input (:func:`reference_segments`), so it is dynamically
consistent by construction; its terminal miss is measured and reported, and
the plan's ``success`` is a verdict on it. :func:`maneuver_from_input` builds
the same exact reference for a given input.

The linearization and controllability along a plan are
:mod:`lti_microbots.planning.maneuver_linearization`; tracking it, the
``tvlqr`` controller in the engine's kernel
(:func:`lti_microbots.engine.simulation.track_maneuver`).
"""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import minimize

from ..base.errors import ComputationError, InputError
from ..base.limits import MAX_MANEUVER_EVALUATIONS
from ..model import row as rowmod

__all__ = [
    "METHODS",
    "ManeuverPlan",
    "plan_maneuver",
    "maneuver_from_input",
    "reference_segments",
]

#: Points inside each interval where the path constraint (no contact) is imposed.
_INNER = ()


@dataclass(frozen=True, eq=False)
class ManeuverPlan:
    """A planned maneuver: piecewise-constant input and the exact reference it produces.

    Attributes
    ----------
    coefficients : RowCoefficients
        The row the plan is for.
    t_nodes : ndarray (M+1,)
        Interval boundaries [s].
    u : ndarray (M,)
        Input on each interval [T/m].
    x0 : ndarray (2N,)
        Initial state [m, m/s].
    target_gaps : ndarray (N-1,)
        Wanted gaps at T [m].
    u_max : float or None
        Input bound [T/m] used.
    margin : float
        Clearance [m] above contact imposed.
    energy : float
        ``int u^2 dt`` [T^2/m^2 s].
    gap_miss : ndarray (N-1,)
        Gaps at T of the exact reference minus the targets [m].
    velocity_miss : ndarray (N-1,)
        ``v_i(T) - v_{i+1}(T)`` of the exact reference [m/s].
    min_clearance : float
        Smallest ``gap - contact`` along the reference (dense samples) [m].
    success : bool
        The optimizer converged and the exact reference meets the terminal
        conditions (|gap miss| <= 1 um, |velocity miss| <= 1e-5 m/s) and
        keeps ``min_clearance > 0``.
    message : str
        What the optimizer said, and what was missed if anything.
    iterations : int
        SLSQP iterations.

    _segments : list
        Internal: the integrated pieces of the exact reference, one per
        interval (not part of the API; used by :meth:`state` and friends).
    """

    coefficients: rowmod.RowCoefficients
    t_nodes: np.ndarray
    u: np.ndarray
    x0: np.ndarray
    target_gaps: np.ndarray
    u_max: float | None
    margin: float
    energy: float
    gap_miss: np.ndarray
    velocity_miss: np.ndarray
    min_clearance: float
    success: bool
    message: str
    iterations: int
    _segments: list = field(default_factory=list, repr=False)

    @cached_property
    def _dense(self) -> list:
        """The segments as :class:`~lti_microbots.planning.trajectory.StackedDenseOutput`:
        scipy's values bit for bit, every time of a segment in one pass (an ``OdeSolution``
        calls one interpolant at a time: 14 ms for A(t) at 200 times of row3, in each of
        the ~200 right-hand sides of its tvlqr discretization)."""
        from .trajectory import StackedDenseOutput

        return [StackedDenseOutput.of(seg) for seg in self._segments]

    @cached_property
    def _nodes(self) -> list:
        """``t_nodes`` as floats, for :func:`bisect.bisect_right` (one time in :meth:`state`)."""
        return self.t_nodes.tolist()

    @property
    def duration(self) -> float:
        """T [s]."""
        return float(self.t_nodes[-1])

    @property
    def warnings(self) -> tuple:
        """What a tracking loop must know of this plan, as :class:`Reference` says it.

        ``("infeasible under the actuator limit: ...",)`` when the planner did not
        meet its target (``success`` false), else ``()``.
        """
        if self.success:
            return ()
        return (f"infeasible under the actuator limit: the maneuver planner missed its "
                f"target ({self.message}; gap miss {np.max(np.abs(self.gap_miss)):.3g} m)",)

    def interval(self, t) -> np.ndarray:
        """Index of the interval of each time (the last interval includes T)."""
        t = np.atleast_1d(np.asarray(t, float))
        return np.clip(np.searchsorted(self.t_nodes, t, side="right") - 1, 0, self.u.size - 1)

    def state(self, t) -> np.ndarray:
        """Reference state at times ``t`` [s]: ``(2N,)`` for a scalar, ``(K, 2N)`` otherwise."""
        if np.ndim(t) == 0:  # one time (the Gramians' integrators): the same numbers
            k = bisect_right(self._nodes, float(t)) - 1
            return self._segments[min(max(k, 0), self.u.size - 1)](float(t))
        tt = np.atleast_1d(np.asarray(t, float))
        idx = self.interval(tt)
        out = np.empty((tt.size, self.x0.size))
        dense = self._dense
        for k in np.unique(idx):
            sel = idx == k
            out[sel] = dense[k](tt[sel]).T
        return out[0] if np.ndim(t) == 0 else out

    def input(self, t) -> np.ndarray:
        """Reference input u_r(t) [T/m] (right-continuous at the nodes)."""
        out = self.u[self.interval(t)]
        return out[0] if np.ndim(t) == 0 else out

    def state_matrix(self, t) -> np.ndarray:
        """A(t) of the row's linearization along the plan, ``(K, 2N, 2N)`` [1/s, 1/s^2]."""
        return rowmod.jacobian_state(self.state(np.atleast_1d(np.asarray(t, float))),
                                     self.coefficients)


class _Budget:
    """Right-hand-side evaluations left to the planner (:data:`MAX_MANEUVER_EVALUATIONS`)."""

    def __init__(self, evaluations: int | None):
        self.limit = None if evaluations is None else int(evaluations)
        self.used = 0

    def spend(self) -> None:
        self.used += 1
        if self.limit is not None and self.used > self.limit:
            raise _OverBudget(self.limit)


class _OverBudget(Exception):
    """The planner's work limit is spent (caught by :func:`plan_maneuver`)."""


def _counted(f, budget):
    if budget is None:
        return f

    def g(*args):
        budget.spend()
        return f(*args)

    return g


def _shoot(c, x0, t_nodes, u, *, rtol, sensitivities=True, budget=None):
    """States at the nodes and their sensitivities d x_k / d u (M+1, 2N, M)."""
    n2 = x0.size
    M = u.size
    f, _ = _single(c)
    f = _counted(f, budget)
    xs = np.empty((M + 1, n2))
    xs[0] = x0
    S = np.zeros((M + 1, n2, M)) if sensitivities else None
    atol = np.concatenate([np.full(n2 // 2, 1e-12), np.full(n2 // 2, 1e-11)])
    if sensitivities:
        aug = _augmented(c, budget)
        eye0 = np.hstack([np.eye(n2), np.zeros((n2, 1))]).ravel()
        tol = np.concatenate([atol, np.full(n2 * (n2 + 1), 1e-10)])
    for k in range(M):
        uk = float(u[k])
        if sensitivities:
            def rhs(t, y, uk=uk):
                return aug(y, uk)

            y0 = np.concatenate([xs[k], eye0])
        else:
            def rhs(t, y, uk=uk):
                return f(y, uk)

            y0, tol = xs[k], atol
        sol = solve_ivp(rhs, (t_nodes[k], t_nodes[k + 1]), y0, method="DOP853", rtol=rtol,
                        atol=tol)
        if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
            raise _ShotFailed(k)
        xs[k + 1] = sol.y[:n2, -1]
        if sensitivities:
            Y = sol.y[n2:, -1].reshape(n2, n2 + 1)
            S[k + 1] = Y[:, :n2] @ S[k]
            S[k + 1, :, k] += Y[:, -1]
    return xs, S


def _single(c):
    """Fast right-hand side and Jacobian of ONE state (2N,) (tested equal to
    :func:`lti_microbots.model.row.dynamics` / :func:`~lti_microbots.model.row.jacobian_state`)."""
    a, alpha, e = c.arrays()
    n = a.size
    eye = np.eye(n)
    top = np.hstack([np.zeros((n, n)), eye])
    drag = -np.diag(a)

    def parts(x):
        p = x[:n]
        d = p[:, None] - p[None, :] + eye  # diagonal 1: e_ii = 0 cancels it
        ad = np.abs(d)
        inv4 = 1.0 / (ad * ad * ad * ad)
        return d, ad, inv4

    def f(x, u, vf=0.0):
        d, _, inv4 = parts(x)
        acc = -a * (x[n:] - vf) + alpha * u - np.sum(np.sign(d) * e * inv4, axis=1)
        return np.concatenate([x[n:], acc])

    def jac(x):
        _, ad, inv4 = parts(x)
        k = 4.0 * e * inv4 / ad
        K = np.diag(np.sum(k, axis=1)) - k
        return np.vstack([top, np.hstack([K, drag])])

    return f, jac


def _augmented(c, budget=None):
    """Right-hand side of the row and its variational equations in ONE call.

    ``aug(y, u)`` for ``y = [x (2N), vec(Y) (2N (2N+1))]``, ``Y = [dx/dx0 | dx/du]``,
    returns ``[f(x, u), vec(J(x) Y + [0 | B])]``: the numbers of :func:`_single`'s ``f``
    and ``jac`` to the last bit (the pair and its distances computed once, the Jacobian's
    constant blocks filled once, only products with +-1 or 4 regrouped, which are exact),
    so a shot is unchanged (tests/test_maneuver.py checks it against ``f`` and ``jac``).
    One call spends one evaluation of ``budget``.
    """
    a, alpha, e = c.arrays()
    n = a.size
    n2 = 2 * n
    eye = np.eye(n)
    J = np.vstack([np.hstack([np.zeros((n, n)), eye]),
                   np.hstack([np.zeros((n, n)), -np.diag(a)])])
    K = J[n:, :n]  # a view: the stiffness block, rewritten at every call
    diag = np.arange(n)
    na = -a
    B = rowmod.input_matrix(c)[:, 0]
    shape = (n2, n2 + 1)
    add_reduce, sign, absolute, negative = np.add.reduce, np.sign, np.abs, np.negative
    concatenate = np.concatenate

    def aug(y, u):
        if budget is not None:
            budget.spend()
        p = y[:n]
        d = p[:, None] - p + eye  # diagonal 1: e_ii = 0 cancels it
        ad = absolute(d)
        inv4 = 1.0 / (ad * ad * ad * ad)
        # sign(d) e inv4 as sign(d) (e inv4), and 4 e inv4 / ad as 4 (e inv4) / ad: a
        # product with +-1 or 4 is exact, so these are f's and jac's numbers
        ei4 = e * inv4
        k = 4.0 * ei4 / ad
        negative(k, out=K)
        K[diag, diag] = add_reduce(k, 1) - k[diag, diag]
        dY = J @ y[n2:].reshape(shape)
        dY[:, -1] += B
        v = y[n:n2]
        return concatenate((v, na * v + alpha * u - add_reduce(sign(d) * ei4, 1), dY.ravel()))

    return aug


class _ShotFailed(Exception):
    def __init__(self, k):
        super().__init__(k)
        self.k = k


def reference_segments(c, x0, t_nodes, u):
    """Exact (rtol 1e-12) dense solutions of the row, one per interval of a held input.

    Parameters
    ----------
    c : RowCoefficients
        The row of N robots.
    x0 : array_like (2N,)
        Initial state [m, m/s].
    t_nodes : array_like (M+1,)
        Interval boundaries [s], increasing.
    u : array_like (M,)
        Input held on each interval [T/m].

    Returns
    -------
    list of callable
        ``M`` dense solutions (DOP853, rtol 1e-12); solution ``k`` maps times
        [s] in ``[t_nodes[k], t_nodes[k+1]]`` to states (2N, K) [m, m/s].

    Raises
    ------
    ComputationError
        The integration failed on an interval (typically a collision).
    """
    segs = []
    x = np.asarray(x0, float)
    f, _ = _single(c)
    n2 = x.size
    atol = np.concatenate([np.full(n2 // 2, 1e-14), np.full(n2 // 2, 1e-13)])
    for k in range(u.size):
        sol = solve_ivp(lambda t, y, uk=float(u[k]): f(y, uk),
                        (t_nodes[k], t_nodes[k + 1]), x, method="DOP853", rtol=1e-12,
                        atol=atol, dense_output=True)
        if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
            raise ComputationError(f"the reference integration failed on interval {k} "
                                   f"[{t_nodes[k]:.6g}, {t_nodes[k + 1]:.6g}] s: {sol.message}")
        segs.append(sol.sol)
        x = sol.y[:, -1]
    return segs


def _smoothstep(s):
    """C^2 smoothstep 10 s^3 - 15 s^4 + 6 s^5 and its derivative (per unit s)."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s), 30 * s * s * (1 - s) ** 2


def _constant_start(c, x0, t_nodes, target, u_bound, candidates: int = 41, budget=None):
    """Initial guess: the constant input (of ``candidates`` in ``[-u_bound, u_bound]``)
    with no contact on ``[0, T]`` whose final gaps are nearest the targets (zeros if
    every one ends in contact).

    The robots attract each other (1/d^4), so ``u = 0`` may end in contact;
    the optimizer's first shots need a start that keeps them apart.
    """
    f, _ = _single(c)
    f = _counted(f, budget)
    contact = np.asarray(c.contact_distances)
    n = c.n_robots

    def event(t, y):
        return float(np.min(y[: n - 1] - y[1:n] - contact))

    event.terminal = True
    best, best_u = np.inf, 0.0
    for u in np.linspace(-u_bound, u_bound, candidates):
        sol = solve_ivp(lambda t, y, u=u: f(y, u),
                        (0.0, t_nodes[-1]), x0, method="DOP853", rtol=1e-6, atol=1e-10,
                        events=event)
        if sol.status != 0:
            continue
        err = float(np.sum((rowmod.gaps(sol.y[:, -1]) - target) ** 2))
        if err < best:
            best, best_u = err, u
    return np.full(t_nodes.size - 1, best_u)


def plan_maneuver(coefficients: rowmod.RowCoefficients, spec, *, u_max: float | None = None,
                  rtol: float = 1e-9, max_iterations: int = 200,
                  raise_on_failure: bool = True, settle: bool | None = None,
                  velocity_weight: float = 0.0, headroom: float = 0.9,
                  warm_start: str = "least_squares", warm_evaluations: int = 50,
                  max_evaluations: int | None = MAX_MANEUVER_EVALUATIONS,
                  method: str = "ipopt") -> ManeuverPlan:
    """Plan the maneuver of ``spec`` (a :class:`~lti_microbots.scenario.load.ManeuverSpec`).

    Parameters
    ----------
    coefficients : RowCoefficients
        The row.
    spec : ManeuverSpec
        Start, gap changes, duration T [s], intervals M, margin [m].
    u_max : float, optional
        Input bound [T/m] (None: unbounded).
    rtol : float
        Relative tolerance of the shots (the final reference uses 1e-12).
    max_iterations : int
        SLSQP iteration limit.
    raise_on_failure : bool
        Raise :class:`ComputationError` (with the best plan found as
        ``partial``) when the plan does not meet its conditions; otherwise
        return it with ``success = False``.
    settle : bool, optional
        Also require equal velocities at T (default: ``spec.settle``). For
        N >= 3 this is usually out of reach under |u| <= u_max: without the
        interaction the quantities ``(v_i + a_i p_i)/alpha_i - (v_j + a_j p_j)/alpha_j``
        are invariant, and meeting both asks for a common final velocity of
        metres per second.
    headroom : float
        Share of ``u_max`` the plan may use (default 0.9): the rest is left to
        the feedback (a plan at the limit leaves a tracking loop nothing to
        correct with; measured 17 um final error from the exact start).
    warm_start : "least_squares" or "constant"
        ``"constant"``: SLSQP starts from the best constant input
        (:func:`_constant_start`). ``"least_squares"`` (default): that start is first
        improved by a bounded Gauss-Newton (``scipy.optimize.least_squares``,
        trf) on the terminal gap miss in mm plus ``0.01 z`` (z = u / (headroom
        u_max)), with the exact sensitivities; SLSQP starts there, and the
        result with the smaller terminal gap miss is kept. Measured on
        ``row4.toml``: best found miss 0.41 mm instead of 6.8 mm, in 16 s
        instead of more than 300 s; ``row3.toml``: the same optimum, in 18 s
        instead of 6.4 s.
    warm_evaluations : int
        Shot limit of the least-squares warm start.
    max_evaluations : int or None
        Work limit: right-hand-side evaluations of the row's model (with its
        sensitivities) for the constant start, the warm start and SLSQP
        together (default :data:`~lti_microbots.base.limits.MAX_MANEUVER_EVALUATIONS`,
        about 21 s of one core at M = 20; None: no limit). When it is spent the planner
        stops with the last SLSQP iterate (or the warm start), a plan with
        ``success = False`` (docs/limits.md).
    velocity_weight : float
        Without ``settle``: weight of ``sum ((v_i - v_{i+1})(T) / 10 mm/s)^2``
        added to the energy (in units of ``u_scale^2 s``; default 0).
    method : "ipopt" or "slsqp"
        ``"ipopt"`` (default): first the same problem on CasADi multiple
        shooting (RK4 pieces, :func:`lti_microbots.planning.optimal.solve_optimal`)
        with ``|u| <= headroom u_max``, the margin and the gap target
        (:func:`_ipopt_plan`); its input is replayed exactly and judged by the
        criteria of ``success`` below. Where that problem cannot be posed
        within the work limits (docs/limits.md), ``settle`` or a
        ``velocity_weight`` asks for what it does not express, IPOPT does not
        converge in :data:`IPOPT_ITERATIONS` iterations, or the replay misses,
        the single-shooting SLSQP route below runs (``"slsqp"`` runs it
        alone). Measured on ``row3.toml``: the optimum of the SLSQP route
        (inputs within 4e-7 T/m, energies within 3e-12 relative) in about
        2 s instead of 14 s (side by side, load 4.4).

    Returns
    -------
    ManeuverPlan
    """
    c = coefficients
    settle = bool(getattr(spec, "settle", False)) if settle is None else bool(settle)
    x0 = spec.x0
    M = int(spec.intervals)
    T = float(spec.duration)
    t_nodes = np.linspace(0.0, T, M + 1)
    target = rowmod.gaps(x0) + np.asarray(spec.gap_change, float)
    floor = np.asarray(c.contact_distances, float) + spec.margin
    if not 0 < headroom <= 1:
        raise InputError("headroom", headroom, "must be in (0, 1]")
    us = headroom * u_max if u_max is not None else 0.2
    if method not in METHODS:
        raise InputError("method", method, f"must be one of {', '.join(METHODS)}")
    if method == "ipopt" and u_max is not None and not settle and velocity_weight == 0:
        found = _ipopt_plan(c, spec, us)
        if found is not None:
            u, message, nit = found
            plan = _finish(c, x0, t_nodes, u, target, u_max, spec.margin, message, nit, True,
                           settle)
            if plan.success:  # else the SLSQP route
                return plan
    problem = _Shooting(c, x0, t_nodes, target, floor, us, rtol=rtol, settle=settle,
                        velocity_weight=velocity_weight, budget=_Budget(max_evaluations))
    if warm_start not in ("constant", "least_squares"):
        raise InputError("warm_start", warm_start, "must be 'constant' or 'least_squares'")
    z, message, nit, ok = _solve(problem, t_nodes, u_max, warm_start=warm_start,
                                 warm_evaluations=warm_evaluations,
                                 max_iterations=max_iterations)
    u = z * us
    plan = _finish(c, x0, t_nodes, u, target, u_max, spec.margin, message, nit, ok, settle)
    if not plan.success and raise_on_failure:
        raise ComputationError(f"maneuver not met: {plan.message}", partial=plan)
    return plan


class _Shooting:
    """The single-shooting transcription of a maneuver, in the scaled input ``z = u / us``.

    A shot integrates the row's model and its sensitivities from ``x0`` under
    the piecewise-constant input on the equal intervals of ``t_nodes``; the
    energy (:meth:`cost`), the terminal gaps and velocities (:meth:`terminal`)
    and the no-contact path constraint (:meth:`path`) follow with their exact
    gradients. Gaps are scaled by 1 mm, relative velocities by 10 mm/s. The
    last shot is cached; a shot that ends in contact returns the last good one,
    marked failed (a penalty of 1e3 on the constraints).
    """

    #: Constraint scales: gaps [m] (1 mm), relative velocities [m/s] (10 mm/s).
    GAP_SCALE, VELOCITY_SCALE = 1e-3, 1e-2

    def __init__(self, c, x0, t_nodes, target, floor, us: float, *, rtol: float,
                 settle: bool, velocity_weight: float, budget: _Budget):
        M, T = t_nodes.size - 1, t_nodes[-1]
        self.c, self.x0, self.M, self.us = c, x0, M, us
        self.n = c.n_robots
        self.h = T / M
        self.target, self.floor = target, floor
        self.rtol, self.settle, self.velocity_weight = rtol, settle, velocity_weight
        self.budget = budget
        # path points: the nodes and the _INNER points of each interval (same input)
        self.fine = np.concatenate([t_nodes[k] + self.h * np.array((0.0,) + _INNER)
                                    for k in range(M)] + [[T]])
        self.per = len(_INNER) + 1
        self._cache = {}
        self._last_good = None

    def shots(self, z):
        """(xs, S, failed): a shot that ends in contact returns the last good one, failed."""
        key = z.tobytes()
        if key not in self._cache:
            u = z * self.us
            self._cache.clear()
            try:
                # fine grid: piecewise-constant input repeated on the sub-intervals
                xs, S = _shoot(self.c, self.x0, self.fine, np.repeat(u, self.per),
                               rtol=self.rtol, budget=self.budget)
                S = S.reshape(S.shape[0], S.shape[1], self.M, self.per).sum(-1) * self.us
                self._cache[key] = self._last_good = (xs, S, False)
            except _ShotFailed:
                if self._last_good is None:
                    raise ComputationError("the optimizer's first shot ends in contact "
                                           "(no constant input in the bounds avoids it)"
                                           ) from None
                self._cache[key] = self._last_good[:2] + (True,)
        return self._cache[key]

    def cost(self, z):
        """Energy in units of u_scale^2 s, plus (without ``settle``) the weighted squared
        relative velocities at T in units of 10 mm/s."""
        n, vs = self.n, self.VELOCITY_SCALE
        val, grad = float(np.sum(z**2) * self.h), 2.0 * z * self.h
        if not self.settle and self.velocity_weight > 0:
            xs, S, failed = self.shots(z)
            dv = (xs[-1, n:-1] - xs[-1, n + 1:]) / vs
            Dv = (S[-1, n:-1] - S[-1, n + 1:]) / vs
            val += self.velocity_weight * float(dv @ dv) + (1e3 if failed else 0.0)
            grad = grad + 2.0 * self.velocity_weight * (dv @ Dv)
        return val, grad

    def terminal(self, z):
        """Scaled terminal gap misses (and, with ``settle``, relative velocities), Jacobian."""
        n, gs, vs = self.n, self.GAP_SCALE, self.VELOCITY_SCALE
        xs, S, failed = self.shots(z)
        g = (rowmod.gaps(xs[-1]) - self.target) / gs + (1e3 if failed else 0.0)
        dv = (xs[-1, n:-1] - xs[-1, n + 1:]) / vs
        Dg = (S[-1, : n - 1] - S[-1, 1:n]) / gs
        Dv = (S[-1, n:-1] - S[-1, n + 1:]) / vs
        if not self.settle:
            return g, Dg
        return np.concatenate([g, dv]), np.vstack([Dg, Dv])

    def path(self, z):
        """Scaled clearance above ``floor`` of every gap at the path points, Jacobian."""
        n, gs = self.n, self.GAP_SCALE
        xs, S, failed = self.shots(z)
        g = (xs[1:, : n - 1] - xs[1:, 1:n] - self.floor) / gs - (1e3 if failed else 0.0)
        Dg = (S[1:, : n - 1] - S[1:, 1:n]) / gs
        return g.ravel(), Dg.reshape(-1, self.M)

    def constraints(self) -> list[dict]:
        """SLSQP's constraints: terminal (equality) and path (inequality)."""
        return [{"type": "eq", "fun": lambda z: self.terminal(z)[0],
                 "jac": lambda z: self.terminal(z)[1]},
                {"type": "ineq", "fun": lambda z: self.path(z)[0],
                 "jac": lambda z: self.path(z)[1]}]


#: The routes :func:`plan_maneuver` knows (its ``method``).
METHODS = ("ipopt", "slsqp")
#: IPOPT's iteration cap in :func:`_ipopt_plan`: a solve that does not converge costs at
#: most ``IPOPT_ITERATIONS x steps`` RK4 step-iterations (about 4 s at M = 50) before the
#: SLSQP route runs (docs/limits.md). row3 and row4 converge in about 12.
IPOPT_ITERATIONS = 60


def _ipopt_plan(c, spec, us: float):
    """IPOPT's plan of the maneuver: ``(u (M,), message, iterations)``, or None.

    The problem is :func:`~lti_microbots.planning.optimal_problem.maneuver_problem`
    on the planner's ``M`` pieces with ``|u| <= us``. It is not posed past the
    transcription limits (:data:`~lti_microbots.base.limits.MAX_SHOOTING_STEPS`,
    :data:`~lti_microbots.base.limits.MAX_SHOOTING_SUBSTEPS`, and at least one
    iteration in :data:`~lti_microbots.base.limits.MAX_SHOOTING_WORK`); a solve
    that does not converge gives None (its own replay check included).
    """
    from ..base import limits
    from .optimal import default_substeps, solve_optimal
    from .optimal_problem import maneuver_problem

    M = int(spec.intervals)
    try:
        problem = maneuver_problem(c, spec, u_max=us, piece=float(spec.duration) / M)
        substeps = default_substeps(problem)
        steps = problem.pieces * substeps
        iterations = min(IPOPT_ITERATIONS, limits.MAX_SHOOTING_WORK // steps)
        if (problem.pieces != M or steps > limits.MAX_SHOOTING_STEPS or iterations < 1
                or substeps > limits.MAX_SHOOTING_SUBSTEPS):
            return None
        plan = solve_optimal(problem, max_iterations=int(iterations))
    except (InputError, ComputationError, RuntimeError):  # RuntimeError: CasADi refuses
        return None
    if not plan.success:
        return None
    u = np.clip(np.asarray(plan.u, float), -us, us)
    return u, (f"IPOPT ({plan.status}, {plan.iterations} iterations) on the CasADi "
               "multiple-shooting transcription, replayed exactly"), int(plan.iterations)


def _solve(problem: _Shooting, t_nodes, u_max: float | None, *, warm_start: str,
           warm_evaluations: int, max_iterations: int):
    """Warm start and SLSQP on ``problem``: ``(z, message, iterations, converged)``.

    A failed shot or the spent work limit stops with the last iterate (or the
    warm start); without convergence the least-squares warm start is kept
    when its terminal miss is smaller.
    """
    c, n, M, us, budget = problem.c, problem.n, problem.M, problem.us, problem.budget
    bounds = [(-1.0, 1.0)] * M if u_max is not None else None
    spent = (f"stopped at the planner's work limit of {budget.limit or 0:.3g} right-hand-side "
             "evaluations (docs/limits.md)")
    iterate = {"z": np.zeros(M), "nit": 0}
    try:
        z0 = _constant_start(c, problem.x0, t_nodes, problem.target, us, budget=budget) / us
        iterate["z"] = z0
        if warm_start == "least_squares" and u_max is not None:
            z0 = _least_squares_start(problem.terminal, z0, n, M, warm_evaluations)
            iterate["z"] = z0

        def keep(zk):
            iterate["z"], iterate["nit"] = np.array(zk), iterate["nit"] + 1

        res = minimize(lambda z: problem.cost(z)[0], z0, jac=lambda z: problem.cost(z)[1],
                       method="SLSQP", bounds=bounds, constraints=problem.constraints(),
                       callback=keep,
                       options={"maxiter": int(max_iterations), "ftol": 1e-12})
        z, message, nit, ok = res.x, str(res.message), int(res.nit), bool(res.success)
    except ComputationError as exc:
        z0 = iterate["z"]
        z, message, nit, ok = z0, str(exc), iterate["nit"], False
    except _OverBudget:
        z0 = iterate["z"]
        z, message, nit, ok = z0, spent, iterate["nit"], False
    if u_max is not None:
        z = np.clip(z, -1.0, 1.0)
    terminal = problem.terminal
    if warm_start == "least_squares" and not ok and _miss(terminal, z, n) > _miss(terminal,
                                                                                  z0, n):
        z, message = z0, f"{message}; kept the least-squares warm start (smaller miss)"
    return z, message, nit, ok


def _miss(terminal, z, n):
    """Largest terminal gap miss [mm] of a shot (inf when it fails)."""
    try:
        g = terminal(z)[0][: n - 1]
    except (ComputationError, _OverBudget):
        return float("inf")
    return float(np.max(np.abs(g)))


def _least_squares_start(terminal, z0, n, M, evaluations, weight=0.01):
    """Bounded Gauss-Newton on the terminal gap miss [mm] (plus ``weight * z``)."""
    from scipy.optimize import least_squares

    def res(z):
        return np.concatenate([terminal(z)[0][: n - 1], weight * z])

    def jac(z):
        return np.vstack([terminal(z)[1][: n - 1], weight * np.eye(M)])

    try:
        out = least_squares(res, z0, jac=jac, bounds=(-1.0, 1.0), method="trf",
                            max_nfev=int(evaluations), xtol=1e-8, ftol=1e-8, gtol=1e-10)
    except (ComputationError, ValueError):  # ValueError: residuals not finite at z0
        return z0
    return np.clip(out.x, -1.0, 1.0)


def maneuver_from_input(coefficients: rowmod.RowCoefficients, x0, *, duration: float, u,
                        target_gaps=None, u_max: float | None = None,
                        margin: float = 0.0) -> ManeuverPlan:
    """The exact reference of the row under a given piecewise-constant input.

    Parameters
    ----------
    coefficients : RowCoefficients
        The row.
    x0 : array_like (2N,)
        Initial state [m, m/s].
    duration : float
        T [s], split into ``len(u)`` equal intervals.
    u : array_like (M,)
        Input on each interval [T/m].
    target_gaps : array_like (N-1,), optional
        Gaps [m] the plan is judged against (default: those reached).
    u_max, margin : optional
        Recorded in the plan (not enforced).

    Returns
    -------
    ManeuverPlan
        The plan (its ``success`` judged against ``target_gaps``).
    """
    u = np.asarray(u, float).reshape(-1)
    x0 = np.asarray(x0, float).reshape(-1)
    t_nodes = np.linspace(0.0, float(duration), u.size + 1)
    segs = reference_segments(coefficients, x0, t_nodes, u)
    reached = rowmod.gaps(segs[-1](t_nodes[-1]))
    target = reached if target_gaps is None else np.asarray(target_gaps, float)
    return _finish(coefficients, x0, t_nodes, u, target, u_max, margin, "given input", 0,
                   True, False)


def _finish(c, x0, t_nodes, u, target, u_max, margin, message, nit, ok,
            settle) -> ManeuverPlan:
    n = c.n_robots
    try:
        segs = reference_segments(c, x0, t_nodes, u)
    except ComputationError as exc:
        nan = np.full(n - 1, np.nan)
        return ManeuverPlan(c, t_nodes, u, x0, target, u_max, margin, float(np.sum(u**2)
                            * np.diff(t_nodes)[0]), nan, nan, float("nan"), False,
                            f"{message}; {exc}", nit, [])
    plan = ManeuverPlan(c, t_nodes, u, x0, target, u_max, margin,
                        float(np.sum(u**2 * np.diff(t_nodes))), np.zeros(n - 1),
                        np.zeros(n - 1), 0.0, ok, message, nit, segs)
    xT = plan.state(t_nodes[-1])
    gap_miss = rowmod.gaps(xT) - target
    vel_miss = xT[n:-1] - xT[n + 1:]
    dense = np.linspace(0.0, t_nodes[-1], 20 * u.size + 1)
    clearance = float(np.min(rowmod.gaps(plan.state(dense)) - np.asarray(c.contact_distances)))
    problems = []
    if np.max(np.abs(gap_miss)) > 1e-6:
        problems.append(f"terminal gaps missed by up to {np.max(np.abs(gap_miss)) * 1e3:.3g} mm")
    if settle and np.max(np.abs(vel_miss)) > 1e-5:
        problems.append(f"relative velocities at T up to {np.max(np.abs(vel_miss)) * 1e3:.3g}"
                        " mm/s")
    if not clearance > 0:
        problems.append(f"robots touch (clearance {clearance * 1e3:.3g} mm)")
    success = ok and not problems
    text = message if not problems else f"{message}; best found: " + ", ".join(problems)
    if not ok and not problems:
        text = f"{message} (the optimizer did not converge)"
    return ManeuverPlan(c, t_nodes, u, x0, target, u_max, margin, plan.energy, gap_miss,
                        vel_miss, clearance, success, text, nit, segs)
