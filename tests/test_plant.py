"""Tests of the nonlinear plant (6) with blood velocity vf and its linearization (8)."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from lti_microbots.base.errors import InputError
from lti_microbots.model.parameters import Coefficients
from lti_microbots.model.plant import (
    INPUT_NAMES,
    STATE_NAMES,
    coefficient_arrays,
    dynamics,
    jacobian_input,
    jacobian_state,
    plant_system,
)
from lti_microbots.scenario.load import load_scenario

SCENARIOS = ["sim1", "sim2"]


def coefficients_of(name: str) -> Coefficients:
    return load_scenario(name).coefficients


def random_states(rng, n, gap=(2e-3, 2e-2)):
    """n states with p1 > p2: positions ~ 1e-2 m, gap in ``gap``, velocities ~ 0.3 m/s."""
    p2 = rng.uniform(-1e-2, 1e-2, n)
    p1 = p2 + rng.uniform(*gap, n)
    v = rng.uniform(-0.3, 0.3, (n, 2))
    return np.column_stack([p1, p2, v])


def hand_rhs(x, u, c: Coefficients, vf=0.0):
    """(6) with vf, written out again for one state."""
    p1, p2, v1, v2 = x
    (a1, a2), (al1, al2), (e1, e2) = c.a, c.alpha, c.e
    d = p1 - p2
    return np.array([v1, v2,
                     -a1 * (v1 - vf) - e1 / d**4 + al1 * u,
                     -a2 * (v2 - vf) + e2 / d**4 + al2 * u])


# ---------------------------------------------------------------------------
# the right-hand side


@pytest.mark.parametrize("name", SCENARIOS)
def test_dynamics_matches_hand_formula(name, sim_coefficients):
    c = sim_coefficients[name]
    rng = np.random.default_rng(1)
    for x in random_states(rng, 20):
        u, vf = rng.uniform(-0.3, 0.3), rng.uniform(-0.05, 0.05)
        assert_allclose(dynamics(0.0, x, u, c, vf=vf), hand_rhs(x, u, c, vf), rtol=1e-13,
                        atol=1e-13)
        assert_allclose(dynamics(0.0, x, u, c.as_params(), vf=vf), hand_rhs(x, u, c, vf),
                        rtol=1e-13, atol=1e-13)


def test_dynamics_batch_equals_loop():
    rng = np.random.default_rng(2)
    n = 40
    x = random_states(rng, n)
    u = rng.uniform(-0.3, 0.3, n)
    vf = rng.uniform(-0.05, 0.05, n)
    a = rng.uniform(100.0, 600.0, (n, 2))
    alpha = rng.uniform(100.0, 200.0, (n, 2))
    e = rng.uniform(0.0, 4e-8, (n, 2))
    batch = dynamics(0.0, x, u, {"a": a, "alpha": alpha, "e": e}, vf=vf)
    assert batch.shape == (n, 4)
    loop = np.array([dynamics(0.0, x[k], u[k], Coefficients(a[k], alpha[k], e[k]), vf=vf[k])
                     for k in range(n)])
    assert_allclose(batch, loop, rtol=1e-15, atol=0)
    # one plant, many states; many plants, one state
    c = Coefficients(a[0], alpha[0], e[0])
    assert_allclose(dynamics(0.0, x, u, c),
                    np.array([dynamics(0.0, x[k], u[k], c) for k in range(n)]), rtol=1e-15)
    many = dynamics(0.0, x[0], 0.1, {"a": a, "alpha": alpha, "e": e})
    assert many.shape == (n, 4)
    assert_allclose(many[7], dynamics(0.0, x[0], 0.1, Coefficients(a[7], alpha[7], e[7])),
                    rtol=1e-15)
    # vf as the only batch dimension
    assert dynamics(0.0, x[0], 0.0, c, vf=vf).shape == (n, 4)


def test_jacobians_batch_equal_loop():
    rng = np.random.default_rng(3)
    n = 15
    x = random_states(rng, n)
    a = rng.uniform(100.0, 600.0, (n, 2))
    alpha = rng.uniform(100.0, 200.0, (n, 2))
    e = rng.uniform(0.0, 4e-8, (n, 2))
    params = {"a": a, "alpha": alpha, "e": e}
    js, ji = jacobian_state(x, params), jacobian_input(params)
    assert js.shape == (n, 4, 4) and ji.shape == (n, 4, 2)
    for k in range(n):
        ck = Coefficients(a[k], alpha[k], e[k])
        assert_allclose(js[k], jacobian_state(x[k], ck), rtol=1e-15)
        assert_allclose(ji[k], jacobian_input(ck), rtol=1e-15)


def test_coefficient_arrays_forms_agree(sim_coefficients):
    c = sim_coefficients["sim1"]
    for form in (c, c.as_params(), {"a": c.a, "alpha": c.alpha, "e": c.e}):
        a, alpha, e = coefficient_arrays(form)
        assert_allclose(a, c.a, rtol=0)
        assert_allclose(alpha, c.alpha, rtol=0)
        assert_allclose(e, c.e, rtol=0)
    with pytest.raises(InputError, match=r"params\['e2'\] = '<missing>': python-control plant"):
        coefficient_arrays({"a1": 1, "a2": 1, "alpha1": 1, "alpha2": 1, "e1": 0})
    with pytest.raises(InputError, match="params = 'list': must be Coefficients or a mapping"):
        coefficient_arrays([1, 2, 3])


@pytest.mark.parametrize("name", SCENARIOS)
def test_newton_third_law(name, sim_scenarios):
    """m1 (v1' + a1 v1 - alpha1 u) + m2 (v2' + a2 v2 - alpha2 u) = 0: the dipole forces cancel."""
    sc = sim_scenarios[name]
    c, (m1, m2) = sc.coefficients, sc.design.masses
    rng = np.random.default_rng(4)
    x = random_states(rng, 30)
    u = rng.uniform(-0.2, 0.2, 30)
    dx = dynamics(0.0, x, u, c)
    f1 = m1 * (dx[:, 2] + c.a[0] * x[:, 2] - c.alpha[0] * u)
    f2 = m2 * (dx[:, 3] + c.a[1] * x[:, 3] - c.alpha[1] * u)
    scale = m1 * c.e[0] / (x[:, 0] - x[:, 1]) ** 4
    assert np.all(f1 < 0) and np.all(f2 > 0)  # attractive: robot 1 pulled back, 2 forward
    assert_allclose(f1 + f2, 0.0, atol=1e-9 * scale.max())


# ---------------------------------------------------------------------------
# Jacobians


def central_difference_state(x, u, c, vf=0.0, rel=1e-6):
    jac = np.empty((4, 4))
    gap = x[0] - x[1]
    for j in range(4):
        scale = gap if j < 2 else max(abs(x[j]), 0.1)  # positions: relative to the gap
        h = rel * scale
        dx = np.zeros(4)
        dx[j] = h
        jac[:, j] = (dynamics(0, x + dx, u, c, vf=vf) - dynamics(0, x - dx, u, c, vf=vf)) / (2 * h)
    return jac


@pytest.mark.parametrize("name", SCENARIOS)
def test_jacobians_vs_central_differences(name, sim_coefficients):
    c = sim_coefficients[name]
    rng = np.random.default_rng(5)
    for x in random_states(rng, 25):
        u, vf = rng.uniform(-0.3, 0.3), rng.uniform(-0.05, 0.05)
        analytic = jacobian_state(x, c)
        assert_allclose(central_difference_state(x, u, c, vf), analytic, rtol=1e-6,
                        atol=1e-9 * np.abs(analytic).max())
        h = 1e-6
        fd_u = (dynamics(0, x, u + h, c, vf=vf) - dynamics(0, x, u - h, c, vf=vf)) / (2 * h)
        fd_vf = (dynamics(0, x, u, c, vf=vf + h) - dynamics(0, x, u, c, vf=vf - h)) / (2 * h)
        analytic_in = jacobian_input(c)
        assert_allclose(fd_u, analytic_in[:, 0], rtol=1e-6, atol=1e-6)
        assert_allclose(fd_vf, analytic_in[:, 1], rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("name", SCENARIOS)
def test_jacobians_vs_control_linearize(name, sim_coefficients):
    c = sim_coefficients[name]
    sys = plant_system(c)
    rng = np.random.default_rng(6)
    for x in random_states(rng, 6, gap=(5e-3, 2e-2)):
        u, vf = rng.uniform(-0.3, 0.3), rng.uniform(-0.05, 0.05)
        # python-control 0.10 linearizes by forward differences with an absolute step
        lin = control.linearize(sys, x, [u, vf], eps=1e-9)
        a_exact, b_exact = jacobian_state(x, c), jacobian_input(c)
        assert_allclose(lin.A, a_exact, rtol=1e-5, atol=1e-4)
        assert_allclose(lin.B, b_exact, rtol=1e-5, atol=1e-4)
        assert_allclose(lin.C, np.eye(4), atol=1e-12)
        assert_allclose(lin.D, np.zeros((4, 2)), atol=1e-12)


@pytest.mark.parametrize("name", SCENARIOS)
def test_linearization_structure_eq8(name, sim_coefficients):
    """A(t) | B of (8): depends only on the gap f = p1 - p2."""
    c = sim_coefficients[name]
    (a1, a2), (al1, al2), (e1, e2) = c.a, c.alpha, c.e
    for f in (1e-3, 5.54e-3 + 5.54e-3, 2e-2):
        x = np.array([0.3 * f, -0.7 * f, 0.1, -0.2])
        q1, q2 = 4 * e1 / f**5, 4 * e2 / f**5
        expected = np.array([[0, 0, 1, 0],
                             [0, 0, 0, 1],
                             [q1, -q1, -a1, 0],
                             [-q2, q2, 0, -a2]])
        assert_allclose(jacobian_state(x, c), expected, rtol=1e-13, atol=0)
        # translation and velocity invariance
        shifted = x + np.array([0.05, 0.05, 1.0, -3.0])
        assert_allclose(jacobian_state(shifted, c), expected, rtol=1e-9, atol=0)
    b = jacobian_input(c)
    assert_allclose(b[:, 0], [0, 0, al1, al2], rtol=0, atol=0)
    assert_allclose(b[:, 1], [0, 0, a1, a2], rtol=0, atol=0)


@settings(max_examples=50, deadline=None)
@given(st.floats(1e-4, 5e-2), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0),
       st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_jacobian_gap_scaling(sim_coefficients, gap, p2, v1, v2, u):
    """A[2,0] * f^5 = 4 e1 and A[3,1] * f^5 = 4 e2 at any state, for random gaps."""
    c = sim_coefficients["sim1"]
    x = np.array([p2 + gap, p2, v1, v2])
    f = x[0] - x[1]
    jac = jacobian_state(x, c)
    assert_allclose(jac[2, 0] * f**5, 4 * c.e[0], rtol=1e-12)
    assert_allclose(jac[3, 1] * f**5, 4 * c.e[1], rtol=1e-12)
    assert_allclose(jac[2, 1], -jac[2, 0], rtol=0)
    assert_allclose(jac[3, 0], -jac[3, 1], rtol=0)
    assert np.isfinite(dynamics(0, x, u, c)).all()


# ---------------------------------------------------------------------------
# the python-control block


def test_plant_system_names_and_params(sim_coefficients):
    c = sim_coefficients["sim1"]
    sys = plant_system(c, name="robots")
    assert isinstance(sys, control.NonlinearIOSystem)
    assert sys.name == "robots"
    assert list(sys.state_labels) == list(STATE_NAMES) == ["p1", "p2", "v1", "v2"]
    assert list(sys.input_labels) == list(INPUT_NAMES) == ["u", "vf"]
    assert list(sys.output_labels) == ["p1", "p2", "v1", "v2"]
    assert (sys.nstates, sys.ninputs, sys.noutputs) == (4, 2, 4)
    assert sys.params == c.as_params()
    x = np.array([8e-3, -7.5e-3, 0.2, 0.2])
    assert_allclose(sys.dynamics(0.0, x, [0.1, 0.01]), dynamics(0, x, 0.1, c, vf=0.01),
                    rtol=1e-15)
    assert_allclose(sys.output(0.0, x, [0.1, 0.01]), x, rtol=0)


IVP = {"rtol": 1e-9, "atol": 1e-12}


@pytest.mark.parametrize("name", SCENARIOS)
def test_input_output_response_matches_solve_ivp(name, sim_scenarios):
    sc = sim_scenarios[name]
    c = sc.coefficients
    x0 = np.array(sc.simulation.x0)
    u = -0.15  # (with u > 0 robot 2, the faster one, catches robot 1 in sim1: contact)
    t = np.linspace(0.0, 0.3, 61)
    resp = control.input_output_response(
        plant_system(c), t, np.vstack([np.full_like(t, u), np.zeros_like(t)]), x0,
        solve_ivp_method="DOP853", solve_ivp_kwargs=dict(IVP))
    ref = solve_ivp(lambda s, x: dynamics(s, x, u, c), (t[0], t[-1]), x0, method="Radau",
                    t_eval=t, jac=lambda s, x: jacobian_state(x, c), **IVP)
    assert ref.success
    scale = np.array([1e-2, 1e-2, 0.2, 0.2])
    assert_allclose(resp.states.T / scale, ref.y.T / scale, rtol=1e-7, atol=1e-7)
    assert_allclose(resp.outputs, resp.states, rtol=0)
    assert list(resp.state_labels) == list(STATE_NAMES)


def test_input_output_response_params_override(sim_coefficients):
    """Params given to input_output_response replace the block's defaults."""
    c1, c2 = sim_coefficients["sim1"], sim_coefficients["sim2"]
    x0 = np.array([8e-3, -6e-3, -0.2, -0.2])
    t = np.linspace(0.0, 0.1, 21)
    u = np.vstack([np.full_like(t, -0.1), np.zeros_like(t)])
    kw = dict(solve_ivp_method="DOP853", solve_ivp_kwargs=dict(IVP))
    over = control.input_output_response(plant_system(c1), t, u, x0, params=c2.as_params(),
                                         **kw)
    native = control.input_output_response(plant_system(c2), t, u, x0, **kw)
    assert_allclose(over.states, native.states, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("vf", [0.05, -0.03])
def test_blood_velocity_is_drag_on_relative_velocity(vf, sim_coefficients):
    """u = 0, e = 0: v_i(t) = vf + (v_i(0) - vf) exp(-a_i t) -> vf; p_i integrates it."""
    c = sim_coefficients["sim1"].replace(e=(0.0, 0.0))
    a = np.array(c.a)
    x0 = np.array([8e-3, -7.5e-3, 0.2, -0.1])
    t = np.linspace(0.0, 0.25, 101)
    resp = control.input_output_response(
        plant_system(c), t, np.vstack([np.zeros_like(t), np.full_like(t, vf)]), x0,
        solve_ivp_method="DOP853", solve_ivp_kwargs={"rtol": 1e-10, "atol": 1e-13})
    decay = np.exp(-np.outer(a, t))
    v_exact = vf + (x0[2:, None] - vf) * decay
    p_exact = x0[:2, None] + vf * t + (x0[2:, None] - vf) * (1 - decay) / a[:, None]
    assert_allclose(resp.states[2:], v_exact, rtol=1e-7, atol=1e-10)
    assert_allclose(resp.states[:2], p_exact, rtol=1e-7, atol=1e-10)
    assert_allclose(resp.states[2:, -1], [vf, vf], rtol=1e-9)
    # a uniform flow does not change the relative motion when e = 0 and a1 = a2
    same = c.replace(a=(200.0, 200.0))
    assert_allclose(dynamics(0, x0, 0.0, same, vf=vf)[2:] - dynamics(0, x0, 0.0, same)[2:],
                    [200.0 * vf, 200.0 * vf], rtol=1e-12)


def test_magnetic_input_terminal_velocity(sim_coefficients):
    """e = 0, vf = 0, constant u: v_i -> alpha_i u / a_i (Stokes drag balances the pull)."""
    c = sim_coefficients["sim2"].replace(e=(0.0, 0.0))
    u = 0.2
    x0 = np.array([1e-2, 0.0, 0.0, 0.0])
    sol = solve_ivp(lambda s, x: dynamics(s, x, u, c), (0.0, 0.2), x0, method="DOP853",
                    rtol=1e-10, atol=1e-13)
    assert_allclose(sol.y[2:, -1], np.array(c.alpha) * u / np.array(c.a), rtol=1e-9)


def test_scalar_dynamics_equals_dynamics(sim_coefficients):
    from lti_microbots.model.plant import scalar_dynamics

    rng = np.random.default_rng(11)
    for name in ("sim1", "sim2"):
        c = sim_coefficients[name]
        for _ in range(10):
            x = np.array([rng.uniform(3e-3, 8e-3), rng.uniform(-8e-3, -2e-3),
                          rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)])
            u, vf, w = rng.uniform(-0.2, 0.2), rng.uniform(-0.01, 0.01), rng.normal(size=2)
            want = dynamics(0.0, x, u, c, vf=vf) + np.array([0.0, 0.0, *w])
            assert_allclose(scalar_dynamics(c, u, vf=vf, w=w)(0.0, x), want, rtol=1e-13,
                            atol=1e-13 * np.abs(want).max())
