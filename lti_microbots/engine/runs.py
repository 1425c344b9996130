"""Several closed-loop runs of one scenario on one plan, handed to the kernel together.

A study (``reproduce``'s seed spread and sensitivity tables, ``compare``'s
noisy and noise-free runs) runs the same loop plan (reference, u_r, gains,
Kalman schedule) many times with other noise seeds, noise levels or initial
states. :func:`simulate_runs` takes them as one batch: identical runs are
simulated once, and the rest go to the kernel in the way that costs least
for their number:

* runs whose loop steps on array lanes anyway (a Kalman filter or a sensing
  schedule: lqg, adaptive) and any batch of at least :data:`VECTOR_MIN_RUNS`
  runs go to :func:`~lti_microbots.engine.simulation.simulate_batch` as one
  batch of R runs (the vector engine's cost per sample is nearly flat in R);
* fewer full-state runs go one by one through the scalar fast path (plain
  floats, about 20 times cheaper per sample than a batch of one; below about
  20 runs a loop of them is the cheaper batch).

Either way every run's numbers are those of
:func:`~lti_microbots.engine.simulation.simulate` with the same arguments:
bit for bit on the scalar path, to rounding on the vector lanes (1e-12 of
each signal's scale: the lanes round the ETDRK4 sums in their own order, and
a filter's (R, 4) @ (4, 4) products round differently for R = 1 and R > 1;
tests/test_runs.py).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..base.errors import InputError
from ..scenario.load import Scenario
from . import compiled
from .loop_plan import LoopPlan, plan_controller
from .results import SimulationResult
from .simulation import plant_contact, run_noise, run_result, simulate_batch
from .verdicts import warn_verdict

__all__ = ["VECTOR_MIN_RUNS", "run_key", "simulate_runs"]

#: Full-state runs from which one vector batch beats a loop of scalar runs (measured:
#: reports/performance.md, section 3: a batch of R costs about 0.17 ms + R x 0.004 ms per
#: sample, a scalar run about 0.008 ms per sample).
VECTOR_MIN_RUNS = 32

_KEYS = ("noise_std", "seed", "x0")


def run_key(scenario: Scenario, run: Mapping, *, full_state: bool = True) -> tuple:
    """What makes a run distinct: its noise std, seed and initial state (the scenario's by default).

    Parameters
    ----------
    scenario : Scenario
        The scenario whose defaults fill the missing keys.
    run : mapping
        Any of ``noise_std`` (one float or one per measured output, SI),
        ``seed`` (int), ``x0`` (2N floats [m, m/s]).
    full_state : bool, optional
        The controller measures the full state (no filter): a missing
        ``noise_std`` is then the scenario's, and every std is spread over the
        2N states (as :func:`~lti_microbots.engine.simulation.simulate` does).

    Returns
    -------
    tuple
        ``(noise_std, seed, x0)``, hashable; ``noise_std`` None (the plan's
        filter default), a float or a tuple of floats.

    Raises
    ------
    InputError
        An unknown key.
    """
    unknown = set(run) - set(_KEYS)
    if unknown:
        raise InputError("runs", sorted(unknown)[0], f"must be one of {', '.join(_KEYS)}")
    sim = scenario.simulation
    std = run.get("noise_std")
    if full_state:
        std = tuple(float(v) for v in np.broadcast_to(sim.noise_std if std is None else std,
                                                      (2 * scenario.n_robots,)))
    elif std is not None:
        std = float(std) if np.ndim(std) == 0 else tuple(float(v) for v in std)
    seed = int(sim.seed if run.get("seed") is None else run["seed"])
    x0 = tuple(float(v) for v in (sim.x0 if run.get("x0") is None else run["x0"]))
    return std, seed, x0


def _batch(scenario: Scenario, plan: LoopPlan, keys: list, substeps: int, *,
           engine: str = "auto", controller=None) -> list:
    """The runs ``keys`` as one :func:`simulate_batch` call (what :func:`simulate` does for one)."""
    sim = scenario.simulation
    noises = [run_noise(scenario, plan, noise_std=std, seed=seed) for std, seed, _ in keys]
    plant = scenario.plant_coefficients
    out = simulate_batch(plan, plant, np.array([x0 for _, _, x0 in keys], float),
                         np.stack([noise for noise, _ in noises]),
                         contact_distance=plant_contact(plant), substeps=substeps,
                         measurement=noises[0][1], vf=sim.vf, engine=engine,
                         controller=controller)
    window = sim.stats_window if sim.stats_window is not None else (0.0, sim.duration)
    return [run_result(plan, out, i, window) for i in range(len(keys))]


def simulate_runs(scenario: Scenario, plan: LoopPlan, runs: Sequence[Mapping], *,
                  substeps: int = 4) -> list[SimulationResult]:
    """Simulate ``runs`` (noise std, seed, initial state each) of ``scenario`` on ``plan``.

    Each run's verdict is warned as :func:`~lti_microbots.engine.simulation.simulate`
    warns it (a ConvergenceWarning unless it converged; once per distinct run).

    Parameters
    ----------
    scenario : Scenario
        The scenario (true plant, noise, seed, x0, blood velocity).
    plan : LoopPlan
        The shared plan (:func:`~lti_microbots.engine.simulation.prepare_loop`).
    runs : sequence of mapping
        Per run, the overrides of :func:`run_key` (``noise_std`` SI, ``seed``,
        ``x0`` [m, m/s]); ``{}`` is the scenario's own run.
    substeps : int, optional
        ETDRK4 steps per controller period (default 4).

    Returns
    -------
    list of SimulationResult
        One per run, in order (equal runs are one immutable result).

    Raises
    ------
    InputError
        An unknown key in a run, or an ``x0`` that the scenario refuses
        (robots touching).
    """
    full_state = plan.measurement is None
    keys = [run_key(scenario, r, full_state=full_state) for r in runs]
    unique = list(dict.fromkeys(keys))
    own = tuple(float(v) for v in scenario.simulation.x0)
    for _, _, x0 in unique:
        if x0 != own:
            scenario.with_simulation(x0=x0)  # refuses a start where the robots touch
    arrays = not full_state or plan.sensing is not None or plan.estimator is not None
    if len(unique) > 1 and (arrays or len(unique) >= VECTOR_MIN_RUNS
                            or compiled.choose(len(unique), plan.t.size)):
        # one batch (the compiled loop when the runs together repay numba's start)
        done = dict(zip(unique, _batch(scenario, plan, unique, substeps), strict=True))
    else:  # one scalar run each, sharing the controller (its gain lists built once)
        controller = plan_controller(plan, substeps=substeps) if not arrays else None
        done = {key: _batch(scenario, plan, [key], substeps, engine="auto",
                            controller=controller)[0] for key in unique}
    for key in unique:
        warn_verdict(done[key], stacklevel=3)
    return [done[k] for k in keys]
