"""The closed-loop kernel (kernel.run_loop, ETDStepper) against independent routes.

Float lanes against array lanes (alone and inside a batch of other plants),
the ETD split against plant.dynamics, contact location against solve_ivp
events, the held extra acceleration against a per-period solve_ivp, the
estimator path against full-state feedback, and the whole sampled loop
against python-control's ``input_output_response`` period by period.
"""

import json
from pathlib import Path

import control
import numpy as np
import pytest
import scipy.linalg
from numpy.testing import assert_allclose, assert_array_equal
from scipy.integrate import solve_ivp

from lti_microbots.base.errors import InputError
from lti_microbots.engine.kernel import run_loop
from lti_microbots.engine.simulation import loop_controller, prepare_loop, simulate, simulate_batch
from lti_microbots.model.plant import dynamics, plant_system
from lti_microbots.model.stepping import ETDStepper, saturate
from lti_microbots.scenario.load import load_scenario

SUBSTEPS = 4


def feedforward(plan):
    """The held feedforward of the plan's law u_k = u_ff,k + K_k (x_k - x_r,k) (u_r without one)."""
    return getattr(plan, "feedforward", plan.u_ref)


def short(name, duration=0.2, **sim):
    return load_scenario(name).with_simulation(duration=duration,
                                               stats_window=(0.0, duration), **sim)


@pytest.fixture(scope="module", params=["sim1", "sim2"])
def plans(request):
    """A 0.1 s scenario with a backstepping plan and a tvlqr + integral plan on one reference."""
    s = short(request.param, 0.1)
    bs = prepare_loop(s)
    lq = prepare_loop(s.with_controller(kind="tvlqr", integral=True), reference=bs.reference)
    return s, {"backstepping": bs, "tvlqr": lq}


def perturbed(c, rng, R, spread=0.05):
    """R plants around ``c``; plant 0 is ``c`` itself."""
    out = {}
    for key in ("a", "alpha", "e"):
        v = np.array(getattr(c, key)) * (1 + spread * rng.standard_normal((R, 2)))
        v[0] = getattr(c, key)
        out[key] = v
    return out


def loop(plan, params, x0, noise, **kw):
    stepper = ETDStepper(params, plan.sample_time / SUBSTEPS)
    return run_loop(plan.t, stepper, loop_controller(plan), x0, noise, u_max=plan.u_max,
                    substeps=SUBSTEPS, **kw)


# ---------------------------------------------------------------------------
# float lanes = array lanes


@pytest.mark.parametrize("kind", ["backstepping", "tvlqr"])
def test_float_lanes_equal_array_lanes_alone_and_in_a_batch(plans, kind):
    s, by_kind = plans
    plan = by_kind[kind]
    c = s.coefficients
    rng = np.random.default_rng(11)
    n, R = plan.t.size, 5
    noise = rng.standard_normal((R, n, 4)) * np.asarray(s.simulation.noise_std)
    x0 = np.asarray(s.simulation.x0) + np.r_[np.zeros((1, 4)),
                                             1e-4 * rng.standard_normal((R - 1, 4))]
    params = perturbed(c, rng, R)
    one = {k: v[:1] for k, v in params.items()}
    fl = loop(plan, one, x0[:1], noise[:1], lanes="float")
    ar = loop(plan, one, x0[:1], noise[:1], lanes="array")
    batch = loop(plan, params, x0, noise, lanes="array")
    few = loop(plan, params, x0, noise)  # auto: R <= FEW_RUNS, each run on float lanes
    for name in ("x", "x_hat", "u_cmd", "u"):
        assert_array_equal(getattr(few, name), getattr(batch, name))
    assert list(fl.status) == list(ar.status) == ["completed"]
    assert batch.status[0] == "completed"
    for other in (ar, batch):
        for name in ("x", "x_hat", "u_cmd", "u"):
            # + - * / only (the step writes (p_i - p_j)^-4 without pow): bit for bit
            assert_array_equal(getattr(other, name)[0], getattr(fl, name)[0])
        assert np.array_equal(other.saturated[0], fl.saturated[0])
    # the other plants really are other runs (the batch is not one run repeated) ...
    assert np.max(np.abs(batch.x[1:, 1] - batch.x[0, 1])) > 1e-6
    # ... and each one equals its own single float-lane run
    for r in range(1, R):
        single = loop(plan, {k: v[r:r + 1] for k, v in params.items()}, x0[r:r + 1],
                      noise[r:r + 1], lanes="float")
        assert batch.status[r] == single.status[0]
        assert_array_equal(batch.x[r], single.x[0])
        assert_array_equal(batch.u[r], single.u[0])


@pytest.mark.parametrize("name", ["sim1", "sim2"])
@pytest.mark.parametrize("plants", [1, 3])
def test_advance_runs_equals_array_lanes_bit_for_bit(name, plants):
    """ETDStepper.advance_runs (each run on float lanes) against the array lanes, for one
    plant shared by the runs and one plant per run; a run with the robots on top of each
    other gets nan lanes (arrays give a non-finite state there)."""
    c = load_scenario(name).coefficients
    rng = np.random.default_rng(plants)
    R = 3
    params = perturbed(c, rng, R) if plants == R else c
    st = ETDStepper(params, 2.5e-4)
    x = np.asarray(load_scenario(name).simulation.x0) + 1e-4 * rng.standard_normal((R, 4))
    x[2, 1] = x[2, 0]  # run 2: p1 = p2
    lanes = tuple(np.ascontiguousarray(x[:, i]) for i in range(4))
    for u in (np.array([0.05, -0.1, 0.2]), 0.07):
        c_lanes = st.forcing(u, np.array([0.0, 1e-3, 0.0]))
        with np.errstate(all="ignore"):  # run 2 divides by zero on arrays
            arr = st.advance_function(SUBSTEPS)(lanes, c_lanes)
        runs = st.advance_runs(SUBSTEPS, R)(lanes, c_lanes)
        for a, b in zip(arr, runs, strict=True):
            assert_array_equal(a[:2], b[:2])
            assert not np.isfinite(a[2]) and np.isnan(b[2])
    with pytest.raises(InputError, match="number of plants"):
        ETDStepper(perturbed(c, rng, 3), 1e-4).advance_runs(SUBSTEPS, 2)


def test_float_lanes_refuse_a_batch_or_an_estimator():
    s = short("sim1", 0.01)
    plan = prepare_loop(s)
    n = plan.t.size
    x0 = np.repeat(np.asarray(s.simulation.x0)[None], 2, 0)
    with pytest.raises(InputError, match="one run"):
        loop(plan, s.coefficients, x0, np.zeros((2, n, 4)), lanes="float")
    with pytest.raises(InputError, match="one run without an estimator"):
        loop(plan, s.coefficients, x0[:1], np.zeros((1, n, 4)), lanes="float",
             estimator=IdentityEstimator())
    with pytest.raises(InputError, match="lanes"):
        loop(plan, s.coefficients, x0[:1], np.zeros((1, n, 4)), lanes="vector")


def test_saturate_on_floats_and_arrays():
    assert saturate(0.3, 0.2) == (pytest.approx(0.2), True)
    assert saturate(-0.1, 0.2) == (-0.1, False)
    u, s = saturate(np.array([0.3, -0.5, 0.1]), 0.2)
    assert_allclose(u, [0.2, -0.2, 0.1], rtol=1e-15)
    assert s.tolist() == [True, True, False]
    u, s = saturate(np.array([3.0]), None)
    assert u.tolist() == [3.0] and s.tolist() == [False]


# ---------------------------------------------------------------------------
# the ETD split of (6) and one step


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_etd_split_equals_dynamics(name):
    """L x + N(x, u, vf) of the stepper (drag part + held part) is plant.dynamics (6)."""
    c = load_scenario(name).coefficients
    rng = np.random.default_rng(5)
    R = 20
    params = perturbed(c, rng, R, 0.1)
    st = ETDStepper(params, 2.5e-4)
    x = np.column_stack([rng.uniform(4e-3, 10e-3, R), rng.uniform(-8e-3, 1e-3, R),
                         rng.uniform(-0.3, 0.3, R), rng.uniform(-0.3, 0.3, R)])
    u, vf = rng.uniform(-0.2, 0.2, R), rng.uniform(-0.01, 0.01, R)
    L = np.zeros((R, 4, 4))  # the drag part, written from (6) by hand
    L[:, 0, 2] = L[:, 1, 3] = 1.0
    L[:, 2, 2], L[:, 3, 3] = -params["a"][:, 0], -params["a"][:, 1]
    blocks = np.zeros((R, 2, 2, 2))  # the scheme's: one [[0, 1], [0, -a_i]] per robot
    blocks[:, :, 0, 1] = 1.0
    blocks[:, :, 1, 1] = -params["a"]
    N = np.zeros((R, 4))
    N[:, 2:] = st.nonlinear(x[:, :2], u, vf)
    want = dynamics(0.0, x, u, params, vf=vf)
    assert_allclose(np.einsum("rij,rj->ri", L, x) + N, want, rtol=1e-13,
                    atol=1e-13 * np.abs(want).max())
    # the held part the loop uses (forcing) with the dipole term of the scheme
    w = rng.standard_normal((R, 2))
    c1, c2 = st.forcing(u, vf, w.T)
    g = (x[:, 0] - x[:, 1]) ** -4
    held = np.column_stack([-params["e"][:, 0] * g + c1, params["e"][:, 1] * g + c2])
    assert_allclose(held, want[:, 2:] - np.einsum("rij,rj->ri", L, x)[:, 2:] + w,
                    rtol=1e-12, atol=1e-12 * np.abs(want).max())
    # e^{hL} of the scheme (per robot) is the matrix exponential of that L
    E = np.stack([scipy.linalg.expm(st.h * m) for m in L])
    assert_allclose(st.matrices["E"][:, 0], E[:, ::2, ::2], rtol=1e-13, atol=1e-15)
    assert_allclose(st.matrices["E"][:, 1], E[:, 1::2, 1::2], rtol=1e-13, atol=1e-15)
    assert_allclose(st.matrices["E"], np.stack([[scipy.linalg.expm(st.h * b) for b in bl]
                                                 for bl in blocks]), rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_advance_function_with_held_acceleration_matches_solve_ivp(name):
    """The function the loop calls (array lanes), with w in the held part, over one period."""
    c = load_scenario(name).coefficients
    rng = np.random.default_rng(8)
    R, h = 6, 1e-3
    params = perturbed(c, rng, R)
    st = ETDStepper(params, h / SUBSTEPS)
    adv = st.advance_function(SUBSTEPS)
    x = np.column_stack([rng.uniform(5e-3, 9e-3, R), rng.uniform(-7e-3, -3e-3, R),
                         rng.uniform(-0.2, 0.2, R), rng.uniform(-0.2, 0.2, R)])
    u, vf, w = rng.uniform(-0.2, 0.2, R), 3e-3, rng.standard_normal((R, 2))
    got = np.column_stack(adv(tuple(x.T), st.forcing(u, vf, w.T)))
    for r in range(R):
        pr = {k: v[r] for k, v in params.items()}
        extra = np.r_[0.0, 0.0, w[r]]
        ref = solve_ivp(lambda t, y, r=r, pr=pr, extra=extra: dynamics(t, y, u[r], pr, vf=vf)
                        + extra, (0.0, h), x[r], method="DOP853", rtol=1e-13,
                        atol=1e-18).y[:, -1]
        assert_allclose(got[r, :2], ref[:2], rtol=0, atol=1e-12)
        assert_allclose(got[r, 2:], ref[2:], rtol=0, atol=1e-10)


# ---------------------------------------------------------------------------
# contact


def event_time(c, x, u, t0, h, contact):
    """Independent contact time: a Radau integration of the held period with a terminal event."""

    def gap(t, y):
        return y[0] - y[1] - contact

    gap.terminal = True
    sol = solve_ivp(lambda t, y: dynamics(t, y, u, c), (t0, t0 + h), x, method="Radau",
                    rtol=1e-12, atol=1e-16, events=gap)
    assert sol.t_events[0].size == 1
    return float(sol.t_events[0][0])


@pytest.mark.parametrize("lanes", ["float", "array"])
def test_contact_located_and_samples_kept(lanes):
    s = short("sim1", 0.05, x0=(5e-3, 0.0, 0.0, 0.0))
    plan = prepare_loop(s)
    c = s.coefficients
    n = plan.t.size
    out = loop(plan, c, np.asarray(s.simulation.x0)[None], np.zeros((1, n, 4)),
               contact_distance=c.contact_distance, lanes=lanes)
    m = int(out.alive_until[0])
    assert 2 < m < n and not out.completed[0]
    k = m - 1  # the last sample kept; the robots touch during period k
    tc = float(out.contact_time[0])
    assert plan.t[k] < tc <= plan.t[k] + plan.sample_time
    want = event_time(c, out.x[0, k], float(out.u[0, k]), plan.t[k], plan.sample_time,
                      c.contact_distance)
    assert abs(tc - want) < 1e-9
    assert out.contact_gap[0] == c.contact_distance
    assert list(out.status) == [f"contact at t = {tc:.6g} s"]
    assert np.all(np.isfinite(out.x[0, :m])) and np.all(np.isnan(out.x[0, m:]))
    assert np.all(np.isfinite(out.u[0, :m])) and np.all(np.isnan(out.u[0, m:]))
    assert np.all(out.x[0, :m, 0] - out.x[0, :m, 1] > c.contact_distance)
    assert not out.saturated[0, m:].any()
    # the samples up to the contact are those of the same loop without a contact check
    free = loop(plan, c, np.asarray(s.simulation.x0)[None], np.zeros((1, n, 4)),
                contact_distance=0.0, lanes=lanes)
    assert_allclose(out.x[0, :m], free.x[0, :m], rtol=0, atol=0)


def test_contact_in_a_batch_stops_only_that_run():
    s = short("sim1", 0.05)
    plan = prepare_loop(s)
    c = s.coefficients
    n = plan.t.size
    x0 = np.array([s.simulation.x0, (5e-3, 0.0, 0.0, 0.0), s.simulation.x0])
    x0[2, 0] += 1e-4
    noise = np.zeros((3, n, 4))
    batch = loop(plan, c, x0, noise, contact_distance=c.contact_distance, lanes="array")
    assert batch.status[0] == batch.status[2] == "completed"
    assert batch.status[1].startswith("contact at t = ")
    alone = loop(plan, c, x0[1:2], noise[1:2], contact_distance=c.contact_distance,
                 lanes="float")
    assert batch.alive_until[1] == alone.alive_until[0]
    assert batch.contact_time[1] == alone.contact_time[0]  # one batched locator: bit for bit
    for r in (0, 2):
        single = loop(plan, c, x0[r:r + 1], noise[r:r + 1], lanes="float")
        assert_allclose(batch.x[r], single.x[0], rtol=1e-13, atol=1e-18)


# ---------------------------------------------------------------------------
# accel: a held extra acceleration on the true plants


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_accel_equals_per_period_integration(name):
    s = short(name, 0.03)
    plan = prepare_loop(s)
    c = s.coefficients
    n, R = plan.t.size, 2
    rng = np.random.default_rng(21)
    accel = rng.standard_normal((R, n, 2)) * 0.5
    x0 = np.asarray(s.simulation.x0) + np.r_[np.zeros((1, 4)), 1e-4 * rng.standard_normal((1, 4))]
    out = loop(plan, c, x0, np.zeros((R, n, 4)), accel=accel)
    assert list(out.status) == ["completed"] * R
    for r in range(R):
        x = x0[r].copy()
        xs = [x]
        for k in range(n - 1):
            u = feedforward(plan)[k] + (x - plan.x_ref[k]) @ plan.K[k]
            u = u / max(1.0, abs(u) / plan.u_max)
            extra = np.r_[0.0, 0.0, accel[r, k]]
            x = solve_ivp(lambda t, y, u=u, extra=extra: dynamics(t, y, u, c) + extra,
                          (plan.t[k], plan.t[k + 1]), x, method="DOP853", rtol=1e-13,
                          atol=1e-16).y[:, -1]
            xs.append(x)
        xs = np.array(xs)
        assert_allclose(out.x[r, :, :2], xs[:, :2], rtol=0, atol=1e-9)
        assert_allclose(out.x[r, :, 2:], xs[:, 2:], rtol=0, atol=1e-7)
    # and the acceleration mattered
    plain = loop(plan, c, x0, np.zeros((R, n, 4)))
    assert np.max(np.abs(plain.x[:, -1, :2] - out.x[:, -1, :2])) > 1e-7


# ---------------------------------------------------------------------------
# estimator path


class IdentityEstimator:
    """The kernel's estimator protocol with ``update`` returning the measurement itself."""

    def __init__(self):
        self.predicted = []

    def start(self, runs):
        self.runs = runs

    def update(self, k, y):
        return np.array(y, float)

    def predict(self, k, u):
        self.predicted.append(np.array(u, float))


@pytest.mark.parametrize("kind", ["backstepping", "tvlqr"])
def test_identity_estimator_reproduces_full_state_feedback(plans, kind):
    s, by_kind = plans
    plan = by_kind[kind]
    c = s.coefficients
    n, R = plan.t.size, 3
    rng = np.random.default_rng(4)
    noise = rng.standard_normal((R, n, 4)) * np.asarray(s.simulation.noise_std)
    x0 = np.asarray(s.simulation.x0) + 1e-4 * rng.standard_normal((R, 4))
    params = perturbed(c, rng, R)
    est = IdentityEstimator()
    seen = []
    with_est = loop(plan, params, x0, noise, estimator=est, measurement=np.eye(4),
                    on_update=lambda k, x, xh: seen.append(k))
    full = loop(plan, params, x0, noise, lanes="array")
    assert with_est.status == full.status
    for name in ("x", "x_hat", "u_cmd", "u"):
        assert np.array_equal(getattr(with_est, name), getattr(full, name), equal_nan=True)
    assert_allclose(with_est.y, full.x + noise, rtol=0, atol=0)
    assert seen == list(range(n))
    assert len(est.predicted) == n - 1  # no prediction after the last sample
    assert_allclose(np.array(est.predicted), full.u[:, :-1].T, rtol=0, atol=0)


def test_measurement_without_estimator_must_be_the_state():
    s = short("sim1", 0.01)
    plan = prepare_loop(s)
    n = plan.t.size
    x0 = np.asarray(s.simulation.x0)[None]
    H = np.eye(4)[:2]
    with pytest.raises(InputError, match="full state"):
        loop(plan, s.coefficients, x0, np.zeros((1, n, 2)), measurement=H)
    with pytest.raises(InputError, match="full state"):
        loop(plan, s.coefficients, x0, np.zeros((1, n, 4)), measurement=2 * np.eye(4))
    # with an estimator the same H is fine
    out = loop(plan, s.coefficients, x0, np.zeros((1, n, 2)), measurement=H,
               estimator=_PadEstimator(plan))
    assert out.y.shape == (1, n, 2) and list(out.status) == ["completed"]


def test_run_loop_refuses_a_stepper_of_another_period():
    s = short("sim1", 0.01)
    plan = prepare_loop(s)
    n = plan.t.size
    wrong = ETDStepper(s.coefficients, plan.sample_time / 2)
    try:
        run_loop(plan.t, wrong, loop_controller(plan), np.asarray(s.simulation.x0)[None],
                 np.zeros((1, n, 4)), substeps=SUBSTEPS, u_max=plan.u_max)
    except ValueError:
        return
    raise AssertionError("run_loop accepted h * substeps = 2 Ts")


class _PadEstimator:
    """Positions measured, velocities taken from the reference (a crude estimator)."""

    def __init__(self, plan):
        self.plan = plan

    def start(self, runs):
        pass

    def update(self, k, y):
        return np.column_stack([y, np.broadcast_to(self.plan.x_ref[k, 2:], (y.shape[0], 2))])

    def predict(self, k, u):
        pass


# ---------------------------------------------------------------------------
# the whole loop against python-control


def test_tvlqr_loop_matches_python_control_period_by_period():
    """tvlqr on sim1 (0.2 s), true plant off the model: each held period integrated by
    control.input_output_response of plant_system with the true params."""
    s = short("sim1", 0.2).with_controller(kind="tvlqr")
    plan = prepare_loop(s)
    c = s.coefficients
    rng = np.random.default_rng(2)
    true = c.replace(**{k: tuple(np.array(getattr(c, k)) * (1 + 0.02 * rng.standard_normal(2)))
                        for k in ("a", "alpha", "e")})
    n = plan.t.size
    x0 = np.asarray(s.simulation.x0)
    ours = simulate_batch(plan, true, x0[None], np.zeros((1, n, 4)),
                          contact_distance=c.contact_distance)
    assert ours["status"] == ["completed"]
    plant = plant_system(c)  # the nominal block; the true plant comes in by params
    params = true.as_params()
    x, xs, us = x0.copy(), [x0], []
    for k in range(n - 1):
        u = feedforward(plan)[k] + plan.K[k] @ (x - plan.x_ref[k])
        u = u / max(1.0, abs(u) / plan.u_max)
        us.append(u)
        resp = control.input_output_response(
            plant, [plan.t[k], plan.t[k + 1]], U=np.array([[u, u], [0.0, 0.0]]), X0=x,
            params=params, solve_ivp_method="DOP853",
            solve_ivp_kwargs={"rtol": 1e-12, "atol": 1e-15})
        x = np.asarray(resp.states)[:, -1]
        xs.append(x)
    xs = np.array(xs)
    assert_allclose(ours["x"][0, :, :2], xs[:, :2], rtol=0, atol=1e-9)
    assert_allclose(ours["x"][0, :, 2:], xs[:, 2:], rtol=0, atol=1e-7)
    assert_allclose(ours["u"][0, :-1], us, rtol=0, atol=1e-6)
    assert np.mean(ours["saturated"][0]) > 0.05  # the clip was exercised


# ---------------------------------------------------------------------------
# the committed backstepping numbers do not move


REPRODUCTION = Path(__file__).resolve().parents[1] / "reports" / "reproduction.json"


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_committed_backstepping_numbers_are_reproduced(name):
    """reports/reproduction.json (cases.<name>): simulate(load_scenario(name)) with the
    scenario's defaults (backstepping, its Ts, noise, seed 0) to 1e-9 relative."""
    want = json.loads(REPRODUCTION.read_text())["cases"][name]
    s = load_scenario(name)
    assert s.controller.kind == "backstepping" and s.simulation.seed == 0
    got = simulate(s).summary()
    assert got["samples"] == want["samples"] and got["completed"] is want["completed"]
    for key in ("tracking_std", "final_error"):
        assert_allclose(got[key], want[key], rtol=1e-9, atol=0, err_msg=key)
    for key in ("saturation_fraction", "max_abs_u"):
        assert got[key] == pytest.approx(want[key], rel=1e-9, abs=0), key
