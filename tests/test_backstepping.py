"""Lemma 2 and Proposition 2: the generic route against the paper's closed forms and sympy."""

import numpy as np
import pytest
import sympy as sp
from numpy.testing import assert_allclose

from lti_microbots.base.errors import ComputationError
from lti_microbots.controllers.backstepping import (
    charpoly_jet,
    controller_system,
    gain_schedule,
    lyapunov_rate,
    paper_delta,
    paper_q,
    paper_tz_inverse,
    saturation_system,
    strict_feedback_gains,
    triangular_form,
)
from lti_microbots.ltv.controllability import critical_gaps, det_gamma_closed_form
from lti_microbots.ltv.linearization import input_matrix_jet, state_matrix_jet
from lti_microbots.numerics import jets
from lti_microbots.numerics.expressions import TimeFunction
from lti_microbots.planning.trajectory import plan_reference
from lti_microbots.scenario.load import load_scenario

TIMES = np.linspace(0.0, 5.0, 101)


@pytest.fixture(scope="module", params=["sim1", "sim2"])
def case(request):
    s = load_scenario(request.param)
    c = s.coefficients
    fj = s.gap.jet(TIMES, 6)
    form = triangular_form(state_matrix_jet(c, fj), input_matrix_jet(c, 7, TIMES.size))
    return s, c, fj, form


def _rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


def test_tz_inverse_matches_19(case):
    _, c, fj, form = case
    assert_allclose(form.T_inv, paper_tz_inverse(c, fj), rtol=0, atol=1e-9 * np.abs(
        form.T_inv).max())


def test_lemma2_transformation(case):
    """T A T^-1 + dT/dt T^-1 equals (21) with the q_ij of (14), T B = e_4."""
    _, c, fj, form = case
    a = state_matrix_jet(c, fj)[0]
    t_jet = jets.inv(form.T_inv_jet)
    az = t_jet[0] @ a @ form.T_inv + t_jet[1] @ form.T_inv
    q = paper_q(c, fj)
    expected = np.zeros_like(az)
    expected[:, :, 0] = q[:, :4]
    expected[:, 3, 1:] = q[:, 4:]
    for i in range(3):
        expected[:, i, i + 1] = 1.0
    err = np.linalg.norm(az - expected, axis=(1, 2)) / np.linalg.norm(expected, axis=(1, 2))
    assert err.max() < 1e-8
    # entrywise too, on the entries of the paper's q_ij that do not vanish
    for j, (row, col) in enumerate([(0, 0), (1, 0), (2, 0), (3, 0), (3, 1), (3, 2), (3, 3)]):
        if np.abs(q[:, j]).max() > 1e-6 * np.abs(q).max():
            assert _rel(az[:, row, col], q[:, j]) < 1e-8, f"q{row + 1}{col + 1}"
    b = input_matrix_jet(c, 0, TIMES.size)[0]
    assert_allclose(form.T @ b, np.broadcast_to([[0], [0], [0], [1.0]], (TIMES.size, 4, 1)),
                    atol=1e-12)
    # the generic route's own A_z agrees with the explicit product
    assert_allclose(form.az_jet[0], az, rtol=1e-9, atol=1e-9 * np.abs(az).max())


def test_det_tz_inverse_is_det_gamma(case):
    _, c, fj, form = case
    assert _rel(np.linalg.det(form.T_inv), det_gamma_closed_form(c, fj)) < 1e-9


def test_transform_singular_at_critical_gap():
    c = load_scenario("sim1").coefficients
    (fstar,) = critical_gaps(c)
    gap = TimeFunction.from_text(repr(fstar))
    fj = gap.jet(TIMES[:5], 6)
    assert np.max(np.abs(det_gamma_closed_form(c, fj))) < 1e-9 * np.max(
        np.abs(det_gamma_closed_form(c, gap.jet(TIMES[:5], 6) * 1.2)))
    with pytest.raises(ComputationError, match="singular"):
        triangular_form(state_matrix_jet(c, fj), input_matrix_jet(c, 7, 5))


def test_gains_match_22(case):
    """The derived delta_i agree with our reading of the printed (22)."""
    s, c, fj, form = case
    delta, _ = strict_feedback_gains(form.az_jet, s.controller.gains)
    printed = paper_delta(c, s.controller.gains, fj)
    for i in range(4):
        assert _rel(delta[:, i], printed[:, i]) < 1e-8, f"delta_{i + 1}"


def test_proposition2_lyapunov_identity(case):
    s, _, _, form = case
    rng = np.random.default_rng(1)
    y = rng.standard_normal((TIMES.size, 4))
    lhs, rhs = lyapunov_rate(form.az_jet, s.controller.gains, y)
    assert_allclose(lhs, rhs, rtol=1e-8, atol=1e-8 * np.abs(rhs).max())
    assert np.all(rhs < 0)


def test_closed_loop_error_decays(case):
    """Along (S_z) with u - u_r = delta.(z - z_r), V decays at least like exp(-2 min k t)."""
    from scipy.integrate import solve_ivp

    s, c, _, _ = case
    t = np.linspace(0.0, 1.0, 2001)
    fj = s.gap.jet(t, 6)
    form = triangular_form(state_matrix_jet(c, fj), input_matrix_jet(c, 7, t.size))
    _, L = strict_feedback_gains(form.az_jet, s.controller.gains)

    def rhs_exact(tt, y):
        fj1 = s.gap.jet(np.array([tt]), 6)
        f1 = triangular_form(state_matrix_jet(c, fj1), input_matrix_jet(c, 7, 1))
        d1, _ = strict_feedback_gains(f1.az_jet, s.controller.gains)
        a1 = f1.az_jet[0, 0].copy()
        a1[3] += d1[0]
        return a1 @ y

    y0 = np.linalg.solve(L[0], np.array([1.0, -0.5, 0.25, 2.0]))
    sol = solve_ivp(rhs_exact, (0, 1.0), y0, t_eval=t, rtol=1e-10, atol=1e-12, method="DOP853")
    zbar = np.einsum("nij,jn->ni", L, sol.y)
    V = 0.5 * np.sum(zbar**2, axis=1)
    kmin = min(s.controller.gains)
    assert np.all(V <= V[0] * np.exp(-2 * kmin * t) * (1 + 1e-6) + 1e-15)
    # and V(t) = V(0) - int sum k_i zbar_i^2: the identity of the proof, integrated by
    # composite Simpson at the even nodes (scipy's cumulative_simpson needs scipy 1.12;
    # pyproject allows 1.11)
    dissipation = zbar**2 @ np.asarray(s.controller.gains)
    panels = (t[2::2] - t[:-2:2]) / 6 * (dissipation[:-2:2] + 4 * dissipation[1:-1:2]
                                         + dissipation[2::2])
    V_pred = V[0] - np.r_[0.0, np.cumsum(panels)]
    assert_allclose(V[::2], V_pred, rtol=0, atol=1e-6 * V[0])


def test_generic_backstepping_against_sympy():
    """n = 3 strict-feedback chain with time-varying q's: jets vs symbolic backstepping."""
    t = sp.Symbol("t", real=True)
    q1, q2, q3 = sp.sin(t) + 2, sp.cos(2 * t) * t, sp.exp(-t)
    r32, r33 = t**2 - 1, sp.Rational(-1, 2) + sp.sin(t)
    k = [2.0, 3.0, 5.0]
    az = sp.Matrix([[q1, 1, 0], [q2, 0, 1], [q3, r32, r33]])
    y = sp.Matrix(sp.symbols("y1:4"))
    # symbolic backstepping: zbar1 = y1, zbar_{i+1} = y_{i+1} - zd_{i+1}
    zb = [y[0]]
    ydot = az * y  # plus e3 v
    for i in range(2):
        zdot_i = sum(sp.diff(zb[i], y[j]) * ydot[j] for j in range(3)) + sp.diff(zb[i], t)
        # zbar_i' must equal -k_i zbar_i - zbar_{i-1} + zbar_{i+1}
        prev = zb[i - 1] if i > 0 else 0
        zb.append(sp.expand(zdot_i + k[i] * zb[i] + prev))
    z3dot = sum(sp.diff(zb[2], y[j]) * ydot[j] for j in range(3)) + sp.diff(zb[2], t)
    v_sym = sp.expand(-k[2] * zb[2] - zb[1] - z3dot)  # v enters z3' with coefficient 1
    delta_sym = [sp.lambdify(t, sp.diff(v_sym, y[j]), "numpy") for j in range(3)]
    times = np.linspace(0.1, 2.0, 7)
    K = 3
    az_jet = np.zeros((K + 1, times.size, 3, 3))
    for i in range(3):
        for j in range(3):
            for m in range(K + 1):
                fn = sp.lambdify(t, sp.diff(az[i, j], t, m), "numpy")
                az_jet[m, :, i, j] = np.broadcast_to(fn(times), times.shape)
    delta, _ = strict_feedback_gains(az_jet, k)
    expected = np.stack([np.broadcast_to(f(times), times.shape) for f in delta_sym], -1)
    assert_allclose(delta, expected, rtol=1e-11, atol=1e-11)


def test_charpoly_jet_against_sympy():
    t = sp.Symbol("t", real=True)
    a = sp.Matrix([[sp.sin(t), 1, 0], [t**2, -1, sp.exp(t)], [0, 2, sp.cos(t)]])
    s = sp.Symbol("s")
    poly = sp.Poly((s * sp.eye(3) - a).det(), s).all_coeffs()[::-1][:3]
    times = np.array([0.3, 1.1])
    K = 2
    a_jet = np.zeros((K + 1, 2, 3, 3))
    for i in range(3):
        for j in range(3):
            for m in range(K + 1):
                a_jet[m, :, i, j] = np.broadcast_to(
                    sp.lambdify(t, sp.diff(a[i, j], t, m))(times), (2,))
    got = charpoly_jet(a_jet)
    for m in range(K + 1):
        for i in range(3):
            want = np.broadcast_to(sp.lambdify(t, sp.diff(poly[i], t, m))(times), (2,))
            assert_allclose(got[m, :, i], want, rtol=1e-12, atol=1e-12)


def test_controller_and_saturation_blocks():
    s = load_scenario("sim1")
    ref = plan_reference(s.coefficients, s.gap, x1_0=s.reference.x1, v1_0=s.reference.v1,
                         duration=1.0)
    ctrl = controller_system(ref, s.controller.gains)
    assert ctrl.input_labels == ["p1", "p2", "v1", "v2"] and ctrl.output_labels == ["u_cmd"]
    t = 0.37
    sched = gain_schedule(ref, s.controller.gains, np.array([t]))
    x = sched.x_ref[0] + np.array([1e-4, -2e-4, 3e-3, 1e-3])
    expected = sched.u_ref[0] + sched.K[0] @ (x - sched.x_ref[0])
    assert_allclose(ctrl.output(t, [], x), [expected], rtol=1e-13)
    assert_allclose(ctrl.output(t, [], sched.x_ref[0]), [sched.u_ref[0]], rtol=1e-13)
    sat = saturation_system(0.2)
    assert_allclose([sat.output(0, [], [u])[0] for u in (-1.0, -0.1, 0.0, 0.15, 0.3)],
                    [-0.2, -0.1, 0.0, 0.15, 0.2])
    assert_allclose(saturation_system(None).output(0, [], [7.0]), [7.0])


def test_bad_arguments_are_input_errors():
    # issue 12: the package's InputError ("key = value: rule"), not a bare ValueError
    from lti_microbots.base.errors import InputError

    s = load_scenario("sim1")
    c = s.coefficients
    fj = s.gap.jet(TIMES[:3], 6)
    a_jet, b_jet = state_matrix_jet(c, fj), input_matrix_jet(c, 7, 3)
    with pytest.raises(InputError, match=r"^last_row = 'charpol': must be 'charpoly', 'zero'"):
        triangular_form(a_jet, b_jet, last_row="charpol")
    az = triangular_form(a_jet, b_jet).az_jet
    with pytest.raises(InputError, match=r"^gains = \[1\.0, 2\.0\]: must be 4 gains"):
        strict_feedback_gains(az, [1.0, 2.0])
    with pytest.raises(InputError, match=r"^order\(az_jet\) = 1: must be >= n - 1 = 3"):
        strict_feedback_gains(az[:2], [1.0, 2.0, 3.0, 4.0])
    with pytest.raises(InputError, match=r"^order\(a\) = 0: must be >= 1"):
        jets.derivative(np.ones((1, 3)))
    with pytest.raises(InputError, match=r"^k = 3: must be <= order\(a\) = 1"):
        jets.truncate(np.ones((2, 3)), 3)
