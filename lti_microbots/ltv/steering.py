"""Minimum-energy open-loop steering of an LTV system, checked on the input it returns.

``u(t) = B(t)^T Phi(t1, t)^T W_r^-1 (x1 - Phi(t1, t0) x0)`` with the factored
reachability Gramian of :mod:`lti_microbots.ltv.gramians`; refused when that
Gramian is not resolved. The returned input is checked: its energy by
quadrature, its terminal miss by integrating the system with ``solve_ivp``.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from ..base.errors import InputError
from .gramians import (
    _GL8,
    SingularGramianError,
    _as_ltv,
    _check_horizon,
    _check_rtol,
    _compute,
    _frozen,
    _nodes,
    _scaled,
    _scales,
)
from .system import _check_method, _default_atol, _solve

__all__ = ["MinimumEnergyInput", "minimum_energy_input"]




class MinimumEnergyInput:
    """Minimum-energy input steering ``x(t0) = x0`` to ``x(t1) = x1`` (a callable).

    ``u(t) = B(t)^T Phi(t1, t)^T W_r^-1 (x1 - Phi(t1, t0) x0)`` on
    ``[t0, t1]`` and ``0`` outside. Built by :func:`minimum_energy_input`.

    Parameters
    ----------
    sys : LTVSystem
        The system steered (``A(t)``, ``B(t)``).
    t0, t1 : float
        Horizon [s].
    x0, x1 : array_like, shape (n,)
        Initial and target states (original units).
    gramian : GramianResult
        The reachability Gramian used.
    energy_formula : float
        ``d^T W_r^-1 d`` (scaled), the predicted minimum energy.
    costate : callable
        Dense output ``t -> lambda(t)`` of the scaled costate.
    s : array_like, shape (n,), or None
        State scales of the scaled coordinates (None: unscaled).

    Attributes
    ----------
    t0, t1 : float
        Horizon [s].
    x0, x1 : numpy.ndarray, shape (n,)
        Initial and target states (original units).
    gramian : GramianResult
        The reachability Gramian used (scaled if ``scaling`` was given).
    energy : float
        ``int_{t0}^{t1} |u|^2 dt`` of *this* input, by Gauss-Legendre
        quadrature [u]^2 s.
    energy_formula : float
        ``d^T W_r^-1 d`` with ``d = x1 - Phi(t1, t0) x0`` (scaled), the
        minimum the theory predicts; equal to ``energy`` to the resolution.
    terminal_state : numpy.ndarray, shape (n,)
        ``x(t1)`` from integrating ``x' = A x + B u`` from ``x0`` with
        ``solve_ivp`` (original units).
    terminal_miss : float
        ``||x(t1) - x1||`` (2-norm, original units).
    relative_miss : float
        Miss in scaled coordinates relative to ``||d||`` (scaled).
    warnings : tuple of str
        E.g. a terminal miss above ``MISS_WARNING``.
    """

    #: Relative terminal miss above which a warning is attached.
    MISS_WARNING = 1e-6

    def __init__(self, sys, t0, t1, x0, x1, gramian, energy_formula, costate, s):
        self._sys = sys
        self.t0, self.t1 = t0, t1
        self.x0, self.x1 = _frozen(x0), _frozen(x1)
        self.gramian = gramian
        self.energy_formula = float(energy_formula)
        self._costate = costate  # scaled costate, dense output
        self._r = np.ones(sys.nstates) if s is None else 1.0 / s
        self.energy = float("nan")
        self.terminal_state = None
        self.terminal_miss = float("nan")
        self.relative_miss = float("nan")
        self.warnings = ()

    def costate(self, t) -> np.ndarray:
        """``lambda(t) = Phi(t1, t)^T W_r^-1 d`` (original units), ``(n,)`` or ``(N, n)``."""
        tt = np.asarray(t, dtype=float)
        flat = tt.reshape(-1)
        lam = np.asarray(self._costate(flat)).reshape(-1, flat.size).T * self._r
        return lam[0] if tt.ndim == 0 else lam

    def __call__(self, t) -> np.ndarray:
        """Input at time(s) ``t`` [s]: shape ``(m,)`` for scalar ``t``, ``(N, m)`` for 1-D ``t``."""
        tt = np.asarray(t, dtype=float)
        flat = tt.reshape(-1)
        m = self._sys.ninputs
        u = np.zeros((flat.size, m))
        inside = (flat >= self.t0) & (flat <= self.t1)
        if np.any(inside):
            ti = flat[inside]
            lam = self.costate(ti)  # (K, n)
            B = self._sys.B(ti)
            B = B[None] if B.ndim == 2 else B
            u[inside] = np.einsum("kim,ki->km", B, lam)
        return u[0] if tt.ndim == 0 else u

    def __repr__(self):
        return (
            f"MinimumEnergyInput(t0={self.t0:.6g}, t1={self.t1:.6g}, energy={self.energy:.6g}, "
            f"terminal_miss={self.terminal_miss:.3g}, "
            f"condition={self.gramian.condition_text()})"
        )


def _check_input(u: MinimumEnergyInput, mesh, s, rtol, method):
    """Energy by quadrature and terminal miss by solve_ivp of the returned input."""
    sys = u._sys
    t0, t1 = u.t0, u.t1
    edges = np.unique(np.concatenate([np.clip(mesh, t0, t1), np.linspace(t0, t1, 65)]))
    nodes, w = _nodes(edges, _GL8)
    u.energy = float(np.sum(w * np.sum(u(nodes) ** 2, axis=1)))

    def rhs(t, x):
        return sys._A_at(t) @ x + sys._B_at(t) @ u(t)

    scale = max(float(np.max(np.abs(u.x0))), float(np.max(np.abs(u.x1))), 1e-300)
    sol = solve_ivp(rhs, (t0, t1), u.x0, method=method, rtol=max(rtol, 1e-13),
                    atol=1e-6 * max(rtol, 1e-13) * scale,
                    **({"jac": lambda t, x: sys._A_at(t)}
                       if method in ("LSODA", "Radau", "BDF") else {}))
    xT = sol.y[:, -1]
    u.terminal_state = _frozen(xT)
    u.terminal_miss = float(np.linalg.norm(xT - u.x1))
    r = u._r
    d = r * u.x1 - r * np.asarray(sys.transition_matrix(t0, t1, rtol=max(rtol, 1e-13),
                                                        ivp_method=method)) @ u.x0
    dn = float(np.linalg.norm(d))
    u.relative_miss = float(np.linalg.norm(r * (xT - u.x1)) / dn) if dn > 0 else 0.0
    warn = []
    if not sol.success:
        warn.append(f"check integration failed: {sol.message}")
    if not u.relative_miss <= u.MISS_WARNING:
        warn.append(f"the input misses the target by {u.terminal_miss:.3g} "
                    f"({u.relative_miss:.2g} of the distance to travel, checked by solve_ivp)")
    u.warnings = tuple(warn)


def minimum_energy_input(
    sys,
    t0: float,
    t1: float,
    x0,
    x1,
    *,
    scaling=None,
    rtol: float = 1e-10,
    max_condition: float | None = None,
    ivp_method: str = "DOP853",
) -> MinimumEnergyInput:
    """Minimum-energy open-loop input steering ``x0`` at ``t0`` to ``x1`` at ``t1``.

    ``u(t) = B(t)^T Phi(t1, t)^T W_r^-1 (x1 - Phi(t1, t0) x0)``, with the
    factored reachability Gramian ``W_r``. The costate ``Phi(t1, t)^T eta``
    comes from integrating ``lambda' = -A^T lambda`` backwards (dense
    output). The returned input is then checked: its energy by quadrature
    and its terminal miss by integrating the system with ``solve_ivp``.

    Parameters
    ----------
    sys : LTVSystem or control.StateSpace
        The system.
    t0, t1 : float
        Horizon [s], ``t1 > t0``.
    x0, x1 : array_like, shape (n,)
        Initial and target states.
    scaling : array_like, shape (n,), optional
        State scales for the computation and the resolution test
        (recommended for states of mixed units); ``u`` does not depend on it.
    rtol : float, optional
        Relative tolerance of the Gramian (the costate uses ``rtol / 100``).
    max_condition : float, optional
        Additionally refuse a resolved condition number above this. By
        default (``None``) the limit is what ``rtol`` resolves: every
        eigenvalue of the Gramian must be resolved (see the module docstring).
    ivp_method : str, optional
        As in :func:`controllability_gramian` (also for the costate and the check).

    Returns
    -------
    MinimumEnergyInput
        Callable ``u(t)``, with ``.energy``, ``.terminal_miss``, ``.warnings``.

    Raises
    ------
    SingularGramianError
        (a :class:`~lti_microbots.base.errors.ComputationError`) if an
        eigenvalue of the Gramian is not resolved (the system is not
        controllable on ``[t0, t1]`` to the precision of the computation) or
        the condition number exceeds ``max_condition``.
    """
    sys = _as_ltv(sys)
    t0, t1 = _check_horizon(t0, t1)
    n = sys.nstates
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    x1 = np.asarray(x1, dtype=float).reshape(-1)
    for key, x in (("x0", x0), ("x1", x1)):
        if x.size != n:
            raise InputError(key, x.shape, f"must have {n} entries")
    if max_condition is not None and not (np.isfinite(max_condition) and max_condition >= 1):
        raise InputError("max_condition", max_condition, "must be finite and >= 1")
    s = _scales(sys, scaling)
    r = np.ones(n) if s is None else 1.0 / s
    method = _check_method(ivp_method)
    rtol = _check_rtol(rtol)
    result, Phi = _compute(sys, t0, t1, "reachability", s, rtol, method)
    why = None
    if not result.all_resolved:
        k = int(np.sum(~result.resolved))
        why = (f"{k} of its {n} eigenvalues not resolved (smallest < "
               f"{result.eigenvalue_upper_bounds[0]:.3g} against a largest of "
               f"{result.eigenvalues[-1]:.3g}; condition number {result.condition_text()}, "
               f"rtol {rtol:.0e} resolves {result.digits:.1f} digits)")
    elif max_condition is not None and result.condition_number > max_condition:
        why = f"condition number {result.condition_number:.3g} > max_condition {max_condition:.3g}"
    if why is not None:
        raise SingularGramianError(
            f"reachability Gramian on [{t0:.6g}, {t1:.6g}] s is singular to the precision of "
            f"the computation: {why}: {sys.name} is not controllable on this interval "
            "(or not resolvably so), no minimum-energy input", result)
    d = r * x1 - Phi @ (r * x0)  # scaled coordinates
    F = result.factor  # W = F F^T, F = U diag(sigma)
    U = F / np.sqrt(result.eigenvalues)[None, :]
    coef = (U.T @ d) / result.eigenvalues
    eta = U @ coef
    energy_formula = float(np.sum((U.T @ d) ** 2 / result.eigenvalues))
    A_s, _, _ = _scaled(sys, s)

    def adjoint(t, lam):
        return -(A_s(t).T @ lam)

    rtol_c = max(1e-2 * rtol, 1e-13)
    res = _solve(adjoint, t1, t0, eta, rtol_c,
                 _default_atol(rtol_c, float(np.max(np.abs(eta)))), dense=True, method=method,
                 jac=lambda t, lam: -A_s(t).T)
    u = MinimumEnergyInput(sys, t0, t1, x0, x1, result, energy_formula, res.sol, s)
    _check_input(u, np.asarray(res.t), s, rtol_c, method)
    return u
