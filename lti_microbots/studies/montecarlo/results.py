"""What a Monte Carlo study gives: per-run records, quantiles and the study result.

:func:`assemble_study` turns the drawn runs and their per-run outcomes (from
:func:`lti_microbots.studies.montecarlo.study.run_chunk`) into a :class:`StudyResult`:
success rate with its Wilson 95 % interval, quantiles over the completed
runs, and the worst runs with their replay scenarios
(:func:`lti_microbots.studies.montecarlo.replay.scenario_toml`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ...base.jsonable import finite_or_none
from .draws import RunInputs, physical_design
from .replay import scenario_toml

__all__ = ["REPORT_BOUNDS", "Quantiles", "RunRecord", "StudyResult", "success_mask",
           "gap_rms", "gap_success_mask", "wilson_interval", "assemble_study"]

#: Bounds [m] of the success-rate-by-bound table of the reports.
REPORT_BOUNDS = (0.5e-3, 1e-3, 2e-3, 5e-3)

_DISTRIBUTION = ("independent log-normal factors m = exp(sigma z - sigma^2/2), "
                 "sigma^2 = ln(1 + S^2) (mean 1, relative std S) on {names}{clip}; "
                 "controller nominal")



@dataclass(frozen=True)
class Quantiles:
    """Median and 5-95 % of a quantity over runs (NaN when no run qualifies).

    Attributes
    ----------
    median : float or tuple of float
        The median (per component for a vector quantity), in the quantity's units.
    p5 : float or tuple of float
        The 5th percentile.
    p95 : float or tuple of float
        The 95th percentile.
    count : int
        Number of runs the figures are over.
    """

    median: tuple
    p5: tuple
    p95: tuple
    count: int

    @classmethod
    def of(cls, values: np.ndarray) -> Quantiles:
        values = np.asarray(values, float)
        shape = values.shape[1:]
        if values.shape[0] == 0:
            nan = tuple(np.full(shape, np.nan).tolist()) if shape else math.nan
            return cls(nan, nan, nan, 0)
        q = np.percentile(values, [50, 5, 95], axis=0)
        conv = (lambda v: tuple(float(x) for x in v)) if shape else float
        return cls(conv(q[0]), conv(q[1]), conv(q[2]), int(values.shape[0]))

    def to_dict(self) -> dict:
        return {"median": _json(self.median), "p5": _json(self.p5), "p95": _json(self.p95),
                "count": self.count}


@dataclass(frozen=True)
class RunRecord:
    """One run, with what it takes to replay it.

    Attributes
    ----------
    index : int
        The run's index in the study.
    noise_seed : int
        Seed of its measurement noise.
    x0 : tuple of 2N floats
        Initial state [p1..pN, v1..vN] [m, m/s].
    coefficients : dict
        True ``a`` [1/s], ``alpha`` [m/s^2 per T/m] (per robot) and, for two
        robots, ``e`` [m^5/s^2] (per robot) and ``contact_distance`` [m]; for a
        row of N > 2, ``e_matrix`` (N x N) [m^5/s^2] and ``contact_distances``
        (N-1) [m] (the keys of its ``[truth]`` table).
    design : dict or None
        True ``radius`` [m], ``magnetic_ratio``, ``wall_ratio``, ``viscosity``
        [Pa.s], ``density`` [kg/m^3], ``magnetization`` [A/m] of a
        ``[design]`` scenario (lists of N).
    completed : bool
        No contact and a finite state to the end.
    success : bool
        Completed within the study's position bound.
    contact_time : float or None
        When the robots touched [s] (None: never).
    final_error : tuple of 2N floats
        x - x_r at the last sample [p1..pN, v1..vN] [m, m/s].
    tracking_std : tuple of 2N floats
        Std of x - x_r over the stats window [m, m/s].
    saturation_fraction : float
        Share of samples with a saturated input [-].
    max_abs_u : float
        Largest applied |u| [T/m].
    scenario_toml : str
        A scenario file of the run's **true** plant, initial state and noise
        seed; :func:`replay_run` with the nominal scenario reproduces the run
        (the controller keeps the nominal model).
    gap_rms : tuple of N-1 floats
        RMS over the stats window of each neighbouring gap minus its commanded
        gap [m] (NaN: not reached).
    gap_success : bool or None
        Completed and every ``gap_rms`` within the bound (the gap rule).
    """

    index: int
    noise_seed: int
    x0: tuple
    coefficients: dict
    design: dict | None
    completed: bool
    success: bool
    contact_time: float | None
    final_error: tuple
    tracking_std: tuple
    saturation_fraction: float
    max_abs_u: float
    scenario_toml: str = field(repr=False, default="")
    gap_rms: tuple = ()
    gap_success: bool | None = None

    @property
    def final_position_error(self) -> float:
        """max_i |p_i - p_ri| at the last sample [m] (NaN if not reached)."""
        return float(max(abs(v) for v in self.final_error[: len(self.final_error) // 2]))

    def to_dict(self) -> dict:
        out = {"index": self.index, "noise_seed": self.noise_seed, "x0": list(self.x0),
               "coefficients": self.coefficients, "design": self.design,
               "completed": self.completed, "success": self.success,
               "contact_time": self.contact_time, "final_error": _json(self.final_error),
               "final_position_error": _json(self.final_position_error),
               "tracking_std": _json(self.tracking_std),
               "saturation_fraction": self.saturation_fraction, "max_abs_u": self.max_abs_u,
               "scenario_toml": self.scenario_toml,
               "gap_rms": _json(self.gap_rms), "gap_success": self.gap_success}
        if self.design is None:
            out.pop("design")
        return out


@dataclass(frozen=True, eq=False)
class StudyResult:
    """A Monte Carlo study (see the module notes for the distribution and the rule).

    Assembled from the chunks' run records by :func:`assemble_study`.

    Attributes
    ----------
    scenario : str
        Nominal scenario name.
    runs, seed : int
        Number of runs and the random seed of the study.
    spread, x0_spread, position_bound : float
        Relative parameter spread, initial-state spread [m] and the success
        bound on the final position error [m].
    distribution, success_rule : str
        What was drawn and what counts as a success, in words.
    n_success, n_completed, n_contact : int
        Runs that met the success rule, ran to the horizon, and ended in contact.
    success_rate : float
        n_success / runs.
    success_interval : tuple
        Wilson 95 % interval of the success rate.
    tracking_std : Quantiles
        Of the 2N tracking stds [p1..pN, v1..vN] [m, m/s] over the completed runs.
    final_position_error : Quantiles
        Of max_i |p_i - p_ri| at the end [m] over the completed runs.
    saturation : dict
        Saturation fraction over all runs: mean, median, p5, p95, max.
    worst : tuple of RunRecord
        Contact runs first (earliest first), then the largest final position errors.
    inputs : RunInputs
        The drawn runs.
    outputs : dict of ndarray
        Per-run outcomes (``alive_until, completed, contact_time, final_error,
        tracking_std, saturation_fraction, max_abs_u, success``).
    elapsed, sample_time, duration : float
        Wall time [s] (not part of :meth:`equals`), controller period [s] and
        horizon [s].
    workers, chunk_size : int
        Worker processes and runs per chunk (not part of :meth:`equals`).
    notes : tuple of str
        What the reader should know (ignored tables, the filter, the sensing schedule).
    controller : str
        The controller kind run.
    measure : str
        What its filter measured (``full`` without a filter).
    measure_period : float or None
        Seconds between measurements [s].
    delay : int
        Measurement periods of latency.
    tracking_bias, tracking_rms : Quantiles or None
        Of the 2N tracking biases (mean error) and RMS [m, m/s] over the
        completed runs: the std hides a bias.
    verdicts : dict
        Number of runs per verdict (:mod:`lti_microbots.engine.verdicts`).
    gap_success_rule : str
        The gap rule, in words (:func:`gap_success_mask`).
    n_gap_success : int
        Runs that met the gap rule.
    gap_success_rate : float or None
        n_gap_success / runs (None: outcomes without ``gap_rms``).
    gap_success_interval : tuple or None
        Its Wilson 95 % interval.
    gap_rms : Quantiles or None
        Of the N-1 gap RMS errors [m] over the completed runs.
    """

    scenario: str
    runs: int
    spread: float
    x0_spread: float
    seed: int
    position_bound: float
    distribution: str
    success_rule: str
    n_success: int
    n_completed: int
    n_contact: int
    success_rate: float
    success_interval: tuple
    tracking_std: Quantiles
    final_position_error: Quantiles
    saturation: dict
    worst: tuple
    inputs: RunInputs
    outputs: dict
    elapsed: float = 0.0
    workers: int = 1
    chunk_size: int = 0
    sample_time: float = 0.0
    duration: float = 0.0
    notes: tuple = ()
    controller: str = "backstepping"
    measure: str = "full"
    measure_period: float | None = None
    delay: int = 0
    tracking_bias: Quantiles | None = None
    tracking_rms: Quantiles | None = None
    verdicts: dict = field(default_factory=dict)
    gap_success_rule: str = ""
    n_gap_success: int = 0
    gap_success_rate: float | None = None
    gap_success_interval: tuple | None = None
    gap_rms: Quantiles | None = None

    def success_rate_at(self, bound: float) -> float:
        """Share of runs that succeed with a different position bound [m]."""
        return float(np.mean(success_mask(self.outputs, bound)))

    def equals(self, other: StudyResult) -> bool:
        """Same settings, same draws and the same numbers bit for bit (NaN equal to NaN)."""
        if (self.scenario, self.runs, self.spread, self.x0_spread, self.seed,
                self.position_bound) != (other.scenario, other.runs, other.spread,
                                         other.x0_spread, other.seed, other.position_bound):
            return False
        pairs = [(getattr(self.inputs, k), getattr(other.inputs, k))
                 for k in ("noise_seed", "x0", "a", "alpha", "e", "contact_distance")]
        pairs += [(self.outputs[k], other.outputs[k]) for k in self.outputs]
        return all(np.array_equal(x, y, equal_nan=True) for x, y in pairs) \
            and self.summary(timing=False) == other.summary(timing=False)

    def summary(self, *, timing: bool = True) -> dict:
        """JSON-safe object of ``montecarlo --json`` (SI units)."""
        out = {
            "scenario": self.scenario, "n_robots": self.inputs.n_robots,
            "controller": self.controller,
            "measure": self.measure, "measure_period": self.measure_period,
            "delay": self.delay, "runs": self.runs, "spread": self.spread,
            "x0_spread": self.x0_spread, "seed": self.seed,
            "distribution": self.distribution, "success_rule": self.success_rule,
            "position_bound": self.position_bound,
            "success_rate": self.success_rate,
            "success_interval95": list(self.success_interval),
            "n_success": self.n_success, "n_completed": self.n_completed,
            "n_contact": self.n_contact,
            "success_rate_by_bound": [{"bound": b, "success_rate": self.success_rate_at(b)}
                                      for b in REPORT_BOUNDS],
            "tracking_std": self.tracking_std.to_dict(),
            "tracking_bias": None if self.tracking_bias is None else self.tracking_bias.to_dict(),
            "tracking_rms": None if self.tracking_rms is None else self.tracking_rms.to_dict(),
            "verdicts": dict(self.verdicts),
            "final_position_error": self.final_position_error.to_dict(),
            "saturation_fraction": {k: _json(v) for k, v in self.saturation.items()},
            "sample_time": self.sample_time, "duration": self.duration,
            "worst_runs": [r.to_dict() for r in self.worst],
            "notes": list(self.notes),
            "gap_success_rule": self.gap_success_rule,
            "gap_success_rate": self.gap_success_rate,
            "gap_success_interval95": (None if self.gap_success_interval is None
                                       else list(self.gap_success_interval)),
            "n_gap_success": self.n_gap_success,
            "gap_rms": None if self.gap_rms is None else self.gap_rms.to_dict(),
        }
        if timing:
            out.update({"elapsed_s": self.elapsed, "workers": self.workers,
                        "chunk_size": self.chunk_size})
        return out


def _json(v):
    """Floats (or tuples of them) with NaN as None."""
    if isinstance(v, (tuple, list, np.ndarray)):
        return [_json(x) for x in v]
    return finite_or_none(v)


def success_mask(outputs: dict, bound: float) -> np.ndarray:
    """Which runs succeed with position bound ``bound``.

    Parameters
    ----------
    outputs : dict of ndarray
        Per-run outcomes (``completed``, ``final_error`` R x 2N [p1..pN, v1..vN],
        m and m/s).
    bound : float
        Bound on max_i |p_i(T) - p_ri(T)| [m].

    Returns
    -------
    ndarray of bool (R,)
        Completed, finite and within the bound.
    """
    fe = _positions(outputs["final_error"])
    with np.errstate(invalid="ignore"):
        return outputs["completed"] & np.all(np.isfinite(fe), axis=1) \
            & (np.max(np.abs(fe), axis=1) <= bound)


def gap_rms(t, x, x_ref, window) -> np.ndarray:
    """RMS over the stats window of each neighbouring gap minus the commanded gap.

    Parameters
    ----------
    t : array_like (M,)
        Sample times [s].
    x : array_like (M, 2N)
        The true state [p1..pN, v1..vN] [m, m/s].
    x_ref : array_like (M, 2N)
        The reference; its gaps ``p_ri - p_r,i+1`` are the commanded gaps [m].
    window : tuple of 2 floats
        The stats window [s].

    Returns
    -------
    ndarray (N-1,)
        Per neighbouring gap [m]; NaN when no sample falls in the window.
    """
    from ...engine.statistics import error_statistics

    x, x_ref = np.asarray(x, float), np.asarray(x_ref, float)
    n = x.shape[1] // 2
    err = (x[:, : n - 1] - x[:, 1:n]) - (x_ref[:, : n - 1] - x_ref[:, 1:n])
    return error_statistics(t, err, window, "rms")


def gap_success_mask(outputs: dict, bound: float) -> np.ndarray:
    """Which runs meet the gap rule with bound ``bound``.

    Parameters
    ----------
    outputs : dict of ndarray
        Per-run outcomes (``completed``, ``gap_rms`` R x N-1 [m]).
    bound : float
        Bound on every neighbouring gap's RMS error over the stats window [m].

    Returns
    -------
    ndarray of bool (R,)
        Completed, finite and every gap within the bound.
    """
    g = np.asarray(outputs["gap_rms"], float)
    with np.errstate(invalid="ignore"):
        return outputs["completed"] & np.all(np.isfinite(g), axis=1) \
            & np.all(g <= bound, axis=1)


def _verdict_counts(outputs, bound) -> dict:
    """Runs per verdict (:func:`lti_microbots.engine.verdicts.batch_verdicts`)."""
    from ...engine.verdicts import VERDICTS, batch_verdicts

    fe = outputs["final_error"]
    v = batch_verdicts(outputs["completed"], np.isfinite(outputs["contact_time"])
                       & ~outputs["completed"], np.all(np.isfinite(fe), axis=1), False,
                       np.max(np.abs(_positions(fe)), axis=1),
                       outputs.get("initial_error", 0.0), bound=bound)
    return {k: int(np.count_nonzero(v == k)) for k in VERDICTS if np.any(v == k)}


def _positions(final_error: np.ndarray) -> np.ndarray:
    """The position columns p1..pN of per-run errors (R, 2N)."""
    return final_error[:, : final_error.shape[1] // 2]


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple:
    """Wilson score interval of a success rate k / n.

    Parameters
    ----------
    k : int
        Successes.
    n : int
        Trials (>= 1).
    z : float
        Standard normal quantile (default 95 %).

    Returns
    -------
    tuple of 2 floats
        Lower and upper bound in [0, 1], containing k / n.
    """
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, min(p, mid - half)), min(1.0, max(p, mid + half)))


def _record(scenario, inputs, outputs, i, spread, seed, controller=None,
            observer=None) -> RunRecord:
    fe = outputs["final_error"][i]
    design = None
    if inputs.design is not None:
        d = inputs.design
        design = {"radius": d["radius"][i].tolist(),
                  "magnetic_ratio": d["magnetic_ratio"][i].tolist(),
                  "wall_ratio": d["wall_ratio"][i].tolist(),
                  "viscosity": float(d["viscosity"][i]),
                  "density": d["density"][i].tolist(),
                  "magnetization": physical_design(scenario).magnetization}
    ct = outputs["contact_time"][i]
    coefficients = {"a": inputs.a[i].tolist(), "alpha": inputs.alpha[i].tolist()}
    if inputs.e.ndim == 2:  # two robots
        coefficients.update(e=inputs.e[i].tolist(),
                            contact_distance=float(inputs.contact_distance[i]))
    else:  # a row: the keys of its [truth] table
        coefficients.update(e_matrix=inputs.e[i].tolist(),
                            contact_distances=inputs.contact_distance[i].tolist())
    return RunRecord(
        int(i), int(inputs.noise_seed[i]), tuple(inputs.x0[i].tolist()), coefficients,
        design, bool(outputs["completed"][i]), bool(outputs["success"][i]),
        None if not np.isfinite(ct) else float(ct), tuple(fe.tolist()),
        tuple(outputs["tracking_std"][i].tolist()), float(outputs["saturation_fraction"][i]),
        float(outputs["max_abs_u"][i]),
        scenario_toml(scenario, inputs, int(i), spread=spread, seed=seed, controller=controller,
                      observer=observer),
        tuple(outputs["gap_rms"][i].tolist()) if "gap_rms" in outputs else (),
        bool(outputs["gap_success"][i]) if "gap_success" in outputs else None)


def assemble_study(scenario, inputs: RunInputs, outputs: dict, *, runs, spread, x0_spread,
                   seed, position_bound, worst, elapsed, workers, chunk_size, sample_time,
                   duration, notes, controller="backstepping", measure="full",
                   observer=None) -> StudyResult:
    """The :class:`StudyResult` of drawn runs and their outcomes.

    Parameters
    ----------
    scenario : Scenario
        The nominal scenario.
    inputs : RunInputs
        The drawn runs.
    outputs : dict of ndarray
        Per-run outcomes of :func:`lti_microbots.studies.montecarlo.study.run_chunk`
        (concatenated), with ``success``.
    runs : int
        Number of runs.
    spread : float
        Relative parameter spread [-].
    x0_spread : float
        Relative initial-state spread [-].
    seed : int
        Study seed.
    position_bound : float
        Success bound [m].
    worst : int
        Number of worst runs kept.
    elapsed : float
        Wall time [s].
    workers : int
        Worker processes.
    chunk_size : int
        Runs per chunk.
    sample_time : float
        Controller period [s].
    duration : float
        Horizon [s].
    notes : tuple of str
        Notes for the reader.
    controller : str
        Controller kind.
    measure : str
        What its filter measured.
    observer : tuple, optional
        The lqg filter's ``(model, noise_std)`` (for the replay scenarios).

    Returns
    -------
    StudyResult
        The study.
    """
    completed = outputs["completed"]
    fpe = np.max(np.abs(_positions(outputs["final_error"])), axis=1)
    sat = outputs["saturation_fraction"]
    n_success = int(np.count_nonzero(outputs["success"]))
    # worst first: contact runs by earliest contact, then completed runs by final error
    contact_idx = np.flatnonzero(~completed)
    contact_idx = contact_idx[np.argsort(outputs["contact_time"][contact_idx], kind="stable")]
    done_idx = np.flatnonzero(completed)
    done_idx = done_idx[np.argsort(-np.nan_to_num(fpe[done_idx], nan=np.inf), kind="stable")]
    order = np.concatenate([contact_idx, done_idx])[: max(0, int(worst))]
    names = ("radius, magnetic ratio, wall ratio (per robot) and viscosity"
             if inputs.design is not None else "a, alpha, e (per robot)" if inputs.e.ndim == 2
             else "a, alpha (per robot) and e_ij (per ordered pair)")
    clip = "; magnetic ratio clipped to 1" if inputs.design is not None else ""
    distribution = _DISTRIBUTION.format(names=names, clip=clip)
    if x0_spread > 0:
        distribution += f"; x0 = x0_nom (1 + {x0_spread:g} z) per component"
    rule = (f"completed (no contact, finite state) and max_i |p_i(T) - p_ri(T)| <= "
            f"{position_bound:g} m at the last sample")
    has_gap = "gap_rms" in outputs
    gap_ok = outputs.get("gap_success")
    if has_gap and gap_ok is None:
        gap_ok = gap_success_mask(outputs, position_bound)
    n_gap = int(np.count_nonzero(gap_ok)) if has_gap else 0
    gap_rule = (f"completed (no contact, finite state) and, for every neighbouring gap, "
                f"the RMS over the stats window of (gap - commanded gap) <= "
                f"{position_bound:g} m") if has_gap else ""
    return StudyResult(
        gap_success_rule=gap_rule, n_gap_success=n_gap,
        gap_success_rate=n_gap / runs if has_gap else None,
        gap_success_interval=wilson_interval(n_gap, runs) if has_gap else None,
        gap_rms=Quantiles.of(outputs["gap_rms"][completed]) if has_gap else None,
        scenario=scenario.name, runs=runs, spread=spread, x0_spread=x0_spread, seed=seed,
        position_bound=position_bound, distribution=distribution, success_rule=rule,
        n_success=n_success, n_completed=int(np.count_nonzero(completed)),
        n_contact=int(np.count_nonzero(~completed & np.isfinite(outputs["contact_time"]))),
        success_rate=n_success / runs,
        success_interval=wilson_interval(n_success, runs),
        tracking_std=Quantiles.of(outputs["tracking_std"][completed]),
        tracking_bias=(Quantiles.of(outputs["tracking_bias"][completed])
                       if "tracking_bias" in outputs else None),
        tracking_rms=(Quantiles.of(outputs["tracking_rms"][completed])
                      if "tracking_rms" in outputs else None),
        verdicts=_verdict_counts(outputs, position_bound),
        final_position_error=Quantiles.of(fpe[completed]),
        saturation={"mean": float(np.mean(sat)), "median": float(np.median(sat)),
                    "p5": float(np.percentile(sat, 5)), "p95": float(np.percentile(sat, 95)),
                    "max": float(np.max(sat))},
        worst=tuple(_record(scenario, inputs, outputs, int(i), spread, seed, controller,
                            observer) for i in order),
        inputs=inputs, outputs=outputs, elapsed=elapsed, workers=workers,
        chunk_size=chunk_size, sample_time=sample_time, duration=duration, notes=notes,
        controller=controller, measure=measure)
