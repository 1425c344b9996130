"""The admissible reference of Lemma 1 (planning.trajectory) against independent routes.

* the nonlinear model (6) driven by u_r: the planner's residual, and a forward
  integration of (6) by solve_ivp from x_r(0) (an independent route);
* Lemma 1's closed form (17) (chi3 != 0) and its chi3 = 0 case, by quadrature;
* the exact derivative jets against finite differences;
* the planner's refusals and warnings.
"""

from __future__ import annotations

import inspect
import re

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from lti_microbots.base import limits
from lti_microbots.base.errors import InputError
from lti_microbots.ltv import controllability, gramians, lqr
from lti_microbots.ltv import system as ltv
from lti_microbots.ltv.controllability import critical_gaps
from lti_microbots.model import parameters, plant, row
from lti_microbots.model.parameters import Coefficients
from lti_microbots.model.plant import dynamics, jacobian_state
from lti_microbots.numerics.expressions import TimeFunction
from lti_microbots.planning import joining
from lti_microbots.planning.trajectory import plan_reference
from lti_microbots.reports.controllability import plan_dict
from lti_microbots.scenario.load import load_scenario


@pytest.fixture(scope="module")
def planned(sim_scenarios, sim_references):
    """sim1 and sim2 with their planned references (u_max = 0.2 T/m; conftest, planned once)."""
    return {name: (sim_scenarios[name], sim_references[name]) for name in ("sim1", "sim2")}


def gap(text, c):
    return TimeFunction.from_text(text, c.constants())


# ----------------------------------------------------------------------------
# The reference drives the nonlinear model (6)
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_residual_of_nonlinear_model_is_tiny(planned, name):
    s, ref = planned[name]
    d = plan_dict(ref, 101, name=name, u_max=s.controller.u_max)
    assert d["residual_max"] < 1e-8
    # the planner's residual by hand: jet derivative of x_r minus the right-hand side of (6)
    t = np.linspace(0.0, ref.duration, 777)
    xj = ref.state_jet(t, 1)
    rhs = dynamics(t, xj[0], ref.input(t), s.coefficients)
    scale = np.max(np.abs(xj[1]), axis=0)
    assert np.max(np.abs(xj[1] - rhs) / scale) < 1e-8
    assert d["residual_max"] >= np.max(ref.residual(t)) * (1 - 1e-12)


@pytest.mark.parametrize("name, horizon", [("sim1", 1.0), ("sim2", 3.0)])
def test_open_loop_replay_of_nonlinear_model(planned, name, horizon):
    """Integrate (6) from x_r(0) with u = u_r(t): the state stays on x_r(t).

    The open loop has a zero mode and, along sim1, an unstable relative mode
    (frozen-time eigenvalue about +5 1/s): 1 s amplifies rounding ~150 times,
    still far below the tolerance. sim2's unstable rate is ~0.16 1/s: 5 s.
    """
    s, ref = planned[name]
    c = s.coefficients
    t = np.linspace(0.0, horizon, 101)
    xr = ref.state(t)
    scale = np.max(np.abs(xr), axis=0)

    def run(du):
        sol = solve_ivp(lambda tt, x: dynamics(tt, x, ref.input([tt])[0] + du, c),
                        (0.0, horizon), xr[0], method="LSODA", t_eval=t, rtol=1e-12,
                        atol=1e-18 * scale, jac=lambda tt, x: jacobian_state(x, c))
        assert sol.success
        return np.max(np.abs(sol.y.T - xr) / scale)

    assert run(0.0) < 1e-8
    assert run(1e-7) > 1e-7  # the comparison has teeth: a 1e-7 T/m offset is seen


def test_lemma1_closed_form_17_by_quadrature(planned):
    """chi3 != 0 (sim1), (17):

    x_ri(t) = x_ri(0) + v_ri(0) chi3/chi4 (e^(chi4/chi3 t) - 1) + (c1i + c2i)/chi4
    """
    s, ref = planned["sim1"]
    c = s.coefficients
    (a1, a2), (al1, al2) = c.a, c.alpha
    chi1, _, chi3, chi4 = c.chi
    lam = chi4 / chi3
    assert lam == pytest.approx(-1276.6, abs=0.1)

    def h(tau, i):
        f, fd, fdd = s.gap.jet(tau, 2)
        alpha, a_other = (al1, a2) if i == 0 else (al2, a1)
        return alpha * fdd + alpha * a_other * fd + chi1 / f**4

    x0 = ref.state([0.0])[0]
    for t in (0.004, 0.3, 1.7, 4.0):
        want = ref.state([t])[0]
        for i in range(2):
            near = [max(0.0, t - k / abs(lam)) for k in (40, 10, 3)]
            c1 = quad(lambda tau, i=i, t=t: h(tau, i) * np.exp(lam * (t - tau)), 0.0, t,
                      points=near, limit=400, epsabs=0, epsrel=1e-12)[0]
            c2 = -quad(lambda tau, i=i: h(tau, i), 0.0, t, limit=400, epsabs=0,
                       epsrel=1e-12)[0]
            x = x0[i] + x0[2 + i] * chi3 / chi4 * (np.exp(lam * t) - 1.0) + (c1 + c2) / chi4
            assert x == pytest.approx(want[i], rel=1e-9, abs=1e-12)


def test_lemma1_chi3_zero_case_by_quadrature(planned):
    """chi3 = 0 (sim2): x_ri(t) = x_ri(0) + c2i(t)/chi4 and the velocity is -h_i/chi4."""
    s, ref = planned["sim2"]
    c = s.coefficients
    assert c.same_sensitivity
    (a1, a2), (al1, al2) = c.a, c.alpha
    chi1, chi4 = c.chi1, c.chi4

    def h(tau, i):
        f, fd, fdd = s.gap.jet(tau, 2)
        alpha, a_other = (al1, a2) if i == 0 else (al2, a1)
        return alpha * fdd + alpha * a_other * fd + chi1 / f**4

    x0 = ref.state([0.0])[0]
    for t in (0.0, 0.25, 1.9, 5.0):
        want = ref.state([t])[0]
        for i in range(2):
            c2 = -quad(lambda tau, i=i: h(tau, i), 0.0, t, limit=400, epsabs=0,
                       epsrel=1e-12)[0]
            assert x0[i] + c2 / chi4 == pytest.approx(want[i], rel=1e-9, abs=1e-12)
            assert -h(t, i) / chi4 == pytest.approx(want[2 + i], rel=1e-10)


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_initial_state_follows_the_contract(planned, name):
    s, ref = planned[name]
    c = s.coefficients
    x0 = ref.state([0.0])[0]
    f0, fd0, fdd0 = s.gap.jet(0.0, 2)
    assert x0[0] == s.reference.x1
    assert x0[1] == pytest.approx(x0[0] - f0, rel=1e-14)
    assert x0[3] == pytest.approx(x0[2] - fd0, rel=1e-12)
    if c.same_sensitivity:  # the velocity is fixed by f
        h0 = c.alpha[0] * fdd0 + c.alpha[0] * c.a[1] * fd0 + c.chi1 / f0**4
        assert x0[2] == pytest.approx(-h0 / c.chi4, rel=1e-12)
    else:
        assert x0[2] == s.reference.v1


# ----------------------------------------------------------------------------
# Exact jets against finite differences
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("name, times", [("sim1", (0.002, 0.3, 2.2, 4.9)),
                                         ("sim2", (0.05, 0.9, 2.6, 4.9))])
def test_jets_against_finite_differences(planned, name, times):
    """Central differences of order k of the jet against order k + 1.

    The tolerance is relative to the derivative, plus 1e-9 of its largest
    value over the horizon: the dense output of the planner's ODE solver
    carries rounding noise of ~1e-12 relative, which a difference quotient
    divides by the step (sim1's fast transient, rate chi4/chi3 = -1277 1/s,
    needs a small step near t = 0; elsewhere a larger one keeps the noise
    down).
    """
    _, ref = planned[name]
    grid = np.linspace(0.0, ref.duration, 5001)
    scale = np.max(np.abs(ref.state_jet(grid, 3)), axis=1)  # (4 orders, 4 states)
    uscale = np.max(np.abs(ref.input_jet(grid, 2)), axis=1)
    for t in times:
        h = 1e-6 if t < 0.01 else 1e-4
        side_t = np.array([t - h, t + h])
        jet = ref.state_jet(np.array([t]), 3)[:, 0]  # (4, 4): orders 0..3 of the state
        side = ref.state_jet(side_t, 3)
        ujet = ref.input_jet(np.array([t]), 2)[:, 0]
        uside = ref.input_jet(side_t, 2)
        for k in range(3):
            fd = (side[k, 1] - side[k, 0]) / (2 * h)
            tol = 1e-6 * np.abs(jet[k + 1]) + 1e-9 * scale[k + 1]
            assert np.all(np.abs(fd - jet[k + 1]) <= tol), (t, k, fd, jet[k + 1])
        for k in range(2):
            fd = (uside[k, 1] - uside[k, 0]) / (2 * h)
            assert abs(fd - ujet[k + 1]) <= 1e-6 * abs(ujet[k + 1]) + 1e-9 * uscale[k + 1]
        # the velocity rows of the jet are the derivatives of the position rows
        assert np.array_equal(jet[1, :2], jet[0, 2:])


# ----------------------------------------------------------------------------
# Refusals
# ----------------------------------------------------------------------------


def test_refuses_a_gap_that_is_not_positive():
    c = load_scenario("sim1").coefficients
    with pytest.raises(InputError, match=r"f\(t\) must be > 0 .*f\(2 s\)"):
        plan_reference(c, gap("1e-3*(2 - t)", c), x1_0=5e-3, v1_0=-0.03, duration=5.0)


@pytest.mark.parametrize("text, when", [("1e-3*(12 + log(t))", "t = 0 s"),
                                        ("1e-2/(t - 1)", "t = 1 s")])
def test_refuses_a_gap_that_is_not_finite(text, when):
    c = load_scenario("sim1").coefficients
    with pytest.raises(InputError, match=re.escape(when)):
        plan_reference(c, gap(text, c), x1_0=5e-3, v1_0=-0.03, duration=5.0)


@pytest.mark.parametrize("duration", [0.0, -1.0, float("nan"), float("inf")])
def test_refuses_a_bad_horizon(duration):
    c = load_scenario("sim1").coefficients
    with pytest.raises(InputError, match="duration"):
        plan_reference(c, gap("12e-3", c), x1_0=5e-3, v1_0=-0.03, duration=duration)


def test_refuses_too_few_points(planned):
    s, ref = planned["sim1"]
    with pytest.raises(InputError, match="points"):
        plan_reference(s.coefficients, s.gap, x1_0=5e-3, v1_0=-0.03, duration=1.0, check_points=1)
    for bad in (1, 0, -3, 2.5, True):
        with pytest.raises(InputError, match="points"):
            plan_dict(ref, bad)
    assert len(plan_dict(ref, 2)["t"]) == 2


def test_refuses_a_missing_velocity_when_chi3_is_not_zero():
    c = load_scenario("sim1").coefficients
    with pytest.raises(InputError, match="reference.v1"):
        plan_reference(c, gap("12e-3", c), x1_0=5e-3, v1_0=None, duration=1.0)


def test_plan_json_never_holds_nan(planned):
    """Non-finite values are refused before they reach the JSON."""
    import json

    s, ref = planned["sim2"]
    d = plan_dict(ref, 9, name="sim2", u_max=0.2)
    json.dumps(d, allow_nan=False)  # raises on NaN or inf
    assert len(d["xr"]) == 9 and all(len(row) == 4 for row in d["xr"])


# ----------------------------------------------------------------------------
# Warnings
# ----------------------------------------------------------------------------


def test_warns_about_contact():
    c = load_scenario("sim1").coefficients  # r1 + r2 = 0.765 mm
    ref = plan_reference(c, gap("1e-3*(2 - 1.5*t)", c), x1_0=5e-3, v1_0=-0.03, duration=1.0)
    (w,) = [w for w in ref.warnings if w.startswith("contact")]
    assert "0.765 mm" in w
    # f = 0.765 mm at t = 0.8233 s: the first grid point after it is 0.8235 s
    assert "t = 0.8235 to 1 s" in w


def test_warns_about_unstable_internal_dynamics():
    c = Coefficients(a=(100.0, 200.0), alpha=(100.0, 150.0), e=(3e-8, 1.6e-8))
    assert c.chi4 / c.chi3 == pytest.approx(100.0)
    ref = plan_reference(c, gap("12e-3", c), x1_0=0.0, v1_0=0.0, duration=0.1)
    (w,) = [w for w in ref.warnings if "unstable" in w]
    assert "chi4/chi3 = 100 1/s" in w
    stable = plan_reference(c.replace(alpha=(150.0, 100.0)), gap("12e-3", c), x1_0=0.0, v1_0=0.0,
                            duration=0.1)
    assert not any("unstable" in w for w in stable.warnings)


def test_warns_when_the_reference_input_exceeds_u_max(planned):
    s, ref = planned["sim2"]
    assert s.controller.u_max == 0.2
    (w,) = [w for w in ref.warnings if "u_max" in w]
    # independent location of |u_r| > 0.2 T/m on a fine grid
    t = np.linspace(0.0, 0.5, 50001)
    over = np.abs(ref.input(t)) > 0.2
    start, end = t[over][0], t[over][-1]
    assert 0.1 < start < end < 0.25 and np.all(over[(t >= start) & (t <= end)])
    lo, hi = (float(x) for x in re.search(r"t = ([\d.]+) to ([\d.]+) s", w).groups())
    grid_step = 5.0 / 2000  # the planner checks on 2001 points
    assert abs(lo - start) <= grid_step and abs(hi - end) <= grid_step
    peak = float(re.search(r"max \|u_r\| = ([\d.]+) T/m", w).group(1))
    assert peak == pytest.approx(np.max(np.abs(ref.input(t))), rel=1e-3)
    # sim1's input stays inside the limit
    assert not any("u_max" in w for w in planned["sim1"][1].warnings)


def test_warns_when_det_gamma_vanishes_at_the_critical_gap():
    c = load_scenario("sim1").coefficients
    (fstar,) = critical_gaps(c)
    ref = plan_reference(c, gap(repr(fstar), c), x1_0=5e-3, v1_0=-0.03, duration=1.0)
    (w,) = [w for w in ref.warnings if w.startswith("C3 fails")]
    assert "t = 0 to 1 s" in w
    near = plan_reference(c, gap(repr(1.01 * fstar), c), x1_0=5e-3, v1_0=-0.03, duration=1.0)
    assert not any(w.startswith("C3") for w in near.warnings)


def test_warns_when_a_given_velocity_is_ignored_for_chi3_zero():
    s = load_scenario("sim2")
    ref = plan_reference(s.coefficients, s.gap, x1_0=s.reference.x1, v1_0=-49.4e-3, duration=1.0)
    assert any("is ignored" in w and "-49.4 mm/s" in w for w in ref.warnings)


def test_long_unstable_horizon_gives_the_real_reason():
    """Issue 12: past floating point the planner names chi4/chi3 > 0, not the ODE step size."""
    import warnings

    c = Coefficients(a=(100.0, 200.0), alpha=(100.0, 150.0), e=(3e-8, 1.6e-8))
    lam = c.chi4 / c.chi3
    assert lam > 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no scipy overflow RuntimeWarnings escape
        with pytest.raises(InputError) as exc:
            plan_reference(c, gap("12e-3", c), x1_0=0.0, v1_0=0.0, duration=10.0)
    msg = str(exc.value)
    assert "internal dynamics unstable" in msg and f"chi4/chi3 = {lam:.4g} 1/s > 0" in msg
    assert "spacing" not in msg
    t_fail = float(re.search(r"floating point at t = ([0-9.eE+-]+) s", msg).group(1))
    # exp(lam t) times the reference's scale reaches ~1e308 near t = 709 / lam
    assert 0.5 * 709 / lam < t_fail < 10.0


KEYWORD_ONLY = [
    (plan_reference, ["x1_0", "v1_0", "duration", "u_max", "check_points", "rtol"]),
    (controllability.check_conditions, ["det", "gamma"]),
    (ltv.LTVSystem.transition_matrix, ["rtol", "atol", "ivp_method"]),
    (limits.input_reach, ["alpha", "a", "duration", "u"]),
    (limits.check_samples, ["duration", "sample_time"]),
    (limits.check_window, ["duration"]),
    (limits.check_gap_rates, ["duration"]),
    (limits.scales_of, ["u_max"]),
    (joining.join_gap, ["join_time"]),
    (joining.plan_from_state, ["duration", "join_time"]),
    (joining.measured_reference, ["duration", "join_time"]),
    (joining.shift_gap, ["delay"]),
    (plant.dynamics, ["vf"]),
    (plant.scalar_dynamics, ["vf", "w"]),
    (row.dynamics, ["vf"]),
    (row.solution_jet, ["vf"]),
    (lqr.process_noise_covariance, ["accel_std"]),
    (parameters.interaction_coefficient, ["moment_i", "moment_j", "mass_i"]),
    (gramians.sliding_gramian, ["window"]),
]


@pytest.mark.parametrize("func, names", KEYWORD_ONLY,
                         ids=[f"{f.__module__[14:]}.{f.__qualname__}" for f, _ in KEYWORD_ONLY])
def test_floats_are_keyword_only(func, names):
    # issue 12: no float (time, state, tolerance) is passed by position
    params = inspect.signature(func).parameters
    assert [n for n in names if params[n].kind is not inspect.Parameter.KEYWORD_ONLY] == []


def test_plan_reference_refuses_positional_floats():
    s = load_scenario("sim1")
    with pytest.raises(TypeError, match="positional"):
        plan_reference(s.coefficients, s.gap, s.reference.x1, s.reference.v1, 0.1)
