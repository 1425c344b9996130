"""The python-control blocks fit together and give the kernel's numbers.

Sampled (dt = Ts) compositions are checked against the kernel
(:func:`lti_microbots.engine.kernel.run_loop` through ``simulate``/``simulate_batch``)
to 1e-12; the continuous one against ``solve_ivp`` on the closed loop written
by hand. The params rule (plant coefficients honoured by the plant, anything
else refused with the key named) is checked on both families.
"""

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from lti_microbots import load_scenario
from lti_microbots.base.errors import InputError
from lti_microbots.blocks.sampled import (
    HAT,
    PLANT_PARAMS,
    controller_block,
    ekf_system,
    kalman_block,
    lqg_loop_system,
    sampled_plant_system,
    sampled_saturation_system,
    state_feedback_loop_system,
)
from lti_microbots.controllers.backstepping import gain_schedule
from lti_microbots.engine.simulation import (
    closed_loop_system,
    measurement_noise,
    prepare_loop,
    scenario_reference,
    simulate,
    simulate_batch,
)
from lti_microbots.estimation.filter_design import design_filter
from lti_microbots.estimation.measurement import measurement_model
from lti_microbots.model.plant import dynamics, plant_system
from lti_microbots.model.stepping import saturate


@pytest.fixture(scope="module")
def short():
    s = load_scenario("sim1").with_simulation(duration=0.08, stats_window=(0.0, 0.08))
    return s.with_reference(start="measured", coast_time=0.02, join_time=0.05)


@pytest.fixture(scope="module")
def bs():
    """sim1 with backstepping over 30 ms (31 samples)."""
    s = load_scenario("sim1").with_simulation(duration=0.03, stats_window=(0.0, 0.03))
    return s, prepare_loop(s)


def _signals(resp, names):
    out = resp.to_pandas()
    return out[list(names)].to_numpy()


def _inputs(noise, vf=0.0):
    """U of a loop: the noise rows w[i], then vf."""
    return np.vstack([noise.T, np.full((1, noise.shape[0]), vf)])


@pytest.mark.parametrize("measure, integral", [("positions", False), ("full", True),
                                               ("centroid", False)])
def test_lqg_interconnect_equals_the_kernel(short, measure, integral):
    s = short.with_controller(kind="lqg", integral=integral)
    plan = prepare_loop(s, measure=measure)
    loop, x0_of = lqg_loop_system(plan, s.coefficients)
    assert loop.isdtime(strict=True) and loop.dt == plan.sample_time
    p = plan.estimator.H.shape[0]
    noise = np.random.default_rng(3).standard_normal((plan.t.size, p)) * np.array(
        plan.estimator.std)
    resp = control.input_output_response(loop, plan.t, _inputs(noise),
                                         X0=x0_of(s.simulation.x0))
    r = simulate(s, plan=plan, seed=3)
    # the same ETD steps, filter and law, called through the interconnect: rounding only;
    # 1e-14 m is 1e-12 of the positions (1e-2 m), 1e-12 T/m ~ 5e-12 of u_max: far above
    # the rounding's growth over 0.08 s
    assert_allclose(_signals(resp, ["p1", "p2", "v1", "v2"]), r.x, rtol=0, atol=1e-14)
    assert_allclose(_signals(resp, HAT), r.x_meas, rtol=0, atol=1e-12)
    assert_allclose(_signals(resp, ["u_cmd"])[:, 0], r.u_cmd, rtol=0, atol=1e-12)
    assert_allclose(_signals(resp, ["u"])[:, 0], r.u, rtol=0, atol=1e-12)


@pytest.mark.parametrize("kind, integral", [("backstepping", False), ("tvlqr", True)])
def test_state_feedback_interconnect_equals_the_kernel(short, bs, kind, integral):
    s, plan = bs if kind == "backstepping" else (
        short.with_controller(kind=kind, integral=integral), None)
    plan = plan or prepare_loop(s)
    loop, x0_of = state_feedback_loop_system(plan, s.coefficients)
    assert loop.dt == plan.sample_time
    noise = measurement_noise(s.simulation.noise_std, plan.t.size, 5)
    vf = 2e-3
    resp = control.input_output_response(loop, plan.t, _inputs(noise, vf),
                                         X0=x0_of(s.simulation.x0))
    r = simulate(s, plan=plan, seed=5, vf=vf)
    assert r.completed
    assert_allclose(_signals(resp, ["p1", "p2", "v1", "v2"]), r.x, rtol=0, atol=1e-12)
    assert_allclose(_signals(resp, [f"y[{i}]" for i in range(4)]), r.x_meas, rtol=0,
                    atol=1e-12)
    assert_allclose(_signals(resp, ["u_cmd"])[:, 0], r.u_cmd, rtol=0, atol=1e-12)
    assert_allclose(_signals(resp, ["u"])[:, 0], r.u, rtol=0, atol=1e-12)
    if kind == "backstepping":
        assert r.saturated.any()  # the limit block is exercised


def test_sampled_plant_honours_params(bs):
    """params={'a1': ...} changes the true plant, exactly as a perturbed plant in the kernel."""
    s, plan = bs
    loop, x0_of = state_feedback_loop_system(plan, s.coefficients)
    noise = measurement_noise(s.simulation.noise_std, plan.t.size, 1)
    truth = s.coefficients.replace(a=(1.2 * s.coefficients.a[0], s.coefficients.a[1]))
    resp = control.input_output_response(loop, plan.t, _inputs(noise),
                                         X0=x0_of(s.simulation.x0),
                                         params={"a1": truth.a[0]})
    kern = simulate_batch(plan, truth, np.asarray(s.simulation.x0)[None], noise[None])
    nominal = simulate_batch(plan, s.coefficients, np.asarray(s.simulation.x0)[None],
                             noise[None])
    x = _signals(resp, ["p1", "p2", "v1", "v2"])
    assert_allclose(x, kern["x"][0], rtol=0, atol=1e-12)
    assert np.max(np.abs(x - nominal["x"][0])) > 1e-6  # the change is real, not ignored


@pytest.mark.parametrize("key", ["a3", "gain"])
def test_blocks_refuse_unknown_params(bs, key):
    s, plan = bs
    loop, x0_of = state_feedback_loop_system(plan, s.coefficients)
    U = _inputs(np.zeros((plan.t.size, 4)))
    with pytest.raises(InputError, match=rf"params\['{key}'\] = 1"):
        control.input_output_response(loop, plan.t, U, X0=x0_of(s.simulation.x0),
                                      params={key: 1.0})
    m = measurement_model("single", 1e-4)
    design = design_filter(s, plan, measure="single")
    for blk, X0 in [(sampled_plant_system(s.coefficients, m, plan.sample_time),
                     s.simulation.x0),
                    (ekf_system(s.coefficients, design),
                     np.concatenate([d.ravel() for d in design.prior(plan.x_ref[0])])),
                    (controller_block(plan), None),
                    (sampled_saturation_system(0.2, plan.sample_time), None)]:
        U = np.zeros((blk.ninputs, 3))
        with pytest.raises(InputError, match=rf"params\['{key}'\]"):
            control.input_output_response(blk, plan.t[:3], U, X0=X0, params={key: 1.0})


def test_signal_names_are_shared(bs):
    s, plan = bs
    m = measurement_model("positions", 1e-4)
    plant = sampled_plant_system(s.coefficients, m, plan.sample_time)
    ekf = ekf_system(s.coefficients, design_filter(s, plan, measure="positions"))
    ctrl = controller_block(plan)
    sat = sampled_saturation_system(plan.u_max, plan.sample_time)
    cont = plant_system(s.coefficients)
    assert plant.state_labels == cont.state_labels == ["p1", "p2", "v1", "v2"]
    assert plant.output_labels[2:] == cont.output_labels
    assert plant.input_labels[:2] == cont.input_labels == ["u", "vf"]
    assert ekf.input_labels == ["y[0]", "y[1]", "u"] and ekf.output_labels == HAT
    assert ctrl.input_labels == HAT and ctrl.output_labels == ["u_cmd"]
    assert sat.input_labels == ["u_cmd"] and sat.output_labels == ["u"]
    assert set(s.coefficients.as_params()) == set(PLANT_PARAMS)
    # the two families do not mix: python-control refuses the timebases
    with pytest.raises(ValueError, match="timebases"):
        control.interconnect([cont, ekf], inputs=["u", "vf"], outputs=HAT)


def test_continuous_interconnect_equals_the_closed_loop_by_hand():
    """closed_loop_system (plant + controller + saturation, dt = 0) against solve_ivp of
    dynamics + (23) + the clip written by hand, also with params on the plant."""
    s = load_scenario("sim1").with_simulation(duration=0.004, stats_window=(0.0, 0.004))
    ref = scenario_reference(s)
    loop = closed_loop_system(s, ref)
    assert loop.isctime(strict=True)
    gains, u_max, x0 = s.controller.gains, s.controller.u_max, np.asarray(s.simulation.x0)
    T = np.linspace(0.0, s.simulation.duration, 9)
    kw = {"method": "RK45", "rtol": 1e-10, "atol": 1e-13}
    for params in ({}, {"a1": 1.1 * s.coefficients.a[0]}):
        plant = s.coefficients.as_params() | params

        def law(t, x):
            sched = gain_schedule(ref, gains, np.array([t]))
            return saturate(float(sched.u_ref[0] + sched.K[0] @ (x - sched.x_ref[0])), u_max)[0]

        def rhs(t, x, plant=plant):
            return dynamics(t, x, law(t, x), plant, vf=0.0)

        sol = solve_ivp(rhs, (T[0], T[-1]), x0, t_eval=T, **kw)
        resp = control.input_output_response(loop, T, np.zeros_like(T), X0=x0, params=params,
                                             solve_ivp_kwargs=kw)
        assert_allclose(resp.outputs[:4], sol.y, rtol=1e-9, atol=1e-12)
        u = [law(t, sol.y[:, k]) for k, t in enumerate(T)]
        assert_allclose(resp.outputs[4], u, rtol=1e-7, atol=1e-12)


def test_blocks_refuse_plans_without_a_filter(short):
    plan = prepare_loop(short.with_controller(kind="tvlqr"))
    with pytest.raises(InputError, match="Kalman"):
        kalman_block(plan)
    with pytest.raises(InputError, match="Kalman"):
        lqg_loop_system(plan, short.coefficients)
    blk = controller_block(plan)
    assert blk.ninputs == 4 and blk.noutputs == 1 and blk.nstates == 0


# That core modules and blocks import no engine or report module is checked for every
# module by tests/test_layers.py.
