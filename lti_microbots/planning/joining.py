"""Planning from where the robots are: references that start at the measured state.

The paper's reference starts at x_r(0) from the scenario, and the robots start
elsewhere (sim1: 2 mm and 200 mm/s away), so a controller designed on the
linearization (8) starts where it does not hold. Two pieces fix that:

* :func:`join_gap` / :func:`plan_from_state`: a gap ``g = f + (1 - S(t/t_j)) c(t)``
  that starts with the robots' gap (and rate) and equals f(t) exactly from the
  join time on, and the Lemma 1 reference on it, starting exactly at x0;
* :func:`measured_reference`: first a *coast*, the robots' own motion under
  u = 0 for a few drag time constants (an exact solution of (6), so an
  admissible reference with u_r = 0) that lets the 200 mm/s velocity mismatch
  die out; then the joined reference from the state reached. Joining
  directly from x0 asks for |u_r| of 1.4 T/m (sim1) to 10^2 T/m (sim2, where
  chi3 = 0 fixes g''(0) from the velocities); after the coast it stays
  within u_max.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp

from ..base.errors import InputError
from ..model.parameters import Coefficients, finite_number
from ..model.plant import dynamics, jacobian_state
from ..numerics.expressions import T as TIME
from ..numerics.expressions import TimeFunction
from .optimal_join import _two_pieces
from .trajectory import Reference, describe_times, plan_reference

__all__ = ["join_gap", "plan_from_state", "smoothstep_weight", "shift_gap",
           "CoastJoinReference", "measured_reference", "default_coast_time"]


# ----------------------------------------------------------------------------
# Planning from where the robots are: a gap joined to f(t)
# ----------------------------------------------------------------------------

#: Smoothness of the joining step: S is C^JOIN_SMOOTHNESS at 0 and at 1 (at least).
JOIN_SMOOTHNESS = 8


def smoothstep_weight(s: sp.Expr, n: int) -> sp.Expr:
    """The weight ``1 - S(s)`` of the C^n polynomial smoothstep S, as a sympy expression.

    ``S(s) = s^(n+1) sum_{k=0}^{n} C(n+k, k) (1-s)^k`` (degree 2n + 1) rises
    from S(0) = 0 to S(1) = 1 with derivatives 1..n zero at both ends; by its
    symmetry ``S(s) + S(1-s) = 1``, ``1 - S(s) = (1-s)^(n+1) sum_k C(n+k, k) s^k``.
    That form is returned: a sum of positive terms on [0, 1] (no cancellation,
    unlike the expanded polynomial whose coefficients reach ~1e6 for n = 8),
    with the factor (1-s)^(n+1) that makes ``1 - S`` flat to order n at s = 1.

    Parameters
    ----------
    s : sympy.Expr
        The normalized time ``t / t_j`` (dimensionless).
    n : int
        Smoothness order, >= 0.

    Returns
    -------
    sympy.Expr
        ``1 - S(s)``, 1 at s = 0 and 0 at s = 1.

    Examples
    --------
    >>> import sympy as sp
    >>> from lti_microbots.planning.joining import smoothstep_weight
    >>> s = sp.Symbol("s")
    >>> sp.expand(smoothstep_weight(s, 1))           # 1 - (3 s^2 - 2 s^3)
    2*s**3 - 3*s**2 + 1
    """
    return (1 - s) ** (n + 1) * sp.Add(*[sp.Integer(math.comb(n + k, k)) * s**k
                                         for k in range(n + 1)])


def _join_correction(d: list[float], rate: float | None) -> sp.Expr:
    """The correction c(t) with ``c^(k)(0) = d[k]`` (see :func:`join_gap`)."""
    m = len(d)
    if rate is None:  # the Taylor polynomial
        return sp.Add(*[sp.Float(d[k] / math.factorial(k)) * TIME**k for k in range(m)])
    # c = d0 + int_0^t exp(-lam s) r(s) ds with r the Taylor polynomial of exp(lam t) c'(t):
    # r_k = r^(k)(0) = sum_j C(k, j) lam^(k-j) d[j+1]; and in closed form
    # int_0^t exp(-lam s) s^k / k! ds = (1 - exp(-lam t) sum_{j<=k} (lam t)^j / j!) / lam^(k+1)
    lam = float(rate)
    decay = sp.exp(-sp.Float(lam) * TIME)
    terms = [sp.Float(d[0])]
    for k in range(m - 1):
        r_k = sum(math.comb(k, j) * lam ** (k - j) * d[j + 1] for j in range(k + 1))
        partial = sp.Add(*[sp.Float(lam**j / math.factorial(j)) * TIME**j for j in range(k + 1)])
        terms.append(sp.Float(r_k / lam ** (k + 1)) * (1 - decay * partial))
    return sp.Add(*terms)


def _join_time(key: str, join_time) -> float:
    """``join_time`` [s] as a float if it is a finite number > 0 (errors name ``key``)."""
    join_time = finite_number(key, join_time, "s")
    if not join_time > 0:
        raise InputError(key, join_time, "must be > 0 (the time at which the gap joins f(t))",
                         "s")
    return join_time


def join_gap(gap: TimeFunction, g_init, *, join_time: float,
             key: str = "reference.join_time", rate: float | None = None) -> TimeFunction:
    """A gap g(t) that starts with prescribed derivatives and equals f(t) from ``join_time`` on.

    ``g(t) = f(t) + (1 - S(t / t_j)) c(t)`` on ``[0, t_j)`` and ``g = f`` for
    ``t >= t_j``, where

    * ``c(t) = sum_{k<m} (g_init[k] - f^(k)(0)) t^k / k!`` is the polynomial of
      degree ``m - 1`` (``m = len(g_init)``) that makes
      ``g^(k)(0) = g_init[k]`` for ``k < m`` (and ``g^(k)(0) = f^(k)(0)`` for
      ``m <= k <= n``);
    * ``S`` is the C^n polynomial smoothstep of :func:`smoothstep_weight`,
      ``n = max(8, gap.max_order)`` (degree 2n + 1 >= 17): its derivatives
      1..n vanish at 0 and at 1, so g is C^n everywhere, in particular at
      t = 0 and at the junction ``t_j`` where it meets f.

    With ``rate = lam`` the correction is instead
    ``c(t) = d0 + int_0^t exp(-lam s) r(s) ds`` (``d_k = g_init[k] - f^(k)(0)``,
    r the polynomial of degree m - 2 that gives ``c^(k)(0) = d_k``): the gap
    offset d0 is still removed by the slow step S, but the mismatch of the
    rates (g', g'', ...) dies out like ``exp(-lam t)``, the way the robots'
    velocities do under drag (``lam`` about the drag rates ``a``), and c stays
    bounded (``c -> d0 + sum_k r_k / lam^(k+1)``) instead of growing like
    ``t^(m-1)`` over the join window. Use it when g''(0) or g^(3)(0) differs
    much from f's (see :func:`plan_from_state`).

    For ``t < 0`` the weight is held at 1 (``g = f + c``), which keeps g
    C^n at t = 0 too. The expression is built directly in sympy (a Piecewise
    in :data:`~lti_microbots.numerics.expressions.T`; nothing is parsed or evaluated
    from text), so :class:`TimeFunction` gives exact derivatives, evaluated
    vectorised by numpy (``numpy.select`` over the pieces); ``g = f + 0``
    exactly from ``t_j`` on.

    Parameters
    ----------
    gap : TimeFunction
        f(t) [m].
    g_init : sequence of float
        ``(g(0), g'(0)[, g''(0), ...])`` [m, m/s, m/s^2, ...]; 1 to n + 1 finite numbers.
    join_time : float
        t_j [s], finite and > 0.
    key : str, optional
        Key named in the error for a bad ``join_time``.
    rate : float, optional
        Decay rate lam [1/s] (> 0, finite) of the rate mismatch; None (default):
        the polynomial c above.

    Returns
    -------
    TimeFunction
        g, with ``max_order = n`` and the key of ``gap``; its ``text`` says it is joined.

    Raises
    ------
    InputError
        ``join_time`` not finite or <= 0, ``g_init`` empty, too long or not
        finite, ``rate`` not finite or <= 0.

    Notes
    -----
    The k-th derivative of the correction scales like ``|c| / t_j^k`` times
    the k-th derivative of the step (which grows quickly with k for a
    degree-17 step), so short join times give large high derivatives of g,
    hence a large reference input (u_r involves g'' for chi3 != 0 and the
    third derivative of g for chi3 = 0).
    """
    join_time = _join_time(key, join_time)
    if rate is not None:
        rate = finite_number("reference.join_rate", rate, "1/s")
        if not rate > 0:
            raise InputError("reference.join_rate", rate, "must be > 0", "1/s")
    n = max(JOIN_SMOOTHNESS, int(gap.max_order))
    try:
        values = [float(v) for v in np.atleast_1d(np.asarray(g_init, dtype=float))]
    except (TypeError, ValueError):
        raise InputError("g_init", g_init, "must be a list of numbers (g(0), g'(0), ...)") from None
    if not 1 <= len(values) <= n + 1 or np.ndim(g_init) > 1:
        raise InputError("g_init", g_init, f"must hold 1 to {n + 1} numbers (g(0), g'(0), ...)")
    if not all(math.isfinite(v) for v in values):
        raise InputError("g_init", g_init, "must be finite")
    f0 = gap.check_finite(np.array([0.0]), len(values) - 1)[:, 0]
    c = _join_correction([float(values[k] - f0[k]) for k in range(len(values))], rate)
    tj = sp.Float(join_time)
    weight = smoothstep_weight(TIME / tj, n)
    correction = sp.Piecewise((c, TIME < 0), (weight * c, TIME < tj), (0, True))
    shown = ", ".join(f"{v:.6g}" for v in values)
    how = "" if rate is None else f", rate {rate:.6g} 1/s"
    text = (f"join at {join_time:.6g} s{how} from g(0..{len(values) - 1}) = [{shown}] "
            f"to {gap.text or gap.expr}")
    return TimeFunction(gap.expr + correction, text, n, gap.key)


def plan_from_state(coefficients: Coefficients, gap: TimeFunction, x0, *, duration: float,
                    join_time: float, u_max: float | None = None, rate: float | None = None,
                    u0: float | None = None, **kw) -> Reference:
    """The admissible reference of Lemma 1 that starts at the robots' state ``x0``.

    The gap is joined (:func:`join_gap`) so that the reference starts exactly at
    ``x0 = [p1, p2, v1, v2]`` and follows the gap f(t) from ``join_time`` on:

    * chi3 != 0: x_r1(0) = p1 and xdot_r1(0) = v1 are free initial conditions of
      (15); g(0) = p1 - p2 and g'(0) = v1 - v2 are matched.
    * chi3 = 0: xdot_r1 = -h/chi4 is fixed by the gap, so g''(0) is matched
      too, ``g''(0) = -(chi4 v1 + alpha1 a2 g'(0) + chi1 g(0)^-4) / alpha1``,
      which makes ``-h(0)/chi4 = v1``.

    ``u_r(0)`` is then fixed by x0 and the next derivative of g at 0 (g'' for
    chi3 != 0, g^(3) for chi3 = 0), taken from f. From a state far from the
    reference this can be a large input (sim1: about 1.4 T/m at t = 0 whatever
    the join time). With ``u0`` that derivative is matched too, to the value
    the plant (6) has at x0 under u = u0, so ``u_r(0) = u0``. With the
    default polynomial correction, large matched g''(0), g^(3)(0) make the
    joined gap swing widely over the join window (sim2, where chi3 = 0
    forces g''(0) of about 15 m/s^2: excursions of ~1 m and |u_r| ~ 1e2 T/m);
    ``rate`` (see :func:`join_gap`; about min(a)) lets that mismatch decay at
    the drag time scale instead, which keeps u_r small but makes the gap's
    high derivatives, hence the backstepping gains along the join, huge
    (|K| ~ 1e4 to 1e6 in the first milliseconds for sim1, sim2 at rate ~ a).
    A velocity mismatch of x0 is a fast mode of (6) (rates a_i, 1e2 to 1e3
    1/s) that dies out by itself within tens of ms; planning from the state
    reached after letting it settle keeps both u_r and the gains moderate.

    After ``join_time`` the gap is f(t), but the reference itself is not the one
    :func:`plan_reference` plans from the scenario's ``x_r1(0)``: x_r1 is
    shifted (and, for chi3 != 0, carries the homogeneous solution
    ``exp(chi4/chi3 t)`` of the changed initial velocity); the gap, hence the
    formation, is the same.

    Parameters
    ----------
    coefficients : Coefficients
        Coefficients of (6).
    gap : TimeFunction
        f(t) [m].
    x0 : sequence of 4 floats
        Robots' state [m, m, m/s, m/s]; p1 > p2.
    duration : float
        Horizon [s].
    join_time : float
        Time [s] from which the gap equals f; > 0 and finite (a warning if it
        exceeds ``duration``).
    u_max : float, optional
        Actuator limit [T/m], as for :func:`plan_reference`.
    rate : float, optional
        Passed to :func:`join_gap`: decay rate [1/s] of the mismatch of the
        gap's rates; None (default) for the polynomial correction.
    u0 : float, optional
        Reference input at t = 0 [T/m] to match (one more derivative of g);
        None (default) leaves that derivative to f.
    **kw
        Passed to :func:`plan_reference` (``check_points``, ``rtol``).

    Returns
    -------
    Reference
        Planned on the joined gap (so all of :func:`plan_reference`'s
        warnings apply to it), with ``join_time`` and ``base_gap = gap`` set and
        the extra warnings: joined gap within the contact distance during the
        join, join time beyond the horizon.

    Raises
    ------
    InputError
        ``join_time`` not finite or <= 0 (key ``reference.join_time``); ``x0``
        not 4 finite numbers or p1 <= p2 (key ``simulation.x0``); a joined gap
        that is not positive during the join (key ``reference.join_time``);
        and whatever :func:`plan_reference` refuses.
    """
    key = "reference.join_time"
    join_time = _join_time(key, join_time)
    try:
        state = np.asarray(x0, dtype=float)
    except (TypeError, ValueError):
        raise InputError("simulation.x0", x0, "must be 4 numbers [p1, p2, v1, v2]") from None
    if state.shape != (4,) or not np.all(np.isfinite(state)):
        raise InputError("simulation.x0", x0, "must be 4 finite numbers [p1, p2, v1, v2]")
    p1, p2, v1, v2 = (float(v) for v in state)
    if not p1 > p2:
        raise InputError("simulation.x0", list(state),
                         f"p1 = {p1:.6g} m must be > p2 = {p2:.6g} m (robot 1 ahead, gap > 0)")
    if not (np.isfinite(duration) and duration > 0):
        raise InputError("duration", duration, "must be > 0", "s")
    c = coefficients
    g0, g1 = p1 - p2, v1 - v2
    g_init = [g0, g1]
    if c.same_sensitivity:
        g_init.append(-(c.chi4 * v1 + c.alpha[0] * c.a[1] * g1 + c.chi1 * g0**-4) / c.alpha[0])
    if u0 is not None:
        u0 = finite_number("reference.u0", u0, "T/m")
        xdot = dynamics(0.0, state, u0, c)
        if c.same_sensitivity:  # g^(3) = d/dt (F3 - F4): u enters with alpha1 - alpha2 = 0
            jac = jacobian_state(state, c)
            g_init.append(float((jac[2] - jac[3]) @ xdot))
        else:  # g'' = F3 - F4 at (x0, u0)
            g_init.append(float(xdot[2] - xdot[3]))
    joined = join_gap(gap, g_init, join_time=join_time, key=key, rate=rate)

    warnings: list[str] = []
    window = np.linspace(0.0, min(join_time, duration), 4001)
    gvals = joined(window)
    bad = ~(gvals > 0)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(key, join_time,
                         f"the joined gap from g(0) = {g0 * 1e3:.4g} mm, g'(0) = "
                         f"{g1 * 1e3:.4g} mm/s reaches g({window[i]:.4g} s) = "
                         f"{gvals[i] * 1e3:.4g} mm <= 0 (the robots would cross); "
                         "try another join time", "s")
    if join_time > duration:
        error = float(gvals[-1] - gap(window[-1]))
        warnings.append(
            f"join: join_time = {join_time:.4g} s exceeds the horizon {duration:.4g} s; the "
            f"reference never reaches f(t) (gap g - f = {error * 1e3:.4g} mm at the end)")
    if c.contact_distance > 0:
        touch = gvals <= c.contact_distance
        if touch.any():
            i = int(np.argmin(gvals))
            warnings.append(
                f"join: the joined gap comes within the contact distance r1 + r2 = "
                f"{c.contact_distance * 1e3:.4g} mm at {describe_times(window, touch)} "
                f"(min g = {gvals[i] * 1e3:.4g} mm at t = {window[i]:.4g} s)")

    ref = plan_reference(c, joined, x1_0=p1, v1_0=None if c.same_sensitivity else v1,
                         duration=duration,
                         u_max=u_max, **kw)
    if c.same_sensitivity and not np.isclose(ref.v1_0, v1, rtol=1e-9, atol=1e-12):
        warnings.append(  # not expected: g''(0) is chosen so that -h(0)/chi4 = v1
            f"join: chi3 = 0, the planned xdot_r1(0) = {ref.v1_0 * 1e3:.6g} mm/s differs from "
            f"v1 = {v1 * 1e3:.6g} mm/s")
    return replace(ref, warnings=ref.warnings + tuple(warnings), join_time=join_time,
                   base_gap=gap)


# ----------------------------------------------------------------------------
# Coast, then join
# ----------------------------------------------------------------------------

#: The coast lasts this many of the slower robot's drag time constants 1/min(a_i).
COAST_TIME_CONSTANTS = 10.0


def default_coast_time(coefficients: Coefficients) -> float:
    """``COAST_TIME_CONSTANTS / min(a_i)`` [s]: the velocity mismatch decays by e^-10.

    Parameters
    ----------
    coefficients : Coefficients
        Coefficients of (6); min(a_i) [1/s] is the slower drag rate.

    Returns
    -------
    float
        The coast time [s].
    """
    return float(COAST_TIME_CONSTANTS / min(coefficients.a))


def shift_gap(gap: TimeFunction, *, delay: float) -> TimeFunction:
    """``t -> f(t + delay)`` as a :class:`TimeFunction` (exact derivatives kept).

    Parameters
    ----------
    gap : TimeFunction
        f(t) [m].
    delay : float
        Time shift [s].

    Returns
    -------
    TimeFunction
        f(t + delay) [m], with the text, derivative order and key of ``gap``.
    """
    return TimeFunction(gap.expr.subs(TIME, TIME + sp.Float(delay, 17)), text=gap.text,
                        max_order=gap.max_order, key=gap.key)


@dataclass(frozen=True)
class CoastJoinReference:
    """An admissible reference that coasts from x0 under u = 0, then joins f(t).

    On ``[0, coast_time)`` the reference is the plant's own motion from x0
    with ``u_r = 0`` (an exact solution of (6)); from ``coast_time`` on it is
    the Lemma 1 reference ``joined`` (:func:`plan_from_state`, in the local time
    ``t - coast_time``) whose gap equals f(t) from ``coast_time + join_time`` on.
    It offers what the tvlqr/lqg design and the kernel need (``state``,
    ``input``, ``coefficients``, ``duration``, ``warnings``); its gap is not
    one formula on the whole horizon, so backstepping (which differentiates
    the gap) is not offered on it.

    Attributes
    ----------
    coefficients : Coefficients
        Coefficients of (6).
    duration : float
        Horizon [s].
    x0 : tuple of 4 floats
        The state it starts at [m, m, m/s, m/s].
    coast_time, join_time : float
        Length of the coast [s], and the time after it at which the gap equals
        f [s].
    joined : Reference
        The Lemma 1 reference after the coast (local time ``t - coast_time``).
    base_gap : TimeFunction
        The user's f(t) (absolute time).
    warnings : tuple of str
        The planner's warnings (those of ``joined``, and the coast's).
    _coast : callable or None
        Internal: dense output ``t -> x(t)`` of the coast [m, m, m/s, m/s].
    """

    coefficients: Coefficients
    duration: float
    x0: tuple
    coast_time: float
    join_time: float
    joined: Reference
    base_gap: TimeFunction
    warnings: tuple = ()
    _coast: Callable | None = field(default=None, repr=False, compare=False)

    def state(self, t) -> np.ndarray:
        """x_r(t), shape (N, 4)."""
        return _two_pieces(t, self.coast_time, lambda s: self._coast(s).T,
                           lambda s: self.joined.state(s - self.coast_time))

    def input(self, t) -> np.ndarray:
        """u_r(t) [T/m], shape (N,): 0 during the coast."""
        t = np.atleast_1d(np.asarray(t, float))
        out = np.zeros(t.size)
        m = t >= self.coast_time
        if m.any():
            out[m] = self.joined.input(t[m] - self.coast_time)
        return out

    def gap_values(self, t) -> np.ndarray:
        """p_r1 - p_r2 [m] along the reference."""
        x = self.state(t)
        return x[:, 0] - x[:, 1]

    def state_matrix(self, t) -> np.ndarray:
        """A(t) of (8) along the reference, (N, 4, 4)."""
        return jacobian_state(self.state(t), self.coefficients)

    @property
    def gap(self) -> _JoinedGap:
        """The reference's gap p_r1 - p_r2 as a function of t (values only, no jets)."""
        return _JoinedGap(self)

    def residual(self, t) -> np.ndarray:
        """Relative residual of (6) along the reference, per sample.

        After the coast: the joined reference's own (exact derivatives). During
        the coast: the derivative of the dense solution by a central difference
        (step 1e-6 of the coast), against (6) with u = 0.
        """
        t = np.atleast_1d(np.asarray(t, float))
        out = np.zeros(t.size)
        m = t < self.coast_time
        if (~m).any():
            out[~m] = self.joined.residual(t[~m] - self.coast_time)
        if m.any():
            h = 1e-6 * self.coast_time
            tm = np.clip(t[m], h, self.coast_time - h)
            xd = (self._coast(tm + h) - self._coast(tm - h)).T / (2 * h)
            rhs = dynamics(tm, self._coast(tm).T, 0.0, self.coefficients)
            scale = np.max(np.abs(xd), axis=0)
            scale = np.where(scale > 0, scale, 1.0)
            out[m] = np.max(np.abs(xd - rhs) / scale, axis=-1)
        return out


@dataclass(frozen=True)
class _JoinedGap:
    """The gap of a :class:`CoastJoinReference`: callable on t, with a text for messages."""

    reference: CoastJoinReference

    @property
    def text(self) -> str:
        r = self.reference
        return (f"{r.base_gap.text} (coast {r.coast_time:.4g} s, joined at "
                f"{r.coast_time + r.join_time:.4g} s)")

    def __call__(self, t) -> np.ndarray:
        return self.reference.gap_values(t)


#: Coast lengths tried by :func:`measured_reference`, as fractions of :func:`default_coast_time`.
COAST_FRACTIONS = (1.0, 0.5, 0.25, 0.0)


def measured_reference(coefficients: Coefficients, gap: TimeFunction, x0, *, duration: float,
                       join_time: float, coast_time: float | None = None,
                       u_max: float | None = None, sample_time: float | None = None
                       ) -> CoastJoinReference:
    """The reference that starts at the robots' state x0: coast, then join f(t).

    With ``coast_time`` given, that coast. Without, the rule: try the coasts
    :data:`COAST_FRACTIONS` x :func:`default_coast_time` (the full coast first) and
    keep the first whose joined reference respects the actuator limit
    (max |u_r| <= u_max over the horizon); if none does, the one with the
    smallest max |u_r| (its warnings say so). A coast that cannot be joined
    (the joined gap would cross) is skipped; if every one fails, the last error
    is raised.

    Parameters
    ----------
    coefficients : Coefficients
        Coefficients of (6).
    gap : TimeFunction
        The user's f(t) [m] (absolute time).
    x0 : sequence of 4 floats
        The robots' state at t = 0 [m, m, m/s, m/s]; p1 > p2.
    duration : float
        Horizon [s].
    join_time : float
        Time [s] after the coast at which the gap equals f.
    coast_time : float, optional
        Length of the coast [s], >= 0; None applies the rule above.
    u_max : float, optional
        Actuator limit [T/m] the rule tries to respect.
    sample_time : float, optional
        Controller period [s]; the coast is rounded up to a multiple of it.

    Returns
    -------
    CoastJoinReference
        The coast, then the Lemma 1 reference joining f(t).

    Raises
    ------
    InputError
        The robots start in contact, a coast or join beyond the horizon, or
        every coast failed (the last error).
    """
    if coast_time is not None:
        return _coast_and_join(coefficients, gap, x0, duration, join_time=join_time,
                               coast_time=coast_time, u_max=u_max, sample_time=sample_time)
    base = default_coast_time(coefficients)
    grid = np.linspace(0.0, duration, 2001)
    best, best_u, error = None, np.inf, None
    for frac in COAST_FRACTIONS:
        try:
            ref = _coast_and_join(coefficients, gap, x0, duration, join_time=join_time,
                                  coast_time=frac * base, u_max=u_max, sample_time=sample_time)
        except InputError as exc:
            error = exc
            continue
        peak = float(np.max(np.abs(ref.input(grid))))
        if u_max is None or peak <= u_max:
            return ref
        if peak < best_u:
            best, best_u = ref, peak
    if best is None:
        raise error
    return best


def _coast_and_join(coefficients: Coefficients, gap: TimeFunction, x0, duration: float, *,
                    join_time: float, coast_time: float, u_max: float | None = None,
                    sample_time: float | None = None) -> CoastJoinReference:
    """One coast of ``coast_time`` [s] (>= 0), then the join (see :func:`measured_reference`).

    Parameters
    ----------
    coefficients : Coefficients
    gap : TimeFunction
        The user's f(t) [m].
    x0 : 4 floats
        Initial state [m, m, m/s, m/s].
    duration : float
        Horizon [s].
    join_time : float
        Time [s] after the coast at which the gap equals f.
    coast_time : float, optional
        Length of the coast [s] (default :func:`default_coast_time`), rounded up
        to a multiple of ``sample_time`` when given.
    u_max : float, optional
        Actuator limit [T/m] (warned about when |u_r| exceeds it).

    Raises
    ------
    InputError
        A coast that touches (gap <= contact distance), a coast or join beyond
        the horizon, and whatever :func:`plan_from_state` refuses.
    """
    c = coefficients
    x0 = np.asarray(x0, float)
    tc = finite_number("reference.coast_time", coast_time, "s")
    if not tc >= 0:
        raise InputError("reference.coast_time", tc, "must be >= 0", "s")
    if sample_time is not None and 0 < tc < duration:  # (1e308 / Ts overflows: test first)
        tc = math.ceil(tc / sample_time - 1e-9) * sample_time
    if not tc < duration:
        raise InputError("reference.coast_time", tc,
                         f"must be < the horizon {duration:.6g} s", "s")
    if not x0[0] - x0[1] > c.contact_distance:
        raise InputError("simulation.x0", list(x0), "the robots start in contact")
    if tc > 0:
        def event(t, x):
            return (x[0] - x[1]) - c.contact_distance

        event.terminal = True
        sol = solve_ivp(lambda t, x: dynamics(t, x, 0.0, c), (0.0, tc), x0, method="DOP853",
                        rtol=1e-12, atol=1e-15, dense_output=True, events=event)
        if sol.t_events[0].size:
            raise InputError("reference.coast_time", tc,
                             f"the robots touch at t = {sol.t_events[0][0]:.4g} s while coasting "
                             "under u = 0: start = 'measured' cannot plan from this state", "s")
        coast, xc = sol.sol, sol.y[:, -1]
    else:
        coast, xc = None, x0
    joined = plan_from_state(c, shift_gap(gap, delay=tc), xc, duration=duration - tc,
                             join_time=join_time,
                             u_max=u_max)
    note = (f"start = 'measured': coast under u = 0 for {tc:.4g} s from x0, then the gap joins "
            f"f(t) at t = {tc + join_time:.4g} s")
    return CoastJoinReference(c, float(duration), tuple(float(v) for v in x0), float(tc),
                              float(join_time), joined, gap,
                              tuple(f"after the coast (times from t = {tc:.4g} s): {w}"
                                    for w in joined.warnings) + (note,), coast)
