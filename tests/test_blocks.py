"""The discrete-time python-control blocks give the kernel's numbers."""

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose

from lti_microbots import load_scenario
from lti_microbots.blocks import controller_block, kalman_block, lqg_loop_system
from lti_microbots.simulation import prepare_loop, simulate


@pytest.fixture(scope="module")
def short():
    s = load_scenario("sim1").with_simulation(duration=0.08, stats_window=(0.0, 0.08))
    return s.with_reference(start="measured", coast_time=0.02, join_time=0.05)


@pytest.mark.parametrize("measure, integral", [("positions", False), ("full", True),
                                               ("centroid", False)])
def test_lqg_interconnect_equals_the_kernel(short, measure, integral):
    s = short.with_controller(kind="lqg", integral=integral)
    plan = prepare_loop(s, measure=measure)
    loop, x0_of = lqg_loop_system(plan, s.coefficients)
    assert loop.isdtime(strict=True) and loop.dt == plan.sample_time
    p = plan.estimator["H"].shape[0]
    noise = np.random.default_rng(3).standard_normal((plan.t.size, p)) * np.array(
        plan.estimator["std"])
    resp = control.input_output_response(loop, plan.t, noise.T, X0=x0_of(s.simulation.x0))
    r = simulate(s, plan=plan, seed=3)
    y = resp.outputs
    assert_allclose(y[:4].T, r.x, rtol=0, atol=1e-14)
    assert_allclose(y[4:8].T, r.x_meas, rtol=0, atol=1e-12)
    assert_allclose(y[8], r.u, rtol=0, atol=1e-12)


def test_blocks_refuse_plans_without_a_filter(short):
    plan = prepare_loop(short.with_controller(kind="tvlqr"))
    with pytest.raises(ValueError, match="Kalman"):
        kalman_block(plan)
    blk = controller_block(plan)
    assert blk.ninputs == 4 and blk.noutputs == 1 and blk.nstates == 0
