"""Tests of lti_microbots.ltv.symbolic: exact jets and LTV systems from sympy formulas.

Independent routes: closed-form transition matrices, Gramians and
Silverman-Meadows determinants worked out by hand (in the comments), sympy's
own algebra for the triangular form, and the package's hand-written jets of
the two-robot linearization (8).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import sympy as sp
from numpy.testing import assert_allclose

from lti_microbots.base.errors import InputError
from lti_microbots.controllers.backstepping import triangular_form
from lti_microbots.ltv.gramians import controllability_gramian
from lti_microbots.ltv.symbolic import ltv_from_matrices, ltv_from_model

t = sp.Symbol("t", real=True)
TIMES = np.array([0.0, 0.3, 1.0, 1.7, 2.5])


def test_nilpotent_a_has_det_gamma_minus_t():
    # A = [[0, t], [0, 0]], B = [0, 1]: Gamma = [B, A B - B'] = [[0, t], [1, 0]], det = -t
    sys = ltv_from_matrices(sp.Matrix([[0, t], [0, 0]]), sp.Matrix([0, 1]), t=t)
    gamma = sys.controllability_matrix(TIMES)
    assert_allclose(np.linalg.det(gamma), -TIMES, atol=1e-15)
    assert_allclose(gamma[2], [[0.0, 1.0], [1.0, 0.0]])
    A_jet, B_jet = sys.jets(TIMES, 3)
    assert_allclose(A_jet[1, :, 0, 1], 1.0) and assert_allclose(A_jet[2:], 0.0)
    assert_allclose(B_jet[1:], 0.0)
    # Phi(T, s) = [[1, (T^2 - s^2)/2], [0, 1]]: W_r(0, T) = [[2 T^5/15, T^3/3], [T^3/3, T]]
    T = 1.5
    W = np.array([[2 * T**5 / 15, T**3 / 3], [T**3 / 3, T]])
    g = controllability_gramian(sys, 0.0, T)
    assert np.linalg.norm(g.W - W) <= 1e-9 * np.linalg.norm(W)
    assert g.all_resolved
    assert np.all(np.abs(g.eigenvalues - np.linalg.eigvalsh(W)) <= g.eigenvalue_error)


def test_exponential_coupling_transition_matrix_and_duals():
    # A = [[-1, e^{2t}], [0, -1]]: Phi(t, s) = e^{-(t-s)} [[1, (e^{2t} - e^{2s})/2], [0, 1]]
    A = sp.Matrix([[-1, sp.exp(2 * t)], [0, -1]])
    sys = ltv_from_matrices(A, sp.Matrix([0, 1]), sp.Matrix([[1, 0]]), t=t)
    s0, s1 = 0.2, 1.3
    phi = np.exp(-(s1 - s0)) * np.array([[1.0, (np.exp(2 * s1) - np.exp(2 * s0)) / 2],
                                          [0.0, 1.0]])
    assert_allclose(sys.transition_matrix(s0, s1, rtol=1e-12), phi, rtol=1e-10)
    # Gamma = [[0, e^{2t}], [1, -1]]: det = -e^{2t}
    assert_allclose(np.linalg.det(sys.controllability_matrix(TIMES)), -np.exp(2 * TIMES),
                    rtol=1e-13)
    # O = [C; C A + C'] = [[1, 0], [-1, e^{2t}]]: det = e^{2t}
    assert_allclose(np.linalg.det(sys.observability_matrix(TIMES)), np.exp(2 * TIMES),
                    rtol=1e-13)
    # the jet of A: d^k/dt^k e^{2t} = 2^k e^{2t}
    A_jet, _ = sys.jets(TIMES, 4)
    for k in range(5):
        assert_allclose(A_jet[k, :, 0, 1], 2.0**k * np.exp(2 * TIMES), rtol=1e-14)
    # Gramian against the closed-form transition matrix by quadrature
    def integrand(s):
        g = np.exp(-(s1 - s)) * np.array([(np.exp(2 * s1) - np.exp(2 * s)) / 2, 1.0])
        return np.outer(g, g)

    W = scipy.integrate.quad_vec(integrand, s0, s1, epsabs=0.0, epsrel=1e-13)[0]
    g = controllability_gramian(sys, s0, s1, rtol=1e-11)
    assert np.linalg.norm(g.W - W) <= 1e-9 * np.linalg.norm(W)


def test_rotation_with_rotating_inputs():
    A = sp.Matrix([[0, 1], [-1, 0]])
    # B = [cos t, sin t]: A B - B' = [2 sin t, -2 cos t], det Gamma = -2 at every t
    good = ltv_from_matrices(A, sp.Matrix([sp.cos(t), sp.sin(t)]), t=t)
    assert_allclose(np.linalg.det(good.controllability_matrix(TIMES)), -2.0, rtol=1e-14)
    # B = [cos t, -sin t]: A B - B' = 0, Gamma has rank one at every t (uncontrollable)
    bad = ltv_from_matrices(A, sp.Matrix([sp.cos(t), -sp.sin(t)]), t=t)
    gamma = bad.controllability_matrix(TIMES)
    assert_allclose(gamma[:, :, 1], 0.0, atol=1e-15)
    assert np.all(np.linalg.matrix_rank(gamma) == 1)
    assert not controllability_gramian(bad, 0.0, 2.0).all_resolved
    assert controllability_gramian(good, 0.0, 2.0).all_resolved


def test_time_varying_output_observability_matrix():
    # C = [cos t, sin t], A rotation: C A + C' = [-2 sin t, 2 cos t], det O = 2
    sys = ltv_from_matrices(sp.Matrix([[0, 1], [-1, 0]]), sp.Matrix([0, 1]),
                            sp.Matrix([[sp.cos(t), sp.sin(t)]]), t=t)
    obs = sys.observability_matrix(TIMES)
    assert_allclose(obs[:, 1], np.stack([-2 * np.sin(TIMES), 2 * np.cos(TIMES)], axis=1),
                    atol=1e-15)
    assert_allclose(np.linalg.det(obs), 2.0, rtol=1e-14)
    assert_allclose(sys.c_jet(TIMES, 2)[2, :, 0], -np.stack([np.cos(TIMES), np.sin(TIMES)], 1),
                    atol=1e-15)


def test_triangular_form_on_a_user_system_matches_sympy():
    A = sp.Matrix([[0, 1], [-1, 0]])
    b = sp.Matrix([sp.cos(t), sp.sin(t)])
    sys = ltv_from_matrices(A, b, t=t)
    A_jet, B_jet = sys.jets(TIMES, 3)
    tri = triangular_form(A_jet, B_jet)
    # by hand in sympy: det(sI - A) = s^2 + 1, so q_22 = -p_1 = 0 and
    # T^-1 = [A b - b', b], A_z = T (A T^-1 - d T^-1/dt)
    T_inv = sp.Matrix.hstack(A * b - b.diff(t), b)
    A_z = sp.simplify(T_inv.inv() * (A * T_inv - T_inv.diff(t)))
    f_T = sp.lambdify(t, sp.simplify(T_inv.inv()), "numpy")
    f_Az = sp.lambdify(t, A_z, "numpy")
    for i, s in enumerate(TIMES):
        assert_allclose(tri.T[i], np.array(f_T(s), float), rtol=1e-12, atol=1e-14)
        assert_allclose(tri.az_jet[0, i], np.array(f_Az(s), float), rtol=1e-12, atol=1e-13)
        assert_allclose(tri.T[i] @ np.array([np.cos(s), np.sin(s)]), [0.0, 1.0], atol=1e-14)


def test_two_robot_linearization_from_plant_equations_matches_sim1():
    """(8) built from the plant equations (6) reproduces the package's jets and det Gamma."""
    from lti_microbots import load_scenario
    from lti_microbots.ltv.controllability import gamma_along
    from lti_microbots.ltv.linearization import linearize_reference
    from lti_microbots.numerics.expressions import T as TIME
    from lti_microbots.reports.controllability import plan_scenario

    sc = load_scenario("sim1")
    c = sc.coefficients
    ref = plan_scenario(sc)
    p1, p2, v1, v2, u = sp.symbols("p1 p2 v1 v2 u", real=True)
    (a1, a2), (al1, al2), (e1, e2) = c.a, c.alpha, c.e
    # (6): v1' = -a1 v1 - e1 / (p1 - p2)^4 + alpha1 u, v2' = -a2 v2 + e2 / (p1 - p2)^4 + alpha2 u
    f = sp.Matrix([v1, v2,
                   -a1 * v1 - e1 / (p1 - p2) ** 4 + al1 * u,
                   -a2 * v2 + e2 / (p1 - p2) ** 4 + al2 * u])
    gap = sc.gap.expr.subs(TIME, t)
    # the Jacobian of (6) depends on the trajectory only through p1 - p2 = f(t)
    x_r = sp.Matrix([gap, 0, gap.diff(t), 0])
    sys = ltv_from_model(f, [p1, p2, v1, v2], [u], x_r, [0], t=t)
    times = np.linspace(0.0, ref.duration, 41)
    mine_A, mine_B = sys.jets(times, 3)
    theirs_A, theirs_B = linearize_reference(ref).jets(times, 3)
    for k in range(4):
        scale = np.max(np.abs(theirs_A[k]))
        assert np.max(np.abs(mine_A[k] - theirs_A[k])) <= 1e-12 * scale
    assert_allclose(mine_B, theirs_B, rtol=0, atol=0)
    det_mine = np.linalg.det(sys.controllability_matrix(times))
    det_theirs = np.linalg.det(gamma_along(ref, times))
    assert np.max(np.abs(det_mine - det_theirs) / np.abs(det_theirs)) <= 1e-12
    # x_r is not a solution of (6) (only its gap matters here): the residual says so
    assert np.max(np.abs(sys.residual(times))) > 0


def test_model_residual_vanishes_on_a_true_trajectory():
    x, u = sp.symbols("x u")
    sys = ltv_from_model(sp.Matrix([-x + u]), [x], [u], [sp.exp(-t)], [0], t=t)
    assert_allclose(sys.residual(TIMES), 0.0, atol=1e-15)
    assert_allclose(sys.A(1.0), [[-1.0]])


def test_bad_inputs_are_refused():
    with pytest.raises(InputError, match="not text"):
        ltv_from_matrices("[[0, t], [0, 0]]", [0, 1], t=t)
    with pytest.raises(InputError, match="not text"):
        ltv_from_matrices([["0", "t"], [0, 0]], [0, 1], t=t)
    k = sp.Symbol("k")
    with pytest.raises(InputError, match="time symbol"):
        ltv_from_matrices(sp.Matrix([[0, k * t], [0, 0]]), [0, 1], t=t)
    with pytest.raises(InputError, match="square"):
        ltv_from_matrices(sp.Matrix([[0, t]]), [0, 1], t=t)
    with pytest.raises(InputError, match="rows"):
        ltv_from_matrices(sp.Matrix([[0, t], [0, 0]]), [0, 1, 2], t=t)
    sys = ltv_from_matrices(sp.Matrix([[0, 1 / (t - 1)], [0, 0]]), [0, 1], t=t)
    with pytest.raises(InputError, match="finite"):
        sys.A(np.array([0.0, 1.0]))
    x, u = sp.symbols("x u")
    with pytest.raises(InputError, match="only"):
        ltv_from_model(sp.Matrix([-x + u]), [x], [u], [sp.exp(-t) * k], [0], t=t)
