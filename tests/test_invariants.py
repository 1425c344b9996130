"""The input-free invariants of the row, each formula against an independent route."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

from lti_microbots.base.errors import InputError
from lti_microbots.model import invariants as inv
from lti_microbots.model import row as rowmod
from lti_microbots.model.parameters import Coefficients
from lti_microbots.scenario.load import load_scenario
from lti_microbots.studies.controllability import plan_scenario

ROWS = {n: load_scenario(f"analysis/scenarios/row{n}.toml").row for n in (3, 4)}


@functools.cache
def _reference(name):
    return plan_scenario(load_scenario(name))


def _sim(name):
    s = load_scenario(name)
    return s, s.coefficients


def _random_row(rng, n):
    a = rng.uniform(100.0, 600.0, n)
    alpha = rng.uniform(100.0, 200.0, n)
    e = rng.uniform(1e-9, 4e-8, (n, n))
    np.fill_diagonal(e, 0.0)
    return rowmod.RowCoefficients(tuple(a), tuple(alpha), tuple(map(tuple, e)),
                                  tuple([5e-4] * (n - 1)))


def _ordered_states(rng, n, count):
    gaps = rng.uniform(3e-3, 20e-3, (count, n - 1))
    p = np.concatenate([np.zeros((count, 1)), -np.cumsum(gaps, axis=1)], axis=1)
    p += rng.uniform(-0.01, 0.01, (count, 1))
    v = rng.uniform(-0.2, 0.2, (count, n))
    return np.concatenate([p, v], axis=1)


def _symbolic_rate():
    """dW/dt of W = q1 - (k1/k2) q2 along (6) with vf, by sympy; and the claimed closed form."""
    p1, p2, v1, v2, u, vf = sp.symbols("p1 p2 v1 v2 u vf", real=True)
    a1, a2, al1, al2, e1, e2 = sp.symbols("a1 a2 alpha1 alpha2 e1 e2", positive=True)
    d = p1 - p2
    f = sp.Matrix([v1, v2, -a1 * (v1 - vf) - e1 / d**4 + al1 * u,
                   -a2 * (v2 - vf) + e2 / d**4 + al2 * u])
    k1, k2 = al1 / a1, al2 / a2
    W = p1 + v1 / a1 - (k1 / k2) * (p2 + v2 / a2)
    rate = (sp.Matrix([W]).jacobian([p1, p2, v1, v2]) * f)[0]
    claimed = -(e1 + e2 * al1 / al2) / (a1 * d**4) + (1 - k1 / k2) * vf
    syms = (p1, p2, v1, v2, u, vf, a1, a2, al1, al2, e1, e2)
    return sp.simplify(rate), claimed, syms, u


def test_pair_rate_derived_symbolically():
    rate, claimed, syms, u = _symbolic_rate()
    assert sp.diff(rate, u) == 0  # the input never enters
    assert sp.simplify(rate - claimed) == 0
    chi1 = syms[9] * syms[10] + syms[8] * syms[11]  # alpha2 e1 + alpha1 e2
    rate_vf0 = rate.subs(syms[5], 0)
    assert sp.simplify(rate_vf0 + chi1 / (syms[6] * syms[9] * (syms[0] - syms[1]) ** 4)) == 0


def test_pair_rate_numeric_matches_sympy():
    rate, _, syms, _ = _symbolic_rate()
    fn = sp.lambdify(syms, rate, "numpy")
    rng = np.random.default_rng(3)
    for name in ("sim1", "sim2"):
        _, c = _sim(name)
        x = _ordered_states(rng, 2, 20)
        for vf in (0.0, 0.013):
            want = fn(*x.T, 0.1, vf, *c.a, *c.alpha, *c.e)
            got_closed = inv.pair_invariant_rate(x, c, vf=vf)
            got_family = inv.invariant_rates(x, c, vf=vf)[:, 0]
            np.testing.assert_allclose(got_closed, want, rtol=1e-12)
            np.testing.assert_allclose(got_family, want, rtol=1e-12)


@pytest.mark.parametrize("name, vf", [("sim1", 0.0), ("sim2", 0.0), ("sim1", 0.02)])
def test_rate_matches_finite_differences_along_a_simulation(name, vf):
    s, c = _sim(name)
    ref = _reference(name)
    x0 = ref.state(0.0)[0] + np.array([2e-4, -1e-4, 0.01, 0.0])
    grid = np.linspace(0.0, 0.6, 121)
    u_r = CubicSpline(grid, ref.input(grid))  # the reference input, cheap to evaluate

    def u(t):  # ... plus an arbitrary wiggle
        return u_r(t) + 0.02 * np.sin(2 * np.pi * 3.0 * t) + 0.01 * np.cos(11.0 * t)

    sol = solve_ivp(lambda t, x: rowmod.dynamics(t, x, u(t), c, vf=vf), (0.0, 0.6), x0,
                    method="DOP853", rtol=1e-13, atol=1e-16, dense_output=True)
    assert sol.success and np.min(rowmod.gaps(sol.y.T)) > c.contact_distance
    h = 2e-3
    for t in np.linspace(0.05, 0.55, 11):
        w = [inv.pair_invariant(sol.sol(t + s * h), c) for s in (-2, -1, 1, 2)]
        fd = (w[0] - 8 * w[1] + 8 * w[2] - w[3]) / (12 * h)  # fourth-order central difference
        rate = inv.pair_invariant_rate(sol.sol(t), c, vf=vf)
        assert fd == pytest.approx(rate, rel=1e-6)


@pytest.mark.parametrize("n", [3, 4])
def test_row_family_is_input_free(n):
    c = ROWS[n]
    fam = inv.input_free_family(c)
    assert fam.basis.shape == (n - 1, n)
    assert np.linalg.matrix_rank(fam.basis) == n - 1
    np.testing.assert_allclose(fam.basis @ fam.k, 0.0, atol=1e-15 * np.max(fam.k))
    rng = np.random.default_rng(n)
    x = _ordered_states(rng, n, 15)
    a = np.array(c.a)
    grad = np.concatenate([fam.basis, fam.basis / a], axis=1)  # d(lambda.q)/dx
    for vf in (0.0, -0.01):
        by_model = [rowmod.dynamics(0.0, x, u, c, vf=vf) @ grad.T for u in (-0.2, 0.0, 0.17)]
        np.testing.assert_allclose(by_model[0], by_model[1], rtol=1e-9, atol=0)
        np.testing.assert_allclose(by_model[2], by_model[1], rtol=1e-9, atol=0)
        np.testing.assert_allclose(inv.invariant_rates(x, c, vf=vf), by_model[1], rtol=1e-9)


def test_two_robot_family_is_the_pair_invariant_up_to_scale():
    for name in ("sim1", "sim2"):
        _, c = _sim(name)
        lam = inv.input_free_family(c).basis[0]
        k = np.array(c.alpha) / np.array(c.a)
        null = np.linalg.svd(k[None, :])[2][1]  # independent: the null space of k by SVD
        assert abs(abs(lam @ null) / np.linalg.norm(lam) - 1.0) < 1e-14
        x = _ordered_states(np.random.default_rng(0), 2, 5)
        np.testing.assert_allclose(inv.invariant_values(x, c)[:, 0], inv.pair_invariant(x, c))


@pytest.mark.parametrize("seed", range(5))
def test_front_tail_member_always_decreases(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 7))
    c = _random_row(rng, n)
    fam = inv.input_free_family(c)
    w = inv.pair_weights(fam.front_tail, c)
    assert np.all(w[np.triu_indices(n, 1)] <= 0)
    x = _ordered_states(rng, n, 50)
    assert np.all(inv.invariant_rates(x, c, fam.front_tail) < 0)
    if n >= 3:  # a middle robot is pulled both ways
        assert fam.monotone[1] == "indefinite"


def test_gap_subfamily():
    for n in (3, 4):
        c = ROWS[n]
        lam, mu = inv.gap_subfamily(c)
        k = np.array(c.alpha) / np.array(c.a)
        assert lam.shape == (n - 2, n)
        np.testing.assert_allclose(lam @ k, 0.0, atol=1e-14)
        np.testing.assert_allclose(lam.sum(axis=1), 0.0, atol=1e-14)
        x = _ordered_states(np.random.default_rng(1), n, 4)
        np.testing.assert_allclose(x[:, :n] @ lam.T, rowmod.gaps(x) @ mu.T, atol=1e-15)
        # its rates do not see the blood velocity
        np.testing.assert_allclose(inv.invariant_rates(x, c, lam, vf=0.05),
                                   inv.invariant_rates(x, c, lam), rtol=1e-12)


def test_distance_bound_holds_and_is_attained_without_interaction():
    c = ROWS[3]
    x0 = np.array([0.0, -15e-3, -30e-3, 0.01, -0.02, 0.03])
    t = np.linspace(0.0, 0.1, 501)
    D = inv.distance_upper_bound(x0, c, t, 0.2)
    rng = np.random.default_rng(7)
    levels = rng.choice([-0.2, 0.2], 10)
    for e_scale in (1.0, 0.0):
        cc = c.replace(e_matrix=tuple(map(tuple, np.array(c.e_matrix) * e_scale)))
        sol = solve_ivp(lambda s, x, cc=cc: rowmod.dynamics(s, x, levels[min(int(s * 100), 9)], cc),
                        (0.0, 0.1), x0, t_eval=t, method="DOP853", rtol=1e-10, atol=1e-14)
        assert sol.success
        assert np.all(sol.y[0] - sol.y[2] <= D + 1e-12)
    # e = 0, u(s) = u_max sign h(t* - s): the bound is reached at t*
    a, alpha, _ = c.arrays()
    k = alpha / a
    ts = 0.3

    def h(tau):
        return k[0] * (1 - np.exp(-a[0] * tau)) - k[-1] * (1 - np.exp(-a[-1] * tau))

    free = c.replace(e_matrix=tuple(map(tuple, np.zeros((3, 3)))))
    sol = solve_ivp(lambda s, x: rowmod.dynamics(s, x, 0.2 * np.sign(h(ts - s)), free),
                    (0.0, ts), x0, method="DOP853", rtol=1e-12, atol=1e-15, max_step=1e-4)
    got = sol.y[0, -1] - sol.y[2, -1]
    assert got == pytest.approx(inv.distance_upper_bound(x0, c, [ts], 0.2)[0], rel=1e-6)


def test_attainable_change_contains_simulated_changes():
    c = ROWS[4]
    x0 = np.array(load_scenario("analysis/scenarios/row4.toml").simulation.x0)
    fam = inv.input_free_family(c)
    rng = np.random.default_rng(11)
    levels = rng.uniform(-0.2, 0.2, 8)
    T = 0.08
    sol = solve_ivp(lambda s, x: rowmod.dynamics(s, x, levels[min(int(s / 0.01), 7)], c),
                    (0.0, T), x0, method="DOP853", rtol=1e-11, atol=1e-14)
    assert sol.success
    lams = np.vstack([fam.basis, fam.front_tail])
    dw = inv.invariant_values(sol.y[:, -1], c, lams) - inv.invariant_values(x0, c, lams)
    for lam, change in zip(lams, dw, strict=True):
        b = inv.attainable_change(lam, x0, T, c, u_max=0.2, margin=1e-4)
        assert b.lower <= change <= b.upper
    front = inv.attainable_change(fam.front_tail, x0, T, c, u_max=0.2)
    assert front.monotone == "decreasing" and front.upper < 0


def test_verdict():
    s, c = _sim("sim2")
    x0 = np.array(s.simulation.x0)
    same = inv.invariant_verdict(x0, x0, 1.0, c, u_max=0.2, margin=5e-4)
    assert same.verdict == "unreachable"  # W must decrease: staying put is impossible
    assert "decreasing" in same.reason and "needs Delta W = 0 mm" in same.reason
    up = x0 + np.array([1e-3, 0.0, 0.0, 0.0])  # robot 1 one mm further, W larger
    assert inv.invariant_verdict(x0, up, 2.0, c, u_max=0.2).verdict == "unreachable"
    fam = inv.input_free_family(c)
    down = x0 + np.array([-1e-3, 0.0, 0.0, 0.0])
    v = inv.invariant_verdict(x0, down, 2.0, c, u_max=0.2, margin=5e-4)
    assert v.verdict == "reachable-not-excluded"
    assert v.checks[0].needed == pytest.approx(-1e-3 * fam.basis[0][0])


def test_bad_inputs_name_the_key():
    _, c = _sim("sim1")
    x0 = np.zeros(4)
    with pytest.raises(InputError, match=r"^T = -1 s: must be > 0"):
        inv.attainable_change([1.0, -0.5], x0, -1.0, c)
    with pytest.raises(InputError, match=r"^u_max = 0 T/m: must be > 0"):
        inv.distance_upper_bound(x0, c, [0.0], 0.0)
    with pytest.raises(InputError, match=r"^margin"):
        inv.attainable_change([1.0, -0.5], x0, 1.0, c, margin=-1.0)
    with pytest.raises(InputError, match=r"^lam = .*input-free"):
        inv.invariant_rates(np.array([1e-2, 0.0, 0.0, 0.0]), c, [1.0, 1.0])
    with pytest.raises(InputError, match=r"^n_robots = 3"):
        inv.pair_invariant(np.zeros(6), ROWS[3])
    with pytest.raises(InputError, match=r"^coefficients"):
        inv.input_free_family({"a": 1})
    assert isinstance(Coefficients, type)
