"""Input-free invariants of the row: the combinations of states the one input cannot move.

Derivation (SI throughout). With ``q_i = p_i + v_i / a_i`` [m] and the row's
model ``v_i' = -a_i (v_i - vf) + alpha_i u + F_i(p)``::

    q_i' = v_i + v_i'/a_i = k_i u + vf + F_i / a_i,      k_i = alpha_i / a_i [m/s per T/m]

where ``F_i = -sum_{j != i} sign(p_i - p_j) e_ij / (p_i - p_j)^4`` [m/s^2] is
the dipole acceleration. For every ``lambda`` in R^N with ``lambda . k = 0``
the input drops out of ``W = lambda . q``::

    W' = (sum_i lambda_i) vf + sum_{i<j} c_ij / (p_i - p_j)^4,
    c_ij = -lambda_i e_ij / a_i + lambda_j e_ji / a_j      [m^5/s]          (I1)

(robot 1 ahead, so ``p_i - p_j > 0`` for ``i < j``). These ``lambda`` form the
(N-1)-dimensional family ``k-perp``; the basis used here is the neighbour
pairs ``lambda^(m) = e_m - (k_m / k_{m+1}) e_{m+1}``, m = 1..N-1.

Two robots (N = 2). The family is the single member ``W = q1 - (k1/k2) q2``
(``k1/k2 = a2 alpha1 / (a1 alpha2)``), and (I1) reads, exactly::

    W' = -(e1 + e2 alpha1/alpha2) / (a1 d^4) + (1 - k1/k2) vf
       = -chi1 / (a1 alpha2 d^4) + (1 - k1/k2) vf,          d = p1 - p2     (I2)

with ``chi1 = alpha2 e1 + alpha1 e2`` of Proposition 1. For vf = 0, W only
decreases, whatever u does, at a rate set by the gap alone: the pair is
accessible but not small-time locally controllable (a state with larger W is
never reached, see :mod:`lti_microbots.ltv.lie`).

N robots. The rate of a member is a sum over pairs of ``c_ij / d_ij^4``; a
member whose ``c_ij`` all share one sign is monotone. The front-tail member
``lambda = e_1 - (k_1/k_N) e_N`` always is: robot 1 is only pulled back and
robot N only forward, so all its ``c_ij <= 0`` (``c_1j = -e_1j/a_1``,
``c_jN = -(k_1/k_N) e_Nj / a_N``, ``c_1N`` their sum) and
``q_1 - (k_1/k_N) q_N`` never increases (vf = 0). The neighbour members of a
middle robot are indefinite for N >= 3 (it is pulled both ways).

Bounds (used by :func:`invariant_verdict`). Along a motion keeping every
neighbour gap ``>= floor_m = contact_m + margin``, ``d_ij >= dmin_ij = sum of
the floors between i and j``, so over ``[0, T]`` the interaction part of
``Delta W`` lies in ``[-T sum_{c<0} |c_ij| / dmin_ij^4, T sum_{c>0} c_ij /
dmin_ij^4]``. And the front-tail distance is limited by the input: robot 1
is slowed and robot N sped up by the attraction, so by comparison with the
interaction-free row ``d_1N(t) <= D(t) = d_1N^free(t; u = 0) + u_max
int_0^t |h|``, ``h(tau) = k_1 (1 - e^{-a_1 tau}) - k_N (1 - e^{-a_N tau})``
(:func:`distance_upper_bound`). For a monotone member (every ``d_ij <=
d_1N``) this bounds ``|Delta W|`` from below too: ``|Delta W| >= sum |c_ij|
int_0^T D(t)^-4 dt``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..base.docstrings import Fragments
from ..base.errors import InputError
from .row import RowCoefficients

__all__ = [
    "InputFreeFamily",
    "input_free_family",
    "q_coordinates",
    "pair_weights",
    "invariant_values",
    "invariant_rates",
    "pair_invariant",
    "pair_invariant_rate",
    "gap_subfamily",
    "distance_upper_bound",
    "AttainableChange",
    "attainable_change",
    "MemberCheck",
    "InvariantVerdict",
    "invariant_verdict",
]

#: Docstring fragment of the pair's invariant and its rate.
_DOCS = Fragments(pair_state="""
    x : array_like, shape (..., 4)
        ``[p1, p2, v1, v2]`` [m, m/s].
    coefficients : Coefficients or RowCoefficients
        The pair (N = 2).""")


def _gains(c: RowCoefficients) -> np.ndarray:
    a, alpha, _ = c.arrays()
    return alpha / a


def q_coordinates(x, coefficients) -> np.ndarray:
    """``q_i = p_i + v_i / a_i`` [m]: where robot i would coast to with u = 0, no interaction.

    Parameters
    ----------
    x : array_like, shape (..., 2N)
        States ``[p1..pN, v1..vN]`` [m, m/s].
    coefficients : RowCoefficients or Coefficients
        The row (a_i [1/s]).

    Returns
    -------
    numpy.ndarray, shape (..., N)
        q [m].
    """
    c = RowCoefficients.of(coefficients)
    a, _, _ = c.arrays()
    x = np.asarray(x, float)
    n = c.n_robots
    if x.shape[-1] != 2 * n:
        raise InputError("x", x.shape, f"must have 2N = {2 * n} entries on its last axis")
    return x[..., :n] + x[..., n:] / a


def pair_weights(lam, coefficients) -> np.ndarray:
    """Pair weights ``c_ij`` of (I1): ``d(lambda . q)/dt = sum_{i<j} c_ij / d_ij^4`` (vf = 0).

    Parameters
    ----------
    lam : array_like, shape (N,)
        Weights lambda (dimensionless); the input drops out when ``lam . k = 0``.
    coefficients : RowCoefficients or Coefficients
        The row.

    Returns
    -------
    numpy.ndarray, shape (N, N)
        ``c_ij = -lam_i e_ij / a_i + lam_j e_ji / a_j`` [m^5/s] for ``i < j``,
        zero on and below the diagonal.
    """
    c = RowCoefficients.of(coefficients)
    a, _, e = c.arrays()
    lam = np.asarray(lam, float)
    if lam.shape != a.shape:
        raise InputError("lam", lam.shape, f"must have N = {a.size} entries")
    w = -(lam / a)[:, None] * e + ((lam / a)[:, None] * e).T
    return np.triu(w, 1)


def _monotone(w: np.ndarray) -> str:
    vals = w[np.triu_indices(w.shape[0], 1)]
    if np.all(vals <= 0) and np.any(vals < 0):
        return "decreasing"
    if np.all(vals >= 0) and np.any(vals > 0):
        return "increasing"
    if not np.any(vals):
        return "constant"
    return "indefinite"


@dataclass(frozen=True, eq=False)
class InputFreeFamily:
    """The input-free combinations ``W = lambda . q`` of a row (``lambda . k = 0``).

    Attributes
    ----------
    k : numpy.ndarray, shape (N,)
        ``k_i = alpha_i / a_i`` [m/s per T/m]: the input's gain on ``q_i``.
    basis : numpy.ndarray, shape (N-1, N)
        Neighbour-pair basis ``e_m - (k_m/k_{m+1}) e_{m+1}`` of the family.
    vf_weights : numpy.ndarray, shape (N-1,)
        ``sum_i lambda_i`` of each basis member: its rate's ``vf`` coefficient.
    weights : numpy.ndarray, shape (N-1, N, N)
        Pair weights ``c_ij`` [m^5/s] of each basis member (:func:`pair_weights`).
    monotone : tuple of str
        Per basis member: ``"decreasing"``, ``"increasing"`` (every ``c_ij`` of
        one sign: monotone for vf = 0), ``"constant"`` or ``"indefinite"``.
    front_tail : numpy.ndarray, shape (N,)
        The member ``e_1 - (k_1/k_N) e_N``, always ``"decreasing"`` (for N = 2
        it is ``basis[0]``).
    """

    k: np.ndarray
    basis: np.ndarray
    vf_weights: np.ndarray
    weights: np.ndarray
    monotone: tuple[str, ...]
    front_tail: np.ndarray


def input_free_family(coefficients) -> InputFreeFamily:
    """The (N-1)-dimensional family of input-free invariants of a row.

    Parameters
    ----------
    coefficients : RowCoefficients or Coefficients
        The row (a [1/s], alpha [m/s^2 per T/m], e_matrix [m^5/s^2]).

    Returns
    -------
    InputFreeFamily
        Basis, rates' weights and monotonicity (see the module text, (I1)).

    Examples
    --------
    >>> from lti_microbots.model.parameters import Coefficients
    >>> from lti_microbots.model.invariants import input_free_family
    >>> fam = input_free_family(Coefficients(a=(2.0, 1.0), alpha=(1.0, 1.0), e=(1.0, 1.0)))
    >>> fam.basis.tolist(), fam.monotone
    ([[1.0, -0.5]], ('decreasing',))
    """
    c = RowCoefficients.of(coefficients)
    k = _gains(c)
    n = k.size
    basis = np.zeros((n - 1, n))
    for m in range(n - 1):
        basis[m, m] = 1.0
        basis[m, m + 1] = -k[m] / k[m + 1]
    weights = np.stack([pair_weights(lam, c) for lam in basis])
    front = np.zeros(n)
    front[0], front[-1] = 1.0, -k[0] / k[-1]
    return InputFreeFamily(k, basis, basis.sum(axis=1), weights,
                           tuple(_monotone(w) for w in weights), front)


def _lambdas(lam, c: RowCoefficients) -> np.ndarray:
    if lam is None:
        return input_free_family(c).basis
    lam = np.atleast_2d(np.asarray(lam, float))
    if lam.ndim != 2 or lam.shape[1] != c.n_robots:
        raise InputError("lam", lam.shape, f"must have shape (m, N = {c.n_robots})")
    return lam


def invariant_values(x, coefficients, lam=None) -> np.ndarray:
    """``W = lambda . q(x)`` [m] for each member.

    Parameters
    ----------
    x : array_like, shape (..., 2N)
        States [m, m/s].
    coefficients : RowCoefficients or Coefficients
        The row.
    lam : array_like, shape (m, N) or (N,), optional
        Members (default: the family's basis).

    Returns
    -------
    numpy.ndarray, shape (..., m)
        W [m].
    """
    c = RowCoefficients.of(coefficients)
    return q_coordinates(x, c) @ _lambdas(lam, c).T


def invariant_rates(x, coefficients, lam=None, *, vf=0.0) -> np.ndarray:
    """``dW/dt`` [m/s] by (I1): the interaction's pair terms plus ``(sum lambda) vf``.

    Parameters
    ----------
    x : array_like, shape (..., 2N)
        States [m, m/s] (robots in order, not touching).
    coefficients : RowCoefficients or Coefficients
        The row.
    lam : array_like, shape (m, N) or (N,), optional
        Members (default: the basis). A member with ``lam . k != 0`` is refused:
        its rate would depend on u.
    vf : float
        Blood velocity [m/s].

    Returns
    -------
    numpy.ndarray, shape (..., m)
        dW/dt [m/s], independent of u.
    """
    c = RowCoefficients.of(coefficients)
    lams = _lambdas(lam, c)
    k = _gains(c)
    bad = np.abs(lams @ k) > 1e-12 * np.abs(lams) @ k
    if np.any(bad):
        raise InputError("lam", lams[bad][0].tolist(), "must satisfy lam . k = 0 (input-free)")
    x = np.asarray(x, float)
    n = c.n_robots
    p = x[..., :n]
    iu, ju = np.triu_indices(n, 1)
    d4 = (p[..., iu] - p[..., ju]) ** 4
    w = np.stack([pair_weights(lam_, c)[iu, ju] for lam_ in lams])  # (m, pairs)
    return (1.0 / d4) @ w.T + float(vf) * lams.sum(axis=1)


def _pair(coefficients):
    c = RowCoefficients.of(coefficients)
    if c.n_robots != 2:
        raise InputError("n_robots", c.n_robots, "must be 2 for the pair invariant")
    return c


@_DOCS
def pair_invariant(x, coefficients) -> np.ndarray:
    """The two-robot invariant ``W = q1 - (k1/k2) q2`` [m].

    Parameters
    ----------
    %(pair_state)s

    Returns
    -------
    numpy.ndarray, shape (...)
        ``W = p1 + v1/a1 - (a2 alpha1 / (a1 alpha2)) (p2 + v2/a2)`` [m].
    """
    c = _pair(coefficients)
    return invariant_values(x, c)[..., 0]


@_DOCS
def pair_invariant_rate(x, coefficients, *, vf=0.0) -> np.ndarray:
    """``dW/dt`` of the pair by the closed form (I2), for any input.

    ``W' = -(e1 + e2 alpha1/alpha2) / (a1 d^4) + (1 - k1/k2) vf``, ``d = p1 - p2``.

    Parameters
    ----------
    %(pair_state)s
    vf : float
        Blood velocity [m/s].

    Returns
    -------
    numpy.ndarray, shape (...)
        dW/dt [m/s].

    Examples
    --------
    >>> from lti_microbots.model.parameters import Coefficients
    >>> from lti_microbots.model.invariants import pair_invariant_rate
    >>> c = Coefficients(a=(2.0, 1.0), alpha=(1.0, 1.0), e=(1.0, 1.0))
    >>> float(pair_invariant_rate([1.0, 0.0, 0.0, 0.0], c))    # -(1 + 1) / (2 * 1)
    -1.0
    """
    c = _pair(coefficients)
    (a1, a2), (al1, al2) = c.a, c.alpha
    e1, e2 = c.e_matrix[0][1], c.e_matrix[1][0]
    x = np.asarray(x, float)
    d = x[..., 0] - x[..., 1]
    ratio = a2 * al1 / (a1 * al2)
    return -(e1 + e2 * al1 / al2) / (a1 * d**4) + (1.0 - ratio) * float(vf)


def gap_subfamily(coefficients) -> tuple[np.ndarray, np.ndarray]:
    """The members that are functions of gaps and velocities only (``lambda . 1 = 0`` too).

    A target that fixes the gaps but not the row's position (a maneuver)
    constrains ``lambda . p`` only for ``lambda . 1 = 0``; with ``lambda . k =
    0`` that leaves an (N-2)-dimensional family, whose rates do not see vf.

    Parameters
    ----------
    coefficients : RowCoefficients or Coefficients
        The row.

    Returns
    -------
    lam : numpy.ndarray, shape (N-2, N)
        Orthonormal basis of ``{lambda : lambda . k = 0, lambda . 1 = 0}``
        (empty for N = 2, or where k is constant: then N-1 members).
    mu : numpy.ndarray, shape (N-2, N-1)
        Gap weights: ``lambda . p = mu . gaps(p)`` (``mu_m = sum_{i<=m} lambda_i``).
    """
    c = RowCoefficients.of(coefficients)
    k = _gains(c)
    a = np.vstack([k, np.ones_like(k)])
    _, s, vt = np.linalg.svd(a)
    rank = int(np.sum(s > 1e-12 * s[0]))
    lam = vt[rank:]
    return lam, np.cumsum(lam, axis=1)[:, :-1]


def _floors(c: RowCoefficients, margin: float) -> np.ndarray:
    """dmin_ij [m] (N, N): sum of the neighbour floors between i < j (inf elsewhere)."""
    n = c.n_robots
    floor = np.asarray(c.contact_distances, float) + margin
    cum = np.concatenate([[0.0], np.cumsum(floor)])
    out = np.full((n, n), np.inf)
    iu, ju = np.triu_indices(n, 1)
    out[iu, ju] = cum[ju] - cum[iu]
    return out


def _abs_h_integral(k1, kn, a1, an, t):
    """``int_0^t |k1 (1 - e^{-a1 s}) - kn (1 - e^{-an s})| ds`` [m/s per T/m * s], exactly.

    The sign changes of h are located on the grid ``t`` and refined by brentq;
    between them the antiderivative is exact.
    """
    from scipy.optimize import brentq

    def h(s):
        return k1 * (1.0 - np.exp(-a1 * s)) - kn * (1.0 - np.exp(-an * s))

    def g(s):
        return (k1 - kn) * s - k1 * (1.0 - np.exp(-a1 * s)) / a1 + kn * (1.0 - np.exp(-an * s)) / an

    grid = np.union1d(np.linspace(0.0, float(np.max(t, initial=0.0)), 4001), t)
    hv = h(grid)
    flips = np.flatnonzero(np.sign(hv[1:]) * np.sign(hv[:-1]) < 0)
    roots = [brentq(h, grid[i], grid[i + 1], xtol=1e-15) for i in flips]
    edges = np.concatenate([[0.0], roots])
    out = np.zeros_like(t)
    for m, t0 in enumerate(edges):
        t1 = edges[m + 1] if m + 1 < edges.size else np.inf
        before = sum(abs(g(edges[j + 1]) - g(edges[j])) for j in range(m))
        sel = (t >= t0) & (t < t1)
        out[sel] = before + np.abs(g(t[sel]) - g(t0))
    return out


def distance_upper_bound(x0, coefficients, t, u_max: float, *, vf: float = 0.0) -> np.ndarray:
    """Upper bound D(t) [m] on the front-tail distance ``p_1 - p_N`` under ``|u| <= u_max``.

    ``D(t) = d0 + (v1 - vf)(1 - e^{-a1 t})/a1 - (vN - vf)(1 - e^{-aN t})/aN +
    u_max int_0^t |h|`` with ``h(s) = k1 (1 - e^{-a1 s}) - kN (1 - e^{-aN s})``:
    the attraction only slows robot 1 and speeds robot N up, so (comparison
    principle for ``v' = -a v + ...``) the distance never exceeds the
    interaction-free one, whose largest value over the admissible inputs is
    ``D(t)``.

    Parameters
    ----------
    x0 : array_like, shape (2N,)
        Initial state [m, m/s].
    coefficients : RowCoefficients or Coefficients
        The row.
    t : array_like, shape (K,)
        Times [s], >= 0, increasing.
    u_max : float
        Input bound [T/m], > 0.
    vf : float
        Constant blood velocity [m/s].

    Returns
    -------
    numpy.ndarray, shape (K,)
        D(t) [m].
    """
    c = RowCoefficients.of(coefficients)
    n = c.n_robots
    a, _, _ = c.arrays()
    k = _gains(c)
    x0 = np.asarray(x0, float)
    t = np.asarray(t, float)
    if not u_max > 0:
        raise InputError("u_max", u_max, "must be > 0", "T/m")
    d0 = x0[0] - x0[n - 1]
    free = (d0 + (x0[n] - vf) * -np.expm1(-a[0] * t) / a[0]
            - (x0[2 * n - 1] - vf) * -np.expm1(-a[-1] * t) / a[-1])
    return free + u_max * _abs_h_integral(k[0], k[-1], a[0], a[-1], t)


@dataclass(frozen=True)
class AttainableChange:
    """The interval that ``Delta W = W(T) - W(0)`` [m] of one member must lie in.

    Attributes
    ----------
    lam : tuple of float
        The member lambda.
    lower, upper : float
        ``Delta W`` bounds over ``[0, T]`` [m] (vf term included).
    rate_bound : float
        Largest ``|dW/dt|`` of the interaction with gaps >= their floors [m/s].
    monotone : str
        ``"decreasing"``, ``"increasing"``, ``"constant"`` or ``"indefinite"``.
    distance_integral : float or None
        ``int_0^T D^-4 dt`` [s/m^4] of the front-tail distance bound (None
        without ``u_max``), giving the bound away from zero of a monotone member.
    """

    lam: tuple[float, ...]
    lower: float
    upper: float
    rate_bound: float
    monotone: str
    distance_integral: float | None


def _check_positive(key, value, unit, allow_none=False):
    if value is None and allow_none:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(key, value, "must be a number") from None
    if not (np.isfinite(v) and v > 0):
        raise InputError(key, value, "must be > 0", unit)
    return v


def _distance_integral(x0, c, T, u_max, vf, points):
    """``int_0^T D(t)^-4 dt`` bounded below (cells use max D + slope * h / 2), and min D."""
    n = c.n_robots
    t = np.linspace(0.0, T, points)
    D = distance_upper_bound(x0, c, t, u_max, vf=vf)
    x0 = np.asarray(x0, float)
    slope = abs(x0[n] - vf) + abs(x0[2 * n - 1] - vf) + u_max * float(np.max(_gains(c)))
    h = t[1] - t[0]
    top = np.maximum(D[1:], D[:-1]) + slope * h / 2.0
    return float(np.sum(h / top**4)), float(np.min(D))


def attainable_change(lam, x0, T: float, coefficients, *, u_max: float | None = None,
                      margin: float = 0.0, vf: float = 0.0,
                      points: int = 20001) -> AttainableChange:
    """Bounds on ``Delta W`` over ``[0, T]`` for one input-free member (necessary conditions).

    Parameters
    ----------
    lam : array_like, shape (N,)
        Member (``lam . k = 0``).
    x0 : array_like, shape (2N,)
        Initial state [m, m/s].
    T : float
        Horizon [s], > 0.
    coefficients : RowCoefficients or Coefficients
        The row.
    u_max : float, optional
        Input bound [T/m]; without it the bound away from zero is not computed.
    margin : float
        Clearance [m] kept above every contact distance, >= 0.
    vf : float
        Constant blood velocity [m/s].
    points : int
        Grid of the distance bound's integral (a lower bound by construction).

    Returns
    -------
    AttainableChange
        ``lower <= Delta W <= upper``.
    """
    c = RowCoefficients.of(coefficients)
    T = _check_positive("T", T, "s")
    u_max = _check_positive("u_max", u_max, "T/m", allow_none=True)
    if not (np.isfinite(margin) and margin >= 0):
        raise InputError("margin", margin, "must be >= 0", "m")
    lam = np.asarray(lam, float)
    w = pair_weights(lam, c)
    dmin4 = _floors(c, margin) ** 4
    neg = float(np.sum(np.where(w < 0, -w, 0.0) / dmin4))
    pos = float(np.sum(np.where(w > 0, w, 0.0) / dmin4))
    shift = float(lam.sum()) * vf * T
    lower, upper = shift - neg * T, shift + pos * T
    mono = _monotone(w)
    integral = None
    if u_max is not None:
        integral, _ = _distance_integral(x0, c, T, u_max, vf, int(points))
        total = float(np.sum(np.abs(w)))
        if mono == "decreasing":
            upper = min(upper, shift - total * integral)
        elif mono == "increasing":
            lower = max(lower, shift + total * integral)
    return AttainableChange(tuple(lam.tolist()), lower, upper, max(neg, pos), mono, integral)


@dataclass(frozen=True)
class MemberCheck:
    """One member's test: is the needed ``Delta W`` inside the attainable interval?

    Attributes
    ----------
    needed : float
        ``W(x_T) - W(x0)`` [m].
    bounds : AttainableChange
        What the motion can supply.
    passes : bool
        ``bounds.lower <= needed <= bounds.upper``.
    """

    needed: float
    bounds: AttainableChange
    passes: bool


@dataclass(frozen=True)
class InvariantVerdict:
    """Necessary-condition verdict of the invariants on a state-to-state transfer.

    Returned by :func:`invariant_verdict`; ``"unreachable"`` is a proof, the
    other verdict proves nothing.

    Attributes
    ----------
    verdict : str
        ``"unreachable"`` (some necessary condition fails: a proof) or
        ``"reachable-not-excluded"`` (all pass: no proof of reachability).
    reason : str
        Which condition failed, with the numbers, or what passed.
    checks : tuple of MemberCheck
        The basis members, then the front-tail member (N > 2).
    min_distance_bound : float or None
        Smallest value of D(t) on [0, T] [m] (None without u_max); below the
        front-tail floor the gaps cannot stay clear.
    """

    verdict: str
    reason: str
    checks: tuple[MemberCheck, ...]
    min_distance_bound: float | None


def invariant_verdict(x0, x_target, T: float, coefficients, *, u_max: float | None = None,
                      margin: float = 0.0, vf: float = 0.0) -> InvariantVerdict:
    """Can ``x_target`` be reached from ``x0`` at time T? A necessary test by the invariants.

    Parameters
    ----------
    x0, x_target : array_like, shape (2N,)
        Initial and target states [m, m/s].
    T : float
        Transfer time [s], > 0.
    coefficients : RowCoefficients or Coefficients
        The row.
    u_max : float, optional
        Input bound [T/m] (limits the distances, hence the rates from below).
    margin : float
        Clearance [m] above contact every gap keeps, >= 0.
    vf : float
        Constant blood velocity [m/s].

    Returns
    -------
    InvariantVerdict
        ``"unreachable"`` with the failing member and its numbers, or
        ``"reachable-not-excluded"``.
    """
    c = RowCoefficients.of(coefficients)
    fam = input_free_family(c)
    members = list(fam.basis) + ([fam.front_tail] if c.n_robots > 2 else [])
    w0 = invariant_values(x0, c, np.array(members))
    wt = invariant_values(x_target, c, np.array(members))
    checks = []
    for lam, a, b in zip(members, w0, wt, strict=True):
        bnd = attainable_change(lam, x0, T, c, u_max=u_max, margin=margin, vf=vf)
        need = float(b - a)
        checks.append(MemberCheck(need, bnd, bnd.lower <= need <= bnd.upper))
    dmin = None
    if u_max is not None:
        _, dmin = _distance_integral(x0, c, T, u_max, vf, 2001)
        floor = float(_floors(c, margin)[0, -1])
        if dmin < floor:
            return InvariantVerdict(
                "unreachable", f"the front-tail distance bound D(t) falls to {dmin * 1e3:.4g} mm,"
                f" below its floor {floor * 1e3:.4g} mm: the gaps cannot stay clear",
                tuple(checks), dmin)
    for m, ch in enumerate(checks):
        if not ch.passes:
            name = f"basis member {m + 1}" if m < len(fam.basis) else "front-tail member"
            return InvariantVerdict(
                "unreachable", f"{name} ({ch.bounds.monotone}) needs Delta W = "
                f"{ch.needed * 1e3:.6g} mm, attainable [{ch.bounds.lower * 1e3:.6g}, "
                f"{ch.bounds.upper * 1e3:.6g}] mm in {T:.6g} s", tuple(checks), dmin)
    return InvariantVerdict("reachable-not-excluded", "every invariant's needed change is "
                            "inside its attainable interval", tuple(checks), dmin)
