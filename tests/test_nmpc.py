"""The ``nmpc`` kind: receding horizon on the nonlinear model, through simulate and the CLI.

Every run here is the short scenario of ``conftest`` (sim1's coefficients,
0.3 s) at Ts = 10 ms: 31 solves of a 50-piece problem (0.5 s horizon, its
tail past the run's end inactive). The claims are checked against routes
that do not go through the NLP: the plant's own gap trajectory for the
contact constraint, the tvlqr gain schedule for the linearized law, the
feedforward for the fallback, the other solver for the solution, the wall
clock for the real-time factor.
"""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lti_microbots.cli.entry import main
from lti_microbots.controllers.registry import get_kind, kind_names
from lti_microbots.engine.simulation import prepare_loop, simulate
from lti_microbots.scenario.load import scenario_from_text

TS = 1e-2
TABLE_I_X0 = (8e-3, -7.5e-3, 0.2, 0.2)  # sim1's x0 (Table I)


@pytest.fixture(scope="module")
def short10(short_toml):
    """The short scenario at Ts = 10 ms (31 samples)."""
    return scenario_from_text(short_toml.replace("sample_time = 1e-3", f"sample_time = {TS}"),
                              "<short10>")


@pytest.fixture(scope="module")
def tvlqr_plan(short10):
    return prepare_loop(short10.with_controller(kind="tvlqr"))


def _nmpc(scenario, **options):
    return scenario.with_controller(kind="nmpc", options=options)


def test_nmpc_is_a_builtin_kind_for_any_n_outside_compare():
    from lti_microbots.studies.comparison import default_controllers

    kind = get_kind("nmpc")
    assert "nmpc" in kind_names() and "nmpc" in kind_names(n_robots=3)
    assert kind.required == ("u_max",) and not kind.measures and not kind.in_compare
    assert {o.name for o in kind.options} >= {"nmpc_horizon", "nmpc_step", "nmpc_max_iter",
                                              "nmpc_margin", "nmpc_solver"}
    assert dict((o.name, o.default) for o in kind.options)["nmpc_horizon"] >= 0.5
    assert "nmpc" not in default_controllers()


def test_the_command_line_runs_nmpc_and_reports_its_solve_times(short_toml, tmp_path, capsys):
    path = tmp_path / "short.toml"
    path.write_text(short_toml.replace("sample_time = 1e-3", f"sample_time = {TS}"))
    started = time.perf_counter()
    code = main(["simulate", str(path), "--controller", "nmpc", "--json"])
    wall = time.perf_counter() - started
    d = json.loads(capsys.readouterr().out)
    assert code == (0 if d["verdict"] == "converged" else 3)
    assert d["controller"] == "nmpc" and d["nmpc_solves"] == d["samples"] == 31
    st = d["solve_time"]
    assert 0 < st["median"] <= st["p95"] <= st["max"]
    # the real-time factor is the total solve time over the simulated time: it cannot
    # exceed what the whole command took on the wall clock
    total = d["real_time_factor"] * d["samples"] * TS
    assert st["max"] <= total <= wall
    assert total >= st["median"] * (d["samples"] // 2)  # half the solves took >= the median
    assert d["nmpc"]["horizon"] == pytest.approx(0.5) and d["nmpc"]["pieces"] == 50
    units = d["units"]
    for key in ("solve_time.median", "solve_time.p95", "solve_time.max", "real_time_factor",
                "nmpc.horizon", "nmpc.margin", "solve_cpu_time.median"):
        assert key in units
    assert units["solve_time.median"] == "s" and units["nmpc.margin"] == "m"


def test_simulate_carries_the_controllers_report_into_the_summary(short10):
    r = simulate(_nmpc(short10), noise_std=0.0)
    s = r.summary()
    assert set(s["solve_time"]) == {"median", "p95", "max"}
    assert s["nmpc_failures"] == 0 and s["nmpc_solves"] == r.t.size
    assert s["real_time_factor"] == pytest.approx(
        r.extra["real_time_factor"]) and s["real_time_factor"] > 0


def test_the_input_bound_is_respected_and_reached(short10):
    """From Table I's x0 with u_max = 0.1 T/m the optimum sits on the bound; tvlqr's law
    asks for more (the kernel clips it)."""
    s = _nmpc(short10.with_simulation(x0=TABLE_I_X0).with_controller(u_max=0.1))
    r = simulate(s, noise_std=0.0)
    assert np.max(np.abs(r.u_cmd)) <= 0.1 * (1 + 1e-9)
    assert np.sum(np.abs(r.u_cmd) >= 0.1 * (1 - 1e-6)) >= 2  # the bound is active
    assert not r.saturated.any() and r.summary()["nmpc_failures"] == 0
    lqr = simulate(s.with_controller(kind="tvlqr"), noise_std=0.0)
    assert lqr.saturated.any() and np.max(np.abs(lqr.u_cmd)) > 0.1


def test_the_contact_constraint_holds_on_the_plant(short10):
    """A margin that puts the floor (11.5 mm) above the reference gap (11 mm): the plant's gap
    (integrated by the kernel, not by the NLP) stays on the floor, where the same controller
    without the margin goes below it."""
    x0 = (6.5e-3, -5.5e-3, -0.03, -0.05)  # gap 12 mm
    floor = 11.5e-3 + short10.coefficients.contact_distance
    r = simulate(_nmpc(short10.with_simulation(x0=x0), nmpc_margin=11.5e-3), noise_std=0.0)
    gap = r.x[:, 0] - r.x[:, 1]
    assert r.completed and gap.min() >= floor - 1e-8  # the prediction model's 1e-9 m
    assert np.sum(np.abs(gap - floor) < 1e-6) >= 5  # active for a while
    free = simulate(_nmpc(short10.with_simulation(x0=x0), nmpc_margin=0.0), noise_std=0.0)
    assert (free.x[:, 0] - free.x[:, 1]).min() < floor - 1e-4  # 0.48 mm below when written


def test_from_the_reference_noise_free_it_tracks_the_reference(short10):
    """On the reference without noise the error is the sampled-data residual of the
    reference under a held input (tens of um at Ts = 10 ms); tvlqr's is larger."""
    plan = prepare_loop(_nmpc(short10))
    s = _nmpc(short10).with_simulation(x0=tuple(plan.x_ref[0]))
    r = simulate(s, plan=plan, noise_std=0.0)
    err = np.abs(r.x[:, :2] - plan.x_ref[:, :2]).max()
    lqr = simulate(s.with_controller(kind="tvlqr"), noise_std=0.0)
    assert err < 1e-4 and err <= np.abs(lqr.error[:, :2]).max()
    assert r.summary()["verdict"] == "converged"


def test_near_the_reference_the_law_is_the_tvlqr_gain(short10, tvlqr_plan):
    """Linearized about the reference, the NMPC's first input is tvlqr's u_ff + K dx (its
    terminal weight is tvlqr's cost-to-go): central differences of the NLP's answer against
    the gain schedule designed on the exact discretization of (8)."""
    from lti_microbots.controllers.nmpc import NMPCController

    plan = prepare_loop(_nmpc(short10, nmpc_final_weight=0.0))
    ctl = NMPCController(plan)
    for k in (5, 15):
        for i, h in enumerate((1e-6, 1e-6, 1e-5, 1e-5)):
            d = np.zeros(4)
            d[i] = h
            ctl.start(1)
            up = ctl.command(k, tuple(plan.x_ref[k] + d))
            ctl.start(1)
            um = ctl.command(k, tuple(plan.x_ref[k] - d))
            assert (up - um) / 2 == pytest.approx(tvlqr_plan.K[k] @ d, rel=5e-3)


def test_a_failed_solve_falls_back_to_the_shifted_plan_and_is_counted(short10, tvlqr_plan):
    """max_iter = 1: every fatrop solve stops unconverged (IPOPT converges one of the 31
    in one iteration); the first plan is the feedforward's rollout, so every input is the
    feedforward, clipped."""
    r = simulate(_nmpc(short10, nmpc_max_iter=1, nmpc_solver="fatrop"), noise_std=0.0)
    s = r.summary()
    assert s["nmpc_failures"] == s["nmpc_solves"] == r.t.size
    assert [n for _, n in s["nmpc_failure_statuses"]] == [r.t.size]
    assert_allclose(r.u_cmd, np.clip(tvlqr_plan.feedforward, -0.2, 0.2), rtol=0, atol=1e-12)


#: sim1 from x_r(0) + (3, 9, 0, 0) mm (the position slice's corner (-6, +6) mm) at
#: Ts = 10 ms: the first fatrop solve does not return (nmpc_max_iter does not stop it).
_HANGING_START = """
import json
import numpy as np
from lti_microbots.engine.simulation import scenario_reference, simulate
from lti_microbots.scenario.load import load_scenario
s = (load_scenario("sim1").with_controller(kind="nmpc")
     .with_simulation(sample_time=1e-2, noise_std=0.0, duration=0.5, stats_window=None)
     .with_reference(start="reference"))
x0 = np.asarray(scenario_reference(s, start="reference").state(0.0)[0], float)
s = s.with_simulation(x0=tuple(float(v) for v in x0 + [3e-3, 9e-3, 0.0, 0.0]))
d = simulate(s).summary()
print(json.dumps({k: d[k] for k in ("nmpc", "nmpc_solves", "nmpc_failures", "solve_time")}))
"""


def test_the_default_solver_returns_from_the_start_where_fatrop_hangs():
    """In a subprocess with a timeout: with fatrop (the old default) this run never ends."""
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(root)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    try:
        proc = subprocess.run([sys.executable, "-W", "ignore", "-c", _HANGING_START],
                              capture_output=True, text=True, timeout=120, cwd=root, env=env)
    except subprocess.TimeoutExpired:
        pytest.fail("the nmpc run from sim1's x_r(0) + (3, 9, 0, 0) mm did not return in 120 s")
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)
    assert d["nmpc"]["solver"] == "ipopt" and d["nmpc_solves"] >= 1
    assert d["solve_time"]["max"] <= 1.0 + 0.5  # MAX_SOLVE_TIME, plus the warm start


def test_a_solve_that_reaches_the_wall_time_bound_fails_and_is_counted(short10, tvlqr_plan,
                                                                       monkeypatch):
    """A bound below any solve's time: every IPOPT solve stops at it and falls back (the
    feedforward's rollout, as for max_iter = 1)."""
    from lti_microbots.controllers import nmpc

    monkeypatch.setattr(nmpc, "MAX_SOLVE_TIME", 1e-9)
    r = simulate(_nmpc(short10), noise_std=0.0)
    s = r.summary()
    assert s["nmpc"]["solver"] == "ipopt"
    assert s["nmpc_failures"] == s["nmpc_solves"] == r.t.size
    assert s["nmpc_failure_statuses"] == [["Maximum_WallTime_Exceeded", r.t.size]]
    assert_allclose(r.u_cmd, np.clip(tvlqr_plan.feedforward, -0.2, 0.2), rtol=0, atol=1e-12)


def test_a_failure_between_successes_applies_the_last_plan_shifted(short10):
    """max_iter = 5 from Table I's x0: some fatrop solves fail (14 of 31 when written; IPOPT
    30 of 31). At each failure the input is the one the last successful plan
    scheduled for that sample (pieces of one period)."""
    from lti_microbots.controllers.nmpc import NMPCController
    from lti_microbots.model.stepping import ETDStepper

    s = _nmpc(short10.with_simulation(x0=TABLE_I_X0), nmpc_max_iter=5, nmpc_solver="fatrop")
    plan = prepare_loop(s)
    ctl = NMPCController(plan)
    ctl.start(1)
    step = ETDStepper(s.coefficients, TS / 4)
    advance = step.advance_function(4, scalar=True)
    x, checked = tuple(TABLE_I_X0), 0
    for k in range(plan.t.size - 1):
        before = ctl.runs[0].plan
        u = ctl.command(k, x)
        if ctl.runs[0].failed_at[-1:] == [k] and before is not None:
            _, z, _, _, ks = before
            want = z[k - ks] * 0.2 if k - ks < z.size else None
            if want is not None:
                assert u == pytest.approx(want, abs=1e-15)
                checked += 1
        x = advance(x, step.forcing(max(-0.2, min(0.2, u)), 0.0, None, True))
    assert ctl.runs[0].failures >= 1 and checked >= 1
    assert ctl.runs[0].failures < plan.t.size - 1  # and some succeeded


def test_fatrop_and_ipopt_give_the_same_run(short10):
    a = simulate(_nmpc(short10.with_simulation(x0=TABLE_I_X0), nmpc_solver="fatrop"),
                 noise_std=0.0)
    b = simulate(_nmpc(short10.with_simulation(x0=TABLE_I_X0), nmpc_solver="ipopt"),
                 noise_std=0.0)
    assert a.summary()["nmpc_failures"] == b.summary()["nmpc_failures"] == 0
    assert_allclose(a.u_cmd, b.u_cmd, rtol=0, atol=1e-6)
    assert_allclose(a.x[:, :2], b.x[:, :2], rtol=0, atol=1e-8)


def test_the_adaptive_barrier_takes_fewer_iterations_to_the_same_run(short10, monkeypatch):
    """IPOPT's adaptive mu strategy (the default) against the monotone one from the
    same mu_init: the same inputs and states, fewer iterations a solve (measured
    on this run: median 2 against 4)."""
    import casadi as ca

    s = _nmpc(short10.with_simulation(x0=TABLE_I_X0))
    a = simulate(s, noise_std=0.0)
    nlpsol = ca.nlpsol

    def monotone(name, solver, nlp, opts):
        if name == "nmpc":
            assert opts["ipopt"].pop("mu_strategy") == "adaptive"
        return nlpsol(name, solver, nlp, opts)

    monkeypatch.setattr(ca, "nlpsol", monotone)
    b = simulate(s, noise_std=0.0)
    ia, ib = (r.summary()["nmpc_iterations"]["median"] for r in (a, b))
    assert a.summary()["nmpc_failures"] == b.summary()["nmpc_failures"] == 0
    assert ia + 1 <= ib, (ia, ib)
    assert_allclose(a.u_cmd, b.u_cmd, rtol=0, atol=1e-6)
    assert_allclose(a.x[:, :2], b.x[:, :2], rtol=0, atol=1e-8)


@pytest.mark.parametrize("line, key", [
    ("nmpc_horizon = -1.0", "controller.nmpc_horizon"),
    ("nmpc_horizon = 0.015", "controller.nmpc_horizon"),  # not a whole number of pieces
    ("nmpc_step = 0.015", "controller.nmpc_step"),  # not a whole number of periods
    ("nmpc_max_iter = 0", "controller.nmpc_max_iter"),
    ("nmpc_max_iter = 2.5", "controller.nmpc_max_iter"),
    ("nmpc_margin = -1e-4", "controller.nmpc_margin"),
    ("nmpc_solver = \"snopt\"", "controller.nmpc_solver"),
    ("nmpc_final_weight = true", "controller.nmpc_final_weight"),
    ("integral = true", "controller.integral"),
])
def test_bad_options_exit_2_naming_the_key(short_toml, tmp_path, capsys, line, key):
    path = tmp_path / "bad.toml"
    path.write_text(short_toml.replace("sample_time = 1e-3", f"sample_time = {TS}").replace(
        "[controller]", f"[controller]\nkind = \"nmpc\"\n{line}"))
    code = main(["simulate", str(path), "--json"])
    err = capsys.readouterr().err
    assert code == 2 and key in err


def test_nmpc_without_u_max_exits_2(short_toml, tmp_path, capsys):
    path = tmp_path / "free.toml"
    path.write_text(short_toml.replace("u_max = 0.2\n", ""))
    code = main(["simulate", str(path), "--controller", "nmpc"])
    assert code == 2 and "controller.u_max" in capsys.readouterr().err


def test_simulate_runs_and_an_ekf_drive_the_nmpc_not_the_gain_schedule(short10, tvlqr_plan):
    """The engine's other entries (simulate_runs' scalar runs, a caller's estimator) run the
    kind's own controller."""
    from lti_microbots.engine.runs import simulate_runs
    from lti_microbots.studies.closed_loop import run_closed_loop

    s = _nmpc(short10.with_simulation(x0=TABLE_I_X0))
    plan = prepare_loop(s)
    one = simulate(s, plan=plan)
    (again,) = simulate_runs(s, plan, [{}])
    assert_allclose(again.u_cmd, one.u_cmd, rtol=0, atol=1e-9)
    assert again.extra["nmpc_solves"] == one.t.size
    lqr = simulate(s.with_controller(kind="tvlqr"), plan=None)
    assert np.max(np.abs(lqr.u_cmd - one.u_cmd)) > 1e-3
    run = run_closed_loop(s, observer="ekf", measure="positions")
    summary = run.result.summary()
    assert summary["controller"] == "nmpc" and summary["observer"] == "ekf"
    assert summary["nmpc_solves"] == run.result.t.size and summary["solve_time"]["max"] > 0


def test_the_law_pickles(short10):
    """The plan's NMPC data (arrays, coefficients; the NLP is built by the runner)."""
    law = prepare_loop(_nmpc(short10)).law
    back = pickle.loads(pickle.dumps(law))
    assert back.pieces == law.pieces and back.solver == law.solver
    assert_allclose(back.P, law.P, rtol=0, atol=0)


def test_a_sensing_schedule_feeds_the_nmpc_the_predicted_state(short10):
    """An image every 20 ms, one period late: full-state feedback through the predictor,
    which starts from x_r(0) before the first image arrives."""
    from lti_microbots.estimation.sensing import with_sensing

    s = with_sensing(_nmpc(short10), period=0.02, delay=1)
    plan = prepare_loop(s)
    assert plan.sensing is not None and plan.sensing.stride == 2
    r = simulate(s, plan=plan, noise_std=0.0)
    assert_allclose(r.x_meas[0], plan.x_ref[0], rtol=0, atol=1e-15)
    assert np.abs(r.x[0] - plan.x_ref[0]).max() > 1e-5  # the robots start elsewhere
    summary = r.summary()
    assert summary["nmpc_solves"] == r.t.size and summary["nmpc_failures"] == 0


def test_the_final_weight_pulls_the_last_sample_in(short10):
    """From Table I's x0 the 0.3 s run cannot reach the reference; nmpc_final_weight = 100
    trades the path for the last sample (7.6 mm -> 1.1 mm when written)."""
    s = short10.with_simulation(x0=TABLE_I_X0)
    plain = simulate(_nmpc(s), noise_std=0.0)
    final = simulate(_nmpc(s, nmpc_final_weight=100.0), noise_std=0.0)
    assert final.final_position_error < 0.5 * plain.final_position_error
    assert final.summary()["nmpc"]["final_weight"] == 100.0


def test_a_written_scenario_keeps_the_nmpc_keys(short10, tmp_path):
    """A replayable scenario file (montecarlo's worst runs) carries the kind's own keys."""
    from lti_microbots.scenario.write import scenario_toml

    s = _nmpc(short10, nmpc_horizon=0.3, nmpc_solver="ipopt", nmpc_max_iter=7)
    back = scenario_from_text(scenario_toml(s), "<replay>")
    assert back.controller.kind == "nmpc"
    assert (back.controller.option("nmpc_horizon"), back.controller.option("nmpc_solver"),
            back.controller.option("nmpc_max_iter")) == (0.3, "ipopt", 7)




def test_a_row_of_three_runs_through_the_command_line(tmp_path, capsys, row3_small_text):
    """N = 3 along the [maneuver]: unconstrained, the NMPC is tvlqr's law to first order, so
    the two runs end within a small fraction of their (um) final errors."""
    path = tmp_path / "row3.toml"
    path.write_text(row3_small_text.replace('name = "row3-small"', 'name = "row3-nmpc"')
                    .replace('kind = "tvlqr"', 'kind = "nmpc"'))
    code = main(["simulate", str(path), "--json"])
    d = json.loads(capsys.readouterr().out)
    assert code == (0 if d["verdict"] == "converged" else 3)
    assert d["n_robots"] == 3 and d["nmpc_solves"] == 41 and d["nmpc_failures"] == 0
    code = main(["simulate", str(path), "--json", "--controller", "tvlqr"])
    lqr = json.loads(capsys.readouterr().out)
    err, err_lqr = np.array(d["final_error"][:3]), np.array(lqr["final_error"][:3])
    assert np.abs(err).max() < 1e-5
    assert_allclose(err, err_lqr, rtol=0, atol=0.05 * np.abs(err_lqr).max())
