"""The sampled-data closed loop (docs/contract.md section 2), for one run or a batch.

At ``t_k = k Ts`` the controller samples the state, adds Gaussian noise,
computes ``u_k = u_r(t_k) + K(t_k) (x_meas - x_r(t_k))`` with
``K = delta^T T_z`` (eq. 23), limits it by the time scaling of Section VI
(for a scalar input the clip ``u_a = u_k / max(1, |u_k| / u_max)``) and holds
``u_a`` on ``[t_k, t_{k+1})``. Between samples the nonlinear plant (6) is
integrated by an exponential Runge-Kutta method (ETDRK4, Cox and Matthews
2002): the linear part (velocity, drag) is propagated exactly by matrix
exponentials computed once, the dipole term and the held input by the
fourth-order scheme. Its local error is far below 1e-9 relative at the
default ``substeps`` (tests compare it with ``solve_ivp`` at rtol 1e-12).

Everything that depends only on time (reference, u_r, gain row K) is
precomputed on the sample grid (:class:`LoopPlan`); a run then costs a few
small array operations per sample, and a batch of runs (perturbed plants,
initial states, noise) shares the same precomputation.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..base.errors import ContactError, InputError
from ..controllers.backstepping import gain_schedule
from ..controllers.schedule import (
    COMMON_MODE,
    SingleRunEstimator,
    filter_warnings,
    kalman_gains,
    reference_model,
    sampled_feedforward,
    tvlqr_gains,
)
from ..model.stepping import ETDStepper
from ..planning.trajectory import Reference, plan_reference
from ..scenario.load import CONTROLLER_KINDS, Scenario
from .kernel import run_loop
from .loop_plan import LoopPlan, loop_controller, loop_estimator
from .loop_stability import (  # noqa: F401  (re-exported)
    LoopExponents,
    closed_loop_matrices,
    sampled_loop_exponents,
)

# LoopPlan, loop_controller, loop_estimator (lti_microbots.engine.loop_plan), ETDStepper
# (lti_microbots.model.stepping) and closed_loop_matrices, LoopExponents, sampled_loop_exponents
# (lti_microbots.engine.loop_stability) stay importable from here.
__all__ = [
    "prepare_loop",
    "scenario_reference",
    "SimulationResult",
    "simulate_batch",
    "simulate",
    "tracking_statistics",
    "CONVERGED_BOUND",
    "CONVERGED_RULE",
    "converged",
    "convergence_time",
    "final_position_error",
    "closed_loop_system",
    "measurement_noise",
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
    numpy.ndarray (N+1,)
        The sample times [s].

    Raises
    ------
    InputError
        More samples than the work limit (:func:`lti_microbots.base.limits.check_samples`).
    """
    from ..base.limits import check_samples  # work limit: size the grid before allocating it

    n = check_samples(duration=duration, sample_time=sample_time)
    return np.arange(n + 1) * sample_time


def scenario_reference(scenario: Scenario, duration: float | None = None) -> Reference:
    """The reference of ``scenario`` over ``duration`` (default the simulation's).

    ``[reference] start = "reference"`` (default): Lemma 1 from the scenario's
    x_r1(0), xdot_r1(0). ``start = "measured"``: the reference that starts at
    the initial state ``simulation.x0`` and whose gap joins f(t) at
    ``join_time`` after a coast under u = 0
    (:func:`lti_microbots.planning.joining.measured_reference`).

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    duration : float, optional
        Horizon [s] (default ``simulation.duration``).

    Returns
    -------
    Reference
        The planned reference.
    """
    sim, ctl, ref = scenario.simulation, scenario.controller, scenario.reference
    duration = sim.duration if duration is None else duration
    if ref.start == "measured":
        from ..planning.joining import measured_reference

        return measured_reference(scenario.coefficients, scenario.gap, sim.x0, duration=duration,
                                  join_time=ref.join_time, coast_time=ref.coast_time,
                                  u_max=ctl.u_max, sample_time=sim.sample_time)
    return plan_reference(scenario.coefficients, scenario.gap, x1_0=ref.x1, v1_0=ref.v1,
                          duration=duration,
                          u_max=ctl.u_max)


def prepare_loop(scenario: Scenario, *, reference: Reference | None = None,
                 sample_time: float | None = None, kind: str | None = None,
                 measure: str | None = None, measure_std=None) -> LoopPlan:
    """Plan the reference and precompute u_r and the controller's gains on the sample grid.

    Parameters
    ----------
    scenario : Scenario
        The scenario (design, gap, controller, simulation tables).
    reference : Reference, optional
        Reuse a planned reference (default :func:`scenario_reference`).
    sample_time : float, optional
        Controller period Ts [s] (default the scenario's).
    kind : str, optional
        ``"backstepping"``, ``"tvlqr"`` or ``"lqg"`` (default ``[controller] kind``).
    measure, measure_std : optional
        For ``lqg``: the measurement model its Kalman filter sees (``full``,
        ``positions``, ``single``, ``centroid``; default ``[observer] model``
        or ``full``) and its noise std (default: the scenario's noise std of
        those states), as for the EKF
        (:func:`lti_microbots.estimation.filter_design.design_filter`).

    Returns
    -------
    LoopPlan
        The plan on the sample grid.

    Raises
    ------
    InputError
        An unknown controller, a bad sample time, or options that do not fit
        the controller.
    """
    sim, ctl = scenario.simulation, scenario.controller
    kind = ctl.kind if kind is None else kind
    if kind not in CONTROLLER_KINDS:
        raise InputError("--controller", kind, f"must be one of {', '.join(CONTROLLER_KINDS)}")
    ts = sim.sample_time if sample_time is None else float(sample_time)
    if not (np.isfinite(ts) and 0 < ts <= sim.duration):
        raise InputError("simulation.sample_time", ts,
                         f"must be in (0, duration = {sim.duration:.6g}] s", "s")
    if kind == "backstepping" and scenario.reference.start == "measured":
        raise InputError("reference.start", "measured",
                         "is offered for tvlqr and lqg: the reference coasts, then joins f(t), "
                         "and backstepping needs the gap as one formula on the whole horizon")
    if kind == "backstepping" and ctl.gains is None:
        raise InputError("controller.gains", "<missing>", "is required by the backstepping "
                         "controller")
    if kind not in ("lqg", "adaptive") and (measure is not None or measure_std is not None):
        raise InputError("--measure", measure if measure is not None else measure_std,
                         "is what the lqg controller's filter sees: use --controller lqg "
                         "(or --observer ekf)")
    if reference is None:
        reference = scenario_reference(scenario)
    t = sample_grid(sim.duration, ts)
    from ..estimation.sensing import resolve_schedule

    if kind == "backstepping":
        sched = gain_schedule(reference, ctl.gains, t)
        return LoopPlan(reference, t, sched.x_ref, sched.u_ref, sched.K, ts, ctl.u_max,
                        tuple(ctl.gains),
                        sensing=resolve_schedule(scenario, sample_time=ts, measure="full"))
    sampled = reference_model(reference, t, accel=kind == "lqg")
    K, K_int = tvlqr_gains(sampled, position_scale=ctl.position_scale,
                           velocity_scale=ctl.velocity_scale,
                           input_scale=ctl.input_weight_scale,
                           integral_scale=ctl.integral_weight_scale)
    x_ref, u_ref = reference.state(t), reference.input(t)
    u_ff = sampled_feedforward(reference.coefficients, x_ref, u_ref, sampled.Gamma, sample_time=ts,
                               scales=(ctl.position_scale,) * 2 + (ctl.velocity_scale,) * 2)
    plan = LoopPlan(reference, t, x_ref, u_ref, K, ts, ctl.u_max,
                    tuple(ctl.gains or ()), kind, K_int,
                    None if K_int is None else COMMON_MODE.copy(), u_ff=u_ff,
                    sensing=resolve_schedule(scenario, sample_time=ts, measure="full"))
    if kind == "adaptive":
        from ..controllers.adaptive import adaptive_estimator_data

        if (plan.sensing is not None
                or resolve_schedule(scenario, sample_time=ts, measure="positions") is not None):
            raise InputError("sensing", "period/delay", "the adaptive filter measures at every "
                             "control step without delay (use lqg for a slower or delayed "
                             "measurement)")

        plan = replace(plan, estimator=adaptive_estimator_data(
            scenario, plan, measure=measure, measure_std=measure_std))
    if kind == "lqg":
        from ..estimation.filter_design import design_filter

        design = design_filter(scenario, plan, measure=measure, measure_std=measure_std)
        m = design.measurement
        x_prior, _ = design.prior(plan.x_ref[0])
        schedule = resolve_schedule(scenario, sample_time=ts, measure=m.name)
        t_filter = t
        if schedule is None:
            ks = kalman_gains(sampled, m.H, m.R, accel_std=design.accel_std,
                              initial_std=design.initial_std)
            L = ks.L
        else:  # gains on the measurement grid (sensing.py)
            from ..estimation.sensing import centroid_jacobian, measurement_grid_gains

            Hm = m.H
            if schedule.artifact is not None:
                d1, d2 = schedule.artifact
                Hm = centroid_jacobian(plan.x_ref[:: schedule.stride], d1=d1, d2=d2)
                Hm = Hm[: (t.size - 1) // schedule.stride + 1]
            L, ks, t_filter = measurement_grid_gains(
                sampled, Hm, m.R, accel_std=design.accel_std, initial_std=design.initial_std,
                stride=schedule.stride)
        plan = replace(plan, sensing=schedule, estimator={
            "Phi": sampled.Phi, "Gamma": sampled.Gamma[:, :, 0], "L": L, "H": m.H,
            "R": m.R, "std": tuple(m.std), "measure": m.name, "x_prior": x_prior[:4],
            "P_post": ks.P_post, "coefficients": {"a": np.array(reference.coefficients.a),
                                                  "alpha": np.array(reference.coefficients.alpha),
                                                  "e": np.array(reference.coefficients.e)},
            "describe": design.describe().replace("EKF", "Kalman filter (lqg)"),
            "warnings": tuple(filter_warnings(ks, t_filter, initial_std=design.initial_std))})
    return plan


@dataclass(frozen=True)
class SimulationResult:
    """One sampled-data closed-loop run.

    Attributes
    ----------
    t : ndarray (M,)
        Sample times reached [s] (all of them when ``completed``).
    x : ndarray (M, 4)
        True state at the samples [m, m, m/s, m/s].
    x_ref : ndarray (M, 4)
        Reference state at the samples.
    x_meas : ndarray (M, 4)
        Measured (noisy) state the controller used.
    u_cmd : ndarray (M,)
        Controller output before the limit [T/m].
    u : ndarray (M,)
        Applied input u_a [T/m], held on [t_k, t_k + Ts).
    saturated : ndarray of bool (M,)
        Whether the limit was active at each sample.
    completed : bool
        False when the run stopped early (robots touching).
    message : str
        Why it stopped, with time and gap, or "completed".
    contact_time, contact_gap : float or None
        When and at which gap p1 - p2 [m] the robots touched.
    u_ref : ndarray (M,) or None
        Reference input u_r at the samples [T/m].
    y : ndarray (M, p) or None
        Measurements, with observer-based feedback (``x_meas`` then holds
        the estimates the controller used).
    extra : dict
        JSON-safe extras merged into :meth:`summary`.
    stats_window : tuple
        Window [s] of :attr:`tracking_std`.
    """

    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    x_meas: np.ndarray
    u_cmd: np.ndarray
    u: np.ndarray
    saturated: np.ndarray
    completed: bool
    message: str
    stats_window: tuple
    contact_time: float | None = None
    contact_gap: float | None = None
    u_ref: np.ndarray | None = None
    y: np.ndarray | None = None
    extra: dict = field(default_factory=dict, compare=False)

    @property
    def error(self) -> np.ndarray:
        """x - x_r at the samples."""
        return self.x - self.x_ref

    @property
    def tracking_std(self) -> np.ndarray:
        """Population std (ddof = 0) of x - x_r over the stats window samples (NaN if none)."""
        return tracking_statistics(self.t, self.error, self.stats_window)

    @property
    def saturation_fraction(self) -> float:
        """Share of samples at which the actuator limit was active."""
        return float(np.mean(self.saturated)) if self.saturated.size else 0.0

    def to_time_response(self, *, reference: bool = True, title: str | None = None):
        """This run as a :class:`control.TimeResponseData` (signals ``p1 p2 v1 v2``,
        reference ``p1_ref ...``, input ``u``); see
        :func:`lti_microbots.engine.responses.result_response`.

        Parameters
        ----------
        reference : bool, optional
            Also output the reference state. Default True.
        title : str, optional
            Title of the response.

        Returns
        -------
        control.TimeResponseData
        """
        from .responses import result_response

        return result_response(self, reference=reference, title=title)

    def summary(self) -> dict:
        """The ``simulate --json`` object (docs/contract.md section 3, plus extras)."""
        std = self.tracking_std
        out = {
            "t_end": float(self.t[-1]) if self.t.size else 0.0,
            "completed": bool(self.completed),
            "final_error": [float(v) for v in self.error[-1]] if self.t.size else [],
            "tracking_std": [None if not np.isfinite(v) else float(v) for v in std],
            "saturation_fraction": self.saturation_fraction,
            "max_abs_u": float(np.max(np.abs(self.u))) if self.u.size else 0.0,
            "samples": int(self.t.size),
            "stats_window": list(self.stats_window),
            "message": self.message,
        }
        if self.contact_time is not None:
            out["contact_time"] = self.contact_time
            out["contact_gap"] = self.contact_gap
        out.update(self.extra)
        return out


#: The success rule of ``converged`` (the Monte Carlo rule): the final position errors bound.
CONVERGED_BOUND = 1e-3
CONVERGED_RULE = "completed and max_i |p_i - p_ri| <= 1 mm at the last sample"


def final_position_error(result: SimulationResult) -> float:
    """max_i |p_i - p_ri| at the last sample [m] (NaN without samples).

    Parameters
    ----------
    result : SimulationResult
        The run.

    Returns
    -------
    float
        The final position error [m].
    """
    if not result.t.size:
        return float("nan")
    return float(np.max(np.abs(result.error[-1, :2])))


def converged(result: SimulationResult, bound: float = CONVERGED_BOUND) -> bool:
    """The run completed and its final position errors are within ``bound``.

    Parameters
    ----------
    result : SimulationResult
        The run.
    bound : float, optional
        Position error bound [m] (default :data:`CONVERGED_BOUND`).

    Returns
    -------
    bool
        The verdict of :data:`CONVERGED_RULE`.
    """
    return bool(result.completed and final_position_error(result) <= bound)


def convergence_time(result: SimulationResult, bound: float = 1e-5):
    """First sample time after which max_i |p_i - p_ri| < ``bound`` [m] holds to the end [s].

    Parameters
    ----------
    result : SimulationResult
        The run.
    bound : float, optional
        Position error bound [m].

    Returns
    -------
    float or None
        The time [s]; None when it never settles, and for a run that stopped
        early (NaN errors count as not settled).
    """
    if not getattr(result, "completed", True) or not np.size(result.t):
        return None
    err = np.max(np.abs(result.error[:, :2]), axis=1)
    bad = np.flatnonzero(~(err < bound))
    if bad.size == 0:
        return float(result.t[0])
    if bad[-1] == result.t.size - 1:
        return None
    return float(result.t[bad[-1] + 1])


def tracking_statistics(t, error, window) -> np.ndarray:
    """Population std of ``error`` over samples with window[0] <= t <= window[1] (per column).

    Parameters
    ----------
    t : array_like (M,)
        Sample times [s].
    error : array_like (M, k)
        Errors at the samples (any units).
    window : tuple of 2 floats
        Statistics window [s].

    Returns
    -------
    numpy.ndarray (k,)
        The std (ddof = 0) per column, in the units of ``error``; NaN when no
        sample falls in the window.
    """
    t = np.asarray(t)
    lo, hi = window
    sel = (t >= lo - 1e-12) & (t <= hi + 1e-12)
    if not sel.any():
        return np.full(np.shape(error)[-1], np.nan)
    return np.std(np.asarray(error)[sel], axis=0, ddof=0)


def simulate_batch(plan: LoopPlan, params, x0, noise, *, contact_distance=0.0,
                   substeps: int = 4, vf=0.0, engine: str = "auto", estimator=None,
                   measurement=None, controller=None) -> dict:
    """Run R closed loops at once on ``plan``'s grid (through :func:`kernel.run_loop`).

    Parameters
    ----------
    plan : LoopPlan
        Shared reference and gains (the controller's nominal model).
    params : Coefficients or mapping
        The true plants: one, or a batch with arrays of shape (R, 2).
    x0 : array_like (R, 4)
        Initial states [m, m, m/s, m/s].
    noise : array_like (R, N+1, p)
        Measurement noise added at each sample (already scaled) [m, m, m/s, m/s].
    contact_distance : float or array (R,)
        Gap at or below which a run stops [m].
    substeps : int
        ETDRK4 steps per sample period.
    vf : float
        Blood velocity [m/s] seen by the true plants (the controller assumes 0).
    engine : "auto", "vector" or "scalar"
        "vector" steps all runs together on arrays; "scalar" runs one plant
        in plain floats (far less overhead for a single run); "auto" takes
        "scalar" when R = 1 without an estimator. Same code, same numbers (to
        rounding).
    estimator : object, optional
        Observer-based feedback: the kernel's estimator protocol (batched), or
        a one-run estimator with ``update(k, t, y)`` / ``predict(k, u)`` (the
        filterpy :class:`~lti_microbots.estimation.ekf.TwoRobotEKF`), R = 1.
        ``y_k = H x_k + noise_k``.
    measurement : array_like (p, 4), optional
        H; default the identity (full state). Without an estimator it must
        be the identity (the controller uses the measured state).
    controller : object, optional
        The kernel's controller protocol; default :func:`loop_controller` of
        ``plan``.

    Returns
    -------
    dict
        ``x, x_meas, u_cmd, u, saturated`` arrays (R, N+1, ...), ``alive_until``
        (number of samples each run reached), ``contact_time``, ``contact_gap``,
        ``status`` (and ``y`` with an estimator).
    """
    if engine not in ("auto", "vector", "scalar"):
        raise InputError("engine", engine, "must be 'auto', 'vector' or 'scalar'")
    x = np.array(np.atleast_2d(x0), float)
    stepper = ETDStepper(params, plan.sample_time / substeps)
    if estimator is None and plan.estimator is not None:
        estimator = loop_estimator(plan, substeps=substeps)
        measurement = plan.estimator["H"]
        if controller is None and plan.kind == "adaptive":
            from ..controllers.adaptive import AdaptiveController

            controller = AdaptiveController(plan, estimator)  # reads the filter's theta
    if estimator is None and plan.sensing is not None:  # full-state feedback, predicted
        from ..estimation.sensing import state_predictor

        estimator = state_predictor(plan, plan.sensing, substeps=substeps)
    if estimator is not None and not hasattr(estimator, "start"):
        estimator = SingleRunEstimator(estimator, plan.t)
    lanes = {"auto": "auto", "vector": "array", "scalar": "float"}[engine]
    if lanes == "float" and (x.shape[0] != 1 or stepper.plants != 1):
        raise InputError("engine", engine, "'scalar' runs a single plant (R = 1)")
    out = run_loop(plan.t, stepper, loop_controller(plan) if controller is None else controller,
                   x, noise, estimator=estimator, measurement=measurement, u_max=plan.u_max,
                   vf=vf, substeps=substeps, contact_distance=contact_distance, lanes=lanes,
                   sensing=plan.sensing)
    return out.as_dict()


def measurement_noise(std, n_samples: int, seed: int) -> np.ndarray:
    """Gaussian noise with per-output ``std``, from ``default_rng(seed)``.

    Parameters
    ----------
    std : float or array_like (p,)
        Std per output [m or m/s]; one number means the four states.
    n_samples : int
        Number of samples.
    seed : int
        Seed of :func:`numpy.random.default_rng`.

    Returns
    -------
    numpy.ndarray (n_samples, p)
        The noise.
    """
    std = np.asarray(std, float)
    p = 4 if std.ndim == 0 else std.size
    rng = np.random.default_rng(seed)
    return rng.standard_normal((n_samples, p)) * std


def simulate(scenario: Scenario, *, plan: LoopPlan | None = None, substeps: int = 4,
             noise_std=None, seed: int | None = None, raise_on_contact: bool = False,
             estimator=None, measurement=None, measurement_std=None,
             vf: float | None = None) -> SimulationResult:
    """The sampled-data closed loop of ``scenario`` (docs/contract.md section 2).

    The controller (reference, u_r, gains) is designed on
    ``scenario.coefficients``; the plant integrated is
    ``scenario.plant_coefficients`` (the ``[truth]`` table when present).

    Parameters
    ----------
    scenario : Scenario
        The scenario to simulate.
    plan : LoopPlan, optional
        Precomputed reference and gains (reuse across runs).
    substeps : int
        ETDRK4 steps per controller period.
    noise_std : float or 4 floats, optional
        Override the scenario's measurement noise std.
    seed : int, optional
        Override the scenario's seed.
    raise_on_contact : bool
        Raise :class:`ContactError` (with the partial result) instead of
        returning ``completed = False``.
    estimator : object, optional
        Observer-based feedback, see :func:`simulate_batch`; ``x_meas`` of
        the result then holds the estimates and ``y`` the measurements.
    measurement : array_like (p, 4), optional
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
    seed = sim.seed if seed is None else seed
    if measurement is None and estimator is None and plan.estimator is not None:
        measurement = plan.estimator["H"]  # lqg: its filter's measurement model
        if measurement_std is None:
            measurement_std = (plan.estimator["std"] if noise_std is None
                               else np.broadcast_to(noise_std, (measurement.shape[0],)))
    if measurement is None:
        std = sim.noise_std if noise_std is None else np.broadcast_to(noise_std, (4,))
        noise = measurement_noise(std, plan.t.size, seed)
    else:
        H = np.atleast_2d(np.asarray(measurement, float))
        std = (np.asarray(sim.noise_std)[: H.shape[0]] if measurement_std is None
               else np.broadcast_to(measurement_std, (H.shape[0],)))
        noise = np.random.default_rng(seed).standard_normal((plan.t.size, H.shape[0])) * std
    plant = scenario.plant_coefficients  # the true plant ([truth]) or the model
    out = simulate_batch(plan, plant, np.asarray(sim.x0)[None], noise[None],
                         contact_distance=plant.contact_distance,
                         substeps=substeps, estimator=estimator, measurement=measurement,
                         vf=vf)
    m = int(out["alive_until"][0])
    window = sim.stats_window if sim.stats_window is not None else (0.0, sim.duration)
    completed = m == plan.t.size
    if completed:
        message = "completed"
        tc = gc = None
    else:
        tc, gc = float(out["contact_time"][0]), float(out["contact_gap"][0])
        if np.isfinite(tc):
            message = (f"robots touch at t = {tc:.6g} s (gap p1 - p2 = {gc * 1e3:.4g} mm "
                       f"<= contact distance); {m} samples kept")
        else:
            message = f"{out['status'][0]}; {m} samples kept"
            tc = gc = None
    res = SimulationResult(plan.t[:m], out["x"][0, :m], plan.x_ref[:m], out["x_meas"][0, :m],
                           out["u_cmd"][0, :m], out["u"][0, :m], out["saturated"][0, :m],
                           completed, message, tuple(window), tc, gc, plan.u_ref[:m],
                           out["y"][0, :m] if "y" in out else None)
    if raise_on_contact and not completed:
        raise ContactError(message, time=tc, gap=gc, partial=res)
    return res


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
