"""The LTV linearization (8) along a planned reference (lti_microbots.ltv.linearization)."""

from __future__ import annotations

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from lti_microbots.ltv.linearization import (
    input_matrix_jet,
    linearize_reference,
    ltv_jet_function,
    state_matrix_jet,
)
from lti_microbots.ltv.system import LTVSystem
from lti_microbots.model.plant import dynamics, jacobian_input, jacobian_state

STATES = ["dp1", "dp2", "dv1", "dv2"]


@pytest.fixture(scope="module")
def case(sim_case):
    """sim1, then sim2: scenario, reference (conftest, planned once) and its linearization."""
    _, s, ref = sim_case
    return s, ref, linearize_reference(ref)


def test_block_signals_and_shapes(case):
    _, ref, ltv = case
    assert isinstance(ltv, LTVSystem)
    assert list(ltv.input_labels) == ["du"]
    assert list(ltv.output_labels) == STATES and list(ltv.state_labels) == STATES
    assert ltv.A(0.3).shape == (4, 4) and ltv.A(np.array([0.1, 0.2, 0.3])).shape == (3, 4, 4)
    assert ltv.B(0.3).shape == (4, 1)


def test_matrices_are_the_jacobians_of_the_nonlinear_model(case):
    """A(t), B of (8) = Jacobians of (6) at x_r(t) (the plant's own, analytic)."""
    s, ref, ltv = case
    t = np.linspace(0.0, ref.duration, 23)
    assert_allclose(ltv.A(t), jacobian_state(ref.state(t), s.coefficients), rtol=1e-13)
    assert_allclose(ltv.B(0.0), jacobian_input(s.coefficients)[:, :1], rtol=0)
    # and against central differences of the right-hand side of (6) itself
    x = ref.state([1.3])[0]
    u = ref.input([1.3])[0]
    for j in range(4):
        dx = np.zeros(4)
        dx[j] = 1e-7 * max(abs(x[j]), 1e-3)
        fd = (dynamics(0, x + dx, u, s.coefficients) - dynamics(0, x - dx, u, s.coefficients))
        assert_allclose(fd / (2 * dx[j]), ltv.A(1.3)[:, j], rtol=1e-6, atol=1e-9)


def test_jets_of_A_against_finite_differences(case):
    s, ref, _ = case
    jet = ltv_jet_function(s.coefficients, ref.gap)
    # derivatives can be tiny (sim1's gap is flat after ~1 s): tolerance relative to their
    # largest value over the horizon as well
    scale = np.max(np.abs(jet(np.linspace(0.0, ref.duration, 2001), 3)[0]), axis=1)
    for t0 in (0.2, 2.0, 4.5):
        h = 1e-4
        a, b = jet(np.array([t0]), 3)
        side, _ = jet(np.array([t0 - h, t0 + h]), 3)
        for k in range(3):
            fd = (side[k, 1] - side[k, 0]) / (2 * h)
            assert_allclose(fd, a[k + 1, 0], rtol=1e-6, atol=1e-9 * np.max(scale[k + 1]))
        assert np.all(b[1:] == 0)
    f_jet = ref.gap.jet(np.array([0.5, 1.0]), 2)
    assert state_matrix_jet(s.coefficients, f_jet).shape == (3, 2, 4, 4)
    assert input_matrix_jet(s.coefficients, 2, 2).shape == (3, 2, 4, 1)


def test_small_deviations_follow_the_ltv_system(case):
    """Nonlinear (6) from x_r(0) + eps d vs x_r + eps * (LTV response): error O(eps^2)."""
    s, ref, ltv = case
    c = s.coefficients
    T = np.linspace(0.0, 0.5, 51)
    d = np.array([1.0, -1.0, 10.0, -5.0])  # [m, m, m/s, m/s] per unit eps
    lin = ltv.simulate(T, d, ivp_method="LSODA", rtol=1e-11).states.T
    xr = ref.state(T)
    errs = []
    for eps in (1e-6, 2e-6):
        sol = solve_ivp(lambda t, x: dynamics(t, x, ref.input([t])[0], c), (0, T[-1]),
                        xr[0] + eps * d, method="LSODA", t_eval=T, rtol=1e-12,
                        atol=1e-18, jac=lambda t, x: jacobian_state(x, c))
        errs.append(np.max(np.abs((sol.y.T - xr) / eps - lin) / np.max(np.abs(lin), axis=0)))
    assert errs[0] < 1e-2
    assert errs[1] / errs[0] == pytest.approx(2.0, rel=0.2)  # second order in eps


def test_ltv_block_in_an_interconnection_matches_the_closed_loop(case):
    """(8) and a static gain du = -K dx + w, via control.interconnect and
    control.input_output_response, against LTVSystem.simulate of A(t) - B K."""
    _, ref, ltv = case
    B = ltv.B(0.0)
    K, _, _ = control.lqr(ltv.A(0.0), B, np.diag([1e6, 1e6, 1.0, 1.0]), 1.0)
    K = np.asarray(K)
    gain = control.ss([], [], [], np.hstack([-K, [[1.0]]]), inputs=STATES + ["w"],
                      outputs=["du"], name="gain")
    loop = control.interconnect([ltv, gain], inplist=["w"], outlist=STATES, name="loop")
    T = np.linspace(0.0, 0.5, 101)
    w = 1e-3 * np.sin(5 * T)
    x0 = [1e-4, -2e-4, 1e-3, 0.0]
    got = control.input_output_response(
        loop, T, U=w, X0=x0, solve_ivp_method="DOP853",
        solve_ivp_kwargs={"rtol": 1e-10, "atol": 1e-15})
    closed = LTVSystem(lambda t: ltv.A(t) - B @ K, B, name="closed")
    # input_output_response interpolates U linearly between the T points: same here
    want = closed.simulate(T, x0, u=lambda t: np.array([np.interp(t, T, w)]),
                           ivp_method="LSODA", rtol=1e-11)
    scale = np.max(np.abs(want.states), axis=1, keepdims=True)
    assert np.max(np.abs(got.states - want.states) / scale) < 1e-8
    assert np.max(np.abs(got.outputs - want.states) / scale) < 1e-8
