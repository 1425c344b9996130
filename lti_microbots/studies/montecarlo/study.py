"""Monte Carlo robustness studies: many closed-loop runs over parameter uncertainty.

The controller keeps the scenario's **nominal** model (reference, u_r and gains
of :func:`lti_microbots.engine.simulation.prepare_loop`, computed once); each run
drives a **true** plant whose physical parameters are drawn around nominal,
from an optionally dispersed initial state, with its own measurement noise.
Runs go through the batched engine :func:`lti_microbots.engine.simulation.simulate_batch`
in chunks, and the chunks go to any :class:`concurrent.futures.Executor`
(in-process by default, a process pool with ``workers > 1``, or e.g. a
``dask.distributed`` client's executor).

The runs are drawn by :mod:`lti_microbots.studies.montecarlo.draws` (distribution
and seeds), replayed by :mod:`lti_microbots.studies.montecarlo.replay`, and rendered
(text, Markdown, PNG, CSV) by :mod:`lti_microbots.reports.montecarlo`.

Success rule
------------
A run succeeds when it completes (no contact, the state stays finite) and
its final position errors satisfy ``max_i |p_i(T) - p_ri(T)| <= bound``
(true state, not measured; default 1 mm, :data:`DEFAULT_POSITION_BOUND`).
A run that touches is a failure; it never stops the study.

Beside it, the **gap rule** (``gap_success_*`` keys): the run completes and,
for every neighbouring pair, the RMS over the stats window of the gap
``p_i - p_i+1`` minus the commanded gap (the reference's gap, f(t) of the
scenario) is at most the same bound. It asks whether the pair holds the gap it
was commanded, wherever the pair is; the position rule also asks that it be
at the nominal reference's positions, which a mis-modelled pair cannot do
with one input (docs/adaptive.md).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, replace

import numpy as np

from ...base.errors import ComputationError, InputError
from ...base.interrupts import stop_pool, worker_pool
from ...controllers.registry import get_kind
from ...engine.simulation import (
    LoopPlan,
    measurement_noise,
    prepare_loop,
    simulate_batch,
    tracking_statistics,
)
from ...engine.verdicts import error_statistics
from ...scenario.load import Scenario, load_scenario
from .draws import (
    RunInputs,
    check_study_args,
    density_follows_tau,  # noqa: F401 - re-exported
    draw_runs,
)
from .replay import replay_run, run_scenario, scenario_toml  # noqa: F401 - re-exported
from .results import (  # noqa: F401 - re-exported
    REPORT_BOUNDS,
    Quantiles,
    RunRecord,
    StudyResult,
    assemble_study,
    gap_rms,
    gap_success_mask,
    success_mask,
    wilson_interval,
)

__all__ = [
    "DEFAULT_POSITION_BOUND",
    "CHUNK_MEMORY",
    "MAX_CHUNK",
    "MonteCarloError",
    "ChunkTask",
    "run_chunk",
    "run_study",
    "default_chunk_size",
    "execute_chunks",
]
# also importable from here, as before the split: RunInputs, draw_runs, density_follows_tau
# (montecarlo_draws); scenario_toml, run_scenario, replay_run (montecarlo_replay);
# REPORT_BOUNDS, Quantiles, RunRecord, StudyResult (montecarlo_results)

#: Default success bound on the final position errors [m].
DEFAULT_POSITION_BOUND = 1e-3
#: Memory budget of one chunk (noise, states, measurements, inputs) [bytes].
CHUNK_MEMORY = 1 << 30
#: Largest default chunk (beyond it the per-run cost no longer falls).
MAX_CHUNK = 500


def _bytes_per_sample(states: int) -> int:
    """Bytes per run and sample held by one chunk of ``states`` = 2N states (noise, x,
    x_meas: 3 x 2N floats; u_cmd, u: 2 floats; flags; and the float temporaries of the
    statistics): 145 for two robots."""
    return 8 * (3 * states + 2 + 4) + 1


class MonteCarloError(ComputationError):
    """A chunk of a study failed (in a worker or while being shipped).

    Parameters
    ----------
    message : str
        Which chunk (its first and last run) failed, and why.
    partial : object, optional
        What was computed before (None: nothing kept).
    """


# ---------------------------------------------------------------------------
# one chunk (runs in a worker)


@dataclass(frozen=True, eq=False)
class ChunkTask:
    """Everything a worker needs for runs ``start .. start + len(inputs) - 1`` (picklable).

    Attributes
    ----------
    start : int
        Index of the chunk's first run in the study.
    inputs : RunInputs
        The chunk's drawn runs.
    plan : LoopPlan
        The nominal plan without its ``reference`` (arrays only, a few hundred kB).
    noise_std : tuple of float
        Measurement noise std per measured output (SI units: m, m/s).
    window : tuple of 2 floats
        Stats window [s] of the tracking std.
    substeps : int
        ETDRK4 steps per controller period.
    vf : float
        Constant blood velocity on the true plants [m/s].
    """

    start: int
    inputs: RunInputs
    plan: LoopPlan
    noise_std: tuple
    window: tuple
    substeps: int = 4
    vf: float = 0.0


_OUTPUT_KEYS = ("alive_until", "completed", "contact_time", "final_error", "tracking_std",
                "saturation_fraction", "max_abs_u", "tracking_bias", "tracking_rms",
                "initial_error", "gap_rms")


def run_chunk(task: ChunkTask) -> dict:
    """Simulate one chunk; return per-run arrays and ``start``.

    Runs drawn in contact are not simulated (failures with contact time 0).
    A chunk of one run is simulated next to a copy of itself: numpy's
    one-row matrix product rounds differently from the many-row one, and
    chunking must not change a single bit.

    Parameters
    ----------
    task : ChunkTask
        The chunk.

    Returns
    -------
    dict
        ``start`` and per run: ``alive_until`` (samples simulated),
        ``completed``, ``contact_time`` [s] (NaN: none), ``final_error`` and
        ``tracking_std``, ``tracking_bias``, ``tracking_rms`` (R x 2N, [p1..pN,
        v1..vN] in m and m/s), ``saturation_fraction`` [-], ``max_abs_u`` [T/m],
        ``initial_error`` (max_i |p_i - p_ri| at t = 0 [m], for the verdicts),
        ``gap_rms`` (R x N-1 [m]: per neighbouring gap, the RMS over the stats window
        of the gap minus the reference's gap, :func:`gap_rms`).
    """
    inp, plan = task.inputs, task.plan
    R, n = len(inp), plan.t.size
    N = inp.n_robots
    out = {"start": task.start,
           "alive_until": np.zeros(R, np.int64), "completed": np.zeros(R, bool),
           "contact_time": np.full(R, np.nan), "final_error": np.full((R, 2 * N), np.nan),
           "tracking_std": np.full((R, 2 * N), np.nan), "saturation_fraction": np.zeros(R),
           "max_abs_u": np.zeros(R), "tracking_bias": np.full((R, 2 * N), np.nan),
           "tracking_rms": np.full((R, 2 * N), np.nan),
           "gap_rms": np.full((R, N - 1), np.nan),
           "initial_error": np.max(np.abs(inp.x0[:, :N] - plan.x_ref[0, :N]), axis=1)}
    gaps = inp.x0[:, :N - 1] - inp.x0[:, 1:N]  # every neighbour gap above its contact
    ok = np.flatnonzero(np.all(gaps > inp.contact_distance.reshape(R, N - 1), axis=1))
    out["contact_time"][np.setdiff1d(np.arange(R), ok)] = 0.0
    if ok.size == 0:
        return out
    sel = ok if ok.size > 1 else np.repeat(ok, 2)
    noise = np.empty((sel.size, n, len(task.noise_std)))
    for j, r in enumerate(sel):
        noise[j] = measurement_noise(task.noise_std, n, int(inp.noise_seed[r]))
    res = simulate_batch(plan, inp.plants(sel), inp.x0[sel], noise,
                         contact_distance=inp.contact_distance[sel], substeps=task.substeps,
                         vf=task.vf)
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
        out["tracking_bias"][r] = error_statistics(plan.t[:m], err, task.window, "mean")
        out["tracking_rms"][r] = error_statistics(plan.t[:m], err, task.window, "rms")
        out["gap_rms"][r] = gap_rms(plan.t[:m], res["x"][j, :m], plan.x_ref[:m], task.window)
        out["saturation_fraction"][r] = float(np.mean(res["saturated"][j, :m]))
        out["max_abs_u"][r] = float(np.max(np.abs(res["u"][j, :m])))
    return out


# ---------------------------------------------------------------------------
# results


# ---------------------------------------------------------------------------
# the study


def _as_scenario(scenario) -> Scenario:
    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario)


def default_chunk_size(runs: int, samples: int, workers: int = 1, states: int = 4) -> int:
    """Runs per chunk: the runs split over the workers, capped by memory and MAX_CHUNK.

    Parameters
    ----------
    runs : int
        Runs of the study.
    samples : int
        Samples per run (N + 1).
    workers : int
        Worker processes.
    states : int
        States per run, 2N (default 4: two robots).

    Returns
    -------
    int
        Runs per chunk, >= 1 (:data:`CHUNK_MEMORY` bytes at most per chunk).
    """
    by_memory = max(1, CHUNK_MEMORY // (samples * _bytes_per_sample(states)))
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
        Nominal scenario (the controller's model): two robots, or a row of N
        robots (``[design]`` arrays of length N, tracked along its ``[maneuver]``
        by a kind registered for N, :mod:`lti_microbots.controllers.registry`).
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
        ``[controller] kind``); for a row, a kind that supports N robots
        (``tvlqr``; another is refused with ``controller.kind`` named).
    measure : str, optional
        What the lqg (or adaptive) filter sees (``full``, ``positions``, ``single``, ``centroid``).

    Returns
    -------
    StudyResult
        The study: success rate with its Wilson interval, distributions, worst
        runs with their replay scenarios, and every run's draws and outcomes.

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
    noise_std = (tuple(plan.estimator.std) if plan.estimator is not None
                 else tuple(sim.noise_std))
    window = tuple(sim.stats_window) if sim.stats_window is not None else (0.0, sim.duration)
    inputs = draw_runs(scenario, runs, spread, x0_spread=x0_spread, seed=seed)
    size = chunk_size or default_chunk_size(runs, plan.t.size, workers,
                                            2 * scenario.n_robots)
    starts = list(range(0, runs, size))
    tasks = [ChunkTask(s, inputs.take(s, min(s + size, runs)), lite, noise_std,
                       window, int(substeps), float(sim.vf)) for s in starts]
    parts = execute_chunks(tasks, executor, workers, progress)
    outputs = {k: np.concatenate([parts[s][k] for s in starts]) for k in _OUTPUT_KEYS}
    outputs["success"] = success_mask(outputs, position_bound)
    outputs["gap_success"] = gap_success_mask(outputs, position_bound)
    notes = []
    if "observer" in scenario.extensions and not get_kind(plan.kind).measures:
        notes.append("the scenario's [observer] table is ignored: the study feeds back the "
                     "measured state")
    if plan.estimator is not None:
        notes.append(f"{plan.kind}: {plan.estimator.describe}")
    sens = plan.sensing
    if sens is not None:
        notes.append(f"sensing: a measurement every {sens.stride} control step(s) "
                     f"({sens.stride * plan.sample_time:g} s), delivered {sens.delay} "
                     f"measurement period(s) late, predicted through the nominal model"
                     + (f"; MRI artifact diameters {sens.artifact[0]:.4g}, "
                        f"{sens.artifact[1]:.4g} m" if sens.artifact else ""))
    result = assemble_study(scenario, inputs, outputs, runs=runs, spread=spread,
                            x0_spread=x0_spread,
                            seed=seed, position_bound=float(position_bound), worst=worst,
                            elapsed=time.perf_counter() - t_start, workers=workers, chunk_size=size,
                            sample_time=plan.sample_time, duration=float(plan.t[-1]),
                            notes=tuple(notes), controller=plan.kind,
                            measure=plan.estimator.measure if plan.estimator else "full",
                            observer=(None if plan.estimator is None
                                      else (plan.estimator.measure, plan.estimator.std)))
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


#: The former private name, used by :mod:`lti_microbots.studies.atlas.grid_runner`.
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


_wilson = wilson_interval  # the former private name (tests)
