"""Closed-loop results as control.TimeResponseData."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from lti_microbots import load_scenario
from lti_microbots.engine.responses import batch_response
from lti_microbots.engine.simulation import prepare_loop, simulate, simulate_batch


@pytest.fixture(scope="module")
def sim1_run():
    s = load_scenario("sim1")
    return s, simulate(s, seed=0)


def test_single_run_signals_by_time(sim1_run):
    _, r = sim1_run
    resp = r.to_time_response()
    assert resp.output_labels == ["p1", "p2", "v1", "v2", "p1_ref", "p2_ref", "v1_ref", "v2_ref"]
    assert resp.state_labels == ["p1", "p2", "v1", "v2"]
    assert resp.input_labels == ["u"]
    assert_array_equal(resp.time, r.t)
    assert_array_equal(resp.outputs[:4], r.x.T)           # signal i at time k
    assert_array_equal(resp.outputs[4:], r.x_ref.T)
    assert_array_equal(resp.inputs[0], r.u)
    assert resp.success is True
    # python-control's own accessors by name
    assert_array_equal(resp.outputs[resp.output_labels.index("p2")], r.x[:, 1])
    df = resp.to_pandas()
    assert_allclose(df["p1"].to_numpy(), r.x[:, 0])
    assert_allclose(df["u"].to_numpy(), r.u)


def test_single_run_without_reference_and_plot(sim1_run, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    _, r = sim1_run
    resp = r.to_time_response(reference=False, title="sim1")
    assert resp.outputs.shape == (4, r.t.size)
    cplt = resp.plot()
    assert cplt.lines.size > 0


def test_batch_traces_match_the_batch():
    s = load_scenario("sim1")
    plan = prepare_loop(s)
    rng = np.random.default_rng(3)
    R = 3
    x0 = np.repeat(plan.x_ref[:1], R, axis=0) + rng.normal(0, 1e-5, (R, 4)) * [1, 1, 0, 0]
    noise = np.zeros((R, plan.t.size, 4))
    batch = simulate_batch(plan, s.coefficients, x0, noise,
                           contact_distance=s.coefficients.contact_distance)
    resp = batch_response(plan, batch)
    assert resp.ntraces == R
    assert resp.outputs.shape == (8, R, plan.t.size)
    for r in range(R):
        assert_array_equal(resp.states[:, r, :], batch["x"][r].T)
        assert_array_equal(resp.inputs[0, r, :], batch["u"][r])
        assert_array_equal(resp.outputs[4:, r, :], plan.x_ref.T)
    assert resp.success == bool(np.all(batch["alive_until"] == plan.t.size))
    assert resp.trace_labels == ["run 0", "run 1", "run 2"]
