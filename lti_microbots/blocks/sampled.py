"""python-control blocks of the two-robot loop: one set whose signals fit together.

Signal names, the same in every block (SI units):

* true state ``p1 p2 v1 v2`` [m, m, m/s, m/s];
* measurements ``y[0] .. y[p-1]`` [m or m/s] and their noise ``w[0] .. w[p-1]``;
* estimates ``hat_p1 hat_p2 hat_v1 hat_v2``;
* ``u_cmd``, the controller's output before the limit, and ``u``, the applied
  input after it [T/m];
* ``vf``, the blood velocity [m/s].

Two families, which compose within themselves only (python-control refuses
to interconnect a continuous block with a ``dt = Ts`` block: "incompatible
timebases"); docs/blocks.rst shows each composition:

* continuous (``dt = 0``): :func:`lti_microbots.model.plant.plant_system`,
  :func:`lti_microbots.controllers.backstepping.controller_system`,
  :func:`lti_microbots.controllers.backstepping.saturation_system`, composed by
  :func:`lti_microbots.engine.simulation.closed_loop_system`;
* sampled (``dt = Ts``, this module): :func:`sampled_plant_system` (the
  plant (6) with the input held, ETDRK4 as the kernel), :func:`controller_block`
  (any plan's law, ``u_cmd``), :func:`sampled_saturation_system` (``u_cmd`` to
  ``u``), :func:`ekf_system` (the filterpy EKF) and :func:`kalman_block` (the
  lqg filter); composed by :func:`state_feedback_loop_system`,
  :func:`observer_loop_system` and :func:`lqg_loop_system`.

Each sampled block runs the kernel's own objects
(:class:`~lti_microbots.controllers.schedule.GainScheduleController`,
:class:`~lti_microbots.controllers.schedule.KalmanEstimator`,
:class:`~lti_microbots.estimation.ekf.TwoRobotEKF`,
:class:`~lti_microbots.model.stepping.ETDStepper`),
so an interconnection gives the kernel's numbers (tested to 1e-12).

Parameters (``params`` of ``control.input_output_response``): python-control
hands the same mapping to every block of an interconnection. The plant
coefficients :data:`PLANT_PARAMS` are honoured by the plant blocks (they set
the true plant; default the coefficients the block was built with); the
controllers and filters keep the model they were designed on, as the
kernel does (its plan is designed on the nominal model, its plant may be the
truth). Any other key is refused by every block with
:class:`~lti_microbots.base.errors.InputError` naming it.
"""

from __future__ import annotations

import numpy as np

from ..base.docstrings import Fragments
from ..base.errors import InputError
from ..controllers.plan import KalmanPlan
from ..engine.loop_plan import LoopPlan, loop_controller, loop_estimator
from ..estimation.ekf import TwoRobotEKF
from ..estimation.filter_design import FilterDesign
from ..estimation.measurement import MeasurementModel, measurement_model
from ..model.parameters import Coefficients
from ..model.plant import STATE_NAMES
from ..model.stepping import ETDStepper, saturate

__all__ = [
    "PLANT_PARAMS",
    "HAT",
    "check_params",
    "sampled_plant_system",
    "controller_block",
    "sampled_controller_system",
    "sampled_saturation_system",
    "ekf_system",
    "kalman_block",
    "kalman_x0",
    "state_feedback_loop_system",
    "observer_loop_system",
    "lqg_loop_system",
]

#: The python-control ``params`` keys of the plant (6): drag rates [1/s],
#: magnetic sensitivities [m/s^2 per T/m], dipole interactions [m^5/s^2].
PLANT_PARAMS = ("a1", "a2", "alpha1", "alpha2", "e1", "e2")
#: Names of the estimate signals.
HAT = [f"hat_{s}" for s in STATE_NAMES]

#: Docstring fragments of the loops built by ``control.interconnect``.
_DOCS = Fragments(
    loop_options="""
        substeps : int, optional
            ETDRK4 steps per period of the plant.
        name : str, optional
            Name of the interconnection.""",
    estimated_loop="""
        system : control.InterconnectedSystem
            Inputs the measurement noise ``w[i]`` and ``vf`` [m/s]; outputs the true
            state ``p1 p2 v1 v2``, the estimate ``hat_*``, ``u_cmd`` and ``u``.""",
)


def check_params(params, block: str) -> None:
    """Refuse the python-control ``params`` a block cannot honour.

    Parameters
    ----------
    params : mapping
        What python-control passes to the block's functions.
    block : str
        Block name, for the message.

    Raises
    ------
    InputError
        A key that is not one of :data:`PLANT_PARAMS`, named as
        ``params['key']``.
    """
    for key in params:
        if key not in PLANT_PARAMS:
            raise InputError(f"params[{key!r}]", params[key],
                             f"is not a parameter of block '{block}' (the blocks take the plant "
                             f"coefficients {', '.join(PLANT_PARAMS)})")


def _sample(plan: LoopPlan, t) -> int:
    return min(int(round(float(t) / plan.sample_time)), plan.t.size - 1)


def sampled_plant_system(coefficients: Coefficients, measurement: MeasurementModel,
                         sample_time: float, *, substeps: int = 4,
                         name: str = "sampled_plant"):
    """The plant (6) sampled at Ts with the input held (the engine's ETDRK4), ``dt = Ts``.

    Parameters
    ----------
    coefficients : Coefficients
        The true plant; they become the block's default ``params``
        (:data:`PLANT_PARAMS`), which ``input_output_response`` may override.
    measurement : MeasurementModel
        Its ``H`` gives the outputs ``y = H x + w`` (its std is not used: the
        noise is the input ``w``).
    sample_time : float
        Ts [s].
    substeps : int, optional
        ETDRK4 steps per period (the kernel's default 4).
    name : str, optional
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Inputs ``u`` [T/m], ``vf`` [m/s] (both held over the period) and the
        measurement noise ``w[0..p-1]``; outputs the measurements ``y[i]`` and
        the true state ``p1 p2 v1 v2``; states ``p1 p2 v1 v2``.

    Raises
    ------
    InputError
        At simulation time, a ``params`` key other than :data:`PLANT_PARAMS`.

    Examples
    --------
    >>> from lti_microbots import load_scenario
    >>> from lti_microbots.blocks.sampled import sampled_plant_system
    >>> from lti_microbots.estimation.measurement import measurement_model
    >>> s = load_scenario("sim1")
    >>> plant = sampled_plant_system(s.coefficients, measurement_model("positions", 1e-5), 1e-4)
    >>> plant.input_labels, plant.output_labels, plant.dt
    (['u', 'vf', 'w[0]', 'w[1]'], ['y[0]', 'y[1]', 'p1', 'p2', 'v1', 'v2'], 0.0001)
    """
    import control

    H, p = measurement.H, measurement.p
    h = sample_time / substeps
    steppers = {}

    def stepper(params):
        check_params(params, name)
        key = tuple(float(params[k]) for k in PLANT_PARAMS)
        if key not in steppers:
            steppers[key] = ETDStepper(dict(zip(PLANT_PARAMS, key, strict=True)), h)
        return steppers[key]

    def updfcn(t, x, u, params):
        st = stepper(params)
        xs = np.asarray(x, float)[None]
        ua = np.array([float(u[0])])
        for _ in range(substeps):
            xs = st.step(xs, ua, float(u[1]))
        return xs[0]

    def outfcn(t, x, u, params):
        check_params(params, name)
        x = np.asarray(x, float)
        return np.concatenate([H @ x + np.asarray(u[2:], float), x])

    return control.NonlinearIOSystem(
        updfcn, outfcn, inputs=["u", "vf"] + [f"w[{i}]" for i in range(p)],
        outputs=[f"y[{i}]" for i in range(p)] + list(STATE_NAMES), states=list(STATE_NAMES),
        params=coefficients.as_params(), dt=sample_time, name=name)


def controller_block(plan: LoopPlan, *, name: str = "controller", inputs=None):
    """The plan's control law as a ``dt = Ts`` python-control block (output ``u_cmd``).

    ``u_cmd = u_ff(t_k) + K(t_k) (x_hat - x_r(t_k))`` (+ ``K_i xi`` with
    integral action), with the gains the engine precomputes (k = round(t / Ts));
    the limit is :func:`sampled_saturation_system`. The integral ``xi`` is
    frozen while the limit is active, as in the kernel.

    Parameters
    ----------
    plan : LoopPlan
        Any plan (backstepping, tvlqr, lqg's law).
    name : str, optional
        Block name.
    inputs : list of str, optional
        Names of the four state inputs (default :data:`HAT`, the estimates;
        ``y[0] .. y[3]`` for full-state feedback of the measurements).

    Returns
    -------
    control.NonlinearIOSystem
        Output ``u_cmd`` [T/m]; state ``xi`` [m s] when the plan has integral
        action, else none.
    """
    import control

    law = loop_controller(plan)
    law.start(1)
    inputs = list(HAT if inputs is None else inputs)

    def command(t, x, u, params):
        check_params(params, name)
        k = _sample(plan, t)
        if law.integral:
            law.xi = float(x[0])
        return k, float(law.command(k, [float(z) for z in np.asarray(u, float)]))

    def outfcn(t, x, u, params):
        return np.array([command(t, x, u, params)[1]])

    if not law.integral:
        return control.NonlinearIOSystem(None, outfcn, inputs=inputs, outputs=["u_cmd"],
                                         dt=plan.sample_time, name=name)

    def updfcn(t, x, u, params):
        k, v = command(t, x, u, params)
        u_a, sat = saturate(v, plan.u_max)
        law.applied(k, u_a, sat)
        return np.array([law.xi])

    return control.NonlinearIOSystem(updfcn, outfcn, inputs=inputs, outputs=["u_cmd"],
                                     states=["xi"], dt=plan.sample_time, name=name)


def sampled_controller_system(plan: LoopPlan, *, name: str = "controller",
                              input_prefix: str = "hat_"):
    """:func:`controller_block` with inputs named ``input_prefix + p1`` ... (output ``u_cmd``).

    Parameters
    ----------
    plan : LoopPlan
        The plan.
    name : str, optional
        Block name.
    input_prefix : str, optional
        Prefix of the state input names (default ``hat_``).

    Returns
    -------
    control.NonlinearIOSystem
        The block of :func:`controller_block`.
    """
    return controller_block(plan, name=name, inputs=[input_prefix + s for s in STATE_NAMES])


def sampled_saturation_system(u_max: float | None, sample_time: float, *,
                              name: str = "saturation"):
    """The actuator limit of Section VI as a static ``dt = Ts`` block, ``u_cmd`` to ``u``.

    The discrete twin of :func:`lti_microbots.controllers.backstepping.saturation_system`:
    ``u = u_cmd / max(1, |u_cmd| / u_max)`` (:func:`lti_microbots.model.stepping.saturate`).

    Parameters
    ----------
    u_max : float or None
        Limit [T/m]; None gives a pass-through.
    sample_time : float
        Ts [s] (the block's ``dt``).
    name : str, optional
        Block name.

    Returns
    -------
    control.NonlinearIOSystem
        Input ``u_cmd``, output ``u`` [T/m].
    """
    import control

    def outfcn(t, x, u, params):
        check_params(params, name)
        return np.array([saturate(float(u[0]), u_max)[0]])

    return control.NonlinearIOSystem(None, outfcn, inputs=["u_cmd"], outputs=["u"],
                                     dt=sample_time, name=name)


def ekf_system(coefficients: Coefficients, design: FilterDesign, *, name: str = "ekf",
               output_prefix: str = "hat_"):
    """The EKF as a discrete-time python-control block (``dt = Ts``).

    The update is filterpy's ``ExtendedKalmanFilter.update`` and the
    prediction :meth:`lti_microbots.estimation.ekf.TwoRobotEKF.predict`: the block gives
    the class's estimates (tested). Direct feedthrough from ``y``, none from
    ``u`` (which only enters the prediction), so the block can close a loop
    through a static controller.

    Parameters
    ----------
    coefficients : Coefficients
        The filter's model (kept whatever ``params`` the loop is run with).
    design : FilterDesign
        Measurement model, Ts, noise rule.
    name : str, optional
        Block name.
    output_prefix : str, optional
        Prefix of the estimate outputs (default ``hat_``).

    Returns
    -------
    control.NonlinearIOSystem
        Inputs the measurements ``y[0..p-1]`` and the applied input ``u``;
        outputs the posterior estimate ``hat_p1 hat_p2 hat_v1 hat_v2`` at the
        current sample; states the prior mean (n) and covariance (n*n,
        row-major): initial state ``np.concatenate([x_prior, P_prior.ravel()])``.
    """
    import control

    n, p = design.n, design.measurement.p
    scratch = TwoRobotEKF(coefficients, design, record=False)

    def posterior(xstate, y, params):
        check_params(params, name)
        scratch.kf.x = np.array(xstate[:n], float)
        scratch.kf.P = np.array(xstate[n:], float).reshape(n, n)
        scratch.kf.update(np.asarray(y, float), scratch._hjac, scratch._hx, R=scratch.kf.R)
        return scratch.kf.x.copy(), scratch.kf.P.copy()

    def outfcn(t, xstate, u, params):
        return posterior(xstate, u[:p], params)[0][:4]

    def updfcn(t, xstate, u, params):
        x, P = posterior(xstate, u[:p], params)
        scratch.kf.x, scratch.kf.P = x, P
        scratch.predict(0, float(u[p]))
        return np.concatenate([scratch.kf.x, scratch.kf.P.ravel()])

    states = [f"xp[{i}]" for i in range(n)] + [f"P[{i},{j}]" for i in range(n) for j in range(n)]
    return control.NonlinearIOSystem(
        updfcn, outfcn, inputs=[f"y[{i}]" for i in range(p)] + ["u"],
        outputs=[output_prefix + s for s in STATE_NAMES], states=states, dt=design.sample_time,
        name=name)


def _lqg_data(plan: LoopPlan) -> KalmanPlan:
    e = plan.estimator
    if not isinstance(e, KalmanPlan):
        raise InputError("plan.kind", plan.kind, "has no Kalman filter: kalman_block and "
                         "lqg_loop_system need an lqg plan")
    return e


def kalman_block(plan: LoopPlan, *, name: str = "kalman", substeps: int = 4):
    """The lqg Kalman filter of ``plan`` as a ``dt = Ts`` block.

    Parameters
    ----------
    plan : LoopPlan
        An lqg plan (``plan.estimator`` holds its gains).
    name : str, optional
        Block name.
    substeps : int, optional
        ETDRK4 steps per period of the prediction.

    Returns
    -------
    control.NonlinearIOSystem
        Inputs the measurements ``y[0..p-1]`` and the applied input ``u``;
        outputs the posterior estimate ``hat_p1 ... hat_v2`` at the current
        sample (direct feedthrough from ``y``, none from ``u``); states the
        prior deviation from the reference ``e[0..3]`` (initial state
        :func:`kalman_x0`).

    Raises
    ------
    InputError
        The plan has no Kalman filter.
    """
    import control

    p = _lqg_data(plan).H.shape[0]
    est = loop_estimator(plan, substeps=substeps)

    def posterior(t, x, u, params):
        check_params(params, name)
        est.e = np.asarray(x, float)[None].copy()
        k = _sample(plan, t)
        return k, est.update(k, np.asarray(u[:p], float)[None])

    def outfcn(t, x, u, params):
        return posterior(t, x, u, params)[1][0]

    def updfcn(t, x, u, params):
        k, _ = posterior(t, x, u, params)
        if k < plan.t.size - 1:
            est.predict(k, np.array([float(u[p])]))
        return est.e[0].copy()

    return control.NonlinearIOSystem(
        updfcn, outfcn, inputs=[f"y[{i}]" for i in range(p)] + ["u"], outputs=HAT,
        states=[f"e[{i}]" for i in range(4)], dt=plan.sample_time, name=name)


def kalman_x0(plan: LoopPlan) -> np.ndarray:
    """Initial state of :func:`kalman_block`: the prior mean minus x_r(0).

    Parameters
    ----------
    plan : LoopPlan
        An lqg plan.

    Returns
    -------
    numpy.ndarray (4,)
        ``x_prior - x_r(0)`` [m, m, m/s, m/s].

    Raises
    ------
    InputError
        The plan has no Kalman filter.
    """
    return np.asarray(_lqg_data(plan).x_prior, float) - plan.x_ref[0]


def _loop(plan: LoopPlan, blocks, p, extra_outputs, name, estimator_x0=()):
    """``blocks`` -> saturation -> plant as one system, and its ``x0_of``.

    The saturation block (``plan.u_max``) closes the loop; ``x0_of(x0)`` stacks
    the true initial state, ``estimator_x0`` and the controller's integral
    state (zero; present when ``plan`` has integral action).
    """
    import control

    sat = sampled_saturation_system(plan.u_max, plan.sample_time)
    loop = control.interconnect(
        [*blocks, sat], inputs=[f"w[{i}]" for i in range(p)] + ["vf"],
        outputs=list(STATE_NAMES) + extra_outputs + ["u_cmd", "u"], name=name)
    tail = [*estimator_x0, np.zeros(1 if plan.K_int is not None else 0)]

    def x0_of(x0):
        return np.concatenate([np.asarray(x0, float), *tail])

    return loop, x0_of


@_DOCS
def state_feedback_loop_system(plan: LoopPlan, coefficients: Coefficients, *,
                               substeps: int = 4, name: str = "state_feedback_loop"):
    """Sampled plant -> controller -> saturation -> plant: the paper's loop, ``dt = Ts``.

    The controller feeds back the measured full state ``y = x + w``
    (:func:`controller_block` with inputs ``y[0] .. y[3]``), as the kernel does
    without an estimator.

    Parameters
    ----------
    plan : LoopPlan
        The controller's plan (backstepping or tvlqr; its integral state
        when it has integral action).
    coefficients : Coefficients
        The true plant (default ``params`` of the plant block).
    %(loop_options)s

    Returns
    -------
    system : control.InterconnectedSystem
        Inputs the noise ``w[0..3]`` [m, m, m/s, m/s] and ``vf`` [m/s];
        outputs ``p1 p2 v1 v2``, ``y[0..3]``, ``u_cmd`` and ``u``.
    x0_of : callable
        ``x0_of(x0)``: the initial state vector from the true initial state.
    """
    full = measurement_model("full", 1.0)  # the plant uses H only; the noise is w
    plant = sampled_plant_system(coefficients, full, plan.sample_time, substeps=substeps)
    ctrl = controller_block(plan, inputs=[f"y[{i}]" for i in range(4)])
    return _loop(plan, [plant, ctrl], 4, [f"y[{i}]" for i in range(4)], name)


@_DOCS
def observer_loop_system(plan: LoopPlan, coefficients: Coefficients, design: FilterDesign, *,
                         substeps: int = 4, name: str = "observer_loop"):
    """Sampled plant -> EKF -> controller -> saturation -> plant, by ``control.interconnect``.

    Parameters
    ----------
    plan : LoopPlan
        The controller's plan.
    coefficients : Coefficients
        The plant's and the filter's model (the plant block's default ``params``).
    design : FilterDesign
        The EKF design (its measurement model gives ``y``).
    %(loop_options)s

    Returns
    -------
    %(estimated_loop)s
    x0_of : callable
        ``x0_of(x0)`` builds the initial state vector from the true initial
        state (filter prior: ``design.prior(x_r(0))``).
    """
    p = design.measurement.p
    plant = sampled_plant_system(coefficients, design.measurement, plan.sample_time,
                                 substeps=substeps)
    ekf = ekf_system(coefficients, design)
    ctrl = controller_block(plan)
    mx, mP = design.prior(plan.x_ref[0])
    return _loop(plan, [plant, ekf, ctrl], p, list(HAT), name, (mx, mP.ravel()))


@_DOCS
def lqg_loop_system(plan: LoopPlan, coefficients: Coefficients, *, substeps: int = 4,
                    name: str = "lqg_loop"):
    """Sampled plant -> Kalman filter -> controller -> saturation -> plant (``interconnect``).

    Parameters
    ----------
    plan : LoopPlan
        An lqg plan.
    coefficients : Coefficients
        The true plant (the plant block's default ``params``).
    %(loop_options)s

    Returns
    -------
    %(estimated_loop)s
    x0_of : callable
        ``x0_of(x0)`` builds the initial state from the true x0.

    Raises
    ------
    InputError
        The plan has no Kalman filter.
    """
    e = _lqg_data(plan)
    model = measurement_model(e.measure, list(e.std))
    plant = sampled_plant_system(coefficients, model, plan.sample_time, substeps=substeps)
    kf = kalman_block(plan, substeps=substeps)
    ctrl = controller_block(plan)
    return _loop(plan, [plant, kf, ctrl], model.p, list(HAT), name, (kalman_x0(plan),))
