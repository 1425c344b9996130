"""Admissible reference trajectories from a gap function (paper Section IV, Lemma 1).

Eliminating u between the two velocity equations of (6) along a reference
with gap ``f = x_r1 - x_r2`` gives (15) for robot 1::

    chi3 xddot_r1 - chi4 xdot_r1 = h(t),   h = alpha1 f'' + alpha1 a2 f' + chi1 f^-4

and the reference input (16)::

    u_r = (2 xddot_r1 + (a1 + a2) xdot_r1 + (e1 - e2) f^-4 - f'' - a2 f') / (alpha1 + alpha2)

* ``chi3 != 0``: (15) is a first-order linear ODE in ``w = xdot_r1`` with rate
  ``chi4/chi3``; we integrate ``[x_r1, w]`` with DOP853 at ``rtol = 1e-13``
  and keep its dense output (Lemma 1.1 / eq. (17) evaluate the same solution
  by variation of constants; a test checks both agree).
* ``chi3 = 0``: the velocity is fixed by f, ``w = -h / chi4`` (Lemma 1.2), and
  only ``x_r1 = x_r1(0) + int w`` is integrated.

Higher derivatives of the reference never use finite differences: they follow
exactly from (15) differentiated (``w^(k+1) = (chi4 w^(k) + h^(k)) / chi3``, or
``w^(k) = -h^(k)/chi4``), with exact derivatives of f from sympy.

Planning from where the robots are (:func:`plan_from_state`): the reference
of :func:`plan_reference` starts at ``x_r1(0), x_r1(0) - f(0)``, which is in
general not where the robots are. :func:`join_gap` bends the gap near t = 0,
``g = f + (1 - S(t / t_j)) c(t)`` with a polynomial ``c`` (or, with a ``rate``,
one whose rates decay exponentially) matching the robots' gap and its rates,
and a C^8 smoothstep ``S`` that is 1 from the join time
``t_j`` on, so ``g = f`` exactly for ``t >= t_j``; Lemma 1 applied to g gives an
admissible reference starting exactly at the robots' state.
"""

from __future__ import annotations

import warnings as _pywarnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp

from ..base.errors import InputError, describe_times
from ..base.limits import check_gap_rates
from ..ltv.controllability import check_conditions
from ..model.parameters import Coefficients
from ..model.plant import dynamics
from ..numerics import jets
from ..numerics.expressions import T as TIME
from ..numerics.expressions import TimeFunction

__all__ = ["Reference", "plan_reference", "as_gap", "describe_times", "StackedDenseOutput"]


class StackedDenseOutput:
    """The dense output of a DOP853 ``solve_ivp`` run, evaluated on all segments at once.

    :class:`scipy.integrate.OdeSolution` evaluates an array of times one
    segment at a time (a Python call per integration step touched: thousands
    for a reference sampled at 1e-4 s). This class stacks the segments'
    polynomial coefficients and evaluates every time in one pass, with the
    same segment choice (``searchsorted``, side ``"left"``: a time on a step
    boundary belongs to the earlier step) and the same arithmetic, in the
    same order, as scipy's ``Dop853DenseOutput``, so its values are scipy's
    bit for bit (tests/test_trajectory.py).

    Parameters
    ----------
    solution : scipy.integrate.OdeSolution
        ``sol.sol`` of an ascending DOP853 integration.

    Examples
    --------
    >>> import numpy as np
    >>> from scipy.integrate import solve_ivp
    >>> from lti_microbots.planning.trajectory import StackedDenseOutput
    >>> sol = solve_ivp(lambda t, y: [y[1], -y[0]], (0.0, 3.0), [0.0, 1.0],
    ...                 method="DOP853", dense_output=True, rtol=1e-10)
    >>> t = np.linspace(0.0, 3.0, 7)
    >>> bool(np.array_equal(StackedDenseOutput.of(sol.sol)(t), sol.sol(t)))
    True
    """

    def __init__(self, solution):
        self.solution = solution
        parts = solution.interpolants
        self.ts = np.asarray(solution.ts_sorted, float)
        # scipy < 1.12 has no `side`: its ascending solutions search with side "left"
        self.side = getattr(solution, "side", "left")
        self.t_old = np.array([p.t_old for p in parts], float)
        self.h = np.array([p.h for p in parts], float)
        self.y_old = np.stack([p.y_old for p in parts])  # (segments, n)
        self.F = np.stack([p.F for p in parts])  # (segments, order, n)

    @classmethod
    def of(cls, solution):
        """This class for an ascending DOP853 solution, else ``solution`` itself.

        Parameters
        ----------
        solution : scipy.integrate.OdeSolution
            A dense output.

        Returns
        -------
        StackedDenseOutput or scipy.integrate.OdeSolution
            A callable ``t -> y`` of the same values.
        """
        from scipy.integrate._ivp.rk import Dop853DenseOutput

        if (solution.ascending and solution.n_segments > 0
                and all(type(p) is Dop853DenseOutput for p in solution.interpolants)):
            return cls(solution)
        return solution

    def __call__(self, t):
        """Values at ``t`` [s]: shape (n,) for a scalar, (n, len(t)) for an array."""
        t = np.asarray(t)
        if t.ndim == 0:
            return self.solution(t)
        seg = np.searchsorted(self.ts, t, side=self.side) - 1
        seg = np.clip(seg, 0, self.t_old.size - 1)
        x = ((t - self.t_old[seg]) / self.h[seg])[:, None]
        y = np.zeros((t.size, self.y_old.shape[1]), dtype=self.y_old.dtype)
        F = self.F[seg]
        for i in range(F.shape[1]):  # scipy: for i, f in enumerate(reversed(self.F))
            y += F[:, F.shape[1] - 1 - i]
            if i % 2 == 0:
                y *= x
            else:
                y *= 1 - x
        y += self.y_old[seg]
        return y.T


@dataclass(frozen=True)
class Reference:
    """An admissible reference (x_r, u_r) of (6) on ``[0, duration]``.

    Attributes
    ----------
    coefficients : Coefficients
        Coefficients of (6) the reference was planned for.
    gap : TimeFunction
        f(t) [m].
    duration : float
        Horizon [s] on which the reference was planned.
    x1_0, v1_0 : float
        x_r1(0) [m] and xdot_r1(0) [m/s] (for chi3 = 0 the velocity follows from f).
    warnings : tuple of str
        What the planner found worth saying (contact, unstable internal
        dynamics, infeasible input, loss of controllability).
    _dense : callable or None
        Internal: the dense output ``t -> [x_r1(t), xdot_r1(t)]`` of the
        integration of (15) (set by :func:`plan_reference`; not part of
        equality).
    join_time : float or None
        Set by :func:`plan_from_state`: the reference starts at the robots'
        state and its gap joins ``base_gap`` exactly from this time [s] on;
        None for a reference planned directly from f (:func:`plan_reference`).
    base_gap : TimeFunction or None
        The gap f(t) the joined ``gap`` joins (None when not joined).
    """

    coefficients: Coefficients
    gap: TimeFunction
    duration: float
    x1_0: float
    v1_0: float
    warnings: tuple[str, ...] = ()
    _dense: Callable | None = field(default=None, repr=False, compare=False)
    join_time: float | None = None
    base_gap: TimeFunction | None = None

    # -- building blocks ---------------------------------------------------
    def _h_jet(self, t, k):
        """Jet of h = alpha1 f'' + alpha1 a2 f' + chi1 f^-4, order k."""
        c = self.coefficients
        fj = self.gap.jet(t, k + 2)
        f_m4 = jets.power(fj[: k + 1], -4.0)
        return c.alpha[0] * fj[2:] + c.alpha[0] * c.a[1] * fj[1 : k + 2] + c.chi1 * f_m4

    def _velocity(self, t):
        c = self.coefficients
        if c.same_sensitivity:
            return -self._h_jet(t, 0)[0] / c.chi4
        return self._dense(t)[1]

    def position_jet(self, t, k: int) -> np.ndarray:
        """Exact jet of ``[x_r1, x_r2]``: shape ``(k+1, N, 2)``, entry j the j-th derivative."""
        t = np.atleast_1d(np.asarray(t, float))
        c = self.coefficients
        x1 = np.empty((k + 1,) + t.shape)
        dense = self._dense(t)  # once: [x_r1, xdot_r1] (the second row unused when chi3 = 0)
        x1[0] = dense[0]
        if k >= 1:
            if c.same_sensitivity:
                x1[1:] = -self._h_jet(t, k - 1) / c.chi4
            else:
                x1[1] = dense[1]
                if k >= 2:
                    h = self._h_jet(t, k - 2)
                    lam = c.chi4 / c.chi3
                    for j in range(2, k + 1):
                        x1[j] = lam * x1[j - 1] + h[j - 2] / c.chi3
        f = self.gap.jet(t, k)
        return np.stack([x1, x1 - f], axis=-1)

    def state_jet(self, t, k: int) -> np.ndarray:
        """Exact jet of the reference state ``[p1, p2, v1, v2]``: shape ``(k+1, N, 4)``."""
        p = self.position_jet(t, k + 1)
        return np.concatenate([p[:-1], p[1:]], axis=-1)

    def state(self, t) -> np.ndarray:
        """Reference state ``x_r(t)``, shape ``(N, 4)`` [m, m, m/s, m/s]."""
        return self.state_jet(t, 0)[0]

    def input_jet(self, t, k: int) -> np.ndarray:
        """Exact jet of the reference input u_r (16) [T/m], shape ``(k+1, N)``."""
        t = np.atleast_1d(np.asarray(t, float))
        c = self.coefficients
        x1 = self.position_jet(t, k + 2)[..., 0]
        f = self.gap.jet(t, k + 2)
        f_m4 = jets.power(f[: k + 1], -4.0)
        num = (2 * x1[2:] + (c.a[0] + c.a[1]) * x1[1 : k + 2] + (c.e[0] - c.e[1]) * f_m4
               - f[2:] - c.a[1] * f[1 : k + 2])
        return num / (c.alpha[0] + c.alpha[1])

    def input(self, t) -> np.ndarray:
        """Reference input u_r(t) [T/m], shape ``(N,)``."""
        return self.input_jet(t, 0)[0]

    def residual(self, t) -> np.ndarray:
        """Relative residual of (6) along the reference, per sample.

        ``|xdot_r - F(x_r, u_r)|_inf / max_t |xdot_r|`` per component, the
        largest component kept; ``xdot_r`` is the exact derivative of the
        planned trajectory (its jet), ``F`` the nonlinear right-hand side.
        """
        t = np.atleast_1d(np.asarray(t, float))
        xj = self.state_jet(t, 1)
        rhs = dynamics(t, xj[0], self.input(t), self.coefficients)
        scale = np.max(np.abs(xj[1]), axis=0)
        scale = np.where(scale > 0, scale, 1.0)
        return np.max(np.abs(xj[1] - rhs) / scale, axis=-1)


def _scalar_forcing(coefficients: Coefficients, gap: TimeFunction):
    """Fast scalar h(t) = alpha1 f'' + alpha1 a2 f' + chi1 f^-4 for the ODE solver."""
    c = coefficients
    f0, f1, f2 = (gap.derivative_expr(k) for k in range(3))
    expr = c.alpha[0] * f2 + c.alpha[0] * c.a[1] * f1 + c.chi1 * f0**-4
    return sp.lambdify(TIME, expr, modules="math")


def as_gap(gap) -> TimeFunction:
    """``gap`` as a :class:`TimeFunction`: one already, or a formula in ``t`` (a str).

    Parameters
    ----------
    gap : TimeFunction or str
        The gap f(t) [m], or its formula (``"1e-3*(12 - 0.5*t)"``).

    Returns
    -------
    TimeFunction
        The gap with exact derivatives.

    Raises
    ------
    InputError
        A Python function or anything else: the planner needs the exact
        derivatives of f (up to order 7 for backstepping), which a callable
        does not give.
    """
    if isinstance(gap, str):
        return TimeFunction.from_text(gap)
    if hasattr(gap, "jet") and hasattr(gap, "check_finite"):
        return gap
    raise InputError("gap", gap, "must be a TimeFunction or a formula in t (a str), e.g. "
                     "TimeFunction.from_text('1e-3*(12 - 0.5*t)') or plan_reference(c, "
                     "'1e-3*(12 - 0.5*t)', ...): the planner needs f's exact derivatives, "
                     "which a Python function does not give")


def plan_reference(coefficients: Coefficients, gap: TimeFunction, *, x1_0: float,
                   v1_0: float | None, duration: float, u_max: float | None = None,
                   check_points: int = 2001, rtol: float = 1e-13) -> Reference:
    """Plan the admissible reference of Lemma 1 on ``[0, duration]``.

    Parameters
    ----------
    coefficients : Coefficients
        Coefficients of (6).
    gap : TimeFunction or str
        Gap f(t) [m] (or its formula in ``t``, :func:`as_gap`); must be
        positive and smooth (derivatives up to 5 finite) on the horizon.
    x1_0 : float
        x_r1(0) [m]; x_r2(0) = x_r1(0) - f(0).
    v1_0 : float or None
        xdot_r1(0) [m/s]; needed when chi3 != 0, ignored (a warning if it
        disagrees) when chi3 = 0, where the velocity is fixed by f.
    duration : float
        Horizon [s], > 0.
    u_max : float, optional
        Actuator limit [T/m]; times where |u_r| > u_max are warned about.
    check_points : int
        Grid on which positivity, finiteness and the warnings are checked.
    rtol : float
        Relative tolerance of the integration of (15).

    Returns
    -------
    Reference
        x_r(t) and u_r(t) with exact jets; ``warnings`` lists contact,
        unstable internal dynamics (chi4/chi3 > 0), an input beyond
        ``u_max`` and the failures of C1-C3 of Proposition 1.

    Raises
    ------
    InputError
        Non-positive horizon, a gap that is not positive or not finite (with
        the first offending time), identical robots (no reference exists), or
        a reference that leaves floating point (with the reason: chi4/chi3 > 0).

    Examples
    --------
    Lemma 1, case 1 (chi3 = alpha1 - alpha2 = 1 != 0): the planned
    positions keep the gap ``x_r1 - x_r2 = f``, (6) holds along
    (x_r, u_r), and the input (16) at t = 0 is, by hand,
    ``(2 * 11.008 - 1e-8 * 1e8 - 2 * 1e-3) / 7 = 3.002`` T/m (``xddot_r1(0)
    = h(0) / chi3 = 11.008`` m/s^2 from (15)):

    >>> import numpy as np
    >>> from lti_microbots.model.parameters import Coefficients
    >>> from lti_microbots.numerics.expressions import TimeFunction
    >>> from lti_microbots.planning.trajectory import plan_reference
    >>> c = Coefficients(a=(1.0, 2.0), alpha=(4.0, 3.0), e=(1e-8, 2e-8))
    >>> f = TimeFunction.from_text("1e-2*(1 + 0.1*t)")
    >>> ref = plan_reference(c, f, x1_0=5e-3, v1_0=0.0, duration=1.0)
    >>> t = np.array([0.0, 0.5, 1.0])
    >>> x = ref.state(t)                             # [p1, p2, v1, v2] at each t
    >>> bool(np.allclose(x[:, 0] - x[:, 1], f(t), rtol=1e-12, atol=0))
    True
    >>> bool(ref.residual(np.linspace(0.0, 1.0, 11)).max() < 1e-10)
    True
    >>> round(float(ref.input(t)[0]), 9)
    3.002
    >>> ref.warnings
    ()
    """
    gap, grid, fvals = _checked_gap(gap, duration, check_points)
    c = coefficients
    _refuse_identical_robots(c, gap)
    scale = max(abs(x1_0), float(np.max(np.abs(fvals))))
    atol_x = 1e-15 * max(scale, 1e-3)
    if c.same_sensitivity:
        sol, dense, v1_0, warnings = _integrate_position(c, gap, x1_0, v1_0, duration,
                                                         rtol=rtol, atol=atol_x)
    else:
        sol, dense, warnings = _integrate_velocity(c, gap, x1_0, v1_0, duration,
                                                   rtol=rtol, atol=atol_x)
    ref = Reference(c, gap, duration, float(x1_0), float(v1_0), (), dense)
    _refuse_unfollowed(ref, sol, grid)
    warnings += _plan_warnings(ref, grid, fvals, u_max)
    return Reference(c, gap, duration, float(x1_0), float(v1_0), tuple(warnings), dense)


def _checked_gap(gap, duration: float, check_points: int):
    """``(gap, grid, f(grid))``: the gap as a TimeFunction, finite with its rates and
    positive on ``check_points`` points of ``[0, duration]`` (InputError otherwise)."""
    if not (np.isfinite(duration) and duration > 0):
        raise InputError("duration", duration, "must be > 0", "s")
    if check_points < 2:
        raise InputError("points", check_points, "must be >= 2")
    gap = as_gap(gap)
    grid = np.linspace(0.0, duration, check_points)
    gap.check_finite(grid, 5, key="gap.expr")
    fvals = gap(grid)
    bad = ~(fvals > 0)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError("gap.expr", gap.text,
                         f"f(t) must be > 0 on [0, {duration:.6g}] s: "
                         f"f({grid[i]:.6g} s) = {fvals[i]:.6g} m")
    check_gap_rates(gap, duration=duration)  # work limit: refuse a gap the ODE (15) cannot follow
    return gap, grid, fvals


def _refuse_identical_robots(c: Coefficients, gap: TimeFunction) -> None:
    """Identical robots: (15) degenerates to 0 = h(t), a constraint on f, not an ODE."""
    if c.same_sensitivity and abs(c.chi4) <= 1e-12 * c.alpha[0] * max(c.a):
        raise InputError(
            "gap.expr", gap.text,
            f"identical robots (a1 = a2 = {c.a[0]:.6g} 1/s, alpha1 = alpha2 = "
            f"{c.alpha[0]:.6g}): chi3 = chi4 = 0, so (15) reduces to alpha1 f'' + "
            "alpha1 a2 f' + chi1 f^-4 = 0, a condition on f alone; Lemma 1 gives no "
            "reference for this gap")


def _integrate_position(c: Coefficients, gap: TimeFunction, x1_0: float, v1_0, duration: float,
                        *, rtol: float, atol: float):
    """Lemma 1.2 (chi3 = 0): the velocity is fixed by f, ``w = -h / chi4``; integrate x_r1.

    Returns ``(sol, dense, v1_0, warnings)``: the solve_ivp result, the dense
    output ``t -> [x_r1, xdot_r1]``, the velocity f fixes at t = 0 [m/s], and a
    warning when the given ``v1_0`` disagrees with it.
    """
    warnings = []
    proto = Reference(c, gap, duration, x1_0, 0.0 if v1_0 is None else v1_0)
    v_f = float(-proto._h_jet(np.array([0.0]), 0)[0, 0] / c.chi4)
    if v1_0 is not None and not np.isclose(v1_0, v_f, rtol=1e-3, atol=1e-9):
        warnings.append(
            f"chi3 = 0: xdot_r1(0) is fixed by f to {v_f * 1e3:.4g} mm/s; "
            f"the given v1 = {v1_0 * 1e3:.4g} mm/s is ignored")

    h_fast = _scalar_forcing(c, gap)

    def rhs(t, y):
        return [-h_fast(t) / c.chi4]

    sol = solve_ivp(rhs, (0.0, duration), [x1_0], method="DOP853", rtol=rtol,
                    atol=atol, dense_output=True)

    positions = StackedDenseOutput.of(sol.sol)

    def dense(t):
        t = np.asarray(t, float)
        return np.stack([positions(t)[0], -proto._h_jet(t, 0)[0] / c.chi4])

    return sol, dense, v_f, warnings


def _integrate_velocity(c: Coefficients, gap: TimeFunction, x1_0: float, v1_0, duration: float,
                        *, rtol: float, atol: float):
    """Lemma 1.1 (chi3 != 0): integrate (15) for ``[x_r1, xdot_r1]`` from ``(x1_0, v1_0)``.

    Returns ``(sol, dense, warnings)``: the solve_ivp result, its dense output
    and a warning when the internal dynamics are unstable (chi4/chi3 > 0).
    """
    if v1_0 is None:
        raise InputError("reference.v1", "<missing>", "is required when chi3 != 0")
    warnings = []
    lam = c.chi4 / c.chi3
    if lam > 0:
        warnings.append(
            f"internal dynamics unstable: chi4/chi3 = {lam:.4g} 1/s > 0, the reference "
            f"grows like exp({lam:.4g} t) (factor {np.exp(min(lam * duration, 700)):.3g} "
            f"over the horizon)")

    h_fast = _scalar_forcing(c, gap)

    def rhs(t, y):
        return [y[1], (c.chi4 * y[1] + h_fast(t)) / c.chi3]

    vscale = max(abs(v1_0), 1e-6)
    with _pywarnings.catch_warnings(), np.errstate(all="ignore"):
        # an unstable (15) overflows: say why below instead of scipy's RuntimeWarnings
        _pywarnings.simplefilter("ignore", RuntimeWarning)
        sol = solve_ivp(rhs, (0.0, duration), [x1_0, v1_0], method="DOP853", rtol=rtol,
                        atol=[atol, 1e-15 * max(vscale, 1e-3)], dense_output=True)
    return sol, StackedDenseOutput.of(sol.sol), warnings


def _refuse_unfollowed(ref: Reference, sol, grid) -> None:
    """Refuse a failed integration of (15), or a reference not finite on ``grid``, saying why."""
    c, gap, duration = ref.coefficients, ref.gap, ref.duration
    lam = 0.0 if c.same_sensitivity else c.chi4 / c.chi3

    def unstable_reason(t_fail: float) -> str:
        # the real cause of an overflowing reference (issue 12): chi4/chi3 > 0, not the ODE
        return (f"internal dynamics unstable: chi4/chi3 = {lam:.4g} 1/s > 0, the reference "
                f"grows like exp({lam:.4g} t) and leaves floating point at t = {t_fail:.6g} s "
                f"of the {duration:.6g} s horizon (exp({lam:.4g} x {duration:.6g}) "
                + ("overflows" if lam * duration > 709 else f"= {np.exp(lam * duration):.3g}")
                + "); shorten the horizon or choose robots with chi4/chi3 <= 0")

    if not sol.success:
        if lam > 0:
            raise InputError("gap.expr", gap.text, unstable_reason(float(sol.t[-1])))
        raise InputError("gap.expr", gap.text, f"the reference ODE (15) failed: {sol.message}")
    with np.errstate(all="ignore"):
        states = ref.state(grid)
    if not np.all(np.isfinite(states)):
        i = int(np.argmax(~np.all(np.isfinite(states), axis=1)))
        if lam > 0:
            raise InputError("gap.expr", gap.text, unstable_reason(float(grid[i])))
        raise InputError("gap.expr", gap.text,
                         f"the reference is not finite at t = {grid[i]:.6g} s")


def _plan_warnings(ref: Reference, grid, fvals, u_max: float | None) -> list[str]:
    """What the planned reference is worth warning about on ``grid``: contact, an input
    beyond ``u_max``, and the failures of C1-C3."""
    c = ref.coefficients
    warnings = []
    if c.contact_distance > 0:
        touch = fvals <= c.contact_distance
        if touch.any():
            warnings.append(
                f"contact: f(t) <= r1 + r2 = {c.contact_distance * 1e3:.4g} mm at "
                f"{describe_times(grid, touch)}")
    if u_max is not None:
        ur = ref.input(grid)
        over = np.abs(ur) > u_max
        if over.any():
            warnings.append(
                f"infeasible under the actuator limit: |u_r| > u_max = {u_max:.4g} T/m at "
                f"{describe_times(grid, over)} (max |u_r| = {np.max(np.abs(ur)):.4g} T/m)")
    conditions = check_conditions(c, ref.gap, grid)
    for key in ("C1", "C2", "C3"):
        if not conditions.satisfied[key]:
            warnings.append(f"{key} fails: {conditions.reasons[key]}")
    return warnings
