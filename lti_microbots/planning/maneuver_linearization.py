"""The linearization along a maneuver of N robots, and its controllability.

Along a planned reference (:class:`~lti_microbots.planning.maneuver.ManeuverPlan`)
the linearization is an :class:`~lti_microbots.ltv.system.LTVSystem`
(:func:`maneuver_ltv`) with ``A(t)`` from the analytic Jacobian and exact jets
from the dynamics (:func:`lti_microbots.model.row.solution_jet`, valid inside each
interval where u is constant), so the Gramians of :mod:`lti_microbots.ltv.gramians`
and the Silverman-Meadows matrices of :mod:`lti_microbots.ltv.system` apply
(:func:`maneuver_controllability`: the Gramian's rank with its measured
resolution, and the Silverman-Meadows rank inside the intervals). The row
coordinates (mean position, gaps, mean velocity, gap rates) and their scales
are :func:`row_coordinates` and :func:`row_scales`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..base.errors import InputError
from ..ltv.matrices import LTVMatrices
from ..ltv.silverman import silverman_meadows
from ..model import row as rowmod
from .maneuver import ManeuverPlan

if TYPE_CHECKING:
    from ..ltv.system import LTVSystem

__all__ = [
    "ManeuverControllability",
    "maneuver_ltv",
    "maneuver_matrices",
    "maneuver_controllability",
    "RESOLVED_AGREEMENT",
    "row_coordinates",
    "row_scales",
    "state_scales",
]

#: Relative agreement of an eigenvalue between the two Gramian runs (rtol 1e-11 and
#: 1e-9) for it to count as resolved.
RESOLVED_AGREEMENT = 1e-2
#: Tolerances of the Gramian run and of its cross-check run.
GRAMIAN_RTOLS = (1e-11, 1e-9)
#: The smallest singular value of the scaled Silverman-Meadows matrix counts (full rank)
#: when it exceeds this many times its measured rounding error.
SM_RESOLUTION = 10.0


def row_coordinates(n_robots: int) -> np.ndarray:
    """The matrix ``T`` of ``z = T x = [mean p, gaps (N-1), mean v, gap rates (N-1)]``.

    Parameters
    ----------
    n_robots : int
        Number of robots N (>= 2).

    Returns
    -------
    ndarray (2N, 2N)
        ``T`` (dimensionless; invertible).

    Examples
    --------
    >>> from lti_microbots.planning.maneuver_linearization import row_coordinates
    >>> row_coordinates(2)[:2, :2].tolist()
    [[0.5, 0.5], [1.0, -1.0]]
    """
    n = n_robots
    P = np.zeros((n, n))
    P[0] = 1.0 / n
    for i in range(n - 1):
        P[i + 1, i], P[i + 1, i + 1] = 1.0, -1.0
    return np.block([[P, np.zeros((n, n))], [np.zeros((n, n)), P]])


#: Scales of the row coordinates: mean position 0.1 m, gaps 1 mm, mean velocity 0.1 m/s,
#: gap rates 10 mm/s (what one input moves easily, and what a maneuver changes).
def row_scales(n_robots: int) -> np.ndarray:
    """Scales of ``z`` (:func:`row_coordinates`) used by the Gramian.

    Parameters
    ----------
    n_robots : int
        Number of robots N.

    Returns
    -------
    ndarray (2N,)
        Scales of the mean position and gaps [m], then of the mean velocity
        and gap rates [m/s].
    """
    n = n_robots
    return np.array([0.1] + [1e-3] * (n - 1) + [0.1] + [1e-2] * (n - 1))


def maneuver_ltv(plan: ManeuverPlan, *, name: str = "row_ltv",
                 coordinates: str = "state") -> LTVSystem:
    """The linearization along the maneuver as an :class:`LTVSystem`.

    States ``dp1..dpN dv1..dvN``, input ``du`` [T/m]. ``A(t)`` is the analytic
    Jacobian at the reference; the jets come from the dynamics with the
    interval's input held (:func:`lti_microbots.model.row.solution_jet`): exact
    inside an interval, one-sided (the interval to the right) at a node.
    ``coordinates = "row"``: the same system in ``z = T x`` (:func:`row_coordinates`:
    mean position, gaps, mean velocity, gap rates), ``A_z = T A T^-1``, ``B_z = T B``.

    Parameters
    ----------
    plan : ManeuverPlan
        The planned maneuver (its exact reference and input).
    name : str, optional
        Name of the system (default ``"row_ltv"``).
    coordinates : {"state", "row"}, optional
        ``"state"`` (default): ``[p; v]``; ``"row"``: ``z = T x``.

    Returns
    -------
    lti_microbots.ltv.system.LTVSystem
        ``A(t)`` (2N, 2N) [1/s, 1/s^2 ...], ``B(t)`` (2N, 1) [SI per T/m]
        and their jets.

    Raises
    ------
    InputError
        ``coordinates`` is neither ``"state"`` nor ``"row"``.
    """
    from ..ltv.system import LTVSystem  # python-control: only for the block

    A, B, jet, names = _maneuver_matrices(plan, coordinates)
    return LTVSystem(A, B, jet=jet, inputs=["du"], outputs=names, states=names, name=name)


def maneuver_matrices(plan: ManeuverPlan, *, coordinates: str = "state") -> LTVMatrices:
    """The matrices of :func:`maneuver_ltv` without the python-control block.

    The same ``A(t)``, ``B`` and jets (the same numbers), as an
    :class:`~lti_microbots.ltv.matrices.LTVMatrices`: what the Gramians and
    Silverman-Meadows read, without importing python-control.

    Parameters
    ----------
    plan : ManeuverPlan
        The planned maneuver (its exact reference and input).
    coordinates : {"state", "row"}, optional
        ``"state"`` (default): ``[p; v]``; ``"row"``: ``z = T x``.

    Returns
    -------
    lti_microbots.ltv.matrices.LTVMatrices
        ``A(t)`` (2N, 2N), ``B`` (2N, 1) and their jets.

    Raises
    ------
    InputError
        ``coordinates`` is neither ``"state"`` nor ``"row"``.
    """
    A, B, jet, names = _maneuver_matrices(plan, coordinates)
    return LTVMatrices(A, B, jet=jet, inputs=["du"], outputs=names, states=names,
                       name=f"maneuver ({coordinates} coordinates)")


def _maneuver_matrices(plan: ManeuverPlan, coordinates: str):
    """``A(t)``, ``B``, ``jet(t, k)`` and the state names of the linearization."""
    c = plan.coefficients
    n = c.n_robots
    if coordinates not in ("state", "row"):
        raise InputError("coordinates", coordinates, "must be 'state' or 'row'")
    Tm = row_coordinates(n) if coordinates == "row" else np.eye(2 * n)
    Ti = np.linalg.inv(Tm)
    B = Tm @ rowmod.input_matrix(c)[:, :1]

    # one time (the Gramians' integrators call A some 10^4 times): rowmod.jacobian_state's
    # operations on the same shapes, without its per-call setup, so the same numbers
    a, _, e = c.arrays()
    e4 = 4.0 * e
    off = ~np.eye(n, dtype=bool)
    eye_n = np.eye(n)
    J = np.zeros((2 * n, 2 * n))
    J[:n, n:] = np.eye(n)
    J[n:, n:] = -np.diag(a)

    def A_one(t):
        p = plan.state(t)[:n]
        d = p[:, None] - p[None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            k = np.where(off, e4 / np.abs(np.where(off, d, 1.0)) ** 5, 0.0)
        Jt = J.copy()
        Jt[n:, :n] = -k + eye_n * np.sum(k, axis=-1)[:, None]
        return Tm @ Jt @ Ti

    def A(t):
        if np.ndim(t) == 0:
            return A_one(t)
        out = Tm @ rowmod.jacobian_state(plan.state(np.atleast_1d(t)), c) @ Ti
        return out[0] if np.ndim(t) == 0 else out

    def jet(t, k):
        t = np.atleast_1d(np.asarray(t, float))
        xj = rowmod.solution_jet(c, plan.state(t), plan.input(t), k + 1)
        A_jet = Tm @ rowmod.state_matrix_jet(c, xj[: k + 1, :, :n]) @ Ti
        B_jet = np.zeros((k + 1, t.size, 2 * n, 1))
        B_jet[0] = B
        return A_jet, B_jet

    names = ([f"d{s}" for s in rowmod.state_names(n)] if coordinates == "state" else
             ["dmean_p"] + [f"dgap{i + 1}" for i in range(n - 1)] + ["dmean_v"]
             + [f"dgap{i + 1}_rate" for i in range(n - 1)])
    return A, B, jet, names


@dataclass(frozen=True, eq=False)
class ManeuverControllability:
    """Controllability of the linearization along a maneuver.

    Attributes
    ----------
    eigenvalues : ndarray (2N,)
        Ascending eigenvalues of the reachability Gramian over [0, T] in the
        scaled row coordinates (:func:`row_coordinates`, :func:`row_scales`:
        mean position / 0.1 m, gaps / 1 mm, mean velocity / 0.1 m/s, gap
        rates / 10 mm/s; input in T/m), at rtol 1e-11.
    eigenvalues_check : ndarray (2N,)
        The same at rtol 1e-9.
    resolved : ndarray of bool (2N,)
        Eigenvalue resolved: equal in both runs to ``RESOLVED_AGREEMENT``
        (1 %) relative (the integration error, measured), and above the
        rounding floor ``10 * 2N * eps * max eigenvalue`` (10 times the
        perturbation bound of a symmetric eigenvalue problem).
    rank : int
        Number of resolved eigenvalues (all eigenvalues above a resolved one
        are resolved too).
    controllable : bool
        ``rank == 2N``.
    condition : float or None
        ``max / min`` eigenvalue when ``controllable``; None otherwise
        (not resolved: the true condition is at least ``condition_bound``).
    condition_bound : float
        ``max eigenvalue / smallest resolved eigenvalue`` (a lower bound when
        not controllable).
    sm_times : ndarray (K,)
        Times [s] inside the intervals where Silverman-Meadows was evaluated.
    sm_ratio : ndarray (K,)
        ``sigma_min / sigma_max`` of the scaled Silverman-Meadows matrix
        Gamma(t) (rows scaled like the Gramian's state, column block i by
        ``tau^i``, ``tau = 1 / mean(a)`` [s]).
    sm_full_rank : ndarray of bool (K,)
        ``sigma_min > SM_RESOLUTION (10) * error``, the error being
        ``|| Gamma_z - T Gamma_x ||_2`` (the matrix computed in row
        coordinates and from the plain-state jets: equal in exact arithmetic)
        plus ``2N eps sigma_max``.
    sm_error : ndarray (K,)
        That error relative to ``sigma_max``: the resolution of ``sm_ratio``.
    """

    eigenvalues: np.ndarray
    eigenvalues_check: np.ndarray
    resolved: np.ndarray
    rank: int
    controllable: bool
    condition: float | None
    condition_bound: float
    sm_times: np.ndarray
    sm_ratio: np.ndarray
    sm_full_rank: np.ndarray
    sm_error: np.ndarray

    def as_dict(self) -> dict:
        """JSON-ready summary (unresolved eigenvalues are None)."""
        return {"eigenvalues": [float(v) if r else None
                                for v, r in zip(self.eigenvalues, self.resolved, strict=True)],
                "rank": int(self.rank), "controllable": bool(self.controllable),
                "condition": self.condition, "condition_bound": float(self.condition_bound),
                "silverman_meadows": {"t": self.sm_times.tolist(),
                                      "sigma_ratio": self.sm_ratio.tolist(),
                                      "resolution": self.sm_error.tolist(),
                                      "full_rank": bool(np.all(self.sm_full_rank))}}


def state_scales(n_robots: int, *, position: float = 1e-3, velocity: float = 1e-2) -> np.ndarray:
    """Scales of ``[p; v]`` used for Gramians and weights.

    Parameters
    ----------
    n_robots : int
        Number of robots N.
    position : float, optional
        Position scale [m] (default 1 mm).
    velocity : float, optional
        Velocity scale [m/s] (default 10 mm/s).

    Returns
    -------
    ndarray (2N,)
        ``position`` N times, then ``velocity`` N times.
    """
    return np.concatenate([np.full(n_robots, position), np.full(n_robots, velocity)])


def maneuver_controllability(plan: ManeuverPlan, *, sm_points_per_interval: int = 1,
                             t0: float | None = None, t1: float | None = None
                             ) -> ManeuverControllability:
    """Gramian rank (with its resolution) and Silverman-Meadows along the maneuver.

    Parameters
    ----------
    plan : ManeuverPlan
        The planned maneuver (its exact reference and input).
    sm_points_per_interval : int
        Silverman-Meadows samples inside each interval (at equal fractions,
        never at a node where u jumps).
    t0, t1 : float, optional
        Horizon of the Gramian [s] (default the whole maneuver).

    Returns
    -------
    ManeuverControllability
        Gramian eigenvalues, its rank with the resolution used, and the
        Silverman-Meadows rank along the maneuver.
    """
    from ..ltv.gramians import controllability_gramian

    c = plan.coefficients
    n = c.n_robots
    sys = maneuver_matrices(plan, coordinates="row")
    s = row_scales(n)
    t0 = 0.0 if t0 is None else float(t0)
    t1 = plan.duration if t1 is None else float(t1)
    runs = [controllability_gramian(sys, t0, t1, scaling=s, rtol=r, ivp_method="DOP853")
            for r in GRAMIAN_RTOLS]
    ev, ev2 = runs[0].eigenvalues, runs[1].eigenvalues
    top = float(ev[-1])
    floor = 10 * 2 * n * np.finfo(float).eps * top  # 10 x the eigvalsh bound n eps |W|
    ok = (ev > floor) & (np.abs(ev - ev2) <= RESOLVED_AGREEMENT * np.abs(ev))
    # resolved from the top down: once one is not resolved, nothing below is
    resolved = np.zeros(ev.size, bool)
    for i in range(ev.size - 1, -1, -1):
        if not ok[i]:
            break
        resolved[i] = True
    rank = int(resolved.sum())
    smallest = float(ev[resolved][0]) if rank else float("nan")
    controllable = rank == 2 * n
    # Silverman-Meadows inside the intervals
    frac = (np.arange(sm_points_per_interval) + 0.5) / sm_points_per_interval
    h = np.diff(plan.t_nodes)
    ts = (plan.t_nodes[:-1, None] + h[:, None] * frac[None, :]).ravel()
    A_jet, B_jet = sys.jets(ts, 2 * n - 1)
    # Gamma in row coordinates, and again from the plain-state jets (Gamma_z = T Gamma_x):
    # their difference is the rounding error of the recursion, measured
    gamma = silverman_meadows(A_jet, B_jet)
    plain = maneuver_matrices(plan, coordinates="state")
    gamma_x = row_coordinates(n) @ silverman_meadows(*plain.jets(ts, 2 * n - 1))
    tau = 1.0 / float(np.mean(c.a))
    col = (tau ** np.arange(2 * n))[None, :]
    gs, gs_x = gamma / s[:, None] * col, gamma_x / s[:, None] * col
    sv = np.linalg.svd(gs, compute_uv=False)
    err = np.linalg.norm(gs - gs_x, 2, axis=(-2, -1)) + 2 * n * np.finfo(float).eps * sv[:, 0]
    ratio = sv[:, -1] / sv[:, 0]
    return ManeuverControllability(ev, ev2, resolved, rank, controllable,
                                   top / smallest if controllable else None,
                                   top / smallest if rank else float("inf"), ts, ratio,
                                   sv[:, -1] > SM_RESOLUTION * err, err / sv[:, 0])

