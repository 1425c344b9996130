"""Joint state and parameter estimation and the adaptive loop (controllers.adaptive)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from lti_microbots.base.errors import InputError
from lti_microbots.cli.entry import main
from lti_microbots.controllers.adaptive import (
    PARAMETER_NAMES,
    VF_UNIT,
    AdaptiveController,
    AugmentedDesign,
    AugmentedEKF,
    FilterpyAugmentedEKF,
    augmented_rhs_jacobian,
    augmented_step,
    coefficients_of,
    parameter_prior,
    replan_offset,
)
from lti_microbots.controllers.schedule import GainScheduleController
from lti_microbots.engine.simulation import prepare_loop, simulate_batch
from lti_microbots.estimation.identifiability import identifiability, point_observability
from lti_microbots.scenario.load import load_scenario, scenario_from_text
from lti_microbots.studies.montecarlo.study import draw_runs

ROOT = Path(__file__).resolve().parents[1]
SIM1 = ROOT / "lti_microbots" / "scenarios" / "sim1.toml"


def _design(names, *, e=(3.0e-8, 1.6e-8), H=None, std=1e-4, accel=(0.0, 0.0), walk=0.0,
            ts=1e-3, prior_sd=0.05):
    H = np.eye(4) if H is None else np.asarray(H, float)
    m = len(names)
    P0 = np.diag([1e-6, 1e-6, 1e-4, 1e-4] + [prior_sd**2] * m)
    return AugmentedDesign(tuple(names), np.array([255.0, 175.0]), np.array([151.0, 163.0]),
                           np.array(e, float), H, np.eye(H.shape[0]) * std**2,
                           np.array(accel, float), np.full(m, walk),
                           np.array([5e-3, -7e-3, -0.02, -0.02]), P0, ts)


def test_jacobian_matches_central_differences():
    d = _design(PARAMETER_NAMES)
    rng = np.random.default_rng(1)
    z = np.concatenate([[6e-3, -6e-3, 0.03, -0.01], 0.05 * rng.standard_normal(7)])[None]
    u = np.array([0.07])
    _, J = augmented_rhs_jacobian(z, u, d)
    num = np.zeros_like(J[0])
    for j in range(z.shape[1]):
        h = 1e-7 * max(1e-3, abs(z[0, j]))
        zp, zm = z.copy(), z.copy()
        zp[0, j] += h
        zm[0, j] -= h
        num[:, j] = (augmented_rhs_jacobian(zp, u, d)[0][0]
                     - augmented_rhs_jacobian(zm, u, d)[0][0]) / (2 * h)
    np.testing.assert_allclose(J[0], num, rtol=1e-5, atol=1e-6 * np.abs(J[0]).max())


def test_coefficients_of_log_parametrisation():
    d = _design(("a2", "alpha1", "e2", "vf"))
    a, al, e, vf = coefficients_of(np.array([[0.1, -0.2, 0.3, 4.0]]), d)
    np.testing.assert_allclose(a[0], [255.0, 175.0 * math.exp(0.1)])
    np.testing.assert_allclose(al[0], [151.0 * math.exp(-0.2), 163.0])
    np.testing.assert_allclose(e[0], [3.0e-8, 1.6e-8 * math.exp(0.3)])
    assert vf[0] == pytest.approx(4.0 * VF_UNIT)


def test_filter_on_a_linear_in_vf_case_equals_batch_least_squares():
    """No dipole force (e = 0), vf the only parameter: the model is linear, and the EKF
    without process noise is the batch weighted least-squares (MAP) estimate."""
    d = _design(("vf",), e=(0.0, 0.0), std=2e-4, prior_sd=10.0)
    n, N, ts = 5, 60, d.sample_time
    A = np.zeros((n, n))
    A[0, 2] = A[1, 3] = 1.0
    A[2, 2], A[3, 3] = -d.a[0], -d.a[1]
    A[2, 4], A[3, 4] = d.a[0] * VF_UNIT, d.a[1] * VF_UNIT
    B = np.array([0, 0, d.alpha[0], d.alpha[1], 0.0])
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A * ts, B * ts
    E = expm(M)
    Phi, Gam = E[:n, :n], E[:n, n]
    rng = np.random.default_rng(3)
    u = 0.05 * np.sin(np.arange(N) / 7.0)
    z = np.array([6e-3, -6e-3, 0.01, 0.02, 4.0])  # vf = 4 mm/s
    H = d.H_aug
    ys, zs = [], []
    for k in range(N):
        zs.append(z)
        ys.append(H @ z + rng.standard_normal(4) * 2e-4)
        z = Phi @ z + Gam * u[k]
    est = AugmentedEKF(d)
    est.start(1)
    for k in range(N):
        out = est.update(k, ys[k][None])
        if k < N - 1:
            est.predict(k, u[k:k + 1])
    # batch LS over z0: z_k = Phi^k z0 + c_k
    rows, rhs, c, Pk = [], [], np.zeros(n), np.eye(n)
    Ri = 1.0 / 2e-4
    for k in range(N):
        rows.append(Ri * H @ Pk)
        rhs.append(Ri * (ys[k] - H @ c))
        c = Phi @ c + Gam * u[k]
        Pk = Phi @ Pk
    L0 = np.linalg.cholesky(np.linalg.inv(d.P_prior))
    rows.append(L0.T)
    rhs.append(L0.T @ d.prior_mean)
    z0, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)
    zN = np.linalg.matrix_power(Phi, N - 1) @ z0
    c = np.zeros(n)
    for k in range(N - 1):
        c = Phi @ c + Gam * u[k]
    zN = zN + c
    np.testing.assert_allclose(out[0], zN, rtol=1e-7, atol=1e-10)
    assert abs(out[0, 4] - 4.0) < 1.0  # and the data did say something about vf


def test_batched_filter_agrees_with_filterpy():
    d = _design(PARAMETER_NAMES, accel=(0.03, 0.03), walk=1e-4)
    rng = np.random.default_rng(5)
    batch, fp = AugmentedEKF(d), FilterpyAugmentedEKF(d)
    batch.start(1)
    x = np.array([5.2e-3, -6.8e-3, -0.015, -0.025])
    for k in range(80):
        y = x + rng.standard_normal(4) * 1e-4
        zb = batch.update(k, y[None])[0]
        zf = fp.update(k, 1e-3 * k, y)
        np.testing.assert_allclose(zb, zf, rtol=1e-9, atol=1e-13)
        np.testing.assert_allclose(batch.P[0], fp.kf.P, rtol=1e-8, atol=1e-20)
        u = 0.05 * math.cos(k / 9.0)
        batch.predict(k, np.array([u]))
        fp.predict(k, u)
        x = augmented_step(np.concatenate([x, 0.02 * np.ones(7)])[None], np.array([u]),
                           d)[0][0, :4]


def test_point_observability_rank_matches_the_hand_count():
    """At a frozen point the parameters enter as constant accelerations: with positions
    measured the unobservable subspace is the null space of B_theta (rank 2), so the rank
    is n - (m - 2); with p1 alone the p2 direction joins it (one less)."""
    x, u = np.array([6e-3, -6e-3, -0.02, -0.02]), 0.05
    pos = np.eye(4)[:2]
    assert point_observability(_design(PARAMETER_NAMES, H=pos), x, u)[0] == 11 - 5
    assert point_observability(_design(PARAMETER_NAMES, H=np.eye(4)[:1]), x, u)[0] == 11 - 6
    assert point_observability(_design(("vf",), H=pos), x, u)[0] == 5
    assert point_observability(_design(("a1", "vf"), H=pos), x, u)[0] == 6
    assert point_observability(_design(("a1", "alpha1"), H=pos), x, u)[0] == 5


def test_a_steady_maneuver_identifies_two_combinations_and_warns():
    d = _design(PARAMETER_NAMES, H=np.eye(4)[:2], accel=(0.0, 0.0))
    f = 12e-3
    g = f ** -4
    # steady motion: both robots at the same velocity w with zero acceleration
    Mx = np.array([[d.a[0], -d.alpha[0]], [d.a[1], -d.alpha[1]]])
    w, u = np.linalg.solve(Mx, [-d.e[0] * g, d.e[1] * g])
    t = np.arange(400) * 1e-3
    x_ref = np.stack([5e-3 + w * t, 5e-3 - f + w * t, np.full_like(t, w), np.full_like(t, w)], 1)
    ident = identifiability(d, t, x_ref, np.full(t.size, u))
    assert ident.fisher_rank == 2
    assert not ident.identifiable.all()
    assert ident.warnings and "does not identify" in ident.warnings[0]


def test_sim1_reference_identifies_drag_and_sensitivities_within_1_percent():
    sc = load_scenario(SIM1).with_simulation(duration=0.5, stats_window=(0.0, 0.5))
    plan = prepare_loop(sc, kind="adaptive")
    info = {p["name"]: p for p in plan.estimator.identifiability["parameters"]}
    for name in ("a1", "a2", "alpha1", "alpha2"):
        assert info[name]["identifiable"]
        assert info[name]["time_to_target"] is not None and info[name]["time_to_target"] < 0.5
        assert info[name]["final_crlb"] <= info[name]["final_std"]  # Q only adds uncertainty


def test_parameter_prior_matches_the_monte_carlo_draws():
    sc = load_scenario(SIM1)
    cov = parameter_prior(sc, spread=0.05, names=PARAMETER_NAMES[:6], vf_std=1e-2)
    inp = draw_runs(sc, 3000, 0.05, seed=2)
    c = sc.coefficients
    logs = np.log(np.hstack([inp.a / np.array(c.a), inp.alpha / np.array(c.alpha),
                             inp.e / np.array(c.e)]))
    emp = np.cov(logs.T)
    sd, esd = np.sqrt(np.diag(cov)), np.sqrt(np.diag(emp))
    # tau_2 = 0.97 is clipped at 1 by the study (a quarter of the draws): the first-order
    # prior of alpha2 is then conservative; every other std within the sampling error
    keep = [0, 1, 2, 4, 5]
    np.testing.assert_allclose(sd[keep], esd[keep], rtol=0.05)
    assert esd[3] < sd[3]
    corr, ecorr = cov / np.outer(sd, sd), emp / np.outer(esd, esd)
    assert np.max(np.abs((corr - ecorr)[np.ix_(keep, keep)])) < 0.06


def test_replan_offset_solves_the_force_balance():
    d = _design(PARAMETER_NAMES)
    x_ref, u0 = np.array([6e-3, -6e-3, -0.023, -0.023]), 0.05
    th = np.array([[0.04, -0.03, 0.02, 0.05, -0.06, 0.03, 5.0], [0.0] * 7])
    du, delta = replan_offset(th, d, x_ref, u0)
    assert du[1] == 0.0 and delta[1] == 0.0
    a, al, e, vf = coefficients_of(th, d)
    f = x_ref[0] - x_ref[1]
    for i, s in enumerate((-1.0, 1.0)):
        nominal = -d.a[i] * x_ref[2 + i] + s * d.e[i] * f**-4 + d.alpha[i] * u0
        moved = (-a[0, i] * (x_ref[2 + i] - vf[0]) + s * e[0, i] * (f + delta[0]) ** -4
                 + al[0, i] * (u0 + du[0]))
        assert moved == pytest.approx(nominal, rel=1e-10, abs=1e-12)


def _short_sim1(duration=0.3, extra=""):
    text = SIM1.read_text().replace("duration = 5.0", f"duration = {duration}").replace(
        "stats_window = [3.0, 5.0]", f"stats_window = [0.0, {duration}]")
    return scenario_from_text(text.replace("[controller]\n", "[controller]\n" + extra))


def test_adaptive_on_the_exact_model_reduces_to_tvlqr():
    sc = _short_sim1(extra="adapt_spread = 1e-9\nadapt_vf_std = 1e-15\n")
    ad, tv = prepare_loop(sc, kind="adaptive"), prepare_loop(sc, kind="tvlqr")
    np.testing.assert_array_equal(ad.K, tv.K)
    np.testing.assert_array_equal(ad.feedforward, tv.feedforward)
    # the control law itself: theta = 0 gives the tvlqr command bit for bit
    est = AugmentedEKF(ad.estimator.design)
    est.start(3)
    ctl, ref = AdaptiveController(ad, est), GainScheduleController(tv.feedforward, tv.x_ref,
                                                                   tv.K)
    ctl.start(3)
    ref.start(3)
    x = [tv.x_ref[7, i] + np.array([1e-4, -2e-4, 3e-4]) * (i + 1) for i in range(4)]
    np.testing.assert_array_equal(ctl.command(7, x), ref.command(7, x))
    # an estimate with no admissible force balance never gives a non-finite input
    est.z[1, 4:] = [0.0, 0.0, -1.9, 0.0, 1.9, 1.9, 900.0]
    assert np.all(np.isfinite(ctl.command(7, x)))
    # the loop: from the reference start, noise-free, the runs differ only by what the
    # filter's exponential-Euler prediction misses of the ETDRK4 plant (~1e-10 m/s a step)
    x0 = tv.x_ref[0][None]
    zero = np.zeros((1, tv.t.size, 4))
    a = simulate_batch(ad, sc.coefficients, x0, zero, engine="vector")
    b = simulate_batch(tv, sc.coefficients, x0, zero, engine="vector")
    assert a["status"] == ["completed"]
    dx = np.max(np.abs(a["x"][0, :, :2] - b["x"][0, :, :2]))
    assert dx < 1e-7  # 0.1 um, a thousandth of the measurement noise
    assert np.max(np.abs(a["u"] - b["u"])) < 1e-4 * np.max(np.abs(b["u"]))


def test_adaptive_learns_a_perturbed_plant_and_vf():
    sc = _short_sim1(duration=1.0)
    plan = prepare_loop(sc, kind="adaptive")
    c = sc.coefficients
    true = {"a": np.array(c.a) * [1.06, 0.96], "alpha": np.array(c.alpha) * [0.97, 1.04],
            "e": np.array(c.e)}
    est = AugmentedEKF(plan.estimator.design)
    ctl = AdaptiveController(plan, est)
    rng = np.random.default_rng(0)
    noise = rng.standard_normal((1, plan.t.size, 4)) * 1e-4
    out = simulate_batch(plan, true, np.asarray(sc.simulation.x0)[None], noise, vf=3e-3,
                         estimator=est, controller=ctl, measurement=np.eye(4))
    assert out["status"] == ["completed"]
    th = est.theta[0]
    np.testing.assert_allclose(th[:4], np.log([1.06, 0.96, 0.97, 1.04]), atol=0.01)
    assert th[6] * VF_UNIT == pytest.approx(3e-3, abs=3e-4)


def test_a_divergent_estimate_stops_the_run_and_keeps_the_data():
    """A 5 m/s velocity outlier at sample 100 throws run 1's estimate beyond its bounds: the
    kernel stops that run there (its samples kept), run 0 goes on."""
    sc = _short_sim1()
    plan = prepare_loop(sc, kind="adaptive")
    noise = np.zeros((2, plan.t.size, 4))
    noise[1, 100, 2:] = [5.0, -5.0]
    est = AugmentedEKF(plan.estimator.design)
    out = simulate_batch(plan, sc.coefficients, np.tile(plan.x_ref[0], (2, 1)), noise,
                         estimator=est, controller=AdaptiveController(plan, est),
                         measurement=np.eye(4))
    assert out["status"][0] == "completed"
    assert out["status"][1].startswith("estimator diverged at t = 0.1 s")
    assert out["alive_until"][1] == 100
    assert np.all(np.isfinite(out["x"][1, :100])) and np.all(np.isnan(out["x"][1, 100:]))
    assert 1 in est.diverged and "beyond its bound" in est.diverged[1]
    assert 0 not in est.diverged


def test_simulate_cli_adaptive_json(tmp_path, capsys):
    path = tmp_path / "short.toml"
    path.write_text(SIM1.read_text().replace("duration = 5.0", "duration = 0.4").replace(
        "stats_window = [3.0, 5.0]", "stats_window = [0.0, 0.4]"))
    code = main(["simulate", str(path), "--controller", "adaptive", "--measure", "positions",
                 "--json"])
    s = json.loads(capsys.readouterr().out)
    assert s["controller"] == "adaptive" and s["measure"] == "positions"
    assert code == {"converged": 0, "not converged": 3, "diverged": 3}[s["verdict"]]
    assert set(s["learned"]) >= {"a1", "a2", "alpha1", "alpha2", "vf"}


def test_montecarlo_cli_adaptive_keeps_its_keys(tmp_path, capsys):
    path = tmp_path / "short.toml"
    path.write_text(SIM1.read_text().replace("duration = 5.0", "duration = 0.3").replace(
        "stats_window = [3.0, 5.0]", "stats_window = [0.0, 0.3]"))
    main(["montecarlo", str(path), "--controller", "adaptive", "--runs", "2", "--spread",
          "0.02", "--json"])
    s = json.loads(capsys.readouterr().out)
    assert s["controller"] == "adaptive" and s["runs"] == 2
    assert {"success_rate", "n_success", "n_contact", "success_rule"} <= set(s)
    assert any(n.startswith("adaptive: augmented EKF") for n in s["notes"])


@pytest.mark.parametrize("line, key", [("adapt = ['a1', 'zz']", "controller.adapt"),
                                       ("adapt_spread = 0", "controller.adapt_spread"),
                                       ("adapt_schedule = 3", "controller.adapt_schedule")])
def test_bad_adaptive_keys_name_the_key(line, key):
    with pytest.raises(InputError) as exc:
        _short_sim1(extra=line + "\n")
    assert exc.value.key == key


def test_robustness_report_script(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "robustness_report", ROOT / "analysis" / "robustness_report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = mod.main(["--quick", "--runs", "2", "--out", str(tmp_path)])["sim1"]
    rates = {r["controller"]: r["success_rate"] for r in res["spread"]}
    assert set(rates) == {"tracking floor", "adaptive", "tvlqr"}
    assert all(0.0 <= v <= 1.0 for v in rates.values())
    assert set(res["identification"]["time_to_1pct"]) == set(PARAMETER_NAMES)
    text = (tmp_path / "summary.md").read_text()
    assert "| adaptive |" in text and "Fisher information rank" in text
    for png in ("success_sim1.png", "identification_sim1.png", "vf_sim1.png"):
        assert (tmp_path / png).exists()
    assert json.loads((tmp_path / "results_sim1.json").read_text())["runs"] == 2


def test_simulate_adaptive_shows_what_it_learned():
    """Issue 20: the adaptive run reports each learned parameter against the truth; the figures
    are those of the filter that ran (replayed on the run's measurements: same theta)."""
    from lti_microbots.reports.closed_loop import simulation_notes
    from lti_microbots.studies.closed_loop import run_closed_loop

    sc = _short_sim1(duration=0.5)
    run = run_closed_loop(sc, controller="adaptive", vf=3e-3)
    learned = run.result.extra["learned"]
    design = run.plan.estimator.design
    assert list(learned) == list(design.names) and "vf" in learned
    # the filter of the run, driven by the kernel itself on the same noise
    plan = run.plan
    est = AugmentedEKF(design)
    ctl = AdaptiveController(plan, est)
    H = plan.estimator.H
    noise = (np.random.default_rng(sc.simulation.seed).standard_normal((plan.t.size, H.shape[0]))
             * np.asarray(plan.estimator.std))[None]
    simulate_batch(plan, sc.coefficients, np.asarray(sc.simulation.x0)[None], noise, vf=3e-3,
                   estimator=est, controller=ctl, measurement=H)
    assert learned["vf"]["estimate"] == pytest.approx(est.theta[0][-1] * VF_UNIT, rel=1e-9)
    assert learned["vf"]["error"] == pytest.approx(learned["vf"]["estimate"] - 3e-3)
    notes = simulation_notes(run)
    assert "learned by the adaptive filter" in notes and "  vf: " in notes
