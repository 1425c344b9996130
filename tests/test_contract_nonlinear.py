"""docs/contract.md section 5, "Nonlinear control": the JSON keys ``accessibility``,
``invariants`` (``controllability``) and ``reachability`` (``plan`` of a row), each
figure against an independent route.

* the Lie rank's linear part (the drift chain, sympy brackets) against the
  Silverman-Meadows rank (exact jets of A(t)) and python-control's ``ctrb``;
* the invariant's rate (formula I1/I2) against a finite difference of W along
  a motion integrated by ``solve_ivp`` under an input that is not the reference's;
* a ``reachable`` verdict against its own plan replayed here by another
  integrator (LSODA), and an ``undecided`` one against its replayed closest
  approach.
"""

from __future__ import annotations

import contextlib
import inspect
import io
import json

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lti_microbots.cli.entry import main
from lti_microbots.model import row as rowmod
from lti_microbots.planning.optimal import solve_optimal
from lti_microbots.scenario.load import load_scenario
from lti_microbots.studies.controllability import plan_scenario


def _plan_only(text: str) -> str:
    """The shared small row (tests/conftest.py) without its [simulation] table (planning only)."""
    return text.split("[simulation]")[0]


#: The replayed miss that makes a plan a certificate (solve_optimal's ``tolerance``) [m].
REPLAY_TOLERANCE = inspect.signature(solve_optimal).parameters["tolerance"].default
#: Two replays agree to what their integrators resolve: the module's DOP853 at rtol 1e-10
#: on positions of up to 30 mm, ~3e-12 m [m].
INTEGRATION = 1e-11


def _run(*argv) -> tuple[int, dict, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(list(argv))
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def short_sim1(tmp_path_factory, sim1_variant):
    """sim1 on 0.5 s: the controllability JSON, its text and the scenario."""
    path = sim1_variant(tmp_path_factory.mktemp("sim1"), "short", duration="duration = 0.5",
                         stats_window="stats_window = [0.25, 0.5]")
    code, out, _ = _run("controllability", str(path), "--json", "--points", "51")
    assert code == 0
    code_text, text, _ = _run("controllability", str(path), "--points", "51")
    assert code_text == 0
    return json.loads(out), text, load_scenario(str(path))


def _numeric_paths(obj, prefix=""):
    out = set()
    for k, v in obj.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict):
            out |= _numeric_paths(v, path + ".")
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out.add(path)
        elif isinstance(v, list) and all(
                isinstance(x, (int, float, list, type(None))) and not isinstance(x, bool)
                for x in np.ravel(np.array(v, dtype=object))):
            out.add(path)
    return out


def test_controllability_json_has_the_nonlinear_keys_with_their_types(short_sim1):
    d, text, _ = short_sim1
    acc, inv = d["accessibility"], d["invariants"]
    assert isinstance(acc["rank"], int) and isinstance(acc["depth"], int)
    assert acc["full_rank"] == 4 and acc["accessible"] is True and acc["drops"] == "never"
    assert acc["points"] == len(acc["t"]) == len(acc["ranks"]) == len(acc["depths"]) == 21
    assert all(isinstance(r, int) for r in acc["ranks"] + acc["linear_rank"])
    assert acc["rank"] == min(acc["ranks"]) and acc["depth"] == max(acc["depths"])
    assert acc["max_depth"] == 5 and acc["drop_times"] == []
    # the points are samples of the command's own grid, ends included
    idx = [d["t"].index(t) for t in acc["t"]]
    assert idx[0] == 0 and idx[-1] == len(d["t"]) - 1
    assert inv["members"] == 1 and np.shape(inv["lambda"]) == (1, 2)
    assert np.shape(inv["values"]) == np.shape(inv["rates"]) == (21, 1)
    assert inv["t"] == acc["t"] and inv["small_time_locally_controllable"] is False
    assert isinstance(inv["reason"], str) and inv["monotone"] == ["decreasing"]
    # every number of the new keys has a unit, and no unit names a key that is absent
    paths = {p for p in _numeric_paths(d) if p.startswith(("accessibility.", "invariants."))}
    assert paths and not paths - set(d["units"])
    assert {k for k in d["units"] if k.startswith(("accessibility.", "invariants."))} <= paths
    assert d["units"]["invariants.rates"] == "m/s" and d["units"]["invariants.values"] == "m"
    # the text states what it implies, next to the Silverman-Meadows verdict
    assert "accessibility rank 4 of 4 at every point, full by bracket depth 4" in text
    assert "accessible, but not small-time locally controllable" in text
    assert "Silverman-Meadows on the same trajectory: rank Gamma(t) 4 to 4" in text


def test_lie_rank_agrees_with_silverman_meadows_along_the_reference(short_sim1):
    from lti_microbots.ltv.controllability import _rank, gamma_along

    d, _, s = short_sim1
    acc = d["accessibility"]
    idx = [d["t"].index(t) for t in acc["t"]]
    assert acc["silverman_meadows_rank"] == [d["rank"][i] for i in idx]
    # independent route: Gamma(t) from the exact jets of A(t) (no brackets)
    gamma = gamma_along(plan_scenario(s), np.asarray(acc["t"]))
    assert acc["linear_rank"] == _rank(gamma).tolist() == acc["silverman_meadows_rank"]
    assert acc["agrees_with_silverman_meadows"] is True


def test_at_a_critical_gap_the_lie_rank_is_full_where_silverman_meadows_drops(
        tmp_path, sim1_variant):
    """Constant critical gap f* of (9): Gamma (= python-control's ctrb, (8) is LTI) has rank
    3; the depth-5 brackets give rank 4. The Gramian overflows (exit 1), the keys stay."""
    import control

    from lti_microbots.ltv.controllability import critical_gaps
    from lti_microbots.model.plant import jacobian_input, jacobian_state

    c = load_scenario("sim1").coefficients
    (fstar,) = critical_gaps(c)
    path = sim1_variant(tmp_path, "critical", expr=f'expr = "{fstar!r}"',
                         duration="duration = 1.0", stats_window="stats_window = [0.5, 1.0]")
    code, out, err = _run("controllability", str(path), "--json", "--points", "11")
    assert code == 1 and "overflows" in err
    d = json.loads(out)
    acc = d["accessibility"]
    kalman = control.ctrb(jacobian_state(np.array([fstar, 0.0, 0.0, 0.0]), c),
                          jacobian_input(c)[:, :1])
    assert np.linalg.matrix_rank(kalman) == 3
    assert acc["linear_rank"] == acc["silverman_meadows_rank"] == [3] * 11 == d["rank"]
    assert acc["ranks"] == [4] * 11 and acc["rank"] == 4 and acc["depth"] == 5
    assert acc["accessible"] is True and min(acc["sigma_ratio"]) > 1e3 * acc["rel_tol"]
    assert d["invariants"]["small_time_locally_controllable"] is False


def test_invariant_rate_is_the_derivative_of_w_along_a_simulated_motion(short_sim1):
    """W' of the JSON = central difference of W = lambda . q along solve_ivp runs from the
    reference's states under an input that is not u_r (the rate does not see u)."""
    d, _, s = short_sim1
    inv = d["invariants"]
    c = s.coefficients
    lam = np.asarray(inv["lambda"][0])
    a = np.asarray(c.a)
    k = np.asarray(c.alpha) / a
    assert lam @ k == pytest.approx(0.0, abs=1e-15)  # input-free
    assert lam[1] == pytest.approx(-k[0] / k[1], rel=1e-14)
    ref = plan_scenario(s)

    def w(x):
        return lam @ (x[:2] + x[2:] / a)

    h = 2e-5
    for i in (0, 7, 20):
        ti = inv["t"][i]
        x0 = ref.state(ti)[0]
        assert w(x0) == pytest.approx(inv["values"][i][0], rel=1e-12, abs=1e-15)
        ends = []
        for sign in (1.0, -1.0):
            sol = solve_ivp(lambda t, x: rowmod.dynamics(t, x, 0.15 * np.sin(300.0 * t) + 0.1,
                                                         c),
                            (0.0, sign * h), x0, method="DOP853", rtol=1e-13, atol=1e-16)
            ends.append(w(sol.y[:, -1]))
        fd = (ends[0] - ends[1]) / (2 * h)
        assert inv["rates"][i][0] == pytest.approx(fd, rel=1e-6)
        assert inv["rate_closed_form"][i] == pytest.approx(inv["rates"][i][0], rel=1e-12)
        assert inv["rates"][i][0] < 0


def test_identical_robots_have_lie_rank_two_and_the_invariant_q1_minus_q2(tmp_path, sim1_variant):
    path = sim1_variant(tmp_path, "twins", **{
        "radius": "radius = [0.360e-3, 0.360e-3]", "magnetic_ratio": "magnetic_ratio = [0.7, 0.7]",
        "density": "density = [5700.0, 5700.0]", "wall_ratio": "wall_ratio = [0.5034, 0.5034]",
        "name": 'name = "twins"', "expr": 'expr = "12e-3"'})
    code, out, _ = _run("controllability", str(path), "--json", "--points", "21")
    assert code == 0
    d = json.loads(out)
    acc, inv = d["accessibility"], d["invariants"]
    assert acc["ranks"] == [2] * 21 and acc["depth"] is None and acc["accessible"] is False
    assert acc["drops"] == f"t = 0 to {d['t'][-1]:.4g} s" and len(acc["drop_times"]) == 21
    assert acc["linear_rank"] == acc["silverman_meadows_rank"] == d["rank"]
    c = load_scenario(str(path)).coefficients
    assert inv["lambda"] == [[1.0, -1.0]]
    want = -(c.e[0] + c.e[1]) / (c.a[0] * 12e-3**4)  # (I2) with alpha1 = alpha2, d = 12 mm
    np.testing.assert_allclose(np.ravel(inv["rates"]), want, rtol=1e-12)


@pytest.fixture(scope="module")
def small_row(tmp_path_factory, row3_small_text):
    path = tmp_path_factory.mktemp("row") / "row3-small.toml"
    path.write_text(_plan_only(row3_small_text))
    code, out, _ = _run("plan", str(path), "--json")
    assert code == 0
    return json.loads(out), load_scenario(str(path))


def _replay(c, x0, t_nodes, u):
    """(6) with the piecewise-constant u, piece by piece by LSODA (the module uses DOP853)."""
    x = np.asarray(x0, float)
    for k, uk in enumerate(u):
        sol = solve_ivp(lambda t, x, uk=uk: rowmod.dynamics(t, x, uk, c),
                        (t_nodes[k], t_nodes[k + 1]), x, method="LSODA", rtol=1e-11,
                        atol=1e-14)
        assert sol.success
        x = sol.y[:, -1]
    return x


def test_row_reachability_is_backed_by_its_plan_replayed(small_row):
    d, s = small_row
    r = d["reachability"]
    assert r["verdict"] == "reachable" and isinstance(r["reason"], str)
    assert r["minimum_time"] is None and "--minimum-time" in r["minimum_time_reason"]
    assert r["pieces"] == 4 and r["horizon"] == 0.4 and r["u_max"] == 0.5
    plan = r["plan"]
    assert plan["success"] is True and len(plan["u"]) == 4 and len(plan["t_nodes"]) == 5
    assert max(abs(u) for u in plan["u"]) <= 0.5 * (1 + 1e-8)
    x = _replay(s.row, s.maneuver.x0, plan["t_nodes"], plan["u"])
    gaps = rowmod.gaps(x)
    miss = np.max(np.abs(gaps - r["target_gaps"]))
    assert miss == pytest.approx(plan["replay_gap_miss"], rel=1e-6, abs=INTEGRATION)
    assert miss <= REPLAY_TOLERANCE
    np.testing.assert_allclose(r["target_gaps"], rowmod.gaps(s.maneuver.x0) + 0.4e-3,
                               rtol=0, atol=1e-15)
    assert np.all(gaps > np.asarray(s.row.contact_distances))


def test_row_accessibility_and_the_n_minus_one_invariants(small_row):
    """N = 3: two input-free members (lambda . k = 0), the front-tail one decreasing; its
    rate against a finite difference along the maneuver replayed."""
    d, s = small_row
    acc, inv = d["accessibility"], d["invariants"]
    assert acc["full_rank"] == 6 and acc["points"] == len(acc["t"]) == 4  # one per piece
    assert acc["accessible"] is True and isinstance(acc["depth"], int) and acc["depth"] <= 7
    assert len(acc["silverman_meadows_full"]) == 4
    if not acc["agrees_with_silverman_meadows"]:
        assert "judged by two criteria" in acc["comparison_note"]
    a, alpha, _ = s.row.arrays()
    lam = np.asarray(inv["lambda"])
    assert inv["members"] == 2 and lam.shape == (2, 3)
    np.testing.assert_allclose(lam @ (alpha / a), 0.0, atol=1e-15)
    assert np.linalg.matrix_rank(lam) == 2
    front = inv["front_tail"]
    assert np.all(np.asarray(front["rates"]) < 0)
    # the front-tail rate at the first mid-piece, by a finite difference along the plan
    u = d["u_pieces"]
    t_nodes = d["t_nodes"]
    lam_f = np.asarray(front["lambda"])
    t0, h = acc["t"][0], 1e-5
    x_mid = _replay(s.row, s.maneuver.x0, [0.0, t0], [u[0]])
    ends = []
    for sign in (1.0, -1.0):
        sol = solve_ivp(lambda t, x: rowmod.dynamics(t, x, u[0], s.row), (0.0, sign * h),
                        x_mid, method="DOP853", rtol=1e-13, atol=1e-16)
        ends.append(lam_f @ (sol.y[:3, -1] + sol.y[3:, -1] / a))
    assert t_nodes[0] < t0 < t_nodes[1]
    assert front["rates"][0] == pytest.approx((ends[0] - ends[1]) / (2 * h), rel=1e-5)


def test_row_undecided_verdict_reports_a_real_closest_approach(tmp_path, row3_small_text):
    """+0.4 mm on every gap in 9 ms: the attraction bound proves nothing (it needs 8 ms or
    less), IPOPT finds no plan, so the verdict is 'undecided', and the closest approach
    replayed here misses by what the JSON says."""
    from dataclasses import replace

    from lti_microbots.reports.nonlinear import maneuver_reachability, reachability_dict

    path = tmp_path / "row3-small.toml"
    path.write_text(_plan_only(row3_small_text))
    s = load_scenario(str(path))
    s = replace(s, maneuver=replace(s.maneuver, duration=0.009))
    r = json.loads(json.dumps(reachability_dict(*maneuver_reachability(s))))
    assert r["verdict"] == "undecided" and r["minimum_time"] is None
    assert "the attraction bound, the necessary condition of a gap target, passes" in r["reason"]
    bound = r["attraction_bound"]
    assert bound["passes"] and bound["needed"] <= bound["attainable"]
    close = r["closest_approach"]
    x = _replay(s.row, s.maneuver.x0, close["t_nodes"], close["u"])
    miss = np.max(np.abs(rowmod.gaps(x) - r["target_gaps"]))
    assert miss == pytest.approx(close["replay_gap_miss"], rel=1e-6)
    assert miss > 1e-5 and r["best_gap_miss"] <= miss


def test_row_unreachable_verdict_is_proved_before_any_solve(tmp_path, row3_small_text):
    """+0.4 mm on every gap in 4 ms: the attraction bound fails (the input can move the
    combination it picks by a fifth of what the target needs): 'unreachable', no plan."""
    from dataclasses import replace

    from lti_microbots.reports.nonlinear import maneuver_reachability, reachability_dict

    path = tmp_path / "row3-small.toml"
    path.write_text(_plan_only(row3_small_text))
    s = load_scenario(str(path))
    s = replace(s, maneuver=replace(s.maneuver, duration=0.004))
    r = json.loads(json.dumps(reachability_dict(*maneuver_reachability(s))))
    assert r["verdict"] == "unreachable" and r["reason"].startswith("attraction bound: mu . p")
    bound = r["attraction_bound"]
    assert not bound["passes"] and bound["needed"] > 4 * bound["attainable"]
    assert abs(sum(bound["weights"])) < 1e-12 and max(map(abs, bound["weights"])) == 1.0
    assert r["plan"] is None and r["closest_approach"] is None and r["minimum_time"] is None


def test_minimum_time_is_for_rows_only():
    code, _, err = _run("plan", "sim1", "--minimum-time")
    assert code == 2 and "--minimum-time" in err and "N > 2" in err


@pytest.mark.slow
def test_row_minimum_time_plan_replays_and_the_bisection_brackets_it(small_row):
    from lti_microbots.reports.nonlinear import maneuver_reachability, reachability_dict

    _, s = small_row
    r = json.loads(json.dumps(reachability_dict(*maneuver_reachability(s, minimum_time=True))))
    mt, search = r["minimum_time"], r["minimum_time_search"]
    assert r["verdict"] == "reachable" and 0.002 < mt < 0.4
    assert search["bracket"] == [0.002, 0.4] and search["infeasible_time"] < mt
    assert mt - search["infeasible_time"] <= search["tol"]
    best = search["plan"]
    assert best["horizon"] == pytest.approx(mt, rel=1e-12)
    x = _replay(s.row, s.maneuver.x0, best["t_nodes"], best["u"])
    miss = np.max(np.abs(rowmod.gaps(x) - r["target_gaps"]))  # RK4 with 3 substeps: ~2e-8 m
    assert miss == pytest.approx(best["replay_gap_miss"], rel=1e-6, abs=INTEGRATION)
    assert miss <= REPLAY_TOLERANCE and best["max_abs_u"] <= 0.5 * (1 + 1e-8)
