"""Sensing: measurement period, delay compensation, per-robot noise, the MRI artifact."""

import copy
import types
from importlib import resources

import numpy as np
import pytest
from scipy.integrate import quad

from lti_microbots.base.errors import InputError
from lti_microbots.cli.entry import main
from lti_microbots.engine.simulation import prepare_loop, simulate_batch
from lti_microbots.estimation.sensing import (
    PRESETS,
    SampledKalmanEstimator,
    Schedule,
    artifact_centroid,
    artifact_diameters,
    check_delay,
    check_period,
    measurement_grid_gains,
    sensing_spec,
    state_predictor,
    with_sensing,
)
from lti_microbots.scenario.load import load_scenario, scenario_from_text


def _short(name="sim1", duration=0.3):
    s = load_scenario(name)
    return s.with_simulation(duration=duration, stats_window=(0.0, duration))


# ---------------------------------------------------------------------------
# delay compensation: exact model, no noise -> the undelayed loop


class _HoldLast:
    """The uncompensated loop: the controller holds the last delivered measurement."""

    def __init__(self, x0):
        self.x0 = np.asarray(x0, float)

    def start(self, runs):
        self.last = np.tile(self.x0, (runs, 1))

    def receive(self, k, y, taken):
        if y is not None:
            self.last = np.array(y)
        return self.last

    def predict(self, k, u):
        pass


@pytest.mark.parametrize("kind", ["tvlqr", "backstepping"])
def test_delay_compensation_recovers_the_undelayed_full_state_loop(kind):
    s = _short()
    x0 = np.asarray(s.simulation.x0)[None]
    c = s.coefficients
    base = prepare_loop(s, kind=kind)
    assert base.sensing is None
    ref = simulate_batch(base, c, x0, np.zeros((1, base.t.size, 4)))
    d = with_sensing(s, period=5e-3, delay=2)  # an image every 5 steps, 10 steps late
    plan = prepare_loop(d, kind=kind, reference=base.reference)
    assert (plan.sensing.stride, plan.sensing.lag) == (5, 10)
    est = state_predictor(plan, plan.sensing, x_prior=x0[0])
    out = simulate_batch(plan, c, x0, np.zeros((1, plan.t.size, 4)), estimator=est)
    assert out["alive_until"][0] == ref["alive_until"][0] == plan.t.size
    np.testing.assert_allclose(out["x"], ref["x"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out["u"], ref["u"], rtol=1e-10, atol=1e-12)
    # measurements are recorded at the instants taken only
    assert np.isfinite(out["y"][0, ::5]).all() and np.isnan(out["y"][0, 1::5]).all()
    # the same delay without compensation changes the loop (the test can fail)
    raw = simulate_batch(plan, c, x0, np.zeros((1, plan.t.size, 4)), estimator=_HoldLast(x0[0]))
    assert np.nanmax(np.abs(raw["x"][0, :, :2] - ref["x"][0, :, :2])) > 1e-5


def test_delayed_lqg_recovers_the_undelayed_lqg_with_an_exact_prior():
    """Noise-free, exact model, exact prior: both filters keep the true state, so the
    delayed loop (images every 4 steps, 1 image late) is the undelayed one."""
    s = _short()
    c = s.coefficients
    base = prepare_loop(s, kind="lqg", measure="positions")
    x_ref0 = base.x_ref[0]
    x0 = x_ref0 + np.array([1e-4, -2e-4, 0.0, 0.0])
    ref_plan = replace_prior(base, x0)
    ref = simulate_batch(ref_plan, c, x0[None], np.zeros((1, base.t.size, 2)))
    d = with_sensing(s, period=4e-3, delay=1)
    plan = replace_prior(prepare_loop(d, kind="lqg", measure="positions",
                                      reference=base.reference), x0)
    out = simulate_batch(plan, c, x0[None], np.zeros((1, plan.t.size, 2)))
    np.testing.assert_allclose(out["x"], ref["x"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out["x_meas"], out["x"], rtol=0, atol=1e-12)


def replace_prior(plan, x0):
    from dataclasses import replace

    return replace(plan, estimator=replace(plan.estimator, x_prior=np.asarray(x0, float)))


# ---------------------------------------------------------------------------
# the filter at a slower measurement period against filterpy


def _linear_case(N=36, seed=3):
    rng = np.random.default_rng(seed)
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-30.0, 10.0, -5.0, 0], [8.0, -20.0, 0, -4.0]])
    h = 0.01
    from scipy.linalg import expm

    Phi = np.stack([expm(A * h * (1 + 0.1 * np.sin(k))) for k in range(N)])
    Gamma = rng.normal(size=(N, 4)) * h
    Gw = np.tile(np.array([[0, 0], [0, 0], [h, 0], [0, h]]), (N, 1, 1))
    t = np.arange(N + 1) * h
    return types.SimpleNamespace(Phi=Phi, Gamma=Gamma, Gamma_w=Gw, t=t), rng


@pytest.mark.parametrize("stride,delay", [(3, 0), (3, 2), (1, 4)])
def test_sampled_filter_matches_filterpy(stride, delay):
    from filterpy.kalman import KalmanFilter

    sampled, rng = _linear_case()
    N = sampled.Phi.shape[0]
    H = np.eye(4)[:2]
    Rv = np.diag([1e-4, 4e-4])
    accel, init = (0.5, 0.8), (0.2, 0.2, 1.0, 1.0)
    L, ks, t_meas = measurement_grid_gains(sampled, H, Rv, accel_std=accel, initial_std=init,
                                           stride=stride)
    assert np.count_nonzero(np.abs(L).sum(axis=(1, 2))) == N // stride + 1
    sched = Schedule(stride, delay)
    x_ref = np.zeros((N + 1, 4))
    est = SampledKalmanEstimator(x_ref, np.zeros(N + 1), L, H, np.zeros(4), sched,
                                 Phi=sampled.Phi, Gamma=sampled.Gamma)
    est.start(1)
    u = rng.normal(size=N + 1)
    y = rng.normal(size=(N + 1, 2)) * 0.1
    Q = [sampled.Gamma_w[k] @ np.diag(np.square(accel)) @ sampled.Gamma_w[k].T
         for k in range(N)]
    kf = KalmanFilter(dim_x=4, dim_z=2, dim_u=1)
    kf.x = np.zeros((4, 1))
    kf.P = np.diag(np.square(init))
    kf.H, kf.R = H, Rv
    posts = {}
    lag = stride * delay
    for k in range(N + 1):
        if k % stride == 0:
            kf.update(y[k][:, None])
        posts[k] = copy.deepcopy(kf)
        # the reference: the undelayed filter at the last instant delivered, predicted on
        j = max(0, k - lag)
        j -= j % stride if k >= lag else j
        f = copy.deepcopy(posts[j])
        if k < lag:  # nothing delivered yet: the prior predicted through the inputs
            f.x, f.P = np.zeros((4, 1)), np.diag(np.square(init))
        for i in range(j, k):
            f.predict(u=np.array([[u[i]]]), B=sampled.Gamma[i][:, None], F=sampled.Phi[i],
                      Q=Q[i])
        arrives = k >= lag and (k - lag) % stride == 0
        got = est.receive(k, y[k - lag][None] if arrives else None, k - lag if arrives else None)
        np.testing.assert_allclose(got[0], f.x[:, 0], rtol=1e-9, atol=1e-12)
        if k < N:
            est.predict(k, np.array([u[k]]))
            kf.predict(u=np.array([[u[k]]]), B=sampled.Gamma[k][:, None], F=sampled.Phi[k],
                       Q=Q[k])
    if delay == 0:  # the covariance on the measurement grid is filterpy's too
        np.testing.assert_allclose(ks.P_post[-1], posts[(N // stride) * stride].P, rtol=1e-9)


def test_stride_one_gains_equal_the_per_step_schedule():
    from lti_microbots.estimation.kalman import kalman_gains

    sampled, _ = _linear_case()
    H, Rv = np.eye(4)[:2], np.diag([1e-4, 4e-4])
    L, _, _ = measurement_grid_gains(sampled, H, Rv, accel_std=(0.5, 0.8),
                                     initial_std=(0.2, 0.2, 1, 1), stride=1)
    ks = kalman_gains(sampled, H, Rv, accel_std=(0.5, 0.8), initial_std=(0.2, 0.2, 1, 1))
    np.testing.assert_allclose(L, ks.L, rtol=1e-12, atol=0)


# ---------------------------------------------------------------------------
# the MRI artifact


def _union_centroid_quad(p1, p2, d1, d2):
    R1, R2 = d1 / 2, d2 / 2

    def area(z):  # cross-section of the union at z: a disc of the larger radius
        return max(R1 * R1 - (z - p1) ** 2, R2 * R2 - (z - p2) ** 2, 0.0)

    lo, hi = min(p1 - R1, p2 - R2), max(p1 + R1, p2 + R2)
    pts = sorted({p1 - R1, p1 + R1, p2 - R2, p2 + R2, (p1 + p2) / 2})
    pts = [p for p in pts if lo < p < hi]
    m0 = quad(area, lo, hi, points=pts, epsabs=0, epsrel=1e-12, limit=200)[0]
    m1 = quad(lambda z: z * area(z), lo, hi, points=pts, epsabs=0, epsrel=1e-12,
              limit=200)[0]
    return m1 / m0


@pytest.mark.parametrize("gap", [20e-3, 13e-3, 9e-3, 4e-3, 1.0e-3])
def test_artifact_centroid_against_integration(gap):
    p2 = -3e-3
    d1, d2 = 12e-3, 15e-3
    got = artifact_centroid(p2 + gap, p2, d1=d1, d2=d2)
    want = _union_centroid_quad(p2 + gap, p2, d1, d2)
    assert got == pytest.approx(want, rel=0, abs=1e-12)
    # equal artifacts: the blob's centroid is the midpoint, at every gap
    assert artifact_centroid(p2 + gap, p2, d1=d2, d2=d2) == pytest.approx(p2 + gap / 2, abs=1e-15)


def test_artifact_sizes_follow_the_magnetic_moment():
    s = load_scenario("sim1")
    d1, d2 = artifact_diameters(s, size=15e-3)
    r = [rb.radius for rb in s.design.robots]
    tau = [rb.magnetic_ratio for rb in s.design.robots]
    assert d2 == 15e-3 and d1 / d2 == pytest.approx((tau[0] * r[0]**3 / (tau[1] * r[1]**3))
                                                   ** (1 / 3), rel=1e-12)


def test_centroid_with_artifact_runs_an_extended_filter():
    text = SIM1_SENSING.format(extra='artifact_size = 15e-3\nperiod = 0.05\ndelay = 1')
    d = scenario_from_text(text.replace("duration = 5.0", "duration = 0.2").replace(
        "stats_window = [3.0, 5.0]", "stats_window = [0.0, 0.2]"))
    plan = prepare_loop(d, kind="lqg", measure="centroid")
    assert plan.sensing.artifact is not None and plan.sensing.stride == 50
    x = plan.x_ref[:3]
    np.testing.assert_allclose(plan.sensing.observe(x)[:, 0],
                               artifact_centroid(x[:, 0], x[:, 1], d1=plan.sensing.artifact[0],
                                                 d2=plan.sensing.artifact[1]))
    out = simulate_batch(plan, d.coefficients, np.asarray(d.simulation.x0)[None],
                         np.zeros((1, plan.t.size, 1)))
    assert out["alive_until"][0] == plan.t.size


# ---------------------------------------------------------------------------
# the [sensing] table, presets, bad input


SIM1_SENSING = (resources.files("lti_microbots").joinpath("scenarios/sim1.toml").read_text()
                .replace("{", "{{").replace("}", "}}") + "\n[sensing]\n{extra}\n")


def test_presets_and_overrides():
    mri = sensing_spec({"preset": "mri"}, sample_time=1e-3)
    assert (mri.period, mri.delay, mri.artifact_size) == (
        PRESETS["mri"]["period"], PRESETS["mri"]["delay"], PRESETS["mri"]["artifact_size"])
    cam = sensing_spec({"preset": "camera", "delay": 2, "position_std": 5e-5}, sample_time=1e-3)
    assert cam.delay == 2 and cam.position_std == (5e-5, 5e-5) and cam.period == 0.01
    s = scenario_from_text(SIM1_SENSING.format(extra='position_std = [2e-5, 3e-5]'))
    assert s.simulation.noise_std[:2] == (2e-5, 3e-5)


def test_period_multiple_is_tolerance_aware():
    assert check_period(0.003, sample_time=0.001) == 3  # 0.003 / 0.001 = 2.9999999999999996
    assert check_period(0.03, sample_time=2e-4) == 150
    assert check_delay("2") == 2


@pytest.mark.parametrize("extra,key", [
    ("delay = 1.5", "sensing.delay"), ("delay = -1", "sensing.delay"),
    ('delay = "one"', "sensing.delay"), ("period = 0.0015", "sensing.period"),
    ("period = 0.0", "sensing.period"), ('preset = "xray"', "sensing.preset"),
    ("position_std = [1e-4]", "sensing.position_std"), ("artifact_size = -1.0",
                                                         "sensing.artifact_size"),
    ("rate = 3", "sensing.rate")])
def test_bad_sensing_table(extra, key):
    with pytest.raises(InputError) as exc:
        scenario_from_text(SIM1_SENSING.format(extra=extra))
    assert exc.value.key == key


@pytest.mark.parametrize("cmd,flag", [
    (["simulate", "sim1", "--delay", "1.5"], "--delay"),
    (["simulate", "sim1", "--delay", "-1"], "--delay"),
    (["simulate", "sim1", "--measure-period", "0.0015"], "--measure-period"),
    (["simulate", "sim1", "--measure-period", "0.01", "--sample-time", "0.003"],
     "--measure-period"),
    (["montecarlo", "sim1", "--runs", "2", "--delay", "x"], "--delay"),
    (["montecarlo", "sim1", "--runs", "2", "--measure-period", "0.0025"], "--measure-period")])
def test_bad_sensing_flags_exit_2(cmd, flag, capsys):
    assert main(cmd + ["--json"]) == 2
    err = capsys.readouterr().err
    assert flag in err and err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.slow
def test_sensing_report_script_at_reduced_size(tmp_path):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "analysis" / "sensing_report.py"
    spec = importlib.util.spec_from_file_location("sensing_report", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    data = mod.main(["--quick", "--runs", "2", "--only", "sweep", "--only", "centroid",
                     "--out", str(tmp_path)])
    assert data["sweep"] and data["centroid"]
    assert all(0 <= r["success_rate"] <= 1 for r in data["sweep"] + data["centroid"])
    assert all(r["gap_posterior_std"] > 0 for r in data["centroid"])
    text = (tmp_path / "sensing.md").read_text()
    assert "## sim1 (" in text and (tmp_path / "sensing.png").exists()
    assert (tmp_path / "sensing_centroid.png").exists()


def test_replay_files_keep_the_sensing():
    from lti_microbots.studies.montecarlo.study import draw_runs, scenario_toml

    s = scenario_from_text(SIM1_SENSING.format(extra='preset = "mri"\ndelay = 2'))
    inputs = draw_runs(s, 1, 0.01, seed=4)
    back = scenario_from_text(scenario_toml(s, inputs, 0))
    assert (back.sensing.period, back.sensing.delay, back.sensing.artifact_size) == (
        0.05, 2, PRESETS["mri"]["artifact_size"])
    assert back.simulation.noise_std == s.simulation.noise_std
