"""Work limits and magnitude rules for untrusted scenarios (docs/limits.md).

A scenario file comes from a stranger. Besides the per-key rules of
:mod:`lti_microbots.scenario.load` (finite numbers, positive radii, ...) this
module states

* **work limits**: every array whose size follows from the input is sized
  before it is allocated (:func:`check_samples`, :func:`check_points`), and
  the horizon may span only so many of the problem's time scales
  (:func:`check_time_scales`, :func:`check_gap_rates`), so nothing accepted
  runs for minutes;
* **magnitude rules** with a numerical meaning, checked at load
  (:func:`check_magnitudes`) and when an observer is designed
  (:func:`check_observer_stds`): positions within a stated multiple of the
  gap, noise below one gap, coefficients whose terms of (6) double precision
  can hold side by side.

Every refusal is an :class:`~lti_microbots.base.errors.InputError` naming the key,
the value and the rule. The scales used:

* the length scale ``L = f(0)`` [m], the reference gap at t = 0;
* the rate ``a_max = max(a_i)`` [1/s] (one drag time is ``1 / a_max``);
* the velocity scale ``V = L a_max`` [m/s] (one gap per drag time);
* the input scale ``U`` [T/m]: ``u_max``, or 0.2 T/m without a limit.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError

__all__ = [
    "MAX_SAMPLES",
    "MAX_POINTS",
    "MAX_DRAG_TIME_CONSTANTS",
    "MAX_TIME_CONSTANTS",
    "MIN_TIME_CONSTANTS",
    "MIN_WINDOW_FRACTION",
    "MAX_GAP_TIME_SCALES",
    "GAP_CHECK_POINTS",
    "GAP_TAYLOR_TOL",
    "POSITION_RANGE",
    "NOISE_GAP_FRACTION",
    "COEFFICIENT_RANGE",
    "STD_RANGE",
    "NOMINAL_INPUT_SCALE",
    "MAX_MANEUVER_INTERVALS",
    "MAX_MANEUVER_EVALUATIONS",
    "MAX_SHOOTING_STEPS",
    "MAX_SHOOTING_SUBSTEPS",
    "MAX_SHOOTING_WORK",
    "Scales",
    "check_samples",
    "check_points",
    "check_time_scales",
    "check_window",
    "check_magnitudes",
    "input_reach",
    "check_gap_rates",
    "check_observer_stds",
    "check_std_ceiling",
    "scales_of",
]

#: Most controller samples ``duration / sample_time`` of one closed-loop run (work limit:
#: about 4 times sim2's 25 000; a run of this size takes well under a minute).
MAX_SAMPLES = 100_000
#: Most samples ``--points`` of a plan, controllability or observability grid.
MAX_POINTS = 100_001
#: Most drag time constants the horizon may span: ``duration * a_i <= 2e4`` (7 times
#: sim2's 2785). The stiff Gramian integrations fail near 3e7 (measured), and
#: ``controllability --out`` (four cross-check Gramians and the sliding windows) costs
#: about 0.4 ms per time constant: 23 s at 5.6e4 (sim2 over 100 s), so about 8 s here.
MAX_DRAG_TIME_CONSTANTS = 2e4
#: Most time constants of the internal rate |chi4/chi3| of (15) and of the gains k_i
#: [1/s] the horizon may span: ``duration * rate <= 1e6``.
MAX_TIME_CONSTANTS = 1e6
#: Fewest drag time constants the horizon must span: ``duration * max(a) >= 1e-6``.
MIN_TIME_CONSTANTS = 1e-6
#: Shortest sliding-Gramian window as a fraction of the horizon: ``window >= 1e-6 duration``
#: (t and t + window then differ by more than 4e9 roundings of t).
MIN_WINDOW_FRACTION = 1e-6
#: Most gap time scales the horizon may span: ``duration / tau_f <= 1000`` with
#: ``tau_f = min_k (f / |f^(k)|)^(1/k)``, k = 1..5 (the planner's ODE steps follow f).
MAX_GAP_TIME_SCALES = 1000.0
#: Grid on which the gap's rates are checked (20 points per allowed time scale).
GAP_CHECK_POINTS = 20_001
#: Largest relative miss of the order-5 Taylor step between neighbouring grid points.
GAP_TAYLOR_TOL = 1e-3
#: |positions| <= 1e3 L and |velocities| <= 1e3 V: the integrator's local error
#: (1e-9 relative) then stays below 1e-6 of the gap.
POSITION_RANGE = 1e3
#: Measurement noise std <= 1 L on positions (and <= 1 V on velocities): a noisier
#: measurement cannot tell the robots' order.
NOISE_GAP_FRACTION = 1.0
#: Range of the dimensionless groups of the coefficients: ``alpha_i U / (a_max^2 L)`` and
#: ``e_i / (a_max^2 L^5)`` <= 1e12 (the products in (13) and Gamma(t) stay in double
#: range), the input's reach over the horizon >= 1e-12 L (its effect is not lost in the
#: rounding of positions |p| <= 1e3 L), ``a_min / a_max`` >= 1e-12.
COEFFICIENT_RANGE = 1e12
#: Observer standard deviations must lie in [1e-9, 1e3] times their scale (L, V, or
#: alpha_max U for accelerations): their squares then form a covariance the filter can
#: invert and update in double precision.
STD_RANGE = (1e-9, 1e3)
#: Input scale [T/m] without ``u_max`` (the default input weight scale).
NOMINAL_INPUT_SCALE = 0.2
#: Largest ``[maneuver] intervals``: every shot of the planner integrates M pieces (and
#: their sensitivities), SLSQP has M unknowns and M (N - 1) path constraints, the
#: least-squares warm start an SVD of an (M + N - 1) x M Jacobian a step. Measured on row3
#: with the work limit below spent (docs/limits.md; 2 shared cores, load about 3): the
#: whole ``plan`` command takes 35 s at M = 50 and 61 s at M = 100, so M <= 50.
MAX_MANEUVER_INTERVALS = 50
#: Work limit of one maneuver plan: right-hand-side evaluations of the row's model (with
#: its sensitivities) in the optimizer's shots (docs/limits.md); row3 needs 5.1e5, row4
#: 9.2e5 (row4-reach more: analysis/nrobots_report.py lifts the limit).
MAX_MANEUVER_EVALUATIONS = 1_000_000
#: Largest transcription of the reachability check of a row's ``[maneuver]``
#: (``reports.nonlinear.maneuver_reachability``): RK4 steps in the CasADi graph, pieces x
#: ``ceil(2 a_max h)``. row3 and row4 need 1660 (built in 0.8 and 1.8 s); a larger one is
#: not posed (the verdict says so). docs/limits.md.
MAX_SHOOTING_STEPS = 2500
#: And at most this many RK4 steps in one piece: the piece function is one SX graph that
#: CasADi expands and differentiates twice, at a cost growing with its length (row3 and
#: row4: 83; a 2-piece ``duration = 3`` row, 1200 a piece, took 2 x 30 s to build).
MAX_SHOOTING_SUBSTEPS = 200
#: Work limit of one reachability solve: RK4 steps x IPOPT iterations (IPOPT's
#: ``max_iter = min(500, MAX_SHOOTING_WORK // steps)``). Measured: about 6e-5 s of one core
#: per step-iteration (row4 at 2 s: 1660 x 79 = 1.3e5 in 7.5 s, then IPOPT reports
#: Infeasible_Problem_Detected; row3 1660 x 12), so a solve stays under ~20 s.
MAX_SHOOTING_WORK = 300_000


def _g(x: float) -> str:
    return f"{x:.3g}"


# ---------------------------------------------------------------------------
# work limits


def check_samples(*, duration: float, sample_time: float, key: str = "simulation.sample_time"
                  ) -> int:
    """Number of controller periods ``floor(duration / sample_time)``, refused beyond the limit.

    Parameters
    ----------
    duration : float
        Horizon [s], > 0.
    sample_time : float
        Controller period Ts [s], > 0.
    key : str
        Key named in the error.

    Returns
    -------
    int
        The number of periods (the grid has one more sample).

    Raises
    ------
    InputError
        If ``duration / sample_time`` exceeds :data:`MAX_SAMPLES` (or overflows).
    """
    with np.errstate(all="ignore"):
        ratio = float(np.float64(duration) / np.float64(sample_time))
    if not (math.isfinite(ratio) and ratio <= MAX_SAMPLES * (1 + 1e-9)):  # rounding of T/Ts
        raise InputError(key, sample_time,
                         f"gives duration / sample_time = {ratio:.3g} samples; the work limit "
                         f"is {MAX_SAMPLES} samples per run (Ts >= "
                         f"{duration / MAX_SAMPLES:.3g} s for duration = {duration:.6g} s)", "s")
    return int(math.floor(ratio + 1e-9))


def check_points(points, *, key: str = "--points") -> int:
    """A grid size: an integer in ``[2, MAX_POINTS]``.

    Parameters
    ----------
    points : int
        Number of grid points asked for.
    key : str, optional
        Key named in the error (the CLI flag by default).

    Returns
    -------
    int
        ``points`` as a Python int.

    Raises
    ------
    InputError
        If ``points`` is not an integer (bools refused), is below 2 or above
        :data:`MAX_POINTS`.
    """
    if isinstance(points, bool) or not isinstance(points, (int, np.integer)) or points < 2:
        raise InputError(key, points, "must be an integer >= 2")
    if points > MAX_POINTS:
        raise InputError(key, points, f"must be <= {MAX_POINTS} (work limit)")
    return int(points)


def check_window(window: float, *, duration: float, key: str = "--window") -> float:
    """A sliding-Gramian window [s] of at least :data:`MIN_WINDOW_FRACTION` of the horizon.

    Parameters
    ----------
    window : float
        Window length [s].
    duration : float
        Horizon [s] the windows slide over.
    key : str, optional
        Key named in the error (the CLI flag by default).

    Returns
    -------
    float
        ``window`` [s] as a float.

    Raises
    ------
    InputError
        If ``window < MIN_WINDOW_FRACTION * duration``.
    """
    if not window >= MIN_WINDOW_FRACTION * duration:
        raise InputError(key, window,
                         f"must be >= {MIN_WINDOW_FRACTION:g} x duration = "
                         f"{MIN_WINDOW_FRACTION * duration:.3g} s (shorter windows are not "
                         "resolved against the time t in double precision)", "s")
    return float(window)


def check_time_scales(coefficients, duration: float, *, gains=None, prefix: str = "",
                      design: bool = False) -> None:
    """The horizon spans a bounded number of each time scale of the problem.

    Parameters
    ----------
    coefficients : Coefficients
        a_i [1/s], alpha_i, chi.
    duration : float
        Horizon [s].
    gains : sequence of float, optional
        Backstepping gains k_i [1/s].
    prefix : str
        ``"derived "`` or ``"normalized."``/``"truth."``: how the coefficient keys are named.
    design : bool
        The coefficients were derived from ``[design]`` (named in the rule).

    Raises
    ------
    InputError
        ``duration * a_i > MAX_DRAG_TIME_CONSTANTS``; ``duration * rate >
        MAX_TIME_CONSTANTS`` for the internal rate |chi4/chi3| of (15) or a gain;
        ``duration * max(a) < MIN_TIME_CONSTANTS``.
    """
    src = " (from design.radius, density, wall_ratio, viscosity)" if design else ""
    a = coefficients.a
    for i, ai in enumerate(a):
        if ai * duration > MAX_DRAG_TIME_CONSTANTS:
            raise InputError(f"{prefix}a[{i}]", ai,
                             f"the horizon duration = {duration:.6g} s spans duration * a = "
                             f"{_g(ai * duration)} drag time constants{src}; the work limit "
                             f"is {MAX_DRAG_TIME_CONSTANTS:g}", "1/s")
    if max(a) * duration < MIN_TIME_CONSTANTS:
        raise InputError("simulation.duration", duration,
                         f"spans duration * max(a) = {_g(max(a) * duration)} drag time "
                         f"constants; it must span at least {MIN_TIME_CONSTANTS:g} (shorter "
                         "horizons see no dynamics)", "s")
    if not coefficients.same_sensitivity:
        with np.errstate(all="ignore"):
            lam = abs(float(np.float64(coefficients.chi4) / np.float64(coefficients.chi3)))
        if not (math.isfinite(lam) and lam * duration <= MAX_TIME_CONSTANTS):
            raise InputError(f"{prefix}alpha", list(coefficients.alpha),
                             f"the internal rate |chi4/chi3| = {_g(lam)} 1/s of (15) times "
                             f"duration = {duration:.6g} s is {_g(lam * duration)}; the work "
                             f"limit is {MAX_TIME_CONSTANTS:g} time constants (alpha1 and "
                             "alpha2 nearly equal but not equal?)")
    if gains is not None:
        for i, k in enumerate(gains):
            if k * duration > MAX_TIME_CONSTANTS:
                raise InputError(f"controller.gains[{i}]", k,
                                 f"a rate [1/s]: duration * k = {_g(k * duration)} exceeds "
                                 f"the work limit of {MAX_TIME_CONSTANTS:g} time constants")


# ---------------------------------------------------------------------------
# magnitudes


class Scales:
    """Length, rate, velocity and input scales of a scenario (see the module docstring).

    Parameters
    ----------
    length : float
        L = f(0) [m], > 0.
    rate : float
        a_max [1/s].
    input_scale : float
        U [T/m].
    """

    def __init__(self, *, length: float, rate: float, input_scale: float):
        self.length = float(length)
        self.rate = float(rate)
        self.velocity = self.length * self.rate
        self.input_scale = float(input_scale)

    def state(self, i: int) -> float:
        """Scale of state component ``i`` of [p1, p2, v1, v2]: L or V."""
        return self.length if i < 2 else self.velocity


def scales_of(coefficients, gap, *, u_max) -> Scales | None:
    """The scales of a scenario; None when f(0) is not a finite positive length.

    (A gap with f(0) <= 0 is refused when the reference is planned.)

    Parameters
    ----------
    coefficients : Coefficients
        Coefficients of (6); the rate scale is ``max(a_i)`` [1/s].
    gap : TimeFunction
        Reference gap f(t) [m]; the length scale is f(0).
    u_max : float or None
        Actuator limit [T/m]; None takes :data:`NOMINAL_INPUT_SCALE`.

    Returns
    -------
    Scales or None
        The scales, or None when f(0) cannot be evaluated or is not > 0.
    """
    try:
        f0 = float(gap(0.0))
    except Exception:  # noqa: BLE001 - any failure: no scale, the planner will say why
        return None
    if not (math.isfinite(f0) and f0 > 0):
        return None
    u = NOMINAL_INPUT_SCALE if u_max is None else float(u_max)
    return Scales(length=f0, rate=max(coefficients.a), input_scale=u)


def input_reach(*, alpha: float, a: float, duration: float, u: float) -> float:
    """Distance [m] the input ``u`` [T/m], held from rest, moves a robot over ``duration`` [s].

    ``x(T) = alpha u (a T - 1 + exp(-a T)) / a^2`` (drag only, no dipole force);
    ``alpha u T^2 / 2`` when ``a T`` is small.

    Parameters
    ----------
    alpha : float
        Magnetic sensitivity alpha_i [m/s^2 per T/m].
    a : float
        Drag coefficient a_i [1/s].
    duration : float
        Time T the input is held [s].
    u : float
        Input [T/m].

    Returns
    -------
    float
        x(T) [m].

    Examples
    --------
    With little drag (a T << 1) the robot accelerates freely, ``alpha u T^2 / 2``:

    >>> from lti_microbots.base.limits import input_reach
    >>> round(input_reach(alpha=2.0, a=1e-6, duration=3.0, u=0.5), 6)
    4.5
    """
    with np.errstate(all="ignore"):
        at = np.float64(a) * duration
        if at < 1e-4:
            return float(np.float64(alpha) * u * duration * duration / 2.0)
        return float(np.float64(alpha) * u * (at + np.expm1(-at)) / (np.float64(a) * a))


def _coefficient_groups(coefficients, scales: Scales, duration: float, prefix: str,
                        design: bool):
    lo, hi = 1.0 / COEFFICIENT_RANGE, COEFFICIENT_RANGE
    L, r, U = scales.length, scales.rate, scales.input_scale
    src_a = " (from design.magnetic_ratio, density, magnetization)" if design else ""
    src_e = " (from design.radius, magnetic_ratio, density, magnetization)" if design else ""
    for i, al in enumerate(coefficients.alpha):
        with np.errstate(all="ignore"):
            g = float(np.float64(al) * U / (r * r * L))
        if not g <= hi:
            raise InputError(f"{prefix}alpha[{i}]", al,
                             f"alpha_i U / (a_max^2 f(0)) = {_g(g)} (U = {_g(U)} T/m, a_max = "
                             f"{_g(r)} 1/s, f(0) = {_g(L)} m) must be <= {hi:g}: the products "
                             f"of the coefficients in (13) and Gamma(t) would leave double "
                             f"precision{src_a}", "m/s^2 per T/m")
        reach = input_reach(alpha=al, a=coefficients.a[i], duration=duration, u=U) / L
        if not reach >= lo:
            raise InputError(f"{prefix}alpha[{i}]", al,
                             f"the input U = {_g(U)} T/m moves robot {i + 1} by {_g(reach)} "
                             f"f(0) over the horizon; it must be >= {lo:g} f(0) (f(0) = "
                             f"{_g(L)} m), else its effect is lost in the rounding of the "
                             f"positions{src_a}", "m/s^2 per T/m")
    for i, e in enumerate(coefficients.e):
        with np.errstate(all="ignore"):
            g = float(np.float64(e) / (r * r * L**5))
        if not g <= hi:
            raise InputError(f"{prefix}e[{i}]", e,
                             f"e_i / (a_max^2 f(0)^5) = {_g(g)} must be <= {hi:g}: the dipole "
                             f"term of (6) would swamp every other in rounding{src_e}", "m^5/s^2")
    a_min = min(coefficients.a)
    if not a_min / r >= lo:
        i = int(np.argmin(coefficients.a))
        raise InputError(f"{prefix}a[{i}]", a_min,
                         f"a_min / a_max = {_g(a_min / r)} must be >= {lo:g} (the smaller drag "
                         "would be lost in the rounding of a1 - a2 in chi2)", "1/s")


def check_magnitudes(scenario_parts: dict) -> None:
    """Refuse physically absurd magnitudes of a scenario at load.

    Parameters
    ----------
    scenario_parts : dict
        ``coefficients``, ``design`` (bool: derived from [design]), ``truth``
        (Coefficients or None), ``gap`` (TimeFunction), ``reference``
        (ReferenceSpec), ``controller`` (ControllerSpec), ``simulation``
        (SimulationSpec, noise as 4 values). Without a simulation, controller,
        reference or gap (a file for ``params`` only) nothing is checked.

    Raises
    ------
    InputError
        Naming the key, the value and the rule (see docs/limits.md).
    """
    c = scenario_parts["coefficients"]
    design = scenario_parts["design"]
    sim = scenario_parts["simulation"]
    ctl = scenario_parts["controller"]
    ref = scenario_parts["reference"]
    truth = scenario_parts.get("truth")
    prefix = "derived " if design else "normalized."
    if sim is None or ctl is None or ref is None or scenario_parts.get("gap") is None:
        return  # a scenario without these tables (params only): nothing to bound here
    check_samples(duration=sim.duration, sample_time=sim.sample_time)
    check_time_scales(c, sim.duration, gains=ctl.gains, prefix=prefix, design=design)
    if truth is not None:
        check_time_scales(truth, sim.duration, prefix="truth.")
    scales = scales_of(c, scenario_parts["gap"], u_max=ctl.u_max)
    if scales is None:
        return
    _coefficient_groups(c, scales, sim.duration, prefix, design)
    if truth is not None:
        _coefficient_groups(truth, scales, sim.duration, "truth.", False)
    L, V = scales.length, scales.velocity
    where = f"f(0) = {_g(L)} m"
    for i, x in enumerate(sim.x0):
        s = scales.state(i)
        if not abs(x) <= POSITION_RANGE * s:
            what = (f"|p_i| <= {POSITION_RANGE:g} f(0) = {_g(POSITION_RANGE * L)} m" if i < 2
                    else f"|v_i| <= {POSITION_RANGE:g} f(0) a_max = {_g(POSITION_RANGE * V)} m/s")
            raise InputError(f"simulation.x0[{i}]", x,
                             f"must satisfy {what} ({where}; beyond, the integrator's error "
                             "is no longer small against the gap)", "m" if i < 2 else "m/s")
    if not abs(ref.x1) <= POSITION_RANGE * L:
        raise InputError("reference.x1", ref.x1,
                         f"must satisfy |x_r1(0)| <= {POSITION_RANGE:g} f(0) = "
                         f"{_g(POSITION_RANGE * L)} m ({where}; beyond, the gap is lost in "
                         "the rounding of the positions)", "m")
    if ref.v1 is not None and not abs(ref.v1) <= POSITION_RANGE * V:
        raise InputError("reference.v1", ref.v1,
                         f"must satisfy |v| <= {POSITION_RANGE:g} f(0) a_max = "
                         f"{_g(POSITION_RANGE * V)} m/s", "m/s")
    if not abs(sim.vf) <= POSITION_RANGE * V:
        raise InputError("simulation.vf", sim.vf,
                         f"must satisfy |vf| <= {POSITION_RANGE:g} f(0) a_max = "
                         f"{_g(POSITION_RANGE * V)} m/s", "m/s")
    for i, s in enumerate(sim.noise_std):
        limit = NOISE_GAP_FRACTION * scales.state(i)
        if not s <= limit:
            what = (f"<= {NOISE_GAP_FRACTION:g} f(0) = {_g(limit)} m on positions: a noisier "
                    "measurement cannot tell the robots' order" if i < 2 else
                    f"<= {NOISE_GAP_FRACTION:g} f(0) a_max = {_g(limit)} m/s on velocities")
            raise InputError(f"simulation.noise_std[{i}]", s, f"must be {what} ({where})")


def check_gap_rates(gap, *, duration: float, points: int = GAP_CHECK_POINTS,
                    key: str = "gap.expr") -> float:
    """Refuse a gap that changes faster than the planner can follow over the horizon.

    The gap and its derivatives up to order 5 are sampled on ``points`` times
    over ``[0, duration]``. Refused when

    * ``duration / tau_f > MAX_GAP_TIME_SCALES`` at some sample, with the local
      time scale ``tau_f = min_k (f / |f^(k)|)^(1/k)``, k = 1..5;
    * the order-5 Taylor step from one sample misses the next by more than
      :data:`GAP_TAYLOR_TOL` relative (a feature narrower than the grid: a jump,
      a pole between samples).

    Parameters
    ----------
    gap : TimeFunction
        f(t) [m], already checked finite and > 0 on the horizon.
    duration : float
        Horizon [s].
    points : int
        Grid size.
    key : str
        Key named in the error.

    Returns
    -------
    float
        The smallest time scale tau_f [s] found on the grid.

    Raises
    ------
    InputError
        Naming the time and the rule; also for non-finite values.
    """
    t = np.linspace(0.0, duration, points)
    jet = gap.check_finite(t, 5, key=key)
    f = jet[0]
    if not np.all(f > 0):  # the caller checks; be safe
        i = int(np.argmax(~(f > 0)))
        raise InputError(key, gap.text, f"f(t) must be > 0: f({t[i]:.6g} s) = {f[i]:.6g} m")
    with np.errstate(all="ignore"):
        k = np.arange(1, 6)[:, None]
        tau_k = (f / np.abs(jet[1:])) ** (1.0 / k)  # inf where f^(k) = 0
        tau = np.min(tau_k, axis=0)
    i = int(np.argmin(tau))
    if duration / tau[i] > MAX_GAP_TIME_SCALES:
        order = int(np.argmin(tau_k[:, i])) + 1
        raise InputError(key, gap.text,
                         f"changes too fast for the horizon: at t = {t[i]:.6g} s its time "
                         f"scale (f/|d^{order}f/dt^{order}|)^(1/{order}) = {tau[i]:.3g} s, and "
                         f"duration / time scale = {duration / tau[i]:.3g} exceeds the work "
                         f"limit {MAX_GAP_TIME_SCALES:g}")
    h = t[1] - t[0]
    with np.errstate(all="ignore"):
        taylor = np.zeros_like(f[:-1])
        for j in range(5, -1, -1):  # Horner in h: sum_j f^(j) h^j / j!
            taylor = taylor * h / (j + 1) + jet[j, :-1]
        miss = np.abs(taylor - f[1:]) / np.minimum(f[:-1], f[1:])
    if np.any(miss > GAP_TAYLOR_TOL):
        j = int(np.argmax(miss > GAP_TAYLOR_TOL))
        raise InputError(key, gap.text,
                         f"changes faster than a grid of {points} samples resolves between "
                         f"t = {t[j]:.6g} and {t[j + 1]:.6g} s (the Taylor step from the "
                         f"derivatives misses f by {miss[j]:.3g} relative > {GAP_TAYLOR_TOL:g}: "
                         "a jump or a pole?)")
    return float(tau[i])


def check_observer_stds(stds: dict, scales: Scales | None, *, alpha_max: float) -> None:
    """Observer standard deviations within :data:`STD_RANGE` of their scales.

    Parameters
    ----------
    stds : dict
        ``key -> (values, kinds)``: the std values and, per value, its kind:
        ``"p"`` (position, scale L), ``"v"`` (velocity, scale V) or ``"a"``
        (acceleration, scale alpha_max U).
    scales : Scales or None
        The scenario's scales (None: only finiteness and positivity are checked).
    alpha_max : float
        max(alpha_i) [m/s^2 per T/m].

    Raises
    ------
    InputError
        A std that is not > 0 and finite, whose square is not finite and > 0, or
        outside the range.
    """
    lo, hi = STD_RANGE
    units = {"p": "m", "v": "m/s", "a": "m/s^2"}
    for key, (values, kinds) in stds.items():
        many = len(values) > 1 and len(set(values)) > 1
        for i, (v, kind) in enumerate(zip(values, kinds, strict=True)):
            name = f"{key}[{i}]" if many else key
            sq = v * v
            if not (math.isfinite(v) and v > 0 and math.isfinite(sq) and sq > 0):
                raise InputError(name, v, "must be > 0 and finite, with a finite, nonzero "
                                          "square (a variance of the filter)", units[kind])
            if scales is None:
                continue
            if kind == "p":
                s, what = scales.length, f"f(0) = {_g(scales.length)} m"
            elif kind == "v":
                s, what = scales.velocity, f"f(0) a_max = {_g(scales.velocity)} m/s"
            else:
                s = alpha_max * scales.input_scale
                what = f"alpha_max U = {_g(s)} m/s^2"
            if not lo * s <= v <= hi * s:
                raise InputError(name, v,
                                 f"must be in [{lo:g}, {hi:g}] x {what} = [{_g(lo * s)}, "
                                 f"{_g(hi * s)}] (the filter's covariances must stay "
                                 "invertible in double precision)", units[kind])


def check_std_ceiling(key: str, value: float, *, spread: float, scales: Scales | None,
                      unit: str, what: str = "") -> None:
    """A std that may be tiny (even 0) but not huge: ``spread <= 1e3 V`` (:data:`STD_RANGE`).

    For the random walk of the blood velocity (``spread`` its std over the horizon,
    ``vf_walk sqrt(duration)``) and the adaptive filter's prior std of vf: a small value
    only makes the filter confident, a huge one overflows its covariances (an
    ``OverflowError`` or a singular matrix before this rule).

    Parameters
    ----------
    key : str
        The key in the message (``observer.vf_walk``).
    value : float
        The key's value [its ``unit``].
    spread : float
        The velocity std [m/s] it gives (``value`` itself, or over the horizon).
    scales : Scales or None
        The scenario's scales (None: only finiteness is checked).
    unit : str
        Unit of ``value``.
    what : str, optional
        How ``spread`` follows from ``value`` (``"vf_walk sqrt(duration)"``).

    Raises
    ------
    InputError
        ``spread`` or its square is not finite, or ``spread`` exceeds 1e3 V.
    """
    hi = STD_RANGE[1]
    if not (math.isfinite(spread) and math.isfinite(spread * spread)):
        raise InputError(key, value, "must be finite, with a finite square (a variance of the "
                                     "filter)", unit)
    if scales is not None and spread > hi * scales.velocity:
        how = f"{what} = {_g(spread)} m/s " if what else ""
        raise InputError(key, value, f"{how}must be <= {hi:g} x f(0) a_max = "
                                     f"{_g(hi * scales.velocity)} m/s (the filter's covariances "
                                     "must stay finite and invertible)", unit)
