"""Nonlinear optimal control of the row (6) by direct multiple shooting, CasADi + IPOPT.

The problem (:class:`~lti_microbots.planning.optimal_problem.OptimalControlProblem`)
is transcribed as follows:

* the input is piecewise constant on M equal pieces of ``[0, T]``, written
  ``u_k = u_max z_k`` with ``|z_k| <= 1``;
* the state at each node is a decision variable, in mm and mm/s (the scaled
  ``X = 1e3 x``: positions of tens of mm, gaps of a few, velocities of tens of
  mm/s, all of order one to a hundred);
* on each piece the model is integrated by ``substeps`` classical RK4 steps
  (the drag modes ``-a_i`` of a few hundred 1/s ask for ``a_max h / substeps
  <= 0.5``, :func:`default_substeps`), and the node defect is an equality;
* every neighbour gap at every node keeps ``>= contact + margin``;
* the target (state or gaps at T) is an equality, or a weighted terminal cost;
* the objective is the energy ``int u^2 dt`` (``u_max^2 h sum z_k^2``), the
  final time T (free between bounds; ``h = T / M``) or the terminal cost alone.

IPOPT (shipped with CasADi's wheel) solves it with the exact Hessian of the
expanded SX graph. **Convention**: :func:`solve_optimal` never raises for a
solve that does not converge or misses; it returns the
:class:`OptimalResult` with ``success = False``, IPOPT's return status and
the numbers. ``success`` is True only when IPOPT says ``Solve_Succeeded``
*and* the independent replay agrees: the returned input integrated through
the true model by ``scipy.integrate.solve_ivp`` (DOP853, rtol 1e-10) meets the
target within ``tolerance`` and keeps every gap above contact.
:meth:`OptimalResult.raise_on_failure` turns a failure into a
:class:`~lti_microbots.base.errors.ComputationError` carrying the result.

:func:`minimum_time` bisects the horizon on fixed-time problems (the join
target ``x_r(T)`` moves with T); ``objective = "time"`` is the free-final-time
formulation for a fixed target.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..base.errors import ComputationError, InputError
from ..model.row import dynamics, gaps, positions_from_gaps, state_names, symbolic_interaction
from .optimal_problem import OptimalControlProblem

__all__ = [
    "SCALE",
    "SUCCESS_STATUS",
    "default_substeps",
    "OptimalResult",
    "solve_optimal",
    "replay",
    "Replay",
    "MinimumTime",
    "minimum_time",
]

#: State scale [m per mm]: the decision variables are the state in mm and mm/s.
SCALE = 1e-3
#: The only IPOPT return status counted as converged.
SUCCESS_STATUS = "Solve_Succeeded"


def default_substeps(problem: OptimalControlProblem) -> int:
    """RK4 steps per piece: the smallest S with ``a_max h / S <= 0.5`` (h the piece length).

    Measured on the sim2 join (10 ms pieces, a_max = 557 1/s): the replay's
    terminal miss is 1.7e-9 m with S = 6, 7.6e-11 m with S = 12 (this rule)
    and 4.8e-12 m with S = 23 at T = 1.5 s (RK4's h^4).

    Parameters
    ----------
    problem : OptimalControlProblem
        The problem (its coefficients, horizon or ``time_bounds`` and pieces).

    Returns
    -------
    int
        ``problem.substeps`` when given, else ``max(1, ceil(2 a_max h))``
        with ``h`` the longest piece [s] (``T_max / M`` for a free time).
    """
    if problem.substeps is not None:
        return int(problem.substeps)
    T = problem.time_bounds[1] if problem.free_time else problem.horizon
    h = T / problem.pieces
    return max(1, math.ceil(2.0 * max(problem.coefficients.a) * h))


def _rhs_scaled(c, u_max, vf):
    """The model in mm, mm/s with z = u / u_max, as a function of CasADi symbols."""
    import casadi as ca

    n = c.n_robots
    a, alpha, e = c.arrays()
    e_mm = e / SCALE**5  # e / d^4 [m/s^2] = (e / SCALE^5) / d_mm^4 [mm/s^2]

    def rhs(X, z):
        P, V = X[:n], X[n:]
        acc = [-a[i] * (V[i] - vf / SCALE) + alpha[i] * u_max / SCALE * z
               + symbolic_interaction(P, e_mm, n, i) for i in range(n)]
        return ca.vertcat(V, *acc)

    return rhs


def _piece_function(problem: OptimalControlProblem, substeps: int):
    """CasADi Function (X, z, h) -> X after one piece of length h, by RK4."""
    import casadi as ca

    n2 = 2 * problem.n_robots
    rhs = _rhs_scaled(problem.coefficients, problem.u_max, problem.vf)
    X = ca.SX.sym("X", n2)
    z = ca.SX.sym("z")
    h = ca.SX.sym("h")
    dt = h / substeps
    Y = X
    for _ in range(substeps):
        k1 = rhs(Y, z)
        k2 = rhs(Y + dt / 2 * k1, z)
        k3 = rhs(Y + dt / 2 * k2, z)
        k4 = rhs(Y + dt * k3, z)
        Y = Y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("piece", [X, z, h], [Y])


@dataclass(frozen=True, eq=False)
class Replay:
    """The returned input integrated through the true model (solve_ivp, DOP853).

    Attributes
    ----------
    t : numpy.ndarray, shape (K,)
        Dense sample times [s].
    x : numpy.ndarray, shape (K, 2N)
        Replayed states [m, m/s].
    completed : bool
        False when a contact (or an integration failure) stopped it.
    message : str
        What stopped it, or ``"completed"``.
    """

    t: np.ndarray
    x: np.ndarray
    completed: bool
    message: str


def replay(problem: OptimalControlProblem, u, horizon: float | None = None, *,
           rtol: float = 1e-10, samples: int = 8) -> Replay:
    """Integrate a piecewise-constant input through the row's model, piece by piece.

    Parameters
    ----------
    problem : OptimalControlProblem
        Coefficients, x0, vf.
    u : array_like, shape (M,)
        Input on each of M equal pieces [T/m].
    horizon : float, optional
        T [s] (default the problem's).
    rtol : float
        Relative tolerance of DOP853 (atol 1e-14 m on positions, 1e-13 m/s).
    samples : int
        Dense samples per piece (the clearance is measured on them).

    Returns
    -------
    Replay
        Stops at the first contact (gap <= contact distance).
    """
    from scipy.integrate import solve_ivp

    c = problem.coefficients
    n = c.n_robots
    u = np.asarray(u, float).reshape(-1)
    T = float(problem.guess_horizon() if horizon is None else horizon)
    nodes = np.linspace(0.0, T, u.size + 1)
    contact = np.asarray(c.contact_distances)
    atol = np.concatenate([np.full(n, 1e-14), np.full(n, 1e-13)])

    def touch(t, x, uk=None):
        return float(np.min(gaps(x) - contact))

    touch.terminal = True
    ts, xs = [0.0], [np.asarray(problem.x0, float)]
    for k, uk in enumerate(u):
        grid = np.linspace(nodes[k], nodes[k + 1], samples + 1)[1:]
        sol = solve_ivp(lambda t, x, uk=uk: dynamics(t, x, uk, c, vf=problem.vf),
                        (nodes[k], nodes[k + 1]), xs[-1], method="DOP853", rtol=rtol,
                        atol=atol, t_eval=grid, events=touch)
        # with t_eval, solve_ivp leaves t and y as empty lists when it stops (contact)
        # before the first sample of the piece
        st = np.asarray(sol.t, float).reshape(-1)
        ts.extend(st.tolist())
        xs.extend(np.asarray(sol.y, float).reshape(2 * n, st.size).T)
        if sol.status != 0 or st.size < grid.size:
            why = "contact" if sol.status == 1 else sol.message
            stop = sol.t_events[0][0] if sol.status == 1 and len(sol.t_events[0]) else (
                st[-1] if st.size else nodes[k])
            return Replay(np.array(ts), np.array(xs), False, f"{why} at t = {stop:.6g} s")
    return Replay(np.array(ts), np.array(xs), True, "completed")


@dataclass(frozen=True, eq=False)
class OptimalResult:
    """A solved (or failed) optimal control problem, with its replay.

    Returned by :func:`solve_optimal`; a failed solve is one too (``success``
    False), never a plan.

    Attributes
    ----------
    problem : OptimalControlProblem
        What was solved.
    success : bool
        IPOPT converged (``Solve_Succeeded``) and the replay meets the target
        within ``tolerance`` without contact.
    status : str
        IPOPT's return status (``"Solve_Succeeded"``, ``"Infeasible_Problem_Detected"``...).
    message : str
        The verdict in words (what was missed, if anything).
    horizon : float
        Final time T [s] (the optimum for a free time).
    t_nodes : numpy.ndarray, shape (M+1,)
        Piece boundaries [s].
    u : numpy.ndarray, shape (M,)
        Input on each piece [T/m].
    x_nodes : numpy.ndarray, shape (M+1, 2N)
        The solver's states at the nodes [m, m/s].
    objective : float
        The objective's value: energy [T^2/m^2 s], time [s] or (``"terminal"``)
        the terminal cost (weights times squared mm misses).
    energy : float
        ``int u^2 dt`` [T^2/m^2 s].
    terminal_cost : float
        The weighted terminal cost at the optimum (0 for an equality target).
    max_input_ratio : float
        ``max |u| / u_max``.
    min_clearance : float
        Smallest ``gap - contact`` at the nodes, by the solver [m].
    terminal_miss : float
        The solver's largest target miss at T: positions (kind ``state``) or
        gaps (kind ``gaps``) [m].
    terminal_velocity_miss : float
        Its largest velocity miss [m/s] (nan for a gap target).
    replay_terminal_miss, replay_velocity_miss : float
        The same misses of the replay [m], [m/s] (nan when it stopped).
    replay_discrepancy : float
        ``max |p_replay(T) - p_solver(T)|`` [m]: the transcription's error.
    replay_min_clearance : float
        Smallest ``gap - contact`` on the dense replay [m].
    iterations : int
        IPOPT iterations.
    solve_time : float
        Wall time of the IPOPT call [s].
    build_time : float
        Wall time to build the NLP (CasADi graph, expansion) [s].
    tolerance : float
        Replay miss accepted [m] (velocities: ``tolerance * min(a_i)`` [m/s]).
    substeps : int
        RK4 steps per piece used.
    replay_result : Replay
        The replay itself.
    """

    problem: OptimalControlProblem
    success: bool
    status: str
    message: str
    horizon: float
    t_nodes: np.ndarray
    u: np.ndarray
    x_nodes: np.ndarray
    objective: float
    energy: float
    terminal_cost: float
    max_input_ratio: float
    min_clearance: float
    terminal_miss: float
    terminal_velocity_miss: float
    replay_terminal_miss: float
    replay_velocity_miss: float
    replay_discrepancy: float
    replay_min_clearance: float
    iterations: int
    solve_time: float
    build_time: float
    tolerance: float
    substeps: int
    replay_result: Replay = field(repr=False)

    def to_time_response(self):
        """The plan as a ``control.TimeResponseData`` (states at the nodes, input held).

        Returns
        -------
        control.TimeResponseData
            Outputs and states ``p1..pN v1..vN`` [m, m/s] at ``t_nodes``, input
            ``u`` [T/m] (the last piece's value repeated at T).
        """
        import control

        names = state_names(self.problem.n_robots)
        u = np.append(self.u, self.u[-1])[np.newaxis, :]
        return control.TimeResponseData(
            self.t_nodes, self.x_nodes.T, states=self.x_nodes.T, inputs=u,
            output_labels=names, state_labels=names, input_labels=["u"], issiso=False,
            title=f"optimal plan ({self.problem.objective}, {self.status})",
            sysname="row", success=self.success, message=self.message)

    def raise_on_failure(self) -> OptimalResult:
        """Raise :class:`ComputationError` (this result as ``partial``) unless ``success``.

        Returns
        -------
        OptimalResult
            ``self``, when it succeeded.
        """
        if not self.success:
            raise ComputationError(f"optimal control failed: {self.message}", partial=self)
        return self


def _miss(problem, x):
    """(position or gap miss [m], velocity miss [m/s]) of a state at T against the target."""
    n = problem.n_robots
    tgt = np.asarray(problem.target.values)
    if problem.target.kind == "gaps":
        return float(np.max(np.abs(gaps(x) - tgt))), float("nan")
    return float(np.max(np.abs(x[:n] - tgt[:n]))), float(np.max(np.abs(x[n:] - tgt[n:])))


def _target_guess(problem):
    """A terminal state for the initial guess [m, m/s]."""
    n = problem.n_robots
    x0 = np.asarray(problem.x0)
    if problem.target.kind == "state":
        return np.asarray(problem.target.values)
    p = positions_from_gaps(problem.target.values)
    p += np.mean(x0[:n]) - np.mean(p)
    return np.concatenate([p, np.zeros(n)])


def _initial_guess(problem, piece, T, u_guess):
    """(X0 (2N, M+1) in mm, z0 (M,)): a rollout of ``u_guess``, else a straight line.

    A ``u_guess`` whose rollout touches keeps its input, the states on the line.
    """
    M = problem.pieces
    x0 = np.asarray(problem.x0) / SCALE
    z = np.zeros(M)
    if u_guess is not None:
        z = np.clip(np.asarray(u_guess, float).reshape(-1) / problem.u_max, -1, 1)
        if z.size != M:  # resample a plan of another length onto M pieces
            z = np.interp((np.arange(M) + 0.5) / M, (np.arange(z.size) + 0.5) / z.size, z)
        X = np.array(piece.mapaccum(M)(x0, z[None, :], T / M)).reshape(-1, M)
        X = np.concatenate([x0[:, None], X], axis=1)
        floor = (np.asarray(problem.coefficients.contact_distances) + problem.margin) / SCALE
        n = problem.n_robots
        if np.all(np.isfinite(X)) and np.all(X[: n - 1] - X[1:n] > floor[:, None]):
            return X, z
    xt = _target_guess(problem) / SCALE
    s = np.linspace(0.0, 1.0, M + 1)
    return x0[:, None] + (xt - x0)[:, None] * s[None, :], z


def _nlp(problem, piece):
    """The NLP (dict for nlpsol) and the layout of its variables and constraints."""
    import casadi as ca

    n, M = problem.n_robots, problem.pieces
    n2 = 2 * n
    X = ca.MX.sym("X", n2, M + 1)
    z = ca.MX.sym("z", 1, M)
    T = ca.MX.sym("T") if problem.free_time else problem.horizon
    h = T / M
    defects = piece.map(M)(X[:, :M], z, h) - X[:, 1:]
    gap_nodes = X[: n - 1, 1:] - X[1:n, 1:]
    tgt = np.asarray(problem.target.values) / SCALE
    final = X[:, M] if problem.target.kind == "state" else X[: n - 1, M] - X[1:n, M]
    g = [ca.vec(defects), ca.vec(gap_nodes)]
    cost = 0
    if problem.target.equality:
        g.append(final - tgt)
    else:
        w = np.asarray(problem.target.weights)
        cost = ca.sumsqr(ca.sqrt(w) * (final - tgt))
    if problem.objective == "energy":
        cost = cost + ca.sumsqr(z) * h / problem.guess_horizon()
    elif problem.objective == "time":
        cost = cost + T
    w_vars = [ca.vec(X), ca.vec(z)] + ([T] if problem.free_time else [])
    nlp = {"x": ca.vertcat(*w_vars), "f": cost, "g": ca.vertcat(*g)}
    return nlp, (n2 * (M + 1), M), (defects.numel(), gap_nodes.numel())


def _bounds(problem, sizes, counts):
    """lbx, ubx, lbg, ubg of the NLP (x0 fixed by its bounds)."""
    n, M = problem.n_robots, problem.pieces
    nx, nz = sizes
    extra = 1 if problem.free_time else 0
    lbx = np.full(nx + nz + extra, -np.inf)
    ubx = np.full(nx + nz + extra, np.inf)
    x0 = np.asarray(problem.x0) / SCALE
    lbx[: 2 * n] = ubx[: 2 * n] = x0
    lbx[nx: nx + nz], ubx[nx: nx + nz] = -1.0, 1.0
    if extra:
        lbx[-1], ubx[-1] = problem.time_bounds
    floor = (np.asarray(problem.coefficients.contact_distances) + problem.margin) / SCALE
    n_def, n_gap = counts
    n_term = 0 if not problem.target.equality else len(problem.target.values)
    lbg = np.concatenate([np.zeros(n_def), np.tile(floor, M), np.zeros(n_term)])
    ubg = np.concatenate([np.zeros(n_def), np.full(n_gap, np.inf), np.zeros(n_term)])
    return lbx, ubx, lbg, ubg


def _ipopt_options(max_iterations, tol):
    return {"expand": False, "print_time": False,
            "ipopt": {"print_level": 0, "sb": "yes", "max_iter": int(max_iterations),
                      "tol": float(tol), "constr_viol_tol": float(tol)}}


def solve_optimal(problem: OptimalControlProblem, *, initial_guess=None,
                  max_iterations: int = 500, tol: float = 1e-10,
                  tolerance: float = 1e-6) -> OptimalResult:
    """Solve the problem by multiple shooting (RK4 pieces, mm scaling) with IPOPT; replay it.

    Parameters
    ----------
    problem : OptimalControlProblem
        The problem.
    initial_guess : array_like, shape (K,), optional
        An input [T/m] to start from (resampled onto the M pieces; its rollout
        gives the node states when it keeps the gaps clear, else the states
        start on the straight line from x0 to the target). Default: zero
        input, states on that line.
    max_iterations : int
        IPOPT iteration limit.
    tol : float
        IPOPT ``tol`` and ``constr_viol_tol`` (scaled units: mm, mm/s).
    tolerance : float
        Replay terminal miss accepted for ``success`` [m], > 0; a velocity
        miss is accepted up to ``tolerance * min(a_i)`` [m/s] (the position
        offset ``v / a`` it leaves once the drag has damped it).

    Returns
    -------
    OptimalResult
        Never raises for a failed solve: ``success = False`` with IPOPT's
        status (see the module's convention).

    Raises
    ------
    InputError
        ``max_iterations < 1`` or ``tol``, ``tolerance`` not > 0.
    """
    import casadi as ca

    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or \
            max_iterations < 1:
        raise InputError("max_iterations", max_iterations, "must be an integer >= 1")
    for key, v in (("tol", tol), ("tolerance", tolerance)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise InputError(key, v, "must be > 0")
    started = time.perf_counter()
    substeps = default_substeps(problem)
    piece = _piece_function(problem, substeps)
    nlp, sizes, counts = _nlp(problem, piece)
    solver = ca.nlpsol("ocp", "ipopt", nlp, _ipopt_options(max_iterations, tol))
    lbx, ubx, lbg, ubg = _bounds(problem, sizes, counts)
    X0, z0 = _initial_guess(problem, piece, problem.guess_horizon(), initial_guess)
    w0 = np.concatenate([X0.ravel(order="F"), z0]
                        + ([[problem.guess_horizon()]] if problem.free_time else []))
    built = time.perf_counter()
    sol = solver(x0=w0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    solved = time.perf_counter()
    stats = solver.stats()
    w = np.array(sol["x"]).ravel()
    return _result(problem, w, sizes, stats, substeps, tolerance,
                   solved - built, built - started, float(sol["f"]))


def _result(problem, w, sizes, stats, substeps, tolerance, solve_time, build_time, f):
    """Unpack the solution, replay it and judge it."""
    n, M = problem.n_robots, problem.pieces
    nx, nz = sizes
    X = w[:nx].reshape(M + 1, 2 * n) * SCALE
    u = w[nx: nx + nz] * problem.u_max
    T = float(w[-1]) if problem.free_time else float(problem.horizon)
    nodes = np.linspace(0.0, T, M + 1)
    energy = float(np.sum(u**2) * T / M)
    terminal_cost = 0.0
    if not problem.target.equality:
        regular = energy / problem.u_max**2 / problem.guess_horizon()
        terminal_cost = f - {"energy": regular, "time": T}.get(problem.objective, 0.0)
    objective = {"energy": energy, "time": T}.get(problem.objective, terminal_cost)
    contact = np.asarray(problem.coefficients.contact_distances)
    clearance = float(np.min(gaps(X[1:]) - contact)) if M else float("nan")
    miss, vmiss = _miss(problem, X[-1])
    rep = replay(problem, u, T)
    status = str(stats.get("return_status", "unknown"))
    if rep.completed:
        rmiss, rvmiss = _miss(problem, rep.x[-1])
        disc = float(np.max(np.abs(rep.x[-1, :n] - X[-1, :n])))
        rclear = float(np.min(gaps(rep.x) - contact))
    else:
        rmiss = rvmiss = disc = float("nan")
        rclear = float(np.min(gaps(rep.x) - contact))
    vtol = tolerance * min(problem.coefficients.a)  # a velocity miss leaves p offset v/a
    problems = []
    if status != SUCCESS_STATUS:
        problems.append(f"IPOPT: {status}")
    if not rep.completed:
        problems.append(f"replay stopped: {rep.message}")
    elif problem.target.equality and not (rmiss <= tolerance and not rvmiss > vtol):
        problems.append(f"replay misses the target by {rmiss:.3g} m, {rvmiss:.3g} m/s")
    if not rclear > 0:
        problems.append(f"replay touches (clearance {rclear:.3g} m)")
    success = not problems
    message = "; ".join(problems) if problems else (
        f"{status}: the replay misses the target by {rmiss:.3g} m"
        + ("" if math.isnan(rvmiss) else f", {rvmiss:.3g} m/s"))
    return OptimalResult(
        problem, success, status, message, T, nodes, u, X, float(objective), energy,
        float(terminal_cost),
        float(np.max(np.abs(u)) / problem.u_max), clearance, miss, vmiss, rmiss, rvmiss,
        disc, rclear, int(stats.get("iter_count", -1)), solve_time, build_time, tolerance,
        substeps, rep)


@dataclass(frozen=True, eq=False)
class MinimumTime:
    """The shortest horizon at which a plan was found (bisection).

    Attributes
    ----------
    minimum_time : float or None
        Shortest T [s] whose solve succeeded (None: none in the bracket). When
        ``t_low`` itself succeeds it is ``t_low``, only an upper bound
        (``infeasible_time`` is then None).
    infeasible_time : float or None
        Longest T [s] tried that failed (the bracket's lower end).
    best : OptimalResult or None
        The successful solve at ``minimum_time``.
    history : tuple of (float, bool, str)
        Every ``(T, success, status)`` tried, in order.
    """

    minimum_time: float | None
    infeasible_time: float | None
    best: OptimalResult | None
    history: tuple


def minimum_time(make_problem, t_low: float, t_high: float, *, tol: float = 0.01,
                 **solve_options) -> MinimumTime:
    """Shortest feasible horizon by bisection on fixed-time solves.

    ``make_problem(T)`` builds the problem at horizon T (e.g. a join, whose
    target ``x_r(T)`` moves with T). A horizon counts as feasible when
    :func:`solve_optimal` succeeds (IPOPT converged, replay meets the target);
    each solve starts from the nearest successful plan found so far.

    Parameters
    ----------
    make_problem : callable
        ``T [s] -> OptimalControlProblem``.
    t_low, t_high : float
        Bracket [s], ``0 < t_low < t_high``; ``t_high`` is tried first.
    tol : float
        Bisection stops when the bracket is shorter than this [s].
    **solve_options
        Passed to :func:`solve_optimal`.

    Returns
    -------
    MinimumTime
        ``minimum_time`` is None when ``t_high`` itself fails.
    """
    if not (0 < t_low < t_high):
        raise InputError("t_low, t_high", [t_low, t_high], "must satisfy 0 < t_low < t_high")
    if not tol > 0:
        raise InputError("tol", tol, "must be > 0", "s")
    history = []
    best = None

    def attempt(T):
        guess = None if best is None else best.u
        res = solve_optimal(make_problem(T), initial_guess=guess, **solve_options)
        history.append((float(T), res.success, res.status))
        return res

    res = attempt(t_high)
    if not res.success:
        return MinimumTime(None, t_high, None, tuple(history))
    best, lo, hi = res, t_low, t_high
    res = attempt(t_low)
    if res.success:
        return MinimumTime(t_low, None, res, tuple(history))
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        res = attempt(mid)
        if res.success:
            best, hi = res, mid
        else:
            lo = mid
    return MinimumTime(hi, lo, best, tuple(history))
