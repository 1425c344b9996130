"""Finite-horizon Gramians of linear time-varying systems, right by construction.

For ``x' = A(t) x + B(t) u``, ``y = C(t) x`` with transition matrix
``Phi(t, s)`` (see :class:`lti_microbots.ltv.system.LTVSystem`), on ``[t0, t1]``:

* reachability Gramian (referred to the *final* time ``t1``)::

      W_r(t0, t1) = int_{t0}^{t1} Phi(t1, s) B(s) B(s)^T Phi(t1, s)^T ds

  the state reachable from ``x(t0) = 0`` with unit input energy is the
  ellipsoid ``x^T W_r^{-1} x <= 1``;
* controllability Gramian (referred to the *initial* time ``t0``)::

      W_c(t0, t1) = Phi(t0, t1) W_r(t0, t1) Phi(t0, t1)^T

* observability Gramian (referred to ``t0``) and reconstructibility Gramian
  (referred to ``t1``)::

      M_o(t0, t1) = int_{t0}^{t1} Phi(s, t0)^T C^T C Phi(s, t0) ds
      M_r(t0, t1) = Phi(t0, t1)^T M_o Phi(t0, t1)

Method: a square-root (factored) form
-------------------------------------
Every Gramian is computed as ``G = L L^T`` from a factor ``L`` (``n`` rows)
and never as a matrix that an integrator could push out of the cone of
positive semidefinite matrices:

1. one pass of ``scipy.integrate.solve_ivp`` (dense output) for the
   transition matrix: ``Z(s) = Phi(t1, s)`` backwards from ``t1``
   (``dZ/ds = -Z A``) for the controllability kinds, ``X(s) = Phi(s, t0)``
   forwards from ``t0`` (``dX/ds = A X``) for the observability kinds;
2. composite Gauss-Legendre quadrature (8 nodes per panel) of the integrand
   on panels that contain the solver's steps, bisected where the 8-node and
   4-node rules of a panel differ by more than ``rtol / 100`` relative; the
   columns of ``L`` are ``sqrt(w_k) Z(s_k) B(s_k)`` (or
   ``sqrt(w_k) X(s_k)^T C(s_k)^T``);
3. ``W_c = Z(t0)^-1 L (Z(t0)^-1 L)^T`` and ``M_r`` likewise, so they stay
   factored too.

The eigenvalues are the squared singular values of ``L`` (from a QR
factorization of ``L^T``): never negative.

Resolution (how many digits each eigenvalue has)
------------------------------------------------
Each eigenvalue ``lambda_i = s_i^2`` gets an error bound

    Delta_i = |lambda_i - lambda'_i| + 2 s_i delta + delta^2

* ``lambda'_i``: the same eigenvalue from a second pass at ``10 rtol`` (a
  measured tolerance-proportionality check, eigenvalue by eigenvalue, so an
  error along the dominant direction does not swamp the small ones);
* ``delta``: a floor on the factor's error (2-norm), the sum of what ``rtol``
  itself promises (``rtol ||L||_F``), the quadrature (per panel, half the
  relative difference of the two rules times the panel's part of
  ``||L||_F``) and rounding (``4 n eps ||L||_F``); ``2 s_i delta + delta^2``
  is Weyl's inequality for singular values perturbed by ``delta``.

Eigenvalue ``i`` is *resolved* when ``Delta_i <= lambda_i / 10`` (at least
one digit), with ``digits_i = log10(lambda_i / Delta_i)`` digits. The
Gramian "resolves ``digits`` digits" (those of its largest eigenvalue). The
condition number is a number only when every eigenvalue is resolved;
otherwise it is "not resolved (at least ``(lambda_max - Delta_max) /
(lambda_min + Delta_min)``)". Reports, JSON (``null`` for an unresolved
eigenvalue) and :func:`lti_microbots.ltv.steering.minimum_energy_input` take their verdicts from
these figures.

Units: with state ``x_i`` in ``[x_i]``, inputs in ``[u]`` and outputs in
``[y]``, ``W_ij`` is in ``[x_i][x_j] / ([u]^2 s)`` and ``M_ij`` in
``[y]^2 s / ([x_i][x_j])``.

Scaling
-------
``scaling = s`` (one positive number per state, in the state's units)
computes the Gramian of the *scaled* state ``x_s = diag(1/s) x``, i.e. of
``(S^-1 A S, S^-1 B, C S)`` with ``S = diag(s)``: ``W_s = S^-1 W S^-1`` for
the controllability kinds, ``M_s = S M S`` for the observability kinds. The
integration runs in the scaled coordinates (the tolerances act on the
scaled entries). Eigenvalues, condition numbers and resolution are those of
the scaled Gramian.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np

from ..base.deprecation import keyword_only_since
from ..base.errors import ComputationError, InputError
from .system import LTVSystem, _check_method, _default_atol, _solve

__all__ = [
    "GramianResult",
    "SlidingGramianResult",
    "SingularGramianError",
    "RESOLVED_FRACTION",
    "controllability_gramian",
    "observability_gramian",
    "sliding_gramian",
    "format_condition",
]
# MinimumEnergyInput and minimum_energy_input: lti_microbots.ltv.steering (which builds on this
# module; this module does not import it, so there is no cycle)

_CTRB_KINDS = ("reachability", "controllability")
_OBSV_KINDS = ("observability", "reconstructibility")

#: An eigenvalue is resolved when its error bound is at most this fraction of it (one digit).
RESOLVED_FRACTION = 0.1
#: Factor between the main integration tolerance and that of the check pass.
CHECK_FACTOR = 10.0
_NODES = 8
_GL8 = np.polynomial.legendre.leggauss(8)
_GL4 = np.polynomial.legendre.leggauss(4)
_EPS = np.finfo(float).eps


def _frozen(arr) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.setflags(write=False)
    return arr


def format_condition(condition, at_least) -> str:
    """``"3.1e+05"`` for a resolved condition number, else ``"not resolved (at least X)"``.

    Parameters
    ----------
    condition : float or None
        The condition number of a Gramian (None or inf when not resolved).
    at_least : float
        Its lower bound, from the resolved eigenvalues.

    Returns
    -------
    str
        The text for a report.
    """
    if condition is not None and math.isfinite(condition):
        return f"{condition:.3g}"
    return f"not resolved (at least {at_least:.2g})"


# ----------------------------------------------------------------------------
# Results
# ----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class GramianResult:
    """A finite-horizon Gramian ``W = L L^T``, its spectrum and how well it is resolved.

    Attributes
    ----------
    t0, t1 : float
        Horizon [s].
    W : numpy.ndarray, shape (n, n)
        The Gramian (scaled coordinates if ``scaling`` is set), symmetric
        positive semidefinite by construction.
    eigenvalues : numpy.ndarray, shape (n,)
        Eigenvalues of ``W``, ascending, ``>= 0`` (squared singular values of
        the factor). Unresolved ones are the computed values, not to be
        read as numbers: see ``resolved``.
    condition_number : float or None
        ``eigenvalues[-1] / eigenvalues[0]`` when every eigenvalue is
        resolved, else ``None`` (never ``inf``).
    kind : str
        ``"reachability"``, ``"controllability"``, ``"observability"`` or
        ``"reconstructibility"`` (see the module docstring).
    scaling : numpy.ndarray or None
        State scales ``s`` used.
    factor : numpy.ndarray, shape (n, n)
        Triangular-orthogonal square root ``F = U diag(sqrt(eigenvalues))``
        (ascending order), ``W = F F^T``.
    eigenvalue_error : numpy.ndarray, shape (n,)
        Bound ``Delta_i`` on the error of each eigenvalue (same units).
    resolved : numpy.ndarray of bool, shape (n,)
        ``Delta_i <= RESOLVED_FRACTION * eigenvalue_i``.
    eigenvalue_digits : numpy.ndarray, shape (n,)
        ``log10(eigenvalue_i / Delta_i)`` (``0`` when not positive).
    digits : float
        Digits the Gramian resolves: those of its largest eigenvalue.
    factor_error : float
        The floor ``delta`` on the 2-norm error of the factor ``L`` (the
        module docstring; the measured change against the check pass is in
        ``eigenvalue_error``).
    condition_at_least : float
        Lower bound of the condition number implied by the error bounds
        (equal to ``condition_number`` up to the bounds when resolved).
    rtol : float
        Relative tolerance of the integration.
    """

    t0: float
    t1: float
    W: np.ndarray
    eigenvalues: np.ndarray
    condition_number: float | None
    kind: str
    scaling: np.ndarray | None
    factor: np.ndarray
    eigenvalue_error: np.ndarray
    resolved: np.ndarray
    eigenvalue_digits: np.ndarray
    digits: float
    factor_error: float
    condition_at_least: float
    rtol: float

    @property
    def all_resolved(self) -> bool:
        """True when every eigenvalue is resolved (the Gramian is numerically definite)."""
        return bool(np.all(self.resolved))

    @property
    def resolved_eigenvalues(self) -> list:
        """Eigenvalues ascending, ``None`` for the unresolved ones (what JSON shows)."""
        return [float(v) if ok else None for v, ok in zip(self.eigenvalues, self.resolved,
                                                          strict=True)]

    @property
    def eigenvalue_upper_bounds(self) -> np.ndarray:
        """``eigenvalue_i + Delta_i``: what an unresolved eigenvalue is at most."""
        return self.eigenvalues + self.eigenvalue_error

    def condition_text(self) -> str:
        """Condition number as a number, or ``"not resolved (at least X)"``."""
        return format_condition(self.condition_number, self.condition_at_least)

    def eigenvalue_texts(self, fmt: str = ".4g") -> list[str]:
        """Each eigenvalue as a number, or ``"not resolved (< bound)"``."""
        return [format(v, fmt) if ok else f"not resolved (< {v + d:.2g})"
                for v, d, ok in zip(self.eigenvalues, self.eigenvalue_error, self.resolved,
                                    strict=True)]


@dataclass(frozen=True, eq=False)
class SlidingGramianResult:
    """Gramians over sliding windows ``[t, t + window]`` (each one a :class:`GramianResult`).

    Attributes
    ----------
    t : numpy.ndarray, shape (N,)
        Window start times [s].
    window : float
        Window length [s].
    W : numpy.ndarray, shape (N, n, n)
        Gramian of each window.
    eigenvalues : numpy.ndarray, shape (N, n)
        Ascending eigenvalues of each ``W`` (``>= 0``).
    condition_numbers : numpy.ndarray, shape (N,)
        Resolved condition numbers, ``nan`` where not resolved.
    condition_at_least : numpy.ndarray, shape (N,)
        Lower bounds of the condition numbers.
    resolved : numpy.ndarray of bool, shape (N, n)
        Which eigenvalues are resolved.
    digits : numpy.ndarray, shape (N,)
        Digits resolved per window.
    kind : str
        ``"reachability"`` or ``"controllability"``.
    scaling : numpy.ndarray or None
        State scales used.
    windows : tuple of GramianResult
        The per-window results.
    passes : int
        Number of integration passes (two per window: main and check).
    """

    t: np.ndarray
    window: float
    W: np.ndarray
    eigenvalues: np.ndarray
    condition_numbers: np.ndarray
    condition_at_least: np.ndarray
    resolved: np.ndarray
    digits: np.ndarray
    kind: str
    scaling: np.ndarray | None
    windows: tuple
    passes: int


class SingularGramianError(ComputationError):
    """The Gramian is singular or not resolved; ``result`` (also ``partial``) holds it.

    Parameters
    ----------
    message : str
        What is singular or unresolved, and why.
    result : GramianResult
        The Gramian that was computed, with the resolution of each eigenvalue.
    """

    def __init__(self, message: str, result: GramianResult):
        super().__init__(message, partial=result)
        self.result = result


# ----------------------------------------------------------------------------
# Scaled matrices
# ----------------------------------------------------------------------------


def _as_ltv(sys) -> LTVSystem:
    if isinstance(sys, LTVSystem):
        return sys
    if isinstance(sys, control.StateSpace):
        return LTVSystem.from_lti(sys)
    raise InputError("sys", type(sys).__name__, "must be an LTVSystem or a control.StateSpace")


def _scales(sys: LTVSystem, scaling) -> np.ndarray | None:
    if scaling is None:
        return None
    s = np.asarray(scaling, dtype=float).reshape(-1)
    if s.size != sys.nstates:
        raise InputError("scaling", s.shape, f"must have {sys.nstates} entries (one per state)")
    if not np.all(np.isfinite(s) & (s > 0)):
        raise InputError("scaling", s.tolist(), "must be finite and > 0")
    return s


def _scaled(sys: LTVSystem, s: np.ndarray | None):
    """Scalar-time ``A_s`` and batched ``B_s(t)``, ``C_s(t)`` of ``x_s = diag(1/s) x``."""
    r = np.ones(sys.nstates) if s is None else 1.0 / s
    sv = np.ones(sys.nstates) if s is None else s
    if sys._A_const is not None:
        A_c = sys._A_const * (r[:, None] * sv[None, :])

        def A_s(t):
            return A_c
    else:
        fac = r[:, None] * sv[None, :]

        def A_s(t):
            return sys._A_at(t) * fac

    def B_s(t):  # (K, n, m)
        return sys.B(np.atleast_1d(t)) * r[None, :, None]

    def C_s(t):  # (K, p, n)
        return sys.C(np.atleast_1d(t)) * sv[None, None, :]

    return A_s, B_s, C_s


def _check_horizon(t0, t1):
    t0, t1 = float(t0), float(t1)
    if not (np.isfinite(t0) and np.isfinite(t1)) or t1 <= t0:
        raise InputError("t1", t1, f"must be finite and > t0 = {t0:.6g}", "s")
    return t0, t1


def _check_rtol(rtol) -> float:
    rtol = float(rtol)
    if not (np.isfinite(rtol) and 1e-14 <= rtol <= 1e-3):
        raise InputError("rtol", rtol, "must be in [1e-14, 1e-3]")
    return rtol


# ----------------------------------------------------------------------------
# The factored computation
# ----------------------------------------------------------------------------


def _transition_pass(A_f, n, t_from, t_to, rtol, method, *, left):
    """Dense transition matrices from the identity at ``t_from`` to ``t_to``.

    ``left=True``: ``Z(s) = Phi(t_from, s)``, ``dZ/ds = -Z A(s)``;
    ``left=False``: ``X(s) = Phi(s, t_from)``, ``dX/ds = A(s) X``.
    """
    eye = np.eye(n)
    if left:
        def rhs(t, y):
            return -(y.reshape(n, n) @ A_f(t)).ravel()

        def jac(t, y):
            return -np.kron(eye, A_f(t).T)
    else:
        def rhs(t, y):
            return (A_f(t) @ y.reshape(n, n)).ravel()

        def jac(t, y):
            return np.kron(A_f(t), eye)

    return _solve(rhs, t_from, t_to, eye.ravel(), rtol, _default_atol(rtol), dense=True,
                  method=method, jac=jac)


def _nodes(edges, rule):
    x, w = rule
    a, b = edges[:-1, None], edges[1:, None]
    half = 0.5 * (b - a)
    return (half * x[None, :] + 0.5 * (a + b)).ravel(), (half * w[None, :]).ravel()


class _Integrand:
    """Columns ``g(s)`` of the Gramian integrand ``g g^T`` from a dense transition pass."""

    def __init__(self, res, F_f, n, left):
        self.res, self.F_f, self.n, self.left = res, F_f, n, left

    def __call__(self, s):
        n = self.n
        Y = np.moveaxis(np.asarray(self.res.sol(s)).reshape(n, n, -1), -1, 0)  # (K, n, n)
        F = self.F_f(s)
        if self.left:  # Z(s) B(s): (K, n, m)
            return Y @ F
        return np.swapaxes(F @ Y, -1, -2)  # (C X)^T: (K, n, p)


def _factor(g, edges, rule):
    """Factor ``L`` (n, K*m) of the composite rule on ``edges`` and per-panel pieces."""
    s, w = _nodes(edges, rule)
    G = g(s) * np.sqrt(w)[:, None, None]  # (K, n, m)
    P, q = edges.size - 1, rule[0].size
    G = G.reshape(P, q, G.shape[1], G.shape[2])
    return np.moveaxis(G, 1, 2).reshape(P, G.shape[2], q * G.shape[3])  # (P, n, q*m)


def _panel_quadrature(g, t0, t1, mesh, rtol, max_rounds=12, max_panels=20000):
    """Adaptive composite Gauss-Legendre: returns ``(edges, L8 panels, quadrature delta)``.

    Panels whose 8- and 4-node rules differ by more than ``max(rtol / 100, 64 eps)``
    (relative) are bisected, at most ``max_rounds`` times and up to ``max_panels``.
    """
    edges = np.unique(np.concatenate([np.clip(mesh, t0, t1), np.linspace(t0, t1, 33)]))
    tol = max(1e-2 * rtol, 64 * _EPS)
    for round_ in range(max_rounds + 1):
        L8 = _factor(g, edges, _GL8)
        L4 = _factor(g, edges, _GL4)
        W8 = L8 @ np.swapaxes(L8, -1, -2)
        W4 = L4 @ np.swapaxes(L4, -1, -2)
        size = np.linalg.norm(W8, 2, axis=(-2, -1))
        err = np.linalg.norm(W8 - W4, 2, axis=(-2, -1))
        rel = np.where(size > 0, err / np.where(size > 0, size, 1.0), 0.0)
        bad = rel > tol
        if not bad.any() or round_ == max_rounds or edges.size + bad.sum() > max_panels:
            break
        mids = 0.5 * (edges[:-1] + edges[1:])[bad]
        edges = np.unique(np.concatenate([edges, mids]))
    panel_norm = np.linalg.norm(L8, axis=(-2, -1))  # Frobenius of each panel's factor
    delta_q = float(np.sqrt(np.sum((0.5 * rel * panel_norm) ** 2)))
    return edges, L8, delta_q


def _flat(panels):
    return np.moveaxis(panels, 0, 1).reshape(panels.shape[1], -1)


def _svd(L):
    """Ascending singular values and left singular vectors of the wide factor ``L``."""
    n = L.shape[0]
    R = np.linalg.qr(L.T, mode="r") if L.shape[1] > n else L.T
    U, sv, _ = np.linalg.svd(R.T)
    sv = np.concatenate([sv, np.zeros(n - sv.size)]) if sv.size < n else sv
    U = U[:, :n]
    order = np.argsort(sv)
    return sv[order], U[:, order]


def _gramian_from_factor(L, delta, t0, t1, kind, s, rtol, *, measured=None) -> GramianResult:
    """SVD of the factor, eigenvalues, error bounds and the verdicts.

    ``delta``: error floor of the factor (2-norm); ``measured``: per-eigenvalue
    change against the check pass, added to the Weyl term of ``delta``.
    """
    n = L.shape[0]
    sv, U = _svd(L)
    ev = sv**2
    delta = max(float(delta), 4.0 * n * _EPS * float(np.linalg.norm(L)))
    err = 2.0 * sv * delta + delta**2
    if measured is not None:
        err = err + measured
    with np.errstate(divide="ignore", invalid="ignore"):
        digits = np.where(ev > 0, np.log10(np.where(ev > 0, ev, 1.0) / err), 0.0)
    digits = np.maximum(digits, 0.0)
    resolved = err <= RESOLVED_FRACTION * ev
    top = float(ev[-1])
    lower = max((top - err[-1]) / (ev[0] + err[0]), 1.0) if ev[0] + err[0] > 0 else 1.0
    cond = float(top / ev[0]) if resolved.all() and ev[0] > 0 else None
    F = U * sv[None, :]
    W = F @ F.T
    W = 0.5 * (W + W.T)
    return GramianResult(
        t0=float(t0), t1=float(t1), W=_frozen(W), eigenvalues=_frozen(ev),
        condition_number=cond, kind=kind, scaling=None if s is None else _frozen(s),
        factor=_frozen(F), eigenvalue_error=_frozen(err), resolved=_frozen(resolved).astype(bool),
        eigenvalue_digits=_frozen(digits), digits=float(digits[-1]), factor_error=delta,
        condition_at_least=float(lower), rtol=float(rtol))


def _compute(sys, t0, t1, kind, s, rtol, method):
    """Factor of the Gramian ``kind`` on ``[t0, t1]`` with its error bound; also ``Phi``.

    Returns ``(GramianResult, Phi(t1, t0))`` (scaled coordinates).
    """
    A_s, B_s, C_s = _scaled(sys, s)
    n = sys.nstates
    ctrb = kind in _CTRB_KINDS
    left = ctrb
    start, stop = (t1, t0) if ctrb else (t0, t1)
    F_f = B_s if ctrb else C_s
    factors = []
    for tol in (rtol, min(CHECK_FACTOR * rtol, 1e-3)):
        res = _transition_pass(A_s, n, start, stop, tol, method, left=left)
        g = _Integrand(res, F_f, n, left)
        if not factors:
            edges, panels, delta_q = _panel_quadrature(g, t0, t1, np.asarray(res.t), rtol)
            L = _flat(panels)
        else:
            L = _flat(_factor(g, edges, _GL8))
        end = res.y[:, -1].reshape(n, n)  # Z(t0) = Phi(t1, t0) or X(t1) = Phi(t1, t0)
        try:
            if kind == "controllability":  # Phi(t0, t1) L
                L = np.linalg.solve(end, L)
            elif kind == "reconstructibility":  # Phi(t0, t1)^T L
                L = np.linalg.solve(end.T, L)
        except np.linalg.LinAlgError:
            raise ComputationError(
                f"the {kind} Gramian on [{t0:.6g}, {t1:.6g}] s needs Phi(t0, t1) = "
                f"Phi(t1, t0)^-1, and Phi(t1, t0) is singular to double precision (strongly "
                "damped modes); use the reachability / observability kind") from None
        if not np.all(np.isfinite(L)):
            raise ComputationError(
                f"the {kind} Gramian on [{t0:.6g}, {t1:.6g}] s is not finite in double "
                "precision (the transition matrix overflows)")
        factors.append((L, end))
    (L, phi), (L_c, _) = factors
    floor = rtol * float(np.linalg.norm(L))
    measured = np.abs(_svd(L)[0] ** 2 - _svd(L_c)[0] ** 2)
    return _gramian_from_factor(L, floor + delta_q, t0, t1, kind, s, rtol,
                                measured=measured), phi


def _checked_compute(sys, t0, t1, kind, kinds, scaling, rtol, ivp_method) -> GramianResult:
    """The Gramian of one horizon after the public functions' checks (``kind`` one of ``kinds``)."""
    sys = _as_ltv(sys)
    t0, t1 = _check_horizon(t0, t1)
    if kind not in kinds:
        raise InputError("kind", kind, f"must be one of {kinds}")
    s = _scales(sys, scaling)
    return _compute(sys, t0, t1, kind, s, _check_rtol(rtol), _check_method(ivp_method))[0]


# ----------------------------------------------------------------------------
# Public functions
# ----------------------------------------------------------------------------


def controllability_gramian(
    sys,
    t0: float,
    t1: float,
    *,
    kind: str = "reachability",
    scaling=None,
    rtol: float = 1e-10,
    ivp_method: str = "DOP853",
) -> GramianResult:
    """Finite-horizon controllability-type Gramian on ``[t0, t1]``, factored.

    Parameters
    ----------
    sys : LTVSystem or control.StateSpace
        The system (a constant continuous-time ``StateSpace`` is wrapped).
    t0, t1 : float
        Horizon [s], ``t1 > t0``.
    kind : {"reachability", "controllability"}, optional
        ``"reachability"`` (default): ``W_r``, referred to ``t1``;
        ``"controllability"``: ``W_c = Phi(t0, t1) W_r Phi(t0, t1)^T``,
        referred to ``t0`` (its resolution includes the conditioning of
        ``Phi(t1, t0)``).
    scaling : array_like, shape (n,), optional
        State scales ``s``: the result is ``S^-1 W S^-1``, the Gramian of
        ``x_s = diag(1/s) x``.
    rtol : float, optional
        Relative tolerance of the transition-matrix integration (the check
        pass runs at ``10 rtol``); in ``[1e-14, 1e-3]``.
    ivp_method : str, optional
        ``scipy.integrate.solve_ivp`` method, default ``"DOP853"``; for stiff
        ``A`` use ``"LSODA"``, ``"Radau"`` or ``"BDF"`` (exact Jacobian).

    Returns
    -------
    GramianResult
        With the eigenvalues' error bounds, ``resolved``, ``digits`` and the
        condition number (``None`` if not resolved).
    """
    return _checked_compute(sys, t0, t1, kind, _CTRB_KINDS, scaling, rtol, ivp_method)


def observability_gramian(
    sys,
    t0: float,
    t1: float,
    *,
    kind: str = "observability",
    scaling=None,
    rtol: float = 1e-10,
    ivp_method: str = "DOP853",
) -> GramianResult:
    """Finite-horizon observability-type Gramian on ``[t0, t1]`` (output ``y = C(t) x``), factored.

    Parameters
    ----------
    sys : LTVSystem or control.StateSpace
        The system; ``D`` plays no role.
    t0, t1 : float
        Horizon [s], ``t1 > t0``.
    kind : {"observability", "reconstructibility"}, optional
        ``"observability"`` (default): ``M_o = int Phi(s, t0)^T C^T C Phi(s, t0) ds``,
        referred to ``t0``; ``"reconstructibility"``:
        ``M_r = Phi(t0, t1)^T M_o Phi(t0, t1)``, referred to ``t1``.
    scaling : array_like, shape (n,), optional
        State scales ``s``: the result is ``S M S``.
    rtol, ivp_method : optional
        As in :func:`controllability_gramian`.

    Returns
    -------
    GramianResult
    """
    return _checked_compute(sys, t0, t1, kind, _OBSV_KINDS, scaling, rtol, ivp_method)


@keyword_only_since("window", change="a751ff3")
def sliding_gramian(
    sys,
    t_grid,
    *,
    window: float,
    kind: str = "reachability",
    scaling=None,
    rtol: float = 1e-10,
    ivp_method: str = "DOP853",
    t_end: float | None = None,
) -> SlidingGramianResult:
    """Gramians ``W(t, t + window)`` for every ``t`` of ``t_grid`` whose window fits.

    Each window is computed on its own by :func:`controllability_gramian`
    (factored, with its resolution): no difference of Gramians, so no
    cancellation. The horizon is ``[t_grid[0], t_end]`` (default
    ``t_end = t_grid[-1]``); windows start at the grid points ``t`` with
    ``t + window <= t_end``. To treat ``t_grid`` as the list of window
    starts, pass ``t_end = t_grid[-1] + window``.

    Parameters
    ----------
    sys : LTVSystem or control.StateSpace
        The system.
    t_grid : array_like, shape (K,)
        Increasing times [s].
    window : float
        Window length [s], ``> 0``; required, keyword-only (the former positional
        call ``sliding_gramian(sys, t_grid, 1.5)`` still works, with a
        :class:`DeprecationWarning`: :func:`~lti_microbots.base.deprecation.keyword_only_since`).
    kind : {"reachability", "controllability"}, optional
        As in :func:`controllability_gramian`.
    scaling : array_like, shape (n,), optional
        State scales.
    rtol : float, optional
        Tolerance of each window's integration.
    ivp_method : str, optional
        As in :func:`controllability_gramian`.
    t_end : float, optional
        End of the horizon [s]; default ``t_grid[-1]``.

    Returns
    -------
    SlidingGramianResult
    """
    sys = _as_ltv(sys)
    if kind not in _CTRB_KINDS:
        raise InputError("kind", kind, f"must be one of {_CTRB_KINDS}")
    grid = np.asarray(t_grid, dtype=float).reshape(-1)
    if grid.size < 1 or np.any(np.diff(grid) <= 0) or not np.all(np.isfinite(grid)):
        raise InputError("t_grid", grid.shape, "must be a non-empty finite increasing array", "s")
    h = float(window)
    if not (np.isfinite(h) and h > 0):
        raise InputError("window", h, "must be finite and > 0", "s")
    t_begin = float(grid[0])
    t_end = float(grid[-1]) if t_end is None else float(t_end)
    if not (np.isfinite(t_end) and t_end > t_begin):
        raise InputError("t_end", t_end, f"must be finite and > t_grid[0] = {t_begin:.6g}", "s")
    slack = 1e-12 * max(abs(t_end), h)
    starts = grid[grid + h <= t_end + slack]
    if starts.size == 0:
        raise InputError("window", h, f"must be <= the horizon {t_end - t_begin:.6g} s", "s")
    s = _scales(sys, scaling)
    rtol = _check_rtol(rtol)
    method = _check_method(ivp_method)
    res = tuple(_compute(sys, float(t), float(min(t + h, t_end)), kind, s, rtol, method)[0]
                for t in starts)
    return SlidingGramianResult(
        t=_frozen(starts),
        window=h,
        W=_frozen([r.W for r in res]),
        eigenvalues=_frozen([r.eigenvalues for r in res]),
        condition_numbers=_frozen([np.nan if r.condition_number is None else r.condition_number
                                   for r in res]),
        condition_at_least=_frozen([r.condition_at_least for r in res]),
        resolved=np.array([r.resolved for r in res], dtype=bool),
        digits=_frozen([r.digits for r in res]),
        kind=kind,
        scaling=None if s is None else _frozen(s),
        windows=res,
        passes=2 * len(res),
    )
