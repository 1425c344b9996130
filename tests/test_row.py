"""N robots in a row: physics, Jacobian, jets, the N = 2 equality, scenario rules."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lti_microbots.base.errors import InputError
from lti_microbots.cli.entry import main
from lti_microbots.controllers.schedule import reference_model, tvlqr_gains
from lti_microbots.engine.simulation import scenario_reference
from lti_microbots.estimation.kalman import accel_input
from lti_microbots.ltv.linearization import state_matrix_jet as pair_matrix_jet
from lti_microbots.ltv.lqr import discretize_ltv
from lti_microbots.ltv.system import silverman_meadows
from lti_microbots.model import row
from lti_microbots.model.parameters import Design, RowDesign
from lti_microbots.model.plant import dynamics as pair_dynamics
from lti_microbots.model.plant import jacobian_state as pair_jacobian
from lti_microbots.reports.markdown import params_dict
from lti_microbots.scenario.load import load_scenario, scenario_from_text

ROW3 = RowDesign.from_lists([0.30e-3, 0.36e-3, 0.42e-3], [0.6, 0.8, 0.97], [0.5, 0.45, 0.5])
ROW4 = RowDesign.from_lists([0.30e-3, 0.36e-3, 0.42e-3, 0.33e-3], [0.6, 0.8, 0.97, 0.7],
                            [0.5, 0.45, 0.5, 0.52])


def _state(n, seed=0):
    rng = np.random.default_rng(seed)
    p = -np.cumsum(rng.uniform(8e-3, 12e-3, n))
    return np.concatenate([p, rng.normal(0, 0.05, n)])


# ---------------------------------------------------------------------------
# physics


@pytest.mark.parametrize("design", [ROW3, ROW4])
def test_pair_coefficient_is_the_two_robot_e(design):
    """Every e_ij is the e_1 of the two-robot Design of the pair (i, j) (the pair case)."""
    c = row.RowCoefficients.from_design(design)
    n = design.n_robots
    for i in range(n):
        for j in range(n):
            if i == j:
                assert c.e_matrix[i][j] == 0.0
                continue
            pair = Design((design.robots[i], design.robots[j]), design.magnetization,
                          design.viscosity).coefficients()
            assert c.e_matrix[i][j] == pytest.approx(pair.e[0], rel=1e-14)
            assert c.a[i] == pytest.approx(pair.a[0], rel=1e-14)
            assert c.alpha[i] == pytest.approx(pair.alpha[0], rel=1e-14)
    # independent route: the dipole-dipole force 3 mu0 M_i M_j / (2 pi d^4) over m_i
    moments = [r.magnetic_ratio * 4 / 3 * math.pi * r.radius**3 * design.magnetization
               for r in design.robots]
    masses = [r.density * 4 / 3 * math.pi * r.radius**3 for r in design.robots]
    d = 5e-3
    mu_0 = 1.25663706127e-6  # CODATA 2022 by hand (scipy < 1.15 has CODATA 2018's, 7e-10 off)
    force = 3 * mu_0 * moments[0] * moments[2] / (2 * math.pi * d**4)
    assert c.e_matrix[0][2] / d**4 == pytest.approx(force / masses[0], rel=1e-13)
    assert c.contact_distances == pytest.approx(
        [design.robots[i].radius + design.robots[i + 1].radius for i in range(n - 1)])


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_two_robots_bit_for_bit(name):
    s = load_scenario(name)
    via_row = row.RowCoefficients.from_design(RowDesign(s.design.robots, s.design.magnetization,
                                                        s.design.viscosity))
    assert via_row == row.RowCoefficients.from_coefficients(s.coefficients)
    assert via_row.pair() == s.coefficients
    assert s.row == via_row and s.n_robots == 2


def test_newton_third_law_and_attraction():
    """Interaction forces m_i acc_i sum to zero; each robot is pulled towards the others."""
    c = row.RowCoefficients.from_design(ROW4)
    x = _state(4)
    acc = row.dynamics(0.0, x, 0.0, c)[4:] + np.array(c.a) * x[4:]  # interaction part only
    masses = np.array(ROW4.masses)
    assert abs(masses @ acc) <= 1e-12 * np.sum(np.abs(masses * acc))
    assert acc[0] < 0 < acc[3]  # the first is pulled back, the last forward


def test_identical_robots_relative_motion_ignores_u():
    same = RowDesign.from_lists([0.36e-3] * 3, [0.8] * 3, [0.5] * 3)
    c = row.RowCoefficients.from_design(same)
    x = _state(3, seed=2)
    f0, f1 = row.dynamics(0.0, x, 0.0, c), row.dynamics(0.0, x, 0.3, c)
    rel = f1[3:] - f0[3:]
    assert np.ptp(rel) <= 1e-12 * np.max(np.abs(rel))  # u moves every robot alike


@pytest.mark.parametrize("design", [ROW3, ROW4])
def test_jacobian_against_finite_differences(design):
    c = row.RowCoefficients.from_design(design)
    x = _state(design.n_robots, seed=1)
    n2 = x.size
    J = row.jacobian_state(x, c)
    scale = np.concatenate([np.full(n2 // 2, 1e-3), np.full(n2 // 2, 1e-2)])
    fd = np.empty((n2, n2))
    for k in range(n2):
        h = 1e-6 * scale[k]
        dx = np.zeros(n2)
        dx[k] = h
        fd[:, k] = (row.dynamics(0, x + dx, 0.1, c) - row.dynamics(0, x - dx, 0.1, c)) / (2 * h)
    assert np.allclose(J, fd, rtol=1e-6, atol=1e-6 * np.max(np.abs(J)))
    B = row.input_matrix(c)
    fu = (row.dynamics(0, x, 0.2, c, vf=0.01) - row.dynamics(0, x, 0.1, c, vf=0.01)) / 0.1
    fv = (row.dynamics(0, x, 0.1, c, vf=0.02) - row.dynamics(0, x, 0.1, c, vf=0.01)) / 0.01
    assert np.allclose(B[:, 0], fu, rtol=1e-9) and np.allclose(B[:, 1], fv, rtol=1e-9)


def test_batched_dynamics_and_jacobian():
    c = row.RowCoefficients.from_design(ROW3)
    xs = np.stack([_state(3, s) for s in range(5)])
    u = np.linspace(-0.1, 0.1, 5)
    f = row.dynamics(0.0, xs, u, c)
    J = row.jacobian_state(xs, c)
    for i in range(5):
        assert np.array_equal(f[i], row.dynamics(0.0, xs[i], u[i], c))
        assert np.array_equal(J[i], row.jacobian_state(xs[i], c))


@pytest.mark.parametrize("design", [ROW3, ROW4])
def test_solution_jet_is_the_taylor_series(design):
    """The jet predicts the solve_ivp solution with an error of order h^(K+1)."""
    c = row.RowCoefficients.from_design(design)
    x = _state(design.n_robots, seed=3)
    K = 5
    jet = row.solution_jet(c, x, 0.1, K, vf=0.01)
    assert np.allclose(jet[1], row.dynamics(0, x, 0.1, c, vf=0.01), rtol=1e-13, atol=0)
    assert np.allclose(jet[2], row.jacobian_state(x, c) @ jet[1], rtol=1e-10,
                       atol=1e-12 * np.max(np.abs(jet[2])))
    errs = []
    for h in (2e-4, 1e-4):
        sol = solve_ivp(lambda t, y: row.dynamics(t, y, 0.1, c, vf=0.01), (0, h), x,
                        method="DOP853", rtol=1e-13, atol=1e-16)
        taylor = sum(jet[k] * h**k / math.factorial(k) for k in range(K + 1))
        errs.append(np.max(np.abs(taylor - sol.y[:, -1])[design.n_robots:]))
    assert errs[1] < errs[0] / 20  # ~ 2^6 = 64 for order 6 errors


def test_row_system_block_matches_solve_ivp():
    c = row.RowCoefficients.from_design(ROW3)
    sys = row_sys = row.row_system(c)
    assert row_sys.state_labels == ["p1", "p2", "p3", "v1", "v2", "v3"]
    assert sys.input_labels == ["u", "vf"]
    x0 = _state(3, seed=4)
    x0[3:] = 0.0  # no collision within the 50 ms
    t = np.linspace(0, 0.05, 11)
    resp = control.input_output_response(sys, t, np.vstack([np.full(t.size, 0.1),
                                                            np.zeros(t.size)]), x0,
                                         solve_ivp_kwargs={"rtol": 1e-11, "atol": 1e-14,
                                                           "method": "DOP853"})
    sol = solve_ivp(lambda tt, y: row.dynamics(tt, y, 0.1, c), (0, 0.05), x0, t_eval=t,
                    method="DOP853", rtol=1e-11, atol=1e-14)
    assert np.allclose(resp.states, sol.y, rtol=1e-8, atol=1e-12)


# ---------------------------------------------------------------------------
# N = 2 through the row path: the same figures


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_two_robot_path_equality_along_the_reference(name):
    s = load_scenario(name)
    ref = scenario_reference(s)
    t = np.linspace(0.0, s.simulation.duration, 201)
    x = ref.state(t)
    u = ref.input(t)
    f_pair = pair_dynamics(t, x, u, s.coefficients)
    f_row = row.dynamics(t, x, u, s.row)
    assert np.max(np.abs(f_row - f_pair) / np.max(np.abs(f_pair), axis=0)) <= 1e-12
    J_pair, J_row = pair_jacobian(x, s.coefficients), row.jacobian_state(x, s.row)
    assert np.max(np.abs(J_row - J_pair)) <= 1e-12 * np.max(np.abs(J_pair))
    # the jets of A(t), hence det Gamma (Silverman-Meadows), through both paths
    K = 3
    A_row = row.state_matrix_jet(s.row, ref.position_jet(t, K))
    A_pair = pair_matrix_jet(s.coefficients, ref.gap.jet(t, K))
    for k in range(K + 1):
        assert np.max(np.abs(A_row[k] - A_pair[k])) <= 1e-12 * np.max(np.abs(A_pair[k]))
    B = np.zeros((K + 1, t.size, 4, 1))
    B[0, :, :, 0] = row.input_matrix(s.row)[:, 0]
    det_row = np.linalg.det(silverman_meadows(A_row, B))
    det_pair = np.linalg.det(silverman_meadows(A_pair, B))
    assert np.max(np.abs(det_row - det_pair)) <= 1e-12 * np.max(np.abs(det_pair))


def test_two_robot_tvlqr_gains_through_the_row_path():
    s = load_scenario("sim1")
    ref = scenario_reference(s, duration=0.3)
    t = np.arange(31) * 1e-2
    pair = reference_model(ref, t)

    def A(tt):
        return row.state_matrix_jet(s.row, ref.position_jet(np.atleast_1d(tt), 0))[0]

    # reference_model integrates Gamma_w with Phi, Gamma (one model for tvlqr and lqg):
    # the row route does the same, so the two differ by the route to A(t) alone
    via_row = discretize_ltv(A, row.input_matrix(s.row)[:, :1], t, extra=accel_input(2))
    # the sampled model of the tvlqr gains: the same to 1e-12
    assert np.max(np.abs(via_row.Phi - pair.Phi)) <= 1e-12 * np.max(np.abs(pair.Phi))
    assert np.max(np.abs(via_row.Gamma - pair.Gamma)) <= 1e-12 * np.max(np.abs(pair.Gamma))
    kw = {"position_scale": 1e-3, "velocity_scale": 1e-2, "input_scale": 0.2}
    K_pair, _ = tvlqr_gains(pair, **kw)
    K_row, _ = tvlqr_gains(via_row, **kw)
    # the Riccati recursion (DARE terminal) amplifies rounding: a perturbation of the pair's
    # own model as large as the two routes' measured model difference (at least 1e-15
    # relative; it is 1e-16..1e-13 by BLAS and numpy version) moves its gains by about as
    # much as the row route does
    diff = max(np.max(np.abs(via_row.Phi - pair.Phi)) / np.max(np.abs(pair.Phi)),
               np.max(np.abs(via_row.Gamma - pair.Gamma)) / np.max(np.abs(pair.Gamma)), 1e-15)
    rng = np.random.default_rng(0)
    nudged = replace(pair, Phi=pair.Phi * (1 + diff * rng.standard_normal(pair.Phi.shape)))
    K_nudged, _ = tvlqr_gains(nudged, **kw)
    own = np.max(np.abs(K_nudged - K_pair))
    assert 0 < own and np.max(np.abs(K_row - K_pair)) <= 10 * own
    assert np.max(np.abs(K_row - K_pair)) <= 1e-9 * np.max(np.abs(K_pair))


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_params_json_two_robots(name, capsys):
    assert main(["params", name, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_robots"] == 2
    em = out["e_matrix"]
    assert out["e"] == [em[0][1], em[1][0]] and em[0][0] == em[1][1] == 0.0
    assert {"a", "alpha", "e", "chi"} <= out.keys()


# ---------------------------------------------------------------------------
# scenario files of N robots

ROW3_TOML = """
name = "row3"
[design]
radius = [0.30e-3, 0.36e-3, 0.42e-3]
magnetic_ratio = [0.6, 0.8, 0.97]
magnetization = 1.23e6
wall_ratio = [0.5, 0.45, 0.5]
viscosity = 0.0211
"""


def test_params_only_needs_design_and_name(tmp_path, capsys):
    path = tmp_path / "row3.toml"
    path.write_text(ROW3_TOML)
    assert main(["params", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_robots"] == 3 and len(out["a"]) == 3 and len(out["alpha"]) == 3
    assert "chi" not in out and "e" not in out
    c = row.RowCoefficients.from_design(ROW3)
    assert np.allclose(out["e_matrix"], c.e_matrix, rtol=1e-15)
    assert np.diag(out["e_matrix"]).tolist() == [0.0] * 3
    assert main(["params", str(path)]) == 0
    assert "robot 3" in capsys.readouterr().out


def test_two_robot_file_without_the_other_tables(tmp_path, capsys):
    text = ROW3_TOML.replace("0.30e-3, ", "").replace("0.6, ", "").replace("0.5, 0.45", "0.45")
    path = tmp_path / "pair.toml"
    path.write_text(text)
    assert main(["params", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n_robots"] == 2
    assert main(["simulate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "[" in err and "is required by this command" in err and err.count("\n") == 1


def test_missing_table_names_itself():
    s = scenario_from_text(ROW3_TOML)
    with pytest.raises(InputError, match=r"^\[simulation\] = '<missing>': is required"):
        _ = s.simulation.duration
    with pytest.raises(InputError, match="two robots only"):
        _ = s.coefficients.chi


BAD = [
    ("radius = [0.30e-3, 0.36e-3, 0.42e-3]", "radius = [0.30e-3]", "design.radius",
     "N >= 2"),
    ("magnetic_ratio = [0.6, 0.8, 0.97]", "magnetic_ratio = [0.6, 0.8]",
     "design.magnetic_ratio", "must have 3 values"),
    ("wall_ratio = [0.5, 0.45, 0.5]", "wall_ratio = [0.5, 0.45, 0.5, 0.5]",
     "design.wall_ratio", "must have 3 values"),
]


@pytest.mark.parametrize(("old", "new", "key", "rule"), BAD)
def test_bad_rows(old, new, key, rule):
    with pytest.raises(InputError) as info:
        scenario_from_text(ROW3_TOML.replace(old, new))
    assert info.value.key == key and rule in str(info.value)


@pytest.mark.parametrize(("x0", "rule"), [
    ([0.0, 5e-3, -5e-3, 0, 0, 0], "p1 - p2 > r1 + r2"),  # out of order
    ([0.0, -5e-3, -5.5e-3, 0, 0, 0], "p2 - p3 > r2 + r3"),  # overlapping
])
def test_rows_out_of_order_or_overlapping(x0, rule):
    text = ROW3_TOML + f"""
[simulation]
x0 = {x0}
duration = 2.0
sample_time = 1e-3
"""
    with pytest.raises(InputError) as info:
        scenario_from_text(text)
    assert info.value.key == "simulation.x0" and rule in str(info.value)
    maneuver = ROW3_TOML + f"""
[maneuver]
positions = {x0[:3]}
gap_change = 2e-3
duration = 2.0
"""
    with pytest.raises(InputError) as info:
        scenario_from_text(maneuver)
    assert info.value.key == "maneuver.positions" and rule in str(info.value)


def test_normalized_rows():
    text = """
name = "n3"
[normalized]
a = [250.0, 180.0, 140.0]
alpha = [150.0, 160.0, 165.0]
e_matrix = [[0, 2e-8, 3e-8], [1e-8, 0, 3e-8], [1e-8, 2e-8, 0]]
"""
    s = scenario_from_text(text)
    assert s.n_robots == 3 and s.row.contact_distances == (0.0, 0.0)
    assert params_dict(s)["e_matrix"][2][1] == 2e-8
    with pytest.raises(InputError, match="e_matrix\\[1\\]\\[1\\]"):
        scenario_from_text(text.replace("[1e-8, 0, 3e-8]", "[1e-8, 1e-9, 3e-8]"))
    with pytest.raises(InputError, match="normalized.e = .*is for two robots"):
        scenario_from_text(text.replace("e_matrix = [[0, 2e-8, 3e-8], [1e-8, 0, 3e-8], "
                                        "[1e-8, 2e-8, 0]]", "e = [1e-8, 1e-8, 1e-8]"))
    with pytest.raises(InputError, match="normalized.e_matrix\\[2\\]"):
        scenario_from_text(text.replace("[1e-8, 2e-8, 0]]", "[1e-8, 2e-8]]"))
    with pytest.raises(InputError, match="gap = .*two robots only"):
        scenario_from_text(text + '[gap]\nexpr = "1e-2"\n')


@pytest.mark.parametrize("command", ["controllability", "observability"])
def test_two_robot_commands_refuse_a_row(command, tmp_path, capsys):
    path = tmp_path / "row3.toml"
    path.write_text(ROW3_TOML)
    assert main([command, str(path)]) == 2
    err = capsys.readouterr().err
    assert "n_robots = 3" in err and "two robots" in err and err.count("\n") == 1


@pytest.mark.parametrize("command", ["simulate", "montecarlo"])
def test_simulate_of_a_row_needs_its_controller_table(command, tmp_path, capsys):
    """simulate and montecarlo run rows (tests/test_registry.py, tests/test_montecarlo.py);
    without [controller] they say so."""
    path = tmp_path / "row3.toml"
    path.write_text(ROW3_TOML)
    assert main([command, str(path)]) == 2
    err = capsys.readouterr().err
    assert "[controller] = '<missing>': is required" in err and err.count("\n") == 1


ROW3_NORMALIZED = """
name = "n3"
[normalized]
a = [250.0, 180.0, 140.0]
alpha = [150.0, 160.0, 165.0]
e_matrix = [[0, 2e-8, 3e-8], [1e-8, 0, 3e-8], [1e-8, 2e-8, 0]]
[simulation]
x0 = [0.0, -10e-3, -20e-3, 0.0, 0.0, 0.0]
duration = 0.1
sample_time = 1e-2
"""
ROW3_TRUTH = """
[truth]
a = [251.0, 181.0, 141.0]
alpha = [151.0, 161.0, 166.0]
e_matrix = [[0, 2.1e-8, 3.1e-8], [1.1e-8, 0, 3.1e-8], [1.1e-8, 2.1e-8, 0]]
contact_distances = [5e-4, 6e-4]
"""


def test_a_row_truth_table_is_the_simulated_plant():
    """[truth] of a row (a Monte Carlo replay): a, alpha, e_matrix, contact_distances; the
    model stays the controller's."""
    s = scenario_from_text(ROW3_NORMALIZED + ROW3_TRUTH)
    assert s.row.a == (250.0, 180.0, 140.0) and s.row.contact_distances == (0.0, 0.0)
    assert s.plant_coefficients is s.truth
    assert s.truth == row.RowCoefficients((251.0, 181.0, 141.0), (151.0, 161.0, 166.0),
                                          ((0, 2.1e-8, 3.1e-8), (1.1e-8, 0, 3.1e-8),
                                           (1.1e-8, 2.1e-8, 0)), (5e-4, 6e-4))
    default = scenario_from_text(ROW3_NORMALIZED + ROW3_TRUTH.replace(
        "contact_distances = [5e-4, 6e-4]\n", ""))
    assert default.truth.contact_distances == default.row.contact_distances
    plain = scenario_from_text(ROW3_NORMALIZED)
    assert plain.truth is None and plain.plant_coefficients is plain.row


@pytest.mark.parametrize("change, message", [
    (("e_matrix = [[0, 2.1e-8, 3.1e-8], [1.1e-8, 0, 3.1e-8], [1.1e-8, 2.1e-8, 0]]",
      "e = [1e-8, 1e-8]"), "truth.e = [1e-08, 1e-08]: is for two robots; with N = 3"),
    (("contact_distances = [5e-4, 6e-4]", "contact_distance = 5e-4"),
     "truth.contact_distance = 0.0005: is for two robots"),
    (("contact_distances = [5e-4, 6e-4]", "contact_distances = [5e-4]"),
     "truth.contact_distances = [0.0005] m: must have 2 values"),
    (("[1.1e-8, 2.1e-8, 0]]", "[1.1e-8, 2.1e-8, 1e-9]]"), "truth.e_matrix[2][2] = 1e-09"),
    (("[1.1e-8, 2.1e-8, 0]]", "[1.1e-8, 2.1e-8]]"), "truth.e_matrix[2]"),
    (("a = [251.0, 181.0, 141.0]", "a = [251.0, -1.0, 141.0]"), "truth.a[1] = -1"),
    (("contact_distances = [5e-4, 6e-4]", "contact_distances = [5e-4, 0.0105]"),
     "simulation.x0 = [0.0, -0.01, -0.02, 0.0, 0.0, 0.0]: must satisfy p2 - p3 > "
     "truth.contact_distances[1] = 0.0105 m"),
])
def test_a_bad_row_truth_table_is_refused_naming_the_key(change, message):
    text = ROW3_NORMALIZED + ROW3_TRUTH
    assert change[0] in text
    with pytest.raises(InputError) as info:
        scenario_from_text(text.replace(*change))
    assert message in str(info.value)


def test_a_two_robot_truth_table_keeps_its_keys():
    text = ROW3_NORMALIZED.replace("250.0, 180.0, 140.0", "250.0, 180.0").replace(
        "150.0, 160.0, 165.0", "150.0, 160.0").replace(
        "e_matrix = [[0, 2e-8, 3e-8], [1e-8, 0, 3e-8], [1e-8, 2e-8, 0]]", "e = [2e-8, 1e-8]"
    ).replace("x0 = [0.0, -10e-3, -20e-3, 0.0, 0.0, 0.0]", "x0 = [0.0, -10e-3, 0.0, 0.0]")
    truth = "[truth]\na = [251.0, 181.0]\nalpha = [151.0, 161.0]\n"
    with pytest.raises(InputError, match=r"^truth.e = '<missing>': is required in \[truth\]"):
        scenario_from_text(text + truth)
    with pytest.raises(InputError, match="truth.e_matrix = .*is for a row of N > 2 robots"):
        scenario_from_text(text + truth + "e_matrix = [[0, 1e-8], [1e-8, 0]]\n")
    s = scenario_from_text(text + truth + "e = [2.5e-8, 1.5e-8]\n")
    assert s.plant_coefficients.e == (2.5e-8, 1.5e-8) and s.coefficients.e == (2e-8, 1e-8)


def test_bad_coefficients_are_input_errors():
    with pytest.raises(InputError, match=r"^coefficients = 'list': must be RowCoefficients"):
        row.input_matrix([1.0, 2.0])
