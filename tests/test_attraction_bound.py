"""The attraction bound (planning.attraction_bound): a necessary condition for gap targets.

Independent routes: the nonlinear row (6) integrated by solve_ivp under seeded
bounded inputs, with and without the attraction; scipy's quad for the
two-robot integral; the pair conditions on a dense grid of delays (the module
checks their two ends only, by a monotonicity argument).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import quad, solve_ivp

from lti_microbots.model import row as rowmod
from lti_microbots.model.row import RowCoefficients
from lti_microbots.planning.attraction_bound import attraction_bound_check
from lti_microbots.planning.optimal_problem import maneuver_problem
from lti_microbots.planning.reachability import reachability
from lti_microbots.scenario.load import load_scenario

ROOT = Path(__file__).resolve().parents[1]


@functools.cache
def _problem(name: str, horizon: float):
    s = load_scenario(str(ROOT / "analysis" / "scenarios" / f"{name}.toml"))
    p = maneuver_problem(s.row, s.maneuver, u_max=s.controller.u_max, piece=0.02)
    return p.replace(horizon=horizon, pieces=max(1, round(horizon / 0.02)))


def _h(tau, a):
    return (1.0 - np.exp(-a * tau)) / a


def _replay(c: RowCoefficients, x0, edges, u):
    """(6) by solve_ivp, one call per input piece (``u[k]`` held on ``edges[k:k+2]``)."""
    x = np.asarray(x0, float)
    n = c.n_robots
    for k in range(len(u)):
        sol = solve_ivp(lambda t, y, uk=u[k]: rowmod.dynamics(t, y, uk, c),
                        (edges[k], edges[k + 1]), x, method="DOP853", rtol=1e-12, atol=1e-15)
        assert sol.success
        assert np.all(rowmod.gaps(sol.y.T) > np.asarray(c.contact_distances))  # order kept
        x = sol.y[:, -1]
    return x[:n]


def _bang_bang(mu, a, alpha, T, u_max):
    """Pieces of ``u_max sign(phi(T - s))``: the switching times are phi's roots."""
    tau = np.linspace(0.0, T, 20001)
    phi = (-np.expm1(-np.outer(tau, a)) / a) @ (mu * alpha)
    from scipy.optimize import brentq

    def f(t):
        return float((-np.expm1(-a * t) / a) @ (mu * alpha))

    flips = [brentq(f, tau[k], tau[k + 1], xtol=1e-15) for k in
             np.flatnonzero(np.sign(phi[1:-1]) * np.sign(phi[2:]) < 0) + 1]
    edges = np.unique(np.concatenate([[0.0, T], T - np.asarray(flips)]))
    mids = 0.5 * (edges[:-1] + edges[1:])
    return edges, u_max * np.sign([f(T - m) for m in mids])


@pytest.mark.parametrize(("name", "horizon"), [("row3", 0.3), ("row4", 0.3)])
@pytest.mark.parametrize("seed", [0, 1])
def test_the_attraction_only_lowers_the_combination(name, horizon, seed):
    """mu . p(T) with the attraction <= without it, and without it the input's part is the
    kernel formula int h_i(T - s) alpha_i u(s) ds; both <= the verified bound."""
    p = _problem(name, horizon)
    check = attraction_bound_check(p)
    mu = check.weights
    assert mu is not None and check.passes
    c = p.coefficients
    a, alpha, _ = (np.asarray(v) for v in c.arrays())
    n = a.size
    free = c.replace(e_matrix=tuple(tuple(0.0 for _ in range(n)) for _ in range(n)))
    rng = np.random.default_rng(seed)
    pieces = 12
    u = rng.uniform(-1.0, 1.0, pieces) * p.u_max
    edges = np.linspace(0.0, horizon, pieces + 1)
    x0 = np.asarray(p.x0)
    with_attraction = mu @ _replay(c, x0, edges, u)
    without = mu @ _replay(free, x0, edges, u)
    assert with_attraction < without  # strictly: the pulls are never zero
    # the input's part in closed form: int over each piece of h_i(T - s) ds
    drift = x0[:n] + x0[n:] * _h(horizon, a)
    lo, hi = horizon - edges[1:], horizon - edges[:-1]  # delays of each piece

    def prim(tau):  # an antiderivative of h_i
        return tau / a[None] + (np.exp(-a[None] * tau) - 1.0) / a[None] ** 2

    per_piece = (prim(hi[:, None]) - prim(lo[:, None])) * alpha[None]  # (pieces, N)
    assert_allclose(without - mu @ drift, mu @ (u @ per_piece), rtol=1e-9, atol=1e-15)
    assert without - mu @ drift <= check.attainable


@pytest.mark.parametrize("name", ["row3", "row4"])
def test_the_bound_is_what_bang_bang_input_reaches_without_attraction(name):
    """u = u_max sign(phi(T - s)) attains u_max int |phi| on the attraction-free row: the
    verified bound exceeds it by its Lipschitz slack only."""
    horizon = 0.3
    p = _problem(name, horizon)
    check = attraction_bound_check(p)
    c = p.coefficients
    a, alpha, _ = (np.asarray(v) for v in c.arrays())
    n = a.size
    free = c.replace(e_matrix=tuple(tuple(0.0 for _ in range(n)) for _ in range(n)))
    mu = check.weights
    edges, u = _bang_bang(mu, a, alpha, horizon, p.u_max)
    x0 = np.asarray(p.x0)
    reached = mu @ _replay(free, x0, edges, u) - mu @ (x0[:n] + x0[n:] * _h(horizon, a))
    assert reached <= check.attainable
    assert reached == pytest.approx(check.attainable, rel=1e-5)


def test_two_robots_the_bound_is_the_gap_that_the_input_alone_opens():
    """N = 2: mu = (1, -1) and u_max int_0^T |alpha1 h1 - alpha2 h2| (scipy's quad)."""
    s = load_scenario("sim1")
    c = RowCoefficients.of(s.coefficients)
    from lti_microbots.planning.optimal_problem import OptimalControlProblem, TerminalTarget

    T, U = 0.5, 0.2
    x0 = (0.0, -12e-3, 0.0, 0.0)
    p = OptimalControlProblem(c, x0, TerminalTarget("gaps", (20e-3,)), T, 10, U, 1e-4,
                              "energy", None, 0.0)
    check = attraction_bound_check(p)
    a, alpha, _ = (np.asarray(v) for v in c.arrays())
    assert_allclose(check.weights, [1.0, -1.0], rtol=0, atol=1e-9)
    exact = U * quad(lambda t: abs(alpha[0] * _h(t, a[0]) - alpha[1] * _h(t, a[1])), 0.0, T,
                     limit=200, epsabs=1e-16)[0]
    assert exact <= check.attainable <= exact * (1 + 1e-5)  # the slack of the root cells
    assert check.needed == pytest.approx(8e-3, rel=1e-12)  # 20 mm - 12 mm at rest
    assert check.passes is (8e-3 <= check.attainable)


@pytest.mark.parametrize("name", ["row3", "row4"])
def test_the_pair_conditions_hold_at_every_delay(name):
    p = _problem(name, 2.0)
    mu = attraction_bound_check(p).weights
    a, _, e = (np.asarray(v) for v in p.coefficients.arrays())
    tau = np.linspace(1e-6, 2.0, 4001)
    for i in range(a.size):
        for j in range(i + 1, a.size):
            assert np.all(mu[i] * e[i, j] * _h(tau, a[i]) - mu[j] * e[j, i] * _h(tau, a[j])
                          >= -1e-15 * np.abs(mu).max() * e.max())


def test_a_proof_needs_no_solve_and_is_refused_to_nothing_less():
    """row4 asked for its gaps in 50 ms: unreachable by the bound, before any IPOPT solve;
    at 2 s the bound proves nothing and says so."""
    short = reachability(_problem("row4", 0.05))
    assert short.verdict == "unreachable" and short.reason.startswith("attraction bound:")
    assert short.plan is None and short.attraction_bound.needed > \
        short.attraction_bound.attainable
    long = attraction_bound_check(_problem("row4", 2.0))
    assert long.passes and long.reason.startswith("nothing proved")
    assert long.attainable > 10 * long.needed


# --- the bound as an invariant on random rows (hypothesis) ------------------------------

from hypothesis import HealthCheck, assume, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from lti_microbots.planning.optimal_problem import (  # noqa: E402
    OptimalControlProblem,
    TerminalTarget,
)


@st.composite
def _rows(draw):
    """A random row (N = 2..4), start, horizon and gap target; the first input pieces."""
    n = draw(st.integers(2, 4))
    unit = st.floats(0.0, 1.0)
    a = [100.0 + 400.0 * draw(unit) for _ in range(n)]
    alpha = [100.0 + 100.0 * draw(unit) for _ in range(n)]
    e = [[0.0 if i == j else 1e-8 + 4e-8 * draw(unit) for j in range(n)] for i in range(n)]
    gaps0 = [8e-3 + 12e-3 * draw(unit) for _ in range(n - 1)]
    p0 = np.concatenate([[0.0], -np.cumsum(gaps0)])
    v0 = [0.05 * (draw(unit) - 0.5) for _ in range(n)]
    T = 0.02 + 0.3 * draw(unit)
    change = [4e-3 * draw(unit) for _ in range(n - 1)]  # growing gaps: the span asks
    pieces = draw(st.integers(1, 8))
    u = [draw(st.floats(-1.0, 1.0)) for _ in range(pieces)]
    c = RowCoefficients(tuple(a), tuple(alpha), tuple(map(tuple, e)), (7e-4,) * (n - 1))
    x0 = tuple(p0) + tuple(v0)
    target = TerminalTarget("gaps", tuple(np.asarray(gaps0) + np.asarray(change)))
    return OptimalControlProblem(c, x0, target, T, pieces, 0.2, 1e-4, "energy", None, 0.0), u


@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(_rows())
def test_no_admissible_run_exceeds_the_bound(case):
    """Whatever the row, start, target and (bounded, piecewise-constant) input, a run that
    keeps its order ends with mu . p(T) - mu . drift(T) <= the verified bound, and the gaps
    it ends with (a target reachable by construction) are never proved unreachable."""
    p, u = case
    check = attraction_bound_check(p)
    assume(check.weights is not None)
    mu = check.weights
    c = p.coefficients
    a = np.asarray(c.arrays()[0])
    n = a.size
    x0 = np.asarray(p.x0)
    edges = np.linspace(0.0, p.horizon, len(u) + 1)
    try:
        end = _replay(c, x0, edges, np.asarray(u) * p.u_max)
    except AssertionError:  # contact on the way: outside the bound's premise
        assume(False)
    moved = mu @ end - mu @ (x0[:n] + x0[n:] * _h(p.horizon, a))
    assert moved <= check.attainable
    reached = p.replace(target=TerminalTarget("gaps", tuple(end[:-1] - end[1:])))
    assert attraction_bound_check(reached).passes


@given(st.lists(st.floats(1e-4, 0.05), min_size=1, max_size=6), st.floats(-1.0, 1.0))
@settings(max_examples=50, deadline=None, derandomize=True)
def test_positions_from_gaps_inverts_gaps(g, shift):
    """rowmod.gaps of the positions (shifted by any common amount) gives the gaps back."""
    p = rowmod.positions_from_gaps(g)
    assert p[0] == 0.0 and p.shape == (len(g) + 1,)
    x = np.concatenate([p + shift, np.zeros(p.size)])
    assert_allclose(rowmod.gaps(x), g, rtol=1e-12, atol=1e-15)
