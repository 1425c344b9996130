"""``scipy.integrate.solve_ivp`` for the linear ODEs of the LTV layer: tolerances and calls.

:class:`lti_microbots.ltv.system.LTVSystem` (transition matrices,
simulation), the Gramians (:mod:`lti_microbots.ltv.gramian_factor`) and the
minimum-energy steering (:mod:`lti_microbots.ltv.steering`) integrate their
ODEs through these helpers: one default absolute tolerance for a quantity of
a known size, one check of the method name, the implicit methods given the
exact Jacobian, a failed integration raised as
:class:`~lti_microbots.base.errors.ComputationError`, and solutions at times
on either side of the initial time. Every name here is private to the layer.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from ..base.errors import ComputationError, InputError

__all__: list[str] = []

#: Absolute-tolerance floor for quantities of order one: rounding noise of
#: an O(1) state is ~1e-16, an absolute tolerance below that makes adaptive
#: step-size control chase noise.
_ATOL_FLOOR = 1e-15


def _default_atol(rtol: float, scale: float = 1.0) -> float:
    """Absolute tolerance ``max(1e-4 rtol, 1e-15) * scale`` for a quantity of size ``scale``.

    A zero or non-finite ``scale`` (nothing known) counts as ``1``.
    """
    if not np.isfinite(scale) or scale <= 0.0:
        scale = 1.0
    return max(1e-4 * rtol, _ATOL_FLOOR) * scale


#: solve_ivp methods that use a Jacobian (given exactly here: the ODEs are linear).
_IMPLICIT = ("Radau", "BDF", "LSODA")


def _check_method(method: str) -> str:
    if method not in ("DOP853", "RK45", "RK23") + _IMPLICIT:
        raise InputError(
            "ivp_method", method, "must be a scipy solve_ivp method ('DOP853', 'Radau', ...)"
        )
    return method


class _Trivial:
    """Stand-in for a solve_ivp result over an empty interval."""

    def __init__(self, t0, y0):
        self.t = np.array([t0])
        self.y = y0[:, None]
        self._y0 = y0

    def sol(self, t):
        t = np.asarray(t, float)
        return np.repeat(self._y0[:, None], t.size, axis=1).reshape(self._y0.shape + t.shape)


def _solve(
    fun,
    t0: float,
    t1: float,
    y0,
    rtol: float,
    atol,
    *,
    dense: bool = False,
    method: str = "DOP853",
    jac=None,
):
    """``solve_ivp`` from ``t0`` to ``t1`` (DOP853 unless told); raise on failure.

    ``jac(t, y)`` is passed on to the implicit methods only. Returns the
    scipy result; ``t0 == t1`` gives a trivial result whose ``y[:, -1]`` is
    ``y0`` (and ``sol`` a constant).
    """
    y0 = np.asarray(y0, dtype=float)
    if t1 == t0:
        return _Trivial(t0, y0)
    extra = {"jac": jac} if jac is not None and method in _IMPLICIT else {}
    res = solve_ivp(
        fun, (t0, t1), y0, method=method, rtol=rtol, atol=atol, dense_output=dense, **extra
    )
    if not res.success:
        raise ComputationError(
            f"solve_ivp ({method}) failed on [{t0:.6g}, {t1:.6g}] s: {res.message}", partial=res
        )
    return res


def _solve_at(fun, t0: float, times, y0, rtol: float, atol, **kwargs) -> np.ndarray:
    """Solution of ``y' = fun(t, y)``, ``y(t0) = y0`` at ``times`` (either side of ``t0``).

    Returns an array of shape ``(len(times), len(y0))``. Times later than
    ``t0`` are reached by one forward integration, earlier ones by one
    backward integration; values between steps come from the dense output
    (DOP853: 7th order, error of the order of the tolerances). ``kwargs``
    go to :func:`_solve` (``method``, ``jac``).
    """
    times = np.asarray(times, dtype=float)
    y0 = np.asarray(y0, dtype=float)
    out = np.empty((times.size, y0.size))
    for mask in (times >= t0, times < t0):
        if not np.any(mask):
            continue
        tt = times[mask]
        t_end = tt.max() if tt[0] >= t0 else tt.min()
        res = _solve(fun, t0, t_end, y0, rtol, atol, dense=True, **kwargs)
        vals = np.asarray(res.sol(tt)).reshape(y0.size, tt.size).T
        vals[tt == t0] = y0
        vals[tt == t_end] = res.y[:, -1]
        out[mask] = vals
    return out

