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

import numpy as np

from ..base.deprecation import keyword_only_since
from ..base.errors import InputError
from .gramian_factor import (
    _CTRB_KINDS,
    _OBSV_KINDS,
    CHECK_FACTOR,  # noqa: F401 (importable from here, as before the split)
    _as_ltv,
    _check_horizon,
    _check_rtol,
    _compute,
    _scales,
)
from .gramian_result import (
    RESOLVED_FRACTION,
    GramianResult,
    SingularGramianError,
    SlidingGramianResult,
    _frozen,
    format_condition,
)
from .integration import _check_method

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
# GramianResult, SlidingGramianResult, SingularGramianError, RESOLVED_FRACTION and
# format_condition are defined in lti_microbots.ltv.gramian_result, CHECK_FACTOR and the
# factored computation in lti_microbots.ltv.gramian_factor; they import from here as before.
# MinimumEnergyInput and minimum_energy_input: lti_microbots.ltv.steering (which builds on this
# module; this module does not import it, so there is no cycle)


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


def controllability_gramian(sys, t0: float, t1: float, *, kind: str = "reachability", scaling=None,
                               rtol: float = 1e-10, ivp_method: str = "DOP853") -> GramianResult:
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


def observability_gramian(sys, t0: float, t1: float, *, kind: str = "observability", scaling=None,
                             rtol: float = 1e-10, ivp_method: str = "DOP853") -> GramianResult:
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
