"""Tests of lti_microbots.ltv.gramians: finite-horizon Gramians and minimum-energy steering."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import control
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from numpy.testing import assert_allclose

from lti_microbots.base.errors import ComputationError, InputError
from lti_microbots.ltv.gramians import (
    GramianResult,
    SingularGramianError,
    controllability_gramian,
    observability_gramian,
    sliding_gramian,
)
from lti_microbots.ltv.steering import minimum_energy_input
from lti_microbots.ltv.system import LTVSystem

A_STABLE = np.array([[-1.0, 2.0, 0.0], [0.0, -2.0, 1.0], [0.5, 0.0, -3.0]])
B_STABLE = np.array([[0.0, 1.0], [1.0, 0.0], [1.0, 1.0]])
C_STABLE = np.array([[1.0, 0.0, 1.0]])


def tv_A(t):
    return np.array([[0.0, 1.0], [-(1.0 + 0.5 * np.sin(2 * t)), -0.2]])


def tv_B(t):
    return np.array([[0.0], [1.0 + 0.3 * np.cos(t)]])


TV = LTVSystem(tv_A, tv_B, name="tv")
DATA = Path(__file__).parent / "data"


def rel(a, b):
    return np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b)


def reachability_by_quadrature(sys, t0, t1, nodes=120):
    """Independent W_r: Gauss-Legendre over s of Phi(t1, s) B B^T Phi(t1, s)^T.

    Phi(t1, s) = Phi(s, t1)^-1 with Phi(s, t1) from one backward integration.
    """
    x, w = np.polynomial.legendre.leggauss(nodes)
    s = 0.5 * (t1 - t0) * x + 0.5 * (t1 + t0)
    G = np.linalg.solve(sys.transition_matrix(t1, s, rtol=1e-13), sys.B(s))  # Phi(t1, s) B(s)
    return 0.5 * (t1 - t0) * np.einsum("k,kim,kjm->ij", w, G, G)


# ----------------------------------------------------------------------------
# Constant systems against independent answers
# ----------------------------------------------------------------------------


def test_long_horizon_approaches_lyapunov_solution():
    sys = LTVSystem(A_STABLE, B_STABLE, C_STABLE)
    W_inf = scipy.linalg.solve_continuous_lyapunov(A_STABLE, -B_STABLE @ B_STABLE.T)
    res = controllability_gramian(sys, 0.0, 40.0)
    assert isinstance(res, GramianResult) and res.kind == "reachability"
    assert rel(res.W, W_inf) < 1e-9
    assert_allclose(res.eigenvalues, np.linalg.eigvalsh(W_inf), rtol=1e-8)
    assert np.all(np.diff(res.eigenvalues) >= 0)
    assert_allclose(res.condition_number, res.eigenvalues[-1] / res.eigenvalues[0])
    assert not res.W.flags.writeable
    M_inf = scipy.linalg.solve_continuous_lyapunov(A_STABLE.T, -C_STABLE.T @ C_STABLE)
    assert rel(observability_gramian(sys, 0.0, 40.0).W, M_inf) < 1e-9
    # a control.StateSpace is accepted as is
    ss = control.ss(A_STABLE, B_STABLE, C_STABLE, 0)
    assert rel(controllability_gramian(ss, 0.0, 40.0).W, W_inf) < 1e-9


def test_finite_horizon_constant_against_expm_quadrature():
    A, B, C = A_STABLE + 0.8 * np.eye(3), B_STABLE, C_STABLE  # not stable: finite horizon only
    sys = LTVSystem(A, B, C)
    t0, t1 = 0.5, 2.5
    T = t1 - t0
    opts = {"epsabs": 0.0, "epsrel": 1e-13}

    def reach(s):
        G = scipy.linalg.expm(A * (T - s)) @ B
        return G @ G.T

    def ctrb(s):
        G = scipy.linalg.expm(-A * s) @ B
        return G @ G.T

    def obsv(s):
        G = C @ scipy.linalg.expm(A * s)
        return G.T @ G

    W_r = scipy.integrate.quad_vec(reach, 0.0, T, **opts)[0]
    W_c = scipy.integrate.quad_vec(ctrb, 0.0, T, **opts)[0]
    M_o = scipy.integrate.quad_vec(obsv, 0.0, T, **opts)[0]
    E = scipy.linalg.expm(A * T)
    assert rel(controllability_gramian(sys, t0, t1).W, W_r) < 1e-9
    assert rel(controllability_gramian(sys, t0, t1, kind="controllability").W, W_c) < 1e-9
    assert rel(observability_gramian(sys, t0, t1).W, M_o) < 1e-9
    M_r = observability_gramian(sys, t0, t1, kind="reconstructibility").W
    Einv = np.linalg.inv(E)
    assert rel(M_r, Einv.T @ M_o @ Einv) < 1e-9


# ----------------------------------------------------------------------------
# Time-varying system
# ----------------------------------------------------------------------------


def test_time_varying_gramian_against_quadrature():
    W_q = reachability_by_quadrature(TV, 0.0, 3.0)
    res = controllability_gramian(TV, 0.0, 3.0)
    assert rel(res.W, W_q) < 1e-9
    phi = TV.transition_matrix(0.0, 3.0)
    W_c = controllability_gramian(TV, 0.0, 3.0, kind="controllability").W
    assert rel(W_c, np.linalg.inv(phi) @ W_q @ np.linalg.inv(phi).T) < 1e-9


def test_minimum_energy_input_steers_and_has_minimum_energy():
    t0, t1 = 0.0, 3.0
    x0, x1 = np.array([1.0, 0.0]), np.array([0.2, -0.5])
    u = minimum_energy_input(TV, t0, t1, x0, x1)
    # arrival
    sim = TV.simulate(np.array([t0, 1.0, t1]), x0, u, rtol=1e-11, atol=1e-14)
    assert np.linalg.norm(sim.states[:, -1] - x1) <= 1e-7 * np.linalg.norm(x1)
    # energy: quadrature of |u|^2 against (x1 - Phi x0)^T W^-1 (x1 - Phi x0)
    phi = TV.transition_matrix(t0, t1)
    W = controllability_gramian(TV, t0, t1).W
    d = x1 - phi @ x0
    formula = d @ np.linalg.solve(W, d)
    quad = scipy.integrate.quad_vec(lambda s: np.sum(u(s) ** 2), t0, t1, epsrel=1e-12)[0]
    assert_allclose(u.energy, formula, rtol=1e-9)
    assert_allclose(quad, formula, rtol=1e-8)
    # the input itself against B^T Phi(t1, t)^T W^-1 d with independent transition matrices
    eta = np.linalg.solve(W, d)
    for t in (0.0, 0.7, 2.2, 3.0):
        expected = TV.B(t).T @ TV.transition_matrix(t, t1).T @ eta
        assert_allclose(u(t), expected, rtol=1e-8, atol=1e-10)
    # vectorised, zero outside the horizon
    ts = np.array([-0.5, 0.7, 2.2, 3.5])
    us = u(ts)
    assert us.shape == (4, 1)
    assert_allclose(us[1:3, 0], [u(0.7)[0], u(2.2)[0]], rtol=1e-14)
    assert us[0, 0] == 0.0 and us[3, 0] == 0.0
    # scaling changes the numerics, not the input
    u_s = minimum_energy_input(TV, t0, t1, x0, x1, scaling=[1e-3, 2.0])
    assert_allclose(u_s(ts), us, rtol=1e-8, atol=1e-10)
    assert_allclose(u_s.energy, u.energy, rtol=1e-9)


def test_sliding_gramian_matches_direct():
    grid = np.linspace(0.0, 6.0, 25)
    h = 1.5
    sl = sliding_gramian(TV, grid, window=h)
    assert_allclose(sl.t, grid[grid <= 4.5 + 1e-12])
    n_w = sl.t.size
    assert sl.W.shape == (n_w, 2, 2) and sl.eigenvalues.shape == (n_w, 2)
    assert sl.condition_numbers.shape == (n_w,) and sl.resolved.shape == (n_w, 2)
    assert sl.passes == 2 * n_w
    for i in (0, 5, n_w - 1):
        direct = controllability_gramian(TV, sl.t[i], sl.t[i] + h)
        assert rel(sl.W[i], direct.W) < 1e-12
        assert rel(direct.W, reachability_by_quadrature(TV, sl.t[i], sl.t[i] + h)) < 1e-9
        assert_allclose(sl.condition_numbers[i], direct.condition_number, rtol=1e-12)
    slc = sliding_gramian(TV, grid, window=h, kind="controllability")
    for i in (2, n_w - 1):
        direct = controllability_gramian(TV, sl.t[i], sl.t[i] + h, kind="controllability")
        assert rel(slc.W[i], direct.W) < 1e-12
    # t_grid as the list of window starts
    starts = np.linspace(0.0, 4.0, 9)
    sl_s = sliding_gramian(TV, starts, window=h, t_end=starts[-1] + h)
    assert_allclose(sl_s.t, starts)
    assert rel(sl_s.W[-1], controllability_gramian(TV, 4.0, 4.0 + h).W) < 1e-12


def test_sliding_gramian_window_by_position_still_works_and_warns():
    # window became keyword-only (a751ff3); the old call sliding_gramian(sys, t_grid, h) works,
    # with a DeprecationWarning that names the keyword, and gives the same result
    grid = np.linspace(0.0, 2.0, 5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the keyword form does not warn
        new = sliding_gramian(TV, grid, window=1.0)
    with pytest.warns(DeprecationWarning, match="window.*keyword-only"):
        old = sliding_gramian(TV, grid, 1.0)
    assert np.array_equal(old.t, new.t) and np.array_equal(old.W, new.W)
    with pytest.raises(TypeError, match="multiple values for argument 'window'"):
        sliding_gramian(TV, grid, 1.0, window=1.0)
    with pytest.raises(TypeError, match="positional arguments"):
        sliding_gramian(TV, grid, 1.0, "reachability")
    with pytest.raises(TypeError, match="'window'"):
        sliding_gramian(TV, grid)


def test_uncontrollable_system_is_refused():
    sys = LTVSystem(np.diag([-1.0, -2.0]), [[1.0], [0.0]])
    res = controllability_gramian(sys, 0.0, 2.0)
    assert np.all(res.eigenvalues >= 0.0)
    assert res.resolved.tolist() == [False, True]
    assert res.condition_number is None and res.resolved_eigenvalues[0] is None
    assert res.condition_at_least > 1e14 and math.isfinite(res.condition_at_least)
    assert res.condition_text().startswith("not resolved (at least")
    with pytest.raises(SingularGramianError, match="not controllable") as info:
        minimum_energy_input(sys, 0.0, 2.0, [1.0, 1.0], [0.0, 0.0])
    assert isinstance(info.value, ComputationError)  # a failed computation, partial kept
    assert info.value.partial is info.value.result
    assert info.value.result.condition_number is None
    # time-varying but never reaching the second state
    tv = LTVSystem(lambda t: np.diag([np.sin(t), -1.0]), lambda t: [[1.0 + t], [0.0]])
    with pytest.raises(SingularGramianError, match="not resolved"):
        minimum_energy_input(tv, 0.0, 1.0, [0.0, 0.0], [1.0, 1.0])


ROT = [[0.0, 1.0], [-1.0, 0.0]]


def test_steering_module_is_the_home_of_minimum_energy_input():
    from lti_microbots.ltv import steering

    assert steering.minimum_energy_input is minimum_energy_input


def test_rotation_with_co_rotating_input_is_exactly_uncontrollable_and_refused():
    # Phi(t1, s) B(s) = R(t1) [1, 0]^T for every s: rank one, exactly
    sys = LTVSystem(ROT, lambda t: [[np.cos(t)], [-np.sin(t)]], states=2, inputs=1)
    g = controllability_gramian(sys, 0.0, 2.0)
    assert g.eigenvalues[-1] == pytest.approx(2.0, rel=1e-9)  # int_0^2 1 ds
    assert not g.resolved[0] and g.resolved[1]
    assert g.eigenvalues[0] >= 0.0 and g.condition_number is None
    with pytest.raises(SingularGramianError, match="not resolved"):
        minimum_energy_input(sys, 0.0, 2.0, [1.0, 0.0], [0.0, 1.0])
    with pytest.raises(SingularGramianError):  # also with a looser tolerance
        minimum_energy_input(sys, 0.0, 2.0, [1.0, 0.0], [0.0, 1.0], rtol=1e-6)


def test_rotation_with_counter_rotating_input_matches_closed_form():
    # Phi(t1, s) B(s) = R(t1) [cos 2s, sin 2s]^T: W = R(t1) K R(t1)^T with K in closed form
    t1 = 2.0
    sys = LTVSystem(ROT, lambda t: [[np.cos(t)], [np.sin(t)]], states=2, inputs=1)
    K = np.array([[1 + np.sin(8) / 8, (1 - np.cos(8)) / 8],
                  [(1 - np.cos(8)) / 8, 1 - np.sin(8) / 8]])
    R = np.array([[np.cos(t1), np.sin(t1)], [-np.sin(t1), np.cos(t1)]])
    W = R @ K @ R.T
    g = controllability_gramian(sys, 0.0, t1)
    assert rel(g.W, W) < 1e-9
    exact = np.linalg.eigvalsh(W)
    assert np.all(np.abs(g.eigenvalues - exact) <= g.eigenvalue_error)  # the bound holds
    assert g.all_resolved and g.digits > 8
    x0, x1 = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    u = minimum_energy_input(sys, 0.0, t1, x0, x1)
    # energy of the returned input, by an independent quadrature
    quad = scipy.integrate.quad_vec(lambda s: np.sum(u(s) ** 2), 0.0, t1, epsrel=1e-12)[0]
    assert_allclose(u.energy, quad, rtol=1e-9)
    d = x1 - R @ x0
    assert_allclose(u.energy, d @ np.linalg.solve(W, d), rtol=1e-8)
    assert_allclose(u.energy_formula, u.energy, rtol=1e-8)
    # terminal miss: reported from solve_ivp, and true (independent simulation)
    sim = sys.simulate(np.array([0.0, t1]), x0, u, rtol=1e-12, atol=1e-14)
    assert np.linalg.norm(sim.states[:, -1] - x1) < 1e-8
    assert u.terminal_miss < 1e-8 and u.warnings == ()
    assert_allclose(u.terminal_state, sim.states[:, -1], atol=1e-8)


def test_error_bounds_cover_the_actual_error_at_loose_tolerance():
    W_q = reachability_by_quadrature(TV, 0.0, 3.0)
    exact = np.linalg.eigvalsh(W_q)
    for rtol in (1e-5, 1e-7):
        g = controllability_gramian(TV, 0.0, 3.0, rtol=rtol)
        assert np.all(np.abs(g.eigenvalues - exact) <= g.eigenvalue_error)
        assert g.digits < -np.log10(rtol) + 2  # never claims more than rtol allows
    m = observability_gramian(TV, 0.0, 3.0, rtol=1e-6)
    m_ref = observability_gramian(TV, 0.0, 3.0, rtol=1e-12)
    assert np.all(np.abs(m.eigenvalues - m_ref.eigenvalues) <= m.eigenvalue_error)


def test_blood_design_gramian_is_psd_and_its_verdicts_agree():
    """The issue-10 design (radii 0.25 and 0.30 mm in blood): once -1.4e9 and 'well resolved'."""
    from lti_microbots import load_scenario
    from lti_microbots.ltv.linearization import linearize_reference
    from lti_microbots.reports.controllability import (
        cross_check_agreement,
        gramian_json,
        plan_scenario,
    )

    ref = plan_scenario(load_scenario(str(DATA / "blood_030.toml")))
    sys = linearize_reference(ref)
    runs = [controllability_gramian(sys, 0.0, ref.duration, rtol=rtol, ivp_method=m)
            for m, rtol in (("LSODA", 1e-12), ("DOP853", 1e-10), ("DOP853", 1e-12),
                            ("DOP853", 1e-6))]
    for g in runs:
        assert np.all(g.eigenvalues >= 0.0)
        d = gramian_json(g)
        assert all(v is None or v >= 0 for v in d["eigenvalues"])
        assert (d["condition_number"] is None) == (not g.all_resolved)
        assert math.isfinite(d["condition_at_least"]) and d["condition_at_least"] >= 1.0
    # DOP853 at 1e-10 once gave a negative eigenvalue; now every run resolves the spectrum
    # (condition ~3e14) except the deliberately loose one, which bounds it from above
    assert all(g.all_resolved for g in runs[:3])
    loose = runs[3]
    assert not loose.resolved[0] and loose.condition_number is None
    assert loose.condition_at_least <= runs[0].condition_number
    jsons = [gramian_json(g) for g in runs]
    for d in jsons:  # every pair of eigenvalue intervals overlaps
        assert cross_check_agreement(d, jsons) == []
    errors = [g.eigenvalue_error[0] for g in runs]
    assert errors[1] > errors[2] and errors[3] > errors[1]  # looser tolerance, wider bound


def test_scaling_transforms_as_documented():
    s = np.array([1e-3, 2.0])
    W = controllability_gramian(TV, 0.0, 2.0).W
    W_s = controllability_gramian(TV, 0.0, 2.0, scaling=s)
    assert_allclose(W_s.scaling, s)
    assert rel(W_s.W, W / np.outer(s, s)) < 1e-9  # S^-1 W S^-1
    uniform = controllability_gramian(TV, 0.0, 2.0, scaling=[1e-3, 1e-3])
    plain = controllability_gramian(TV, 0.0, 2.0)
    assert_allclose(uniform.eigenvalues, plain.eigenvalues * 1e6, rtol=1e-9)
    assert_allclose(uniform.condition_number, plain.condition_number, rtol=1e-8)
    W_c = controllability_gramian(TV, 0.0, 2.0, kind="controllability").W
    W_cs = controllability_gramian(TV, 0.0, 2.0, kind="controllability", scaling=s).W
    assert rel(W_cs, W_c / np.outer(s, s)) < 1e-9
    M = observability_gramian(TV, 0.0, 2.0).W
    M_s = observability_gramian(TV, 0.0, 2.0, scaling=s).W
    assert rel(M_s, M * np.outer(s, s)) < 1e-9  # S M S
    sl = sliding_gramian(TV, np.linspace(0, 2, 5), window=1.0, scaling=s)
    assert rel(sl.W[0], controllability_gramian(TV, 0.0, 1.0, scaling=s).W) < 1e-12


def test_implicit_integrator_for_stiff_systems():
    A = np.array([[0.0, 1.0], [-20.0, -400.0]])
    B = np.array([[0.0], [1.0]])
    sys = LTVSystem(lambda t: A * (1 + 0.2 * np.sin(t)), B)
    ref = controllability_gramian(sys, 0.0, 1.0)
    for method in ("Radau", "BDF"):
        res = controllability_gramian(sys, 0.0, 1.0, ivp_method=method)
        assert rel(res.W, ref.W) < 1e-7
    M = observability_gramian(sys, 0.0, 1.0)
    assert rel(observability_gramian(sys, 0.0, 1.0, ivp_method="Radau").W, M.W) < 1e-7


def test_bad_arguments():
    with pytest.raises(InputError, match="t1"):
        controllability_gramian(TV, 1.0, 1.0)
    with pytest.raises(InputError, match="scaling"):
        controllability_gramian(TV, 0.0, 1.0, scaling=[1.0, -1.0])
    with pytest.raises(InputError, match="kind"):
        controllability_gramian(TV, 0.0, 1.0, kind="observability")
    with pytest.raises(InputError, match="window"):
        sliding_gramian(TV, np.linspace(0, 1, 5), window=2.0)


# ----------------------------------------------------------------------------
# Inside python-control
# ----------------------------------------------------------------------------


def test_closed_loop_interconnect_matches_ltv_simulation():
    K = np.array([[1.5, 0.8]])
    plant = LTVSystem(
        tv_A, tv_B, inputs=["u"], outputs=["y0", "y1"], states=["p", "v"], name="plant"
    )
    gain = control.ss(
        np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), -K,
        inputs=["y0", "y1"], outputs=["u"], name="gain",
    )  # fmt: skip
    cl = control.interconnect([plant, gain], inputs=[], outputs=["y0", "y1"], name="cl")
    assert cl.nstates == 2 and cl.ninputs == 0
    t = np.linspace(0.0, 5.0, 51)
    x0 = [1.0, -0.5]
    resp = control.input_output_response(
        cl, t, 0.0, x0, solve_ivp_method="DOP853",
        solve_ivp_kwargs={"rtol": 1e-12, "atol": 1e-14},
    )  # fmt: skip
    closed = LTVSystem(lambda s: tv_A(s) - tv_B(s) @ K, tv_B)
    mine = closed.simulate(t, x0, rtol=1e-12, atol=1e-14)
    assert np.max(np.abs(resp.states - mine.states)) <= 1e-8 * np.max(np.abs(mine.states))
    assert_allclose(resp.outputs, mine.states, rtol=1e-8, atol=1e-10)


def test_observability_of_the_blood_design_is_never_negative_nor_infinite():
    from lti_microbots import load_scenario
    from lti_microbots.estimation.measurement import measurement_model
    from lti_microbots.estimation.observability import analyze_observability
    from lti_microbots.reports.controllability import plan_scenario
    from lti_microbots.reports.observability import observability_dict

    ref = plan_scenario(load_scenario(str(DATA / "blood_030.toml")))
    models = [measurement_model(m, 1e-4) for m in ("full", "single")]
    res = analyze_observability(ref, models, sample_time=1e-3, points=11, windows=2)
    d = observability_dict(res)
    json.dumps(d, allow_nan=False)
    for name, e in d["models"].items():
        g = res.models[name].gramian
        assert np.all(g.eigenvalues >= 0.0)
        assert all(v is None or v >= 0 for v in e["gramian"]["eigenvalues"])
        # every unresolved eigenvalue or bound comes with a warning naming the model
        unresolved = (not g.all_resolved) or any(v is None for v in e["crlb_x0"])
        assert bool(e["warnings"]) == unresolved
        assert all(f"'{name}'" in w for w in e["warnings"])
    full = d["models"]["full"]
    # full state measured with std 1e-4: the bound is finite, resolved and <= the noise std
    assert all(v is not None and 0 < v <= 1e-4 for v in full["crlb_x0"])
    for lo, hi in full["crlb_x0_bounds"]:
        assert lo <= hi < np.inf


def test_controllability_cli_json_of_the_blood_design(capsys):
    """Contract section 4: gramian.eigenvalues never negative, null where not resolved."""
    from lti_microbots.cli.entry import main

    code = main(["controllability", str(DATA / "blood_030.toml"), "--json", "--points", "3"])
    out, err = capsys.readouterr()
    assert code == 0 and err == ""
    d = json.loads(out, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    g = d["gramian"]
    assert len(g["eigenvalues"]) == 4
    assert all(v is None or v >= 0 for v in g["eigenvalues"])
    assert all(v >= 0 for v in g["eigenvalues_computed"])
    assert [v is not None for v in g["eigenvalues"]] == g["resolved"]
    assert (g["condition_number"] is None) == (not all(g["resolved"]))
    assert g["condition_at_least"] >= 1.0
    # the verdict sentence follows from the same figure
    assert ("is controllable" in d["gramian_verdict"]) == all(g["resolved"])
