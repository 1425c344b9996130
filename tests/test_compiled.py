"""The kernel's compiled loop (engine.compiled, numba) against the numpy path.

The numpy path is the reference: the compiled loop must give the float
lanes' and the array lanes' numbers bit for bit (the same basic operations
in the same order; no ``pow``, whose vectorised numpy form rounds
differently), for 2 and 3 robots, one plant or one per run,
integral action, saturation, blood velocity, held accelerations and a
contact stop; the plain-Python form of the same function (what numba
compiles, run without numba) must give the compiled numbers; and the
choice of path is the documented one (environment variable, lanes, a
controller that is not the gain schedule, no numba).
"""

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from lti_microbots.base.errors import InputError
from lti_microbots.controllers.schedule import GainScheduleController
from lti_microbots.engine import compiled
from lti_microbots.engine.kernel import run_loop
from lti_microbots.engine.simulation import loop_controller, prepare_loop
from lti_microbots.model.held import plant_arrays
from lti_microbots.model.stepping import ETDStepper
from lti_microbots.scenario.load import load_scenario

numba = pytest.importorskip("numba")  # the compiled path needs it; the rest of the suite not

SUBSTEPS = 4
ROW3 = Path(__file__).resolve().parents[1] / "analysis" / "scenarios" / "row3.toml"
FIELDS = ("x", "x_hat", "u_cmd", "u")


def short(name, duration, **sim):
    return load_scenario(name).with_simulation(duration=duration,
                                               stats_window=(0.0, duration), **sim)


def loop(plan, params, x0, noise, lanes, **kw):
    stepper = ETDStepper(params, plan.sample_time / SUBSTEPS)
    return run_loop(plan.t, stepper, loop_controller(plan), x0, noise, u_max=plan.u_max,
                    substeps=SUBSTEPS, lanes=lanes, **kw)


def assert_same_stops(a, b):
    assert list(a.status) == list(b.status)
    assert_array_equal(a.alive_until, b.alive_until)
    assert_allclose(a.contact_time, b.contact_time, rtol=0, atol=1e-12)
    assert_array_equal(a.saturated, b.saturated)


@pytest.fixture(scope="module", params=[("sim1", "backstepping"), ("sim2", "backstepping"),
                                        ("sim1", "tvlqr+integral"), ("row3", "tvlqr")],
                ids=lambda p: "-".join(p))
def case(request):
    """A short scenario and a plan: two robots (both simulations, both gain kinds) and three."""
    name, kind = request.param
    if name == "row3":
        s = load_scenario(ROW3)
        s = s.with_simulation(duration=0.3, stats_window=(0.0, 0.3))
    else:
        s = short(name, 0.15)
        if kind != "backstepping":
            s = s.with_controller(kind="tvlqr", integral=True)
    return s, prepare_loop(s)


def test_compiled_equals_float_lanes_bit_for_bit(case):
    s, plan = case
    rng = np.random.default_rng(3)
    n2 = len(s.simulation.x0)
    noise = rng.standard_normal((1, plan.t.size, n2)) * np.asarray(s.simulation.noise_std)
    x0 = plan.x_ref[:1] + 1e-4  # near the reference: every kind tracks it
    c = s.plant_coefficients
    fl = loop(plan, c, x0, noise, "float", contact_distance=1e-4)
    co = loop(plan, c, x0, noise, "compiled", contact_distance=1e-4)
    assert co.completed[0], co.status
    assert_same_stops(co, fl)
    for name in FIELDS:  # the same operations in the same order: equal to the last bit
        assert_array_equal(getattr(co, name), getattr(fl, name), err_msg=name)


def test_compiled_batch_equals_array_lanes_with_every_input(case):
    """One plant per run, vf per run, held accelerations, saturation, and one run that touches."""
    s, plan = case
    rng = np.random.default_rng(7)
    x0 = plan.x_ref[0] + 1e-4
    n2, N, T, R = x0.size, x0.size // 2, plan.t.size, 4
    X0 = np.repeat(x0[None], R, 0)
    X0[1, :N] += 2e-4 * rng.standard_normal(N)
    X0[3, 0] = X0[3, 1] + 0.9e-3  # the first gap starts just above contact: it closes
    noise = rng.standard_normal((R, T, n2)) * np.asarray(s.simulation.noise_std)
    accel = rng.standard_normal((R, T, N)) * 1e-3
    a, alpha, e = plant_arrays(s.plant_coefficients)  # one plant per run, each its own
    params = {"a": a * (1 + 0.02 * rng.standard_normal((R, N))),
              "alpha": alpha * (1 + 0.02 * rng.standard_normal((R, N))),
              "e_matrix": np.repeat(e, R, 0)}
    vf = np.array([0.0, 1e-3, -2e-3, 0.0])
    kw = dict(contact_distance=0.8e-3, accel=accel, vf=vf)
    ar = loop(plan, params, X0, noise, "array", **kw)
    co = loop(plan, params, X0, noise, "compiled", **kw)
    assert ar.status[3].startswith("contact at t = "), ar.status
    assert "completed" in ar.status[:3], ar.status
    assert_same_stops(co, ar)
    for name in FIELDS:  # basic operations only (no pow): equal to the last bit
        assert_array_equal(getattr(co, name), getattr(ar, name), err_msg=name)
    # the runs really differ (not one run repeated)
    assert np.nanmax(np.abs(co.x[1, -1] - co.x[0, -1])) > 1e-7


def test_plain_python_form_equals_compiled(monkeypatch):
    """What numba compiles, run as Python (no numba): the compiled numbers, bit for bit."""
    s = short("sim1", 0.01)
    plan = prepare_loop(s.with_controller(kind="tvlqr", integral=True))
    x0 = np.asarray(s.simulation.x0, float)[None]
    noise = np.random.default_rng(1).standard_normal((1, plan.t.size, 4)) * 1e-4
    co = loop(plan, s.coefficients, x0, noise, "compiled")
    st = ETDStepper(s.coefficients, plan.sample_time / SUBSTEPS)
    arr = loop_controller(plan).schedule_arrays()
    T = plan.t.size
    out = [np.empty((1, T, 4)), np.empty((1, T, 4)), np.empty((1, T)), np.empty((1, T)),
           np.zeros((1, T), bool), np.empty(1, np.int64)]
    mats = st.scheme_entries()
    for name, helper in compiled._HELPERS.items():  # the Python helpers, not numba's
        monkeypatch.setattr(compiled, name, helper)
    compiled.gain_schedule_loop(
        x0, noise, arr.u_ref, arr.x_ref, arr.K, arr.K_int, arr.int_row, arr.integral,
        arr.sample_time, plan.u_max, np.zeros(1), np.zeros((0, 0, 0)), mats, st.a, st.alpha,
        st.e, np.array(st.pairs).reshape(-1, 2), SUBSTEPS, np.zeros((1, 1)), *out)
    assert out[5][0] == -1
    for got, name in zip(out[:4], FIELDS, strict=True):
        assert_array_equal(got, getattr(co, name))
    assert_array_equal(out[4], co.saturated)


class _Shifted(GainScheduleController):
    """A subclass whose law is not the schedule's: the compiled loop must not run it."""

    def command(self, k, x):
        return super().command(k, x) + 1e-3


def test_the_path_is_the_documented_one(monkeypatch):
    s = short("sim1", 0.01)
    plan = prepare_loop(s)
    x0 = np.asarray(s.simulation.x0, float)[None]
    noise = np.zeros((1, plan.t.size, 4))
    calls = []
    real = compiled.compiled_loop

    def spy():
        calls.append(1)
        return real()

    monkeypatch.setattr(compiled, "compiled_loop", spy)
    monkeypatch.setenv("LTI_MICROBOTS_COMPILED", "1")
    loop(plan, s.coefficients, x0, noise, "auto")
    assert calls == [1]
    monkeypatch.setenv("LTI_MICROBOTS_COMPILED", "0")
    loop(plan, s.coefficients, x0, noise, "auto")
    assert calls == [1]
    monkeypatch.setenv("LTI_MICROBOTS_COMPILED", "maybe")
    with pytest.raises(InputError, match="LTI_MICROBOTS_COMPILED = 'maybe'"):
        loop(plan, s.coefficients, x0, noise, "auto")
    monkeypatch.delenv("LTI_MICROBOTS_COMPILED")
    # a subclass that changes the law: the numpy path, and "compiled" refused
    shifted = _Shifted(plan.feedforward, plan.x_ref, plan.K)
    assert shifted.schedule_arrays() is None
    stepper = ETDStepper(s.coefficients, plan.sample_time / SUBSTEPS)
    with pytest.raises(InputError, match="gain-schedule controller"):
        run_loop(plan.t, stepper, shifted, x0, noise, substeps=SUBSTEPS, lanes="compiled")
    out = run_loop(plan.t, stepper, shifted, x0, noise, substeps=SUBSTEPS, lanes="auto")
    assert calls == [1] and out.status[0] == "completed"
    # without numba: "auto" runs numpy, "compiled" says what is missing
    monkeypatch.setattr(compiled, "available", lambda: False)
    loop(plan, s.coefficients, x0, noise, "auto")
    assert calls == [1]
    with pytest.raises(InputError, match="needs numba"):
        loop(plan, s.coefficients, x0, noise, "compiled")


def test_auto_goes_compiled_only_where_it_pays(monkeypatch):
    monkeypatch.delenv("LTI_MICROBOTS_COMPILED", raising=False)
    monkeypatch.delitem(__import__("sys").modules, "numba")  # as in a fresh process
    assert compiled.numpy_seconds(1, 25_000) < compiled.AUTO_SECONDS  # one sim1 run
    for _ in range(10):  # what ran before does not count: a call pays for itself or not
        assert not compiled.choose(1, 25_000)
    assert not compiled.choose(2, 5_000)  # compare's noisy and noise-free pair
    assert compiled.choose(7, 25_000)  # reproduce's runs of one plan, asked together
    assert compiled.choose(1000, 5_000)  # a Monte Carlo batch
    monkeypatch.setitem(__import__("sys").modules, "numba", numba)
    assert compiled.choose(1, 100)  # numba already loaded: no start to repay


def test_simulate_runs_asks_once_for_all_its_runs(monkeypatch):
    """Few full-state runs that together repay numba's start go as one compiled batch, each
    equal to its own simulate() to the last bit."""
    from lti_microbots.engine import runs as runs_module
    from lti_microbots.engine.simulation import simulate

    s = short("sim1", 0.2)
    plan = prepare_loop(s)
    asked = []
    monkeypatch.setattr(compiled, "choose", lambda R, T, requested=False: asked.append(
        (R, T)) or requested or R > 1)
    seen = []
    real = runs_module.simulate_batch
    monkeypatch.setattr(runs_module, "simulate_batch",
                        lambda *a, **k: seen.append(len(a[2])) or real(*a, **k))
    got = runs_module.simulate_runs(s, plan, [{}, {"seed": 3}, {"noise_std": 0.0}])
    assert asked[0] == (3, plan.t.size) and seen == [3]
    for r, res in zip([{}, {"seed": 3}, {"noise_std": 0.0}], got, strict=True):
        one = simulate(s, plan=plan, noise_std=r.get("noise_std"), seed=r.get("seed"))
        assert_array_equal(res.x, one.x)


def test_a_bad_setting_exits_2_before_any_computation(monkeypatch, capsys):
    from lti_microbots.cli.entry import main

    monkeypatch.setenv("LTI_MICROBOTS_COMPILED", "sometimes")
    assert main(["params", "sim1"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == ("lti-microbots: error: LTI_MICROBOTS_COMPILED = 'sometimes': must be "
                           "0/off, 1/on or auto (environment variable)")
    monkeypatch.setenv("LTI_MICROBOTS_COMPILED", "off")
    assert main(["params", "sim1"]) == 0
