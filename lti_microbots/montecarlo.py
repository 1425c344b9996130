"""Monte Carlo robustness studies: many closed-loop runs over parameter uncertainty.

The controller keeps the scenario's **nominal** model (reference, u_r and gains
of :func:`lti_microbots.simulation.prepare_loop`, computed once); each run
drives a **true** plant whose physical parameters are drawn around nominal,
from an optionally dispersed initial state, with its own measurement noise.
Runs go through the batched engine :func:`lti_microbots.simulation.simulate_batch`
in chunks, and the chunks go to any :class:`concurrent.futures.Executor`
(in-process by default, a process pool with ``workers > 1``, or e.g. a
``dask.distributed`` client's executor).

The runs are drawn by :mod:`lti_microbots.montecarlo_draws` (distribution
and seeds), replayed by :mod:`lti_microbots.montecarlo_replay`, and rendered
(text, Markdown, PNG, CSV) by :mod:`lti_microbots.montecarlo_report`.

Success rule
------------
A run succeeds when it completes (no contact, the state stays finite) and
its final position errors satisfy ``max_i |p_i(T) - p_ri(T)| <= bound``
(true state, not measured; default 1 mm, :data:`DEFAULT_POSITION_BOUND`).
A run that touches is a failure; it never stops the study.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import ComputationError, InputError
from .interrupts import stop_pool, worker_pool
from .montecarlo_draws import RunInputs, check_study_args, density_follows_tau, draw_runs
from .montecarlo_replay import replay_run, run_scenario, scenario_toml
from .scenario import Scenario, load_scenario
from .simulation import (
    LoopPlan,
    measurement_noise,
    prepare_loop,
    simulate_batch,
    tracking_statistics,
)

__all__ = [
    "DEFAULT_POSITION_BOUND",
    "REPORT_BOUNDS",
    "density_follows_tau",
    "MonteCarloError",
    "RunInputs",
    "ChunkTask",
    "RunRecord",
    "Quantiles",
    "StudyResult",
    "draw_runs",
    "run_chunk",
    "run_study",
    "default_chunk_size",
    "execute_chunks",
    "run_scenario",
    "scenario_toml",
    "replay_run",
]

#: Default success bound on the final position errors [m].
DEFAULT_POSITION_BOUND = 1e-3
#: Bounds [m] of the success-rate-by-bound table of the reports.
REPORT_BOUNDS = (0.5e-3, 1e-3, 2e-3, 5e-3)
#: Memory budget of one chunk (noise, states, measurements, inputs) [bytes].
CHUNK_MEMORY = 1 << 30
#: Largest default chunk (beyond it the per-run cost no longer falls).
MAX_CHUNK = 500
#: Bytes per run and sample held by one chunk (noise, x, x_meas: 3 x 4 floats;
#: u_cmd, u: 2 floats; flags; and the float temporaries of the statistics).
_BYTES_PER_SAMPLE = 8 * (3 * 4 + 2 + 4) + 1

_DISTRIBUTION = ("independent log-normal factors m = exp(sigma z - sigma^2/2), "
                 "sigma^2 = ln(1 + S^2) (mean 1, relative std S) on {names}{clip}; "
                 "controller nominal")


class MonteCarloError(ComputationError):
    """A chunk of a study failed (in a worker or while being shipped)."""


# ---------------------------------------------------------------------------
# one chunk (runs in a worker)


@dataclass(frozen=True, eq=False)
class ChunkTask:
    """Everything a worker needs for runs ``start .. start + len(inputs) - 1`` (picklable).

    ``plan`` is the nominal :class:`~lti_microbots.simulation.LoopPlan` without
    its ``reference`` (arrays only, a few hundred kB).
    """

    start: int
    inputs: RunInputs
    plan: LoopPlan
    noise_std: tuple
    window: tuple
    substeps: int = 4
    vf: float = 0.0


_OUTPUT_KEYS = ("alive_until", "completed", "contact_time", "final_error", "tracking_std",
                "saturation_fraction", "max_abs_u")


def run_chunk(task: ChunkTask) -> dict:
    """Simulate one chunk; return per-run arrays (``_OUTPUT_KEYS``) and ``start``.

    Runs drawn in contact are not simulated (failures with contact time 0).
    A chunk of one run is simulated next to a copy of itself: numpy's
    one-row matrix product rounds differently from the many-row one, and
    chunking must not change a single bit.
    """
    inp, plan = task.inputs, task.plan
    R, n = len(inp), plan.t.size
    out = {"start": task.start,
           "alive_until": np.zeros(R, np.int64), "completed": np.zeros(R, bool),
           "contact_time": np.full(R, np.nan), "final_error": np.full((R, 4), np.nan),
           "tracking_std": np.full((R, 4), np.nan), "saturation_fraction": np.zeros(R),
           "max_abs_u": np.zeros(R)}
    ok = np.flatnonzero((inp.x0[:, 0] - inp.x0[:, 1]) > inp.contact_distance)
    out["contact_time"][np.setdiff1d(np.arange(R), ok)] = 0.0
    if ok.size == 0:
        return out
    sel = ok if ok.size > 1 else np.repeat(ok, 2)
    noise = np.empty((sel.size, n, len(task.noise_std)))
    for j, r in enumerate(sel):
        noise[j] = measurement_noise(task.noise_std, n, int(inp.noise_seed[r]))
    params = {"a": inp.a[sel], "alpha": inp.alpha[sel], "e": inp.e[sel]}
    res = simulate_batch(plan, params, inp.x0[sel], noise,
                         contact_distance=inp.contact_distance[sel], substeps=task.substeps,
                         engine="vector", vf=task.vf)
    del noise
    for j, r in enumerate(ok):
        m = int(res["alive_until"][j])
        err = res["x"][j, :m] - plan.x_ref[:m]
        out["alive_until"][r] = m
        out["completed"][r] = m == n
        if m < n:
            out["contact_time"][r] = res["contact_time"][j]
        out["final_error"][r] = err[-1]
        out["tracking_std"][r] = tracking_statistics(plan.t[:m], err, task.window)
        out["saturation_fraction"][r] = float(np.mean(res["saturated"][j, :m]))
        out["max_abs_u"][r] = float(np.max(np.abs(res["u"][j, :m])))
    return out


# ---------------------------------------------------------------------------
# results


@dataclass(frozen=True)
class Quantiles:
    """Median and 5-95 % of a quantity over runs (NaN when no run qualifies)."""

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

    ``scenario_toml`` is a scenario file of the run's **true** plant, initial
    state and noise seed; :func:`replay_run` with the nominal scenario
    reproduces the run (the controller keeps the nominal model).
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

    @property
    def final_position_error(self) -> float:
        """max_i |p_i - p_ri| at the last sample [m] (NaN if not reached)."""
        return float(max(abs(self.final_error[0]), abs(self.final_error[1])))

    def to_dict(self) -> dict:
        out = {"index": self.index, "noise_seed": self.noise_seed, "x0": list(self.x0),
               "coefficients": self.coefficients, "design": self.design,
               "completed": self.completed, "success": self.success,
               "contact_time": self.contact_time, "final_error": _json(self.final_error),
               "final_position_error": _json(self.final_position_error),
               "tracking_std": _json(self.tracking_std),
               "saturation_fraction": self.saturation_fraction, "max_abs_u": self.max_abs_u,
               "scenario_toml": self.scenario_toml}
        if self.design is None:
            out.pop("design")
        return out


@dataclass(frozen=True, eq=False)
class StudyResult:
    """A Monte Carlo study (see the module notes for the distribution and the rule).

    Attributes
    ----------
    scenario : str
        Nominal scenario name.
    runs, spread, x0_spread, seed, position_bound
        The study's settings (bound [m]).
    distribution, success_rule : str
        What was drawn and what counts as a success, in words.
    n_success, n_completed, n_contact : int
    success_rate : float
        n_success / runs.
    success_interval : tuple
        Wilson 95 % interval of the success rate.
    tracking_std : Quantiles
        Of the 4 tracking stds [m, m, m/s, m/s] over the completed runs.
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
    elapsed, workers, chunk_size, sample_time, duration
        How it was run (not part of :meth:`equals`).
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

    def success_rate_at(self, bound: float) -> float:
        """Share of runs that succeed with a different position bound [m]."""
        return float(np.mean(_success(self.outputs, bound)))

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
            "scenario": self.scenario, "controller": self.controller,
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
            "final_position_error": self.final_position_error.to_dict(),
            "saturation_fraction": {k: _json(v) for k, v in self.saturation.items()},
            "sample_time": self.sample_time, "duration": self.duration,
            "worst_runs": [r.to_dict() for r in self.worst],
            "notes": list(self.notes),
        }
        if timing:
            out.update({"elapsed_s": self.elapsed, "workers": self.workers,
                        "chunk_size": self.chunk_size})
        return out


def _json(v):
    """Floats (or tuples of them) with NaN as None."""
    if isinstance(v, (tuple, list, np.ndarray)):
        return [_json(x) for x in v]
    v = float(v)
    return v if math.isfinite(v) else None


def _success(outputs: dict, bound: float) -> np.ndarray:
    fe = outputs["final_error"][:, :2]
    with np.errstate(invalid="ignore"):
        return outputs["completed"] & np.all(np.isfinite(fe), axis=1) \
            & (np.max(np.abs(fe), axis=1) <= bound)


def _wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple:
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, min(p, mid - half)), min(1.0, max(p, mid + half)))


# ---------------------------------------------------------------------------
# the study


def _as_scenario(scenario) -> Scenario:
    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario)


def default_chunk_size(runs: int, samples: int, workers: int = 1) -> int:
    """Runs per chunk: the runs split over the workers, capped by memory and MAX_CHUNK."""
    by_memory = max(1, CHUNK_MEMORY // (samples * _BYTES_PER_SAMPLE))
    return int(max(1, min(math.ceil(runs / max(1, workers)), by_memory, MAX_CHUNK)))


def run_study(scenario, runs: int = 100, spread: float = 0.05, *, x0_spread: float = 0.0,
              seed: int = 0, executor: Executor | None = None, workers: int = 1,
              chunk_size: int | None = None, position_bound: float = DEFAULT_POSITION_BOUND,
              worst: int = 5, plan: LoopPlan | None = None, substeps: int = 4,
              progress: Callable[[int], None] | None = None, controller: str | None = None,
              measure: str | None = None) -> StudyResult:
    """Run a Monte Carlo robustness study (see the module notes).

    Parameters
    ----------
    scenario : Scenario, str or Path
        Nominal scenario (the controller's model).
    runs : int
        Number of closed-loop runs (>= 1).
    spread : float
        Relative std S of the plant parameters, in [0, 1) (0: nominal plant).
    x0_spread : float
        Relative std of the initial state components (0: the scenario's x0).
    seed : int
        Study seed K; run i depends on (K, i) only.
    executor : concurrent.futures.Executor, optional
        Where the chunks run (any executor: process pool, a dask client's
        ``get_executor()``, ...). Default: in this process when
        ``workers == 1``, else a :class:`ProcessPoolExecutor` of ``workers``.
    workers : int
        Worker processes when no executor is given (also sets the default chunk size).
    chunk_size : int, optional
        Runs per chunk (default :func:`default_chunk_size`). Never changes results.
    position_bound : float
        Success bound on the final position errors [m].
    worst : int
        Number of worst runs to keep with their replay scenario.
    plan : LoopPlan, optional
        Precomputed nominal plan.
    substeps : int
        ETDRK4 steps per controller period.
    progress : callable, optional
        Called with the number of runs of each finished chunk.
    controller : str, optional
        ``"backstepping"``, ``"tvlqr"``, ``"lqg"`` or ``"adaptive"`` (default
        ``[controller] kind``).
    measure : str, optional
        What the lqg (or adaptive) filter sees (``full``, ``positions``, ``single``, ``centroid``).

    Raises
    ------
    InputError
        Bad settings.
    MonteCarloError
        A chunk failed in a worker (the message names the chunk and the cause).
    """
    t_start = time.perf_counter()
    scenario = _as_scenario(scenario)
    check_study_args(runs, spread, x0_spread, seed)
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise InputError("workers", workers, "must be an integer >= 1")
    if not (isinstance(position_bound, (int, float)) and math.isfinite(position_bound)
            and position_bound > 0):
        raise InputError("position_bound", position_bound, "must be a number > 0", "m")
    if chunk_size is not None and (isinstance(chunk_size, bool) or
                                   not isinstance(chunk_size, (int, np.integer))
                                   or chunk_size < 1):
        raise InputError("chunk_size", chunk_size, "must be an integer >= 1")
    runs, seed, spread, x0_spread = int(runs), int(seed), float(spread), float(x0_spread)
    sim = scenario.simulation
    if plan is None:
        plan = prepare_loop(scenario, kind=controller, measure=measure)
    lite = replace(plan, reference=None)
    noise_std = (tuple(plan.estimator["std"]) if plan.estimator is not None
                 else tuple(sim.noise_std))
    window = tuple(sim.stats_window) if sim.stats_window is not None else (0.0, sim.duration)
    inputs = draw_runs(scenario, runs, spread, x0_spread=x0_spread, seed=seed)
    size = chunk_size or default_chunk_size(runs, plan.t.size, workers)
    starts = list(range(0, runs, size))
    tasks = [ChunkTask(s, inputs.take(s, min(s + size, runs)), lite, noise_std,
                       window, int(substeps), float(sim.vf)) for s in starts]
    parts = execute_chunks(tasks, executor, workers, progress)
    outputs = {k: np.concatenate([parts[s][k] for s in starts]) for k in _OUTPUT_KEYS}
    outputs["success"] = _success(outputs, position_bound)
    notes = []
    if "observer" in scenario.extensions and plan.kind not in ("lqg", "adaptive"):
        notes.append("the scenario's [observer] table is ignored: the study feeds back the "
                     "measured state")
    if plan.estimator is not None:
        notes.append(f"{plan.kind}: {plan.estimator['describe']}")
    sens = plan.sensing
    if sens is not None:
        notes.append(f"sensing: a measurement every {sens.stride} control step(s) "
                     f"({sens.stride * plan.sample_time:g} s), delivered {sens.delay} "
                     f"measurement period(s) late, predicted through the nominal model"
                     + (f"; MRI artifact diameters {sens.artifact[0]:.4g}, "
                        f"{sens.artifact[1]:.4g} m" if sens.artifact else ""))
    result = _assemble(scenario, inputs, outputs, runs=runs, spread=spread, x0_spread=x0_spread,
                     seed=seed, position_bound=float(position_bound), worst=worst,
                     elapsed=time.perf_counter() - t_start, workers=workers, chunk_size=size,
                     sample_time=plan.sample_time, duration=float(plan.t[-1]),
                     notes=tuple(notes), controller=plan.kind,
                     measure=plan.estimator["measure"] if plan.estimator else "full",
                     observer=(None if plan.estimator is None
                               else (plan.estimator["measure"], plan.estimator["std"])))
    return replace(result, measure_period=plan.sample_time * (1 if sens is None else sens.stride),
                   delay=0 if sens is None else sens.delay)


def execute_chunks(tasks, executor: Executor | None, workers: int,
                   progress: Callable[[int], None] | None, *, run=None,
                   what: str = "runs") -> dict:
    """Run ``run(task)`` for every task, here or on an executor; ``{task.start: result}``.

    Parameters
    ----------
    tasks : sequence
        Picklable tasks with ``start`` (int) and ``inputs`` (its ``len`` is the
        number of items reported to ``progress``).
    executor : concurrent.futures.Executor or None
        Where the tasks run; None: in this process when ``workers == 1``, else
        a process pool of ``workers`` that dies with this process.
    workers : int
        Worker processes when no executor is given.
    progress : callable or None
        Called with the number of items of each finished task.
    run : callable, optional
        The task function (default :func:`run_chunk`; the design atlas passes its own).
    what : str
        What the items of a task are, in error messages.

    Returns
    -------
    dict
        ``task.start`` -> the task's result.

    Raises
    ------
    MonteCarloError
        A task failed (the message names its items and the cause); the other
        tasks are cancelled.
    """
    run = run_chunk if run is None else run
    parts = {}
    if executor is None and workers == 1:
        for task in tasks:
            parts[task.start] = _guarded(task, run, what)
            if progress is not None:
                progress(len(task.inputs))
        return parts
    own = executor is None
    pool = worker_pool(workers) if own else executor  # workers die with this process
    futures = {}
    clean = False
    try:
        for task in tasks:
            futures[pool.submit(run, task)] = task
        pending = set(futures)
        from concurrent.futures import FIRST_COMPLETED, wait

        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                task = futures[fut]
                try:
                    part = fut.result()
                except Exception as exc:  # noqa: BLE001 - re-raised with the chunk named
                    for other in pending:
                        other.cancel()
                    raise _chunk_error(task, exc, what) from exc
                parts[task.start] = part
                if progress is not None:
                    progress(len(task.inputs))
        clean = True
    finally:
        if own and clean:
            pool.shutdown(wait=True, cancel_futures=True)
        elif own:  # an error, SIGINT or SIGTERM: do not wait for the running chunks
            stop_pool(pool)
    return parts


#: The former private name, used by :mod:`lti_microbots.atlas`.
_execute = execute_chunks


def _guarded(task, run=None, what="runs"):
    try:
        return (run_chunk if run is None else run)(task)
    except Exception as exc:  # noqa: BLE001 - re-raised with the chunk named
        raise _chunk_error(task, exc, what) from exc


def _chunk_error(task, exc, what="runs") -> MonteCarloError:
    stop = task.start + len(task.inputs) - 1
    return MonteCarloError(f"chunk of {what} {task.start} to {stop} failed in a worker: "
                           f"{type(exc).__name__}: {exc}")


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
                  "magnetization": scenario.design.magnetization}
    ct = outputs["contact_time"][i]
    return RunRecord(
        int(i), int(inputs.noise_seed[i]), tuple(inputs.x0[i].tolist()),
        {"a": inputs.a[i].tolist(), "alpha": inputs.alpha[i].tolist(),
         "e": inputs.e[i].tolist(), "contact_distance": float(inputs.contact_distance[i])},
        design, bool(outputs["completed"][i]), bool(outputs["success"][i]),
        None if not np.isfinite(ct) else float(ct), tuple(fe.tolist()),
        tuple(outputs["tracking_std"][i].tolist()), float(outputs["saturation_fraction"][i]),
        float(outputs["max_abs_u"][i]),
        scenario_toml(scenario, inputs, int(i), spread=spread, seed=seed, controller=controller,
                      observer=observer))


def _assemble(scenario, inputs, outputs, *, runs, spread, x0_spread, seed, position_bound,
              worst, elapsed, workers, chunk_size, sample_time, duration, notes,
              controller="backstepping", measure="full", observer=None):
    completed = outputs["completed"]
    fpe = np.max(np.abs(outputs["final_error"][:, :2]), axis=1)
    sat = outputs["saturation_fraction"]
    n_success = int(np.count_nonzero(outputs["success"]))
    # worst first: contact runs by earliest contact, then completed runs by final error
    contact_idx = np.flatnonzero(~completed)
    contact_idx = contact_idx[np.argsort(outputs["contact_time"][contact_idx], kind="stable")]
    done_idx = np.flatnonzero(completed)
    done_idx = done_idx[np.argsort(-np.nan_to_num(fpe[done_idx], nan=np.inf), kind="stable")]
    order = np.concatenate([contact_idx, done_idx])[: max(0, int(worst))]
    names = ("radius, magnetic ratio, wall ratio (per robot) and viscosity"
             if inputs.design is not None else "a, alpha, e (per robot)")
    clip = "; magnetic ratio clipped to 1" if inputs.design is not None else ""
    distribution = _DISTRIBUTION.format(names=names, clip=clip)
    if x0_spread > 0:
        distribution += f"; x0 = x0_nom (1 + {x0_spread:g} z) per component"
    rule = (f"completed (no contact, finite state) and max_i |p_i(T) - p_ri(T)| <= "
            f"{position_bound:g} m at the last sample")
    return StudyResult(
        scenario=scenario.name, runs=runs, spread=spread, x0_spread=x0_spread, seed=seed,
        position_bound=position_bound, distribution=distribution, success_rule=rule,
        n_success=n_success, n_completed=int(np.count_nonzero(completed)),
        n_contact=int(np.count_nonzero(~completed & np.isfinite(outputs["contact_time"]))),
        success_rate=n_success / runs,
        success_interval=_wilson(n_success, runs),
        tracking_std=Quantiles.of(outputs["tracking_std"][completed]),
        final_position_error=Quantiles.of(fpe[completed]),
        saturation={"mean": float(np.mean(sat)), "median": float(np.median(sat)),
                    "p5": float(np.percentile(sat, 5)), "p95": float(np.percentile(sat, 95)),
                    "max": float(np.max(sat))},
        worst=tuple(_record(scenario, inputs, outputs, int(i), spread, seed, controller,
                            observer) for i in order),
        inputs=inputs, outputs=outputs, elapsed=elapsed, workers=workers,
        chunk_size=chunk_size, sample_time=sample_time, duration=duration, notes=notes,
        controller=controller, measure=measure)
