"""A necessary condition for position and gap targets: combinations the attraction only lowers.

With the input held off, each robot of (6) is a damped point mass, and the
position it reaches at ``T`` is linear in the input and in the attraction
``F_i`` (``h_i(tau) = (1 - exp(-a_i tau)) / a_i``, ``vf`` constant)::

    p_i(T) = p_i(0) + vf T + (v_i(0) - vf) h_i(T)
             + int_0^T h_i(T - s) (alpha_i u(s) + F_i(s)) ds.

The row keeps its order (every gap stays above contact + margin), so robot
``i`` ahead of robot ``j`` is pulled back by ``e_ij / d_ij^4`` and ``j``
forward by ``e_ji / d_ij^4``. For weights ``mu`` (``sum mu = 0``, so that
``mu . p`` depends on the gaps only), the attraction adds to ``mu . p(T)``::

    sum_{i ahead of j} int_0^T (mu_j e_ji h_j(T - s) - mu_i e_ij h_i(T - s)) / d_ij(s)^4 ds,

which is ``<= 0`` whatever the gaps do when every pair satisfies
``mu_i e_ij h_i(tau) >= mu_j e_ji h_j(tau)`` on ``(0, T]``. ``h_i / h_j``
is monotone in ``tau`` (from 1 at ``tau -> 0`` to ``h_i(T) / h_j(T)``; the
log-derivative ``a / (exp(a tau) - 1)`` decreases in ``a``), so the pair
condition, linear in that ratio, holds on the whole interval when it holds at
both ends. For such ``mu`` and every input ``|u| <= u_max``::

    mu . p(T) <= mu . drift(T) + u_max int_0^T |phi(tau)| d tau,
    phi(tau) = sum_i mu_i alpha_i h_i(tau),

and a target with ``mu . (p_T - drift(T))`` above the right-hand side is
unreachable: a proof, with no optimization. (Two robots, ``mu = (1, -1)``:
the gap cannot grow by more than the input alone can open it.) A linear
program (scipy's HiGHS) looks for the ``mu`` that asks most of the input;
its answer is then checked on its own: the pair conditions exactly at both
ends, and the integral bounded from above on :data:`VERIFY_CELLS` cells (in
closed form where the sign of ``phi`` is provably constant, by its slope
bound on the cells around its roots). A ``mu`` that fails the check proves
nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.row import positions_from_gaps
from .optimal_problem import OptimalControlProblem

__all__ = ["AttractionBoundCheck", "attraction_bound_check", "VERIFY_CELLS"]

#: Cells of the verified upper bound of ``int |phi|`` (midpoint rule + Lipschitz term).
VERIFY_CELLS = 20000
#: Relative margin a proof keeps over the verified bound, for rounding.
ROUNDING = 1e-9
#: Quadrature nodes of the linear program (it only chooses ``mu``; the bound is verified).
LP_NODES = 400


@dataclass(frozen=True, eq=False)
class AttractionBoundCheck:
    """The attraction-monotone bound on a position or gap target (module text).

    Attributes
    ----------
    weights : numpy.ndarray, shape (N,) or None
        ``mu``, scaled to ``max |mu_i| = 1`` (None: no admissible ``mu`` found).
    needed : float
        ``mu . (p_T - drift(T))`` [m]: what the input must supply.
    attainable : float
        Verified upper bound ``u_max int_0^T |phi|`` [m] of what it can.
    passes : bool
        ``needed <= attainable`` (nothing proved), or no verified ``mu``.
    reason : str
        The numbers, or why nothing was proved.
    """

    weights: np.ndarray | None
    needed: float
    attainable: float
    passes: bool
    reason: str


def _h(tau, a):
    """``h_i(tau) = (1 - exp(-a_i tau)) / a_i`` [s], shape (len(tau), N)."""
    return -np.expm1(-np.outer(tau, a)) / a


def _pair_rows(a, e, T):
    """Rows ``c`` with ``c . mu >= 0`` the pair conditions at ``tau -> 0`` and ``tau = T``."""
    n = a.size
    ratio_T = _h(np.array([T]), a)[0]
    rows = []
    for i in range(n):
        for j in range(i + 1, n):
            for r in (1.0, ratio_T[i] / ratio_T[j]):  # h_i / h_j at both ends
                row = np.zeros(n)
                row[i], row[j] = e[i, j] * r, -e[j, i]
                scale = np.max(np.abs(row))
                if scale > 0:
                    rows.append(row / scale)
    return np.array(rows).reshape(-1, n)


def _verified_integral(mu, a, alpha, T, cells=VERIFY_CELLS):
    """Upper bound of ``int_0^T |phi|``, ``phi(tau) = sum_i mu_i alpha_i h_i(tau)``.

    On a cell ``[lo, lo + delta]`` the slope is bounded, ``|phi'| <= L = sum_i
    |mu_i alpha_i| exp(-a_i lo)``. Where ``|phi(mid)| > L delta / 2`` the sign is
    constant, and the integral is ``|int phi|`` in closed form; elsewhere (the
    cells around the roots) ``delta (|phi(mid)| + L delta / 4)`` bounds it.
    """
    c = mu * alpha
    delta = T / cells
    lo = np.arange(cells) * delta
    decay = np.exp(-np.outer(lo, a))  # (cells, N)
    phi = (-np.expm1(-np.outer(lo + 0.5 * delta, a)) / a) @ c
    slope = decay @ np.abs(c)
    # int_lo^{lo+delta} h_i = delta / a_i + exp(-a_i lo) expm1(-a_i delta) / a_i^2
    exact = np.abs((delta / a + decay * np.expm1(-a * delta) / a**2) @ c)
    safe = np.abs(phi) > 0.5 * slope * delta
    bound = np.where(safe, exact, delta * (np.abs(phi) + 0.25 * slope * delta))
    return float(np.sum(bound))


def _choose_weights(D, a, alpha, e, T, U):
    """The LP: minimise ``U int |phi|`` subject to ``mu . D = 1``, ``sum mu = 0``, pairs.

    Returns the weights, or the reason why there are none to use (a string).
    """
    from scipy.optimize import linprog

    n, K = a.size, LP_NODES
    tau = (np.arange(K) + 0.5) * T / K
    Phi = _h(tau, a) * alpha  # phi at the nodes = Phi @ mu
    pairs = _pair_rows(a, e, T)
    eta = 1e-9 / max(float(np.max(np.abs(D))), 1e-300)  # strictly inside the pair cone
    eye = np.eye(K)
    A_ub = np.vstack([np.hstack([Phi, -eye]), np.hstack([-Phi, -eye]),
                      np.hstack([-pairs, np.zeros((pairs.shape[0], K))])])
    b_ub = np.concatenate([np.zeros(2 * K), np.full(pairs.shape[0], -eta)])
    A_eq = np.vstack([np.concatenate([D, np.zeros(K)]), np.concatenate([np.ones(n),
                                                                         np.zeros(K)])])
    cost = np.concatenate([np.zeros(n), np.full(K, U * T / K)])
    res = linprog(cost, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=[1.0, 0.0],
                  bounds=[(None, None)] * n + [(0, None)] * K, method="highs",
                  options={"primal_feasibility_tolerance": 1e-10,
                           "dual_feasibility_tolerance": 1e-10})
    if res.status == 2:  # infeasible: every admissible mu has mu . D <= 0
        return ("no combination of the positions that every pull lowers asks anything of "
                "the input (the linear program is infeasible)")
    if res.status != 0:
        return f"the linear program found no weights (HiGHS status {res.status}: {res.message})"
    mu = res.x[:n]
    mu = mu - mu.mean()  # sum mu = 0 exactly (the LP meets it to its tolerance)
    if np.any(pairs @ mu < 0.0):  # the LP's tolerance: not in the cone, nothing to prove
        return "the linear program's weights miss the pair conditions by its tolerance"
    return mu


def _target_positions(problem: OptimalControlProblem) -> np.ndarray:
    """The target positions [m] of a state or gap target (a gap target's row put at 0)."""
    n = problem.coefficients.n_robots
    values = np.asarray(problem.target.values, float)
    if problem.target.kind == "state":
        return values[:n]
    return positions_from_gaps(values)


def attraction_bound_check(problem: OptimalControlProblem) -> AttractionBoundCheck:
    """Necessary condition on a fixed-horizon position or gap target (module text).

    Parameters
    ----------
    problem : OptimalControlProblem
        An equality target (``"state"`` or ``"gaps"``) at a fixed horizon.

    Returns
    -------
    AttractionBoundCheck
        ``passes`` False is a proof that no input ``|u| <= u_max`` meets the
        target at the horizon while the row keeps its order.
    """
    c = problem.coefficients
    a, alpha, e = (np.asarray(v, float) for v in c.arrays())
    n, T, U, vf = a.size, float(problem.horizon), float(problem.u_max), float(problem.vf)
    x0 = np.asarray(problem.x0, float)
    drift = x0[:n] + vf * T + (x0[n:] - vf) * _h(np.array([T]), a)[0]
    D = _target_positions(problem) - drift
    D = D - D.mean()  # only differences count (sum mu = 0)
    if not np.any(np.abs(D) > 0):
        return AttractionBoundCheck(None, 0.0, 0.0, True, "the target is the input-free motion")
    mu = _choose_weights(D, a, alpha, e, T, U)
    if isinstance(mu, str):
        return AttractionBoundCheck(None, float("nan"), float("nan"), True,
                                    f"nothing proved: {mu}")
    mu = mu / np.max(np.abs(mu))
    needed = float(mu @ D)
    attainable = U * _verified_integral(mu, a, alpha, T)
    shown = ", ".join(f"{m:.4g}" for m in mu)
    numbers = (f"mu . p with mu = ({shown}) must move {needed * 1e3:.6g} mm beyond its "
               f"input-free motion by T = {T:.6g} s; |u| <= {U:.6g} T/m moves it at most "
               f"{attainable * 1e3:.6g} mm and the attraction only lowers it")
    # a proof keeps a margin for rounding (the sums above carry about 1e-12 relative)
    passes = needed <= attainable * (1.0 + ROUNDING) + 1e-15
    return AttractionBoundCheck(mu, needed, attainable, passes,
                                ("nothing proved: " if passes else "") + numbers)
