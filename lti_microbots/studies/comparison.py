"""Controllers side by side on one scenario (the computation of ``lti-microbots compare``).

Each row is one controller x measurement model x controller period, run on
the kernel with the scenario's noise and seed, and once more without noise.
The row says what the paper's Table II says (tracking std over the stats
window), whether the run converged (:data:`~lti_microbots.engine.simulation.CONVERGED_RULE`),
the noise-free convergence time (max position error below 10 um from then
on), the input used, and the run time. :func:`row_extras` adds the heavier
columns of ``reports/controllers/`` (largest stable period, initial-offset
basin, Monte Carlo success, offset under a blood velocity). The Markdown table
and the command are in :mod:`lti_microbots.reports.comparison`.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from ..base.docstrings import Fragments
from ..base.errors import ComputationError, InputError
from ..base.jsonable import json_safe
from ..controllers.registry import get_kind, kind_names
from ..engine.runs import simulate_runs
from ..engine.simulation import (
    converged,
    convergence_time,
    prepare_loop,
    reference_start,
    sampled_loop_exponents,
    scenario_reference,
    simulate,
)
from ..planning.optimal_join import JOIN_PIECE
from ..scenario.load import Scenario

__all__ = [
    "CONVERGENCE_BOUND",
    "ComparisonRow",
    "convergence_time",
    "compare_row",
    "compare",
    "largest_stable_period",
    "offset_basin",
    "steady_offset",
    "row_extras",
]

#: Bound [m] of the noise-free convergence time: max_i |p_i - p_ri| below it from then on.
CONVERGENCE_BOUND = 1e-5
#: Controller periods [s] tried by :func:`largest_stable_period`.
PERIOD_GRID = (1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2, 1e-1)
#: Fractions of the initial offset x0 - x_r(0) tried by :func:`offset_basin`.
OFFSET_GRID = (0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0, 1.5, 2.0)

#: Docstring fragments of the columns' functions (one row's scenario, controller and options).
_DOCS = Fragments(
    kind="""
        scenario : lti_microbots.scenario.load.Scenario
            The scenario (its noise, seed and simulation table).
        controller : {"backstepping", "tvlqr", "lqg", "adaptive"}
            The controller kind.""",
    measure="""
        measure : str, optional
            What lqg's filter sees (``"full"``, ``"positions"``, ...; default ``"full"``).""",
    sample_time="""
        sample_time : float, optional
            Controller period Ts [s] (default the scenario's).""",
    integral="""
        integral : bool, optional
            Integral action of tvlqr/lqg (default the scenario's).""",
    reference="""
        reference : lti_microbots.planning.trajectory.Reference, optional
            A planned reference to reuse (default planned from the scenario).""",
)
#: and the four options in the order most of them take them
_DOCS = Fragments(_DOCS, options="\n".join(
    _DOCS[name] for name in ("measure", "sample_time", "integral", "reference")))


@dataclass(frozen=True)
class ComparisonRow:
    """One controller x measurement model x period on a scenario (SI units).

    Attributes
    ----------
    controller, measure : str
        Controller kind and measurement model of the row.
    sample_time : float
        Ts [s].
    integral : bool
        Integral action (tvlqr, lqg).
    completed, converged : bool
        Of the noisy run (the scenario's noise and seed).
    tracking_std, final_error : list of 4 floats
        Of the noisy run [m, m, m/s, m/s] (std over the stats window; None if empty).
    max_abs_u, saturation_fraction : float
        Of the noisy run [T/m], share of samples at the limit.
    convergence_time : float or None
        Noise-free run: first time after which max_i |p_i - p_ri| < 10 um [s]
        (None: never).
    noise_free_final_error : float
        Noise-free run: max_i |p_i - p_ri| at the last sample [m].
    runtime_s : float
        Planning (gains, filter; and the reference unless one was given) and the row's
        two runs, noisy and noise-free, handed to the kernel as one batch [s].
    message : str
        How the noisy run ended.
    extras : dict
        The columns of :func:`row_extras`, when computed.
    verdict : str
        Of the noisy run (:mod:`lti_microbots.engine.verdicts`; "" when not run).
    tracking_bias, tracking_rms : list of 4 floats or None
        Of the noisy run: mean and RMS of x - x_r over the stats window
        [m, m, m/s, m/s] (std hides a bias).
    """

    controller: str
    measure: str
    sample_time: float
    integral: bool
    completed: bool
    converged: bool
    tracking_std: list
    final_error: list
    max_abs_u: float
    saturation_fraction: float
    convergence_time: float | None
    noise_free_final_error: float
    runtime_s: float
    message: str
    extras: dict = field(default_factory=dict)
    verdict: str = ""
    tracking_bias: list | None = None
    tracking_rms: list | None = None

    def to_dict(self) -> dict:
        """JSON-safe (non-finite values as null)."""
        return json_safe(asdict(self))


def _scenario_for(scenario: Scenario, controller: str, sample_time: float,
                  integral: bool | None) -> Scenario:
    """``scenario`` with the row's controller kind, period Ts [s] and integral action."""
    s = scenario.with_simulation(sample_time=sample_time)
    changes = {"kind": controller}
    if integral is not None:  # a kind without integral action ignores the key
        changes["integral"] = bool(integral)
    return s.with_controller(**changes)


def _sample_time(scenario: Scenario, sample_time: float | None) -> float:
    """The row's period Ts [s]: ``sample_time``, or the scenario's when None."""
    return scenario.simulation.sample_time if sample_time is None else float(sample_time)


def _row_loop(scenario: Scenario, controller: str, sample_time: float, integral: bool | None,
              measure, reference):
    """The row's scenario (:func:`_scenario_for`) and its loop plan along ``reference``."""
    s = _scenario_for(scenario, controller, sample_time, integral)
    return s, prepare_loop(s, reference=reference, measure=_filter_measure(controller, measure))


def default_controllers(n_robots: int = 2) -> tuple[str, ...]:
    """The kinds ``compare`` runs by default: registered, marked ``in_compare``, supporting N.

    Parameters
    ----------
    n_robots : int, optional
        N (default 2).

    Returns
    -------
    tuple of str
        The kinds, in registration order.
    """
    return tuple(k for k in kind_names(n_robots=n_robots) if get_kind(k).in_compare)


def _filter_measure(controller: str, measure):
    """``measure`` for a kind whose estimator sees a measurement model, else None."""
    return measure if get_kind(controller).measures else None


@_DOCS
def compare_row(scenario: Scenario, controller: str, *, measure: str = "full",
                sample_time: float | None = None, integral: bool | None = None,
                reference=None) -> ComparisonRow:
    """Run one row (see the module docstring).

    Parameters
    ----------
    %(kind)s
    %(options)s

    Returns
    -------
    ComparisonRow
        Tracking std, verdict, convergence time, input use and run time.

    Raises
    ------
    InputError
        The controller cannot be designed on the scenario.
    ComputationError
        The planner or the run failed.
    """
    ts = _sample_time(scenario, sample_time)
    t0 = time.perf_counter()
    s, plan = _row_loop(scenario, controller, ts, integral, measure, reference)
    noisy, clean = simulate_runs(s, plan, [{}, {"noise_std": 0.0}])  # one batch
    runtime = time.perf_counter() - t0
    summ = noisy.summary()
    fe = clean.final_position_error if clean.completed else float("nan")
    return ComparisonRow(
        controller, _filter_measure(controller, measure) or "full", ts,
        plan.K_int is not None,
        bool(noisy.completed), converged(noisy), summ["tracking_std"], summ["final_error"],
        summ["max_abs_u"], summ["saturation_fraction"], convergence_time(clean), fe, runtime,
        noisy.message, verdict=summ["verdict"], tracking_bias=summ["tracking_bias"],
        tracking_rms=summ["tracking_rms"])


@_DOCS
def compare(scenario: Scenario, *, controllers=None,
            measures=("full", "positions"), sample_times=None, integral: bool | None = None,
            progress=None) -> list[ComparisonRow]:
    """All rows: each controller at each period; lqg once per measurement model.

    A controller that cannot be designed on the scenario (backstepping
    without gains) is skipped with a row whose message says why.

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        The scenario.
    controllers : sequence of str, optional
        Controller kinds (default every registered kind marked for ``compare``
        that supports the scenario's number of robots: backstepping, tvlqr, lqg).
    measures : sequence of str, optional
        Measurement models of lqg (default ``"full"``, ``"positions"``).
    sample_times : sequence of float, optional
        Controller periods [s] (default the scenario's ``sample_time``).
    %(integral)s
    progress : callable, optional
        Called with a one-line message before each row.

    Returns
    -------
    list of ComparisonRow
        In the order controller, period, measurement model.
    """
    if sample_times is None:
        sample_times = sorted({scenario.simulation.sample_time, 1e-2})
    if controllers is None:
        controllers = default_controllers(scenario.n_robots)
    refs = {}  # one reference per start in force (and per join piece of an optimal one)
    rows = []
    for ts in sample_times:
        for kind in controllers:
            spec = get_kind(kind)
            start = reference_start(scenario, kind)
            key = (start, max(JOIN_PIECE, ts) if start == "optimal" else None)
            for m in (measures if spec.measures else ("full",)):
                if progress:
                    progress(f"{kind} / {m} / Ts = {ts:g} s")
                try:
                    if key not in refs and start in spec.starts:
                        refs[key] = scenario_reference(
                            scenario.with_simulation(sample_time=ts), kind=kind)
                    rows.append(compare_row(scenario, kind, measure=m, sample_time=ts,
                                            integral=integral, reference=refs.get(key)))
                except InputError as exc:
                    if exc.key == "reference.start" or any(
                            getattr(scenario.controller, k, None) is None
                            for k in spec.required):  # a start or key the kind lacks
                        width = 2 * scenario.n_robots
                        rows.append(ComparisonRow(kind, m, ts, False, False, False,
                                                  [None] * width, [None] * width,
                                                  float("nan"), float("nan"), None,
                                                  float("nan"), 0.0, f"not run: {exc}"))
                        continue
                    raise
    return rows


# ---------------------------------------------------------------------------
# the heavier columns


@_DOCS
def largest_stable_period(scenario: Scenario, controller: str, *, measure: str = "full",
                          integral: bool | None = None, grid=PERIOD_GRID, reference=None,
                          max_samples: int = 60000) -> dict:
    """Largest period of ``grid`` up to which the linearized sampled loop stays stable.

    The controller is re-designed at each period (tvlqr/lqg: the Riccati and
    Kalman recursions at that Ts; backstepping: the same gains sampled) and
    :func:`~lti_microbots.engine.simulation.sampled_loop_exponents` (exact
    discretization) gives the largest Lyapunov exponent (stable: < 0).
    Periods with more than ``max_samples`` samples are skipped.

    Parameters
    ----------
    %(kind)s
    %(measure)s
    %(integral)s
    grid : sequence of float, optional
        Periods tried [s], increasing (default :data:`PERIOD_GRID`).
    %(reference)s
    max_samples : int, optional
        Longest grid (samples over the horizon) tried (default 60000).

    Returns
    -------
    dict
        ``period`` [s] (the largest stable period below the first unstable
        one, None if the smallest is unstable), ``first_unstable`` [s] or None,
        and ``tried``: ``{"sample_time", "largest_exponent"}`` per period
        [s, 1/s] (NaN where the design failed).
    """
    ref = (scenario_reference(scenario, start=scenario.start or "reference")
           if reference is None else reference)
    tried, best, first_bad = [], None, None
    for ts in grid:
        if scenario.simulation.duration / ts > max_samples or ts > scenario.simulation.duration:
            continue
        try:
            _, plan = _row_loop(scenario, controller, ts, integral, measure, ref)
            lam = float(sampled_loop_exponents(plan, exact=True).exponents[0])
        except ComputationError:
            lam = float("nan")
        tried.append({"sample_time": ts, "largest_exponent": lam})
        if lam < 0:
            if first_bad is None:
                best = ts
        elif first_bad is None:
            first_bad = ts
    return {"period": best, "first_unstable": first_bad, "tried": tried}


@_DOCS
def offset_basin(scenario: Scenario, controller: str, *, measure: str = "full",
                 sample_time: float | None = None, integral: bool | None = None,
                 grid=OFFSET_GRID, reference=None) -> dict:
    """Largest fraction f of the initial offset for which the noise-free loop converges.

    Runs start at ``x_r(0) + f (x0 - x_r(0))``; ``fraction`` is the largest f of
    ``grid`` such that every smaller f converged (:data:`CONVERGED_RULE`). With
    ``[reference] start = "measured"`` the reference is re-planned from each
    start, so the basin says how far the planner can join from.

    Parameters
    ----------
    %(kind)s
    %(measure)s
    %(sample_time)s
    %(integral)s
    grid : sequence of float, optional
        Fractions tried, increasing (default :data:`OFFSET_GRID`).
    %(reference)s

    Returns
    -------
    dict
        ``fraction`` (None if the smallest did not converge) and ``tried``:
        ``{"fraction", "converged"}`` per fraction.
    """
    s = _scenario_for(scenario, controller, _sample_time(scenario, sample_time), integral)
    measured = s.reference.start == "measured"
    ref0 = (scenario_reference(s, start=s.start or "reference")
            if reference is None else reference)
    xr0 = np.asarray(ref0.state(np.array([0.0]))[0], float)
    if measured:  # the offset from the reference the scenario's [reference] gives
        from ..planning.trajectory import plan_reference

        xr0 = plan_reference(s.coefficients, s.gap, x1_0=s.reference.x1, v1_0=s.reference.v1,
                             duration=s.simulation.duration).state(np.array([0.0]))[0]
    x0 = np.asarray(s.simulation.x0, float)
    plan = None if measured else prepare_loop(s, reference=ref0,
                                              measure=_filter_measure(controller, measure))
    results, best, failed = [], 0.0, False
    for f in grid:
        start = xr0 + f * (x0 - xr0)
        if not start[0] - start[1] > s.coefficients.contact_distance:
            ok = False
        else:
            sf = s.with_simulation(x0=tuple(start), noise_std=0.0)
            try:
                p = plan if plan is not None else prepare_loop(
                    sf, measure=_filter_measure(controller, measure))
                ok = converged(simulate(sf, plan=p, noise_std=0.0))
            except (InputError, ComputationError):
                ok = False
        results.append({"fraction": f, "converged": ok})
        if ok and not failed:
            best = f
        failed = failed or not ok
    return {"fraction": best, "tried": results}


@_DOCS
def steady_offset(scenario: Scenario, controller: str, *, vf: float = 5e-3,
                  measure: str = "full", sample_time: float | None = None,
                  integral: bool | None = None, reference=None) -> dict:
    """Position offset under a constant blood velocity ``vf`` [m/s] (noise-free).

    The mean of p_i - p_ri over the stats window (the steady part of the run):
    ``offset`` = max_i |mean|, ``common_mode`` = |mean of (e1 + e2)/2|, ``gap`` =
    mean of e1 - e2 [m]. ``floor`` is the smallest max_i |offset| any controller
    can reach in steady state at the reference's final gap f_T: with one input,
    (8) at rest forces the gap error ``delta`` solving
    ``e1 g delta + alpha1 du = -a1 vf``, ``-e2 g delta + alpha2 du = -a2 vf``
    (``g = 4 / f_T^5``), so max_i |offset| >= |delta| / 2, reached when the
    common mode is zero (integral action on it).

    Parameters
    ----------
    %(kind)s
    vf : float, optional
        Blood velocity on the true plant [m/s] (default 5 mm/s).
    %(options)s

    Returns
    -------
    dict
        ``vf`` [m/s], ``completed``, ``floor`` [m] (or None), ``offset``,
        ``common_mode`` and ``gap`` [m] (None when the run did not complete).
    """
    s, plan = _row_loop(scenario, controller, _sample_time(scenario, sample_time), integral,
                        measure, reference)
    r = simulate(s, plan=plan, noise_std=0.0, vf=vf)
    lo, hi = r.stats_window
    sel = (r.t >= lo - 1e-12) & (r.t <= hi + 1e-12)
    out = {"vf": vf, "completed": bool(r.completed), "floor": steady_offset_floor(plan, vf)}
    if not (r.completed and sel.any()):
        out.update({"offset": None, "common_mode": None, "gap": None})
        return out
    e = r.error[sel, :2].mean(axis=0)
    out.update({"offset": float(np.max(np.abs(e))), "common_mode": float(abs(e.mean())),
                "gap": float(e[0] - e[1])})
    return out


def steady_offset_floor(plan, vf: float) -> float | None:
    """|delta| / 2 of :func:`steady_offset` at the reference's final gap f_T [m].

    ``delta`` and ``du`` solve the steady state of (6) with the errors at rest,
    ``-e1 h + alpha1 du + a1 vf = 0`` and ``e2 h + alpha2 du + a2 vf = 0`` with
    ``h = (f_T + delta)^-4 - f_T^-4``. Eliminating du gives
    ``h = vf (a1 alpha2 - alpha1 a2) / (e1 alpha2 + alpha1 e2)``, so
    ``delta = (f_T^-4 + h)^(-1/4) - f_T`` in closed form. None when no such
    rest state exists (f_T^-4 + h <= 0: the robots cannot be held apart). It is
    a floor for references that end at a constant gap; along a moving gap it is
    an estimate.
    """
    c = plan.reference.coefficients
    f = float(plan.x_ref[-1, 0] - plan.x_ref[-1, 1])
    e1, e2 = c.e
    (a1, a2), (al1, al2) = c.a, c.alpha
    den = e1 * al2 + al1 * e2
    if not den > 0:
        return None
    h = vf * (a1 * al2 - al1 * a2) / den
    base = f**-4 + h
    if not base > 0:
        return None
    return float(abs(base**-0.25 - f) / 2)


@_DOCS
def row_extras(scenario: Scenario, row: ComparisonRow, *, spreads=(0.005, 0.01, 0.02, 0.05),
               runs: int = 100, seed: int = 0, vf: float = 5e-3, workers: int = 1,
               reference=None) -> dict:
    """The heavier columns for ``row``: stable period, basin, Monte Carlo, vf offset.

    Parameters
    ----------
    scenario : lti_microbots.scenario.load.Scenario
        The scenario.
    row : ComparisonRow
        The row (controller, measurement model, period, integral action).
    spreads : sequence of float, optional
        Monte Carlo parameter spreads (relative std, dimensionless).
    runs : int, optional
        Monte Carlo runs per spread (default 100).
    seed : int, optional
        Monte Carlo seed (default 0).
    vf : float, optional
        Blood velocity of the offset column [m/s] (default 5 mm/s).
    workers : int, optional
        Processes of the Monte Carlo study (default 1).
    %(reference)s

    Returns
    -------
    dict
        ``largest_stable_period`` (:func:`largest_stable_period`),
        ``offset_basin`` (:func:`offset_basin`), ``vf_offset``
        (:func:`steady_offset`) and ``montecarlo``: per spread, ``spread``,
        ``runs``, ``success_rate``, ``n_contact`` and ``elapsed_s`` [s].
    """
    from .montecarlo.study import run_study

    kw = {"measure": row.measure, "integral": row.integral, "reference": reference}
    out = {"largest_stable_period": largest_stable_period(scenario, row.controller, **kw),
           "offset_basin": offset_basin(scenario, row.controller, sample_time=row.sample_time,
                                        **kw),
           "vf_offset": steady_offset(scenario, row.controller, vf=vf,
                                      sample_time=row.sample_time, **kw)}
    s, plan = _row_loop(scenario, row.controller, row.sample_time, row.integral, row.measure,
                        reference)
    mc = []
    for sp in spreads:
        t0 = time.perf_counter()
        st = run_study(s, runs, sp, seed=seed, plan=plan, workers=workers, worst=0)
        mc.append({"spread": sp, "runs": runs, "success_rate": st.success_rate,
                   "n_contact": st.n_contact, "elapsed_s": time.perf_counter() - t0})
    out["montecarlo"] = mc
    return out
