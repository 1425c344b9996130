"""Tests of lti_microbots.ltv.system: LTV systems, transition matrices, Silverman-Meadows."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg
from numpy.testing import assert_allclose

from lti_microbots.base.errors import InputError
from lti_microbots.ltv.system import LTVSystem, observability_matrix_ltv, silverman_meadows
from lti_microbots.numerics import jets

RNG = np.random.default_rng(20240607)


# ----------------------------------------------------------------------------
# Hand-written time-varying examples (derivatives written out by hand)
# ----------------------------------------------------------------------------


def w_fun(t):
    """w = 1 + 0.5 sin 2t and its first two derivatives."""
    return 1 + 0.5 * np.sin(2 * t), np.cos(2 * t), -2 * np.sin(2 * t)


def b_fun(t):
    """b = 1 + t^2 + 0.1 t^3 and its first two derivatives."""
    return 1 + t**2 + 0.1 * t**3, 2 * t + 0.3 * t**2, 2 + 0.6 * t


def chain_A(t):
    w = w_fun(t)[0]
    return np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-w, 0.0, 0.0]])


def chain_B(t):
    return np.array([[b_fun(t)[0]], [0.0], [0.0]])


def chain_jet(t, k):
    """Exact jets of the chain example, order 2 (enough for n = 3)."""
    t = np.asarray(t, float)
    N = t.size
    assert k <= 2
    A = np.zeros((3, N, 3, 3))
    A[0, :, 0, 1] = 1.0
    A[0, :, 1, 2] = 1.0
    B = np.zeros((3, N, 3, 1))
    for i in range(3):
        A[i, :, 2, 0] = -w_fun(t)[i]
        B[i, :, 0, 0] = b_fun(t)[i]
    return A, B


def chain_gamma(t):
    """Gamma(t) of the chain derived by hand.

    Gamma_0 = [b, 0, 0], Gamma_1 = A Gamma_0 - Gamma_0' = [-b', 0, -w b],
    Gamma_2 = A Gamma_1 - Gamma_1' = [b'', -w b, 2 w b' + w' b].
    """
    w, w1, _ = w_fun(t)
    b, b1, b2 = b_fun(t)
    out = np.zeros((np.size(t), 3, 3))
    out[:, 0] = np.stack([b, -b1, b2], axis=-1)
    out[:, 1, 2] = -w * b
    out[:, 2, 1] = -w * b
    out[:, 2, 2] = 2 * w * b1 + w1 * b
    return out


def two_state_jet(t, k):
    """A = [[a, 1], [-w, 0]], B = [b1; b2] with a = -0.3 + 0.2 cos t, b1 = sin t, b2 = e^(t/2)."""
    t = np.asarray(t, float)
    N = t.size
    a = [-0.3 + 0.2 * np.cos(t), -0.2 * np.sin(t), -0.2 * np.cos(t)]
    b1 = [np.sin(t), np.cos(t), -np.sin(t)]
    b2 = [np.exp(0.5 * t), 0.5 * np.exp(0.5 * t), 0.25 * np.exp(0.5 * t)]
    A = np.zeros((3, N, 2, 2))
    B = np.zeros((3, N, 2, 1))
    A[0, :, 0, 1] = 1.0
    for i in range(3):
        A[i, :, 0, 0] = a[i]
        A[i, :, 1, 0] = -w_fun(t)[i]
        B[i, :, 0, 0] = b1[i]
        B[i, :, 1, 0] = b2[i]
    return A[: k + 1], B[: k + 1]


# ----------------------------------------------------------------------------
# Silverman-Meadows / observability matrices
# ----------------------------------------------------------------------------


def test_silverman_meadows_constant_equals_ctrb():
    n, m, N = 4, 2, 3
    A = RNG.normal(size=(n, n))
    B = RNG.normal(size=(n, m))
    gamma = silverman_meadows(
        jets.constant(np.broadcast_to(A, (N, n, n)), n - 1),
        jets.constant(np.broadcast_to(B, (N, n, m)), n - 1),
    )
    assert gamma.shape == (N, n, n * m)
    expected = np.hstack([np.linalg.matrix_power(A, i) @ B for i in range(n)])
    assert_allclose(expected, control.ctrb(A, B), rtol=1e-13)
    for i in range(N):
        assert_allclose(gamma[i], control.ctrb(A, B), rtol=1e-12, atol=1e-12)
    # the system method agrees and a scalar time gives one matrix
    sys = LTVSystem(A, B)
    assert_allclose(sys.controllability_matrix(0.3), control.ctrb(A, B), rtol=1e-12)
    assert sys.controllability_matrix(np.array([0.0, 1.0])).shape == (2, n, n * m)


def test_silverman_meadows_time_varying_chain_by_hand():
    t = np.linspace(-1.0, 2.5, 8)
    A_jet, B_jet = chain_jet(t, 2)
    assert_allclose(silverman_meadows(A_jet, B_jet), chain_gamma(t), rtol=1e-12, atol=1e-14)
    sys = LTVSystem(chain_A, chain_B, jet=chain_jet)
    assert_allclose(sys.controllability_matrix(t), chain_gamma(t), rtol=1e-12, atol=1e-14)
    assert_allclose(sys.controllability_matrix(t[3]), chain_gamma(t[3])[0], rtol=1e-12)


def test_silverman_meadows_two_state_by_hand():
    # Gamma_1 = A Gamma_0 - Gamma_0' = [a b1 + b2 - b1', -w b1 - b2']
    t = np.linspace(0.0, 3.0, 7)
    A_jet, B_jet = two_state_jet(t, 2)  # order 2 > n - 1: extra order is ignored
    a, b1, b2, w = A_jet[0, :, 0, 0], B_jet[0, :, 0, 0], B_jet[0, :, 1, 0], -A_jet[0, :, 1, 0]
    db1, db2 = B_jet[1, :, 0, 0], B_jet[1, :, 1, 0]
    expected = np.zeros((t.size, 2, 2))
    expected[:, 0, 0], expected[:, 1, 0] = b1, b2
    expected[:, 0, 1] = a * b1 + b2 - db1
    expected[:, 1, 1] = -w * b1 - db2
    assert_allclose(silverman_meadows(A_jet, B_jet), expected, rtol=1e-12, atol=1e-14)


def test_silverman_meadows_needs_order_n_minus_1():
    A_jet, B_jet = chain_jet(np.array([0.0]), 2)
    with pytest.raises(InputError, match="n - 1 = 2"):
        silverman_meadows(A_jet[:2], B_jet)
    with pytest.raises(InputError, match="B_jet"):
        silverman_meadows(A_jet, np.zeros((3, 1, 2, 1)))


def test_observability_constant_equals_obsv():
    n, p = 4, 2
    A = RNG.normal(size=(n, n))
    C = RNG.normal(size=(p, n))
    obs = observability_matrix_ltv(jets.constant(A, n - 1), jets.constant(C, n - 1))
    assert obs.shape == (n * p, n)
    assert_allclose(obs, control.obsv(A, C), rtol=1e-12, atol=1e-12)
    sys = LTVSystem(A, np.zeros((n, 1)), C)
    assert_allclose(sys.observability_matrix(1.0), control.obsv(A, C), rtol=1e-12, atol=1e-12)


def test_observability_time_varying_by_hand():
    t = np.linspace(0.0, 2.0, 5)
    w, w1, _ = w_fun(t)
    # chain with constant C = [0, 0, 1]: O_1 = [-w, 0, 0], O_2 = O_1 A + O_1' = [-w', -w, 0]
    sys = LTVSystem(chain_A, chain_B, [[0.0, 0.0, 1.0]], jet=chain_jet)
    expected = np.zeros((t.size, 3, 3))
    expected[:, 0, 2] = 1.0
    expected[:, 1, 0] = -w
    expected[:, 2, 0], expected[:, 2, 1] = -w1, -w
    assert_allclose(sys.observability_matrix(t), expected, rtol=1e-12, atol=1e-14)

    # time-varying C = [c, 0] given through the third jet item:
    # A = [[0, 1], [-w, 0]]: O_0 = [c, 0], O_1 = O_0 A + O_0' = [c', c]
    def jet(tt, k):
        N = tt.size
        A = np.zeros((k + 1, N, 2, 2))
        A[0, :, 0, 1] = 1.0
        B = np.zeros((k + 1, N, 2, 1))
        C = np.zeros((k + 1, N, 1, 2))
        for i in range(k + 1):
            A[i, :, 1, 0] = -w_fun(tt)[i]
            C[i, :, 0, 0] = b_fun(tt)[i]
        B[0] = 1.0
        return A, B, C

    sys2 = LTVSystem(
        lambda s: [[0, 1], [-w_fun(s)[0], 0]],
        [[1.0], [1.0]],
        lambda s: [[b_fun(s)[0], 0.0]],
        jet=jet,
    )
    c, c1, _ = b_fun(t)
    expected2 = np.zeros((t.size, 2, 2))
    expected2[:, 0, 0] = c
    expected2[:, 1, 0], expected2[:, 1, 1] = c1, c
    assert_allclose(sys2.observability_matrix(t), expected2, rtol=1e-12)


# ----------------------------------------------------------------------------
# The system class
# ----------------------------------------------------------------------------


def test_matrices_vectorised_and_defaults():
    sys = LTVSystem(chain_A, chain_B, states=["p", "q", "r"], inputs="u", name="chain")
    t = np.array([0.0, 0.5, 1.0])
    assert sys.nstates == 3 and sys.ninputs == 1 and sys.noutputs == 3
    assert sys.state_labels == ["p", "q", "r"] and sys.input_labels == ["u"]
    assert sys.A(t).shape == (3, 3, 3) and sys.B(t).shape == (3, 3, 1)
    assert_allclose(sys.A(t)[1], chain_A(0.5))
    assert_allclose(sys.C(t), np.broadcast_to(np.eye(3), (3, 3, 3)))
    assert_allclose(sys.D(0.2), np.zeros((3, 1)))
    assert sys.A(0.5).shape == (3, 3)
    assert "time-varying" in str(sys)
    with pytest.raises(InputError, match="must have shape"):
        LTVSystem(np.eye(2), np.ones((3, 1)))


def test_jets_availability():
    t = np.array([0.1, 0.2])
    tv = LTVSystem(chain_A, chain_B)
    A0, B0 = tv.jets(t, 0)  # values are always available
    assert A0.shape == (1, 2, 3, 3) and B0.shape == (1, 2, 3, 1)
    with pytest.raises(InputError, match="unavailable.*finite differences are never used"):
        tv.jets(t, 1)
    with pytest.raises(InputError, match="unavailable"):
        tv.controllability_matrix(t)
    const = LTVSystem(np.eye(3), np.ones((3, 1)))
    A_jet, B_jet = const.jets(t, 2)
    assert A_jet.shape == (3, 2, 3, 3) and B_jet.shape == (3, 2, 3, 1)
    assert np.all(A_jet[1:] == 0) and np.all(B_jet[1:] == 0)
    with_jet = LTVSystem(chain_A, chain_B, jet=chain_jet)
    A_jet, B_jet = with_jet.jets(t, 1)  # truncated from what the user returns
    assert A_jet.shape == (2, 2, 3, 3)
    assert_allclose(A_jet[0], with_jet.A(t))
    assert_allclose(B_jet[1, :, 0, 0], b_fun(t)[1])
    bad = LTVSystem(chain_A, chain_B, jet=lambda tt, k: (np.zeros((k + 1, 1, 3, 3)),) * 2)
    with pytest.raises(InputError, match="A_jet"):
        bad.jets(t, 1)


def test_transition_matrix_constant_and_closed_form():
    A = RNG.normal(size=(3, 3))
    sys = LTVSystem(A, np.zeros((3, 1)))
    assert_allclose(sys.transition_matrix(0.2, 1.7), scipy.linalg.expm(1.5 * A), rtol=1e-9)
    times = np.array([-1.0, 0.2, 0.5, 2.0])
    phis = sys.transition_matrix(0.2, times)
    assert phis.shape == (4, 3, 3)
    for ti, phi in zip(times, phis, strict=True):
        assert_allclose(phi, scipy.linalg.expm((ti - 0.2) * A), rtol=1e-9, atol=1e-12)

    # A(t) = [[0, cos t], [0, -1]]: x2 = e^{-(t-t0)} x2(t0),
    # Phi_12 = e^{t0} [e^{-s} (sin s - cos s) / 2]_{t0}^{t}
    tv = LTVSystem(lambda t: [[0.0, np.cos(t)], [0.0, -1.0]], [[0.0], [1.0]])

    def prim(s):
        return np.exp(-s) * (np.sin(s) - np.cos(s)) / 2

    t0, t1 = 0.3, 2.9
    expected = np.array([[1.0, np.exp(t0) * (prim(t1) - prim(t0))], [0.0, np.exp(-(t1 - t0))]])
    assert_allclose(tv.transition_matrix(t0, t1), expected, rtol=1e-10)
    # group property and inverse
    p10 = tv.transition_matrix(t0, 1.4)
    p21 = tv.transition_matrix(1.4, t1)
    assert_allclose(p21 @ p10, expected, rtol=1e-10)
    assert_allclose(tv.transition_matrix(t1, t0), np.linalg.inv(expected), rtol=1e-10)


def test_simulate_matches_expm_solution():
    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 0.0]])
    sys = LTVSystem(A, B, C, [[0.5]])
    t = np.linspace(0.0, 3.0, 7)
    x0 = np.array([1.0, -1.0])
    res = sys.simulate(t, x0, lambda s: [1.0])  # step input
    assert res.states.shape == (2, 7) and res.outputs.shape == (7,) and res.inputs.shape == (7,)
    # x(t) = e^{At} x0 + A^-1 (e^{At} - I) B for a unit step
    for i, ti in enumerate(t):
        E = scipy.linalg.expm(A * ti)
        x = E @ x0 + np.linalg.solve(A, (E - np.eye(2)) @ B).ravel()
        assert_allclose(res.states[:, i], x, rtol=1e-9, atol=1e-12)
        assert_allclose(res.outputs[i], x[0] + 0.5, rtol=1e-9)


def test_simulate_from_rest_small_states_and_implicit_method():
    # micrometre-sized states from x0 = 0: the default atol must follow the state's scale
    A = np.array([[0.0, 1.0], [-4.0, -300.0]])  # a fast damped mode (stiff-ish)
    B = np.array([[0.0], [2e-6]])
    sys = LTVSystem(A, B)
    t = np.linspace(0.0, 1.0, 5)
    E = [scipy.linalg.expm(A * ti) for ti in t]
    exact = np.stack([np.linalg.solve(A, (Ei - np.eye(2)) @ B).ravel() for Ei in E], axis=1)
    for method in ("DOP853", "Radau"):
        res = sys.simulate(t, np.zeros(2), lambda s: [1.0], ivp_method=method)
        assert_allclose(res.states, exact, rtol=1e-7, atol=1e-6 * np.max(np.abs(exact)))
    phi = sys.transition_matrix(0.0, 1.0, rtol=1e-10, ivp_method="LSODA")
    assert_allclose(phi, E[-1], rtol=1e-6, atol=1e-9)
    with pytest.raises(InputError, match="ivp_method"):
        sys.transition_matrix(0.0, 1.0, ivp_method="Euler")


def test_from_lti_and_input_output_response():
    ss = control.ss([[0, 1], [-4, -0.4]], [[0], [2]], [[1, 0]], [[0]], name="osc")
    sys = LTVSystem.from_lti(ss)
    assert sys.name == "osc$converted"
    assert sys.state_labels == ss.state_labels and sys.input_labels == ss.input_labels
    assert sys.is_constant and sys.has_jet
    assert_allclose(sys.controllability_matrix(0.0), control.ctrb(ss.A, ss.B))
    with pytest.raises(InputError, match="continuous"):
        LTVSystem.from_lti(control.ss(0.5, 1, 1, 0, dt=0.1))
    # as a plain python-control block: input_output_response agrees with the LTI answer
    t = np.linspace(0, 4, 41)
    u = np.sin(3 * t)
    kw = {"solve_ivp_method": "DOP853", "solve_ivp_kwargs": {"rtol": 1e-11, "atol": 1e-13}}
    r_ltv = control.input_output_response(sys, t, u, [1.0, 0.0], **kw)
    r_lti = control.input_output_response(ss, t, u, [1.0, 0.0], **kw)
    assert_allclose(r_ltv.outputs, r_lti.outputs, rtol=1e-9, atol=1e-11)
    # params are accepted and passed through (and do not change linear dynamics)
    r_p = control.input_output_response(sys, t, u, [1.0, 0.0], params={"k": 1.0}, **kw)
    assert_allclose(r_p.outputs, r_ltv.outputs, rtol=1e-12)


def test_observability_two_states_by_hand():
    """A = [[0, 1], [-w, 0]], C = [c, 0]: O_0 = [c, 0], O_1 = C A + C' = [c', c]."""
    t = np.array([0.0, 0.4, 1.3])
    w, wd = 1 + t**2, 2 * t
    c, cd = 1 + np.sin(t), np.cos(t)
    A_jet = np.zeros((2, t.size, 2, 2))
    A_jet[0, :, 0, 1] = 1.0
    A_jet[0, :, 1, 0] = -w
    A_jet[1, :, 1, 0] = -wd
    C_jet = np.zeros((2, t.size, 1, 2))
    C_jet[0, :, 0, 0] = c
    C_jet[1, :, 0, 0] = cd
    expected = np.zeros((t.size, 2, 2))
    expected[:, 0, 0] = c
    expected[:, 1, 0] = cd
    expected[:, 1, 1] = c
    assert_allclose(observability_matrix_ltv(A_jet, C_jet), expected, rtol=1e-14, atol=1e-15)
