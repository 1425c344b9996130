"""The same optimal control problem by python-control's ``control.optimal.solve_ocp``.

An independent route to :func:`lti_microbots.planning.optimal.solve_optimal`,
for cross-checks and the benchmark: the row sampled with the input held on
each piece is a discrete-time ``control.NonlinearIOSystem`` (``dt = h``) whose
update is the exact flow of one piece (``scipy.integrate.solve_ivp``, DOP853,
rtol 1e-10; state in mm and mm/s as in the CasADi route), so solve_ocp's
inputs are exactly piecewise constant. solve_ocp runs single shooting
(SciPy's SLSQP with finite-difference gradients) with the input bound, the gap
floors at every node and the terminal equality as constraints, cost ``h sum
u_k^2``. Only the energy objective with an equality target is supported.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..base.errors import InputError
from ..model.row import dynamics
from .optimal import SCALE
from .optimal_problem import OptimalControlProblem

__all__ = ["PythonControlResult", "piece_system", "solve_with_python_control"]


def piece_system(problem: OptimalControlProblem):
    """The row over one input piece as a discrete python-control system (state in mm, mm/s).

    Parameters
    ----------
    problem : OptimalControlProblem
        Coefficients, vf, horizon and pieces (``h = T / M``).

    Returns
    -------
    control.NonlinearIOSystem
        ``dt = h`` [s]; input ``u`` [T/m]; states and outputs the row's state
        [mm, mm/s]; the update integrates the model over one piece.
    """
    import control
    from scipy.integrate import solve_ivp

    c = problem.coefficients
    h = problem.horizon / problem.pieces

    def update(t, x, u, params):
        uk = float(np.asarray(u).reshape(-1)[0])
        sol = solve_ivp(lambda s, y: dynamics(s, y, uk, c, vf=problem.vf), (0.0, h),
                        np.asarray(x, float) * SCALE, method="DOP853", rtol=1e-10, atol=1e-15)
        return sol.y[:, -1] / SCALE

    n2 = 2 * problem.n_robots
    return control.NonlinearIOSystem(update, None, inputs=["u"], states=n2, outputs=n2, dt=h,
                                     name="row_piece")


@dataclass(frozen=True, eq=False)
class PythonControlResult:
    """What ``solve_ocp`` returned, in SI.

    Attributes
    ----------
    success : bool
        solve_ocp's success flag.
    message : str
        Its message.
    u : numpy.ndarray, shape (M,)
        Input pieces [T/m].
    x_nodes : numpy.ndarray, shape (M+1, 2N)
        States at the nodes [m, m/s].
    energy : float
        ``h sum u_k^2`` [T^2/m^2 s].
    solve_time : float
        Wall time of the solve_ocp call [s].
    """

    success: bool
    message: str
    u: np.ndarray
    x_nodes: np.ndarray
    energy: float
    solve_time: float


def solve_with_python_control(problem: OptimalControlProblem, *, initial_guess=None,
                              maxiter: int = 200) -> PythonControlResult:
    """Solve a minimum-energy problem with ``control.optimal.solve_ocp`` (single shooting).

    Parameters
    ----------
    problem : OptimalControlProblem
        Objective ``"energy"``, equality target, fixed horizon.
    initial_guess : array_like, shape (M,), optional
        Input pieces [T/m] to start from (default zero).
    maxiter : int
        SLSQP iteration limit.

    Returns
    -------
    PythonControlResult
        The solution (M pieces: solve_ocp's last, unused input is dropped).

    Raises
    ------
    InputError
        For another objective, a weighted target or a free final time.
    """
    import control
    import control.optimal as obc
    from scipy.optimize import LinearConstraint

    if problem.objective != "energy" or not problem.target.equality:
        raise InputError("objective", problem.objective,
                         "the python-control route solves 'energy' with an equality target only")
    n, M = problem.n_robots, problem.pieces
    h = problem.horizon / M
    sys = piece_system(problem)
    tgt = np.asarray(problem.target.values) / SCALE
    floor = (np.asarray(problem.coefficients.contact_distances) + problem.margin) / SCALE
    diff = np.zeros((n - 1, 2 * n + 1))
    for i in range(n - 1):
        diff[i, i], diff[i, i + 1] = 1.0, -1.0
    if problem.target.kind == "state":
        term = np.hstack([np.eye(2 * n), np.zeros((2 * n, 1))])
    else:
        term = diff
    constraints = [obc.input_range_constraint(sys, -problem.u_max, problem.u_max),
                   (LinearConstraint, diff, floor, np.full(n - 1, np.inf))]
    guess = np.zeros(M + 1) if initial_guess is None else \
        np.append(np.asarray(initial_guess, float), 0.0)
    started = time.perf_counter()
    res = control.optimal.solve_ocp(
        sys, np.arange(M + 1) * h, np.asarray(problem.x0) / SCALE,
        lambda x, u: h * float(np.asarray(u).reshape(-1)[0]) ** 2,
        trajectory_constraints=constraints,
        terminal_constraints=[(LinearConstraint, term, tgt, tgt)],
        initial_guess=guess.reshape(1, -1), print_summary=False,
        minimize_method="SLSQP", minimize_options={"maxiter": int(maxiter), "ftol": 1e-12})
    elapsed = time.perf_counter() - started
    u = np.asarray(res.inputs, float).reshape(-1)[:M]
    x = np.asarray(res.states, float).T * SCALE
    return PythonControlResult(bool(res.success), str(res.message), u, x,
                               float(h * np.sum(u**2)), elapsed)
