"""Measurement models, observability, the EKF (filterpy), its python-control block, the CLI."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import control
import numpy as np
import pytest
import scipy.linalg
from filterpy.kalman import KalmanFilter
from numpy.testing import assert_allclose

from lti_microbots.base.errors import ComputationError, InputError
from lti_microbots.blocks import sampled as blocks
from lti_microbots.cli.entry import main
from lti_microbots.engine import observer_batch as batch
from lti_microbots.engine.simulation import prepare_loop, simulate, simulate_batch
from lti_microbots.estimation import ekf as ekfm
from lti_microbots.estimation import filter_design as fd
from lti_microbots.estimation import measurement as meas
from lti_microbots.estimation import observability as obs
from lti_microbots.estimation.consistency import observer_summary
from lti_microbots.model.parameters import Coefficients
from lti_microbots.numerics.expressions import TimeFunction
from lti_microbots.planning.trajectory import plan_reference
from lti_microbots.reports import observability as obsrep
from lti_microbots.scenario.load import load_scenario, scenario_from_text

ROOT = Path(__file__).resolve().parents[1]
SIM1_TEXT = (ROOT / "lti_microbots" / "scenarios" / "sim1.toml").read_text()


def short_text(duration=0.1, observer="", x0=None):
    """sim1 shortened (and optionally started elsewhere), with an optional [observer] table."""
    text = SIM1_TEXT.replace("duration = 5.0", f"duration = {duration}").replace(
        "stats_window = [3.0, 5.0]", f"stats_window = [{duration / 2}, {duration}]")
    if x0 is not None:
        text = text.replace("x0 = [8e-3, -7.5e-3, 0.2, 0.2]", f"x0 = {list(x0)}")
    return text + ("\n[observer]\n" + observer if observer else "")


@pytest.fixture(scope="module")
def ref1():
    """The sim1 reference over 2 s, planned once (every sim1 plan below reuses it)."""
    s = load_scenario("sim1")
    return plan_reference(s.coefficients, s.gap, x1_0=s.reference.x1, v1_0=s.reference.v1,
                          duration=2.0,
                          u_max=s.controller.u_max)


@pytest.fixture(scope="module")
def ref2():
    s = load_scenario("sim2")
    return plan_reference(s.coefficients, s.gap, x1_0=s.reference.x1, v1_0=s.reference.v1,
                          duration=0.2,
                          u_max=s.controller.u_max)


def sim1_plan(ref1, duration, x0_offset=None):
    s = scenario_from_text(short_text(duration), f"sim1_{duration}")
    plan = prepare_loop(s, reference=ref1)
    if x0_offset is not None:
        s = s.with_simulation(x0=tuple(plan.x_ref[0] + np.asarray(x0_offset)))
    return s, plan


@pytest.fixture(scope="module")
def sim1_short(ref1):
    return sim1_plan(ref1, 0.3)


@pytest.fixture(scope="module")
def sim1_local(ref1):
    """sim1 over 2 s from x_r(0) + (0.3 mm, -0.2 mm, 10 mm/s, -10 mm/s)."""
    return sim1_plan(ref1, 2.0, [0.3e-3, -0.2e-3, 10e-3, -10e-3])


# ---------------------------------------------------------------------------
# measurement models and the [observer] table


def test_measurement_models():
    H = {m: meas.measurement_model(m, 1e-4).H for m in meas.MEASUREMENT_MODELS}
    assert_allclose(H["full"], np.eye(4))
    assert_allclose(H["positions"], np.eye(4)[:2])
    assert_allclose(H["single"], [[1, 0, 0, 0]])
    assert_allclose(H["centroid"], [[0.5, 0.5, 0, 0]])
    m = meas.measurement_model("positions", [1e-4, 2e-4])
    assert_allclose(m.R, np.diag([1e-8, 4e-8]))
    assert m.matrix(5).shape == (2, 5) and not m.matrix(5)[:, 4].any()


@pytest.mark.parametrize("name, std, key", [
    ("bogus", 1e-4, "measure"), ("full", 0.0, "measure_std"), ("single", -1e-4, "measure_std"),
    ("single", float("nan"), "measure_std"), ("positions", [1e-4], "measure_std"),
    ("positions", [1e-4, 0.0], "measure_std[1]"), ("centroid", True, "measure_std")])
def test_measurement_model_refusals(name, std, key):
    with pytest.raises(InputError) as exc:
        meas.measurement_model(name, std)
    assert exc.value.key == key


def test_observer_table_is_validated_and_used():
    s = scenario_from_text(short_text(observer='model = "positions"\nnoise_std = [2e-4, 3e-4]\n'
                                               "estimate_vf = true\naccel_std = 0.1\n"))
    d = fd.resolve_observer(s)
    assert d.measurement.name == "positions" and d.estimate_vf and d.n == 5
    assert_allclose(d.measurement.std, [2e-4, 3e-4])
    assert d.accel_std == (0.1, 0.1)
    # the CLI flags win over the table; without an observer there is none
    d = fd.resolve_observer(s, measure="single", measure_std=5e-5)
    assert d.measurement.name == "single" and d.measurement.std.tolist() == [5e-5]
    assert fd.resolve_observer(s, observer="none") is None
    assert fd.resolve_observer(load_scenario("sim1")) is None
    # the default rule: R from the scenario noise, Q from 1 % of alpha_i u_max
    d = fd.resolve_observer(load_scenario("sim1"), observer="ekf", measure="centroid")
    c = load_scenario("sim1").coefficients
    assert_allclose(d.measurement.std, [1e-4])
    assert_allclose(d.accel_std, [0.01 * c.alpha[0] * 0.2, 0.01 * c.alpha[1] * 0.2])


@pytest.mark.parametrize("table, key", [
    ('model = "pixels"\n', "observer.model"),
    ("noise_std = -1e-4\n", "observer.noise_std"),
    ("noise_std = 0\n", "observer.noise_std"),
    ('model = "positions"\nnoise_std = [1e-4]\n', "observer.noise_std"),
    ("estimate_vf = 1\n", "observer.estimate_vf"),
    ("accel_std = -0.1\n", "observer.accel_std"),
    ("initial_std = [1e-3, 1e-3, 0.1]\n", "observer.initial_std"),
    ("vf_std = 0.0\n", "observer.vf_std"),
    ("gain = 3\n", "observer.gain"),
])
def test_observer_table_refusals(table, key):
    s = scenario_from_text(short_text(observer=table))
    with pytest.raises(InputError) as exc:
        fd.resolve_observer(s)
    assert exc.value.key == key


def test_flags_without_observer_and_zero_noise_are_refused():
    s = load_scenario("sim1")
    with pytest.raises(InputError, match="needs an observer"):
        fd.resolve_observer(s, observer="none", measure="positions")
    with pytest.raises(InputError, match="must be > 0 for an observer"):
        fd.resolve_observer(s.with_simulation(noise_std=0.0), observer="ekf")


# ---------------------------------------------------------------------------
# discretisation


def test_expm_small_matches_scipy():
    rng = np.random.default_rng(1)
    M = rng.standard_normal((20, 6, 6)) * np.logspace(-3, 1, 20)[:, None, None]
    got = ekfm.expm_small(M)
    want = scipy.linalg.expm(M)
    assert_allclose(got, want, rtol=1e-12, atol=1e-13 * np.abs(want).max())


def test_expm_small_per_matrix_is_each_matrix_alone():
    """per_matrix: each exponential is bit for bit the one of the matrix alone (and scipy's)."""
    rng = np.random.default_rng(2)
    M = rng.standard_normal((6, 5, 5)) * np.array([1e-3, 0.1, 0.3, 2.0, 6.0, 0.0])[:, None,
                                                                                   None]
    got = ekfm.expm_small(M, per_matrix=True)
    for i in range(M.shape[0]):
        alone = ekfm.expm_small(M[i])
        assert np.array_equal(got[i], alone), i
        assert np.array_equal(ekfm.expm_small(M[i:i + 1], per_matrix=True)[0], alone), i
        assert_allclose(got[i], scipy.linalg.expm(M[i]), rtol=1e-12,
                        atol=1e-13 * np.abs(got[i]).max())
    # the batch scaling is the largest norm's: the small matrices get more squarings
    assert not np.array_equal(ekfm.expm_small(M)[0], got[0])
    bad = M.copy()
    bad[3, 0, 0] = np.nan
    for per in (False, True):
        with pytest.raises(ComputationError, match="non-finite matrix"):
            ekfm.expm_small(bad, per_matrix=per)


def test_transition_and_gamma_are_exact():
    c = load_scenario("sim1").coefficients
    x = np.array([5e-3, -6e-3, 0.01, -0.02, 0.0])
    ts = 1e-3
    for vf in (False, True):
        F, G = ekfm.linearized_transition(c, x if vf else x[:4], ts, vf)
        n = 5 if vf else 4
        A = np.zeros((n, n))
        from lti_microbots.model.plant import jacobian_state
        A[:4, :4] = jacobian_state(x[:4], c)
        if vf:
            A[2, 4], A[3, 4] = c.a
        assert_allclose(F, scipy.linalg.expm(A * ts), rtol=1e-13, atol=1e-15)
        # Gamma = int_0^Ts expm(A s) ds G: A Gamma = (F - I) G, and the block exponential
        G0 = np.zeros((n, 2))
        G0[2, 0] = G0[3, 1] = 1.0
        assert_allclose(A @ G, (F - np.eye(n)) @ G0, rtol=1e-10, atol=1e-14)
        M = np.zeros((n + 2, n + 2))
        M[:n, :n], M[:n, n:] = A, G0
        assert_allclose(G, scipy.linalg.expm(M * ts)[:n, n:], rtol=1e-13, atol=1e-18)
        assert_allclose(G[2:4], ts * np.eye(2), rtol=0, atol=0.2 * ts)


# ---------------------------------------------------------------------------
# the EKF on a linear plant is the Kalman filter


@pytest.mark.parametrize("model, vf", [("positions", False), ("single", False),
                                       ("full", True)])
def test_ekf_equals_linear_kalman_filter(model, vf):
    """e1 = e2 = 0: (6) is linear, the EKF must be filterpy's KalmanFilter step for step."""
    c = Coefficients((255.0, 175.0), (151.0, 163.0), (0.0, 0.0))
    ts = 1e-3
    d = fd.FilterDesign(meas.measurement_model(model, 1e-4), ts, (0.3, 0.33), vf)
    n, p = d.n, d.measurement.p
    x0 = np.array([5e-3, -6e-3, 0.01, -0.02, 0.0][:n])
    P0 = np.diag(np.square([1e-3, 1e-3, 0.1, 0.1, 0.01][:n]))
    ekf = ekfm.TwoRobotEKF(c, d, x0, P0)
    # the linear model: x' = A x + B u, exact discretisation with the held input
    A = np.zeros((n, n))
    A[0, 2] = A[1, 3] = 1.0
    A[2, 2], A[3, 3] = -c.a[0], -c.a[1]
    if vf:
        A[2, 4], A[3, 4] = c.a
    B = np.zeros((n, 1))
    B[2, 0], B[3, 0] = c.alpha
    G = np.zeros((n, 2))
    G[2, 0] = G[3, 1] = 1.0
    M = np.zeros((n + 3, n + 3))
    M[:n, :n], M[:n, n:n + 1], M[:n, n + 1:] = A, B, G
    E = scipy.linalg.expm(M * ts)
    F, Bd, Gd = E[:n, :n], E[:n, n:n + 1], E[:n, n + 1:]
    kf = KalmanFilter(dim_x=n, dim_z=p, dim_u=1)
    kf.x, kf.P, kf.F, kf.B = x0.copy(), P0.copy(), F, Bd
    kf.H, kf.R = d.measurement.matrix(n), d.measurement.R
    kf.Q = Gd @ np.diag(np.square(d.accel_std)) @ Gd.T
    if vf:
        kf.Q[4, 4] += d.vf_walk**2 * ts
    rng = np.random.default_rng(7)
    for k in range(300):
        y = kf.H @ (x0 + 1e-4 * rng.standard_normal(n)) + 1e-4 * rng.standard_normal(p)
        kf.update(y)
        xh = ekf.update(k, k * ts, y)
        assert_allclose(ekf.x, kf.x, rtol=1e-10, atol=1e-10 * np.abs(kf.x).max())
        assert_allclose(ekf.P, kf.P, rtol=1e-10, atol=1e-10 * np.abs(kf.P).max())
        assert_allclose(xh, kf.x[:4], rtol=1e-10, atol=1e-15)
        u = rng.uniform(-0.2, 0.2)
        kf.predict(u=np.array([u]))
        ekf.predict(k, u)
        assert_allclose(ekf.x, kf.x, rtol=1e-10, atol=1e-10 * np.abs(kf.x).max())
        assert_allclose(ekf.P, kf.P, rtol=1e-10, atol=1e-10 * np.abs(kf.P).max())
    # python-control's steady state (dlqe) is a fixed point of the EKF's covariance
    # recursion; with e = 0, 'single' leaves p2 unobservable (no steady state). A fixed
    # point measures dlqe's residual (backward error), not its forward error, so it holds
    # to ~1e-11 of max|P| even where that DARE is ill conditioned: 1e-8 is room
    if model == "positions":
        _, P_ss, _ = control.dlqe(F, Gd, kf.H, np.diag(np.square(d.accel_std)), kf.R)
        ekf.kf.P = np.array(P_ss)
        ekf.update(0, 0.0, kf.H @ ekf.x)
        ekf.predict(0, 0.0)
        assert_allclose(ekf.P, P_ss, rtol=1e-8, atol=1e-10 * np.abs(P_ss).max())


# ---------------------------------------------------------------------------
# observability


def _constant_gap(value):
    return TimeFunction.from_text(repr(value), {}, key="gap")


def test_observability_along_the_paper_references(ref1, ref2):
    for ref in (ref1, ref2):
        t = np.linspace(0, ref.duration, 101)
        for m in meas.MEASUREMENT_MODELS:
            prof = obs.observability_profile(ref.coefficients, ref.gap, t, m)
            assert prof.observable, m
            assert prof.deficient_times == "never"
            assert obs.unobservable_warning(ref, m, t) is None


def test_observability_matrix_is_obsv_for_a_constant_gap():
    c = load_scenario("sim1").coefficients
    gap = _constant_gap(11e-3)
    from lti_microbots.model.plant import jacobian_state
    A = jacobian_state(np.array([11e-3, 0.0, 0.0, 0.0]), c)
    for m in meas.MEASUREMENT_MODELS:
        H = meas.measurement_model(m, 1e-4).H
        got = obs.observability_matrices(c, gap.jet(np.array([0.3]), 3), H)[0]
        assert_allclose(got, control.obsv(A, H), rtol=1e-12, atol=1e-12 * np.abs(got).max())


def test_rank_is_lost_without_coupling(ref1):
    """e1 = e2 = 0: full and positions stay observable, centroid loses p1 - p2, single p2, v2."""
    c = load_scenario("sim1").coefficients
    gap = load_scenario("sim1").gap
    t = np.linspace(0, 5, 51)
    c0 = Coefficients(c.a, c.alpha, (0.0, 0.0))
    ranks = {m: obs.observability_profile(c0, gap, t, m).rank for m in meas.MEASUREMENT_MODELS}
    assert np.all(ranks["full"] == 4) and np.all(ranks["positions"] == 4)
    assert np.all(ranks["centroid"] == 3)
    assert np.all(ranks["single"] == 2)
    prof = obs.observability_profile(c0, gap, t, "centroid")
    assert not prof.observable and np.all(np.isinf(prof.condition))
    # only robot 2 coupled: p1 alone still sees nothing of robot 2
    c1 = Coefficients(c.a, c.alpha, (0.0, c.e[1]))
    assert np.all(obs.observability_profile(c1, gap, t, "single").rank == 2)
    assert np.all(obs.observability_profile(c, gap, t, "single").rank == 4)
    # the Cramer-Rao bound says the same: centroid with e = 0 cannot place p1 and p2
    ref = ref1
    ref0 = type(ref)(c0, gap, ref.duration, ref.x1_0, ref.v1_0, (), ref._dense)
    std, cond = obs.crlb_std(obs.sampled_information(
        ref0, meas.measurement_model("centroid", 1e-4), 1e-3, [0.0], 0.1))
    assert np.all(np.isinf(std[0, :2])) and np.isinf(cond[0])
    std, _ = obs.crlb_std(obs.sampled_information(
        ref, meas.measurement_model("positions", 1e-4), 1e-3, [0.0], 0.1))
    assert np.all(np.isfinite(std[0])) and np.all(std[0, :2] < 1e-4)


def test_analyze_observability_report(tmp_path, ref2):
    models = [meas.measurement_model(m, 1e-4) for m in meas.MEASUREMENT_MODELS]
    res = obs.analyze_observability(ref2, models, sample_time=2e-4, points=41,
                                   windows=3)
    d = obsrep.observability_dict(res)
    json.dumps(d, allow_nan=False)
    crlb = {m: np.array(d["models"][m]["crlb_x0"]) for m in d["models"]}
    # more measurements, tighter bounds
    assert np.all(crlb["full"] <= crlb["positions"] * (1 + 1e-9))
    assert np.all(crlb["positions"][:2] < crlb["centroid"][:2])
    assert crlb["positions"][1] < crlb["single"][1]
    assert len(d["models"]["single"]["sliding_crlb"]) == 3
    obsrep.plot_observability("sim2", res, tmp_path / "o.png")
    assert "| `centroid` |" in obsrep.observability_markdown("sim2", res, "o.png")


# ---------------------------------------------------------------------------
# the filter in the loop


def test_batch_loop_reproduces_the_engine(sim1_short):
    s, plan = sim1_short
    R, N = 2, plan.t.size
    d = fd.design_filter(s, plan, measure="positions")
    noise = np.stack([np.random.default_rng(k).standard_normal((N, 2)) * d.measurement.std
                      for k in range(R)])
    x0 = np.repeat(np.asarray(s.simulation.x0)[None], R, axis=0)
    b = batch.run_batch(plan, s.coefficients, x0, noise, d,
                     contact_distance=s.coefficients.contact_distance)
    for k in range(R):
        mx, mP = d.prior(plan.x_ref[0])
        ekf = ekfm.TwoRobotEKF(s.coefficients, d, mx, mP)
        r = simulate(s, plan=plan, estimator=ekf, measurement=d.measurement.H,
                     measurement_std=d.measurement.std, seed=k)
        h = ekf.history()
        assert_allclose(b.x[k], r.x, rtol=0, atol=1e-13)
        assert_allclose(b.x_hat[k], h["x"], rtol=0, atol=1e-13)
        assert_allclose(b.sd[k], h["sd"], rtol=1e-10)
        assert_allclose(b.nis[k], h["nis"], rtol=1e-8)
    # without a filter it is the engine's noisy full-state loop
    noise4 = np.stack([np.random.default_rng(k).standard_normal((N, 4)) * 1e-4
                       for k in range(R)])
    b0 = batch.run_batch(plan, s.coefficients, x0, noise4)
    e0 = simulate_batch(plan, s.coefficients, x0, noise4)
    assert_allclose(b0.x, e0["x"], rtol=0, atol=1e-13)


def _same_runs(a, b, keep):
    """Runs ``keep`` of batch ``a`` are bit for bit the runs of batch ``b``."""
    for name in ("x", "u", "saturated", "x_hat", "sd", "nees", "nis"):
        va, vb = getattr(a, name), getattr(b, name)
        if va is None:
            assert vb is None
            continue
        assert np.array_equal(va[keep], vb, equal_nan=True), name
    assert np.array_equal(a.alive_until[keep], b.alive_until)
    assert [a.status[r] for r in keep] == list(b.status)


@pytest.mark.parametrize("model", ["positions", "centroid"])
def test_a_diverging_run_stops_alone(sim1_short, model):
    """One run's filter goes non-finite twice (NaN measurements at samples 10 and 25: the
    second hits the filter of a run already stopped, which once stopped the whole batch in
    the prediction's matrix exponential): that run stops at the first with its data kept;
    the other runs are bit for bit those of the batch without it."""
    s, plan = sim1_short
    R, N, j = 4, plan.t.size, 1
    d = fd.design_filter(s, plan, measure=model)
    noise = np.stack([np.random.default_rng(k).standard_normal((N, d.measurement.p))
                      * d.measurement.std for k in range(R)])
    x0 = np.repeat(np.asarray(s.simulation.x0)[None], R, axis=0)
    bad = noise.copy()
    bad[j, [10, 25]] = np.nan
    cd = s.coefficients.contact_distance
    b = batch.run_batch(plan, s.coefficients, x0, bad, d, contact_distance=cd)
    keep = [r for r in range(R) if r != j]
    rest = batch.run_batch(plan, s.coefficients, x0[keep], noise[keep], d,
                           contact_distance=cd)
    _same_runs(b, rest, keep)
    assert rest.completed.any()  # the others really went on
    assert b.status[j] == f"estimator diverged at t = {plan.t[10]:.6g} s"
    assert b.alive_until[j] == 10 and not b.completed[j]
    clean = batch.run_batch(plan, s.coefficients, x0[j:j + 1], noise[j:j + 1], d,
                            contact_distance=cd)
    for name in ("x", "u", "x_hat", "sd"):  # the data up to the stop are the run's own
        got, want = getattr(b, name)[j], getattr(clean, name)[0]
        assert np.array_equal(got[:10], want[:10]), name
        assert np.all(np.isnan(got[10:])), name


@pytest.mark.parametrize("model, what", [("positions", "accel"), (None, "accel"),
                                         (None, "noise")])
def test_a_run_whose_state_leaves_stops_alone(sim1_short, model, what):
    """NaN from sample 12 on in one run's unmodelled acceleration (or, with full-state
    feedback, in its measurement noise, hence its input): the kernel stops that run (not a
    contact: nothing to locate, which once hung solve_ivp), keeps its samples, and the other
    runs are bit for bit those of the batch without it."""
    s, plan = sim1_short
    R, N, j = 3, plan.t.size, 2
    keep = [0, 1]
    x0 = np.repeat(np.asarray(s.simulation.x0)[None], R, axis=0)
    d = None if model is None else fd.design_filter(s, plan, measure=model)
    p, std = (4, 1e-4) if d is None else (d.measurement.p, d.measurement.std)
    noise = np.stack([np.random.default_rng(k).standard_normal((N, p)) * std
                      for k in range(R)])
    accel = np.zeros((R, N, 2))
    (accel if what == "accel" else noise)[j, 12:] = np.nan
    b = batch.run_batch(plan, s.coefficients, x0, noise, d, accel_noise=accel)
    rest = batch.run_batch(plan, s.coefficients, x0[keep], noise[keep], d,
                           accel_noise=accel[keep])
    _same_runs(b, rest, keep)
    assert b.status[j].startswith("the state left the admissible set")
    assert b.alive_until[j] == 13 and np.all(np.isfinite(b.x[j, :13]))
    assert np.all(np.isnan(b.x[j, 13:]))


def test_batch_prediction_of_a_non_finite_run_does_not_raise(sim1_short):
    """BatchEKF.predict: a run whose Jacobian overflows (estimated gap 1e-80 m) or whose mean
    is NaN becomes NaN; the others are propagated as alone; the next update flags it."""
    s, plan = sim1_short
    d = fd.design_filter(s, plan, measure="positions")
    mx, mP = d.prior(plan.x_ref[0])
    x = np.repeat(mx[None], 4, axis=0)
    x[1, :2] = [1e-80, 0.0]
    x[3, 0] = np.nan
    ekf = ekfm.BatchEKF(s.coefficients, d, x, mP)
    alone = ekfm.BatchEKF(s.coefficients, d, x[[0, 2]], mP)
    u = np.array([0.1, 0.1, -0.05, 0.1])
    ekf.predict(0, u)
    alone.predict(0, u[[0, 2]])
    assert np.array_equal(ekf.x[[0, 2]], alone.x) and np.array_equal(ekf.P[[0, 2]], alone.P)
    assert np.all(np.isnan(ekf.x[[1, 3]])) and np.all(np.isnan(ekf.P[[1, 3]]))
    y = x[:, :2] + 1e-4
    post = ekf.update(1, y)
    assert np.all(np.isnan(post[[1, 3]])) and np.all(np.isfinite(post[[0, 2]]))
    assert np.all(np.isfinite(ekf.P))  # reset to the prior: the batch's algebra stays finite
    # the one-run filter keeps its contract: a diverged estimate raises ComputationError
    one = ekfm.TwoRobotEKF(s.coefficients, d, mx, mP)
    with pytest.raises(ComputationError, match="EKF diverged"):
        one.update(0, 0.0, [np.nan, 0.0])


def test_python_control_block_gives_the_class_estimates(sim1_short):
    s, plan = sim1_short
    s = s.with_simulation(duration=0.03, stats_window=(0.0, 0.03))
    plan = prepare_loop(s, reference=plan.reference)  # 31 samples
    d = fd.design_filter(s, plan, measure="single")
    loop, x0_of = blocks.observer_loop_system(plan, s.coefficients, d)
    assert loop.isdtime(strict=True) and loop.dt == plan.sample_time
    noise = np.random.default_rng(0).standard_normal((plan.t.size, 1)) * d.measurement.std
    U = np.vstack([noise.T, np.zeros((1, plan.t.size))])  # w[0], vf = 0
    resp = control.input_output_response(loop, plan.t, U, X0=x0_of(s.simulation.x0))
    mx, mP = d.prior(plan.x_ref[0])
    ekf = ekfm.TwoRobotEKF(s.coefficients, d, mx, mP)
    r = simulate(s, plan=plan, estimator=ekf, measurement=d.measurement.H,
                 measurement_std=d.measurement.std, seed=0)
    out = resp.to_pandas()
    assert_allclose(out[["p1", "p2", "v1", "v2"]].to_numpy(), r.x, rtol=0, atol=1e-15)
    assert_allclose(out[blocks.HAT].to_numpy(), r.x_meas, rtol=0, atol=1e-15)
    assert_allclose(out["u_cmd"].to_numpy(), r.u_cmd, rtol=0, atol=1e-15)
    assert_allclose(out["u"].to_numpy(), r.u, rtol=0, atol=1e-15)


@pytest.mark.parametrize("model", ["positions"])
def test_observer_based_loop_converges_from_a_small_error(sim1_local, model):
    """The transient of the loop (0.3 mm grows to ~3 mm: non-normal gains) dies out on the EKF."""
    s, plan = sim1_local
    d = fd.design_filter(s, plan, measure=model)
    mx, mP = d.prior(plan.x_ref[0])
    ekf = ekfm.TwoRobotEKF(s.coefficients, d, mx, mP)
    r = simulate(s, plan=plan, estimator=ekf, measurement=d.measurement.H,
                 measurement_std=d.measurement.std)
    nf = simulate(s, plan=plan, noise_std=0.0)  # the noise-free full-state loop
    assert r.completed
    err = np.max(np.abs(r.error[:, :2]), axis=1)
    peak = err[r.t <= 0.5].max()
    assert peak > 1e-3
    late = r.t >= 1.8
    assert err[late].max() < 0.1 * peak and err[late].max() < 3e-4
    assert np.abs(r.error[late, :2] - nf.error[late, :2]).max() < 2e-4
    summ = observer_summary(r, ekf, (1.0, 2.0))
    assert max(summ["estimation_rmse"][:2]) < 1e-4


def test_nees_and_nis_within_chi_square_bounds(sim1_short):
    """Matched plant (the Q model's accelerations act on it), prior drawn from P0: consistent."""
    s, plan = sim1_short
    R, N = 12, plan.t.size
    d = fd.design_filter(s, plan, measure="positions")
    d = fd.FilterDesign(d.measurement, d.sample_time, d.accel_std,
                        initial_std=(1e-4, 1e-4, 1e-2, 1e-2))
    rng = np.random.default_rng(3)
    mx, mP = d.prior(plan.x_ref[0])
    x0 = mx + rng.standard_normal((R, 4)) * np.sqrt(np.diag(mP))
    noise = rng.standard_normal((R, N, 2)) * d.measurement.std
    accel = rng.standard_normal((R, N, 2)) * np.asarray(d.accel_std)
    b = batch.run_batch(plan, s.coefficients, x0, noise, d, accel_noise=accel)
    assert b.completed.all()
    lo, hi = ekfm.chi2_bounds(4, R)
    anees = b.nees.mean(axis=0)
    assert lo < anees.mean() < hi
    assert np.mean((anees > lo) & (anees < hi)) > 0.85
    lo, hi = ekfm.chi2_bounds(2, R)
    anis = b.nis.mean(axis=0)
    assert lo < anis.mean() < hi
    assert np.mean((anis > lo) & (anis < hi)) > 0.85
    # the nominal plant (no such accelerations): the same filter is conservative
    b0 = batch.run_batch(plan, s.coefficients, x0, noise, d)
    assert b0.nees.mean() < ekfm.chi2_bounds(4, R * N)[0]


def test_blood_velocity_is_estimated(ref1):
    """An unknown vf = 5 mm/s: with vf in the state the estimate is unbiased, without it not."""
    s, plan = sim1_plan(ref1, 0.5)
    x0 = plan.x_ref[0] + np.array([0.3e-3, -0.2e-3, 10e-3, -10e-3])
    R, N, vf = 3, plan.t.size, 5e-3
    x0 = np.repeat(x0[None], R, axis=0)
    late = plan.t >= 0.25
    out = {}
    for est in (False, True):
        d = fd.design_filter(s, plan, measure="positions", estimate_vf=est)
        noise = np.stack([np.random.default_rng(k).standard_normal((N, 2)) * d.measurement.std
                          for k in range(R)])
        b = batch.run_batch(plan, s.coefficients, x0, noise, d, vf=vf)
        assert b.completed.all()
        err = b.x_hat[:, late, :4] - b.x[:, late]
        out[est] = (np.sqrt(np.mean(err**2, axis=(0, 1))), b.nees[:, late].mean(), b)
    b = out[True][2]
    vf_hat, sd = b.x_hat[:, -1, 4], b.sd[:, -1, 4]
    assert np.all(np.abs(vf_hat - vf) < 3 * sd) and np.all(sd < 0.2 * vf)
    assert np.all(out[True][0] < 0.1 * out[False][0])
    assert out[False][1] > 100 and out[True][1] < 5  # biased and inconsistent / consistent-ish


# ---------------------------------------------------------------------------
# command line


def run_main(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_simulate_with_observer(capsys, tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(short_text(0.1))
    code, out, err = run_main(capsys, "simulate", str(path), "--observer", "ekf", "--measure",
                              "positions", "--measure-std", "2e-4", "--json")
    obj = json.loads(out)
    assert code == {"converged": 0, "not converged": 3, "diverged": 3}[obj["verdict"]], err
    assert obj["observer"] == "ekf" and obj["measure"] == "positions"
    assert obj["measure_std"] == [2e-4, 2e-4]
    assert len(obj["estimation_rmse"]) == 4 and all(v > 0 for v in obj["estimation_rmse"])
    for key in ("tracking_std", "saturation_fraction", "nees_mean", "nis_mean"):
        assert key in obj
    # the human output names the filter
    code, out, _ = run_main(capsys, "simulate", str(path), "--observer", "ekf", "--measure",
                            "single", "--out", str(tmp_path / "o"))
    assert code in (0, 3)
    assert "observer: EKF on 'single'" in out and "estimation RMSE" in out
    assert "warning: measurement model 'single' observes the robots only weakly" in out
    assert (tmp_path / "o" / "sim1_backstepping_ekf-single_ts1ms_estimates.csv").exists()
    # an [observer] table switches the EKF on by default; --observer none switches it off
    path.write_text(short_text(0.1, observer='model = "centroid"\n'))
    code, out, _ = run_main(capsys, "simulate", str(path), "--json", "--observer", "none")
    assert json.loads(out)["observer"] == "none" and json.loads(out)["measure"] == "full"
    assert fd.resolve_observer(scenario_from_text(path.read_text())).measurement.name == \
        "centroid"


@pytest.mark.parametrize("argv, text", [
    (["--observer", "ekf", "--measure-std", "0"], "--measure-std"),
    (["--observer", "ekf", "--measure-std", "-1e-4"], "--measure-std"),
    (["--observer", "ekf", "--measure", "pixels"], "invalid choice"),
    (["--observer", "none", "--measure", "positions"], "needs an observer"),
])
def test_cli_refusals(capsys, tmp_path, argv, text):
    path = tmp_path / "short.toml"
    path.write_text(short_text(0.1))
    code, out, err = run_main(capsys, "simulate", str(path), *argv)
    assert code == 2 and out == ""
    assert text in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("table, text", [
    ('model = "pixels"\n', "observer.model = 'pixels': must be one of"),
    ("noise_std = 0.0\n", "observer.noise_std = 0 SI: must be finite and > 0"),
    ("colour = 1\n", "observer.colour = 1: unknown key"),
])
def test_cli_refuses_bad_observer_tables(capsys, tmp_path, table, text):
    path = tmp_path / "bad.toml"
    path.write_text(short_text(0.1, observer=table))
    code, out, err = run_main(capsys, "simulate", str(path))
    assert code == 2 and out == "" and text in err


def test_cli_warns_about_an_unobservable_model(capsys, tmp_path):
    """a1 = a2 and e1 = e2: controllable (chi3 != 0), but p1 - p2 never reaches the centroid."""
    text = short_text(0.06, x0=[5.56e-3, -5.44e-3, -0.039, -0.052]).replace(
        "[design]", "[normalized]\na = [200.0, 200.0]\nalpha = [151.0, 163.0]\n"
                    "e = [2e-8, 2e-8]\n[unused]")
    drop = ("radius", "magnetic_ratio", "magnetization", "density", "wall_ratio", "viscosity")
    text = "\n".join(line for line in text.splitlines()
                     if line.split("=")[0].strip() not in drop).replace("[unused]\n", "")
    path = tmp_path / "sym.toml"
    path.write_text(text)
    code, out, err = run_main(capsys, "simulate", str(path), "--observer", "ekf", "--measure",
                              "centroid", "--json")
    warnings = json.loads(out)["warnings"] if code == 0 else [err]
    msg = [w for w in warnings if "unobservable" in w]
    assert msg and "rank of the observability matrix 2 < 4" in msg[0]
    assert "at t = 0 to 0.06 s" in msg[0]


# ---------------------------------------------------------------------------
# the analysis script


@pytest.mark.slow
def test_comparison_script_at_tiny_size(tmp_path):
    spec = importlib.util.spec_from_file_location(
        "observer_comparison", ROOT / "analysis" / "observer_comparison.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main(["--scenarios", "sim1", "--seeds", "2", "--duration", "0.04", "--workers",
                    "1", "--windows", "2", "--models", "positions", "--out", str(tmp_path)])
    for name in ("comparison.md", "comparison.json", "observability.md", "observability.json",
                 "observability_sim1.png", "estimates_sim1_positions.png",
                 "consistency_sim1.png"):
        assert (tmp_path / name).exists(), name
    assert out["engine_check"]["max_abs_estimate_difference"] < 1e-12
    assert {c["model"] for c in out["cases"]} == {"state", "positions"}
    assert {c["world"] for c in out["cases"]} == {"nominal", "matched", "vf"}
    json.loads((tmp_path / "comparison.json").read_text())


def test_observability_command(capsys, tmp_path):
    """The ``observability`` subcommand's handler (``cli.commands.observability``)."""
    from types import SimpleNamespace

    from lti_microbots.cli import commands

    path = tmp_path / "short.toml"
    path.write_text(short_text(0.5))
    args = SimpleNamespace(scenario=str(path), json=True, out=str(tmp_path / "o"),
                           measure="single", points=21, window=None)
    assert commands.observability(args) == 0
    obj = json.loads(capsys.readouterr().out)
    d = obj["models"]["single"]
    assert d["observable"] and d["rank"] == [4] * 21 and len(d["sliding_crlb"]) == 21
    assert obj["warnings"] and "weakly" in obj["warnings"][0]
    assert (tmp_path / "o" / "sim1_observability.png").exists()
