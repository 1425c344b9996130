"""Regions of attraction of the controllers on 2-D slices around the reference's x_r(0).

A study samples initial states ``x0 = x_r(0) + delta`` on a regular grid of a
2-D slice of the state space of the pair and runs the closed loop from each
(noise free by default); its result is the verdict grid
(:mod:`lti_microbots.engine.verdicts`), the final ``max_i |p_i - p_ri|`` and,
per point, whether the input-free invariant of the pair proves that no
controller at all can end within the convergence bound.

Slices (offsets SI, about x_r(0)):

* ``"position"``: ``delta(p1 - p2)`` [m] x ``delta((p1 + p2)/2)`` [m], the
  velocities at the reference's; ``delta p1 = c + g/2``, ``delta p2 = c - g/2``;
* ``"velocity"``: ``delta(v1 - v2)`` [m/s] x ``delta((v1 + v2)/2)`` [m/s], the
  positions at the reference's.

The standard box (:data:`STANDARD_BOX`) is +-6 mm on both position axes and
+-0.3 m/s on both velocity axes: it holds the offsets of Table I's x0 from
x_r(0) of both paper simulations (sim1: gap +4.50 mm, mean +0.21 mm, velocity
difference -12.8 mm/s, mean +245.9 mm/s; sim2: +1.50 mm, +0.96 mm, -7.0 mm/s,
-148.4 mm/s) with room around them.

The invariant bound (:func:`convergence_excluded`). For the pair, ``W = q1 -
(k1/k2) q2`` with ``q_i = p_i + v_i/a_i`` never increases under any input
(vf = 0; :mod:`lti_microbots.model.invariants`), and
:func:`~lti_microbots.model.invariants.attainable_change` bounds how much it
can change by T under ``|u| <= u_max``. A run converges when it ends with
``|p_i(T) - p_ri(T)| <= b`` (b = 1 mm); the velocities at T are free, but
bounded: with F_1 <= 0 and F_2 >= 0 (the robots attract), ``v_1 - vf`` is
at most ``max(v_1(0) - vf, k1 u_max)`` and ``v_2 - vf`` at least
``min(v_2(0) - vf, -k2 u_max)``, so the gap opens no faster than ``Vbar``,
their difference; a final gap ``>= G = g_r(T) - 2 b``
then means ``d(T - s) >= max(contact, G - Vbar s)``, which bounds the
attraction over the last time constants and hence ``v_1(T)`` from below and
``v_2(T)`` from above (cell-wise upper sums of the integrals: a rigorous
bound). The smallest W of a converged final state is then ``W_min = p_r1 - b
+ v1_min/a1 - (k1/k2)(p_r2 + b + v2_max/a2)``; a start with ``W(x0) +
upper < W_min`` (or ``W(x0) + lower > W_max``) cannot converge, whatever the
controller: the region drawn "no controller can succeed". So is a start from
which the front-tail distance bound D(t) falls below contact (the robots must
touch). The exact-target test of
:func:`~lti_microbots.model.invariants.invariant_verdict` (reach x_r(T)
exactly) is kept beside it (``exact_unreachable``); it excludes more, but not
convergence within the bound.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from ..base.errors import ComputationError, InputError
from ..controllers.registry import get_kind
from ..engine.verdicts import CONVERGED, CONVERGED_BOUND

__all__ = [
    "SLICES",
    "STANDARD_BOX",
    "REFUSED",
    "PLANNING_FAILED",
    "STATUSES",
    "ControllerSetting",
    "DEFAULT_SETTINGS",
    "ExclusionBound",
    "convergence_excluded",
    "slice_offsets",
    "setting_join_time",
    "AttractionGrid",
    "attraction_grid",
]

#: The slices: name -> (axis names, which half of the state they move).
SLICES = {
    "position": (("delta(p1 - p2)", "delta((p1 + p2)/2)"), 0),
    "velocity": (("delta(v1 - v2)", "delta((v1 + v2)/2)"), 2),
}

#: Half-widths of the standard box per slice (SI: m for "position", m/s for "velocity").
STANDARD_BOX = {"position": (6e-3, 6e-3), "velocity": (0.3, 0.3)}

#: Status of a grid point the scenario refuses (the robots touch, or are out of order, at x0).
REFUSED = "refused"
#: Status of a grid point whose reference could not be planned (the optimal join failed).
PLANNING_FAILED = "planning failed"
#: Every status a grid point can have (the engine's verdicts, then the two above).
STATUSES = ("converged", "not converged", "diverged", "estimator diverged", "contact",
            PLANNING_FAILED, REFUSED)

_STARTS = ("reference", "measured", "optimal")


@dataclass(frozen=True)
class ControllerSetting:
    """One controller of a study: its kind, reference start, grid size and period.

    Attributes
    ----------
    label : str
        Name in reports (unique within a study).
    kind : str
        A registered kind (``backstepping``, ``tvlqr``, ``lqg``, ``adaptive``, ``nmpc``).
    start : str
        ``[reference] start``: ``"reference"`` (one plan for the whole grid: one
        batch) or ``"optimal"``/``"measured"`` (one plan per initial state).
    points : int or None
        Grid points per axis for this controller (None: the study's).
    sample_time : float or None
        Controller period Ts [s] (None: the scenario's).
    options : tuple of (str, object)
        Controller keys of the kind (``("nmpc_solver", "ipopt")``), over the scenario's.
    """

    label: str
    kind: str
    start: str = "reference"
    points: int | None = None
    sample_time: float | None = None
    options: tuple = ()

    def __post_init__(self):
        """Check the kind, the start, the grid size and the period (InputError naming the key)."""
        get_kind(self.kind)  # a registered kind, or InputError listing them
        if self.start not in _STARTS:
            raise InputError("reference.start", self.start,
                             f"must be one of {', '.join(_STARTS)}")
        if self.points is not None:
            _check_points("points", self.points)
        if self.sample_time is not None and not (math.isfinite(float(self.sample_time))
                                                 and self.sample_time > 0):
            raise InputError("simulation.sample_time", self.sample_time, "must be > 0", "s")

    @property
    def batched(self) -> bool:
        """One plan for the grid, run as one batch: start ``reference`` and a kind whose
        registration allows batches
        (:attr:`~lti_microbots.controllers.registry.ControllerKind.batch`)."""
        return self.start == "reference" and get_kind(self.kind).batch


#: The study's controllers: the kinds of Proposition 2 and section 4 of docs/contract.md.
#: nmpc runs at Ts = 10 ms (its piece length; docs/contract.md 4.4 measured it there) with
#: IPOPT: from sim1's x_r(0) + (3, 9, 0, 0) mm a fatrop solve did not return (measured, 60 s).
DEFAULT_SETTINGS = (
    ControllerSetting("backstepping", "backstepping"),
    ControllerSetting("tvlqr", "tvlqr"),
    ControllerSetting("tvlqr optimal join", "tvlqr", "optimal"),
    ControllerSetting("nmpc", "nmpc", sample_time=0.01, options=(("nmpc_solver", "ipopt"),)),
)


def _check_points(key, points):
    """Grid points per axis: an integer >= 2."""
    if isinstance(points, bool) or not isinstance(points, (int, np.integer)) or points < 2:
        raise InputError(key, points, "must be an integer >= 2 (grid points per axis)")
    return int(points)


def _check_box(slice_name, box):
    """The half-widths (2 finite numbers > 0, SI) of ``slice_name``'s box."""
    if box is None:
        return STANDARD_BOX[slice_name]
    try:
        half = tuple(float(v) for v in box)
    except (TypeError, ValueError):
        raise InputError("box", box, "must be 2 numbers (half-widths, SI)") from None
    unit = "m" if slice_name == "position" else "m/s"
    if len(half) != 2:
        raise InputError("box", list(half), "must be 2 numbers (half-widths, SI)", unit)
    for i, v in enumerate(half):
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"box[{i}]", v, "must be > 0 (a half-width)", unit)
    return half


def slice_offsets(slice_name: str, gx, gy) -> np.ndarray:
    """State offsets ``delta x`` [m, m/s] of the slice coordinates ``(gx, gy)``.

    Parameters
    ----------
    slice_name : str
        ``"position"`` (gx = delta(p1 - p2), gy = delta((p1 + p2)/2) [m]) or
        ``"velocity"`` (the same of v1, v2 [m/s]).
    gx, gy : array_like
        The two slice coordinates (broadcast together).

    Returns
    -------
    numpy.ndarray, shape (..., 4)
        ``[dp1, dp2, dv1, dv2]``: the difference splits equally about the mean.

    Examples
    --------
    >>> from lti_microbots.studies.attraction import slice_offsets
    >>> slice_offsets("position", 2e-3, 1e-3).tolist()
    [0.002, 0.0, 0.0, 0.0]
    """
    if slice_name not in SLICES:
        raise InputError("slice", slice_name, f"must be one of {', '.join(SLICES)}")
    gx, gy = np.broadcast_arrays(np.asarray(gx, float), np.asarray(gy, float))
    out = np.zeros(gx.shape + (4,))
    first = SLICES[slice_name][1]
    out[..., first] = gy + gx / 2.0
    out[..., first + 1] = gy - gx / 2.0
    return out


@dataclass(frozen=True)
class ExclusionBound:
    """What the invariant bound says about one start (:func:`convergence_excluded`).

    ``excluded`` is a proof for that start; not excluded proves nothing.

    Attributes
    ----------
    excluded : bool
        No input with ``|u| <= u_max`` ends within the bound: no controller can converge.
    reason : str
        The failing condition with its numbers, or what passed.
    w0 : float
        ``W(x0)`` [m].
    attainable : tuple of 2 floats
        ``W(T)`` can lie only in ``W(x0) + [lower, upper]`` [m].
    converged_band : tuple of 2 floats
        ``[W_min, W_max]`` [m]: W of the final states that count as converged.
    exact_unreachable : bool
        :func:`~lti_microbots.model.invariants.invariant_verdict` proves x_r(T)
        itself unreachable at T (exactly; says nothing about the bound b).
    """

    excluded: bool
    reason: str
    w0: float
    attainable: tuple[float, float]
    converged_band: tuple[float, float]
    exact_unreachable: bool


def _attraction_integral(a, e, gap, vbar, floor, horizon, cells=20000):
    """Upper bound of ``int_0^T e^{-a s} e / max(floor, gap - vbar s)^4 ds`` [m/s] (upper sum)."""
    s = np.linspace(0.0, horizon, cells + 1)
    d = np.maximum(floor, gap - vbar * s[1:])
    with np.errstate(divide="ignore"):
        f = np.exp(-a * s[:-1]) * e / d**4
    return float(np.sum(f) * (s[1] - s[0]))


def convergence_excluded(x0, x_target, horizon: float, coefficients, *, u_max: float | None,
                         contact: float = 0.0, vf: float = 0.0,
                         bound: float = CONVERGED_BOUND) -> ExclusionBound:
    """Does the pair's invariant prove that no run from ``x0`` ends within ``bound``?

    The test of the module text: W's attainable change over ``[0, T]``
    (:func:`~lti_microbots.model.invariants.attainable_change`) against the W
    of every final state with ``|p_i(T) - p_ri(T)| <= bound`` and velocities
    the input and the attraction can give, plus the front-tail distance bound
    (contact unavoidable).

    Parameters
    ----------
    x0 : array_like, shape (4,)
        Initial state [m, m/s].
    x_target : array_like, shape (4,)
        The reference's state at T [m, m/s] (only its positions enter the band).
    horizon : float
        T [s], > 0.
    coefficients : Coefficients
        The pair (the plant that is simulated).
    u_max : float or None
        Input bound [T/m] (None: no bound; then nothing is excluded by the distance).
    contact : float
        Contact distance [m] (the run stops there), >= 0.
    vf : float
        Constant blood velocity [m/s].
    bound : float
        The convergence bound b on ``max_i |p_i - p_ri|`` at T [m].

    Returns
    -------
    ExclusionBound
        ``excluded`` True only with a proof.
    """
    from ..model.invariants import distance_upper_bound, invariant_verdict, pair_invariant
    from ..model.row import RowCoefficients

    c = RowCoefficients.of(coefficients)
    if c.n_robots != 2:
        raise InputError("n_robots", c.n_robots, "must be 2 (the pair's invariant)")
    x0 = np.asarray(x0, float)
    xt = np.asarray(x_target, float)
    (a1, a2), (al1, al2) = c.a, c.alpha
    e1, e2 = c.e_matrix[0][1], c.e_matrix[1][0]
    k1, k2 = al1 / a1, al2 / a2
    ratio = k1 / k2
    iv = invariant_verdict(x0, xt, horizon, c, u_max=u_max, vf=vf)
    exact = iv.verdict == "unreachable"
    w0 = float(pair_invariant(x0, c))
    ch = iv.checks[0].bounds
    attain = (w0 + ch.lower, w0 + ch.upper)
    if u_max is None:
        return ExclusionBound(False, "no input bound: W's change is not bounded by the input",
                              w0, attain, (-math.inf, math.inf), exact)
    t = np.linspace(0.0, horizon, 2001)
    dmax = float(np.min(distance_upper_bound(x0, c, t, u_max, vf=vf)))
    if dmax <= contact:
        return ExclusionBound(True, f"the distance bound D(t) falls to {dmax * 1e3:.4g} mm, "
                              f"at or below contact {contact * 1e3:.4g} mm: the robots must "
                              "touch", w0, attain, (math.nan, math.nan), exact)
    w1, w2 = x0[2] - vf, x0[3] - vf
    vbar = max(w1, k1 * u_max) - min(w2, -k2 * u_max)
    gap = (xt[0] - xt[1]) - 2.0 * bound
    dec1, dec2 = math.exp(-a1 * horizon), math.exp(-a2 * horizon)
    pull1 = _attraction_integral(a1, e1, gap, vbar, contact, horizon)
    pull2 = _attraction_integral(a2, e2, gap, vbar, contact, horizon)
    v1_min = vf + w1 * dec1 - k1 * u_max * (1 - dec1) - pull1
    v2_max = vf + w2 * dec2 + k2 * u_max * (1 - dec2) + pull2
    v1_max = vf + w1 * dec1 + k1 * u_max * (1 - dec1)
    v2_min = vf + w2 * dec2 - k2 * u_max * (1 - dec2)
    w_min = xt[0] - bound + v1_min / a1 - ratio * (xt[1] + bound + v2_max / a2)
    w_max = xt[0] + bound + v1_max / a1 - ratio * (xt[1] - bound + v2_min / a2)
    band = (float(w_min), float(w_max))
    if attain[1] < w_min:
        why = (f"W can only fall from {w0 * 1e3:.5g} mm to at most {attain[1] * 1e3:.5g} mm by "
               f"T = {horizon:g} s; a converged end needs W >= {w_min * 1e3:.5g} mm")
        return ExclusionBound(True, why, w0, attain, band, exact)
    if attain[0] > w_max:
        why = (f"W cannot fall below {attain[0] * 1e3:.5g} mm by T = {horizon:g} s; a "
               f"converged end needs W <= {w_max * 1e3:.5g} mm")
        return ExclusionBound(True, why, w0, attain, band, exact)
    return ExclusionBound(False, "W's attainable interval meets the converged band", w0,
                          attain, band, exact)


@dataclass(frozen=True, eq=False)
class AttractionGrid:
    """The verdict grid of one controller on one slice of one scenario.

    Arrays are indexed ``[iy, ix]``: row iy of ``gy``, column ix of ``gx``.

    Attributes
    ----------
    scenario : str
        The scenario's name.
    slice : str
        ``"position"`` or ``"velocity"`` (:data:`SLICES`).
    setting : ControllerSetting
        The controller.
    gx, gy : numpy.ndarray, shape (n,)
        Slice coordinates [m or m/s] (:func:`slice_offsets`).
    x_ref0, x_refT : numpy.ndarray, shape (4,)
        The reference's state at 0 and at T [m, m/s].
    x0 : numpy.ndarray, shape (n, n, 4)
        The initial states [m, m/s].
    status : numpy.ndarray of str, shape (n, n)
        One of :data:`STATUSES` per point.
    final_error : numpy.ndarray, shape (n, n)
        ``max_i |p_i - p_ri|`` at the last sample the run reached [m] (NaN: no run).
    excluded : numpy.ndarray of bool, shape (n, n)
        The invariant bound proves no controller converges (:func:`convergence_excluded`).
    exact_unreachable : numpy.ndarray of bool, shape (n, n)
        x_r(T) itself is unreachable at T by ``invariant_verdict`` (exactly).
    notes : tuple of (int, int, str)
        ``(iy, ix, reason)`` of every refused point and planning failure.
    duration, sample_time : float
        Horizon T and controller period Ts [s].
    elapsed : float
        Wall time of the study [s].
    """

    scenario: str
    slice: str
    setting: ControllerSetting
    gx: np.ndarray
    gy: np.ndarray
    x_ref0: np.ndarray
    x_refT: np.ndarray
    x0: np.ndarray
    status: np.ndarray
    final_error: np.ndarray
    excluded: np.ndarray
    exact_unreachable: np.ndarray
    notes: tuple = field(default=())
    duration: float = math.nan
    sample_time: float = math.nan
    elapsed: float = math.nan

    @property
    def points(self) -> int:
        """Number of grid points (n x n)."""
        return int(self.status.size)

    def counts(self) -> dict[str, int]:
        """Points per status (every status of :data:`STATUSES`, zeros included)."""
        c = Counter(self.status.reshape(-1).tolist())
        return {s: int(c.get(s, 0)) for s in STATUSES}

    @property
    def converged(self) -> tuple[int, int]:
        """``(converged points, grid points)``: the converged fraction of the box, as counts."""
        return int(np.sum(self.status == CONVERGED)), self.points

    @property
    def excluded_but_converged(self) -> int:
        """Points the invariant excludes that converged anyway (0 unless the bound is wrong)."""
        return int(np.sum(self.excluded & (self.status == CONVERGED)))

    def to_dict(self) -> dict:
        """JSON-ready (SI; nested lists ``[iy][ix]``, NaN as None by the writers)."""
        num, den = self.converged
        return {"scenario": self.scenario, "slice": self.slice,
                "axes": list(SLICES[self.slice][0]),
                "controller": {"label": self.setting.label, "kind": self.setting.kind,
                               "start": self.setting.start},
                "points_per_axis": int(self.gx.size), "points": self.points,
                "duration": self.duration, "sample_time": self.sample_time,
                "gx": self.gx.tolist(), "gy": self.gy.tolist(),
                "x_ref0": self.x_ref0.tolist(), "x_refT": self.x_refT.tolist(),
                "status": self.status.tolist(), "final_error": self.final_error.tolist(),
                "excluded": self.excluded.tolist(),
                "exact_unreachable": self.exact_unreachable.tolist(),
                "counts": self.counts(), "converged": num, "converged_fraction": num / den,
                "excluded_points": int(self.excluded.sum()),
                "excluded_but_converged": self.excluded_but_converged,
                "notes": [list(n) for n in self.notes], "elapsed": self.elapsed}


def _base_scenario(scenario, setting: ControllerSetting, *, duration, noise_std):
    """The scenario of the study: kind, start, period, horizon, noise of ``setting``."""
    sim = {"noise_std": noise_std}
    if setting.sample_time is not None:
        sim["sample_time"] = float(setting.sample_time)
    if duration is not None:
        sim.update(duration=float(duration), stats_window=None)
    options = dict(scenario.controller.options)
    options.update(dict(setting.options))
    s = scenario.with_controller(kind=setting.kind, options=options).with_simulation(**sim)
    return s.with_reference(start=setting.start, **(
        {"join_time": setting_join_time(setting, s)} if setting.start == "optimal" else {}))


def setting_join_time(setting: ControllerSetting, scenario) -> float:
    """The optimal join's time [s]: the scenario's, at most half the horizon.

    Parameters
    ----------
    setting : ControllerSetting
        The controller (only ``start = "optimal"`` joins).
    scenario : Scenario
        The scenario (its ``[reference] join_time`` or the default 2 s, and its horizon).

    Returns
    -------
    float
        ``min(join_time, duration / 2)`` [s] (a short smoke horizon keeps a join inside it).
    """
    join = scenario.reference.join_time_for("optimal")
    return float(min(join, scenario.simulation.duration / 2.0))


def _states(scenario, slice_name, points, box):
    """x_r(0), x_r(T), the slice coordinates and the grid's initial states."""
    from ..engine.simulation import scenario_reference

    ref = scenario_reference(scenario, start="reference")
    x_ref0 = np.asarray(ref.state(0.0)[0], float)
    x_refT = np.asarray(ref.state(scenario.simulation.duration)[0], float)
    hx, hy = box
    gx, gy = np.linspace(-hx, hx, points), np.linspace(-hy, hy, points)
    x0 = x_ref0 + slice_offsets(slice_name, *np.meshgrid(gx, gy))
    return ref, x_ref0, x_refT, gx, gy, x0


def _point_scenario(scenario, x0):
    """``scenario`` from ``x0``, or the reason it is refused (InputError message)."""
    try:
        return scenario.with_simulation(x0=tuple(float(v) for v in x0)), None
    except InputError as exc:
        return None, str(exc)


def attraction_grid(scenario, setting: ControllerSetting, *, slice: str = "position",
                    points: int = 15, box=None, duration: float | None = None,
                    noise_std: float = 0.0, progress=None) -> AttractionGrid:
    """Run ``setting`` from every point of a slice grid about x_r(0) of ``scenario``.

    Parameters
    ----------
    scenario : Scenario
        A two-robot scenario with ``[gap]``, ``[reference]``, ``[controller]``
        (its ``u_max`` bounds the invariant test) and ``[simulation]``.
    setting : ControllerSetting
        The controller (its ``points`` overrides ``points``).
    slice : str
        ``"position"`` or ``"velocity"`` (:data:`SLICES`).
    points : int
        Grid points per axis, >= 2 (the grid includes the box's corners).
    box : pair of float, optional
        Half-widths of the box [m for "position", m/s for "velocity"], > 0
        (default :data:`STANDARD_BOX`).
    duration : float, optional
        Horizon T [s] (default the scenario's; a shorter one drops the stats window).
    noise_std : float
        Measurement noise std (SI), default 0: noise-free runs.
    progress : callable, optional
        ``progress(n)`` after every n points (:mod:`lti_microbots.base.progress`).

    Returns
    -------
    AttractionGrid
        The statuses, final errors and invariant exclusions.

    Raises
    ------
    InputError
        A bad ``points``, ``box``, ``slice``, controller setting or scenario.
    """
    from ..engine.simulation import plant_contact

    t_start = time.perf_counter()
    if slice not in SLICES:
        raise InputError("slice", slice, f"must be one of {', '.join(SLICES)}")
    if not isinstance(setting, ControllerSetting):
        raise InputError("setting", setting, "must be a ControllerSetting")
    n = _check_points("points", setting.points if setting.points is not None else points)
    half = _check_box(slice, box)
    if scenario.n_robots != 2:
        raise InputError("n_robots", scenario.n_robots, "must be 2 (the pair's slices)")
    base = _base_scenario(scenario, setting, duration=duration, noise_std=noise_std)
    ref, x_ref0, x_refT, gx, gy, x0 = _states(base, slice, n, half)
    sim = base.simulation
    plant = base.plant_coefficients
    contact = plant_contact(plant)
    status = np.full((n, n), "", dtype=object)
    final = np.full((n, n), math.nan)
    excluded = np.zeros((n, n), bool)
    exact = np.zeros((n, n), bool)
    notes = []
    admitted = []
    for iy in range(n):
        for ix in range(n):
            s_i, why = _point_scenario(base, x0[iy, ix])
            if s_i is None:
                status[iy, ix] = REFUSED
                notes.append((iy, ix, why))
                continue
            eb = convergence_excluded(x0[iy, ix], x_refT, sim.duration, plant,
                                      u_max=base.controller.u_max, contact=contact, vf=sim.vf)
            excluded[iy, ix], exact[iy, ix] = eb.excluded, eb.exact_unreachable
            admitted.append((iy, ix, s_i))
    if progress is not None and len(admitted) < n * n:
        progress(n * n - len(admitted))
    runner = _run_batched if setting.batched else _run_each
    for iy, ix, st, err, why in runner(base, ref, x_ref0, admitted, progress):
        status[iy, ix], final[iy, ix] = st, err
        if why:
            notes.append((iy, ix, why))
    return AttractionGrid(base.name, slice, setting, gx, gy, x_ref0, x_refT, x0, status, final,
                          excluded, exact, tuple(sorted(notes)), float(sim.duration),
                          float(sim.sample_time), time.perf_counter() - t_start)


def _run_batched(base, ref, x_ref0, admitted, progress) -> list:
    """All admitted points as one batch on one plan (start ``reference``)."""
    import warnings

    from ..base.warnings import ConvergenceWarning
    from ..engine.runs import simulate_runs
    from ..engine.simulation import prepare_loop

    if not admitted:
        return []
    s0, _ = _point_scenario(base, x_ref0)
    plan = prepare_loop(s0 if s0 is not None else admitted[0][2], reference=ref)
    runs = [{"x0": list(s.simulation.x0), "noise_std": base.simulation.noise_std}
            for _, _, s in admitted]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        results = simulate_runs(base, plan, runs)
    if progress is not None:
        progress(len(admitted))
    return [(iy, ix, r.verdict, float(r.final_position_error), "")
            for (iy, ix, _), r in zip(admitted, results, strict=True)]


def _run_each(base, ref, x_ref0, admitted, progress) -> list:
    """One simulate per point; one shared plan unless the start plans per initial state."""
    import warnings

    from ..base.warnings import ConvergenceWarning
    from ..engine.simulation import prepare_loop, simulate

    shared = None
    if base.start == "reference" and admitted:
        s0, _ = _point_scenario(base, x_ref0)
        shared = prepare_loop(s0 if s0 is not None else admitted[0][2], reference=ref)
    out = []
    for iy, ix, s_i in admitted:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            try:
                plan = shared if shared is not None else prepare_loop(s_i)
            except (ComputationError, InputError) as exc:
                out.append((iy, ix, PLANNING_FAILED, math.nan, f"planning failed: {exc}"))
            else:
                r = simulate(s_i, plan=plan)
                out.append((iy, ix, r.verdict, float(r.final_position_error), ""))
        if progress is not None:
            progress(1)
    return out
