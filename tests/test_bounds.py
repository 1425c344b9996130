"""Bounded work and magnitude rules (issue 13 items 2-4, docs/limits.md).

Each reproducer of the issue is an edit of the built-in sim1.toml / sim2.toml
(SHORT: duration 0.2 s with stats_window [0, 0.2]) given to the command line
in-process; it must end with exit 2 (bad input) and one stderr line naming
the key and the rule, before any long computation starts. The rules
themselves are tested against closed forms at their boundaries.
"""

from __future__ import annotations

import math
import re
from importlib import resources

import numpy as np
import pytest

from lti_microbots.base import limits
from lti_microbots.base.errors import ComputationError, InputError
from lti_microbots.cli.entry import main
from lti_microbots.controllers.backstepping import triangular_form
from lti_microbots.estimation.filter_design import design_filter
from lti_microbots.ltv.controllability import det_gamma_closed_form
from lti_microbots.model.parameters import Coefficients
from lti_microbots.numerics.expressions import TimeFunction
from lti_microbots.scenario.load import load_scenario, scenario_from_text

SIM = {name: resources.files("lti_microbots").joinpath(f"scenarios/{name}.toml").read_text()
       for name in ("sim1", "sim2")}
SHORT = [("simulation", "duration", "0.2"), ("simulation", "stats_window", "[0.0, 0.2]")]


def edit(base: str, edits) -> str:
    """``base`` (sim1 or sim2) with ``key = value`` set in ``[table]`` (added if absent)."""
    lines = SIM[base].split("\n")
    for table, key, value in edits:
        out, cur, done = [], None, False
        for line in lines:
            m = re.match(r"^\[(\w+)\]", line)
            if m:
                cur = m.group(1)
            if cur == table and re.match(rf"^{key}\s*=", line):
                line, done = f"{key} = {value}", True
            out.append(line)
        if not done:
            if f"[{table}]" in out:
                out.insert(out.index(f"[{table}]") + 1, f"{key} = {value}")
            else:
                out += [f"[{table}]", f"{key} = {value}"]
        lines = out
    return "\n".join(lines)


def normalized(base: str, a, alpha, e) -> str:
    text = SIM[base]
    return re.sub(r"\[design\].*?(?=\n\[gap\])",
                  f"[normalized]\na = {a}\nalpha = {alpha}\ne = {e}\n", text, flags=re.S)


def run(tmp_path, capsys, text: str, argv: list[str]):
    path = tmp_path / "t.toml"
    path.write_text(text)
    code = main([argv[0], str(path), *argv[1:]])
    out = capsys.readouterr()
    return code, out.out, out.err


def refused(tmp_path, capsys, text, argv, *needles):
    code, out, err = run(tmp_path, capsys, text, argv)
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("lti-microbots: error: "), err
    assert "Traceback" not in err
    if "--json" in argv:
        assert out == ""
    for needle in needles:
        assert needle in err, err
    return err


# ---------------------------------------------------------------------------
# the reproducers of issue 13 (each must be refused at load or command start)

LOAD_CASES = {
    "sample_time 1e-15": ("sim1", [("simulation", "sample_time", "1e-15")], "simulate",
                          ("simulation.sample_time", "work limit is 100000 samples")),
    "sample_time 5e-324": ("sim1", [("simulation", "sample_time", "5e-324")], "simulate",
                           ("simulation.sample_time", "= inf samples")),
    "sample_time 1e-300": ("sim1", [("simulation", "sample_time", "1e-300")], "simulate",
                           ("simulation.sample_time", "work limit")),
    "duration 1e4": ("sim1", [("simulation", "duration", "1e4")], "simulate",
                     ("simulation.sample_time", "1e+07 samples")),
    "gains 1e308": ("sim1", SHORT + [("controller", "gains", "[25.0, 1e308, 25.0, 3.0]")],
                    "simulate", ("controller.gains[1] = 1e+308", "time constants")),
    "noise_std 1e308": ("sim1", SHORT + [("simulation", "noise_std", "1e308")], "simulate",
                        ("simulation.noise_std[0] = 1e+308", "cannot tell the robots' order")),
    "noise_std 1e300": ("sim1", SHORT + [("simulation", "noise_std", "1e300")], "simulate",
                        ("simulation.noise_std[0]", "<= 1 f(0)")),
    "x0[0] 1e308": ("sim1", SHORT + [("simulation", "x0", "[1e308, -7.5e-3, 0.2, 0.2]")],
                    "simulate", ("simulation.x0[0] = 1e+308 m", "|p_i| <= 1000 f(0)")),
    "x0 +-1e300": ("sim1", SHORT + [("simulation", "x0", "[1e300, -1e300, 0.0, 0.0]")],
                   "simulate", ("simulation.x0[0] = 1e+300 m",)),
    "x1 1e308": ("sim1", SHORT + [("reference", "x1", "1e308")], "simulate",
                 ("reference.x1 = 1e+308 m",)),
    "viscosity x1e12": ("sim1", [("design", "viscosity", "0.0211e12")], "plan",
                        ("derived a[0]", "drag time constants", "design.radius")),
    "radius[0] x1e-12": ("sim1", [("design", "radius", "[0.360e-15, 0.405e-3]")], "plan",
                         ("derived a[0]", f"work limit is {limits.MAX_DRAG_TIME_CONSTANTS:.0f}")),
    "wall_ratio[0] x1e-12": ("sim1", [("design", "wall_ratio", "[0.5034e-12, 0.4529]")], "plan",
                             ("derived a[0]",)),
    "duration 1e-300": ("sim1", [("simulation", "duration", "1e-300"),
                                 ("simulation", "sample_time", "1e-300"),
                                 ("simulation", "stats_window", "[0.0, 1e-300]")],
                        "controllability", ("simulation.duration = 1e-300 s", "at least 1e-06")),
    "sim2 viscosity 1e300": ("sim2", [("design", "viscosity", "1e300")], "controllability",
                             ("derived a[0]",)),
    "sim2 wall_ratio[0] 1e-300": ("sim2", [("design", "wall_ratio", "[1e-300, 0.6942]")],
                                  "simulate", ("derived a[0]",)),
    "magnetic_ratio 1e-300": ("sim2", [("design", "magnetic_ratio", "[1e-300, 1e-300]")],
                              "controllability --json",
                              ("derived alpha[0]", "moves robot 1 by", "must be >= 1e-12 f(0)")),
}


@pytest.mark.parametrize("case", sorted(LOAD_CASES))
def test_issue_reproducers_refused_at_load(tmp_path, capsys, case):
    base, edits, command, needles = LOAD_CASES[case]
    refused(tmp_path, capsys, edit(base, edits), command.split(), *needles)


def test_normalized_alpha_1e300_refused(tmp_path, capsys):
    text = normalized("sim1", "[255.3, 174.6]", "[1e300, 163.0]", "[3.01e-8, 1.65e-8]")
    refused(tmp_path, capsys, text, ["controllability"], "normalized.alpha[0] = 1e+300")


@pytest.mark.parametrize("command", ["plan", "simulate", "controllability"])
def test_reference_x1_1e300_refused_the_same_by_every_command(tmp_path, capsys, command):
    err = refused(tmp_path, capsys, edit("sim1", SHORT + [("reference", "x1", "1e300")]),
                  [command], "reference.x1 = 1e+300 m", "|x_r1(0)| <= 1000 f(0)")
    assert "gap.expr" not in err


GAP_CASES = {
    "1e-2 + 1e-9/(t-1.0001)**2": "changes too fast",
    "1e-2 + 1e-3*sin(1e6*t)": "changes too fast",
    "1e-2*(2+sin(1/(t+1e-9)))": "changes too fast",
    "1e-2*(2+atan(1e10*(t-1)))": "changes too fast",
}


@pytest.mark.parametrize("expr", sorted(GAP_CASES))
def test_fast_gaps_refused_before_planning(tmp_path, capsys, expr):
    refused(tmp_path, capsys, edit("sim2", [("gap", "expr", f'"{expr}"')]), ["plan"],
            "gap.expr", GAP_CASES[expr], "work limit 1000")


def test_points_beyond_the_work_limit_refused(capsys):
    assert main(["plan", "sim1", "--points", str(limits.MAX_POINTS + 1)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "work limit" in err


def test_sample_time_flag_beyond_the_work_limit_refused(capsys):
    """The library keys the error by the scenario key; the command line names its flag."""
    assert main(["simulate", "sim1", "--sample-time", "1e-12"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--sample-time = 1e-12 s" in err and "work limit" in err


# --- [observer] stds: refused when the filter is designed (no plan needed)

OBSERVER_CASES = {
    "accel_std = 0.0": "observer.accel_std = 0 m/s^2",
    "accel_std = 1e300": "observer.accel_std = 1e+300",
    "initial_std = [1e300, 1e300, 1e300, 1e300]": "observer.initial_std = 1e+300",
    "noise_std = 1e300": "observer.noise_std = 1e+300",
    "noise_std = 1e-300": "observer.noise_std = 1e-300",
    "noise_std = 1e-150": "observer.noise_std = 1e-150 m: must be in [1e-09, 1000] x f(0)",
    "accel_std = 1e150": ("observer.accel_std = 1e+150 m/s^2: must be in [1e-09, 1000] x "
                          "alpha_max U"),
}


@pytest.mark.parametrize("line", sorted(OBSERVER_CASES))
def test_observer_stds_refused(line):
    key, value = (x.strip() for x in line.split("="))
    s = scenario_from_text(edit("sim1", SHORT + [("observer", key, value)]))
    with pytest.raises(InputError) as exc:
        design_filter(s)
    assert str(exc.value).startswith(OBSERVER_CASES[line])


def test_observer_accel_std_zero_on_the_command_line(tmp_path, capsys):
    refused(tmp_path, capsys, edit("sim1", SHORT + [("observer", "accel_std", "0.0")]),
            ["simulate", "--json"], "observer.accel_std = 0 m/s^2")


# ---------------------------------------------------------------------------
# what ships is accepted, with room to spare


@pytest.mark.parametrize("name", ["sim1", "sim2", "analysis/scenarios/blood.toml"])
def test_shipped_scenarios_within_every_limit(name):
    s = load_scenario(name)
    sim = s.simulation
    assert sim.duration / sim.sample_time <= limits.MAX_SAMPLES / 4
    tau = limits.check_gap_rates(s.gap, duration=sim.duration)
    assert sim.duration / tau <= limits.MAX_GAP_TIME_SCALES / 10
    design_filter(s)  # the default observer design passes the std ranges


# ---------------------------------------------------------------------------
# the rules at their boundaries


def test_check_samples_boundary():
    assert limits.check_samples(duration=1.0,
                                sample_time=1.0 / limits.MAX_SAMPLES) == limits.MAX_SAMPLES
    assert limits.check_samples(  # rounding
        duration=0.2, sample_time=0.2 / limits.MAX_SAMPLES) == limits.MAX_SAMPLES
    with pytest.raises(InputError, match="work limit"):
        limits.check_samples(duration=1.0, sample_time=1.0 / (limits.MAX_SAMPLES * 1.001))
    with pytest.raises(InputError, match="inf samples"):
        limits.check_samples(duration=1.0, sample_time=5e-324)


def test_check_points_boundary():
    assert limits.check_points(limits.MAX_POINTS) == limits.MAX_POINTS
    for bad in (limits.MAX_POINTS + 1, 1, True, 2.0):
        with pytest.raises(InputError):
            limits.check_points(bad)


def test_time_scale_rules():
    c = Coefficients((100.0, 50.0), (150.0, 150.0), (1e-8, 1e-8))  # chi3 = 0
    T = limits.MAX_DRAG_TIME_CONSTANTS / 100.0
    limits.check_time_scales(c, T)
    with pytest.raises(InputError, match=r"a\[0\] = 100 1/s: the horizon"):
        limits.check_time_scales(c, T * 1.01)
    limits.check_time_scales(c, 1.01 * limits.MIN_TIME_CONSTANTS / 100.0)
    with pytest.raises(InputError, match="at least 1e-06"):
        limits.check_time_scales(c, limits.MIN_TIME_CONSTANTS / 101.0)
    with pytest.raises(InputError, match=r"gains\[2\]"):
        limits.check_time_scales(c, 1.0, gains=(1.0, 1.0, 1.01e6, 1.0))
    # nearly equal alphas: the internal rate chi4/chi3 of (15) is huge
    near = Coefficients((100.0, 50.0), (150.0, 150.0 * (1 + 1e-9)), (1e-8, 1e-8))
    lam = abs(near.chi4 / near.chi3)
    assert lam > 1e9
    with pytest.raises(InputError, match=r"internal rate \|chi4/chi3\|"):
        limits.check_time_scales(near, 1.0)
    limits.check_time_scales(near, 0.99 * limits.MAX_TIME_CONSTANTS / lam)


def test_gap_time_scale_against_the_closed_form():
    # f = f0 / (1 + t/tau0): |f^(k)| / f = k! / (tau0 + t)^k, smallest at t = 0 and k = 5
    T = 5.0
    c5 = math.factorial(5) ** 0.2
    tau0 = c5 * T / limits.MAX_GAP_TIME_SCALES / 0.99
    got = limits.check_gap_rates(TimeFunction.from_text(f"1e-2/(1 + t/{tau0!r})"), duration=T)
    assert got == pytest.approx(tau0 / c5, rel=1e-12)
    tau0 = c5 * T / limits.MAX_GAP_TIME_SCALES / 1.01
    with pytest.raises(InputError, match=r"d\^5f/dt\^5.*exceeds the work limit 1000"):
        limits.check_gap_rates(TimeFunction.from_text(f"1e-2/(1 + t/{tau0!r})"), duration=T)


def test_gap_jump_between_grid_points_refused():
    T = 5.0
    h = T / (limits.GAP_CHECK_POINTS - 1)
    mid = 4000.5 * h  # halfway between two samples: no sample sees the steep part
    f = TimeFunction.from_text(f"1e-2*(2 + atan(1e20*(t - {mid!r})))")
    with pytest.raises(InputError, match="faster than a grid of 20001 samples"):
        limits.check_gap_rates(f, duration=T)


def test_gap_not_finite_on_the_grid_refused():
    with pytest.raises(InputError, match="not finite at t = 1 s"):
        limits.check_gap_rates(TimeFunction.from_text("1e-2 + 1e-9/(t-1)**2"), duration=5.0)


def _parts(**changes):
    s = load_scenario("sim1")
    parts = {"coefficients": s.coefficients, "design": True, "truth": None, "gap": s.gap,
             "reference": s.reference, "controller": s.controller,
             "simulation": s.simulation}
    parts.update(changes)
    return s, parts


def test_position_and_noise_boundaries():
    import dataclasses

    s, parts = _parts()
    L = float(s.gap(0.0))
    V = L * max(s.coefficients.a)
    sim = s.simulation
    ok = dataclasses.replace(sim, x0=(0.999 * limits.POSITION_RANGE * L, 0.0,
                                      0.999 * limits.POSITION_RANGE * V, 0.0),
                             noise_std=(0.999 * L, 0.999 * L, 0.999 * V, 0.999 * V))
    limits.check_magnitudes(parts | {"simulation": ok})
    for i, bad in enumerate((1.001 * limits.POSITION_RANGE * L,
                             -1.001 * limits.POSITION_RANGE * L)):
        x0 = list(ok.x0)
        x0[i] = bad
        with pytest.raises(InputError, match=rf"simulation.x0\[{i}\]"):
            limits.check_magnitudes(parts | {"simulation": dataclasses.replace(ok, x0=x0)})
    noise = list(ok.noise_std)
    noise[3] = 1.001 * V
    with pytest.raises(InputError, match=r"noise_std\[3\].*on velocities"):
        limits.check_magnitudes(parts | {"simulation": dataclasses.replace(ok, noise_std=noise)})


def test_coefficient_groups_boundaries():
    s, parts = _parts(design=False)
    c = s.coefficients
    L, r = float(s.gap(0.0)), max(c.a)
    U = s.controller.u_max
    top = limits.COEFFICIENT_RANGE * r * r * L / U  # alpha_i with the group at the limit
    limits.check_magnitudes(parts | {"coefficients": c.replace(alpha=(0.99 * top, c.alpha[1]))})
    with pytest.raises(InputError, match=r"normalized.alpha\[0\]"):
        limits.check_magnitudes(parts | {"coefficients": c.replace(alpha=(1.01 * top,
                                                                          c.alpha[1]))})
    e_top = limits.COEFFICIENT_RANGE * r * r * L**5
    with pytest.raises(InputError, match=r"normalized.e\[1\]"):
        limits.check_magnitudes(parts | {"coefficients": c.replace(e=(0.0, 1.01 * e_top))})
    with pytest.raises(InputError, match=r"a_min / a_max"):
        limits.check_magnitudes(parts | {"coefficients": c.replace(a=(r, r * 0.99e-12))})


@pytest.mark.parametrize("a, T", [(255.0, 5.0), (255.0, 1e-3), (1e-3, 2.0), (2.0, 1e-7)])
def test_input_reach_against_the_ode(a, T):
    from scipy.integrate import solve_ivp

    alpha, u = 151.0, 0.2
    sol = solve_ivp(lambda t, y: [y[1], -a * y[1] + alpha * u], (0.0, T), [0.0, 0.0],
                    method="Radau", rtol=1e-12, atol=1e-30)
    assert limits.input_reach(alpha=alpha, a=a, duration=T, u=u) == pytest.approx(sol.y[0, -1],
                                                                                  rel=1e-7)


def test_input_reach_boundary():
    s, parts = _parts(design=False)
    c = s.coefficients
    L, T, U = float(s.gap(0.0)), s.simulation.duration, s.controller.u_max
    unit = limits.input_reach(alpha=1.0, a=c.a[1], duration=T, u=U)  # the reach is linear in alpha
    low = L / limits.COEFFICIENT_RANGE / unit
    limits.check_magnitudes(parts | {"coefficients": c.replace(alpha=(c.alpha[0], 1.01 * low))})
    with pytest.raises(InputError, match=r"normalized.alpha\[1\].*moves robot 2 by"):
        limits.check_magnitudes(parts | {"coefficients": c.replace(alpha=(c.alpha[0],
                                                                          0.99 * low))})


def test_observer_std_boundaries():
    sc = limits.Scales(length=1e-2, rate=100.0, input_scale=0.2)
    lo, hi = limits.STD_RANGE
    limits.check_observer_stds({"k": ((lo * 1e-2 * 1.001, hi * 1.0 * 0.999), ("p", "v"))}, sc,
                               alpha_max=150.0)
    with pytest.raises(InputError, match=r"k\[1\] = 1001 m/s"):
        limits.check_observer_stds({"k": ((1e-3, hi * 1.001), ("p", "v"))}, sc, alpha_max=150.0)
    with pytest.raises(InputError, match="k = 1e-200 m/s\\^2: must be > 0 and finite"):
        limits.check_observer_stds({"k": ((1e-200,), ("a",))}, None, alpha_max=150.0)


# ---------------------------------------------------------------------------
# numeric routines: no traceback on out-of-range numbers


def test_det_gamma_closed_form_overflows_to_inf_not_an_exception():
    c = Coefficients((255.3, 174.6), (1e300, 163.0), (3.01e-8, 1.65e-8))
    det = det_gamma_closed_form(c, np.array([[1e-2, 1.1e-2], [0.0, 1e-3]]))
    assert det.shape == (2,) and not np.all(np.isfinite(det))
    # in range, the numpy route equals the formula (13) in Python floats
    c = Coefficients((255.3, 174.6), (151.0, 163.0), (3.01e-8, 1.65e-8))
    c1, c2, c3, c4 = c.chi
    f, fd = 1.1e-2, -2e-4
    want = -4 * c1 / f**10 * (4 * c1 * c3**2 - c2 * c4 * f**5 + 5 * c2 * c3 * fd * f**4)
    assert det_gamma_closed_form(c, np.array([[f], [fd]]))[0] == pytest.approx(want, rel=1e-14)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_triangular_form_non_finite_is_a_computation_error():
    a_jet = np.zeros((7, 3, 4, 4))
    a_jet[0, :, 0, 2] = a_jet[0, :, 1, 3] = 1.0
    a_jet[0, 1, 2, 2] = np.inf
    b_jet = np.zeros((8, 3, 4))
    b_jet[0, :, 2:] = 1.0
    with pytest.raises(ComputationError, match="not finite at sample 1"):
        triangular_form(a_jet, b_jet)


def test_window_boundary(capsys):
    assert limits.check_window(1e-6, duration=1.0) == 1e-6
    with pytest.raises(InputError, match=r"--window = 9.9e-07 s: must be >= 1e-06 x duration"):
        limits.check_window(0.99e-6, duration=1.0)
    assert main(["controllability", "sim1", "--window", "1e-300"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--window = 1e-300 s" in err
