"""Reachability verdicts: necessary conditions, then the optimal-control certificate."""

from __future__ import annotations

import functools
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lti_microbots.model import row as rowmod
from lti_microbots.model.invariants import q_coordinates
from lti_microbots.planning.optimal_problem import (
    OptimalControlProblem,
    TerminalTarget,
    join_problem,
    maneuver_problem,
)
from lti_microbots.planning.reachability import input_bound_check, reachability
from lti_microbots.scenario.load import load_scenario
from lti_microbots.studies.controllability import plan_scenario

ROOT = Path(__file__).resolve().parents[1]


@functools.cache
def _scenario(name):
    s = load_scenario(name)
    return s, plan_scenario(s)


def _join(name, T):
    s, ref = _scenario(name)
    return join_problem(s.coefficients, s.simulation.x0, ref, T, u_max=0.2, margin=5e-4)


def test_input_bound_excludes_a_far_target_before_any_solve():
    p = _join("sim2", 0.1)
    far = np.array(p.target.values) + np.array([0.5, 0.5, 0.0, 0.0])
    v = reachability(p.replace(target=TerminalTarget("state", tuple(far))))
    assert v.verdict == "unreachable" and v.reason.startswith("input bound: q1 must move")
    assert v.plan is None and v.invariant is None


def test_input_bound_contains_simulated_motions():
    s, ref = _scenario("sim1")
    x0 = ref.state(0.0)[0]
    rng = np.random.default_rng(4)
    levels = rng.uniform(-0.2, 0.2, 6)
    T = 0.06
    sol = solve_ivp(lambda t, x: rowmod.dynamics(t, x, levels[min(int(t * 100), 5)],
                                                 s.coefficients, vf=0.003),
                    (0.0, T), x0, method="DOP853", rtol=1e-11, atol=1e-14)
    p = OptimalControlProblem(s.coefficients, tuple(x0),
                              TerminalTarget("state", tuple(sol.y[:, -1])), T, 6, 0.2, 0.0,
                              vf=0.003)
    b = input_bound_check(p)
    assert b.passes
    dq = q_coordinates(sol.y[:, -1], s.coefficients) - q_coordinates(x0, s.coefficients)
    np.testing.assert_allclose(b.needed, dq - 0.003 * T, rtol=1e-12)
    assert np.all(b.lower <= b.needed) and np.all(b.needed <= b.upper)


def test_invariant_excludes_a_target_with_larger_w():
    p = _join("sim2", 1.0)
    v = reachability(p.replace(target=TerminalTarget("state", p.x0)))  # stay put: W fixed
    assert v.verdict == "unreachable" and v.reason.startswith("invariant: basis member 1")
    assert v.plan is None and v.invariant.verdict == "unreachable"


def test_reachable_join_with_its_minimum_time():
    p = _join("sim1", 0.5)
    v = reachability(p, make_problem=lambda T: _join("sim1", T), time_bracket=(0.2, 0.5),
                     time_tol=0.02)
    assert v.verdict == "reachable" and v.plan.success
    assert v.invariant.verdict == "reachable-not-excluded" and v.input_bound.passes
    assert 0.2 < v.minimum_time <= 0.5
    assert v.minimum.best.success and v.minimum.best.replay_terminal_miss <= 1e-6
    assert v.minimum.infeasible_time is not None
    assert v.minimum.infeasible_time < v.minimum_time <= v.minimum.infeasible_time + 0.02


def test_a_warm_start_reaches_the_same_plan():
    """Started from a met plan's input (what ``plan`` passes from the maneuver planner), the
    fixed-horizon solve finds the same optimum as from zero, in fewer iterations."""
    p = _join("sim1", 0.5)
    cold = reachability(p, search_minimum_time=False)
    warm = reachability(p, search_minimum_time=False, initial_guess=cold.plan.u)
    assert cold.verdict == warm.verdict == "reachable"
    assert warm.plan.energy == pytest.approx(cold.plan.energy, rel=1e-8)
    np.testing.assert_allclose(warm.plan.u, cold.plan.u, rtol=0, atol=1e-6)  # T/m
    assert warm.plan.iterations < cold.plan.iterations


def test_unfound_join_is_undecided_with_the_closest_approach():
    v = reachability(_join("sim2", 1.0))
    assert v.verdict == "undecided" and "Infeasible_Problem_Detected" in v.reason
    assert v.minimum_time is None and not v.plan.success
    assert v.closest.problem.objective == "terminal"
    assert v.closest.replay_terminal_miss > 1e-6  # it really does not get there


@pytest.mark.slow
def test_row_maneuvers():
    out = {}
    for name in ("row3", "row4"):
        s = load_scenario(str(ROOT / "analysis" / "scenarios" / f"{name}.toml"))
        p = maneuver_problem(s.row, s.maneuver, u_max=s.controller.u_max, piece=0.02)
        out[name] = reachability(p, time_bracket=(1.0, 2.0), time_tol=0.25)
    assert out["row3"].verdict == "reachable" and out["row3"].minimum_time <= 2.0
    assert out["row3"].plan.replay_terminal_miss <= 1e-9
    r4 = out["row4"]
    assert r4.verdict == "undecided" and r4.minimum_time is None
    assert r4.closest.success and r4.closest.replay_terminal_miss > 1e-4


@pytest.mark.slow
def test_benchmark_script_quick(tmp_path):
    spec = importlib.util.spec_from_file_location("bench_optimal",
                                                  ROOT / "analysis" / "bench_optimal.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    result = mod.main(["--quick", "--pieces", "4", "--out", str(tmp_path)])
    saved = json.loads((tmp_path / "optimal.json").read_text())
    assert saved["side_by_side"]["ratio"] == pytest.approx(result["side_by_side"]["ratio"])
    assert saved["side_by_side"]["casadi_success"] and saved["sim2_joins"][0]["success"]
    assert "generated_by" in saved
