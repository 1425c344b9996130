"""The sampled-data closed loop (docs/contract.md section 2), for one run or a batch, 2 or N robots.

At ``t_k = k Ts`` the controller samples the state, adds Gaussian noise,
computes its command (the paper's ``u_k = u_r(t_k) + K(t_k) (x_meas -
x_r(t_k))`` with ``K = delta^T T_z`` (eq. 23), or whichever controller kind
the registry holds: :mod:`lti_microbots.controllers.registry`), limits it by
the time scaling of Section VI (for a scalar input the clip ``u_a = u_k /
max(1, |u_k| / u_max)``) and holds ``u_a`` on ``[t_k, t_{k+1})``. Between
samples the nonlinear plant (6) is integrated by an exponential Runge-Kutta
method (ETDRK4, Cox and Matthews 2002): the linear part (velocity, drag) is
propagated exactly by matrix exponentials computed once, the dipole term and
the held input by the fourth-order scheme. Its local error is far below 1e-9
relative at the default ``substeps`` (tests compare it with ``solve_ivp`` at
rtol 1e-12).

Everything that depends only on time (reference, u_r, gain row K) is
precomputed on the sample grid by the kind's plan builder (:func:`prepare_loop`
returns a :class:`~lti_microbots.controllers.plan.LoopPlan`); a run then costs
a few small array operations per sample, and a batch of runs (perturbed
plants, initial states, noise) shares the same precomputation. A scenario of
N > 2 robots is tracked along its ``[maneuver]``.
"""

from __future__ import annotations

import numpy as np

from ..base.errors import ContactError, InputError
from ..controllers.plan import LoopPlan
from ..controllers.registry import PlanRequest, get_kind
from ..estimation.kalman import SingleRunEstimator
from ..model.stepping import ETDStepper
from ..planning.trajectory import Reference, plan_reference
from ..scenario.load import Scenario
from .kernel import run_loop
from .loop_plan import loop_controller, loop_estimator, loop_objects, plan_controller
from .loop_stability import (  # noqa: F401  (re-exported)
    LoopExponents,
    closed_loop_matrices,
    sampled_loop_exponents,
)
from .results import (  # noqa: F401  (re-exported)
    RAN_TO_THE_END,
    SimulationResult,
    converged,
    convergence_time,
    final_position_error,
    tracking_statistics,
)
from .verdicts import CONVERGED_BOUND, CONVERGED_RULE, warn_verdict  # noqa: F401

# LoopPlan, loop_controller, loop_estimator (engine.loop_plan), ETDStepper (model.stepping),
# the loop exponents (engine.loop_stability) and the result type and its figures
# (engine.results) stay importable from here.
_REEXPORTED = (LoopPlan, loop_controller, loop_estimator, ETDStepper)

__all__ = [
    "prepare_loop",
    "reference_start",
    "scenario_reference",
    "simulate_batch",
    "simulate",
    "track_maneuver",
    "closed_loop_system",
    "measurement_noise",
    "run_noise",
    "run_result",
    "plant_contact",
    "sample_grid",
]


def sample_grid(duration: float, sample_time: float) -> np.ndarray:
    """Sample times ``k Ts`` on [0, duration] (the last one at or just below duration).

    Parameters
    ----------
    duration : float
        Horizon [s].
    sample_time : float
        Ts [s].

    Returns
    -------
    numpy.ndarray (T,)
        The sample times [s].

    Raises
    ------
    InputError
        More samples than the work limit (:func:`lti_microbots.base.limits.check_samples`).
    """
    from ..base.limits import check_samples  # work limit: size the grid before allocating it

    n = check_samples(duration=duration, sample_time=sample_time)
    return np.arange(n + 1) * sample_time


#: x0 is on the reference when no component differs from x_r(0) by more than this (SI).
ON_REFERENCE = 1e-9


def reference_start(scenario, kind: str | None = None) -> str:
    """The ``[reference] start`` in force: the scenario's, else the controller kind's default.

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    kind : str, optional
        The controller kind (default ``[controller] kind``).

    Returns
    -------
    str
        ``"reference"``, ``"measured"`` or ``"optimal"`` (the last as the default
        of tvlqr and lqg: :attr:`~lti_microbots.controllers.registry.ControllerKind.default_start`).
    """
    if scenario.start is not None:
        return scenario.start
    try:
        spec = get_kind(scenario.controller.kind if kind is None else kind)
    except InputError:  # no [controller] table: the reference as planned
        return "reference"
    return spec.default_start


def scenario_reference(scenario, duration: float | None = None, *, kind: str | None = None,
                       start: str | None = None):
    """The reference of ``scenario`` over ``duration`` (default the simulation's).

    Two robots: ``[reference] start = "reference"`` (default) plans Lemma 1
    from the scenario's x_r1(0), xdot_r1(0); ``start = "measured"`` plans the
    reference that starts at the initial state ``simulation.x0`` and whose
    gap joins f(t) at ``join_time`` after a coast under u = 0
    (:func:`lti_microbots.planning.joining.measured_reference`); ``start =
    "optimal"`` (the default of tvlqr and lqg, :func:`reference_start`) plans
    Lemma 1 and, when x0 is off it (any component by more than
    :data:`ON_REFERENCE`), the minimum-energy plan of (6) from x0 onto it at
    ``join_time`` (:func:`lti_microbots.planning.optimal_join.optimal_join_reference`).
    N > 2 robots: the ``[maneuver]`` plan
    (:func:`lti_microbots.planning.maneuver.plan_maneuver`).

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    duration : float, optional
        Horizon [s] (default ``simulation.duration``).
    kind : str, optional
        The controller kind whose default start applies (default ``[controller] kind``).
    start : str, optional
        The start to plan (default :func:`reference_start`).

    Returns
    -------
    object
        The planned reference (``state(t)``, ``input(t)``, ``coefficients``).

    Raises
    ------
    InputError
        An N-robot scenario without ``[maneuver]``, or a horizon past its end.
    ComputationError
        The maneuver or the optimal join could not be planned (its best plan as
        ``partial``).
    """
    sim, ctl = scenario.simulation, scenario.controller
    duration = sim.duration if duration is None else duration
    if scenario.n_robots > 2:
        return _maneuver_reference(scenario, duration)
    ref = scenario.reference
    start = reference_start(scenario, kind) if start is None else start
    if start == "measured":
        from ..planning.joining import measured_reference

        return measured_reference(scenario.coefficients, scenario.gap, sim.x0, duration=duration,
                                  join_time=ref.join_time_for(start), coast_time=ref.coast_time,
                                  u_max=ctl.u_max, sample_time=sim.sample_time)
    base = plan_reference(scenario.coefficients, scenario.gap, x1_0=ref.x1, v1_0=ref.v1,
                          duration=duration, u_max=ctl.u_max)
    x0 = np.asarray(sim.x0, float)
    if start != "optimal" or np.max(np.abs(x0 - base.state(0.0)[0])) <= ON_REFERENCE:
        return base
    return _optimal_join(scenario, base, x0, duration, explicit=scenario.start == "optimal")


def _optimal_join(scenario, base, x0, duration: float, *, explicit: bool):
    """The optimal join onto ``base``; as the kind's default (not ``explicit``), ``base``
    itself with a warning when the join does not fit the horizon or is infeasible."""
    from dataclasses import replace

    from ..base.errors import ComputationError
    from ..planning.optimal_join import JOIN_PIECE, optimal_join_reference

    sim, ctl = scenario.simulation, scenario.controller
    join = scenario.reference.join_time_for("optimal")
    why = None
    if not explicit and join >= duration:
        why = f"the join time {join:g} s is not inside the horizon {duration:g} s"
    else:
        try:
            return optimal_join_reference(scenario.coefficients, base, x0, join_time=join,
                                          u_max=ctl.u_max, duration=duration,
                                          piece=max(JOIN_PIECE, sim.sample_time))
        except (ComputationError, InputError) as exc:
            if explicit:
                raise
            why = str(exc).removeprefix("start = 'optimal': ")
    note = (f"start: the default optimal join from x0 was not planned ({why}); the loop "
            "tracks the reference as planned from its own x_r(0) ([reference] start = "
            "'optimal' makes the join required, 'reference' silences this)")
    return replace(base, warnings=tuple(base.warnings) + (note,))


def _maneuver_reference(scenario, duration: float):
    from ..planning.maneuver import plan_maneuver

    if scenario.maneuver is None:
        raise InputError("maneuver", "<missing>", f"is required to track a row of N = "
                         f"{scenario.n_robots} robots (the reference is the planned maneuver)")
    plan = plan_maneuver(scenario.row, scenario.maneuver, u_max=scenario.controller.u_max)
    if duration > plan.duration * (1 + 1e-12):
        raise InputError("simulation.duration", duration, f"must be <= the maneuver's "
                         f"duration = {plan.duration:.6g} s (the reference ends there)", "s")
    return plan


def prepare_loop(scenario, *, reference=None, sample_time: float | None = None,
                 kind: str | None = None, measure: str | None = None,
                 measure_std=None) -> LoopPlan:
    """Plan the reference and the controller kind's schedules on the sample grid.

    The kind (``[controller] kind``, or ``kind``) is looked up in the
    registry (:mod:`lti_microbots.controllers.registry`), which says what it
    needs and makes its plan.

    Parameters
    ----------
    scenario : Scenario
        The scenario (design, gap or maneuver, controller, simulation tables).
    reference : object, optional
        Reuse a planned reference (default :func:`scenario_reference`).
    sample_time : float, optional
        Controller period Ts [s] (default the scenario's).
    kind : str, optional
        A registered controller kind (default ``[controller] kind``).
    measure, measure_std : optional
        For a kind with an estimator (``lqg``, ``adaptive``): the measurement
        model its filter sees (``full``, ``positions``, ``single``,
        ``centroid``; default ``[observer] model`` or ``full``) and its noise
        std (default: the scenario's noise std of those states), as for the
        EKF (:func:`lti_microbots.estimation.filter_design.design_filter`).

    Returns
    -------
    LoopPlan
        The plan on the sample grid.

    Raises
    ------
    InputError
        An unknown controller, a bad sample time, or options that do not fit
        the controller (keyed by the scenario key: ``controller.kind``,
        ``simulation.sample_time``, ``observer.model`` ...).
    """
    sim, ctl = scenario.simulation, scenario.controller
    spec = get_kind(ctl.kind if kind is None else kind)
    n = scenario.n_robots
    if not spec.supports(n):
        raise InputError("controller.kind", spec.name, f"runs rows of at most {spec.max_robots} "
                         f"robots; this scenario has N = {n} (kinds for N = {n}: "
                         f"{', '.join(_kinds_for(n))})")
    ts = sim.sample_time if sample_time is None else float(sample_time)
    if not (np.isfinite(ts) and 0 < ts <= sim.duration):
        raise InputError("simulation.sample_time", ts,
                         f"must be in (0, duration = {sim.duration:.6g}] s", "s")
    start = reference_start(scenario, spec.name)
    if start not in spec.starts:
        raise InputError("reference.start", start, f"is not offered by the {spec.name} "
                         f"controller (it accepts: {', '.join(spec.starts)})")
    for key in spec.required:
        if getattr(ctl, key, None) is None:
            raise InputError(f"controller.{key}", "<missing>", f"is required by the "
                             f"{spec.name} controller")
    if not spec.measures and (measure is not None or measure_std is not None):
        raise InputError("observer.model", measure if measure is not None else measure_std,
                         f"is what a controller's filter sees: {spec.name} has none (kinds "
                         f"with one: {', '.join(k for k in _kinds_for(n) if get_kind(k).measures)}"
                         "; or an EKF: --observer ekf)")
    if reference is None:
        reference = scenario_reference(scenario, kind=spec.name)
    t = sample_grid(sim.duration, ts)
    plan = spec.call("plan", PlanRequest(scenario, reference, t, ts, measure, measure_std))
    if not isinstance(plan, LoopPlan):
        raise InputError("controller.kind", spec.name, "its plan builder must return a LoopPlan")
    return plan


def _kinds_for(n: int) -> tuple:
    from ..controllers.registry import kind_names

    return kind_names(n_robots=n)


def simulate_batch(plan: LoopPlan, params, x0, noise, *, contact_distance=0.0,
                   substeps: int = 4, vf=0.0, engine: str = "auto", estimator=None,
                   measurement=None, controller=None) -> dict:
    """Run R closed loops at once on ``plan``'s grid (through :func:`kernel.run_loop`).

    Parameters
    ----------
    plan : LoopPlan
        Shared reference and gains (the controller's nominal model).
    params : Coefficients, RowCoefficients or mapping
        The true plants: one, or a batch with arrays of shape (R, N).
    x0 : array_like (R, 2N)
        Initial states [m, m/s].
    noise : array_like (R, T, p)
        Measurement noise added at each sample (already scaled) [m, m/s].
    contact_distance : float or array
        Gap at or below which a run stops [m] (see :func:`~lti_microbots.engine.kernel.run_loop`).
    substeps : int
        ETDRK4 steps per sample period.
    vf : float
        Blood velocity [m/s] seen by the true plants (the controller assumes 0).
    engine : "auto", "vector", "scalar" or "compiled"
        "vector" steps all runs together on arrays; "scalar" runs one plant
        in plain floats (far less overhead for a single run); "compiled" the
        numba loop of :mod:`lti_microbots.engine.compiled` (a gain schedule
        fed the measured state); "auto" takes the compiled loop where it
        applies and pays, else "scalar" when R = 1 without an estimator.
        Same numbers on all (to rounding).
    estimator : object, optional
        Observer-based feedback: the kernel's estimator protocol (batched), or
        a one-run estimator with ``update(k, t, y)`` / ``predict(k, u)`` (the
        filterpy :class:`~lti_microbots.estimation.ekf.TwoRobotEKF`), R = 1.
        ``y_k = H x_k + noise_k``.
    measurement : array_like (p, 2N), optional
        H; default the identity (full state). Without an estimator it must
        be the identity (the controller uses the measured state).
    controller : object, optional
        The kernel's controller protocol; default the plan kind's
        (:func:`~lti_microbots.engine.loop_plan.loop_objects`).

    Returns
    -------
    dict
        ``x, x_meas, u_cmd, u, saturated`` arrays (R, T, ...), ``alive_until``
        (number of samples each run reached), ``contact_time``, ``contact_gap``,
        ``status`` (and ``y`` with an estimator; ``controller_reports``, one
        dict of summary fields per run, when the controller has ``report``).
    """
    if engine not in ("auto", "vector", "scalar", "compiled"):
        raise InputError("engine", engine, "must be 'auto', 'vector', 'scalar' or 'compiled'")
    x = np.array(np.atleast_2d(x0), float)
    stepper = ETDStepper(params, plan.sample_time / substeps)
    if estimator is None and controller is None:
        controller, estimator = loop_objects(plan, substeps=substeps)
        if estimator is not None and measurement is None:
            measurement = plan.measurement[0]
    elif controller is None:  # the caller's estimator: the kind's own controller
        controller = plan_controller(plan, substeps=substeps)
    if estimator is None and plan.sensing is not None:  # full-state feedback, predicted
        from ..estimation.sensing import state_predictor

        estimator = state_predictor(plan, plan.sensing, substeps=substeps)
    if estimator is not None and not hasattr(estimator, "start"):
        estimator = SingleRunEstimator(estimator, plan.t)
    lanes = {"auto": "auto", "vector": "array", "scalar": "float", "compiled": "compiled"}[engine]
    if lanes == "float" and (x.shape[0] != 1 or stepper.plants != 1):
        raise InputError("engine", engine, "'scalar' runs a single plant (R = 1)")
    out = run_loop(plan.t, stepper, controller, x, noise, estimator=estimator,
                   measurement=measurement, u_max=plan.u_max, vf=vf, substeps=substeps,
                   contact_distance=contact_distance, lanes=lanes, sensing=plan.sensing)
    out = out.as_dict()
    report = getattr(controller, "report", None)
    if report is not None:  # what the controller says of each run (nmpc: solve times)
        out["controller_reports"] = [report(i) for i in range(x.shape[0])]
    return out


def measurement_noise(std, n_samples: int, seed: int, *, width: int = 4) -> np.ndarray:
    """Gaussian noise with per-output ``std``, from ``default_rng(seed)`` (the one noise draw).

    Parameters
    ----------
    std : float or array_like (p,)
        Std per output [m or m/s]; one number means every one of ``width`` outputs.
    n_samples : int
        Number of samples.
    seed : int
        Seed of :func:`numpy.random.default_rng`.
    width : int, optional
        Outputs when ``std`` is one number (default 4: the two-robot state).

    Returns
    -------
    numpy.ndarray (n_samples, p)
        The noise.
    """
    std = np.asarray(std, float)
    p = width if std.ndim == 0 else std.size
    rng = np.random.default_rng(seed)
    return rng.standard_normal((n_samples, p)) * std


def _run_message(out: dict, m: int, i: int = 0) -> tuple:
    """``(message, contact_time, contact_gap)`` of run ``i`` of a batch that reached m samples."""
    tc, gc = float(out["contact_time"][i]), float(out["contact_gap"][i])
    if np.isfinite(tc):
        return (f"robots touch at t = {tc:.6g} s (a neighbour gap = {gc * 1e3:.4g} mm "
                f"<= contact distance); {m} samples kept", tc, gc)
    return f"{out['status'][i]}; {m} samples kept", None, None


def run_noise(scenario: Scenario, plan: LoopPlan, *, noise_std=None, seed: int | None = None,
              measurement=None, measurement_std=None, plan_measurement: bool = True) -> tuple:
    """The measurement noise :func:`simulate` draws, and the measurement matrix it uses.

    Parameters
    ----------
    scenario : Scenario
        Its ``[simulation]`` noise std and seed are the defaults.
    plan : LoopPlan
        The loop (its grid; its kind's filter's measurement model, if any).
    noise_std : float or array_like, optional
        As in :func:`simulate`.
    seed : int, optional
        As in :func:`simulate`.
    measurement : array_like (p, 2N), optional
        As in :func:`simulate`.
    measurement_std : float or array_like (p,), optional
        As in :func:`simulate`.
    plan_measurement : bool, optional
        Without ``measurement``, measure what the plan's own filter measures
        (default True; False for a caller's estimator, which sees the state).

    Returns
    -------
    noise : numpy.ndarray (T, p)
        The noise added to each measurement [m or m/s].
    measurement : numpy.ndarray (p, 2N) or None
        The matrix ``H`` of ``y = H x + noise`` (None: the full state).
    """
    sim = scenario.simulation
    seed = sim.seed if seed is None else seed
    width = 2 * plan.n_robots
    if measurement is None and plan_measurement and plan.measurement is not None:
        measurement, std_plan = plan.measurement  # the kind's filter's measurement model
        if measurement_std is None:
            measurement_std = (std_plan if noise_std is None
                               else np.broadcast_to(noise_std, (measurement.shape[0],)))
    if measurement is None:
        std = sim.noise_std if noise_std is None else np.broadcast_to(noise_std, (width,))
    else:
        p = np.atleast_2d(np.asarray(measurement, float)).shape[0]
        std = (np.asarray(sim.noise_std)[:p] if measurement_std is None
               else np.broadcast_to(measurement_std, (p,)))
    return measurement_noise(std, plan.t.size, seed, width=width), measurement


def plant_contact(plant):
    """The contact distance(s) of a true plant, as :func:`simulate_batch` takes them [m].

    Parameters
    ----------
    plant : Coefficients or RowCoefficients
        The true plant.

    Returns
    -------
    float or numpy.ndarray (1, N-1)
        ``contact_distance`` of two robots, or the row's ``contact_distances``.
    """
    return (plant.contact_distance if hasattr(plant, "contact_distance")
            else np.asarray(plant.contact_distances)[None])


def run_result(plan: LoopPlan, out: dict, i: int, window) -> SimulationResult:
    """Run ``i`` of a :func:`simulate_batch` output, as :func:`simulate` returns it.

    Parameters
    ----------
    plan : LoopPlan
        The loop that ran (its grid, reference and u_r).
    out : dict
        :func:`simulate_batch`'s output.
    i : int
        The run.
    window : tuple of 2 floats
        The stats window [s].

    Returns
    -------
    SimulationResult
        The run up to its last sample (all of them unless it stopped); its
        ``extra`` holds the controller's report of the run, if any.
    """
    m = int(out["alive_until"][i])
    completed = m == plan.t.size
    message, tc, gc = (RAN_TO_THE_END, None, None) if completed else _run_message(out, m, i)
    reports = out.get("controller_reports")
    return SimulationResult(plan.t[:m], out["x"][i, :m], plan.x_ref[:m], out["x_meas"][i, :m],
                            out["u_cmd"][i, :m], out["u"][i, :m], out["saturated"][i, :m],
                            completed, message, tuple(window), tc, gc, plan.u_ref[:m],
                            out["y"][i, :m] if "y" in out else None,
                            extra=reports[i] if reports is not None else {})


def simulate(scenario, *, plan: LoopPlan | None = None, substeps: int = 4,
             noise_std=None, seed: int | None = None, raise_on_contact: bool = False,
             estimator=None, measurement=None, measurement_std=None,
             vf: float | None = None) -> SimulationResult:
    """The sampled-data closed loop of ``scenario`` (docs/contract.md section 2).

    The controller (reference, u_r, gains) is designed on
    ``scenario.coefficients``; the plant integrated is
    ``scenario.plant_coefficients`` (the ``[truth]`` table when present; the
    row of an N-robot scenario).

    Parameters
    ----------
    scenario : Scenario
        The scenario to simulate.
    plan : LoopPlan, optional
        Precomputed reference and gains (reuse across runs).
    substeps : int
        ETDRK4 steps per controller period.
    noise_std : float or 2N floats, optional
        Override the scenario's measurement noise std.
    seed : int, optional
        Override the scenario's seed.
    raise_on_contact : bool
        Raise :class:`ContactError` (with the partial result) instead of
        returning ``completed = False``.
    estimator : object, optional
        Observer-based feedback, see :func:`simulate_batch`; ``x_meas`` of
        the result then holds the estimates and ``y`` the measurements.
    measurement : array_like (p, 2N), optional
        Measurement matrix H for the estimator (default identity).
    measurement_std : float or p floats, optional
        Measurement noise std of y [m or m/s] (default: ``noise_std`` of the
        scenario's first p states).
    vf : float, optional
        Blood velocity [m/s] acting on the true plant (the controller's model
        assumes 0); default ``[simulation] vf`` (0).

    Returns
    -------
    SimulationResult
        The run (up to the stop when the robots touched).

    Raises
    ------
    ContactError
        With ``raise_on_contact``, when the run stopped (``partial`` holds it).
    """
    sim = scenario.simulation
    vf = sim.vf if vf is None else float(vf)
    plan = prepare_loop(scenario) if plan is None else plan
    noise, measurement = run_noise(scenario, plan, noise_std=noise_std, seed=seed,
                                   measurement=measurement, measurement_std=measurement_std,
                                   plan_measurement=estimator is None)
    plant = scenario.plant_coefficients  # the true plant ([truth]) or the model
    out = simulate_batch(plan, plant, np.asarray(sim.x0)[None], noise[None],
                         contact_distance=plant_contact(plant), substeps=substeps,
                         estimator=estimator, measurement=measurement, vf=vf)
    window = sim.stats_window if sim.stats_window is not None else (0.0, sim.duration)
    res = run_result(plan, out, 0, window)
    completed, message, tc, gc = res.completed, res.message, res.contact_time, res.contact_gap
    if raise_on_contact and not completed:
        raise ContactError(message, time=tc, gap=gc, partial=res)
    warn_verdict(res)  # a ConvergenceWarning unless it converged (engine.verdicts)
    return res


def track_maneuver(plan, x0, *, sample_time: float = 1e-3, position_scale: float = 1e-3,
                   velocity_scale: float = 1e-2, input_scale: float | None = None,
                   noise_std=0.0, seed: int = 0, vf: float = 0.0) -> SimulationResult:
    """Track an N-robot maneuver from the true initial state ``x0`` with the sampled TV-LQR.

    The ``tvlqr`` plan along the maneuver (:func:`lti_microbots.controllers.tvlqr.tvlqr_plan`:
    exact ZOH discretization of the row's linearization, finite-horizon LQR
    with ``Q = diag(1/position_scale^2 (N), 1/velocity_scale^2 (N))``,
    ``R = 1/input_scale^2``, terminal weight ``Q``), run by the kernel on the
    nonlinear row (ETDRK4 substeps, every neighbour gap checked, a contact
    located exactly).

    Parameters
    ----------
    plan : ManeuverPlan
        The planned maneuver to track.
    x0 : array_like (2N,)
        True initial state [m, m/s].
    sample_time : float
        Ts [s]; every interval of the plan must be a whole number of periods.
    position_scale, velocity_scale, input_scale : float
        Weight scales [m], [m/s], [T/m] (``input_scale`` default ``u_max``,
        else 0.2 T/m).
    noise_std : float or array_like (2N,)
        Measurement noise std [m, m/s] (0: noise free).
    seed : int
        Noise seed.
    vf : float
        Blood velocity [m/s] on the true plant (unknown to the controller).

    Returns
    -------
    SimulationResult
        The run (window of the statistics: the whole horizon).

    Raises
    ------
    InputError
        A bad initial state or a period that does not divide the plan's pieces.
    """
    from ..controllers.tvlqr import tvlqr_plan

    c = plan.coefficients
    n = c.n_robots
    x0 = np.asarray(x0, float).reshape(-1)
    if x0.size != 2 * n:
        raise InputError("x0", x0.tolist(), f"must have {2 * n} values")
    ts = float(sample_time)
    h = float(np.diff(plan.t_nodes)[0])
    per = h / ts
    if not (ts > 0 and abs(per - round(per)) <= 1e-9 * per and round(per) >= 1):
        raise InputError("simulation.sample_time", ts,
                         f"must divide the maneuver's interval T / M = {h:.6g} s", "s")
    t = sample_grid(plan.duration, ts)  # refuses more than the work limit of samples
    lp = tvlqr_plan(plan, t, sample_time=ts, u_max=plan.u_max, position_scale=position_scale,
                    velocity_scale=velocity_scale,
                    input_scale=input_scale if input_scale is not None else (plan.u_max or 0.2))
    noise = measurement_noise(np.broadcast_to(np.asarray(noise_std, float), (2 * n,)),
                              t.size, seed)
    out = simulate_batch(lp, c, x0[None], noise[None], vf=vf,
                         contact_distance=np.asarray(c.contact_distances)[None])
    return run_result(lp, out, 0, (0.0, float(t[-1])))


def closed_loop_system(scenario: Scenario, reference: Reference | None = None, *,
                       name: str = "closed_loop"):
    """The continuous-time closed loop plant + controller + saturation, by ``interconnect``.

    Blocks are connected by signal name: plant outputs ``p1 p2 v1 v2`` feed
    the controller (:func:`lti_microbots.controllers.backstepping.controller_system`), its
    ``u_cmd`` goes through the saturation
    (:func:`lti_microbots.controllers.backstepping.saturation_system`) to the plant's ``u``
    (:func:`lti_microbots.model.plant.plant_system`). All blocks are continuous
    (``dt = 0``); the sampled family is :mod:`lti_microbots.blocks.sampled`. ``params``
    ``a1 .. e2`` given to ``input_output_response`` set the plant's
    coefficients; the controller keeps the reference it was designed on.

    Parameters
    ----------
    scenario : Scenario
        Gives the coefficients, the gains and the limit.
    reference : Reference, optional
        The reference (default: planned from the scenario's start).
    name : str, optional
        Name of the interconnection.

    Returns
    -------
    control.InterconnectedSystem
        External input ``vf`` [m/s]; outputs ``p1 p2 v1 v2`` [m, m, m/s, m/s],
        ``u`` and ``u_cmd`` [T/m]; states those of the plant. Its static signals
        are computed in one pass (:func:`lti_microbots.engine.continuous.ordered_interconnect`)
        and the controller interpolates its precomputed gains
        (:class:`lti_microbots.controllers.backstepping.GainTable`).
    """
    from ..controllers.backstepping import controller_system, saturation_system
    from ..model.plant import plant_system
    from .continuous import ordered_interconnect

    sim, ctl = scenario.simulation, scenario.controller
    if reference is None:
        reference = plan_reference(scenario.coefficients, scenario.gap,
                                   x1_0=scenario.reference.x1, v1_0=scenario.reference.v1,
                                   duration=sim.duration, u_max=ctl.u_max)
    plant = plant_system(scenario.coefficients)
    ctrl = controller_system(reference, ctl.gains)
    sat = saturation_system(ctl.u_max)
    return ordered_interconnect(  # one pass: plant (output = state), controller, saturation
        [plant, ctrl, sat], no_feedthrough=(plant.name,), inputs=["vf"],
        outputs=["p1", "p2", "v1", "v2", "u", "u_cmd"], name=name)
