"""The ``nmpc`` kind: receding-horizon control on the nonlinear model (6).

At every sample ``t_k`` the controller solves, from the state it is given
(the measured state, or an estimate), the optimal control problem over the
horizon ``H`` (``[controller] nmpc_horizon``) on the nominal model, and
applies the first input::

    min  sum_{j=1}^{M} e_j' W_j e_j  +  sum_{j=0}^{M-1} r (u_j - u_ff,j)^2
    s.t. X_0 = x_k,   X_{j+1} = F(X_j, u_j)        (ETDRK4 on (6), input held)
         |u_j| <= u_max,   p_i - p_{i+1} >= contact_i + margin   (j = 1..M)

with ``e_j = X_j - x_r(t_k + j h)`` and ``M = H / h`` input pieces of length
``h`` (``nmpc_step``, a whole number ``m`` of control periods). The pieces
are the direct multiple shooting of :mod:`lti_microbots.planning.optimal`
(states in mm and mm/s, ``z = u / u_max``, every node gap constrained);
each piece is integrated by the engine's own ETDRK4 scheme
(:class:`~lti_microbots.model.stepping.ETDStepper`, called on CasADi
symbols), so the prediction model is the simulated plant's integrator, with
``nmpc_substeps`` steps per piece (one per control period by default: 5e-9 m
from the plant's four per period over 10 ms on sim1).

Weights. The stage weight is the ``tvlqr`` one, ``W_j = m Q`` with ``Q =
diag(1/position_scale^2, 1/velocity_scale^2)``, ``r = m / input_scale^2``
(:func:`~lti_microbots.controllers.schedule.lqr_weights`); the terminal
weight is the cost-to-go ``P(t_k + H)`` of the finite-horizon LQR of
``tvlqr`` along the reference (its Riccati recursion on the exact
discretization of (8)). Near the reference, with ``h = Ts`` and no
constraint active, the first input is then ``tvlqr``'s (the principle of
optimality of the linearized problem): the plan's gain schedule ``K`` is
``tvlqr``'s and is the NMPC law's linearization about the reference, the
one the sampled-loop exponent of ``simulate`` is computed from
(tests/test_nmpc.py checks the two agree). The feedforward ``u_ff`` is
``tvlqr``'s held input that carries x_r(t_k) to x_r(t_{k+1}). The horizon
shrinks at the end of the run: nodes past the last sample carry no weight,
the last node within it carries ``P`` there (the DARE weight at the end),
plus ``nmpc_final_weight`` times the position weight when that node is the
run's last sample (default 0). That term acts on the final sample only,
the one the convergence rule reads: on sim2 from Table I's x0 (Ts = 10 ms)
the run ends 2.66 mm off without it and 0.48 mm off with 100, while its
tracking over [3, 5] s stays about 3.3 mm RMS either way (the cost-to-go
spends the effort on the input-free combination of (6) that only the
interaction moves, and leaves the positions in a direction the quadratic
cost barely charges): it changes the verdict, not the tracking, hence off
by default (docs/contract.md section 4.4, the measured figures).

Warm start and failures. Each solve starts from the last successful
solution shifted to the current sample (its states interpolated at the new
nodes, the part past its horizon rolled out with ``u_ff``); the first from
the rollout of ``u_ff``. A solve that fails (the solver does not report
success within ``nmpc_max_iter`` iterations or, IPOPT, within
:data:`MAX_SOLVE_TIME`, or returns a non-finite input)
falls back to that shifted solution's input for the sample and is counted:
the run's summary carries ``nmpc_failures`` and the solvers' statuses.

Timing. The wall time of every command (warm start, solve, fallback) is
recorded (``time.perf_counter``); the summary carries ``solve_time``
``{median, p95, max}`` [s] and ``real_time_factor`` = total solve time /
simulated time (the number of commands times Ts): below 1 the controller
keeps up with the loop on average. On a loaded machine the wall time
includes the waits for a core, so the process CPU time of each command is
recorded as well (``solve_cpu_time``, same statistics).

Solvers (``nmpc_solver``): ``ipopt`` (default; warm-started primal-dual:
``warm_start_init_point`` with the shifted multipliers, the barrier
parameter from ``mu_init`` = 1e-3 by IPOPT's adaptive strategy: 3 iterations
a solve on sim1 instead of the monotone strategy's 5, same solutions) or ``fatrop``
(CasADi's structure-exploiting interior point, its Riccati factorization of
the stage-wise problem). Both on the expanded SX graph, exact Hessian. An
IPOPT solve is bounded in wall time (``max_wall_time`` =
:data:`MAX_SOLVE_TIME`); one that reaches the bound stops
(``Maximum_WallTime_Exceeded``) and fails as above. fatrop has no time
bound (no option bounds its time, and ``max_iter`` does not stop it): from
sim1's x_r(0) + (3, 9, 0, 0) mm at Ts = 10 ms its first solve did not
return (measured, 60 s), so a fatrop run may not end.
Full-state feedback, or an EKF's estimate (``--observer ekf``, two robots).
N robots: the same problem with every neighbour gap constrained, along the
``[maneuver]`` (terminal weight: tvlqr's recursion with the terminal weight
``Q``, as tvlqr for N > 2).
"""

from __future__ import annotations

import math
import time
import weakref
from collections import Counter
from dataclasses import dataclass, replace

import numpy as np

from ..base.errors import InputError
from .plan import DOCS, LoopPlan, frozen_array

__all__ = ["DEFAULT_PIECE", "NMPCLaw", "NMPCProblem", "NMPCController", "plan_nmpc",
           "nmpc_runner", "nmpc_law"]

#: The default piece length [s]: the multiple of Ts nearest to it (at least Ts).
DEFAULT_PIECE = 0.01
#: Largest number of input pieces of one problem (work limit).
MAX_PIECES = 400
#: State scale [m per mm] of the decision variables (as planning.optimal).
SCALE = 1e-3
#: Wall-time bound of one IPOPT solve [s] (``max_wall_time``). Fixed, not a multiple
#: of Ts: a solve that reaches it is a stuck solve, not a slow one, whatever the
#: period (IPOPT's solves on sim1 and sim2 at Ts = 10 ms: median 4-6 ms, the slowest
#: 9-76 ms; docs/contract.md section 4.4), so a loaded machine does not turn slow
#: solves into failures; it bounds a run at this much per sample.
MAX_SOLVE_TIME = 1.0


@dataclass(frozen=True, eq=False)
class NMPCLaw:
    """What the ``nmpc`` controller needs beyond the gain schedule (``LoopPlan.law``).

    Attributes
    ----------
    horizon : float
        Prediction horizon H = pieces x step [s].
    step : int
        Control periods per input piece (m).
    pieces : int
        Input pieces M of one problem.
    substeps : int
        ETDRK4 steps per piece of the prediction.
    margin : float
        Clearance above each contact distance [m].
    max_iter : int
        Iteration limit of a solve.
    solver : str
        ``"fatrop"`` or ``"ipopt"``.
    Q : ndarray (2N, 2N)
        Stage weight per control period [1/SI^2].
    r : float
        Input weight per control period [(T/m)^-2].
    P : ndarray (T, 2N, 2N)
        The LQR cost-to-go at each sample [1/SI^2] (terminal weights).
    final_weight : float
        Multiple of the position weight added at the run's last sample.
    coefficients : object
        The nominal model (the reference's coefficients).
    contact : tuple of float
        Contact distance of each neighbour pair [m].
    u_max : float
        Input bound [T/m].
    sample_time : float
        Ts [s].
    """

    horizon: float
    step: int
    pieces: int
    substeps: int
    margin: float
    max_iter: int
    solver: str
    Q: np.ndarray
    r: float
    P: np.ndarray
    final_weight: float
    coefficients: object
    contact: tuple
    u_max: float
    sample_time: float

    def __post_init__(self):
        for name in ("Q", "P"):
            object.__setattr__(self, name, frozen_array(getattr(self, name)))

    @property
    def n_states(self) -> int:
        """2N."""
        return self.Q.shape[0]

    def describe(self) -> dict:
        """The settings as JSON-safe fields (``nmpc`` of the summary)."""
        return {"solver": self.solver, "horizon": self.horizon,
                "step": self.step * self.sample_time, "pieces": self.pieces,
                "substeps": self.substeps, "margin": self.margin, "max_iter": self.max_iter,
                "final_weight": self.final_weight}


def _piece_samples(ctl, ts: float) -> int:
    """Control periods per input piece, from ``nmpc_step`` (default: nearest DEFAULT_PIECE)."""
    step = ctl.option("nmpc_step")
    if step is None:
        return max(1, round(DEFAULT_PIECE / ts))
    m = step / ts
    if not (round(m) >= 1 and abs(m - round(m)) <= 1e-9 * max(1.0, m)):
        raise InputError("controller.nmpc_step", step, f"must be a whole number of control "
                         f"periods Ts = {ts:.6g} s", "s")
    return int(round(m))


def nmpc_law(scenario, plan: LoopPlan) -> NMPCLaw:
    """The NMPC settings of ``scenario``'s ``[controller]`` on the grid of ``plan``.

    Parameters
    ----------
    scenario : Scenario
        Its ``[controller]`` (u_max, weights scales, ``nmpc_*`` keys).
    plan : LoopPlan
        The tvlqr plan along the reference (its discretization ``plan.model``).

    Returns
    -------
    NMPCLaw
        Horizon, pieces, weights and the LQR cost-to-go on the grid.

    Raises
    ------
    InputError
        ``nmpc_step`` not a whole number of periods, a horizon shorter than
        one piece or of more than :data:`MAX_PIECES` pieces, integral action.
    """
    from ..ltv.lqr import finite_horizon_lqr
    from ..model.row import RowCoefficients
    from .schedule import lqr_weights

    ctl = scenario.controller
    ts = plan.sample_time
    if ctl.integral:
        raise InputError("controller.integral", True, "the nmpc controller has no integral "
                         "action (its prediction model is the nonlinear plant)")
    m = _piece_samples(ctl, ts)
    horizon = ctl.option("nmpc_horizon")
    pieces = horizon / (m * ts)
    if round(pieces) < 1 or abs(pieces - round(pieces)) > 1e-6 * pieces:
        raise InputError("controller.nmpc_horizon", horizon, f"must be a whole number (>= 1) "
                         f"of input pieces of {m * ts:.6g} s (nmpc_step)", "s")
    pieces = int(round(pieces))
    if pieces > MAX_PIECES:
        raise InputError("controller.nmpc_horizon", horizon, f"has {pieces} pieces of "
                         f"{m * ts:.6g} s: at most {MAX_PIECES} (a longer nmpc_step)", "s")
    substeps = ctl.option("nmpc_substeps") or m
    n = plan.n_robots
    Q, R = lqr_weights(position_scale=ctl.position_scale, velocity_scale=ctl.velocity_scale,
                       input_scale=ctl.input_weight_scale, n_robots=n)
    model = plan.model
    sched = finite_horizon_lqr(model.Phi, model.Gamma, Q, R,
                               terminal="dare" if n == 2 else "Q", t=model.t)
    c = plan.reference.coefficients
    row = RowCoefficients.of(c)
    return NMPCLaw(float(m * ts * pieces), m, pieces, int(substeps),
                   float(ctl.option("nmpc_margin")), int(ctl.option("nmpc_max_iter")),
                   ctl.option("nmpc_solver"), Q, float(R[0, 0]), sched.P,
                   float(ctl.option("nmpc_final_weight")), c,
                   tuple(float(v) for v in row.contact_distances), float(ctl.u_max), ts)


@DOCS
def plan_nmpc(request) -> LoopPlan:
    """The ``nmpc`` kind's plan: the tvlqr plan (feedforward, gains, discretization) and the law.

    Parameters
    ----------
    %(request)s
        Its ``[controller]`` ``nmpc_*`` keys set the law (:func:`nmpc_law`).

    Returns
    -------
    LoopPlan
        ``kind = "nmpc"``; ``law`` an :class:`NMPCLaw`; ``K`` the tvlqr gains
        (the law's linearization about the reference).

    Raises
    ------
    InputError
        Bad ``nmpc_*`` settings (:func:`nmpc_law`).
    """
    from .schedule import reference_model
    from .tvlqr import _schedule_plan

    plan = _schedule_plan(request, reference_model(request.reference, request.t), "nmpc")
    return replace(plan, law=nmpc_law(request.scenario, plan))


class NMPCProblem:
    """The parametric NLP of one NMPC step, built once per law (CasADi).

    Decision variables, stage-wise (the order fatrop's structure detection
    needs): ``w = [X_0, z_0, X_1, z_1, ..., X_{M-1}, z_{M-1}, X_M]``, states
    in mm and mm/s, ``z = u / u_max`` in [-1, 1]. Constraints, stage by
    stage: the defect ``X_{j+1} - F(X_j, z_j)``, then ``X_0 - x_k`` (stage
    0) or the neighbour gaps of ``X_j``; the gaps of ``X_M`` last.
    Parameters: ``x_k``, the reference at the nodes 1..M, the node weights
    ``W_1..W_M``, the feedforward ``z_ff`` of each piece and its activity
    (1 within the run; 0 past its last sample, where the defect holds the
    state, ``X_{j+1} = X_j``, and the node's gap row is a constant above its
    bound: the horizon shrinks at the end of a run within one NLP). The
    bounds never change between calls: fatrop's interface sets the problem
    up again, with its default options, when the pattern of infinite bounds
    changes (measured: ``max_iter`` ignored from then on).

    Parameters
    ----------
    law : NMPCLaw
        The settings.
    """

    def __init__(self, law: NMPCLaw):
        import casadi as ca

        from ..model.stepping import ETDStepper

        self.law = law
        n2, M = law.n_states, law.pieces
        n = n2 // 2
        self.n2, self.M, self.n_gaps = n2, M, n - 1
        h = law.step * law.sample_time
        stepper = ETDStepper(law.coefficients, h / law.substeps)
        advance = stepper.advance_function(law.substeps, scalar=True)
        X, z = ca.SX.sym("X", n2), ca.SX.sym("z")
        c = stepper.forcing(z * law.u_max, 0.0, None, True)  # the controller assumes vf = 0
        nxt = advance([X[i] * SCALE for i in range(n2)], c)
        self.F = ca.Function("piece", [X, z], [ca.vertcat(*nxt) / SCALE])
        Xs = [ca.SX.sym(f"X{j}", n2) for j in range(M + 1)]
        zs = [ca.SX.sym(f"z{j}") for j in range(M)]
        x0 = ca.SX.sym("x0", n2)
        Xr = ca.SX.sym("Xr", n2, M)
        W = ca.SX.sym("W", n2 * n2, M)
        zr = ca.SX.sym("zr", M)
        act = ca.SX.sym("active", M)  # 1: the piece lies within the run; 0: the state holds
        rz = law.r * law.step * law.u_max**2
        floor = [(cd + law.margin) / SCALE for cd in law.contact]
        w, g, lbg, ubg, equality, cost = [], [], [], [], [], 0
        for j in range(M):
            w += [Xs[j], zs[j]]
            g.append(Xs[j + 1] - act[j] * self.F(Xs[j], zs[j]) - (1 - act[j]) * Xs[j])
            lbg += [0.0] * n2
            ubg += [0.0] * n2
            equality += [True] * n2
            if j == 0:
                g.append(Xs[0] - x0)
                lbg += [0.0] * n2
                ubg += [0.0] * n2
                equality += [True] * n2
            else:  # a node past the run's end: a constant, satisfied row (see the docstring)
                g.append(act[j - 1] * (Xs[j][: n - 1] - Xs[j][1:n])
                         + (1 - act[j - 1]) * ca.DM(floor) * 2)
                lbg += floor
                ubg += [math.inf] * (n - 1)
                equality += [False] * (n - 1)
            e = Xs[j + 1] - Xr[:, j]
            cost += ca.bilin(ca.reshape(W[:, j], n2, n2), e, e) + rz * (zs[j] - zr[j]) ** 2
        w.append(Xs[M])
        g.append(act[M - 1] * (Xs[M][: n - 1] - Xs[M][1:n]) + (1 - act[M - 1]) * ca.DM(floor) * 2)
        lbg += floor
        ubg += [math.inf] * (n - 1)
        equality += [False] * (n - 1)
        nlp = {"x": ca.vertcat(*w), "f": cost, "g": ca.vertcat(*g),
               "p": ca.vertcat(x0, ca.vec(Xr), ca.vec(W), zr, act)}
        self.nw = M * (n2 + 1) + n2
        self.lbx = np.full(self.nw, -np.inf)
        self.ubx = np.full(self.nw, np.inf)
        self.z_index = np.arange(M) * (n2 + 1) + n2
        self.lbx[self.z_index], self.ubx[self.z_index] = -1.0, 1.0
        self.lbg, self.ubg = np.array(lbg), np.array(ubg)
        if law.solver == "fatrop":
            opts = {"expand": True, "print_time": False, "structure_detection": "auto",
                    "equality": equality,
                    "fatrop": {"print_level": 0, "max_iter": law.max_iter, "mu_init": 1e-3}}
        else:
            opts = {"expand": True, "print_time": False,
                    "ipopt": {"print_level": 0, "sb": "yes", "max_iter": law.max_iter,
                              "warm_start_init_point": "yes", "mu_init": 1e-3,
                              "mu_strategy": "adaptive",
                              "warm_start_bound_push": 1e-6,
                              "warm_start_mult_bound_push": 1e-6,
                              "max_wall_time": MAX_SOLVE_TIME}}
        self.solver = ca.nlpsol("nmpc", law.solver, nlp, opts)
        self.rollout = self.F.mapaccum(M)

    def unpack(self, w) -> tuple:
        """``(X (M+1, 2N) [mm, mm/s], z (M,))`` of a variable vector."""
        n2, M = self.n2, self.M
        body = np.asarray(w[: M * (n2 + 1)]).reshape(M, n2 + 1)
        return np.vstack([body[:, :n2], np.asarray(w[-n2:])[None]]), body[:, n2].copy()

    def pack(self, X, z) -> np.ndarray:
        """The variable vector of states ``X`` (M+1, 2N) and inputs ``z`` (M,)."""
        body = np.hstack([X[:-1], np.asarray(z)[:, None]])
        return np.concatenate([body.ravel(), X[-1]])

    def roll(self, X0, z) -> np.ndarray:
        """States (M+1, 2N) [mm, mm/s] of the prediction from ``X0`` under ``z`` (M,)."""
        out = np.array(self.rollout(X0, np.asarray(z, float)[None, :]))
        return np.vstack([np.asarray(X0, float)[None], out.T])


_PROBLEMS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _problem(law: NMPCLaw) -> NMPCProblem:
    """The NLP of ``law``, built once per law object (a study runs a plan many times)."""
    prob = _PROBLEMS.get(law)
    if prob is None:
        prob = _PROBLEMS[law] = NMPCProblem(law)
    return prob


class _Run:
    """One run's memory: its last successful plan, timings, iterations, failures."""

    def __init__(self):
        self.plan = None  # (X (M+1, 2N), z (M,), lam_x, lam_g, sample index k)
        self.times, self.cpu_times, self.iterations = [], [], []
        self.failures = 0
        self.statuses = Counter()
        self.failed_at = []


class NMPCController:
    """The receding-horizon controller of an ``nmpc`` plan (kernel protocol, batched).

    Parameters
    ----------
    plan : LoopPlan
        An ``nmpc`` plan (``plan.law`` an :class:`NMPCLaw`).

    Attributes
    ----------
    problem : NMPCProblem
        The NLP.
    runs : list
        Per run: the last plan, ``times`` [s], ``iterations``, ``failures``,
        ``statuses`` and ``failed_at`` (sample indices) of the last loop.
    """

    def __init__(self, plan: LoopPlan):
        if not isinstance(plan.law, NMPCLaw):
            raise InputError("plan.law", type(plan.law).__name__, "must be an NMPCLaw (an nmpc "
                             "plan: controllers.nmpc.plan_nmpc)")
        self.law = law = plan.law
        self.problem = _problem(law)
        self.x_ref = np.asarray(plan.x_ref, float) / SCALE
        self.z_ff = np.asarray(plan.feedforward, float) / law.u_max
        self.T = plan.t.size
        m, M = law.step, law.pieces
        self._nodes = m * np.arange(1, M + 1)  # node j = 1..M at sample k + j m
        self._piece = m * np.arange(M)[:, None] + np.arange(m)[None, :]
        self._Wq = law.Q * (m * SCALE**2)  # in mm units
        self._P = law.P * SCALE**2
        n = law.n_states // 2
        self._final = np.zeros((2 * n, 2 * n))
        self._final[:n, :n] = law.final_weight * law.Q[:n, :n] * SCALE**2
        self.runs = [_Run()]

    def start(self, runs: int) -> None:
        """Forget every plan and record for ``runs`` runs."""
        self.runs = [_Run() for _ in range(runs)]

    def command(self, k: int, x):
        """u_cmd [T/m] at sample ``k`` from the state lanes (floats, or arrays of runs)."""
        if isinstance(x[0], float):
            return self._command(0, k, np.array(x, float))
        xs = np.stack([np.asarray(v, float) for v in x], -1)
        return np.array([self._command(r, k, xs[r]) for r in range(xs.shape[0])])

    # -- one run -------------------------------------------------------------
    def _parameters(self, k: int, X0) -> tuple:
        """The NLP parameters at sample ``k`` and the feedforward of each piece."""
        T, M, n2 = self.T, self.law.pieces, self.problem.n2
        idx = k + self._nodes
        valid = int(np.count_nonzero(idx <= T - 1))
        idx = np.minimum(idx, T - 1)
        W = np.zeros((M, n2, n2))
        if valid:
            W[: valid - 1] = self._Wq
            W[valid - 1] = self._P[idx[valid - 1]]
            if idx[valid - 1] == T - 1:  # the run's last sample: its own position weight
                W[valid - 1] = W[valid - 1] + self._final
        zr = self.z_ff[np.minimum(k + self._piece, T - 1)].mean(axis=1)
        active = np.zeros(M)
        active[:valid] = 1.0
        p = np.concatenate([X0, self.x_ref[idx].ravel(), W.reshape(M, -1).ravel(), zr, active])
        return p, zr, valid

    def _guess(self, run: _Run, k: int, X0, zr, valid: int) -> tuple:
        """The last successful plan shifted to sample ``k`` (or the feedforward's rollout);
        the states past the run's end held at the last node within it."""
        prob, M, m = self.problem, self.law.pieces, self.law.step
        if run.plan is None:
            z = np.clip(zr, -1.0, 1.0)
            X = prob.roll(X0, z)
            X[valid + 1:] = X[valid]
            if not np.all(np.isfinite(X)):  # the rollout touched: the state held
                X = np.tile(X0, (M + 1, 1))
            return X, z, None, None
        Xp, zp, lam_x, lam_g, kp = run.plan
        d = k - kp  # samples since that plan
        old = np.arange(M) * m + d  # sample offset (from kp) of each new piece's start
        src = old // m
        z = np.where(src < M, zp[np.minimum(src, M - 1)], np.clip(zr, -1.0, 1.0))
        s = d / m + np.arange(M + 1)  # fractional old node index of each new node
        X = np.empty_like(Xp)
        inside = s <= M
        X[inside] = np.stack([np.interp(s[inside], np.arange(M + 1), Xp[:, i])
                              for i in range(Xp.shape[1])], -1)
        X[0] = X0
        for j in np.flatnonzero(~inside):  # past the old horizon: roll the model out
            X[j] = np.array(prob.F(X[j - 1], z[j - 1])).ravel() if j <= valid else X[j - 1]
        X[valid + 1:] = X[valid]
        if lam_x is not None and d % m == 0:  # whole pieces: shift the multipliers too
            shift = d // m
            lam_x, lam_g = _shift(lam_x, prob.n2 + 1, shift), _shift(lam_g, None, shift,
                                                                      prob)
        return X, z, lam_x, lam_g

    def _command(self, r: int, k: int, x) -> float:
        started, cpu = time.perf_counter(), time.process_time()
        run, prob, law = self.runs[r], self.problem, self.law
        X0 = x / SCALE
        finite = bool(np.all(np.isfinite(X0)))
        if not finite:  # nothing to solve from: the last plan's input (or the feedforward)
            X0 = run.plan[0][0] if run.plan is not None else self.x_ref[min(k, self.T - 1)]
        p, zr, valid = self._parameters(k, X0)
        X, z, lam_x, lam_g = self._guess(run, k, X0, zr, valid)
        fallback = float(z[0])
        status, iters, ok = "non-finite state", 0, False
        if finite:
            solve_in = {"x0": prob.pack(X, z), "p": p, "lbx": prob.lbx, "ubx": prob.ubx,
                    "lbg": prob.lbg, "ubg": prob.ubg}
            if law.solver == "ipopt" and lam_x is not None:
                solve_in.update(lam_x0=lam_x, lam_g0=lam_g)
            sol = prob.solver(**solve_in)
            stats = prob.solver.stats()
            status = str(stats.get("return_status", "unknown"))
            if status.lstrip("-").isdigit():  # fatrop returns a code
                status = f"{law.solver} return code {status}"
            iters = int(stats.get("iter_count", -1))
            w = np.array(sol["x"]).ravel()
            Xs, zs = prob.unpack(w)
            ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(w))) and \
                abs(zs[0]) <= 1.0 + 1e-6
        if ok:
            run.plan = (Xs, np.clip(zs, -1.0, 1.0), np.array(sol["lam_x"]).ravel(),
                        np.array(sol["lam_g"]).ravel(), k)
            u = float(np.clip(zs[0], -1.0, 1.0)) * law.u_max
        else:
            run.failures += 1
            run.statuses[status] += 1
            run.failed_at.append(k)
            if run.plan is None:  # the rollout of the feedforward is the plan to shift
                run.plan = (X, z, None, None, k)
            u = fallback * law.u_max
        run.iterations.append(iters)
        run.times.append(time.perf_counter() - started)
        run.cpu_times.append(time.process_time() - cpu)
        return u

    def report(self, run: int) -> dict:
        """The summary fields of run ``run``: solve times, real-time factor, failures.

        Returns
        -------
        dict
            ``solve_time`` ``{median, p95, max}`` [s] (wall time of each
            command), ``real_time_factor`` (total solve time / (commands x
            Ts)), ``solve_cpu_time`` (process CPU time, same statistics),
            ``nmpc_failures``, ``nmpc_solves``, ``nmpc_failure_statuses``
            (``[status, count]`` pairs of the failed solves),
            ``nmpc_iterations`` ``{median, max}``, ``nmpc`` (the settings).
        """
        rec = self.runs[run]
        t = np.asarray(rec.times, float)
        rtf = float(t.sum() / (t.size * self.law.sample_time)) if t.size else None
        it = np.asarray(rec.iterations, int)
        return {"solve_time": _spread(t), "real_time_factor": rtf,
                "solve_cpu_time": _spread(np.asarray(rec.cpu_times, float)),
                "nmpc_failures": int(rec.failures), "nmpc_solves": int(t.size),
                "nmpc_failure_statuses": [[k, int(v)] for k, v in sorted(rec.statuses.items())],
                "nmpc_iterations": {"median": float(np.median(it)) if it.size else None,
                                    "max": int(it.max()) if it.size else None},
                "nmpc": self.law.describe()}


def _spread(t) -> dict:
    """``{median, p95, max}`` of times [s] (None without any)."""
    if t.size == 0:
        return {"median": None, "p95": None, "max": None}
    return {"median": float(np.median(t)), "p95": float(np.percentile(t, 95)),
            "max": float(t.max())}


def _shift(lam, block, shift, prob=None):
    """Multipliers of a plan moved ``shift`` pieces earlier (the last piece's repeated)."""
    if shift == 0:
        return lam
    if prob is None:  # lam_x: stage blocks of (2N + 1), then X_M
        n2 = block - 1
        body = lam[:-n2].reshape(-1, block)
        body = np.vstack([body[shift:], np.repeat(body[-1:], shift, axis=0)])
        return np.concatenate([body.ravel(), lam[-n2:]])
    # lam_g: stage 0 [defect_0, X_0 - x_k], stage j [defect_j, gaps_j], then gaps_M
    n2, g = prob.n2, prob.n_gaps
    defect0, init = lam[:n2], lam[n2: 2 * n2]
    stages = lam[2 * n2: len(lam) - g].reshape(-1, n2 + g)  # stages 1 .. M-1
    stages = np.vstack([np.concatenate([defect0, np.zeros(g)])[None], stages])  # 0 .. M-1
    stages = np.vstack([stages[shift:], np.repeat(stages[-1:], shift, axis=0)])
    return np.concatenate([stages[0, :n2], init, stages[1:].ravel(), lam[len(lam) - g:]])


def nmpc_runner(plan: LoopPlan, substeps: int = 4):
    """The kernel's objects of an ``nmpc`` plan (the kind's ``runner``).

    Parameters
    ----------
    plan : LoopPlan
        The nmpc plan.
    substeps : int, optional
        ETDRK4 steps per period of a filter (unused: full-state feedback).

    Returns
    -------
    controller : NMPCController
        The receding-horizon controller.
    estimator : None
        Full-state feedback (an EKF can be supplied by ``simulate``'s caller).
    """
    return NMPCController(plan), None
