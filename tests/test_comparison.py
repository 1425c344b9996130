"""Comparison rows, the blood-velocity offset with integral action, and the CLI around them.

The steady state under a constant blood velocity vf is checked against an
independent solution of (6)/(8) at rest; convergence_time on a synthetic
result; the compare / simulate --controller commands end to end.
"""

import json
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lti_microbots.base.errors import InputError
from lti_microbots.cli.entry import main
from lti_microbots.engine.simulation import SimulationResult, prepare_loop, scenario_reference
from lti_microbots.model.plant import jacobian_input, jacobian_state
from lti_microbots.scenario import load as scenario_module
from lti_microbots.scenario.load import load_scenario
from lti_microbots.studies.comparison import (
    CONVERGENCE_BOUND,
    ComparisonRow,
    compare_row,
    convergence_time,
    steady_offset,
    steady_offset_floor,
)

ROOT = Path(__file__).resolve().parents[1]
SIM1_TEXT = (ROOT / "lti_microbots" / "scenarios" / "sim1.toml").read_text()
VF = 5e-3


@pytest.fixture(scope="module")
def sim1():
    """sim1 (5 s) and its reference, planned once."""
    s = load_scenario("sim1")
    return s, scenario_reference(s)


def rest_offsets(reference, vf, t):
    """Gap error delta and input change du at rest under vf, common mode zero, at time t:
    linearized (8) from plant.jacobian_state, and exactly from (6)."""
    c = reference.coefficients
    x = reference.state(np.array([t]))[0]
    A, B = jacobian_state(x, c), jacobian_input(c)
    # d = (delta/2, -delta/2, 0, 0): rows 3, 4 of A d + B[:, 0] du + B[:, 1] vf = 0
    M = np.column_stack([(A[2:, 0] - A[2:, 1]) / 2, B[2:, 0]])
    lin = np.linalg.solve(M, -vf * B[2:, 1])
    # (6) at rest relative to the reference: -e1 D + alpha1 du = -a1 vf, e2 D + alpha2 du =
    # -a2 vf with D = (f + delta)^-4 - f^-4: linear in (D, du)
    f = x[0] - x[1]
    D, du = np.linalg.solve([[-c.e[0], c.alpha[0]], [c.e[1], c.alpha[1]]], -vf * np.array(c.a))
    exact = (f**-4 + D) ** -0.25 - f
    return lin[0], lin[1], exact, du


# ---------------------------------------------------------------------------
# vf and integral action


def test_floor_is_the_rest_state_of_6(sim1):
    """steady_offset_floor: |delta| / 2 of (6) at rest at the final gap, solved here in closed
    form (linear in D = (f + delta)^-4 - f^-4); the linearized (8) is only its first guess."""
    s, ref = sim1
    plan = prepare_loop(s.with_simulation(duration=0.5, stats_window=(0.0, 0.5)))
    for vf in (1e-3, VF, -2e-3):
        delta_lin, du_lin, delta, du = rest_offsets(plan.reference, vf, plan.t[-1])
        assert steady_offset_floor(plan, vf) == pytest.approx(abs(delta) / 2, rel=1e-10)
        assert abs(delta_lin - delta) < 0.2 * abs(delta)  # same sign and size as (8)'s
    # at 5 mm/s the linearization is 13 % off: the floor must not be (8)'s
    delta_lin, _, delta, _ = rest_offsets(plan.reference, VF, plan.t[-1])
    assert abs(delta_lin) > 1.1 * abs(delta)


@pytest.fixture(scope="module")
def offsets(sim1):
    """steady_offset at vf = 5 mm/s from x_r(0), tvlqr without and with integral action."""
    s, ref = sim1
    s0 = s.with_simulation(x0=tuple(ref.state(np.array([0.0]))[0]))
    plain = steady_offset(s0, "tvlqr", vf=VF, integral=False, reference=ref)
    with_int = steady_offset(s0.with_controller(kind="tvlqr", integral=True), "tvlqr", vf=VF,
                             reference=ref)
    return plain, with_int, rest_offsets(ref, VF, 5.0)


def test_vf_offset_without_integral_is_the_exact_rest_state(offsets):
    plain, _, (_, _, delta, _) = offsets
    assert plain["completed"]
    assert plain["common_mode"] > 2e-3  # proportional control keeps a common-mode offset
    assert plain["gap"] == pytest.approx(delta, rel=1e-6)  # (6) at rest, not (8)
    assert plain["offset"] > 10 * plain["floor"]


def test_integral_action_removes_the_common_mode(offsets):
    plain, with_int, (_, _, delta, _) = offsets
    assert with_int["completed"]
    assert with_int["common_mode"] < 1e-2 * plain["common_mode"]
    assert with_int["gap"] == pytest.approx(delta, rel=1e-2)
    # max_i |offset| reaches the floor |delta| / 2, the smallest possible with one input
    assert with_int["floor"] == pytest.approx(abs(delta) / 2, rel=1e-10)
    assert with_int["floor"] * (1 - 1e-6) <= with_int["offset"] <= 1.02 * with_int["floor"]


@pytest.mark.xfail(strict=True, reason=(
    "tvlqr + integral action (with_controller(kind='tvlqr', integral=True), default "
    "integral_scale = 0.1 s x position_scale) from sim1's own x0 makes the robots touch at "
    "t = 0.1232 s under vf = 5 mm/s (0.1234 s with vf = 0, noise-free; 95 % of samples "
    "saturated), while tvlqr without integral converges: the augmented design's larger "
    "proportional gains (K(0) = [1734, -1267, 4.7, -9.7] against [541, -456, 0.0, -5.3]) "
    "hold u at +u_max for 0.11 s (xi stays frozen at 0, so it is not windup) and the gap "
    "error swings from +4.5 mm to -11 mm; steady_offset then returns offset None"))
def test_integral_offset_from_the_scenario_start(sim1, offsets):
    s, ref = sim1
    plain, _, _ = offsets
    with_int = steady_offset(s.with_controller(kind="tvlqr", integral=True), "tvlqr", vf=VF,
                             reference=ref)
    assert with_int["completed"]
    assert with_int["common_mode"] < 0.1 * plain["common_mode"]
    assert with_int["offset"] == pytest.approx(with_int["floor"], rel=0.1)


# ---------------------------------------------------------------------------
# convergence_time and rows


def synthetic(err_p, completed=True, ts=0.1):
    """A SimulationResult whose position errors are ``err_p`` (M, 2)."""
    err_p = np.asarray(err_p, float)
    m = err_p.shape[0]
    t = np.arange(m) * ts
    x_ref = np.zeros((m, 4))  # errors exact in floating point
    x = x_ref.copy()
    x[:, :2] += err_p
    z = np.zeros(m)
    return SimulationResult(t, x, x_ref, x.copy(), z, z, np.zeros(m, bool), completed,
                            "completed" if completed else "stopped", (0.0, t[-1]))


def test_convergence_time_on_a_synthetic_result():
    b = CONVERGENCE_BOUND
    # max_i |e_i| < bound from sample 3 on (robot 2 is the last one to settle)
    e = [[5 * b, 0], [2 * b, 3 * b], [0.5 * b, 1.5 * b], [0.2 * b, -0.9 * b], [0, 0.1 * b]]
    assert convergence_time(synthetic(e)) == pytest.approx(0.3)
    # an excursion after a first settling: the last entry into the band counts
    e2 = [[2 * b, 0], [0.1 * b, 0], [-1.2 * b, 0], [0.5 * b, 0], [0.2 * b, 0]]
    assert convergence_time(synthetic(e2)) == pytest.approx(0.3)
    # exactly on the bound is not below it
    assert convergence_time(synthetic([[b, 0], [0.5 * b, 0]])) == pytest.approx(0.1)
    # settled from the start
    assert convergence_time(synthetic([[0.1 * b, -0.1 * b]] * 3)) == 0.0
    # never settles: out of the band at the last sample, or never in it
    assert convergence_time(synthetic([[0.1 * b, 0], [0.1 * b, 0], [0, 3 * b]])) is None
    assert convergence_time(synthetic([[2 * b, 2 * b]] * 4)) is None
    # NaN errors are not below the bound; a run that stopped has no convergence time
    assert convergence_time(synthetic([[0, 0], [np.nan, 0]])) is None
    assert convergence_time(synthetic(e, completed=False)) is None
    # another bound
    assert convergence_time(synthetic(e), bound=10 * b) == pytest.approx(0.0)


def test_compare_row_of_a_short_run():
    s = load_scenario("sim1").with_simulation(duration=0.3, stats_window=(0.1, 0.3))
    row = compare_row(s, "tvlqr", sample_time=0.01)
    assert isinstance(row, ComparisonRow)
    assert (row.controller, row.measure, row.sample_time, row.integral) == \
        ("tvlqr", "full", 0.01, False)
    d = row.to_dict()
    json.dumps(d, allow_nan=False)
    assert len(d["tracking_std"]) == 4 and len(d["final_error"]) == 4
    assert 0 < row.max_abs_u <= s.controller.u_max * (1 + 1e-12)
    assert 0.0 <= row.saturation_fraction <= 1.0


# ---------------------------------------------------------------------------
# CLI


ROW_KEYS = {"controller", "measure", "sample_time", "completed", "converged", "tracking_std",
            "final_error", "max_abs_u", "saturation_fraction"}


def test_cli_compare_json(capsys):
    code = main(["compare", "sim1", "--json", "--sample-time", "0.01", "--controller", "tvlqr"])
    out, err = capsys.readouterr()
    assert code == 0
    lines = out.strip().splitlines()
    assert len(lines) == 1
    obj = json.loads(lines[0])
    assert obj["scenario"] == "sim1"
    assert isinstance(obj["rows"], list) and len(obj["rows"]) == 1
    row = obj["rows"][0]
    assert ROW_KEYS <= set(row)
    assert row["controller"] == "tvlqr" and row["measure"] == "full"
    assert row["sample_time"] == 0.01
    assert row["completed"] is True and isinstance(row["converged"], bool)
    assert len(row["tracking_std"]) == 4 and len(row["final_error"]) == 4
    assert row["verdict"] in ("converged", "not converged", "diverged")
    assert (row["verdict"] == "converged") is row["converged"]
    assert len(row["tracking_bias"]) == len(row["tracking_rms"]) == 4  # beside the std
    np.testing.assert_allclose(np.square(row["tracking_rms"]), np.square(row["tracking_bias"])
                               + np.square(row["tracking_std"]), rtol=1e-9)


@pytest.mark.parametrize("command", ["compare", "simulate", "montecarlo"])
def test_cli_refuses_an_unknown_controller(capsys, command):
    code = main([command, "sim1", "--controller", "pid"])
    out, err = capsys.readouterr()
    assert code == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1
    assert "--controller" in lines[0] and "pid" in lines[0]
    assert "Traceback" not in err


def test_cli_simulate_with_a_controller_json(capsys):
    code = main(["simulate", "sim1", "--controller", "tvlqr", "--json"])
    out, _ = capsys.readouterr()
    obj = json.loads(out)
    assert code == 0
    assert {"controller", "converged", "warnings"} <= set(obj)
    assert obj["controller"] == "tvlqr"
    assert isinstance(obj["converged"], bool) and isinstance(obj["warnings"], list)
    assert obj["converged"] is (obj["completed"] and max(map(abs, obj["final_error"][:2]))
                                <= 1e-3)


@pytest.mark.parametrize("line, value, key", [
    ("kind", '"pid"', "controller.kind"),
    ("position_scale", "-1", "controller.position_scale"),
    ("position_scale", "0", "controller.position_scale"),
    ("velocity_scale", "-1e-2", "controller.velocity_scale"),
    ("integral", '"yes"', "controller.integral"),
])
def test_scenario_file_controller_refusals(tmp_path, line, value, key):
    text = SIM1_TEXT.replace("u_max = 0.2", f"u_max = 0.2\n{line} = {value}")
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InputError) as exc:
        load_scenario(path)
    assert exc.value.key == key
    assert key in str(exc.value)
    code = main(["params", str(path)])
    assert code == 2


def test_scenario_file_controller_settings_are_read(tmp_path):
    text = SIM1_TEXT.replace("u_max = 0.2", 'u_max = 0.2\nkind = "tvlqr"\nintegral = true\n'
                             "position_scale = 2e-3")
    path = tmp_path / "ok.toml"
    path.write_text(text)
    s = load_scenario(path)
    assert (s.controller.kind, s.controller.integral, s.controller.position_scale) == \
        ("tvlqr", True, 2e-3)
    default_time = getattr(scenario_module, "DEFAULT_INTEGRAL_TIME", 1.0)
    assert s.controller.integral_weight_scale == pytest.approx(2e-3 * default_time, rel=1e-15)
    assert_allclose(s.controller.input_weight_scale, 0.2)


def test_cli_simulate_vf_on_a_short_file(tmp_path, capsys):
    """--vf reaches the true plant (and only it): the JSON run equals simulate(..., vf=...)."""
    from lti_microbots.engine.simulation import simulate

    text = SIM1_TEXT.replace("duration = 5.0", "duration = 0.3").replace(
        "stats_window = [3.0, 5.0]", "stats_window = [0.1, 0.3]")
    path = tmp_path / "short.toml"
    path.write_text(text)
    code = main(["simulate", str(path), "--controller", "tvlqr", "--vf", "0.005", "--json"])
    obj = json.loads(capsys.readouterr().out)
    assert obj["vf"] == 0.005 and obj["controller"] == "tvlqr"
    assert code == {"converged": 0, "not converged": 3}[obj["verdict"]]  # 0.3 s: not yet
    s = load_scenario(path).with_controller(kind="tvlqr")
    want = simulate(s, vf=5e-3).summary()
    plain = simulate(s).summary()
    assert_allclose(obj["final_error"], want["final_error"], rtol=1e-12, atol=0)
    assert np.max(np.abs(np.subtract(want["final_error"], plain["final_error"]))) > 1e-5
