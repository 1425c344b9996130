"""Planning from where the robots are: the joined gap (join_gap) and plan_from_state.

* the joined gap starts with the prescribed derivatives and equals f, with all
  its derivatives, from the join time on; its exact derivatives agree with
  finite differences of the lower ones, across the join;
* the reference starts exactly at the robots' state x0 (sim1: chi3 != 0,
  sim2: chi3 = 0) and satisfies the nonlinear model (6): the planner's
  residual, and an open-loop replay of (6) from x0 under u_r;
* u0 fixes the reference input at t = 0; a rate keeps the correction bounded;
* refusals and warnings.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from lti_microbots import load_scenario
from lti_microbots.base.errors import InputError
from lti_microbots.model.plant import dynamics, jacobian_state
from lti_microbots.numerics.expressions import TimeFunction
from lti_microbots.planning.joining import join_gap, plan_from_state, smoothstep_weight

JOIN_TIMES = (0.5, 1.0)


@pytest.fixture(scope="module")
def scenarios():
    return {name: load_scenario(name) for name in ("sim1", "sim2")}


@pytest.fixture(scope="module")
def joined(scenarios):
    """plan_from_state for sim1 and sim2 at join times 0.5 s and 1 s (u_max from the file).

    rtol = 1e-11 (not 1e-13) for speed: it does not touch x_r(0) nor the residual.
    """
    out = {}
    for name, s in scenarios.items():
        for tj in JOIN_TIMES:
            out[name, tj] = plan_from_state(s.coefficients, s.gap, s.simulation.x0,
                                            duration=s.simulation.duration, join_time=tj,
                                            u_max=s.controller.u_max, rtol=1e-11)
    return out


@pytest.fixture(scope="module")
def sim1_gap(scenarios):
    """A joined sim1 gap with three matched derivatives far from f's (polynomial c)."""
    s = scenarios["sim1"]
    return s.gap, join_gap(s.gap, [15.5e-3, -0.05, 3.0], join_time=0.4)


# ----------------------------------------------------------------------------
# The joined gap
# ----------------------------------------------------------------------------


def test_smoothstep_weight_is_flat_to_order_8_at_both_ends():
    import sympy as sp

    s = sp.Symbol("s")
    w = smoothstep_weight(s, 8)
    assert sp.degree(sp.expand(w), s) == 17
    assert w.subs(s, 0) == 1 and w.subs(s, 1) == 0
    for k in range(1, 9):
        d = sp.diff(w, s, k)
        assert d.subs(s, 0) == 0 and d.subs(s, 1) == 0, k
    assert sp.diff(w, s, 9).subs(s, 1) != 0
    assert sp.expand(w.subs(s, 1 - s) + w - 1) == 0  # symmetry S(s) + S(1 - s) = 1


def test_joined_gap_starts_with_the_given_derivatives(sim1_gap):
    f, g = sim1_gap
    assert g.max_order >= 8
    g0 = g.jet(np.array([0.0]), 8)[:, 0]
    f0 = f.jet(np.array([0.0]), 6)[:, 0]
    assert_allclose(g0[:3], [15.5e-3, -0.05, 3.0], rtol=1e-12)
    # beyond the matched ones the step is flat: g^(k)(0) = f^(k)(0) (k = 3..6 here)
    assert_allclose(g0[3:7], f0[3:7], rtol=1e-9)


def test_joined_gap_equals_f_from_the_join_time_on(sim1_gap):
    f, g = sim1_gap
    t = np.concatenate([[0.4], np.linspace(0.4, 5.0, 301), [7.5]])
    assert_allclose(g.jet(t, 6), f.jet(t, 6), rtol=1e-12, atol=0)
    # ... and before it they differ
    assert abs(g(0.2) - f(0.2)) > 1e-4


def test_joined_gap_is_smooth_across_the_join(sim1_gap):
    """Left of the join g - f = (1 - S) c with 1 - S ~ C(17, 8) (1 - s)^9 near s = 1.

    So its k-th derivative at t = t_j (1 - eps) is at most about
    ``C(17, 8) 9!/(9-k)! eps^(9-k) max|c| / t_j^k`` (twice that allowed), down
    to rounding (f and g are evaluated by different expressions).
    """
    from math import comb, factorial

    f, g = sim1_gap
    f = TimeFunction(f.expr, max_order=8)  # the scenario's f stops at order 6
    tj = 0.4
    f0 = f.jet(np.array([0.0]), 2)[:, 0]
    d = np.array([15.5e-3, -0.05, 3.0]) - f0
    c_max = abs(d[0]) + abs(d[1]) * tj + abs(d[2]) * tj**2 / 2
    scale = np.max(np.abs(g.jet(np.linspace(0, tj, 401), 8)), axis=1)
    for eps in (1e-2, 1e-3, 1e-4):
        diff = np.abs(g.jet(np.array([tj * (1 - eps)]), 8) - f.jet(np.array([tj * (1 - eps)]), 8))
        for k in range(9):
            bound = 2 * comb(17, 8) * factorial(9) / factorial(9 - k) * eps ** (9 - k) * c_max
            assert diff[k, 0] <= bound / tj**k + 1e-13 * scale[k], (k, eps)


def test_joined_gap_derivatives_against_finite_differences(sim1_gap):
    """d/dt of the order k - 1 derivative (central differences) is the order k one.

    Up to k = 8 inside the pieces; at the ends of the join (t = 0, t_j), where
    g^(9) jumps, up to k = 7 (g^(k-1) still C^2 there).
    """
    _, g = sim1_gap
    h = 1e-6
    scale = np.max(np.abs(g.jet(np.linspace(0, 0.5, 501), 8)), axis=1)
    for t, top in ((np.array([0.013, 0.1, 0.2, 0.31, 0.399, 0.401, 1.3]), 8),
                   (np.array([0.0, 0.4]), 7)):
        lo, hi, mid = g.jet(t - h, top), g.jet(t + h, top), g.jet(t, top)
        for k in range(1, top + 1):
            fd = (hi[k - 1] - lo[k - 1]) / (2 * h)
            assert_allclose(fd, mid[k], rtol=0, atol=1e-6 * scale[k], err_msg=f"order {k}")


def test_joined_gap_is_vectorised_and_fast(sim1_gap):
    import time

    _, g = sim1_gap
    t = np.linspace(0.0, 5.0, 10_000)
    g.jet(t[:3], 8)  # compile
    start = time.perf_counter()
    out = g.jet(t, 8)
    assert time.perf_counter() - start < 1.0
    assert out.shape == (9, 10_000) and np.all(np.isfinite(out))
    assert_allclose(out[:, ::997], g.jet(t[::997], 8), rtol=1e-14)
    assert np.ndim(g(0.3)) == 0  # scalar in, scalar out


@pytest.mark.parametrize("join_time", [0.05, 0.3, 2.0])
def test_join_over_several_join_times(scenarios, join_time):
    """For several join times: g^(k)(0) as asked, g = f from t_j on, finite differences."""
    f = scenarios["sim2"].gap
    g_init = [14e-3, 0.02, -1.5]
    g = join_gap(f, g_init, join_time=join_time)
    assert_allclose(g.jet(np.array([0.0]), 2)[:, 0], g_init, rtol=1e-12)
    after = join_time + np.array([0.0, 1e-9, 0.37, 3.0])
    assert_allclose(g.jet(after, 3), f.jet(after, 3), rtol=1e-12, atol=0)
    t = join_time * np.array([0.1, 0.5, 0.93])
    h = 1e-6 * join_time
    scale = np.max(np.abs(g.jet(np.linspace(0, join_time, 201), 3)), axis=1)
    for k in range(1, 4):
        fd = (g.jet(t + h, 3)[k - 1] - g.jet(t - h, 3)[k - 1]) / (2 * h)
        assert_allclose(fd, g.jet(t, 3)[k], rtol=0, atol=1e-6 * scale[k])


def test_join_with_a_rate_keeps_the_correction_bounded(scenarios):
    """A large g''(0) mismatch: the Taylor polynomial grows like t^2, the rate form does not."""
    f = scenarios["sim2"].gap
    g_init = [14e-3, 0.0, 15.0]
    poly = join_gap(f, g_init, join_time=1.0)
    fast = join_gap(f, g_init, join_time=1.0, rate=500.0)
    t = np.linspace(0.0, 1.0, 2001)
    assert_allclose(fast.jet(np.array([0.0]), 2)[:, 0], g_init, rtol=1e-12, atol=1e-15)
    assert np.max(np.abs(poly(t) - f(t))) > 0.5  # half a metre
    assert np.max(np.abs(fast(t) - f(t))) < 2e-3
    after = np.array([1.0, 2.5])
    assert_allclose(fast.jet(after, 3), f.jet(after, 3), rtol=1e-12, atol=0)


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, np.inf, "1", True])
def test_join_gap_refuses_a_bad_join_time(scenarios, bad):
    with pytest.raises(InputError, match=r"^reference\.join_time = ") as info:
        join_gap(scenarios["sim1"].gap, [0.01], join_time=bad)
    assert info.value.key == "reference.join_time"


@pytest.mark.parametrize("g_init", [[], [np.nan], [0.01] * 10, [[0.01, 0.0]]])
def test_join_gap_refuses_bad_initial_derivatives(scenarios, g_init):
    with pytest.raises(InputError, match="g_init"):
        join_gap(scenarios["sim1"].gap, g_init, join_time=0.5)


# ----------------------------------------------------------------------------
# plan_from_state
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["sim1", "sim2"])
@pytest.mark.parametrize("join_time", JOIN_TIMES)
def test_reference_starts_at_the_robots_state(scenarios, joined, name, join_time):
    s = scenarios[name]
    ref = joined[name, join_time]
    assert s.coefficients.same_sensitivity == (name == "sim2")
    assert ref.join_time == join_time and ref.base_gap is s.gap
    assert_allclose(ref.state(np.array([0.0]))[0], s.simulation.x0, rtol=1e-12, atol=0)
    t = np.linspace(join_time, s.simulation.duration, 201)
    assert_allclose(ref.gap.jet(t, 6), s.gap.jet(t, 6), rtol=1e-12, atol=0)
    p = ref.state(t)
    assert_allclose(p[:, 0] - p[:, 1], s.gap(t), rtol=1e-12)


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_reference_satisfies_the_plant(joined, name):
    ref = joined[name, 0.5]
    t = np.linspace(0.0, ref.duration, 2001)
    assert np.max(ref.residual(t)) < 1e-10


@pytest.mark.parametrize("name, horizon", [("sim1", 0.55), ("sim2", 0.15)])
def test_open_loop_replay_from_x0(scenarios, joined, name, horizon):
    """Integrate (6) from x0 under u = u_r(t) (sim1: across the join): it stays on x_r(t)."""
    s = scenarios[name]
    c = s.coefficients
    ref = joined[name, 0.5]
    t = np.linspace(0.0, horizon, 56)
    xr = ref.state(t)
    scale = np.max(np.abs(xr), axis=0)
    sol = solve_ivp(lambda tt, x: dynamics(tt, x, ref.input([tt])[0], c), (0.0, horizon),
                    np.asarray(s.simulation.x0, float), method="LSODA", t_eval=t, rtol=1e-10,
                    atol=1e-16 * scale, jac=lambda tt, x: jacobian_state(x, c))
    assert sol.success
    assert np.max(np.abs(sol.y.T - xr) / scale) < 1e-7


def test_reference_knows_it_was_not_joined(joined):
    from lti_microbots.planning.joining import plan_reference

    ref = joined["sim2", 0.5]
    plain = plan_reference(ref.coefficients, ref.base_gap, x1_0=6.29e-3, v1_0=None, duration=0.2)
    assert plain.join_time is None and plain.base_gap is None


def test_sim2_polynomial_join_is_far_from_feasible(joined):
    """chi3 = 0 pins g''(0) near 15 m/s^2: the polynomial correction swings widely."""
    for tj in JOIN_TIMES:
        ref = joined["sim2", tj]
        assert any(w.startswith("infeasible under the actuator limit") for w in ref.warnings)
        assert np.max(np.abs(ref.input(np.linspace(0, tj, 2001)))) > 10.0


@pytest.mark.parametrize("name, rate", [("sim1", 255.0), ("sim2", 557.0)])
def test_u0_and_rate_give_a_feasible_start(scenarios, name, rate):
    """u_r(0) = u0 exactly; with the drag rate the reference needs |u_r| < u_max."""
    s = scenarios[name]
    ref = plan_from_state(s.coefficients, s.gap, s.simulation.x0, duration=0.6, join_time=0.5,
                          u_max=s.controller.u_max, rate=rate, u0=0.0, rtol=1e-11)
    assert_allclose(ref.state(np.array([0.0]))[0], s.simulation.x0, rtol=1e-12, atol=0)
    assert abs(ref.input(np.array([0.0]))[0]) < 1e-12
    t = np.linspace(0.0, 0.6, 6001)
    assert np.max(np.abs(ref.input(t))) < s.controller.u_max
    assert not any(w.startswith("infeasible") for w in ref.warnings)
    assert np.max(ref.residual(t)) < 1e-10


def test_warns_when_the_join_time_exceeds_the_horizon(scenarios):
    s = scenarios["sim2"]
    ref = plan_from_state(s.coefficients, s.gap, s.simulation.x0, duration=0.2, join_time=0.5)
    assert any("exceeds the horizon" in w for w in ref.warnings)
    assert ref.join_time == 0.5


def test_warns_when_the_joined_gap_comes_within_contact(scenarios):
    s = scenarios["sim2"]
    c = s.coefficients.replace(contact_distance=10e-3)  # f(t) >= 11.6 mm stays clear
    x0 = [4e-3, -5e-3, 0.0, 0.0]  # 9 mm apart
    ref = plan_from_state(c, s.gap, x0, duration=0.6, join_time=0.5, rate=557.0)
    join = [w for w in ref.warnings if w.startswith("join: the joined gap comes within")]
    assert len(join) == 1 and "10 mm" in join[0]


@pytest.mark.parametrize("bad", [0.0, -0.5, np.nan, np.inf])
def test_plan_from_state_refuses_a_bad_join_time(scenarios, bad):
    s = scenarios["sim1"]
    with pytest.raises(InputError, match=r"^reference\.join_time = .* s: must be"):
        plan_from_state(s.coefficients, s.gap, s.simulation.x0, duration=5.0, join_time=bad)


@pytest.mark.parametrize("x0, rule", [
    ([1e-3, 1e-3, 0.0, 0.0], "must be > p2"),
    ([-1e-3, 1e-3, 0.0, 0.0], "must be > p2"),
    ([1e-3, 0.0, 0.0], "4 finite numbers"),
    ([1e-3, 0.0, np.nan, 0.0], "4 finite numbers"),
])
def test_plan_from_state_refuses_a_bad_state(scenarios, x0, rule):
    s = scenarios["sim1"]
    with pytest.raises(InputError, match=rule) as info:
        plan_from_state(s.coefficients, s.gap, x0, duration=5.0, join_time=0.5)
    assert info.value.key == "simulation.x0"


def test_plan_from_state_refuses_a_join_through_zero_gap(scenarios):
    """sim1 with u0 = 0 and the polynomial correction: g''(0) ~ -16 m/s^2 drives g below 0."""
    s = scenarios["sim1"]
    with pytest.raises(InputError, match=r"reference\.join_time = 0\.5 s: .*<= 0"):
        plan_from_state(s.coefficients, s.gap, s.simulation.x0, duration=5.0, join_time=0.5, u0=0.0)


# ---------------------------------------------------------------------------
# coast, then join (start = "measured")


@pytest.fixture(scope="module")
def sim2_measured():
    from lti_microbots.planning.joining import measured_reference

    s = load_scenario("sim2")
    ref = measured_reference(s.coefficients, s.gap, s.simulation.x0, duration=s.simulation.duration,
                             join_time=1.0, u_max=s.controller.u_max, sample_time=1e-3)
    return s, ref


def test_measured_reference_starts_at_x0_and_coasts_on_the_plant(sim2_measured):
    s, ref = sim2_measured
    x0 = np.asarray(s.simulation.x0)
    assert_allclose(ref.state(np.array([0.0]))[0], x0, rtol=1e-12, atol=0)
    # the coast is the plant's own motion under u = 0
    tc = ref.coast_time
    assert tc > 0 and abs(tc / 1e-3 - round(tc / 1e-3)) < 1e-9  # a multiple of Ts
    sol = solve_ivp(lambda t, x: dynamics(t, x, 0.0, s.coefficients), (0.0, tc), x0,
                    method="DOP853", rtol=1e-12, atol=1e-15)
    assert_allclose(ref.state(np.array([tc * (1 - 1e-12)]))[0], sol.y[:, -1], rtol=1e-8)
    assert np.all(ref.input(np.linspace(0.0, tc * 0.999, 7)) == 0.0)
    # then the joined Lemma 1 reference: continuous at the coast's end, f(t) after the join
    assert_allclose(ref.state(np.array([tc]))[0], sol.y[:, -1], rtol=1e-8)
    t = np.linspace(tc + ref.join_time, s.simulation.duration, 50)
    assert_allclose(ref.gap_values(t), s.gap(t), rtol=1e-9)
    assert np.max(ref.residual(np.linspace(0.0, s.simulation.duration, 400))) < 1e-6
    # the rule kept a reference within the actuator limit
    grid = np.linspace(0.0, s.simulation.duration, 2001)
    assert np.max(np.abs(ref.input(grid))) <= s.controller.u_max
    assert any("coast under u = 0" in w for w in ref.warnings)


def test_measured_start_refused_for_backstepping():
    from lti_microbots.engine.simulation import prepare_loop

    s = load_scenario("sim1").with_reference(start="measured")
    with pytest.raises(InputError, match="reference.start"):
        prepare_loop(s)
