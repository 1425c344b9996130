"""The runs behind ``reproduce``: the paper's Table II, its seed spread and sensitivity studies.

:func:`run_reproduction` simulates sim1 and sim2 as shipped (seed 0, noise
free, and over several seeds), the sensitivity of the tracking std to the
controller period and the noise model, the sampled loop's Lyapunov exponents
per period, and noise-free runs from fractions of the paper's initial offset
(:func:`initial_error_study`). It returns a :class:`Reproduction`; the
Figure 2, Table II and notes are rendered by
:mod:`lti_microbots.reports.closed_loop`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..base.errors import InputError
from ..engine.runs import simulate_runs
from ..engine.simulation import (
    LoopPlan,
    SimulationResult,
    convergence_time,
    prepare_loop,
    sampled_loop_exponents,
)
from ..scenario.load import Scenario, load_scenario

__all__ = [
    "ReproductionCase",
    "SensitivityRow",
    "StabilityRow",
    "BasinRow",
    "Reproduction",
    "error_at",
    "run_reproduction",
    "initial_error_study",
]


@dataclass(frozen=True, eq=False)
class ReproductionCase:
    """One paper simulation as reproduced.

    Attributes
    ----------
    scenario : Scenario
        The scenario as run (horizon possibly shortened).
    plan : LoopPlan
        Its loop plan (reference and gains) at the scenario's period.
    result : SimulationResult
        The run with the scenario's noise and seed.
    noise_free : SimulationResult
        The same loop without measurement noise.
    seed_std : ndarray (seeds, 4)
        Tracking std per noise seed 0..seeds-1 [m, m, m/s, m/s].
    """

    scenario: Scenario
    plan: LoopPlan
    result: SimulationResult
    noise_free: SimulationResult
    seed_std: np.ndarray


@dataclass(frozen=True, eq=False)
class SensitivityRow:
    """Tracking figures of one scenario at one controller period and noise model.

    Attributes
    ----------
    scenario : str
        Scenario name.
    sample_time : float
        Controller period Ts [s].
    noise : str
        The noise model, in words.
    std_mean : ndarray (4,)
        Mean over the seeds of the tracking std [m, m, m/s, m/s].
    std_sd : ndarray (4,)
        Their standard deviation over the seeds [m, m, m/s, m/s].
    seeds : int
        Number of noise seeds.
    completed : bool
        Whether the seed-0 run completed.
    saturation_fraction : float
        Share of the seed-0 run's samples with a saturated input [-].
    error_at_3s : ndarray (4,) or None
        Seed-0 error x - x_r at t = 3 s [m, m, m/s, m/s] (None: not reached).
    """

    scenario: str
    sample_time: float
    noise: str
    std_mean: np.ndarray
    std_sd: np.ndarray
    seeds: int
    completed: bool
    saturation_fraction: float
    error_at_3s: np.ndarray | None


@dataclass(frozen=True)
class StabilityRow:
    """The sampled loop's largest Lyapunov exponent at one controller period.

    Attributes
    ----------
    scenario : str
        Name of the scenario whose sampled loop is analysed.
    sample_time : float
        Controller period Ts [s].
    largest : float
        Largest exponent over the horizon [1/s] (< 0: stable).
    windows : tuple of float
        Largest exponent per 1 s window [1/s].
    """

    scenario: str
    sample_time: float
    largest: float
    windows: tuple


@dataclass(frozen=True)
class BasinRow:
    """A noise-free run from x_r(0) plus a fraction of the paper's initial offset.

    Attributes
    ----------
    scenario : str
        Name of the scenario whose x0 and x_r(0) set the offset.
    fraction : float
        Fraction of the offset x0 - x_r(0) [-].
    completed : bool
        Whether the run completed (False also when the start touches).
    offset : tuple of 4 floats or None
        The initial offset [m, m, m/s, m/s] (None: the robots would touch).
    saturation_fraction : float or None
        Share of samples with a saturated input [-].
    convergence_time : float or None
        :func:`lti_microbots.engine.simulation.convergence_time` [s] (None: never).
    error_at : dict or None
        Time [s] (1, 2, 3) -> max_i |p_i - p_ri| there [m] (None: not reached).
    """

    scenario: str
    fraction: float
    completed: bool
    offset: tuple | None = None
    saturation_fraction: float | None = None
    convergence_time: float | None = None
    error_at: dict | None = None


@dataclass(frozen=True, eq=False)
class Reproduction:
    """Everything ``reproduce`` reports.

    Attributes
    ----------
    cases : tuple of ReproductionCase
        One per scenario, in order.
    sensitivity : tuple of SensitivityRow
        Per scenario, period and noise model.
    basin : tuple of BasinRow
        Per scenario and offset fraction.
    stability : tuple of StabilityRow
        Per scenario and period.
    """

    cases: tuple
    sensitivity: tuple
    basin: tuple
    stability: tuple


def error_at(result: SimulationResult, t: float):
    """The error x - x_r at the sample nearest to ``t``.

    Parameters
    ----------
    result : SimulationResult
        A run.
    t : float
        Time [s].

    Returns
    -------
    ndarray (4,) or None
        The error [m, m, m/s, m/s]; None when the run ended before ``t``.
    """
    if result.t.size == 0 or result.t[-1] < t:
        return None
    k = int(np.argmin(np.abs(result.t - t)))
    return result.error[k]


def run_reproduction(names=("sim1", "sim2"), *, seeds: int = 5,
                     sample_times=(1e-3, 2e-4, 1e-4), duration: float | None = None,
                     progress: Callable[[str], None] | None = None) -> Reproduction:
    """Run what ``reproduce`` reports: Table II, its seed spread and the sensitivity tables.

    Parameters
    ----------
    names : sequence of str
        Scenarios (built-in names or paths).
    seeds : int
        Noise seeds 0..seeds-1 for the spread of Table II (>= 1).
    sample_times : sequence of float
        Controller periods [s] of the sensitivity table (the scenario's own
        period is always included).
    duration : float, optional
        Shorten the horizon [s] (tests); the stats window is clipped to it.
    progress : callable, optional
        Called with a short string as each step starts.

    Returns
    -------
    Reproduction
        The cases, sensitivity, initial-offset and stability rows.

    Raises
    ------
    InputError
        ``seeds < 1``, or a bad scenario.
    """
    if isinstance(seeds, bool) or not isinstance(seeds, (int, np.integer)) or seeds < 1:
        raise InputError("seeds", seeds, "must be an integer >= 1")
    say = progress or (lambda msg: None)
    cases, sens, stability, basin = [], [], [], []
    for name in names:
        s = load_scenario(name)
        if duration is not None:
            lo, hi = s.simulation.stats_window or (0.0, s.simulation.duration)
            s = s.with_simulation(duration=duration,
                                  stats_window=(min(lo, duration * 0.6), min(hi, duration)))
        say(f"{s.name}: planning and gains at Ts = {s.simulation.sample_time:g} s")
        plan = prepare_loop(s)
        periods = sorted(set(sample_times) | {s.simulation.sample_time}, reverse=True)
        for ts in periods:
            say(f"{s.name}: sensitivity at Ts = {ts:g} s")
            own = ts == s.simulation.sample_time
            p = plan if own else prepare_loop(s, reference=plan.reference, sample_time=ts)
            ex = sampled_loop_exponents(p, window=1.0)
            stability.append(StabilityRow(s.name, ts, float(ex.exponents[0]),
                                          tuple(float(v) for v in ex.largest)))
            case_runs = ([{}, {"noise_std": 0.0}] + [{"seed": k} for k in range(seeds)]
                         if own else [])
            rows = _sensitivity_runs(s, seeds)
            results = simulate_runs(s, p, case_runs + [r for _, runs in rows for r in runs])
            if own:  # Table II: the run as shipped, without noise, over the seeds
                spread = np.array([r.tracking_std for r in results[2:2 + seeds]])
                cases.append(ReproductionCase(s, plan, results[0], results[1], spread))
            sens += _sensitivity_rows(s.name, ts, rows, results[len(case_runs):])
        say(f"{s.name}: initial-error study")
        basin += initial_error_study(s, plan)
    return Reproduction(tuple(cases), tuple(sens), tuple(basin), tuple(stability))


def _sensitivity_runs(s: Scenario, seeds: int) -> list:
    """Per noise model of the sensitivity table: its label and runs (seeds, then seed 0)."""
    noise_models = [
        ("0.1 mm and 0.1 mm/s (default)", tuple(s.simulation.noise_std)),
        ("0.1 mm on positions only", (1e-4, 1e-4, 0.0, 0.0)),
        ("none", (0.0,) * 4),
    ]
    rows = []
    for label, std in noise_models:
        n_seeds = 1 if not any(std) else min(seeds, 3)
        rows.append((label, [{"noise_std": std, "seed": k} for k in range(n_seeds)]))
    return rows


def _sensitivity_rows(name: str, ts: float, rows: list, results: list) -> list:
    """The :class:`SensitivityRow` of each noise model from its runs' results, in order."""
    out, i = [], 0
    for label, runs in rows:
        got = results[i:i + len(runs)]
        i += len(runs)
        stds = np.array([r.tracking_std for r in got])
        r0 = got[0]  # seed 0
        out.append(SensitivityRow(
            scenario=name, sample_time=ts, noise=label, std_mean=stds.mean(axis=0),
            std_sd=stds.std(axis=0), seeds=len(runs), completed=bool(r0.completed),
            saturation_fraction=float(r0.saturation_fraction), error_at_3s=error_at(r0, 3.0)))
    return out


def initial_error_study(scenario: Scenario, plan: LoopPlan,
                        fractions=(0.0, 0.01, 0.1, 0.3, 1.0)) -> list[BasinRow]:
    """Noise-free runs from x_r(0) + f (x0 - x_r(0)) for fractions f of the paper's offset.

    Parameters
    ----------
    scenario : Scenario
        The scenario (its x0 [m, m, m/s, m/s] sets the offset).
    plan : LoopPlan
        Its loop plan (the reference x_r and gains).
    fractions : sequence of float
        Fractions of the offset [-].

    Returns
    -------
    list of BasinRow
        One per fraction (``completed=False`` and no figures when the start
        makes the robots touch).
    """
    x0 = np.asarray(scenario.simulation.x0, float)
    xr0 = plan.x_ref[0]
    starts = {}
    for frac in fractions:
        start = xr0 + frac * (x0 - xr0)
        try:
            scenario.with_simulation(x0=tuple(start))
        except Exception:  # noqa: BLE001 - an offset that makes robots touch is reported
            continue
        starts[frac] = start
    results = dict(zip(starts, simulate_runs(
        scenario, plan, [{"x0": tuple(v), "noise_std": 0.0} for v in starts.values()]),
        strict=True))
    rows = []
    for frac in fractions:
        if frac not in starts:
            rows.append(BasinRow(scenario.name, frac, False))
            continue
        r, start = results[frac], starts[frac]
        errs = {}
        for t in (1.0, 2.0, 3.0):
            e = error_at(r, t)
            errs[t] = None if e is None else float(np.max(np.abs(e[:2])))
        rows.append(BasinRow(scenario.name, frac, bool(r.completed),
                             offset=tuple((start - xr0).tolist()),
                             saturation_fraction=float(r.saturation_fraction),
                             convergence_time=convergence_time(r), error_at=errs))
    return rows
