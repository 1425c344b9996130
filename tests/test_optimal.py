"""Nonlinear optimal control of the row by CasADi + IPOPT: replay, failures, cross-checks."""

from __future__ import annotations

import functools

import control
import numpy as np
import pytest

from lti_microbots.base.errors import ComputationError, InputError
from lti_microbots.model.row import gaps
from lti_microbots.planning import optimal as opt
from lti_microbots.planning.optimal_problem import (
    OptimalControlProblem,
    TerminalTarget,
    join_problem,
    maneuver_problem,
)
from lti_microbots.scenario.load import load_scenario
from lti_microbots.studies.controllability import plan_scenario


@functools.cache
def _scenario(name):
    s = load_scenario(name)
    return s, plan_scenario(s)


@functools.cache
def _sim2_join(T):
    s, ref = _scenario("sim2")
    p = join_problem(s.coefficients, s.simulation.x0, ref, T, u_max=0.2, margin=5e-4)
    return opt.solve_optimal(p)


def _small_problem(M=5, T=0.05, seed=0, vf=0.0, **changes):
    """sim1 from its reference state to where a known (seeded) input takes it: feasible."""
    s, ref = _scenario("sim1")
    x0 = ref.state(0.0)[0]
    mid = np.linspace(0.0, T, M, endpoint=False) + T / (2 * M)
    u_known = ref.input(mid) + np.random.default_rng(seed).uniform(-0.02, 0.02, M)
    p0 = OptimalControlProblem(s.coefficients, tuple(x0), TerminalTarget("state", tuple(x0)),
                               T, M, 0.2, 5e-4, vf=vf)
    x_t = opt.replay(p0, u_known).x[-1]
    return p0.replace(target=TerminalTarget("state", tuple(x_t)), **changes), u_known


def test_join_replays_where_the_solver_says():
    res = _sim2_join(1.5)
    assert res.success, res.message
    assert res.status == opt.SUCCESS_STATUS
    assert res.replay_discrepancy <= 1e-9
    assert res.replay_terminal_miss <= 1e-9
    # the replay at every node agrees with the solver's node states: q = p + v/a (the slow
    # coordinates) to 1e-9 m; p alone to 1e-8 m (RK4 on the first piece's fast drag
    # transient from v(0) = -0.2 m/s shifts p and v/a in opposite ways, by a few nm)
    rep = res.replay_result
    at_nodes = np.array([rep.x[np.argmin(np.abs(rep.t - t))] for t in res.t_nodes])
    a = np.array(res.problem.coefficients.a)

    def q(x):
        return x[:, :2] + x[:, 2:] / a

    assert np.max(np.abs(q(at_nodes) - q(res.x_nodes))) <= 1e-9
    assert np.max(np.abs(at_nodes[:, :2] - res.x_nodes[:, :2])) <= 1e-8
    assert res.max_input_ratio <= 1.0 + 1e-6
    assert res.min_clearance >= 5e-4 * (1 - 1e-6)
    assert res.replay_min_clearance > 0


@pytest.mark.slow
def test_input_peak_grows_as_the_join_shortens_and_saturates():
    peaks = [_sim2_join(T).max_input_ratio for T in (3.0, 2.0, 1.5)]
    assert peaks[0] < peaks[1] < 1.0
    assert peaks[2] == pytest.approx(1.0, abs=1e-6)
    assert _sim2_join(3.0).success and _sim2_join(2.0).success


def test_infeasible_join_is_reported_as_failure():
    res = _sim2_join(1.0)
    assert not res.success
    assert res.status != opt.SUCCESS_STATUS
    assert "IPOPT" in res.message
    with pytest.raises(ComputationError, match="optimal control failed") as info:
        res.raise_on_failure()
    assert info.value.partial is res
    assert _sim2_join(1.5).raise_on_failure() is _sim2_join(1.5)


def test_time_response():
    res = _sim2_join(2.0)
    resp = res.to_time_response()
    assert isinstance(resp, control.TimeResponseData)
    assert resp.states.shape == (4, res.t_nodes.size)
    assert list(resp.output_labels) == ["p1", "p2", "v1", "v2"]
    np.testing.assert_array_equal(np.asarray(resp.inputs).reshape(-1)[:-1], res.u)
    assert resp.success


def test_gap_target_of_a_row():
    s = load_scenario("analysis/scenarios/row3.toml")
    p = maneuver_problem(s.row, s.maneuver, u_max=s.controller.u_max, piece=0.02)
    res = opt.solve_optimal(p)
    assert res.success, res.message
    assert np.isnan(res.terminal_velocity_miss)
    want = gaps(np.asarray(s.maneuver.x0)) + np.asarray(s.maneuver.gap_change)
    np.testing.assert_allclose(gaps(res.replay_result.x[-1]), want, atol=1e-9, rtol=0)


def test_blood_velocity_is_in_the_transcription_and_the_replay():
    p, _ = _small_problem(vf=0.01, substeps=30)  # transients at every node: finer RK4
    res = opt.solve_optimal(p)
    assert res.success and res.replay_discrepancy <= 1e-9
    without = opt.replay(p.replace(vf=0.0), res.u).x[-1]
    assert np.max(np.abs(without[:2] - np.asarray(p.target.values)[:2])) > 1e-6


def test_free_final_time_matches_bisection():
    p, _ = _small_problem(M=6, T=0.06, seed=1)
    target = p.target
    free = opt.solve_optimal(p.replace(objective="time", horizon=None, time_bounds=(0.01, 0.06)))
    assert free.success, free.message
    bis = opt.minimum_time(lambda T: p.replace(horizon=T), 0.01, 0.06, tol=1e-4)
    assert bis.minimum_time is not None and bis.best.success
    assert bis.minimum_time - 1e-4 <= free.horizon <= bis.minimum_time + 1e-6
    assert free.max_input_ratio == pytest.approx(1.0, abs=1e-6)  # time-optimal: saturated
    assert free.problem.target == target and free.objective == free.horizon


def test_weighted_terminal_cost():
    p, _ = _small_problem()
    w = TerminalTarget("state", p.target.values, weights=(1e4, 1e4, 1.0, 1.0))
    soft = opt.solve_optimal(p.replace(target=w))
    hard = opt.solve_optimal(p)
    assert soft.success and hard.success
    assert soft.energy <= hard.energy * (1 + 1e-9)
    assert soft.terminal_miss < 1e-5  # m: the heavy weights nearly enforce it
    only = opt.solve_optimal(p.replace(target=w, objective="terminal"))
    assert only.success and only.terminal_cost < 1e-12


@pytest.mark.slow
def test_agrees_with_python_control_solve_ocp():
    from lti_microbots.planning.optimal_pycontrol import solve_with_python_control

    p, _ = _small_problem(M=5, T=0.05, substeps=60)  # RK4 error far below SLSQP's
    mine = opt.solve_optimal(p)
    theirs = solve_with_python_control(p)
    assert mine.success and theirs.success
    # SLSQP with finite-difference gradients resolves u to about 1e-5 relative
    np.testing.assert_allclose(theirs.u, mine.u, atol=1e-5, rtol=0)
    assert theirs.energy == pytest.approx(mine.energy, rel=1e-6)
    np.testing.assert_allclose(theirs.x_nodes[-1, :2], mine.x_nodes[-1, :2], atol=1e-9)


@pytest.mark.parametrize("change, key", [
    ({"horizon": -1.0}, "horizon"),
    ({"pieces": 0}, "pieces"),
    ({"margin": -1e-4}, "margin"),
    ({"u_max": 0.0}, "u_max"),
    ({"u_max": -0.1}, "u_max"),
    ({"objective": "fastest"}, "objective"),
    ({"objective": "time"}, "time_bounds"),
    ({"objective": "terminal"}, "objective"),
    ({"substeps": 0}, "substeps"),
    ({"x0": (1.0, 2.0)}, "x0"),
    ({"margin": 1.0}, "x0 gap[0]"),
])
def test_bad_inputs_name_the_key(change, key):
    p, _ = _small_problem()
    with pytest.raises(InputError) as info:
        p.replace(**change)
    assert info.value.key == key


def test_bad_input_messages_are_scipy_style():
    p, _ = _small_problem()
    with pytest.raises(InputError, match=r"^u_max = -0.1 T/m: must be > 0$"):
        p.replace(u_max=-0.1)
    with pytest.raises(InputError, match=r"^target.kind = 'speed': must be one of"):
        TerminalTarget("speed", (1.0,))
    with pytest.raises(InputError, match=r"^max_iterations"):
        opt.solve_optimal(p, max_iterations=0)
    with pytest.raises(InputError, match=r"^t_low, t_high"):
        opt.minimum_time(lambda T: p, 1.0, 0.5)


def test_replay_that_touches_before_the_first_sample_of_a_piece():
    """Robots 3 mm apart meet within ~2 ms under u = 0: solve_ivp stops before the first
    dense sample of the 0.1 s piece (its t, y are then empty lists); the replay says
    where, the contact time found by an event-free integration of the gap."""
    from scipy.integrate import solve_ivp

    from lti_microbots.model import row as rowmod

    c = load_scenario("analysis/scenarios/row3.toml").row
    x0 = (0.0, -3e-3, -6e-3, 0.0, 0.0, 0.0)
    p = OptimalControlProblem(c, x0, TerminalTarget("gaps", (3e-3, 3e-3)), 1.0, 10, 0.01)
    rep = opt.replay(p, np.zeros(10))
    assert not rep.completed and rep.message.startswith("contact at t = ")
    t_stop = float(rep.message.split("= ")[1].split(" s")[0])
    sol = solve_ivp(lambda t, x: rowmod.dynamics(t, x, 0.0, c), (0.0, t_stop * 0.999), x0,
                    method="LSODA", rtol=1e-10, atol=1e-14)
    contact = np.asarray(c.contact_distances)
    assert sol.success and np.all(gaps(sol.y[:, -1]) > contact)  # clear just before it
    sol = solve_ivp(lambda t, x: rowmod.dynamics(t, x, 0.0, c), (0.0, t_stop * 1.001), x0,
                    method="LSODA", rtol=1e-10, atol=1e-14)
    assert np.any(gaps(sol.y[:, -1]) < contact)  # and touching just after it
    assert 0.0 < t_stop < 0.1 / 8 and rep.t.tolist() == [0.0]
