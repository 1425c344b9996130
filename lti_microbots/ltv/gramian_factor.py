"""The factored computation of a finite-horizon Gramian ``G = L L^T``.

The method of :mod:`lti_microbots.ltv.gramians` (its module docstring): one
dense ``solve_ivp`` pass for the transition matrix, composite Gauss-Legendre
quadrature of the integrand on adaptively bisected panels, the factor ``L``
and its SVD, and a second pass at ``CHECK_FACTOR * rtol`` that measures the
error of each eigenvalue. The state scaling ``x_s = diag(1/s) x`` is applied
to the matrices here, so the integration runs in scaled coordinates.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..base.errors import ComputationError, InputError
from .gramian_result import RESOLVED_FRACTION, GramianResult, _frozen
from .integration import _default_atol, _solve

if TYPE_CHECKING:  # python-control loads only where a block is converted
    from .system import LTVSystem

__all__ = ["CHECK_FACTOR"]

_CTRB_KINDS = ("reachability", "controllability")
_OBSV_KINDS = ("observability", "reconstructibility")

#: Factor between the main integration tolerance and that of the check pass.
CHECK_FACTOR = 10.0
_GL8 = np.polynomial.legendre.leggauss(8)
_GL4 = np.polynomial.legendre.leggauss(4)
_EPS = np.finfo(float).eps


# ----------------------------------------------------------------------------
# Scaled matrices
# ----------------------------------------------------------------------------


def _as_ltv(sys):
    """``sys`` as the Gramians read it (an LTVSystem, or ReferenceMatrices: no python-control)."""
    if getattr(sys, "is_ltv_matrices", False):
        return sys
    import control

    from .system import LTVSystem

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


def _gramian_from_factor(L, delta, t0, t1, kind, s, rtol, *, measured=None,
                         svd=None, norm=None) -> GramianResult:
    """SVD of the factor, eigenvalues, error bounds and the verdicts.

    ``delta``: error floor of the factor (2-norm); ``measured``: per-eigenvalue
    change against the check pass, added to the Weyl term of ``delta``; ``svd``,
    ``norm``: ``_svd(L)`` and ``float(np.linalg.norm(L))`` when the caller has them.
    """
    n = L.shape[0]
    sv, U = _svd(L) if svd is None else svd
    ev = sv**2
    norm = float(np.linalg.norm(L)) if norm is None else norm
    delta = max(float(delta), 4.0 * n * _EPS * norm)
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
    # once each (they were computed twice): |L|_F (the floor, and the rounding term of
    # the result) and the SVD (the check below, and the result's eigenvalues and factor)
    norm = float(np.linalg.norm(L))
    floor = rtol * norm
    svd = _svd(L)
    measured = np.abs(svd[0] ** 2 - _svd(L_c)[0] ** 2)
    return _gramian_from_factor(L, floor + delta_q, t0, t1, kind, s, rtol,
                                measured=measured, svd=svd, norm=norm), phi

