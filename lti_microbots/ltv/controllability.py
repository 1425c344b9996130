"""Controllability of the two-robot LTV system along a reference (paper Section III).

* :func:`det_gamma_closed_form`: the determinant (13) of the Silverman-Meadows
  matrix, ``-4 chi1 / f^10 (4 chi1 chi3^2 - chi2 chi4 f^5 + 5 chi2 chi3 f' f^4)``;
  the numeric route is :func:`lti_microbots.ltv.system.silverman_meadows` on the jets
  of (8).
* :func:`check_conditions`: Proposition 1 (C1, C2, C3) with reasons.
* :func:`critical_gaps`: the constant gaps f* > 0 that solve (9).
* :func:`far_apart_analysis`: the e1 = e2 = 0 case (rank of (10), the
  uncontrollable direction, and the limit state (12) under a feedback).
* :func:`analyze_controllability`: all of it along a planned reference, plus
  finite-horizon and sliding-window Gramians.
* :func:`pointwise_controllability`: the pointwise part alone (C1-C3, det
  Gamma, rank), from the gap f(t): what is still known when the Gramian
  cannot be computed, or when there is no reference (identical robots).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..base.docstrings import Fragments
from ..base.errors import ComputationError, InputError, describe_times
from ..base.limits import check_window
from ..model.parameters import DOCS, Coefficients
from .linearization import ReferenceMatrices, input_matrix_jet, state_matrix_jet
from .silverman import silverman_meadows

if TYPE_CHECKING:  # the Gramians (python-control) load in analyze_controllability
    from .gramians import GramianResult, SlidingGramianResult

__all__ = [
    "det_gamma_closed_form",
    "det_gamma_scale",
    "Conditions",
    "check_conditions",
    "critical_gaps",
    "FarApart",
    "far_apart_analysis",
    "place_controllable",
    "ControllabilityResult",
    "analyze_controllability",
    "gamma_along",
    "PointwiseResult",
    "pointwise_controllability",
    "identical_robots",
]

#: Docstring fragments of the pointwise results (also the first fields of the full one) and of
#: the checks on a time grid.
_DOCS = Fragments(
    pointwise="""
    t : ndarray
        Sample times [s].
    det, det_closed_form : ndarray
        det Gamma(t) from the Silverman-Meadows recursion and from (13) (SI).
    rank : ndarray of int
        Numerical rank of Gamma(t) (row-scaled SVD).
    conditions : Conditions
        C1, C2, C3 of Proposition 1 with reasons.
    critical_gaps : list of float or str
        Constant gaps solving (9) [m] (:func:`critical_gaps`), or ``"all"``.""",
    on_grid="""
    coefficients : Coefficients
        Coefficients of (6).
    gap : TimeFunction
        The gap f(t) [m].
    t : array_like
        Time grid [s].""")


def det_gamma_closed_form(coefficients: Coefficients, f_jet: np.ndarray) -> np.ndarray:
    """det Gamma(t) by the closed form (13), from the jet ``[f, f']``.

    ``det Gamma = -4 chi1 / f^10 (4 chi1 chi3^2 - chi2 chi4 f^5 + 5 chi2 chi3 f' f^4)``.

    Parameters
    ----------
    coefficients : Coefficients
        Coefficients of (6) (chi1..chi4 of Proposition 1).
    f_jet : array_like, shape (>=2, N)
        f [m] and f' [m/s] at N times.

    Returns
    -------
    numpy.ndarray, shape (N,)
        det Gamma(t) (SI units); ``inf`` where a term overflows.

    Examples
    --------
    (13) by hand at ``f = 10 mm``, ``f' = 1 mm/s`` for chi = (1e-7, -12, -1, -2):
    ``-4e-7 / 1e-20 * (4e-7 - 2.4e-9 + 6e-10) = -1.5928e7``, and the numeric
    route (the Silverman-Meadows matrix of the jets of (8)) agrees:

    >>> import numpy as np
    >>> from lti_microbots.model.parameters import Coefficients
    >>> from lti_microbots.numerics.expressions import TimeFunction
    >>> from lti_microbots.ltv.controllability import det_gamma_closed_form
    >>> from lti_microbots.ltv.linearization import input_matrix_jet, state_matrix_jet
    >>> from lti_microbots.ltv.system import silverman_meadows
    >>> c = Coefficients(a=(1.0, 2.0), alpha=(3.0, 4.0), e=(1e-8, 2e-8))
    >>> f = TimeFunction.from_text("1e-2*(1 + 0.1*t)")
    >>> t = np.array([0.0, 1.0])
    >>> det = det_gamma_closed_form(c, f.jet(t, 1))
    >>> print(f"{det[0]:.5g}")
    -1.5928e+07
    >>> gamma = silverman_meadows(state_matrix_jet(c, f.jet(t, 3)), input_matrix_jet(c, 3, 2))
    >>> bool(np.allclose(np.linalg.det(gamma), det, rtol=1e-9))
    True
    """
    c = coefficients
    f, fd = np.asarray(f_jet[0], float), np.asarray(f_jet[1], float)
    c1, c2, c3, c4 = (np.float64(x) for x in c.chi)  # numpy floats: overflow gives inf,
    with np.errstate(all="ignore"):                     # not a Python OverflowError
        return -4.0 * c1 / f**10 * (4.0 * c1 * c3**2 - c2 * c4 * f**5
                                    + 5.0 * c2 * c3 * fd * f**4)


def critical_gaps(coefficients: Coefficients) -> list[float] | str:
    """Constant gaps f* > 0 [m] solving (9) (with f' = 0): ``chi2 chi4 f^5 = 4 chi1 chi3^2``.

    Parameters
    ----------
    coefficients : Coefficients
        Coefficients of (6).

    Returns
    -------
    list of float or "all"
        The positive real roots (at most one), or ``"all"`` when (9) holds for
        every constant gap (chi2 chi4 = 0 and chi1 chi3^2 = 0).
    """
    c1, c2, c3, c4 = coefficients.chi
    lhs, rhs = c2 * c4, 4.0 * c1 * c3**2
    if lhs == 0.0:
        return "all" if rhs == 0.0 else []
    ratio = rhs / lhs
    return [float(ratio ** 0.2)] if ratio > 0 else []


@dataclass(frozen=True)
class Conditions:
    """Proposition 1 along a time grid: ``satisfied[key]`` and a plain ``reasons[key]``.

    Attributes
    ----------
    satisfied : dict of str to bool
        ``"C1"``, ``"C2"``, ``"C3"``: whether each condition holds on the grid.
    reasons : dict of str to str
        The same keys: why, in words (with the times where C3 fails).
    """

    satisfied: dict
    reasons: dict

    @property
    def all(self) -> bool:
        """True when C1, C2 and C3 hold (the sufficient condition of Proposition 1)."""
        return all(self.satisfied.values())


@DOCS
def det_gamma_scale(coefficients: Coefficients, f_jet: np.ndarray) -> np.ndarray:
    """Size of the terms of (13) per sample, the yardstick for "det Gamma = 0".

    ``4 |chi1| / f^10 (4 |chi1| chi3^2 + |chi2 chi4| f^5 + 5 |chi2 chi3 f'| f^4)``: a
    determinant far below this is a cancellation of the terms (f solves (9)),
    whatever the units or the size of det itself.

    Parameters
    ----------
    %(gap_jet)s

    Returns
    -------
    numpy.ndarray, shape (N,)
        The scale (units of det Gamma), >= |det Gamma|.
    """
    c1, c2, c3, c4 = (abs(x) for x in coefficients.chi)
    f, fd = np.asarray(f_jet[0], float), np.abs(np.asarray(f_jet[1], float))
    return 4.0 * c1 / f**10 * (4.0 * c1 * c3**2 + c2 * c4 * f**5 + 5.0 * c2 * c3 * fd * f**4)


def _vanishing(det, scale, floor=None, rel_tol=1e-9):
    """Samples where det is negligible against ``scale`` or changes sign before the next one.

    ``scale`` is :func:`det_gamma_scale` (per sample); ``floor`` an optional
    absolute noise level of a numeric determinant (per sample). A test relative
    to ``max |det|`` would miss a determinant that vanishes *everywhere* (a
    constant gap f = f*, where det is rounding noise at every sample).
    """
    det = np.asarray(det, float)
    limit = rel_tol * np.asarray(scale, float)
    if floor is not None:
        limit = np.maximum(limit, floor)
    sign = np.sign(det)
    mask = (sign == 0) | (np.abs(det) <= limit)
    mask[:-1] |= sign[:-1] * sign[1:] < 0
    return mask


@_DOCS
def check_conditions(coefficients: Coefficients, gap, t, *, det=None, gamma=None) -> Conditions:
    """Check C1, C2, C3 of Proposition 1 on the grid ``t`` [s].

    Parameters
    ----------
    %(on_grid)s
    det : array_like, optional
        det Gamma at ``t`` (numeric); by default the closed form (13).
    gamma : array_like, shape (N, 4, 4), optional
        The Silverman-Meadows matrices ``det`` was computed from; their
        Hadamard bound sets the rounding-noise floor of a numeric ``det``.

    Returns
    -------
    Conditions
        C1, C2, C3 with reasons.

    Notes
    -----
    C3 fails at the samples where ``|det| <= 1e-9`` times the size of the
    terms of (13) (:func:`det_gamma_scale`), or below the rounding noise of
    the numeric determinant, or where det changes sign before the next sample.

    Examples
    --------
    At the critical constant gap f* of (9), det Gamma of (13) vanishes and C3
    fails; 1 % away from it, C3 holds:

    >>> import numpy as np
    >>> from lti_microbots.model.parameters import Coefficients
    >>> from lti_microbots.numerics.expressions import TimeFunction
    >>> from lti_microbots.ltv.controllability import check_conditions, critical_gaps
    >>> c = Coefficients(a=(1.0, 2.0), alpha=(3.0, 4.0), e=(1e-8, 2e-8))
    >>> (fstar,) = critical_gaps(c)
    >>> t = np.linspace(0.0, 1.0, 11)
    >>> check_conditions(c, TimeFunction.from_text(repr(fstar)), t).satisfied
    {'C1': True, 'C2': True, 'C3': False}
    >>> check_conditions(c, TimeFunction.from_text(repr(1.01 * fstar)), t).all
    True
    """
    c = coefficients
    t = np.atleast_1d(np.asarray(t, float))
    sat, why = {}, {}
    sat["C1"] = (c.e[0], c.e[1]) != (0.0, 0.0)
    why["C1"] = ("robots interact (e1, e2) != (0, 0)" if sat["C1"] else
                 "e1 = e2 = 0: the robots are too far apart to interact, the velocities and "
                 "one combination of positions are controllable, one direction is not (10)")
    diff_a, diff_alpha = c.a[0] != c.a[1], c.alpha[0] != c.alpha[1]
    sat["C2"] = diff_a or diff_alpha
    if sat["C2"]:
        parts = [p for p, ok in (("a1 != a2", diff_a), ("alpha1 != alpha2", diff_alpha)) if ok]
        why["C2"] = "robots differ: " + " and ".join(parts)
    else:
        why["C2"] = (f"identical robots: a1 = a2 = {c.a[0]:.6g} 1/s and alpha1 = alpha2 = "
                     f"{c.alpha[0]:.6g}, so chi2 = chi3 = chi4 = 0 and det Gamma = 0")
    f_jet = gap.jet(t, 1)
    if det is None:
        det = det_gamma_closed_form(c, f_jet)
    floor = None
    if gamma is not None:
        hadamard = np.prod(np.linalg.norm(np.asarray(gamma, float), axis=-2), axis=-1)
        floor = 1e2 * np.finfo(float).eps * hadamard
    mask = _vanishing(det, det_gamma_scale(c, f_jet), floor)
    sat["C3"] = bool(not mask.any())
    if sat["C3"]:
        why["C3"] = (f"det Gamma(t) != 0 on [{t[0]:.4g}, {t[-1]:.4g}] s "
                     f"(min |det| = {np.min(np.abs(det)):.4g})")
    else:
        why["C3"] = (f"f(t) solves (9) (det Gamma = 0) at {describe_times(t, mask)}")
    return Conditions(sat, why)


@dataclass(frozen=True)
class FarApart:
    """The far-apart case e1 = e2 = 0 (C1 fails), an LTI system.

    Attributes
    ----------
    A, B : ndarray
        The constant (8) with e = 0.
    gamma : ndarray
        The controllability matrix (10).
    rank : int
        Its rank (3 when a, alpha are nonzero).
    uncontrollable : ndarray, shape (4,)
        Left null vector w of Gamma, normalized: ``w^T x`` is conserved by
        every input, here ``a1 alpha2 p1 - a2 alpha1 p2 + alpha2 v1 - alpha1 v2``.
    """

    A: np.ndarray
    B: np.ndarray
    gamma: np.ndarray
    rank: int
    uncontrollable: np.ndarray

    def limit_state(self, K, x0) -> np.ndarray:
        """Limit (12) of ``x' = (A - B K) x`` from ``x0`` when A - BK has one 0 pole.

        ``x_inf = v (w^T x0) / (w^T v)`` with v the right null vector of A - BK.
        """
        K = np.atleast_2d(np.asarray(K, float))
        acl = self.A - self.B @ K
        vals, vecs = np.linalg.eig(acl)
        i = int(np.argmin(np.abs(vals)))
        v = np.real(vecs[:, i])
        w = self.uncontrollable
        return v * (w @ np.asarray(x0, float)) / (w @ v)


def far_apart_analysis(coefficients: Coefficients) -> FarApart:
    """Controllability of (8) with e1 = e2 = 0 (C1 fails): rank of (10) and the lost direction.

    Parameters
    ----------
    coefficients : Coefficients
        Coefficients of (6); only a and alpha are used (e is taken as 0).

    Returns
    -------
    FarApart
        The LTI pair (A, B), the matrix (10), its rank and the conserved
        combination of the state.
    """
    a1, a2 = coefficients.a
    al1, al2 = coefficients.alpha
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [0, 0, -a1, 0], [0, 0, 0, -a2]], float)
    B = np.array([[0.0], [0.0], [al1], [al2]])
    gamma = np.hstack([np.linalg.matrix_power(A, i) @ B for i in range(4)])
    rank = int(_rank(gamma))
    w = np.array([a1 * al2, -a2 * al1, al2, -al1])
    return FarApart(A, B, gamma, rank, w / np.linalg.norm(w))


def place_controllable(A, B, poles) -> np.ndarray:
    """State feedback K placing the controllable part of (A, B) at ``poles``.

    The uncontrollable modes are left where they are (for (10), the 0
    eigenvalue), so ``len(poles)`` must equal the controllable dimension.

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix.
    B : array_like, shape (n, m)
        Input matrix.
    poles : sequence of complex
        Closed-loop poles [1/s] of the controllable part.

    Returns
    -------
    numpy.ndarray, shape (m, n)
        K such that the controllable part of ``A - B K`` has ``poles``.

    Raises
    ------
    InputError
        If ``len(poles)`` is not the dimension of the controllable subspace.
    """
    A, B = np.asarray(A, float), np.asarray(B, float)
    n = A.shape[0]
    gamma = np.hstack([np.linalg.matrix_power(A, i) @ B for i in range(n)])
    u, s, _ = np.linalg.svd(gamma)
    r = int(np.sum(s > 1e-10 * s[0]))
    if len(poles) != r:
        raise InputError("len(poles)", len(poles),
                         f"must equal the dimension {r} of the controllable part")
    q = u  # orthonormal; first r columns span the controllable subspace
    abar, bbar = q.T @ A @ q, q.T @ B
    from scipy.signal import place_poles

    kc = place_poles(abar[:r, :r], bbar[:r], poles).gain_matrix
    return np.hstack([kc, np.zeros((B.shape[1], n - r))]) @ q.T


def gamma_along(reference, t) -> np.ndarray:
    """Silverman-Meadows matrix Gamma(t) of (8) along ``reference``.

    Parameters
    ----------
    reference : Reference
        A planned reference (its coefficients and gap f(t) fix (8)).
    t : array_like, shape (N,)
        Times [s].

    Returns
    -------
    numpy.ndarray, shape (N, 4, 4)
        Gamma(t) (SI units).
    """
    return _gamma(reference.coefficients, reference.gap, np.atleast_1d(np.asarray(t, float)))


def _gamma(c: Coefficients, gap, t: np.ndarray) -> np.ndarray:
    """Gamma(t) of (8) for the gap f(t), shape (N, 4, 4), from the jets of order 3 of f."""
    return silverman_meadows(state_matrix_jet(c, gap.jet(t, 3)), input_matrix_jet(c, 3, t.size))


def identical_robots(coefficients: Coefficients) -> bool:
    """True when a1 = a2 and alpha1 = alpha2 (C2 fails: the gap does not feel u).

    Parameters
    ----------
    coefficients : Coefficients
        Coefficients of (6); only ``a`` and ``alpha`` are read.

    Returns
    -------
    bool
        Whether the two robots respond identically to the input.
    """
    c = coefficients
    return c.a[0] == c.a[1] and c.alpha[0] == c.alpha[1]


@dataclass(frozen=True)
@_DOCS
class PointwiseResult:
    """The pointwise part of Proposition 1 on a time grid (no Gramian).

    Attributes
    ----------
    %(pointwise)s
    """

    t: np.ndarray
    det: np.ndarray
    det_closed_form: np.ndarray
    rank: np.ndarray
    conditions: Conditions
    critical_gaps: list | str


@_DOCS
def pointwise_controllability(coefficients: Coefficients, gap, t) -> PointwiseResult:
    """C1-C3, det Gamma (recursion and (13)) and rank Gamma(t) from the gap alone.

    Gamma(t) of (8) depends on the reference only through f(t) and its
    derivatives (the linearization (8) is a function of the gap), so this
    needs no planned reference: it answers for identical robots, where
    Lemma 1 has none, and when the Gramian of :func:`analyze_controllability`
    overflows.

    Parameters
    ----------
    %(on_grid)s

    Returns
    -------
    PointwiseResult
        det Gamma from the recursion and from (13), rank Gamma(t), C1-C3 and
        the critical gaps of (9).
    """
    c = coefficients
    t = np.atleast_1d(np.asarray(t, float))
    with np.errstate(all="ignore"):
        gamma = _gamma(c, gap, t)
        det = np.linalg.det(gamma)
        det_cf = det_gamma_closed_form(c, gap.jet(t, 1))
        conditions = check_conditions(c, gap, t, det=det, gamma=gamma)
        rank = _rank(gamma)
    return PointwiseResult(t, det, det_cf, rank, conditions, critical_gaps(c))


@dataclass(frozen=True)
@_DOCS
class ControllabilityResult(PointwiseResult):
    """Everything ``lti-microbots controllability`` reports: the pointwise part and the Gramians.

    Attributes
    ----------
    %(pointwise)s
    gramian : GramianResult or None
        Over the whole horizon (state in SI units unless ``scaling``), with
        the resolution of each eigenvalue.
    window : float
        Sliding window [s].
    sliding_t, sliding_eigenvalues, sliding_condition : ndarray
        Window start times, eigenvalues (ascending) and condition numbers
        (``nan`` where not resolved).
    scaling : tuple of 4 floats or None
        State scales the Gramians were computed in [m, m, m/s, m/s] (None: SI).
    far_apart : FarApart or None
        The e1 = e2 = 0 analysis when C1 fails, else None.
    notes : tuple of str
        Remarks attached to the result (empty unless a caller adds some).
    sliding : SlidingGramianResult or None
        The sliding windows with their resolution.
    """

    gramian: GramianResult | None
    window: float
    sliding_t: np.ndarray
    sliding_eigenvalues: np.ndarray
    sliding_condition: np.ndarray
    scaling: tuple | None = None
    far_apart: FarApart | None = None
    notes: tuple = field(default=())
    sliding: SlidingGramianResult | None = None


def _equilibrate(gamma, sweeps: int = 30):
    """Two-sided diagonal scaling of ``gamma`` (..., n, n) to rows and columns of unit 2-norm.

    The columns of Gamma(t) scale like a_i^k (eight orders of magnitude along
    sim2) and its rows mix positions and velocities: scaling the rows only
    leaves singular values far below any fixed threshold although det Gamma
    is far from zero. Zero rows or columns stay zero.
    """
    x = np.array(gamma, dtype=float)
    for _ in range(sweeps):
        r = np.linalg.norm(x, axis=-1, keepdims=True)
        x = x / np.where(r > 0, r, 1.0)
        col = np.linalg.norm(x, axis=-2, keepdims=True)
        x = x / np.where(col > 0, col, 1.0)
    return x


def _rank(gamma, rel_tol: float = 1e-10):
    """Numerical rank of Gamma(t) (batched): singular values of the equilibrated matrix."""
    s = np.linalg.svd(_equilibrate(gamma), compute_uv=False)
    top = np.where(s[..., :1] > 0, s[..., :1], 1.0)
    return np.sum(s > rel_tol * top, axis=-1)


def analyze_controllability(reference, points: int = 501, *, window=None,
                            scaling=None, sliding_points: int = 41,
                            ivp_method: str = "LSODA", rtol: float = 1e-13,
                            sliding_rtol: float = 1e-10) -> ControllabilityResult:
    """Proposition 1, Silverman-Meadows and Gramians along ``reference`` on [0, duration].

    Parameters
    ----------
    reference : Reference
        A planned reference (:func:`lti_microbots.planning.trajectory.plan_reference`).
    points : int
        Samples of det Gamma on [0, duration].
    window : float, optional
        Sliding Gramian window [s], default duration / 10.
    scaling : sequence of 4 floats, optional
        State scales for the Gramians (e.g. ``[1e-3] * 4``: mm and mm/s).
    sliding_points : int
        Number of sliding windows (one window when ``window = duration``).
    ivp_method, rtol : optional
        Integrator and tolerance of the whole-horizon Gramian (factored, see
        :mod:`lti_microbots.ltv.gramians`; each eigenvalue comes with its
        resolution). The default is the implicit LSODA at ``1e-13``: (8) is
        stiff (drag modes ``-a_i`` of a few hundred 1/s) and, along sim1 and
        the blood design, has an unstable mode that stretches the Gramian over
        14 decades; at ``1e-12`` LSODA leaves the smallest eigenvalue of sim1
        unresolved (it says so), at ``1e-13`` it resolves it.
    sliding_rtol : optional
        Tolerance of the sliding windows (each integrated on its own, with
        ``ivp_method``).

    Returns
    -------
    ControllabilityResult
        det Gamma (recursion and (13)), rank, C1-C3, the whole-horizon and
        the sliding Gramians.

    Raises
    ------
    InputError
        ``points < 2`` or a window outside ``(0, duration]``.
    ComputationError
        If a Gramian cannot be integrated (e.g. it overflows along a gap with
        a violently unstable linearization, as near a critical gap); its
        ``partial`` is the :class:`PointwiseResult` (det Gamma, rank, C1-C3).
    """
    if isinstance(points, bool) or not isinstance(points, (int, np.integer)) or points < 2:
        raise InputError("points", points, "must be an integer >= 2")
    if (isinstance(sliding_points, bool) or not isinstance(sliding_points, (int, np.integer))
            or sliding_points < 1):
        raise InputError("sliding_points", sliding_points, "must be an integer >= 1")
    T = reference.duration
    window = T / 10 if window is None else float(window)
    if not (np.isfinite(window) and 0 < window <= T):
        raise InputError("window", window, f"must be in (0, duration = {T:.6g}]", "s")
    check_window(window, duration=T)
    c = reference.coefficients
    t = np.linspace(0.0, T, int(points))
    gamma = gamma_along(reference, t)
    from .gramians import controllability_gramian, sliding_gramian

    det = np.linalg.det(gamma)
    det_cf = det_gamma_closed_form(c, reference.gap.jet(t, 1))
    conditions = check_conditions(c, reference.gap, t, det=det, gamma=gamma)
    sys = ReferenceMatrices(reference)  # the Gramians' matrices; no python-control block
    span = T - window
    if span <= 1e-12 * T or sliding_points == 1:
        starts = np.array([0.0])
    else:
        starts = np.linspace(0.0, span, int(sliding_points))
    frozen = state_matrix_jet(c, reference.gap.jet(t, 0))[0]
    growth = float(np.max(np.real(np.linalg.eigvals(frozen))))
    how = (f"the frozen-time A(t) of (8) has eigenvalues up to {growth:.4g} 1/s, "
           f"i.e. growth like exp({growth * T:.3g}) over the horizon")
    rank = _rank(gamma)
    pointwise = PointwiseResult(t, det, det_cf, rank, conditions, critical_gaps(c))
    if growth * T > 300.0:  # the Gramian grows like exp(2 growth T): beyond double range
        raise ComputationError(
            f"the controllability Gramian of (8) on [0, {T:.6g}] s overflows double precision: "
            + how + "; the pointwise answer (det Gamma, C1-C3) is in the error's `partial`",
            partial=pointwise)
    try:
        gram = controllability_gramian(sys, 0.0, T, scaling=scaling, rtol=rtol,
                                       ivp_method=ivp_method)
        sl = sliding_gramian(sys, starts, window=window, scaling=scaling, t_end=T,
                             rtol=sliding_rtol, ivp_method=ivp_method)
    except ComputationError as exc:
        raise ComputationError(
            f"the controllability Gramian of (8) on [0, {T:.6g}] s could not be computed "
            f"({exc}); " + how + "; the pointwise answer (det Gamma, C1-C3) is in the error's "
            "`partial`", partial=pointwise) from None
    far = far_apart_analysis(c) if not conditions.satisfied["C1"] else None
    return ControllabilityResult(
        t, det, det_cf, rank, conditions, critical_gaps(c), gram, window,
        np.asarray(sl.t), sl.eigenvalues, sl.condition_numbers,
        None if scaling is None else tuple(scaling), far, sliding=sl)
