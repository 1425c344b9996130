"""Minimum-energy open-loop steering of an LTV system: right to a stated tolerance, or refused.

``u(t) = B(t)^T Phi(t1, t)^T eta`` with ``eta = W_r^-1 (x1 - Phi(t1, t0) x0)``
and the factored reachability Gramian ``W_r`` of :mod:`lti_microbots.ltv.gramians`.

What the solve can resolve decides, not only the Gramian's resolution:

1. the Gramian must be resolved, and ``cond(W_r) x eps`` (eps = 2.2e-16) must
   stay below :data:`SOLVE_LIMIT`: past it no linear solve in double precision
   can produce ``eta`` (refused up front, :class:`SingularGramianError`);
2. ``eta`` is refined against the map the input actually realizes: the
   terminal state of ``x' = A x + B B^T Phi(t1, t)^T eta`` is linear in
   ``eta``, ``x(t1) = Phi x0 + G eta``, and ``G`` is integrated forward
   (independently of the Gramian's quadrature); a few steps of
   ``eta <- eta + W_r^-1 (d - G eta)`` remove the Gramian's error, which a
   plain solve amplifies by ``cond(W_r)`` (the miss grew like cond x 1e-12);
3. the returned input is simulated from ``x0`` (``solve_ivp``, tolerances
   tied to the target tolerance, never below what double precision holds)
   and accepted only when every state meets ``|x_i(t1) - x1_i| <= tol s_i``
   in physical units, ``s_i`` the state's scale (``scaling``, or else
   ``max(|x0_i|, |x1_i|, |Phi x0|_i)``, any zero replaced by the largest).
   Otherwise :class:`SingularGramianError` (default) or, with
   ``on_miss="warn"``, the input with ``reached = False`` and an
   :class:`~lti_microbots.base.warnings.AccuracyWarning`.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from ..base.errors import InputError
from ..base.warnings import AccuracyWarning, warn
from .gramian_factor import (
    _GL8,
    _as_ltv,
    _check_horizon,
    _check_rtol,
    _compute,
    _nodes,
    _scaled,
    _scales,
)
from .gramian_result import SingularGramianError, _frozen
from .integration import _check_method, _default_atol, _solve

__all__ = ["MinimumEnergyInput", "minimum_energy_input", "SOLVE_LIMIT", "DEFAULT_TOL"]

#: Largest ``cond(W_r) x eps`` at which the solve for ``eta`` is attempted.
SOLVE_LIMIT = 1e-2
#: Default tolerance of the terminal miss, relative to each state's scale.
DEFAULT_TOL = 1e-6
#: Relative tolerance of the check integration: the floor double precision holds.
CHECK_RTOL = 1e-12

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
    scale_miss : float
        ``max_i |x_i(t1) - x1_i| / s_i``: the miss against each state's scale
        (the acceptance figure: ``reached`` when ``<= tol``).
    state_scale : numpy.ndarray, shape (n,)
        The scales ``s_i`` of the tolerance (original units).
    tol : float
        The tolerance asked for (relative to ``state_scale``).
    reached : bool
        Whether the simulated input reaches ``x1`` to ``tol``.
    refinements : int
        Refinement steps taken on ``eta``.
    warnings : tuple of str
        E.g. a terminal miss above ``tol``.
    """

    #: Relative terminal miss above which a warning is attached (the default tolerance).
    MISS_WARNING = DEFAULT_TOL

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
        self.scale_miss = float("nan")
        self.state_scale = None
        self.tol = DEFAULT_TOL
        self.reached = False
        self.refinements = 0
        self.warnings = ()

    def costate(self, t) -> np.ndarray:
        """``lambda(t) = Phi(t1, t)^T eta`` (original units), ``(n,)`` or ``(N, n)``.

        Parameters
        ----------
        t : float or array_like (N,)
            Time(s) [s].

        Returns
        -------
        numpy.ndarray
            The costate, ``(n,)`` for scalar ``t``, ``(N, n)`` otherwise.
        """
        tt = np.asarray(t, dtype=float)
        flat = tt.reshape(-1)
        n = self._sys.nstates
        big = np.asarray(self._costate(flat)).reshape(n, n, flat.size)  # Phi_s(t1, t)^T
        lam = np.einsum("ijk,j->ki", big, self._eta) * self._r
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
            f"terminal_miss={self.terminal_miss:.3g}, reached={self.reached}, "
            f"condition={self.gramian.condition_text()})"
        )


def _state_scale(s, x0, x1, Phi_x0) -> np.ndarray:
    """The per-state scales of the tolerance (module docstring, point 3), original units."""
    if s is not None:
        return np.asarray(s, float)
    sc = np.max(np.abs(np.vstack([x0, x1, Phi_x0])), axis=0)
    top = float(np.max(sc)) if np.any(sc > 0) else 1.0
    return np.where(sc > 0, sc, top)


def _forward(sys_s, t0, t1, z0, forcing, atol, method):
    """``z(t1)`` of ``z' = A_s z + forcing(t)`` (scaled), ``z0`` of shape (n,) or (n, k)."""
    A_s = sys_s
    shape = np.shape(z0)
    n = shape[0]

    def rhs(t, z):
        return (A_s(t) @ z.reshape(n, -1)).reshape(-1) + forcing(t).reshape(-1)

    res = solve_ivp(rhs, (t0, t1), np.asarray(z0, float).reshape(-1), method=method,
                    rtol=CHECK_RTOL, atol=atol)
    return res.y[:, -1].reshape(shape), res


def _check_input(u: MinimumEnergyInput, mesh, method):
    """Energy by quadrature, terminal miss by solve_ivp of the returned input from x0."""
    sys = u._sys
    t0, t1 = u.t0, u.t1
    edges = np.unique(np.concatenate([np.clip(mesh, t0, t1), np.linspace(t0, t1, 65)]))
    nodes, w = _nodes(edges, _GL8)
    u.energy = float(np.sum(w * np.sum(u(nodes) ** 2, axis=1)))
    sc = u.state_scale  # check in coordinates of the tolerance's scales: z = x / sc
    n = sys.nstates
    eta_r = u._eta

    def rhs(t, z):  # u(t) = B(t)^T r Lambda_s(t) eta, for one t without the batch overhead
        B = sys._B_at(t)
        lam = (np.asarray(u._costate(t)).reshape(n, n) @ eta_r) * u._r
        return (sys._A_at(t) @ (z * sc) + B @ (B.T @ lam)) / sc

    sol = solve_ivp(rhs, (t0, t1), u.x0 / sc, method=method, rtol=CHECK_RTOL,
                    atol=1e-3 * u.tol,
                    **({"jac": lambda t, z: sys._A_at(t) * (sc[None, :] / sc[:, None])}
                       if method in ("LSODA", "Radau", "BDF") else {}))
    xT = sol.y[:, -1] * sc
    u.terminal_state = _frozen(xT)
    u.terminal_miss = float(np.linalg.norm(xT - u.x1))
    u.scale_miss = float(np.max(np.abs(xT - u.x1) / sc))
    excursion = float(np.max(np.abs(sol.y))) if sol.y.size else 0.0
    r = u._r
    dn = float(np.linalg.norm(u._d))
    u.relative_miss = float(np.linalg.norm(r * (xT - u.x1)) / dn) if dn > 0 else 0.0
    u.reached = bool(sol.success and u.scale_miss <= u.tol)
    warn_ = []
    if not sol.success:
        warn_.append(f"check integration failed: {sol.message}")
    if not u.reached:
        warn_.append(f"the input misses the target by {u.scale_miss:.3g} of the states' scale "
                     f"(tol {u.tol:.3g}; {u.relative_miss:.2g} of the distance to travel, "
                     "checked by solve_ivp)")
    if CHECK_RTOL * excursion > u.tol:
        warn_.append(f"the path swings to {excursion:.3g} times the states' scale: the check "
                     f"resolves the miss only to ~{CHECK_RTOL * excursion:.2g} > tol")
        u.reached = False
    u.warnings = tuple(warn_)


def _refine(u, sys_s, W_solve, d, method, steps: int = 4):
    """Refine eta against the realized map G (module docstring, point 2); returns steps."""
    n = d.size
    A_s, B_s = sys_s

    def forcing(t):  # B_s B_s^T Phi_s(t1, t)^T, (n, n)
        b = B_s(t)[0]
        return b @ (b.T @ np.asarray(u._costate(t)).reshape(n, n))

    G, _ = _forward(A_s, u.t0, u.t1, np.zeros((n, n)), forcing,
                    1e-3 * u.tol * max(1.0, float(np.max(np.abs(d)))) / max(
                        1.0, float(np.max(np.abs(u._eta)))), method)
    taken = 0
    best = np.linalg.norm(d - G @ u._eta)
    for _ in range(steps):
        step = W_solve(d - G @ u._eta)
        trial = u._eta + step
        res = np.linalg.norm(d - G @ trial)
        if not res < best:
            break
        u._eta, best, taken = trial, res, taken + 1
        if res <= 1e-15 * np.linalg.norm(d):
            break
    return taken


def _refusal(result, n, rtol, max_condition) -> str | None:
    """Why the Gramian cannot give eta (module docstring, point 1), or None."""
    why = None
    if not result.all_resolved:
        k = int(np.sum(~result.resolved))
        why = (f"{k} of its {n} eigenvalues not resolved (smallest < "
               f"{result.eigenvalue_upper_bounds[0]:.3g} against a largest of "
               f"{result.eigenvalues[-1]:.3g}; condition number {result.condition_text()}, "
               f"rtol {rtol:.0e} resolves {result.digits:.1f} digits)")
    elif result.condition_number * np.finfo(float).eps > SOLVE_LIMIT:
        why = (f"condition number {result.condition_number:.3g} x eps "
               f"{np.finfo(float).eps:.2g} > {SOLVE_LIMIT:g}: no double-precision solve "
               "resolves eta")
    elif max_condition is not None and result.condition_number > max_condition:
        why = f"condition number {result.condition_number:.3g} > max_condition {max_condition:.3g}"
    return why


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
    tol: float = DEFAULT_TOL,
    on_miss: str = "raise",
) -> MinimumEnergyInput:
    """Minimum-energy open-loop input steering ``x0`` at ``t0`` to ``x1`` at ``t1``.

    ``u(t) = B(t)^T Phi(t1, t)^T W_r^-1 (x1 - Phi(t1, t0) x0)``, with the
    factored reachability Gramian ``W_r``. The costate ``Phi(t1, t)^T eta``
    comes from integrating ``lambda' = -A^T lambda`` backwards (dense
    output). The returned input is then checked: its energy by quadrature
    and its terminal miss by integrating the system with ``solve_ivp``; it is
    returned only when it reaches ``x1`` to ``tol`` in every state (module
    docstring), after refining ``eta`` when the first solve misses.

    Parameters
    ----------
    sys : LTVSystem or control.StateSpace
        The system.
    t0, t1 : float
        Horizon [s], ``t1 > t0``.
    x0, x1 : array_like, shape (n,)
        Initial and target states.
    scaling : array_like, shape (n,), optional
        State scales (original units) for the computation, the resolution
        test and the tolerance (recommended for states of mixed units); ``u``
        does not depend on it.
    rtol : float, optional
        Relative tolerance of the Gramian (the costate uses ``rtol / 100``).
    max_condition : float, optional
        Additionally refuse a resolved condition number above this. By
        default (``None``) the limit is what ``rtol`` resolves: every
        eigenvalue of the Gramian must be resolved (see the module docstring).
    ivp_method : str, optional
        As in :func:`controllability_gramian` (also for the costate and the check).
    tol : float, optional
        Accepted terminal miss per state, relative to its scale:
        ``|x_i(t1) - x1_i| <= tol s_i`` (default :data:`DEFAULT_TOL`).
    on_miss : {"raise", "warn"}, optional
        An input that misses: raise (default), or return it with
        ``reached = False`` and an :class:`~lti_microbots.base.warnings.AccuracyWarning`.

    Returns
    -------
    MinimumEnergyInput
        Callable ``u(t)``, with ``.energy``, ``.terminal_miss``, ``.scale_miss``,
        ``.reached``, ``.warnings``.

    Raises
    ------
    SingularGramianError
        (a :class:`~lti_microbots.base.errors.ComputationError`) if an
        eigenvalue of the Gramian is not resolved (the system is not
        controllable on ``[t0, t1]`` to the precision of the computation), its
        condition number times eps exceeds :data:`SOLVE_LIMIT` or
        ``max_condition``, or (``on_miss="raise"``) the checked input misses
        ``x1`` by more than ``tol``; ``partial`` holds the Gramian, or the input.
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
    if not (np.isfinite(tol) and 0 < tol < 1):
        raise InputError("tol", tol, "must be in (0, 1)")
    if on_miss not in ("raise", "warn"):
        raise InputError("on_miss", on_miss, "must be 'raise' or 'warn'")
    s = _scales(sys, scaling)
    r = np.ones(n) if s is None else 1.0 / s
    method = _check_method(ivp_method)
    rtol = _check_rtol(rtol)
    result, Phi = _compute(sys, t0, t1, "reachability", s, rtol, method)
    why = _refusal(result, n, rtol, max_condition)
    if why is not None:
        raise SingularGramianError(
            f"reachability Gramian on [{t0:.6g}, {t1:.6g}] s is singular to the precision of "
            f"the computation: {why}: {sys.name} is not controllable on this interval "
            "(or not resolvably so), no minimum-energy input" + _HINT, result)
    d = r * x1 - Phi @ (r * x0)  # scaled coordinates
    F = result.factor  # W = F F^T, F = U diag(sigma)
    U = F / np.sqrt(result.eigenvalues)[None, :]

    def W_solve(v):
        return U @ ((U.T @ v) / result.eigenvalues)

    eta = W_solve(d)
    energy_formula = float(np.sum((U.T @ d) ** 2 / result.eigenvalues))
    A_s, B_s, _ = _scaled(sys, s)

    def adjoint(t, lam):  # Lambda' = -A_s^T Lambda, Lambda(t1) = I: Phi_s(t1, t)^T
        return -(A_s(t).T @ lam.reshape(n, n)).reshape(-1)

    rtol_c = max(1e-2 * rtol, 1e-13)
    res = _solve(adjoint, t1, t0, np.eye(n).reshape(-1), rtol_c, _default_atol(rtol_c, 1.0),
                 dense=True, method=method)
    u = MinimumEnergyInput(sys, t0, t1, x0, x1, result, energy_formula, res.sol, s)
    u._eta, u._d, u.tol = eta, d, float(tol)
    u.state_scale = _frozen(_state_scale(s, x0, x1, (Phi @ (r * x0)) / r))
    mesh = np.asarray(res.t)
    _check_input(u, mesh, method)
    if not u.reached:
        u.refinements = _refine(u, (A_s, B_s), W_solve, d, method)
        if u.refinements:
            _check_input(u, mesh, method)
    if not u.reached:
        text = (f"minimum-energy input on [{t0:.6g}, {t1:.6g}] s does not reach the target to "
                f"tol {tol:.3g}: " + "; ".join(u.warnings) + f" (condition number "
                f"{result.condition_text()}, {u.refinements} refinement steps)" + _HINT)
        if on_miss == "raise":
            raise SingularGramianError(text, u)
        warn(text, AccuracyWarning)
    return u


_HINT = ("; try: `scaling` (one scale per state, in its units), a longer horizon "
         "t1 - t0, a smaller rtol, or steer in steps through intermediate states")
