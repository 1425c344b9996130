"""Holding the commanded gap (issue 19, item 6): the force balance, the floor, the re-plan."""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from lti_microbots import load_scenario
from lti_microbots.base.errors import InputError
from lti_microbots.controllers import gap_target
from lti_microbots.controllers.adaptive import AdaptiveController
from lti_microbots.controllers.gap_target import (
    HOLD_SHARE,
    SETTLE_RAMP,
    check_target,
    held_gap,
    replan_gap,
    smallest_held_gap,
)
from lti_microbots.engine.simulation import prepare_loop
from lti_microbots.model.plant import scalar_dynamics
from lti_microbots.studies.montecarlo.draws import draw_runs
from lti_microbots.studies.montecarlo.gap_floor import gap_floor
from lti_microbots.studies.montecarlo.replay import run_scenario
from lti_microbots.studies.montecarlo.study import replay_run, run_study


@pytest.fixture(scope="module")
def sim1():
    s = load_scenario("sim1")
    return s, prepare_loop(s.with_controller(kind="adaptive"), kind="adaptive")


def test_held_gap_at_nominal_is_the_planned_steady_reference(sim1):
    """Independent route: the planner's feedforward and velocity at the steady end of f."""
    s, plan = sim1
    c = s.coefficients
    f = plan.x_ref[-1, 0] - plan.x_ref[-1, 1]
    u, w = held_gap(np.array(c.a), np.array(c.alpha), np.array(c.e), f)
    assert_allclose(u, plan.feedforward[-1], rtol=1e-8)
    assert_allclose(w, plan.x_ref[-1, 2], rtol=1e-8)


def _open_loop(inp, r, u, gap, w, T=1.0):
    plant = {"a": inp.a[r], "alpha": inp.alpha[r], "e": inp.e[r]}
    f = scalar_dynamics(plant, float(u))
    return solve_ivp(f, (0.0, T), [gap, 0.0, w, w], rtol=1e-11, atol=1e-13)


def test_floor_holdable_draws_hold_the_gap_open_loop(sim1):
    """Each drawn plant, put on (f, w) with u held at the floor's input, keeps the gap."""
    s, plan = sim1
    inp = draw_runs(s, 6, 0.05, seed=0)
    fl = gap_floor(inp, plan.t, plan.x_ref, s.simulation.stats_window, s.controller.u_max)
    assert fl["holdable"].all() and fl["share"] == 1.0
    f = plan.x_ref[-1, 0] - plan.x_ref[-1, 1]
    for r in range(len(inp)):
        sol = _open_loop(inp, r, fl["u"][r], f, fl["w"][r])
        gap = sol.y[0] - sol.y[1]
        assert_allclose(gap, f, atol=1e-9, rtol=0)
        assert_allclose(sol.y[2:], fl["w"][r], atol=1e-9, rtol=0)


def test_floor_unholdable_with_a_small_limit(sim1):
    """With u_max below the needed |u| no draw is holdable; at the bound the gap leaves f."""
    s, plan = sim1
    inp = draw_runs(s, 4, 0.05, seed=0)
    need = np.abs(gap_floor(inp, plan.t, plan.x_ref, (3.0, 5.0), None)["u"])
    u_max = 0.5 * need.min()
    fl = gap_floor(inp, plan.t, plan.x_ref, (3.0, 5.0), u_max)
    assert not fl["holdable"].any() and fl["share"] == 0.0
    f = plan.x_ref[-1, 0] - plan.x_ref[-1, 1]
    for r in range(len(inp)):
        u = np.sign(fl["u"][r]) * u_max  # the admissible input nearest the needed one
        sol = _open_loop(inp, r, u, f, fl["w"][r], T=0.5)
        assert np.max(np.abs(sol.y[0] - sol.y[1] - f)) > 1e-3


def test_replan_gap_zero_at_nominal_and_the_true_balance_at_the_truth(sim1):
    s, plan = sim1
    d = plan.estimator.design
    xr, u0 = plan.x_ref[-1], float(plan.feedforward[-1])
    du, dv = replan_gap(np.zeros((1, d.m)), d, xr, u0)
    assert du[0] == 0.0 and dv[0] == 0.0
    inp = draw_runs(s, 5, 0.05, seed=1)
    c = s.coefficients
    th = np.zeros((len(inp), d.m))
    for j, n in enumerate(d.names):
        if n != "vf":
            th[:, j] = np.log(getattr(inp, n[:-1])[:, int(n[-1]) - 1]
                              / getattr(c, n[:-1])[int(n[-1]) - 1])
    du, dv = replan_gap(th, d, xr, u0)
    u, w = held_gap(inp.a, inp.alpha, inp.e, xr[0] - xr[1])
    assert_allclose(u0 + du, u, rtol=1e-9)
    assert_allclose(xr[2] + dv, w, rtol=1e-9)


def test_adapt_target_key():
    s = load_scenario("sim1")
    assert check_target(None) == "positions"
    with pytest.raises(InputError, match="controller.adapt_target"):
        s.with_controller(kind="adaptive", options={"adapt_target": "gaps"})
    with pytest.raises(InputError, match="controller.adapt_target"):
        s.with_controller(kind="adaptive", options={"adapt_target": 1})
    v = s.with_controller(kind="adaptive", options={"adapt_target": "gap"})
    assert v.to_dict()["controller"]["adapt_target"] == "gap"
    plan = prepare_loop(v, kind="adaptive")
    assert plan.estimator.target == "gap"


def test_default_target_unchanged():
    """No key and ``positions`` give the same runs bit for bit (the replay files differ
    by the key itself)."""
    s = load_scenario("sim1").with_simulation(duration=0.5, stats_window=(0.3, 0.5))
    a = run_study(s.with_controller(kind="adaptive"), 2, 0.05, seed=0, controller="adaptive")
    b = run_study(s.with_controller(kind="adaptive", options={"adapt_target": "positions"}),
                  2, 0.05, seed=0, controller="adaptive")
    assert set(a.outputs) == set(b.outputs)
    for k in a.outputs:
        assert np.array_equal(a.outputs[k], b.outputs[k], equal_nan=True), k


def test_gap_target_brings_the_pair_onto_the_gap_at_its_own_velocity():
    """Closed loop on drawn plants: the gap held within 1 mm RMS, at the velocity the
    TRUE plant holds it with (held_gap with the true coefficients)."""
    s = load_scenario("sim1").with_controller(kind="adaptive",
                                              options={"adapt_target": "gap"})
    r = run_study(s, 3, 0.05, seed=0, controller="adaptive", worst=3)
    assert r.n_gap_success == 3
    for rec in r.worst:
        res = replay_run(s, rec)
        c = rec.coefficients
        _, w = held_gap(np.array(c["a"]), np.array(c["alpha"]), np.array(c["e"]),
                        res.x_ref[-1, 0] - res.x_ref[-1, 1])
        assert_allclose(res.x[-1, 2:4], w, atol=2e-4, rtol=0)  # within 0.2 mm/s
        assert_allclose(res.x[-1, 0] - res.x[-1, 1], res.x_ref[-1, 0] - res.x_ref[-1, 1],
                        atol=1e-4, rtol=0)
        assert rec.gap_rms[0] <= 1e-3


def _true_theta(inp, d, c):
    th = np.zeros((len(inp), d.m))
    for j, n in enumerate(d.names):
        if n != "vf":
            th[:, j] = np.log(getattr(inp, n[:-1])[:, int(n[-1]) - 1]
                              / getattr(c, n[:-1])[int(n[-1]) - 1])
    return th


def test_smallest_held_gap_needs_the_bound_exactly(sim1):
    """held_gap (a linear solve at each gap) at smallest_held_gap (a closed-form scaling)
    needs |u| = the bound; a larger gap needs less, a smaller one more."""
    s, _ = sim1
    inp = draw_runs(s, 8, 0.05, seed=2)
    g = smallest_held_gap(inp.a, inp.alpha, inp.e, 0.15)
    for scale, cmp in ((1.0, None), (1.01, np.less), (0.99, np.greater)):
        u, _ = held_gap(inp.a, inp.alpha, inp.e, scale * g)
        if cmp is None:
            assert_allclose(np.abs(u), 0.15, rtol=1e-12)
        else:
            assert cmp(np.abs(u), 0.15).all()
    # a plant whose input moves both robots alike (a1 alpha2 = a2 alpha1) holds no gap
    a, al = np.array([2.0, 3.0]), np.array([4.0, 6.0])
    with np.errstate(divide="ignore"):
        assert np.isposinf(smallest_held_gap(a, al, np.array([1e-12, 1e-12]), 0.15))


def test_replan_gap_with_a_lift_holds_the_lifted_gap(sim1):
    """At the reference's steady end (no acceleration), the re-plan with a lift gives the
    input and velocity at which the true plant holds f + lift (held_gap at that gap)."""
    s, plan = sim1
    d = plan.estimator.design
    xr, u0 = plan.x_ref[-1], float(plan.feedforward[-1])
    inp = draw_runs(s, 5, 0.05, seed=1)
    lift = np.array([0.0, 1e-4, 5e-4, 1e-3, 2e-3])
    du, dv = replan_gap(_true_theta(inp, d, s.coefficients), d, xr, u0, lift)
    u, w = held_gap(inp.a, inp.alpha, inp.e, xr[0] - xr[1] + lift)
    assert_allclose(u0 + du, u, rtol=1e-9)
    assert_allclose(xr[2] + dv, w, rtol=1e-9)
    du0, dv0 = replan_gap(np.zeros((1, d.m)), d, xr, u0, 0.0)
    assert du0[0] == 0.0 and dv0[0] == 0.0


class _Estimate:
    """A stand-in for the filter: the controller reads ``theta`` and ``theta_std``."""

    def __init__(self, theta, std):
        self.theta, self.theta_std = theta, std


def test_gap_law_before_settling_is_the_position_target_and_after_the_ramp_the_lifted(sim1):
    s, _ = sim1
    plan = prepare_loop(s.with_controller(kind="adaptive", options={"adapt_target": "gap"}),
                        kind="adaptive")
    d = plan.estimator.design
    rng = np.random.default_rng(3)
    R, k = 4, 200
    th = rng.normal(0.0, 0.05, (R, d.m))
    th[1, d.names.index("alpha2")] = th[1, d.names.index("alpha1")] + np.log(
        plan.estimator.design.alpha[0] / plan.estimator.design.alpha[1]
        * plan.estimator.design.a[1] / plan.estimator.design.a[0]) * 0.9  # near alike
    est = _Estimate(th, np.full((R, d.m), 0.5))  # not settled
    ctrl = AdaptiveController(plan, est)
    ctrl.start(R)
    x = [plan.x_ref[k, i] + rng.normal(0.0, 1e-3, R) for i in range(4)]
    u = ctrl.command(k, x)
    # the same estimate under adapt_target = "positions": the same command, bit for bit
    pos_plan = prepare_loop(s.with_controller(kind="adaptive"), kind="adaptive")
    pos = AdaptiveController(pos_plan, _Estimate(th, np.full((R, d.m), 0.5)))
    pos.start(R)
    np.testing.assert_array_equal(u, pos.command(k, x))
    assert np.any(pos.delta != 0.0)  # the position target's offset is in force
    assert not np.isfinite(ctrl.settled_at).any()
    # settled at k (every gated std 0), then a ramp later: w = 1
    est.theta_std = np.zeros((R, d.m))
    ctrl.command(k, x)
    assert_allclose(ctrl.settled_at, k * plan.sample_time)
    k2 = k + int(round(SETTLE_RAMP / plan.sample_time)) + 1
    xr = plan.x_ref[k2]
    x = [xr[i] + rng.normal(0.0, 1e-3, R) for i in range(4)]
    u = ctrl.command(k2, x)
    from lti_microbots.estimation.augmented import coefficients_of
    a, al, e, _ = coefficients_of(th, d)
    lift = np.maximum(0.0, smallest_held_gap(a, al, e, HOLD_SHARE * plan.u_max)
                      - (xr[0] - xr[1]))
    assert lift[1] > 0.0 and lift[0] == 0.0  # the near-alike estimate is lifted
    du, dv = replan_gap(th, d, xr, float(plan.feedforward[k2]), lift)
    c = 0.5 * ((x[0] - xr[0]) + (x[1] - xr[1]))
    target = xr[:, None] + np.array([c + lift / 2, c - lift / 2, dv, dv])
    K = plan.K[k2]
    want = plan.feedforward[k2] + du + sum((x[i] - target[i]) * K[i] for i in range(4))
    assert_allclose(u, want, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("draw", [76, 101])
def test_draws_the_former_gap_law_lost_now_hold_the_gap(draw):
    """sim1, 5 % spread, study seed 0, optimal start: draws 76 and 101 touched at 0.46 and
    0.44 s under the former law (position target with its gap offset until every
    coefficient and vf had settled); both hold the gap now (the gap rule: completed,
    RMS of p1 - p2 - f over the stats window <= 1 mm)."""
    s = load_scenario("sim1").with_controller(kind="adaptive", options={"adapt_target": "gap"})
    s = s.with_reference(start="optimal")
    inp = draw_runs(s, draw + 1, 0.05, seed=0)
    res = replay_run(s, run_scenario(s, inp, draw, spread=0.05, seed=0))
    assert res.completed
    t0, t1 = s.simulation.stats_window
    m = (res.t >= t0) & (res.t <= t1)
    err = (res.x[m, 0] - res.x[m, 1]) - (res.x_ref[m, 0] - res.x_ref[m, 1])
    assert np.sqrt(np.mean(err ** 2)) <= 1e-3


def test_settle_vf_std_is_deprecated():
    with pytest.warns(DeprecationWarning, match="SETTLE_NAMES"):
        assert gap_target.SETTLE_VF_STD == 0.05
