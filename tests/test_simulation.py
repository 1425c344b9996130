"""The sampled-data engine against independent integrations and python-control."""

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from lti_microbots.base.errors import ContactError, InputError
from lti_microbots.engine.simulation import (
    ETDStepper,
    closed_loop_system,
    measurement_noise,
    prepare_loop,
    sample_grid,
    simulate,
    simulate_batch,
    tracking_statistics,
)
from lti_microbots.model.plant import dynamics
from lti_microbots.planning.trajectory import plan_reference
from lti_microbots.scenario.load import load_scenario


@pytest.fixture(scope="module", params=["sim1", "sim2"])
def short(request):
    """A 0.2 s version of a paper scenario and its loop plan at Ts = 1 ms."""
    s = load_scenario(request.param).with_simulation(duration=0.2, stats_window=(0.0, 0.2))
    return s, prepare_loop(s)


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_etd_step_local_error(name):
    c = load_scenario(name).coefficients
    rng = np.random.default_rng(3)
    h = 1e-3
    stepper = ETDStepper(c, h / 4)  # the default: 4 substeps per 1 ms period
    for _ in range(20):
        x = np.array([rng.uniform(5e-3, 10e-3), rng.uniform(-8e-3, -4e-3),
                      rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)])
        u = rng.uniform(-0.2, 0.2)
        got = x[None]
        for _ in range(4):
            got = stepper.step(got, np.array([u]))
        got = got[0]
        ref = solve_ivp(lambda t, y, u=u: dynamics(t, y, u, c), (0, h), x, method="DOP853",
                        rtol=1e-13, atol=1e-18).y[:, -1]
        scale = np.abs(ref) + np.array([1e-3, 1e-3, 1e-2, 1e-2])
        assert np.max(np.abs(got - ref) / scale) < 1e-9


def test_engine_matches_interval_by_interval_integration(short):
    """Same sampled loop, each hold interval integrated by solve_ivp at rtol 1e-13."""
    s, plan = short
    r = simulate(s, plan=plan, noise_std=0.0)
    x = np.array(s.simulation.x0)
    c = s.coefficients
    xs = [x]
    for k in range(plan.t.size - 1):
        u = plan.u_ref[k] + (x - plan.x_ref[k]) @ plan.K[k]
        u = u / max(1.0, abs(u) / s.controller.u_max)
        x = solve_ivp(lambda t, y, u=u: dynamics(t, y, u, c), (plan.t[k], plan.t[k + 1]), x,
                      method="DOP853", rtol=1e-13, atol=1e-16).y[:, -1]
        xs.append(x)
    xs = np.array(xs)
    assert r.completed
    assert np.max(np.abs(r.x[:, :2] - xs[:, :2])) < 1e-9  # metres
    assert np.max(np.abs(r.x[:, 2:] - xs[:, 2:])) < 1e-7  # m/s


@pytest.mark.slow
def test_converges_to_continuous_loop():
    """As Ts -> 0 the sampled loop converges (first order) to python-control's continuous one.

    The paper's gains make A + B K(t) strongly non-normal (entries of 10^3 1/s),
    so plain ZOH needs Ts ~ 1e-6 s for 1 um; we check the first-order rate and
    that the Richardson extrapolation 2 x(Ts/2) - x(Ts) agrees to 1 um.
    """
    s = load_scenario("sim1")
    T = 0.1  # the offset's transient is inside it (coarse error 34 um): 0.2 s showed no more
    ref = plan_reference(s.coefficients, s.gap, x1_0=s.reference.x1, v1_0=s.reference.v1,
                         duration=T)
    x0 = ref.state(np.array([0.0]))[0] + np.array([0.3e-3, -0.2e-3, 10e-3, -10e-3])
    s = s.with_simulation(duration=T, stats_window=(0.0, T), x0=tuple(x0))
    t = np.linspace(0.0, T, 21)
    loop = closed_loop_system(s, ref)
    resp = control.input_output_response(
        loop, t, 0.0, X0=list(x0), solve_ivp_method="LSODA",
        solve_ivp_kwargs={"rtol": 1e-10, "atol": 1e-13})
    cont = resp.outputs[:2].T
    runs = {}
    for ts in (4e-5, 2e-5):
        r = simulate(s, plan=prepare_loop(s, sample_time=ts, reference=ref), noise_std=0.0)
        runs[ts] = r.x[np.round(t / ts).astype(int), :2]
    e_coarse = np.max(np.abs(runs[4e-5] - cont))
    e_fine = np.max(np.abs(runs[2e-5] - cont))
    assert 0.4 < e_fine / e_coarse < 0.6  # first order in Ts
    extrapolated = 2 * runs[2e-5] - runs[4e-5]
    assert np.max(np.abs(extrapolated - cont)) < 1e-6


def test_contact_stops_cleanly():
    s = load_scenario("sim1").with_simulation(x0=(2.0e-3, 1.0e-3, -0.2, 0.2), duration=1.0,
                                              stats_window=(0.0, 1.0))
    r = simulate(s, noise_std=0.0)
    assert not r.completed
    assert r.contact_time is not None and 0 < r.contact_time < 0.01
    assert r.contact_gap == pytest.approx(s.coefficients.contact_distance)
    assert "touch" in r.message and f"{r.contact_time:.6g}" in r.message
    assert r.t.size >= 1 and r.t[-1] <= r.contact_time
    assert np.all(np.isfinite(r.x))
    assert np.all(r.x[:, 0] - r.x[:, 1] > s.coefficients.contact_distance)
    summary = r.summary()
    assert summary["completed"] is False and summary["t_end"] == r.t[-1]
    with pytest.raises(ContactError) as info:
        simulate(s, noise_std=0.0, raise_on_contact=True)
    assert info.value.partial.t.size == r.t.size


def test_statistics_definitions(short):
    s, plan = short
    r = simulate(s, plan=plan)
    lo, hi = 0.05, 0.15
    sel = (r.t >= lo) & (r.t <= hi)
    assert_allclose(tracking_statistics(r.t, r.error, (lo, hi)),
                    np.std(r.error[sel], axis=0, ddof=0), rtol=1e-14)
    assert r.saturation_fraction == pytest.approx(np.mean(np.abs(r.u_cmd) > s.controller.u_max))
    assert np.all(np.abs(r.u) <= s.controller.u_max * (1 + 1e-15))
    summary = r.summary()
    for key in ("t_end", "completed", "final_error", "tracking_std", "saturation_fraction",
                "max_abs_u"):
        assert key in summary
    assert_allclose(summary["final_error"], r.x[-1] - r.x_ref[-1])


def test_noise_and_seed(short):
    s, plan = short
    a = simulate(s, plan=plan, seed=5)
    b = simulate(s, plan=plan, seed=5)
    c = simulate(s, plan=plan, seed=6)
    assert_allclose(a.x, b.x, rtol=0, atol=0)
    assert not np.allclose(a.x, c.x)
    assert_allclose(a.x_meas - a.x, measurement_noise(s.simulation.noise_std, plan.t.size, 5),
                    rtol=0, atol=1e-16)
    z1 = simulate(s, plan=plan, noise_std=0.0)
    z2 = simulate(s, plan=plan, noise_std=0.0, seed=99)
    assert_allclose(z1.x, z2.x, rtol=0, atol=0)


def test_batch_equals_single_runs(short):
    s, plan = short
    rng = np.random.default_rng(0)
    R = 4
    c = s.coefficients
    a = np.array(c.a) * (1 + 0.05 * rng.standard_normal((R, 2)))
    alpha = np.array(c.alpha) * (1 + 0.05 * rng.standard_normal((R, 2)))
    e = np.array(c.e) * (1 + 0.05 * rng.standard_normal((R, 2)))
    x0 = np.array(s.simulation.x0) + 1e-4 * rng.standard_normal((R, 4))
    noise = np.stack([measurement_noise(s.simulation.noise_std, plan.t.size, k)
                      for k in range(R)])
    batch = simulate_batch(plan, {"a": a, "alpha": alpha, "e": e}, x0, noise,
                           contact_distance=c.contact_distance)
    for r in range(R):
        one = simulate_batch(plan, {"a": a[r:r + 1], "alpha": alpha[r:r + 1], "e": e[r:r + 1]},
                             x0[r:r + 1], noise[r:r + 1], contact_distance=c.contact_distance,
                             engine="scalar")
        assert_allclose(batch["x"][r], one["x"][0], rtol=1e-12, atol=1e-15)
        assert_allclose(batch["u"][r], one["u"][0], rtol=1e-12, atol=1e-15)


def test_sample_grid_and_bad_period():
    assert_allclose(sample_grid(5.0, 1e-3)[-1], 5.0)
    assert sample_grid(5.0, 1e-3).size == 5001
    assert sample_grid(1.0, 0.3).size == 4
    s = load_scenario("sim1")
    with pytest.raises(InputError, match="sample_time"):
        prepare_loop(s, sample_time=10.0)
    with pytest.raises(InputError, match="sample_time"):
        prepare_loop(s, sample_time=-1e-3)


def test_expm_batch_matches_scipy():
    import scipy.linalg

    from lti_microbots.numerics.expm import expm_batch

    rng = np.random.default_rng(7)
    m = rng.standard_normal((50, 5, 5)) * np.array([0.1, 1.0, 3.0, 0.5, 2.0])[:, None, None][
        rng.integers(0, 5, 50)]
    want = np.stack([scipy.linalg.expm(x) for x in m])
    assert_allclose(expm_batch(m), want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
