"""Proposition 1 along a reference (lti_microbots.ltv.controllability) against hand derivations.

* det Gamma from the Silverman-Meadows recursion against the closed form (13)
  (and against hand formulas where (13) simplifies: a1 = a2, alpha1 = alpha2);
* C1, C2, C3 and their reasons; the critical gap of (9) and what it does;
* the far-apart case e1 = e2 = 0: the matrix (10), its rank, the lost
  direction and the limit (12) of a simulated closed loop;
* the Gramians of the LTV block: minimum-energy steering, scaling.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from lti_microbots.base.errors import ComputationError, InputError
from lti_microbots.ltv.controllability import (
    analyze_controllability,
    check_conditions,
    critical_gaps,
    det_gamma_closed_form,
    far_apart_analysis,
    gamma_along,
    place_controllable,
)
from lti_microbots.ltv.gramians import controllability_gramian
from lti_microbots.ltv.linearization import linearize_reference
from lti_microbots.ltv.steering import minimum_energy_input
from lti_microbots.model.parameters import Coefficients
from lti_microbots.numerics.expressions import TimeFunction
from lti_microbots.planning.trajectory import Reference, plan_reference
from lti_microbots.reports.controllability import controllability_dict, plan_scenario
from lti_microbots.scenario.load import load_scenario

E = (3.0e-8, 1.6e-8)  # interaction coefficients of the size of sim1's [m^5/s^2]
WAVY = "1e-2*(1 + 0.2*sin(2*t))"  # a gap with f' != 0 [m]


def hand_chi(a, alpha, e):
    """chi1..chi4 of Proposition 1 written out again (not the package's)."""
    return (alpha[1] * e[0] + alpha[0] * e[1], alpha[0] * alpha[1] * (a[0] - a[1]),
            alpha[0] - alpha[1], alpha[1] * a[0] - alpha[0] * a[1])


def reference_for(c, text, duration=2.0, v1=-0.03):
    gap = TimeFunction.from_text(text, c.constants())
    return plan_reference(c, gap, x1_0=5e-3, v1_0=None if c.same_sensitivity else v1,
                          duration=duration)


@pytest.fixture(scope="module")
def planned(sim_references):
    """The Lemma 1 references of sim1 and sim2 (conftest: planned once per session)."""
    return sim_references


# ----------------------------------------------------------------------------
# det Gamma: Silverman-Meadows against (13)
# ----------------------------------------------------------------------------


def _det_pair(ref, n=201):
    t = np.linspace(0.0, ref.duration, n)
    det = np.linalg.det(gamma_along(ref, t))
    return t, det, det_gamma_closed_form(ref.coefficients, ref.gap.jet(t, 1))


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_det_numeric_matches_closed_form_13_on_the_paper_scenarios(planned, name):
    _, det, cf = _det_pair(planned[name])
    assert np.max(np.abs(det - cf) / np.abs(cf)) < 1e-8
    assert np.all(np.abs(cf) > 0)


def test_det_with_equal_drag_chi2_zero():
    """a1 = a2: chi2 = 0 and (13) reduces to det = -16 chi1^2 chi3^2 / f^10."""
    c = Coefficients(a=(200.0, 200.0), alpha=(150.0, 165.0), e=E)
    assert c.chi2 == 0.0
    ref = reference_for(c, WAVY)
    t, det, cf = _det_pair(ref)
    chi1, _, chi3, _ = hand_chi(c.a, c.alpha, c.e)
    f = ref.gap(t)
    assert_allclose(cf, -16 * chi1**2 * chi3**2 / f**10, rtol=1e-13)
    assert np.max(np.abs(det - cf) / np.abs(cf)) < 1e-8
    assert critical_gaps(c) == []  # (9) with f' = 0 would need 4 chi1 chi3^2 = 0


def test_det_with_equal_sensitivity_chi3_zero():
    """alpha1 = alpha2: chi3 = 0 and (13) reduces to det = 4 chi1 chi2 chi4 / f^5."""
    c = Coefficients(a=(250.0, 180.0), alpha=(155.0, 155.0), e=E)
    assert c.same_sensitivity and c.chi3 == 0.0
    ref = reference_for(c, WAVY)
    t, det, cf = _det_pair(ref)
    chi1, chi2, _, chi4 = hand_chi(c.a, c.alpha, c.e)
    assert_allclose(cf, 4 * chi1 * chi2 * chi4 / ref.gap(t) ** 5, rtol=1e-13)
    assert np.max(np.abs(det - cf) / np.abs(cf)) < 1e-8
    assert critical_gaps(c) == []


def test_gamma_columns_match_the_paper():
    """Gamma_0, Gamma_1 as in (10); Gamma_2 and Gamma_3 as printed in the proof of C2."""
    c = Coefficients(a=(250.0, 180.0), alpha=(150.0, 165.0), e=E)
    ref = reference_for(c, WAVY)
    t = np.array([0.3, 1.1])
    G = gamma_along(ref, t)
    (a1, a2), (al1, al2), (e1, e2) = c.a, c.alpha, c.e
    _, _, chi3, chi4 = hand_chi(c.a, c.alpha, c.e)
    f, fd = ref.gap.jet(t, 1)
    g = 4 / f**5
    assert_allclose(G[:, :, 0], np.broadcast_to([0, 0, al1, al2], (2, 4)), rtol=0)
    assert_allclose(G[:, :, 1], np.broadcast_to([al1, al2, -al1 * a1, -al2 * a2], (2, 4)))
    col2 = np.stack([-al1 * a1 + 0 * f, -al2 * a2 + 0 * f, al1 * a1**2 + e1 * chi3 * g,
                     al2 * a2**2 - e2 * chi3 * g], axis=-1)
    assert_allclose(G[:, :, 2], col2, rtol=1e-12)
    col3 = np.stack([
        al1 * a1**2 + e1 * chi3 * g,
        al2 * a2**2 - e2 * chi3 * g,
        4 * e1 * (5 * chi3 * fd / f**6 - ((2 * a1 + a2) * chi3 + chi4) / f**5) - al1 * a1**3,
        4 * e2 * (((a1 + 2 * a2) * chi3 + chi4) / f**5 - 5 * chi3 * fd / f**6) - al2 * a2**3,
    ], axis=-1)
    assert_allclose(G[:, :, 3], col3, rtol=1e-10)


# ----------------------------------------------------------------------------
# Conditions C1, C2, C3
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_paper_scenarios_satisfy_proposition_1(planned, name):
    ref = planned[name]
    t = np.linspace(0.0, ref.duration, 101)
    cond = check_conditions(ref.coefficients, ref.gap, t)
    assert cond.all and set(cond.satisfied) == {"C1", "C2", "C3"}
    assert "a1 != a2" in cond.reasons["C2"]


def identical_robots(text, duration):
    """Identical robots have no Lemma 1 reference; (8) only needs the gap: a bare Reference."""
    c = Coefficients(a=(200.0, 200.0), alpha=(150.0, 150.0), e=E)
    gap = TimeFunction.from_text(text, c.constants())
    with pytest.raises(InputError, match="identical robots.*chi3 = chi4 = 0"):
        plan_reference(c, gap, x1_0=5e-3, v1_0=None, duration=duration)
    return c, Reference(c, gap, duration, 5e-3, 0.0)


def test_identical_robots_fail_c2_with_a_reason_naming_the_equalities():
    c, ref = identical_robots(WAVY, 2.0)
    t = np.linspace(0.0, ref.duration, 51)
    det = np.linalg.det(gamma_along(ref, t))
    cond = check_conditions(c, ref.gap, t, det=det, gamma=gamma_along(ref, t))
    assert not cond.satisfied["C2"] and cond.satisfied["C1"]
    why = cond.reasons["C2"]
    assert "a1 = a2 = 200" in why and "alpha1 = alpha2 = 150" in why
    assert "chi2 = chi3 = chi4 = 0" in why
    assert not cond.satisfied["C3"]  # det Gamma = 0 everywhere
    assert critical_gaps(c) == "all"


def test_critical_gap_of_sim1_by_hand():
    """(9) with f' = 0: chi2 chi4 f^5 = 4 chi1 chi3^2, f* = (4 chi1 chi3^2/(chi2 chi4))^(1/5)."""
    c = load_scenario("sim1").coefficients
    chi1, chi2, chi3, chi4 = hand_chi(c.a, c.alpha, c.e)
    fstar = (4 * chi1 * chi3**2 / (chi2 * chi4)) ** 0.2
    assert fstar == pytest.approx(2.68e-3, abs=0.01e-3)
    (got,) = critical_gaps(c)
    assert got == pytest.approx(fstar, rel=1e-14)
    # it solves (9) with f' = 0: the terms cancel
    terms = np.array([5 * chi2 * chi3 * 0.0 * got**4, -chi2 * chi4 * got**5, 4 * chi1 * chi3**2])
    assert abs(terms.sum()) < 1e-12 * np.max(np.abs(terms))
    assert critical_gaps(load_scenario("sim2").coefficients) == []  # chi3 = 0


def test_det_gamma_vanishes_for_the_constant_critical_gap():
    c = load_scenario("sim1").coefficients
    (fstar,) = critical_gaps(c)
    ref = reference_for(c, repr(fstar), duration=1.0)
    t = np.linspace(0.0, 1.0, 11)
    gamma = gamma_along(ref, t)
    det = np.linalg.det(gamma)
    cond = check_conditions(c, ref.gap, t, det=det, gamma=gamma)
    assert not cond.satisfied["C3"] and "solves (9)" in cond.reasons["C3"]
    # relative to a nearby gap, det is zero to rounding
    other = reference_for(c, repr(1.05 * fstar), duration=1.0)
    det_other = np.linalg.det(gamma_along(other, t))
    assert np.max(np.abs(det)) < 1e-9 * np.min(np.abs(det_other))
    assert check_conditions(c, other.gap, t, det=det_other).satisfied["C3"]
    # C3 is a per-time property: a gap crossing f* fails at the crossing only
    crossing = reference_for(c, f"{fstar!r}*(1 + 0.5*(t - 0.5))", duration=1.0)
    tc = np.linspace(0.0, 1.0, 101)
    res = check_conditions(c, crossing.gap, tc)
    assert not res.satisfied["C3"]
    assert "t = 0.5" in res.reasons["C3"] or "t = 0.49" in res.reasons["C3"]


def test_a_critical_gap_makes_the_gramian_overflow_cleanly():
    """At f = f* (2.7 mm) the relative mode grows like exp(1050 t): refused, not hung."""
    c = load_scenario("sim1").coefficients
    (fstar,) = critical_gaps(c)
    ref = reference_for(c, repr(fstar), duration=1.0)
    with pytest.raises(ComputationError, match="overflows double precision"):
        analyze_controllability(ref, 5, sliding_points=2)


# ----------------------------------------------------------------------------
# Far apart: e1 = e2 = 0
# ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def far():
    c = Coefficients(a=(255.0, 175.0), alpha=(151.0, 163.0), e=(0.0, 0.0))
    return c, far_apart_analysis(c)


def test_far_apart_matrix_10_has_rank_3(far):
    c, fa = far
    (a1, a2), (al1, al2) = c.a, c.alpha
    paper_10 = np.array([[0, al1, -al1 * a1, al1 * a1**2],
                         [0, al2, -al2 * a2, al2 * a2**2],
                         [al1, -al1 * a1, al1 * a1**2, -al1 * a1**3],
                         [al2, -al2 * a2, al2 * a2**2, -al2 * a2**3]])
    assert_allclose(fa.gamma, paper_10, rtol=1e-14)
    assert fa.rank == 3
    # the lost direction: w^T Gamma = 0, w^T A = 0, w^T B = 0 (w^T x is conserved)
    w = fa.uncontrollable
    assert_allclose(w @ fa.gamma, 0, atol=1e-15 * np.abs(fa.gamma).max())
    assert_allclose(w @ fa.A, 0, atol=1e-15 * np.abs(fa.A).max())
    assert_allclose(w @ fa.B, 0, atol=1e-15 * np.abs(fa.B).max())
    hand = np.array([a1 * al2, -a2 * al1, al2, -al1])
    assert_allclose(np.abs(w), np.abs(hand) / np.linalg.norm(hand), rtol=1e-14)
    ref = reference_for(c, "12e-3", duration=1.0)
    cond = check_conditions(c, ref.gap, np.linspace(0, 1, 11))
    assert not cond.satisfied["C1"] and "e1 = e2 = 0" in cond.reasons["C1"]


def test_far_apart_closed_loop_ends_where_12_says(far):
    c, fa = far
    K = place_controllable(fa.A, fa.B, [-3.0, -4.0, -5.0])
    acl = fa.A - fa.B @ K
    assert_allclose(np.sort(np.linalg.eigvals(acl).real), [-5, -4, -3, 0], atol=1e-8)
    x0 = np.array([1e-3, -2e-3, 5e-3, -1e-3])
    sol = solve_ivp(lambda t, x: acl @ x, (0.0, 15.0), x0, method="DOP853", rtol=1e-12,
                    atol=1e-18, dense_output=True)
    limit = fa.limit_state(K, x0)
    assert_allclose(sol.y[:, -1], limit, rtol=1e-8, atol=1e-12)
    # (12): the velocities vanish, the positions stop on the null line of K
    assert_allclose(limit[2:], 0, atol=1e-10 * np.abs(limit).max())
    assert abs(K[0, :2] @ limit[:2]) < 1e-9 * np.abs(K).max() * np.abs(limit).max()
    # the uncontrollable combination keeps its initial value all along
    w = fa.uncontrollable
    ts = np.linspace(0, 15, 7)
    assert_allclose(w @ sol.sol(ts), w @ x0, rtol=1e-9)


# ----------------------------------------------------------------------------
# Gramians of the two-robot LTV block
# ----------------------------------------------------------------------------


def test_minimum_energy_steering_arrives(planned):
    ref = planned["sim1"]
    sys = linearize_reference(ref)
    x0 = np.array([2e-4, -1e-4, 1e-3, -2e-3])  # [m, m, m/s, m/s] deviation from x_r
    x1 = np.array([1e-4, 3e-4, 0.0, 0.0])
    u = minimum_energy_input(sys, 1.0, 2.0, x0, x1, scaling=[1e-3] * 4, ivp_method="LSODA",
                             rtol=1e-12)
    t = np.linspace(1.0, 2.0, 201)
    got = sys.simulate(t, x0, u=u, ivp_method="LSODA", rtol=1e-12).states[:, -1]
    assert np.max(np.abs(got - x1)) < 1e-7 * np.max(np.abs(x0))
    free = sys.simulate(t, x0, ivp_method="LSODA", rtol=1e-12).states[:, -1]
    assert np.max(np.abs(free - x1)) > 1e-1 * np.max(np.abs(x0))  # it had to be steered
    from scipy.integrate import trapezoid  # np.trapezoid needs numpy 2; pyproject allows 1.26

    fine = np.linspace(1.0, 2.0, 20001)
    assert trapezoid(u(fine)[:, 0] ** 2, fine) == pytest.approx(u.energy, rel=1e-5)


def test_gramian_scaling_transforms_as_documented(planned):
    """W_s = S^-1 W S^-1 for x_s = diag(1/s) x; uniform mm scaling multiplies eigenvalues by 1e6."""
    sys = linearize_reference(planned["sim1"])
    s = np.array([1e-3, 1e-3, 1e-2, 1e-2])
    W = controllability_gramian(sys, 1.0, 2.0, ivp_method="LSODA", rtol=1e-12)
    Ws = controllability_gramian(sys, 1.0, 2.0, ivp_method="LSODA", rtol=1e-12, scaling=s)
    assert_allclose(Ws.W, W.W / np.outer(s, s), rtol=1e-7)
    mm = controllability_gramian(sys, 1.0, 2.0, ivp_method="LSODA", rtol=1e-12,
                                 scaling=[1e-3] * 4)
    assert_allclose(mm.eigenvalues, 1e6 * W.eigenvalues, rtol=1e-7)
    assert mm.condition_number == pytest.approx(W.condition_number, rel=1e-6)


# ----------------------------------------------------------------------------
# analyze_controllability and its JSON
# ----------------------------------------------------------------------------


def test_analysis_of_sim2_and_its_json(planned):
    ref = planned["sim2"]
    res = analyze_controllability(ref, 21, sliding_points=5)
    assert np.all(res.rank == 4)  # det != 0: full rank despite columns spanning 1e8
    d = controllability_dict(res)
    text = json.dumps(d, allow_nan=False)
    assert json.loads(text)["conditions"] == {"C1": True, "C2": True, "C3": True}
    assert len(d["t"]) == len(d["det"]) == len(d["det_closed_form"]) == 21
    assert d["critical_gaps"] == [] and "critical_gaps_all" not in d
    g = d["gramian"]
    assert (g["t0"], g["t1"]) == (0.0, 5.0)
    assert np.all(np.diff(g["eigenvalues"]) > 0) and g["eigenvalues"][0] > 0
    assert g["condition_number"] == pytest.approx(g["eigenvalues"][-1] / g["eigenvalues"][0])
    assert len(d["sliding"]["t"]) == 5 and d["sliding"]["window"] == 0.5


def test_analysis_of_identical_robots_reports_all_critical_gaps():
    _, ref = identical_robots("12e-3", 0.5)
    d = controllability_dict(analyze_controllability(ref, 5, sliding_points=2))
    json.dumps(d, allow_nan=False)
    assert d["critical_gaps"] == [] and d["critical_gaps_all"] is True
    assert "every constant gap" in d["critical_gaps_reason"]
    assert d["conditions"]["C2"] is False and d["conditions"]["C3"] is False


def test_analysis_refusals(planned):
    ref = planned["sim1"]
    with pytest.raises(InputError, match="points"):
        analyze_controllability(ref, 1)
    with pytest.raises(InputError, match="window"):
        analyze_controllability(ref, 5, window=6.0)
    with pytest.raises(InputError, match="window"):
        analyze_controllability(ref, 5, window=0.0)
    one = analyze_controllability(ref, 3, window=5.0)  # a single window = the whole horizon
    assert one.sliding_t.tolist() == [0.0]
    # the one window (rtol 1e-10) and the main Gramian (rtol 1e-13) are the same matrix:
    # their eigenvalues agree within the sum of their stated error bounds
    window, main = one.sliding.windows[0], one.gramian
    assert np.all(np.abs(window.eigenvalues - main.eigenvalues)
                  <= window.eigenvalue_error + main.eigenvalue_error)
    assert np.all(window.eigenvalue_error >= main.eigenvalue_error)


# ----------------------------------------------------------------------------
# controllability answers without a Gramian (issue 12)
# ----------------------------------------------------------------------------


def test_identical_robots_controllability_answers_c2_fails(tmp_path, capsys, sim1_variant):
    """Identical robots: exit 0, 'not controllable, C2 fails'; rank 2 = python-control's ctrb."""
    import control

    from lti_microbots.cli.entry import main
    from lti_microbots.model.plant import jacobian_input, jacobian_state

    path = sim1_variant(tmp_path, "twins", **{
        "radius": "radius = [0.360e-3, 0.360e-3]", "magnetic_ratio": "magnetic_ratio = [0.7, 0.7]",
        "density": "density = [5700.0, 5700.0]", "wall_ratio": "wall_ratio = [0.5034, 0.5034]",
        "name": 'name = "twins"', "expr": 'expr = "12e-3"'})
    assert main(["controllability", str(path), "--json", "--points", "21"]) == 0
    out = capsys.readouterr()
    assert out.err == ""
    d = json.loads(out.out)
    assert d["conditions"] == {"C1": True, "C2": False, "C3": False}
    assert d["controllable"] is False and d["verdict"].startswith("not controllable: C2 fails")
    assert d["gramian"] is None and len(d["t"]) == 21
    # constant gap: (8) is LTI, Gamma is the Kalman matrix up to column signs
    c = load_scenario(path).coefficients
    A = jacobian_state(np.array([6e-3, -6e-3, 0.0, 0.0]), c)
    B = jacobian_input(c)[:, :1]
    assert set(d["rank"]) == {np.linalg.matrix_rank(control.ctrb(A, B))} == {2}
    assert main(["controllability", str(path), "--points", "21"]) == 0
    text = capsys.readouterr().out
    assert "C2: FAILS" in text and "verdict: not controllable: C2 fails" in text


def test_gramian_overflow_still_reports_c1_c3_and_det(tmp_path, capsys, sim1_variant):
    """At the critical gap f* the Gramian overflows: C1-C3 and det Gamma are still printed."""
    from lti_microbots.cli.entry import main
    from lti_microbots.model.plant import jacobian_input, jacobian_state

    c = load_scenario("sim1").coefficients
    (fstar,) = critical_gaps(c)
    other = 1.5 * fstar
    for gap, c3 in ((fstar, False), (other, True)):
        path = sim1_variant(tmp_path, "critical", expr=f'expr = "{gap!r}"',
                             duration="duration = 1.0", stats_window="stats_window = [0.5, 1.0]")
        if not c3:
            assert main(["controllability", str(path), "--json", "--points", "11"]) == 1
            out = capsys.readouterr()
            assert len(out.err.strip().splitlines()) == 1 and "overflows" in out.err
            d = json.loads(out.out)
            assert d["gramian"] is None and "overflows" in d["gramian_error"]
            assert d["conditions"] == {"C1": True, "C2": True, "C3": False}
            assert d["controllable"] is None
            assert "C3 fails" in d["verdict"]
            continue
        ref = plan_scenario(load_scenario(path))
        from lti_microbots.ltv.controllability import pointwise_controllability

        pw = pointwise_controllability(c, ref.gap, np.linspace(0.0, 1.0, 11))
        # constant gap: det Gamma = det of the Kalman matrix (columns B, -AB, A^2 B, -A^3 B)
        A = jacobian_state(np.array([gap, 0.0, 0.0, 0.0]), c)
        B = jacobian_input(c)[:, 0]
        kalman = np.column_stack([B, -A @ B, A @ A @ B, -A @ A @ A @ B])
        assert_allclose(pw.det, np.linalg.det(kalman), rtol=1e-9)
        assert_allclose(pw.det, pw.det_closed_form, rtol=1e-9)
        assert pw.conditions.satisfied["C3"] and set(pw.rank) == {4}
    # the text form on the critical gap
    path = sim1_variant(tmp_path, "critical", expr=f'expr = "{fstar!r}"',
                         duration="duration = 1.0", stats_window="stats_window = [0.5, 1.0]")
    assert main(["controllability", str(path), "--points", "11"]) == 1
    text = capsys.readouterr().out
    assert "C3: FAILS" in text and "C1: holds" in text and "det Gamma" in text


# The import structure (no cycle through trajectory and controllability, the layer
# order) is checked for every module by tests/test_layers.py.


def test_place_controllable_refuses_a_wrong_number_of_poles():
    far = far_apart_analysis(Coefficients(a=(100.0, 200.0), alpha=(3.0, 4.0), e=(0.0, 0.0)))
    with pytest.raises(InputError, match=r"^len\(poles\) = 4: must equal the dimension 3"):
        place_controllable(far.A, far.B, [-1.0, -2.0, -3.0, -4.0])
