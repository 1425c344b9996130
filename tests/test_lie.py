"""Lie-algebraic accessibility of the row against independent routes."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from lti_microbots.base.errors import InputError
from lti_microbots.ltv import lie
from lti_microbots.ltv.controllability import _rank, critical_gaps, gamma_along
from lti_microbots.model import row as rowmod
from lti_microbots.model.invariants import pair_invariant, pair_invariant_rate
from lti_microbots.scenario.load import load_scenario
from lti_microbots.studies.controllability import plan_scenario


def test_bracket_of_linear_fields_is_minus_a_b():
    x = sp.Matrix(sp.symbols("x1:4"))
    A = sp.Matrix([[0, 1, 0], [2, -3, 1], [0, 5, -1]])
    b = sp.Matrix([1, -2, 4])
    assert lie.lie_bracket(A * x, b, x) == -A * b
    assert lie.lie_bracket(b, A * x, x) == A * b


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_drift_chain_is_silverman_meadows_along_the_reference(name):
    s = load_scenario(name)
    ref = plan_scenario(s)
    t = np.linspace(0.0, s.simulation.duration, 26)
    gamma = gamma_along(ref, t)  # exact jets of (8) along the gap f(t)
    x, u = ref.state(t), ref.input(t)
    chain = np.array([lie.bracket_matrix(ref.coefficients, xi, u=ui, g_brackets=False)
                      for xi, ui in zip(x, u, strict=True)])
    sign = (-1.0) ** np.arange(4)
    scale = np.max(np.abs(gamma), axis=1, keepdims=True)
    np.testing.assert_allclose(chain * sign / scale, gamma / scale, rtol=0, atol=1e-12)
    res = lie.accessibility_along(ref, t, g_brackets=False)
    np.testing.assert_array_equal(res.rank, _rank(gamma))  # the two verdicts agree
    assert np.all(res.full) and res.drops(t) == "never"
    assert np.all(res.full_depth == 4)


@pytest.mark.parametrize("n", [2, 3])
def test_sympy_and_casadi_brackets_agree(n):
    c = load_scenario("sim2").coefficients if n == 2 else \
        load_scenario("analysis/scenarios/row3.toml").row
    rng = np.random.default_rng(n)
    for _ in range(4):
        p = np.concatenate([[0.0], -np.cumsum(rng.uniform(4e-3, 15e-3, n - 1))])
        x = np.concatenate([p, rng.uniform(-0.1, 0.1, n)])
        u, vf = rng.uniform(-0.2, 0.2), rng.uniform(-0.01, 0.01)
        a = lie.bracket_matrix(c, x, u=u, vf=vf, backend="sympy")
        b = lie.bracket_matrix(c, x, u=u, vf=vf, backend="casadi")
        scale = np.maximum(np.max(np.abs(a), axis=0), 1e-300)
        np.testing.assert_allclose(a / scale, b / scale, rtol=0, atol=1e-10)


def test_far_apart_and_identical_robots_lose_rank():
    c = load_scenario("sim1").coefficients
    x = np.array([[10e-3, 0.0, 0.0, 0.0], [20e-3, 0.0, 0.01, -0.01]])
    assert np.all(lie.accessibility(c, x).rank == 4)
    free = lie.accessibility(c.replace(e=(0.0, 0.0)), x)  # C1 fails: rank 3, as (10)
    assert np.all(free.rank == 3) and np.all(free.full_depth == -1)
    assert free.drops() == "t = 0 to 1 s"
    same = c.replace(a=(c.a[0], c.a[0]), alpha=(c.alpha[0], c.alpha[0]))  # C2 fails
    assert np.all(lie.accessibility(same, x).rank == 2)


def test_accessible_but_not_small_time_locally_controllable():
    s = load_scenario("sim2")
    c = s.coefficients
    x0 = np.array(s.simulation.x0)
    assert lie.accessibility(c, x0).rank[0] == 4  # the rank condition holds at x0
    assert pair_invariant_rate(x0, c) < 0  # ... yet W decreases under every input:
    rng = np.random.default_rng(5)
    for _ in range(4):
        levels = rng.uniform(-0.2, 0.2, 5)
        sol = solve_ivp(lambda t, x, lv=levels: rowmod.dynamics(t, x, lv[min(int(t * 100), 4)],
                                                                c),
                        (0.0, 0.05), x0, method="DOP853", rtol=1e-11, atol=1e-14,
                        t_eval=np.linspace(0.0, 0.05, 11))
        w = pair_invariant(sol.y.T, c)
        assert np.all(np.diff(w) < 0)  # strictly: no state with W >= W(x0) is reached


def test_grid_and_four_robots():
    c = load_scenario("sim1").coefficients
    gaps = np.linspace(2e-3, 30e-3, 8)
    grid = np.array([[g, 0.0, v, -v] for g in gaps for v in (0.0, 0.05)])
    res = lie.accessibility(c, grid)
    assert res.rank.shape == (16,) and np.all(res.full)
    s4 = load_scenario("analysis/scenarios/row4.toml")
    r4 = lie.accessibility(s4.row, np.array(s4.simulation.x0))
    assert r4.rank[0] == 8 and 1 <= r4.full_depth[0] <= 8
    assert r4.singular_values.shape == (1, 8)


def test_sympy_work_is_cached_and_bad_inputs():
    assert lie.bracket_functions(2, 4, True) is lie.bracket_functions(2, 4, True)
    c = load_scenario("sim1").coefficients
    with pytest.raises(InputError) as info:
        lie.accessibility(c, np.zeros(4) + [1e-2, 0, 0, 0], backend="maple")
    assert info.value.key == "backend"
    with pytest.raises(InputError, match=r"^rel_tol"):
        lie.accessibility(c, np.array([1e-2, 0, 0, 0]), rel_tol=2.0)
    with pytest.raises(InputError, match=r"^states"):
        lie.accessibility(c, np.zeros(6))
    with pytest.raises(InputError, match=r"^n = 1"):
        lie.vector_fields(1)


def test_at_a_critical_gap_the_linear_test_fails_but_the_lie_rank_is_full():
    # C3: at a constant critical gap (9) Gamma is singular; deeper brackets restore rank 4
    c = load_scenario("sim1").coefficients
    f = critical_gaps(c)[0]
    x = np.array([[f * 0.999, 0.0, 0.01, 0.01], [f, 0.0, 0.01, 0.01], [f * 1.001, 0.0, 0.01, 0.01]])
    chain = lie.accessibility(c, x, g_brackets=False)  # depth 2N = 4: Silverman-Meadows
    np.testing.assert_array_equal(chain.rank, [4, 3, 4])
    assert chain.drops() == "t = 1 s"
    deeper = lie.accessibility(c, x[1], depth=5)
    assert deeper.rank[0] == 4 and deeper.full_depth[0] == 5
