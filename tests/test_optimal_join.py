"""``[reference] start = "optimal"``: the optimal join from x0 onto the reference (issue 19).

The plan is checked against routes it does not use: its states against an
LSODA integration of (6) under the same held input, its end against the
reference's own state, its bounds on a dense grid; the closed loop from Table
I's x0 against the issue's goal (noise-free final error below 10 um).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from lti_microbots.base.errors import ComputationError, InputError
from lti_microbots.cli.entry import main
from lti_microbots.engine.simulation import (
    prepare_loop,
    reference_start,
    scenario_reference,
    simulate,
)
from lti_microbots.model.plant import dynamics
from lti_microbots.planning.optimal_join import (
    JOIN_MARGIN,
    PLAN_INPUT_SHARE,
    OptimalJoinReference,
)
from lti_microbots.planning.trajectory import Reference
from lti_microbots.scenario.load import load_scenario


@pytest.fixture(scope="module")
def sim2_join():
    s = load_scenario("sim2").with_controller(kind="tvlqr").with_simulation(sample_time=1e-2)
    return s, scenario_reference(s)


def test_tvlqr_and_lqg_start_optimal_by_default_backstepping_does_not():
    s = load_scenario("sim2")
    assert s.start is None  # the file says nothing: the kind decides
    assert reference_start(s, "tvlqr") == reference_start(s, "lqg") == "optimal"
    assert reference_start(s, "backstepping") == "reference"
    assert reference_start(s.with_reference(start="reference"), "tvlqr") == "reference"


def test_the_join_is_a_solution_of_6_that_lands_on_the_reference(sim2_join):
    s, ref = sim2_join
    assert isinstance(ref, OptimalJoinReference) and ref.join_time == 2.0
    c, plan = s.coefficients, ref.plan
    assert plan.success and plan.status == "Solve_Succeeded"
    # another solver (LSODA) under the same held input reproduces the plan's states
    u = plan.u
    nodes = plan.t_nodes

    def rhs(t, x):
        k = min(np.searchsorted(nodes, t, side="right") - 1, u.size - 1)
        return dynamics(t, x, u[k], c)

    t_check = nodes[::20]
    other = np.empty((t_check.size, 4))
    other[0] = s.simulation.x0
    for i in range(1, t_check.size):  # piece by piece (the input jumps at the nodes)
        x = other[i - 1]
        for k in range(20 * (i - 1), 20 * i):
            x = solve_ivp(rhs, (nodes[k], nodes[k + 1]), x, method="LSODA", rtol=1e-11,
                          atol=[1e-14, 1e-14, 1e-13, 1e-13]).y[:, -1]
        other[i] = x
    got = ref.state(t_check)
    assert_allclose(got[:, :2], other[:, :2], rtol=0, atol=1e-9)
    assert_allclose(got[:, 2:], other[:, 2:], rtol=0, atol=1e-7)
    # it starts at x0 and ends on the reference's own state at the join time
    assert_allclose(ref.state(0.0)[0], s.simulation.x0, rtol=0, atol=1e-15)
    end = ref._dense(np.array([ref.join_time]))[:, 0]
    assert np.max(np.abs(end[:2] - ref.base.state(ref.join_time)[0, :2])) < 1e-6
    assert ref.join_miss < 1e-6
    # within its bounds on a dense grid: |u| <= 0.9 u_max, the gap clear of contact
    dense = np.linspace(0.0, ref.join_time, 4001, endpoint=False)
    assert np.max(np.abs(ref.input(dense))) <= PLAN_INPUT_SHARE * s.controller.u_max + 1e-12
    assert np.min(ref.gap_values(dense)) >= c.contact_distance + JOIN_MARGIN - 1e-9
    # after the join it is the reference itself
    after = np.linspace(ref.join_time, s.simulation.duration, 50)
    assert np.array_equal(ref.state(after), ref.base.state(after))
    assert np.array_equal(ref.input(after), ref.base.input(after))


def test_sim2_tvlqr_from_table_i_x0_meets_the_issue_goal(sim2_join):
    """Issue 19: noise-free final position error below 10 um at 10 ms (it was 7.1 mm)."""
    s, ref = sim2_join
    plan = prepare_loop(s, reference=ref)
    r = simulate(s, plan=plan, noise_std=0.0)
    assert r.verdict == "converged" and not r.saturated.any()
    assert r.final_position_error < 10e-6
    # the same scenario on the paper's reference (start = reference) does not converge
    s_ref = s.with_reference(start="reference")
    with pytest.warns(Warning):
        r_ref = simulate(s_ref, noise_std=0.0)
    assert r_ref.final_position_error > 1e-3


def test_x0_on_the_reference_plans_no_join():
    s = load_scenario("sim1").with_controller(kind="tvlqr")
    base = scenario_reference(s, start="reference")
    on = s.with_simulation(x0=tuple(base.state(0.0)[0]))
    assert isinstance(scenario_reference(on), Reference)


def test_an_infeasible_join_is_refused_with_the_reason():
    s = (load_scenario("sim2").with_controller(kind="tvlqr")
         .with_reference(start="optimal", join_time=0.05))
    with pytest.raises(ComputationError, match="no join onto the reference by join_time = "
                                               "0.05 s") as info:
        scenario_reference(s)
    assert info.value.partial is not None and not info.value.partial.success


def test_the_default_join_falls_back_to_the_reference_and_says_why():
    """As the kind's default (start not given) a join that cannot be made leaves the
    reference as planned, with a warning that says why; asked for, it is an error (above)."""
    s = load_scenario("sim2").with_controller(kind="tvlqr").with_reference(join_time=0.05)
    ref = scenario_reference(s)
    assert isinstance(ref, Reference)
    assert any(w.startswith("start: the default optimal join from x0 was not planned (no "
                            "join onto the reference by join_time = 0.05 s")
               for w in ref.warnings)
    short = (load_scenario("sim2").with_controller(kind="tvlqr")
             .with_simulation(duration=0.5, stats_window=(0.0, 0.5)))
    ref = scenario_reference(short)  # 2 s does not fit in 0.5 s: not even tried
    assert isinstance(ref, Reference)
    assert any("the join time 2 s is not inside the horizon 0.5 s" in w for w in ref.warnings)


def test_backstepping_cannot_follow_an_optimal_start():
    s = load_scenario("sim1").with_reference(start="optimal")
    with pytest.raises(InputError, match="reference.start = 'optimal': is not offered by the "
                                         "backstepping controller"):
        prepare_loop(s)


def test_the_command_line_start_flags(capsys):
    code = main(["simulate", "sim1", "--start", "optimal"])
    err = capsys.readouterr().err
    assert code == 2 and "--start = 'optimal'" in err and err.count("\n") == 1
    code = main(["simulate", "sim2", "--controller", "tvlqr", "--start", "optimal",
                 "--join-time", "0.05"])
    err = capsys.readouterr().err
    assert code == 1 and "no join onto the reference" in err and err.count("\n") == 1


@pytest.mark.slow
def test_simulate_json_says_where_the_reference_started(capsys):
    code = main(["simulate", "sim1", "--controller", "tvlqr", "--noise-std", "0",
                 "--sample-time", "0.01", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["verdict"] == "converged"
    assert out["start"] == "optimal" and out["join_time"] == 2.0
    assert out["join_miss"] < 1e-6 and out["join_max_abs_u"] <= 0.18 + 1e-12
    assert out["units"]["join_time"] == "s"
