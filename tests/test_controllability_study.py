"""The computations behind ``plan`` and ``controllability`` (lti_microbots.studies.controllability).

Each is checked against an independent route: the planner against
plan_reference, the open-loop replay against python-control's
input_output_response of the plant, the scaled Gramians against the
congruence S^-1 W S^-1 of the SI Gramian, the growth rate against the
eigenvalues of the plant's own Jacobian.
"""

from __future__ import annotations

import dataclasses

import control
import numpy as np
import pytest

from lti_microbots.base.errors import InputError
from lti_microbots.ltv.controllability import analyze_controllability
from lti_microbots.model.plant import jacobian_state, plant_system
from lti_microbots.planning.trajectory import plan_reference
from lti_microbots.reports.controllability import cross_check_agreement, gramian_json
from lti_microbots.scenario.load import load_scenario
from lti_microbots.studies.controllability import (
    MM_SCALING,
    CrossCheckRun,
    OpenLoopReplay,
    ScaledGramians,
    default_replay_horizon,
    frozen_growth_rate,
    gramian_cross_check,
    plan_scenario,
    replay_open_loop,
    scaled_gramians,
)


@pytest.fixture(scope="module")
def reference(short):
    return plan_scenario(short)


@pytest.fixture(scope="module")
def analysis(reference):
    return analyze_controllability(reference, 21, sliding_points=5)


def test_plan_scenario_is_plan_reference_of_the_scenario(short, reference):
    direct = plan_reference(short.coefficients, short.gap, x1_0=short.reference.x1,
                            v1_0=short.reference.v1, duration=short.simulation.duration,
                            u_max=short.controller.u_max)
    t = np.linspace(0.0, 0.3, 31)
    np.testing.assert_array_equal(reference.state(t), direct.state(t))
    np.testing.assert_array_equal(reference.input(t), direct.input(t))
    assert reference.warnings == direct.warnings
    shorter = plan_scenario(short, duration=0.1)
    assert shorter.duration == pytest.approx(0.1)


def test_replay_open_loop_agrees_with_python_control(reference):
    rep = replay_open_loop(reference, 0.05, points=51)
    assert isinstance(rep, OpenLoopReplay)
    with pytest.raises(dataclasses.FrozenInstanceError):
        rep.horizon = 1.0
    assert rep.horizon == pytest.approx(0.05) and rep.t.shape == (51,)
    assert rep.x.shape == (51, 4)
    xr = reference.state(rep.t)
    # its error figures are those of its own trajectory
    np.testing.assert_allclose(rep.max_abs_error, np.abs(rep.x - xr).max(axis=0), rtol=0,
                               atol=0)
    assert np.max(rep.max_rel_error) < 1e-6  # the plan satisfies (6)
    # independent route: python-control integrates the nonlinear plant with u = u_r(t)
    # (its input is interpolated linearly between samples, an O(h^2) error: about 2e-6 of
    # the state at 100 sub-samples, 5e-7 at 200; a fine grid, compared on rep.t)
    t = np.linspace(0.0, rep.horizon, 200 * (rep.t.size - 1) + 1)
    resp = control.input_output_response(
        plant_system(reference.coefficients), t, np.vstack([reference.input(t), 0 * t]),
        X0=xr[0], solve_ivp_method="LSODA", solve_ivp_kwargs={"rtol": 1e-11, "atol": 1e-14})
    states = np.asarray(resp.states).T[::200]
    scale = np.max(np.abs(xr), axis=0)
    assert np.max(np.abs(states - rep.x) / scale) < 2e-6


def test_replay_open_loop_notices_a_wrong_reference(reference):
    """A reference whose input is off by 10 % is not tracked by the open loop."""
    good = replay_open_loop(reference, 0.05)

    class Scaled:
        def __init__(self, ref):
            self._ref = ref

        def __getattr__(self, name):
            return getattr(self._ref, name)

        def input(self, t):
            return 1.1 * self._ref.input(t)

    bad = replay_open_loop(Scaled(reference), 0.05)
    assert np.max(bad.max_rel_error) > 1e3 * max(np.max(good.max_rel_error), 1e-12)


@pytest.mark.parametrize("kw, key", [({"points": 1}, "points"), ({"horizon": 0.0}, "horizon"),
                                     ({"horizon": float("nan")}, "horizon")])
def test_replay_open_loop_refuses_bad_settings(reference, kw, key):
    args = {"horizon": 0.05} | kw
    horizon = args.pop("horizon")
    with pytest.raises(InputError) as info:
        replay_open_loop(reference, horizon, **args)
    assert str(info.value).startswith(f"{key} = ")


def test_scaled_gramians_are_the_congruence_of_the_si_gramian(reference, analysis):
    sg = scaled_gramians(reference, analysis, sliding=False)
    assert isinstance(sg, ScaledGramians) and sg.scaling == MM_SCALING
    assert sg.sliding is None and sg.sliding_t is None
    s = np.asarray(MM_SCALING)
    W_si = analysis.gramian.W
    expected = W_si / np.outer(s, s)  # diag(1/s) W diag(1/s)
    np.testing.assert_allclose(sg.gramian.W, expected, rtol=1e-6,
                               atol=1e-9 * np.max(np.abs(expected)))
    # a non-uniform scaling: the same congruence
    s2 = (1e-3, 2e-3, 1e-2, 5e-2)
    sg2 = scaled_gramians(reference, analysis, s2, sliding=False)
    expected2 = W_si / np.outer(s2, s2)
    np.testing.assert_allclose(sg2.gramian.W, expected2, rtol=1e-6,
                               atol=1e-9 * np.max(np.abs(expected2)))


def test_scaled_sliding_gramians_follow_the_si_windows(reference, analysis):
    sg = scaled_gramians(reference, analysis)
    np.testing.assert_array_equal(sg.sliding_t, analysis.sliding_t)
    assert sg.sliding_eigenvalues.shape == (analysis.sliding_t.size, 4)
    ratio = sg.sliding_eigenvalues / np.asarray(analysis.sliding_eigenvalues)
    ok = np.asarray(sg.sliding.resolved) & np.asarray(analysis.sliding.resolved)
    assert ok.any()
    np.testing.assert_allclose(ratio[ok], 1e6, rtol=1e-4)  # uniform mm scaling: x 1e6


def test_gramian_cross_check_runs_and_agrees(reference, analysis):
    runs = gramian_cross_check(reference, main=analysis.gramian,
                               runs=(("LSODA", 1e-13), ("Radau", 1e-9)))
    assert [type(r) for r in runs] == [CrossCheckRun, CrossCheckRun]
    assert runs[0].gramian is analysis.gramian  # the main run is not recomputed
    assert (runs[1].method, runs[1].rtol) == ("Radau", 1e-9)
    assert runs[1].gramian.rtol == 1e-9
    dicts = [dict(gramian_json(r.gramian), method=r.method, rtol=r.rtol) for r in runs]
    assert cross_check_agreement(dicts[0], dicts[1:]) == []


def test_frozen_growth_rate_is_the_largest_real_eigenvalue_of_the_jacobian(reference):
    t = np.linspace(0.0, reference.duration, 201)
    x = reference.state(t)
    c = reference.coefficients
    direct = max(np.max(np.real(np.linalg.eigvals(jacobian_state(xi, c)))) for xi in x)
    assert frozen_growth_rate(reference) == pytest.approx(direct, rel=1e-9, abs=1e-9)


def test_default_replay_horizon(reference):
    T = reference.duration
    assert default_replay_horizon(reference, 0.0) == T  # no growth: the whole horizon
    assert default_replay_horizon(reference, 1e3) == pytest.approx(5e-3)  # e^5 at most
    assert default_replay_horizon(reference, -5.0) == T


def test_sim2_plan_scenario_warns_about_the_limit():
    ref = plan_scenario(load_scenario("sim2"))
    assert any("u_max" in w for w in ref.warnings)
