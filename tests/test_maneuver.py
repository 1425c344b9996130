"""Maneuvers of N robots: planning, linearization jets, controllability, tracking, CLI."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lti_microbots.base.errors import ComputationError, InputError
from lti_microbots.cli.entry import main
from lti_microbots.engine import simulation as mt
from lti_microbots.model import row
from lti_microbots.model.parameters import RowDesign
from lti_microbots.planning import maneuver as mp
from lti_microbots.planning import maneuver_linearization as ml
from lti_microbots.scenario.load import ManeuverSpec

DESIGN = RowDesign.from_lists([0.30e-3, 0.36e-3, 0.42e-3], [0.6, 0.8, 0.97], [0.5] * 3)
C3 = row.RowCoefficients.from_design(DESIGN)
SPEC = ManeuverSpec((0.0, -15e-3, -30e-3), (0.0,) * 3, (1e-3, 1e-3), 1.0, 10, 1e-4)
SAME = row.RowCoefficients.from_design(RowDesign.from_lists([0.36e-3] * 3, [0.8] * 3,
                                                            [0.5] * 3))


@pytest.fixture(scope="module")
def plan():
    # the constant start (the default least-squares warm start is exercised by the CLI
    # test and reaches the same optimum here, measured 0.0117 T^2/m^2 s both ways)
    return mp.plan_maneuver(C3, SPEC, u_max=0.5, warm_start="constant")


def test_plan_meets_its_conditions(plan):
    assert plan.success, plan.message
    assert np.all(np.abs(plan.u) <= 0.9 * 0.5 + 1e-12)  # the headroom
    # independent route: RK45 on the plant, interval by interval, with the planned input
    x = SPEC.x0
    for k, uk in enumerate(plan.u):
        sol = solve_ivp(lambda t, y, uk=uk: row.dynamics(t, y, uk, C3),
                        (plan.t_nodes[k], plan.t_nodes[k + 1]), x, method="RK45",
                        rtol=1e-10, atol=1e-14)
        x = sol.y[:, -1]
    target = row.gaps(SPEC.x0) + 1e-3
    assert np.max(np.abs(row.gaps(x) - target)) <= 2e-6
    assert np.max(np.abs(plan.gap_miss)) <= 1e-6
    assert np.allclose(plan.state(plan.duration), x, rtol=1e-6, atol=1e-9)
    assert plan.min_clearance > 0
    assert plan.energy == pytest.approx(np.sum(plan.u**2) * 0.1)


def test_the_ipopt_route_meets_the_slsqp_optimum(plan):
    """The default route (IPOPT on CasADi multiple shooting, its input replayed exactly)
    against SLSQP on the exact single shooting (the fixture): the same energy to 1e-7
    relative and the same inputs to 1e-6 of u_max (the RK4 transcription and each
    optimizer's own tolerance), the terminal gaps met to 1e-9 m on the exact replay."""
    ipopt = mp.plan_maneuver(C3, SPEC, u_max=0.5)
    assert ipopt.success and "IPOPT (Solve_Succeeded" in ipopt.message
    assert abs(ipopt.energy - plan.energy) <= 1e-7 * plan.energy
    assert np.max(np.abs(ipopt.u - plan.u)) <= 1e-6 * 0.5
    assert np.max(np.abs(ipopt.gap_miss)) <= 1e-9
    assert np.all(np.abs(ipopt.u) <= 0.9 * 0.5)  # the headroom bound


def test_the_ipopt_route_falls_back_to_slsqp():
    """Where IPOPT's problem cannot be posed (settle: equal velocities, which its gap target
    does not express; a transcription past MAX_SHOOTING_STEPS) the SLSQP route runs."""
    from lti_microbots.base import limits

    assert mp._ipopt_plan(C3, SPEC, 0.45) is not None
    old = limits.MAX_SHOOTING_STEPS
    try:
        limits.MAX_SHOOTING_STEPS = 10
        assert mp._ipopt_plan(C3, SPEC, 0.45) is None
        fallback = mp.plan_maneuver(C3, SPEC, u_max=0.5, warm_start="constant")
    finally:
        limits.MAX_SHOOTING_STEPS = old
    assert fallback.success and "IPOPT" not in fallback.message
    with pytest.raises(InputError, match="method = 'casadi': must be one of ipopt, slsqp"):
        mp.plan_maneuver(C3, SPEC, u_max=0.5, method="casadi")


def test_shot_sensitivities_against_finite_differences():
    t_nodes = np.linspace(0, 0.2, 5)
    u = np.array([0.05, -0.1, 0.02, 0.08])
    xs, S = mp._shoot(C3, SPEC.x0, t_nodes, u, rtol=1e-11)
    for j in range(u.size):
        du = np.zeros(u.size)
        du[j] = 1e-4
        xp, _ = mp._shoot(C3, SPEC.x0, t_nodes, u + du, rtol=1e-11, sensitivities=False)
        xm, _ = mp._shoot(C3, SPEC.x0, t_nodes, u - du, rtol=1e-11, sensitivities=False)
        fd = (xp - xm) / 2e-4
        assert np.allclose(S[:, :, j], fd, rtol=1e-5, atol=1e-7 * np.max(np.abs(fd)))


def test_unreachable_maneuver_fails_with_the_best_found():
    spec = ManeuverSpec(SPEC.positions, SPEC.velocities, (20e-3, 20e-3), 0.3, 3, 1e-4)
    with pytest.raises(ComputationError, match="maneuver not met.*best found") as info:
        mp.plan_maneuver(C3, spec, u_max=0.01, max_iterations=3)
    best = info.value.partial
    assert isinstance(best, mp.ManeuverPlan) and not best.success
    assert np.all(np.abs(best.u) <= 0.01 + 1e-12)
    assert np.max(np.abs(best.gap_miss)) > 1e-3


def test_fast_kernels_equal_the_row_functions():
    f, jac = mp._single(C3)
    x = np.array([0.0, -12e-3, -25e-3, 0.1, -0.2, 0.05])
    assert np.allclose(f(x, 0.1, 0.01), row.dynamics(0.0, x, 0.1, C3, vf=0.01), rtol=1e-14,
                       atol=0)
    J = row.jacobian_state(x, C3)
    assert np.max(np.abs(jac(x) - J)) <= 1e-14 * np.max(np.abs(J))


def test_augmented_kernel_is_f_and_jac_bit_for_bit():
    """The shot's fused right-hand side (state and variational equations in one call)
    against the separate f and jac, and its count of the work limit."""
    f, jac = mp._single(C3)
    budget = mp._Budget(None)
    aug = mp._augmented(C3, budget)
    rng = np.random.default_rng(3)
    B = row.input_matrix(C3)[:, 0]
    for _ in range(300):
        x = np.array([0.0, -12e-3, -25e-3]) + 1e-3 * rng.standard_normal(3)
        x = np.concatenate([x, 0.1 * rng.standard_normal(3)])
        Y = rng.standard_normal((6, 7))
        u = float(rng.uniform(-0.2, 0.2))
        dY = jac(x) @ Y
        dY[:, -1] += B
        want = np.concatenate([f(x, u), dY.ravel()])
        got = aug(np.concatenate([x, Y.ravel()]), u)
        assert np.array_equal(got, want)
    assert budget.used == 300


def test_state_and_A_at_one_time_are_the_array_path_bit_for_bit(plan):
    """The one-time paths of ``state`` and of the linearization's ``A`` (what the Gramian's
    integrators call) give the numbers of the array path, also at and next to the nodes."""
    rng = np.random.default_rng(5)
    nodes = plan.t_nodes
    steps = np.concatenate([seg.ts for seg in plan._segments])  # the segments' own steps
    ts = np.concatenate([rng.uniform(0.0, plan.duration, 200), nodes,
                         np.nextafter(nodes, np.inf), np.nextafter(nodes, -np.inf), steps,
                         [-1.0, 9.0]])
    # all times in one call (each segment in one vectorised pass) = scipy's OdeSolution
    idx = plan.interval(ts)
    assert np.array_equal(plan.state(ts),
                          np.stack([plan._segments[k](t) for k, t in zip(idx, ts, strict=True)]))
    Tm = ml.row_coordinates(plan.coefficients.n_robots)
    Ti = np.linalg.inv(Tm)
    A = ml.maneuver_ltv(plan, coordinates="row").A
    for t in ts:
        x = plan.state(np.array([t]))[0]
        assert np.array_equal(plan.state(float(t)), x)
        want = (Tm @ row.jacobian_state(x[None], plan.coefficients) @ Ti)[0]  # the array path
        assert np.array_equal(A(float(t)), want)


def test_ltv_jets_against_finite_differences(plan):
    sys = ml.maneuver_ltv(plan)
    t = np.array([0.05, 0.23, 0.41])  # inside intervals
    A_jet, B_jet = sys.jets(t, 2)
    h = 1e-5
    fd1 = (sys.A(t + h) - sys.A(t - h)) / (2 * h)
    fd2 = (sys.A(t + h) - 2 * sys.A(t) + sys.A(t - h)) / h**2
    assert np.allclose(A_jet[0], sys.A(t), rtol=1e-13, atol=0)
    scale1 = np.max(np.abs(A_jet[1]))
    assert np.max(np.abs(A_jet[1] - fd1)) <= 1e-6 * scale1
    assert np.max(np.abs(A_jet[2] - fd2)) <= 1e-3 * np.max(np.abs(A_jet[2]))
    assert np.all(B_jet[1:] == 0)


@pytest.mark.parametrize("coordinates", ["state", "row"])
def test_maneuver_matrices_are_the_blocks_bit_for_bit(plan, coordinates):
    """maneuver_matrices (no python-control) gives maneuver_ltv's A(t), B, jets and
    Gramian, bit for bit."""
    from lti_microbots.ltv.gramians import controllability_gramian

    light = ml.maneuver_matrices(plan, coordinates=coordinates)
    block = ml.maneuver_ltv(plan, coordinates=coordinates)
    t = np.linspace(0.05, 0.95, 5)
    assert np.array_equal(light.A(t), block.A(t)) and np.array_equal(light.B(t), block.B(t))
    assert np.array_equal(light.A(0.31), block.A(0.31))
    for a, b in zip(light.jets(t, 3), block.jets(t, 3), strict=True):
        assert np.array_equal(a, b)
    g = [controllability_gramian(s, 0.0, 1.0, rtol=1e-9, ivp_method="DOP853").eigenvalues
         for s in (light, block)]
    assert np.array_equal(g[0], g[1]) and np.all(g[0] > 0)
    with pytest.raises(InputError, match="coordinates"):
        ml.maneuver_matrices(plan, coordinates="polar")


def test_row_coordinates_keep_the_system():
    T = ml.row_coordinates(4)
    x = np.array([1.0, 0.2, -0.5, -2.0, 0.1, 0.0, 0.3, -0.1])
    z = T @ x
    assert z[0] == pytest.approx(np.mean(x[:4])) and z[1:4] == pytest.approx(-np.diff(x[:4]))
    assert z[4] == pytest.approx(np.mean(x[4:]))


def test_identical_robots_are_not_controllable():
    """Only the common mode moves: Gramian rank 2 (resolved), Silverman-Meadows deficient."""
    x0 = np.array([0.0, -20e-3, -40e-3, 0.0, 0.0, 0.0])
    same = mp.maneuver_from_input(SAME, x0, duration=0.3, u=[0.1, -0.05, 0.02])
    mc = ml.maneuver_controllability(same)
    assert mc.rank == 2 and not mc.controllable and mc.condition is None
    assert not np.any(mc.sm_full_rank)
    assert mc.as_dict()["eigenvalues"][:4] == [None] * 4


def test_different_robots_controllable_along_the_plan(plan):
    mc = ml.maneuver_controllability(plan)
    assert mc.controllable and mc.rank == 6
    assert np.all(mc.resolved)
    assert mc.condition == pytest.approx(mc.eigenvalues[-1] / mc.eigenvalues[0])
    assert np.allclose(mc.eigenvalues, mc.eigenvalues_check, rtol=1e-2)
    # no interaction: (v_i + a_i p_i)/alpha_i - (v_j + a_j p_j)/alpha_j are invariant,
    # so the rank drops to N + 1 = 4
    free = mp.maneuver_from_input(C3.replace(e_matrix=((0, 0, 0),) * 3), SPEC.x0, duration=1.0,
                                  u=plan.u)
    assert ml.maneuver_controllability(free).rank == 4


def test_tracking_on_the_nonlinear_row(plan):
    exact = mt.track_maneuver(plan, SPEC.x0, sample_time=1e-2)
    assert exact.completed and exact.final_position_error <= 1e-7
    x0 = SPEC.x0.copy()
    x0[3:] += np.array(C3.alpha) * 1e-3  # an extra input impulse of 1e-3 T/m s
    run = mt.track_maneuver(plan, x0, sample_time=1e-2, position_scale=1e-4)
    assert run.completed
    assert np.max(run.position_error[:3]) > 1e-4 and run.final_position_error < 10e-6
    with pytest.raises(Exception, match="must divide"):
        mt.track_maneuver(plan, x0, sample_time=0.03)


ROW3 = """
name = "row3-small"
[design]
radius = [0.30e-3, 0.36e-3, 0.42e-3]
magnetic_ratio = [0.6, 0.8, 0.97]
magnetization = 1.23e6
wall_ratio = [0.5, 0.5, 0.5]
viscosity = 0.0211
[maneuver]
positions = [0.0, -15e-3, -30e-3]
gap_change = GAP
duration = 1.0
intervals = 10
[controller]
kind = "tvlqr"
u_max = UMAX
"""


@pytest.mark.slow
def test_cli_plan_of_a_row(tmp_path, capsys):
    path = tmp_path / "row3.toml"
    path.write_text(ROW3.replace("GAP", "1e-3").replace("UMAX", "0.5"))
    assert main(["plan", str(path), "--json", "--points", "11"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_robots"] == 3 and out["success"] and len(out["t"]) == 11
    assert len(out["xr"][0]) == 6 and out["controllability"]["rank"] == 6
    assert out["max_abs_u"] <= 0.45
    # robots 3 mm apart meet within milliseconds under any input |u| <= 0.01 T/m
    path.write_text(ROW3.replace("GAP", "1e-3").replace("UMAX", "0.01")
                    .replace("[0.0, -15e-3, -30e-3]", "[0.0, -3e-3, -6e-3]"))
    assert main(["plan", str(path), "--json", "--points", "5"]) == 1
    captured = capsys.readouterr()
    best = json.loads(captured.out)
    assert best["success"] is False and best["warnings"]
    assert "maneuver not met" in captured.err and captured.err.count("\n") == 1


@pytest.mark.slow
def test_report_script_quick(tmp_path):
    path = Path(__file__).resolve().parents[1] / "analysis" / "nrobots_report.py"
    spec = importlib.util.spec_from_file_location("nrobots_report", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = mod.main(["--quick", "--out", str(tmp_path)])
    rows = {r["label"]: r for r in res["proposition"]}
    assert rows["identical robots"]["rank"] == 2 and rows["identical robots"]["sm_full_rank"] == 0
    assert rows["all differ, no interaction (e = 0)"]["rank"] == 4
    assert rows["all differ"]["sm_full_rank"] == rows["all differ"]["sm_points"]
    assert res["conditioning"][0]["controllable"]  # two different robots
    text = (tmp_path / "nrobots.md").read_text()
    assert "| identical robots | 2 / 6 | no |" in text


def test_interaction_free_requirement_meets_the_gaps():
    """The LP input of the e = 0 row, integrated by RK45 on the row's own dynamics, meets
    the gap change, and its peak is the reported minimum."""
    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("nrobots_report",
                                                  root / "analysis" / "nrobots_report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    (res,) = mod.interaction_free_requirement(root / "analysis" / "scenarios" / "row3.toml",
                                              durations=(2.0,), pieces=20)
    u = np.asarray(res["u"])
    assert np.max(np.abs(u)) == pytest.approx(res["min_peak_u"], rel=1e-9)
    from lti_microbots.scenario.load import load_scenario

    free = load_scenario(root / "analysis" / "scenarios" / "row3.toml").row
    free = free.replace(e_matrix=((0.0,) * 3,) * 3)
    x0 = np.array([0.0, -15e-3, -30e-3, 0.0, 0.0, 0.0])
    x = x0
    for k, uk in enumerate(u):
        sol = solve_ivp(lambda t, y, uk=uk: row.dynamics(t, y, uk, free),
                        (0.1 * k, 0.1 * (k + 1)), x, method="RK45", rtol=1e-10, atol=1e-14)
        x = sol.y[:, -1]
    assert np.allclose(row.gaps(x) - row.gaps(x0), 2e-3, rtol=0, atol=1e-8)


def _report_module():
    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("nrobots_report",
                                                  root / "analysis" / "nrobots_report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return root, mod


def test_row4_reach_committed_plan_meets_its_criterion():
    """The four-robot plan committed in reports/design/nrobots.json (planning it takes
    minutes), integrated again by RK45 on the row's own dynamics: every target gap of
    row4-reach.toml within 1 um, |u| <= 0.9 u_max, no contact on a dense grid."""
    from lti_microbots.scenario.load import load_scenario

    root = Path(__file__).resolve().parents[1]
    s = load_scenario(root / "analysis" / "scenarios" / "row4-reach.toml")
    assert s.n_robots == 4
    m = next(r for r in json.loads((root / "reports" / "design" / "nrobots.json").read_text())
             ["maneuvers"] if r["scenario"] == "row4-reach")
    u = np.asarray(m["u_pieces"])
    assert u.size == s.maneuver.intervals and m["plan_success"]
    assert np.max(np.abs(u)) <= 0.9 * s.controller.u_max + 1e-12
    c, x0, T = s.row, s.maneuver.x0, s.maneuver.duration
    target = row.gaps(x0) + np.asarray(s.maneuver.gap_change)
    h = T / u.size
    x, clearance = x0, np.inf
    for k, uk in enumerate(u):
        tk = np.linspace(k * h, (k + 1) * h, 21)
        sol = solve_ivp(lambda t, y, uk=uk: row.dynamics(t, y, uk, c), (tk[0], tk[-1]), x,
                        method="RK45", rtol=1e-10, atol=1e-14, t_eval=tk)
        clearance = min(clearance, float(np.min(row.gaps(sol.y.T) - c.contact_distances)))
        x = sol.y[:, -1]
    assert np.max(np.abs(row.gaps(x) - target)) <= 1e-6
    assert clearance > s.maneuver.margin
    # the same through the library's exact reference and its own verdict
    again = mp.maneuver_from_input(c, x0, duration=T, u=u, target_gaps=target, u_max=0.2)
    assert again.success and np.max(np.abs(again.gap_miss)) <= 1e-6


def test_direction_test_separates_row4_from_row4_reach():
    """Every gap +2 mm asks, along one direction lambda with lambda . b = 0, more than
    the interaction and the final input level give on the input's line; row4-reach
    does not. lambda is checked: orthogonal to b, and the interaction's gap rates on the
    line have lambda . h <= 0 (recomputed here from row.dynamics)."""
    root, mod = _report_module()
    res = {n: mod.interaction_direction_bound(root / "analysis" / "scenarios" / f"{n}.toml",
                                              points=801, angles=721)
           for n in ("row4", "row4-reach")}
    assert res["row4"]["margin"] > 0 > res["row4-reach"]["margin"]
    lam, b = np.asarray(res["row4"]["lambda"]), np.asarray(res["row4"]["b"])
    assert abs(lam @ b) <= 1e-12 * np.linalg.norm(b)
    from lti_microbots.scenario.load import load_scenario

    c = load_scenario(root / "analysis" / "scenarios" / "row4.toml").row
    a = np.asarray(c.a)
    for W in (-0.04, 0.0, 0.1, 0.3):
        g = row.gaps(np.array([0.0, -15e-3, -30e-3, -45e-3])) - b * W
        p = np.concatenate([[0.0], -np.cumsum(g)])
        acc = row.dynamics(0.0, np.concatenate([p, np.zeros(4)]), 0.0, c)[4:]
        assert lam @ (-np.diff(acc / a)) <= 0


@pytest.mark.parametrize("name", ["planning.maneuver_linearization"])
def test_examples_of_the_split_maneuver_modules_run(name):
    import doctest
    import importlib

    module = importlib.import_module(f"lti_microbots.{name}")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


# --- work limits (issue 22 item 3, docs/limits.md) -----------------------------------------


def _row3_text(**maneuver) -> str:
    text = (Path(__file__).resolve().parents[1] / "analysis" / "scenarios" / "row3.toml"
            ).read_text()
    for key, value in maneuver.items():
        text = "\n".join(f"{key} = {value}" if line.startswith(f"{key} ") else line
                         for line in text.splitlines())
    return text


def test_intervals_beyond_the_work_limit_are_refused():
    from lti_microbots.base.errors import InputError
    from lti_microbots.base.limits import MAX_MANEUVER_INTERVALS
    from lti_microbots.scenario.load import scenario_from_text

    assert MAX_MANEUVER_INTERVALS == 50
    assert scenario_from_text(_row3_text(intervals=50)).maneuver.intervals == 50
    for bad in (51, 100, 2000, 0):
        with pytest.raises(InputError) as info:
            scenario_from_text(_row3_text(intervals=bad))
        assert str(info.value) == (f"maneuver.intervals = {bad}: must be an integer in [1, 50] "
                                   "(work limit of the maneuver planner, docs/limits.md)")


def test_cli_plan_refuses_intervals_beyond_the_limit_with_exit_2(tmp_path, capsys):
    """``intervals = 100`` (accepted before: its plan could run past 60 s) is refused at
    load, one line on stderr naming the key, the value and the rule, nothing on stdout."""
    path = tmp_path / "row.toml"
    path.write_text(_row3_text(intervals=100))
    code = main(["plan", str(path), "--json"])
    captured = capsys.readouterr()
    assert code == 2 and captured.out == "" and captured.err.count("\n") == 1
    assert ("maneuver.intervals = 100: must be an integer in [1, 50] (work limit of the "
            "maneuver planner, docs/limits.md)") in captured.err


def test_a_maneuver_horizon_beyond_the_drag_limit_is_refused():
    from lti_microbots.base.errors import InputError
    from lti_microbots.scenario.load import scenario_from_text

    with pytest.raises(InputError, match=r"maneuver.duration = 1e\+308 s: spans duration \* "
                                         r"max\(a\) = inf drag time constants; the work limit "
                                         r"is 20000"):
        scenario_from_text(_row3_text(duration=1e308))


def test_the_planner_stops_at_its_work_limit_with_the_best_found():
    """A budget of 3000 evaluations: the SLSQP route's shots stop, the plan says so (exit 1
    in the CLI). The IPOPT route (the default) spends none of that budget: it meets SPEC."""
    import time

    start = time.process_time()
    best = mp.plan_maneuver(C3, SPEC, u_max=0.5, raise_on_failure=False, max_evaluations=3000,
                            method="slsqp")
    assert time.process_time() - start < 5.0
    assert not best.success and "work limit of 3e+03 right-hand-side evaluations" in best.message
    assert best.u.shape == (SPEC.intervals,) and np.all(np.abs(best.u) <= 0.5)
    with pytest.raises(ComputationError, match="maneuver not met: stopped at the planner's "
                                               "work limit"):
        mp.plan_maneuver(C3, SPEC, u_max=0.5, max_evaluations=3000, method="slsqp")
    assert mp.plan_maneuver(C3, SPEC, u_max=0.5, max_evaluations=3000).success
    import inspect

    from lti_microbots.base.limits import MAX_MANEUVER_EVALUATIONS

    default = inspect.signature(mp.plan_maneuver).parameters["max_evaluations"].default
    assert default == MAX_MANEUVER_EVALUATIONS == 1_000_000  # row3 needs 5.1e5, row4 9.2e5


def test_cli_plan_of_a_row_that_used_to_run_for_minutes_is_bounded(tmp_path, capsys,
                                                                    monkeypatch):
    """duration 0.5 s, 2 intervals: 1602 shots and 155 s of CPU before the limit. Under a
    limit of 20 000 evaluations (the CLI reads base.limits at call time) it ends at once."""
    import time

    from lti_microbots.base import limits

    monkeypatch.setattr(limits, "MAX_MANEUVER_EVALUATIONS", 20_000)
    path = tmp_path / "row.toml"
    path.write_text(_row3_text(duration=0.5, intervals=2))
    start = time.process_time()
    code = main(["plan", str(path), "--json", "--points", "3"])
    captured = capsys.readouterr()
    assert time.process_time() - start < 20.0
    assert code == 1 and captured.err.count("\n") == 1
    assert "work limit of 2e+04 right-hand-side evaluations" in captured.err
    assert json.loads(captured.out)["success"] is False


def test_the_tracking_of_a_row_keeps_the_sample_work_limit(tmp_path, capsys):
    """Found by the long fuzz run of issue 22: a row's ``sample_time = 1e-14`` reached the
    tracking's grid unchecked (MemoryError: 72.8 TiB, an internal error). Now exit 2."""
    text = (Path(__file__).resolve().parents[1] / "analysis" / "scenarios" / "row3.toml"
            ).read_text()
    text = (text.replace("duration = 2.0                         # T [s]", "duration = 0.1")
            .replace("intervals = 20 ", "intervals = 2 ")
            .replace("duration = 2.0", "duration = 0.1")
            .replace("sample_time = 1e-2", "sample_time = 1e-14"))
    path = tmp_path / "row3-short.toml"
    path.write_text(text)
    code = main(["plan", str(path), "--json"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert "simulation.sample_time = 1e-14 s: gives duration / sample_time = 1e+13" in err
