"""Controllers, estimators and the linearized sampled loop, by independent routes.

Integral action against a hand-kept integral; the linear Kalman estimator
against filterpy; the Kalman schedule against a hand-written recursion; the
tvlqr gains against control.dlqr; closed_loop_matrices against the real
controller/estimator objects driven on a linear plant, and against the
nonlinear loop from a tiny offset; the Lyapunov exponents of the sampled loop.
"""

from types import SimpleNamespace

import control
import numpy as np
import pytest
import scipy.linalg
from filterpy.kalman import KalmanFilter
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from lti_microbots.controllers.schedule import (
    COMMON_MODE,
    GainScheduleController,
    reference_model,
    tvlqr_gains,
)
from lti_microbots.engine.kernel import ETDStepper, run_loop
from lti_microbots.engine.simulation import (
    closed_loop_matrices,
    loop_controller,
    prepare_loop,
    sampled_loop_exponents,
    simulate_batch,
)
from lti_microbots.estimation.filter_design import design_filter
from lti_microbots.estimation.kalman import KalmanEstimator, SingleRunEstimator, kalman_gains
from lti_microbots.ltv.lqr import kalman_schedule
from lti_microbots.model.plant import dynamics, jacobian_state
from lti_microbots.model.stepping import FEW_RUNS
from lti_microbots.scenario.load import load_scenario


def feedforward(plan):
    """The held feedforward of the plan's law u_k = u_ff,k + K_k (x_k - x_r,k) (u_r without one)."""
    return getattr(plan, "feedforward", plan.u_ref)


def short(name, duration=0.2, **ctl):
    s = load_scenario(name).with_simulation(duration=duration, stats_window=(0.0, duration))
    return s.with_controller(**ctl) if ctl else s


@pytest.fixture(scope="module")
def ref1():
    """The sim1 reference over 0.3 s (planned once, shared by the sim1 plans below)."""
    return prepare_loop(short("sim1", 0.3)).reference


@pytest.fixture(scope="module")
def ref2():
    return prepare_loop(short("sim2", 0.1)).reference


def plan_of(ref1, ref2, name, kind, integral=False, measure=None, duration=None):
    ref = {"sim1": ref1, "sim2": ref2}[name]
    s = short(name, duration or ref.duration)
    if kind != "backstepping":
        s = s.with_controller(kind=kind, integral=integral)
    return s, prepare_loop(s, reference=ref, measure=measure)


# ---------------------------------------------------------------------------
# GainScheduleController


@pytest.mark.parametrize("lanes", ["float", "array"])
def test_integral_action_integrates_and_freezes_while_saturated(lanes):
    rng = np.random.default_rng(0)
    N, R, ts = 40, 3, 1e-3
    u_ref = rng.standard_normal(N)
    x_ref = rng.standard_normal((N, 4)) * 1e-3
    K = rng.standard_normal((N, 4)) * 100
    K_int = rng.standard_normal(N) * 1e3
    c = rng.standard_normal(4)
    ctl = GainScheduleController(u_ref, x_ref, K, K_int=K_int, int_row=c, sample_time=ts)
    runs = 1 if lanes == "float" else R
    ctl.start(runs)
    xi = np.zeros(runs)
    sat = rng.random((N, runs)) < 0.3
    for k in range(N):
        x = x_ref[k] + rng.standard_normal((runs, 4)) * 1e-3
        lanes_k = (tuple(float(v) for v in x[0]) if lanes == "float"
                   else tuple(np.ascontiguousarray(x[:, i]) for i in range(4)))
        u = ctl.command(k, lanes_k)
        d = x - x_ref[k]
        want = u_ref[k] + d @ K[k] + K_int[k] * xi
        assert_allclose(np.atleast_1d(u), want, rtol=1e-13, atol=1e-13)
        s_k = bool(sat[k, 0]) if lanes == "float" else sat[k]
        ctl.applied(k, u, s_k)
        xi = np.where(sat[k], xi, xi + ts * d @ c)
        assert_allclose(np.atleast_1d(ctl.xi), xi, rtol=1e-13, atol=1e-18)
    assert sat.any() and (~sat).any()
    ctl.start(runs)
    assert ctl.xi == 0.0


def test_gain_schedule_without_integral_ignores_applied():
    ctl = GainScheduleController([0.1, 0.2], np.zeros((2, 4)), np.ones((2, 4)))
    ctl.start(1)
    assert ctl.command(1, (1.0, 2.0, 3.0, 4.0)) == pytest.approx(10.2, rel=1e-15)
    ctl.applied(1, 10.2, False)
    assert ctl.xi == 0.0
    with pytest.raises(ValueError, match="int_row"):
        GainScheduleController([0.0], np.zeros((1, 4)), np.ones((1, 4)), K_int=[1.0])


def test_integral_in_the_loop_follows_the_recorded_samples(ref1, ref2):
    """tvlqr + integral on sim1 (saturated early on, free later): u_cmd_k rebuilt from the
    recorded x_hat and saturation flags with a hand-kept integral."""
    s, plan = plan_of(ref1, ref2, "sim1", "tvlqr", integral=True)
    assert plan.K_int is not None
    assert_allclose(plan.int_row, COMMON_MODE, rtol=0, atol=0)
    n = plan.t.size
    noise = np.random.default_rng(3).standard_normal((1, n, 4)) * 1e-4
    out = simulate_batch(plan, s.coefficients, np.asarray(s.simulation.x0)[None], noise,
                         contact_distance=s.coefficients.contact_distance)
    xh, sat, ucmd = out["x_meas"][0], out["saturated"][0], out["u_cmd"][0]
    assert 0 < sat.sum() < n - 10
    xi, want = 0.0, []
    for k in range(n):
        d = xh[k] - plan.x_ref[k]
        want.append(feedforward(plan)[k] + d @ plan.K[k] + plan.K_int[k] * xi)
        if not sat[k]:
            xi += plan.sample_time * (0.5 * d[0] + 0.5 * d[1])
    assert_allclose(ucmd, want, rtol=1e-12, atol=1e-14)


# ---------------------------------------------------------------------------
# Kalman: schedule and estimator


@pytest.fixture(scope="module", params=["positions", "full"])
def lqg(request, ref1):
    s = short("sim1", 0.3, kind="lqg")
    plan = prepare_loop(s, reference=ref1, measure=request.param)
    design = design_filter(s, plan, measure=request.param)
    sampled = reference_model(plan.reference, plan.t, accel=True)
    return s, plan, design, sampled


def test_kalman_gains_equal_a_hand_written_filter(lqg):
    s, plan, design, sampled = lqg
    H, Rv = design.measurement.H, np.diag(np.square(design.measurement.std))
    Qd = np.einsum("kiq,q,kjq->kij", sampled.Gamma_w, np.square(design.accel_std),
                   sampled.Gamma_w)
    P = np.diag(np.square(design.initial_std))
    L_hand = []
    for k in range(plan.t.size):  # textbook order: update with y_k, then predict
        S = H @ P @ H.T + Rv
        L = P @ H.T @ np.linalg.inv(S)
        L_hand.append(L)
        P = (np.eye(4) - L @ H) @ P
        if k < plan.t.size - 1:
            P = sampled.Phi[k] @ P @ sampled.Phi[k].T + Qd[k]
    L_hand = np.array(L_hand)
    ks = kalman_gains(sampled, H, Rv, accel_std=design.accel_std, initial_std=design.initial_std)
    by_schedule = kalman_schedule(sampled.Phi, H, Qd, Rv, np.diag(np.square(design.initial_std)))
    for L in (ks.L, by_schedule.L, plan.estimator.L):
        assert_allclose(L, L_hand, rtol=1e-8, atol=1e-10 * np.abs(L_hand).max())
    assert_allclose(plan.estimator.H, H, rtol=0, atol=0)


def test_linear_kalman_estimator_equals_filterpy(lqg):
    s, plan, design, sampled = lqg
    H, Rv = design.measurement.H, np.diag(np.square(design.measurement.std))
    Qd = np.einsum("kiq,q,kjq->kij", sampled.Gamma_w, np.square(design.accel_std),
                   sampled.Gamma_w)
    e = plan.estimator
    u_ff = feedforward(plan)
    est = KalmanEstimator(plan.x_ref, u_ff, e.Phi, e.Gamma, e.L, H, e.x_prior)
    rng = np.random.default_rng(7)
    n, R, p = plan.t.size, 3, H.shape[0]
    est.start(R)
    kfs = []
    for _ in range(R):
        kf = KalmanFilter(dim_x=4, dim_z=p, dim_u=1)
        kf.x = np.asarray(e.x_prior, float) - plan.x_ref[0]
        kf.P = np.diag(np.square(design.initial_std))
        kfs.append(kf)
    d = 1e-4 * rng.standard_normal((R, 4))
    worst = 0.0
    for k in range(n):
        y = (plan.x_ref[k] + d) @ H.T + rng.standard_normal((R, p)) * design.measurement.std
        got = est.update(k, y) - plan.x_ref[k]
        u = u_ff[k] + 0.01 * rng.standard_normal(R)
        for r, kf in enumerate(kfs):
            kf.update(y[r] - H @ plan.x_ref[k], R=Rv, H=H)
            scale = np.array([1e-3, 1e-3, 1e-2, 1e-2])
            worst = max(worst, np.max(np.abs(got[r] - kf.x) / scale))
            if k < n - 1:
                kf.predict(u=np.array([u[r] - u_ff[k]]), B=e.Gamma[k][:, None],
                           F=e.Phi[k], Q=Qd[k])
        if k < n - 1:
            est.predict(k, u)
            d = d @ sampled.Phi[k].T + 1e-5 * rng.standard_normal((R, 4))
    assert worst < 1e-10


def test_nonlinear_prediction_is_the_held_input_flow(lqg):
    s, plan, design, sampled = lqg
    e = plan.estimator
    c = s.coefficients
    ts = plan.sample_time
    est = KalmanEstimator(plan.x_ref, plan.u_ref, e.Phi, e.Gamma, e.L, e.H,
                          e.x_prior, stepper=ETDStepper(c, ts / 4), substeps=4)
    R = 3
    est.start(R)
    rng = np.random.default_rng(12)
    for k in (0, 100, 250):
        est.e = 2e-4 * rng.standard_normal((R, 4))
        x = plan.x_ref[k] + est.e
        u = plan.u_ref[k] + 0.02 * rng.standard_normal(R)
        est.predict(k, u)
        for r in range(R):
            want = solve_ivp(lambda t, y, ur=u[r]: dynamics(t, y, ur, c), (0.0, ts), x[r],
                             method="DOP853", rtol=1e-13, atol=1e-18).y[:, -1]
            assert_allclose(est.e[r, :2], want[:2] - plan.x_ref[k + 1, :2], rtol=0,
                            atol=1e-12)
            assert_allclose(est.e[r, 2:], want[2:] - plan.x_ref[k + 1, 2:], rtol=0,
                            atol=1e-10)
    est.reset(np.array([True, False, True]))
    assert_allclose(est.e[[0, 2]], np.tile(est.e0, (2, 1)), rtol=0, atol=0)


@pytest.mark.parametrize("R", [1, 3, FEW_RUNS])
def test_prediction_of_a_few_runs_on_float_lanes_equals_array_lanes(lqg, R):
    """Up to FEW_RUNS runs the filter predicts run by run on float lanes: bit for bit
    what array lanes give (the runs padded past FEW_RUNS take the array lanes)."""
    s, plan, design, sampled = lqg
    e = plan.estimator
    stepper = ETDStepper(s.coefficients, plan.sample_time / 4)
    few = KalmanEstimator(plan.x_ref, plan.u_ref, e.Phi, e.Gamma, e.L, e.H, e.x_prior,
                          stepper=stepper, substeps=4)
    many = KalmanEstimator(plan.x_ref, plan.u_ref, e.Phi, e.Gamma, e.L, e.H, e.x_prior,
                           stepper=stepper, substeps=4)
    pad = FEW_RUNS + 5
    few.start(R)
    many.start(pad)
    rng = np.random.default_rng(R)
    for k in (0, 100, 250):
        err = 2e-4 * rng.standard_normal((pad, 4))
        u = plan.u_ref[k] + 0.02 * rng.standard_normal(pad)
        few.e, many.e = err[:R].copy(), err.copy()
        few.predict(k, u[:R])
        many.predict(k, u)
        np.testing.assert_array_equal(few.e, many.e[:R])


def test_single_run_estimator_adapter():
    calls = []

    class OneRun:
        def update(self, k, t, y):
            calls.append(("update", k, t, tuple(y)))
            return np.r_[y, 0.0, 0.0]

        def predict(self, k, u):
            calls.append(("predict", k, u))

    est = SingleRunEstimator(OneRun(), [0.0, 0.5])
    est.start(1)
    with pytest.raises(ValueError, match="R = 1"):
        est.start(2)
    out = est.update(1, np.array([[1.0, 2.0]]))
    assert out.shape == (1, 4) and out[0].tolist() == [1.0, 2.0, 0.0, 0.0]
    est.predict(1, np.array([0.3]))
    assert calls == [("update", 1, 0.5, (1.0, 2.0)), ("predict", 1, 0.3)]


# ---------------------------------------------------------------------------
# the design along the reference


def test_tvlqr_and_lqg_share_one_discretization_and_one_riccati_recursion(ref1):
    """One reference on one grid: one SampledLTV (Gamma_w always there), whatever
    ``accel`` says; tvlqr_gains solved once per model and weights, each caller getting
    its own arrays, equal to a fresh recursion bit for bit."""
    from lti_microbots.controllers.schedule import _tvlqr_gains

    t = np.linspace(0.0, 0.12, 13)
    sm = reference_model(ref1, t)
    assert reference_model(ref1, t, accel=True) is sm
    assert sm.Gamma_w.shape == (12, 4, 2)
    assert reference_model(ref1, t[:-1]) is not sm  # another grid
    w = dict(position_scale=1e-3, velocity_scale=1e-2, input_scale=0.2, integral_scale=1e-3)
    K1, Ki1 = tvlqr_gains(sm, **w)
    K1[:] = 0.0  # the caller's own copy
    K2, Ki2 = tvlqr_gains(sm, **w)
    K3, Ki3 = _tvlqr_gains(sm, 1e-3, 1e-2, 0.2, 1e-3, None, "dare")
    np.testing.assert_array_equal(K2, K3)
    np.testing.assert_array_equal(Ki2, Ki3)
    assert np.any(K2 != 0.0)
    K4, _ = tvlqr_gains(sm, **{**w, "input_scale": 0.1})  # other weights: other gains
    assert np.max(np.abs(K4 - K2)) > 1e-3 * np.max(np.abs(K2))


def test_reference_model_is_the_flow_jacobian_along_the_reference(ref1):
    """Phi_k, Gamma_k: finite differences of the nonlinear flow of (6) with u_r(t) along
    the reference (not frozen A), by solve_ivp."""
    t = np.linspace(0.0, 0.12, 13)
    sm = reference_model(ref1, t)
    c = ref1.coefficients
    x_ref = ref1.state(t)
    scale = np.array([1e-3, 1e-3, 1e-2, 1e-2])
    rtol = 1e-13

    def flow(k, x0, du=0.0):
        # the exact u_r(t) inside the periods (not held): an interpolant of it would put
        # knots (kinks in its higher derivatives) inside every period, and DOP853 at this
        # rtol across them makes the finite differences noisy (4e-5 instead of 1e-10)
        def rhs(tt, y):
            return dynamics(tt, y, float(ref1.input(np.array([tt]))[0]) + du, c)

        return solve_ivp(rhs, (t[k], t[k + 1]), x0, method="DOP853", rtol=rtol,
                         atol=1e-17).y[:, -1]

    def central(k, h):
        """Central differences in the scaled state z = x / scale, step h (in z)."""
        e = h * scale
        return np.column_stack([(flow(k, x_ref[k] + e[j] * np.eye(4)[j])
                                 - flow(k, x_ref[k] - e[j] * np.eye(4)[j])) / (2 * e[j])
                                for j in range(4)])

    phys = scale[None, :] / scale[:, None]  # entries in physical units (1 mm ~ 10 mm/s)
    for k in (0, 11):
        base = flow(k, x_ref[k])
        assert_allclose(base / scale, x_ref[k + 1] / scale, rtol=0, atol=1e-7)  # the reference
        # the tolerance follows from the two errors of a central difference of step h:
        # truncation ~ C h^2, estimated from h and 2h (Phi(2h) - Phi(h) = 3 C h^2), and the
        # solver's noise, each flow within ~rtol of |z|, so <= rtol max|z| / h in a
        # difference; twice their sum (measured here: 2e-10 against a tolerance 1e-8..2e-8)
        h = 1e-4
        Phi, Phi2 = central(k, h), central(k, 2 * h)
        truncation = np.max(np.abs((Phi2 - Phi) * phys)) / 3
        noise = rtol * np.max(np.abs(x_ref[k:k + 2] / scale)) / h
        tol = 2 * (truncation + noise)
        assert tol < 1e-6  # small against the 1e-3 the frozen A would be off: it can fail
        assert_allclose(sm.Phi[k] * phys, Phi * phys, rtol=0, atol=tol)
        # A frozen at t_k would be 1e-3..1e-2 off here: the test sees the difference
        frozen = scipy.linalg.expm(jacobian_state(x_ref[k], c) * (t[k + 1] - t[k]))
        assert np.max(np.abs((frozen - Phi) * phys)) > 1e-3
        du = 1e-3
        Gam = (flow(k, x_ref[k], du) - flow(k, x_ref[k], -du)) / (2 * du)
        assert_allclose(sm.Gamma[k, :, 0] / scale, Gam / scale, rtol=0,
                        atol=1e-7 * np.abs(Gam / scale).max())


def frozen_system(name, t_freeze, ts):
    """A, B of (8) frozen at x_r(t_freeze) (from plant.jacobian_state) and their ZOH."""
    s = load_scenario(name)
    ref = prepare_loop(short(name, 0.05)).reference
    c = s.coefficients
    A = jacobian_state(ref.state(np.array([t_freeze]))[0], c)
    B = np.array([0.0, 0.0, c.alpha[0], c.alpha[1]])
    aug = np.zeros((5, 5))
    aug[:4, :4], aug[:4, 4] = A, B
    ex = scipy.linalg.expm(aug * ts)
    return ex[:4, :4], ex[:4, 4:], s.controller


def kleinman_step(A, B, Q, R, K, P_near):
    """One Newton (Kleinman) step of the DARE from the stabilising gain K (u = -K x).

    Policy evaluation P_K = Fc' P_K Fc + Q + K' R K (Fc = A - B K), solved exactly by
    Kronecker (n <= 5) in correction form around P_near (so its rounding is relative to the
    small correction), then K+ = (R + B' P_K B)^-1 B' P_K A. Newton converges quadratically:
    |K+ - K*| = O(|K - K*|^2), so |K - K+| is K's own first-order error.
    """
    n = A.shape[0]
    Fc = A - B @ K
    rhs = Fc.T @ P_near @ Fc + Q + K.T @ R @ K - P_near
    X = np.linalg.solve(np.eye(n * n) - np.kron(Fc.T, Fc.T), rhs.ravel()).reshape(n, n)
    P = P_near + 0.5 * (X + X.T)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def gain_condition(A, B, Q, R, K, P):
    """Relative condition number kappa of the stationary LQR gain K of (A, B, Q, R)
    (u = -K x, P the DARE solution) under normwise relative perturbations of the data.

    Linearising the DARE at (P, K), Fc = A - B K, M = R + B' P B: a perturbation moves the
    residual by r = Fc' P dA + dA' P Fc - Fc' P dB K - K' dB' P Fc + dQ + K' dR K, so
    dP = L^-1(r) with L: X -> X - Fc' X Fc (the DARE's Lyapunov operator, inverted exactly by
    Kronecker for n <= 5), and dK = J r + M^-1 (dB' P Fc + B' P (dA - dB K) - dR K) with
    J: E -> M^-1 B' L^-1(E) Fc. Per unit relative perturbation of each of A, B, Q, R,
    ||r|| <= 2 ||P Fc|| (||A|| + ||B|| ||K||) + ||Q|| + ||R|| ||K||^2.
    """
    nrm = lambda X: np.linalg.norm(X, 2)  # noqa: E731
    n = A.shape[0]
    Fc = A - B @ K
    Linv = np.linalg.inv(np.eye(n * n) - np.kron(Fc.T, Fc.T))  # row-major vec
    M = R + B.T @ P @ B
    J = np.kron(np.linalg.solve(M, B.T), Fc.T) @ Linv
    r = 2 * nrm(P @ Fc) * (nrm(A) + nrm(B) * nrm(K)) + nrm(Q) + nrm(R) * nrm(K) ** 2
    direct = nrm(np.linalg.inv(M)) * (nrm(B) * nrm(P @ Fc) + nrm(R) * nrm(K)
                                      + nrm(B.T @ P) * (nrm(A) + nrm(B) * nrm(K)))
    return (nrm(J) * r + direct) / nrm(K)


def assert_same_stationary_gain(A, B, Q, R, K_ours, K_dlqr, P_dlqr, scale, steps):
    """K_ours (our recursion, ``steps`` backward steps after its terminal P_N) and K_dlqr
    (u = -K x, shape (1, n)) are the stationary gain of (A, B, Q, R) to what the DARE allows
    (issue 23), in scaled units z = x / scale (Q -> I, gains in input per unit scale).

    Not a fixed rtol: both routes start from a Schur-method DARE solution (scipy's, inside
    control.dlqr without slycot, and our terminal P_N), whose error on an ill-conditioned
    DARE is not bounded by eps x condition (the basis of its invariant subspace is
    ill-conditioned too): on sim2 it is up to 4 n eps kappa under last-bit changes of the
    data, and on sim2 + integral the gain moves by 3e-6 relative when R changes in its last
    bit (lqr_weights' 0.2**-2 is 25 - 3.6e-15). Our recursion contracts P_N's error only
    by rho(Fc)^(2 steps) (0.91 on sim2), so it keeps that error. Hence, by norms:

    * each route's own error e = |K - K+| (one Kleinman step, first order), measured;
    * a refined gain K+ is K* to n eps kappa (kappa: gain_condition, through the exact
      Kronecker L^-1; the step is a backward-stable solve; its second-order remainder,
      ~ 15 e^2 here, is far below), so the two refined gains agree to 2 n eps kappa: both
      routes solve this DARE (a route off by d leaves its refined gain off by ~ d^2);
    * the claim |K_ours - K_dlqr| <= e_ours + e_dlqr + 2 n eps kappa, with that bound small
      (< 1e-3 relative): a gain wrong by more fails.
    """
    n, eps = A.shape[0], np.finfo(float).eps
    D = np.outer(scale, scale)
    As, Bs = A * scale[None, :] / scale[:, None], B / scale[:, None]
    Qs, Ps = Q * D, 0.5 * (P_dlqr + P_dlqr.T) * D
    Ko, Kd = K_ours * scale, K_dlqr * scale
    Ko1, Kd1 = (kleinman_step(As, Bs, Qs, R, k, Ps) for k in (Ko, Kd))
    size = np.linalg.norm(Kd1, 2)
    e_o, e_d = (np.linalg.norm(k - k1, 2) / size for k, k1 in ((Ko, Ko1), (Kd, Kd1)))
    floor = n * eps * gain_condition(As, Bs, Qs, R, Kd1, Ps)
    rho = np.max(np.abs(np.linalg.eigvals(As - Bs @ Kd1)))
    info = dict(e_ours=e_o, e_dlqr=e_d, floor=floor, contraction=rho ** (2 * steps))
    assert e_o + e_d + 2 * floor < 1e-3, info  # the bound is small: the test can fail
    assert np.linalg.norm(Ko1 - Kd1, 2) / size <= 2 * floor, info
    assert np.linalg.norm(Ko - Kd, 2) / size <= e_o + e_d + 2 * floor, info


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_tvlqr_gains_on_a_constant_system_are_minus_dlqr(name):
    ts, N = 1e-3, 300
    Phi, Gam, ctl = frozen_system(name, 0.02, ts)
    sampled = SimpleNamespace(t=np.arange(N + 1) * ts, Phi=np.broadcast_to(Phi, (N, 4, 4)),
                              Gamma=np.broadcast_to(Gam, (N, 4, 1)))
    scales = dict(position_scale=1e-3, velocity_scale=1e-2, input_scale=0.2)
    K, K_int = tvlqr_gains(sampled, **scales)
    assert K_int is None and K.shape == (N + 1, 4)
    Q, R = np.diag([1e6, 1e6, 1e4, 1e4]), np.array([[25.0]])
    Kd, Pd, _ = control.dlqr(Phi, Gam, Q, R)
    # sim2's gap mode is barely controllable (chi3 = 0, a closed-loop eigenvalue 0.99985):
    # the tolerance is the one the DARE allows, measured (assert_same_stationary_gain)
    sc = np.array([1e-3, 1e-3, 1e-2, 1e-2])
    for k in (0, N // 2):  # far from the horizon's end
        assert_same_stationary_gain(Phi, Gam, Q, R, -K[k:k + 1], Kd, Pd, sc, N - 1 - k)
    assert_allclose(K[-1], K[-2], rtol=0, atol=0)
    assert np.max(np.abs(np.linalg.eigvals(Phi + Gam @ K[:1]))) < 1

    # integral action on the mean position: the augmented system, by hand
    K, K_int = tvlqr_gains(sampled, integral_scale=2e-3, **scales)
    Pa = np.zeros((5, 5))
    Pa[:4, :4], Pa[4, :4], Pa[4, 4] = Phi, ts * COMMON_MODE, 1.0
    Ga = np.vstack([Gam, [[0.0]]])
    Qa = np.diag([1e6, 1e6, 1e4, 1e4, 0.25e6])
    Ka, Pka, _ = control.dlqr(Pa, Ga, Qa, R)
    assert_same_stationary_gain(Pa, Ga, Qa, R, -np.r_[K[0], K_int[0]][None], Ka, Pka,
                                np.r_[sc, 2e-3], N - 1)
    assert K_int[0] != 0.0
    closed = Pa + Ga @ np.r_[K[0], K_int[0]][None]
    assert np.max(np.abs(np.linalg.eigvals(closed))) < 1 - 1e-6


# ---------------------------------------------------------------------------
# the linearized sampled loop


LINEAR_CASES = [("sim1", "backstepping", False, None), ("sim1", "tvlqr", False, None),
                ("sim1", "tvlqr", True, None), ("sim1", "lqg", False, "positions"),
                ("sim1", "lqg", True, "positions"), ("sim2", "tvlqr", True, None),
                ("sim2", "lqg", False, "full")]


def _linear_estimator(plan):
    e = plan.estimator
    return KalmanEstimator(plan.x_ref, feedforward(plan), e.Phi, e.Gamma, e.L, e.H,
                           e.x_prior)


@pytest.mark.parametrize("name, kind, integral, measure", LINEAR_CASES)
def test_closed_loop_matrices_equal_the_objects_on_a_linear_plant(ref1, ref2, name, kind,
                                                                  integral, measure):
    """One period of the loop's real controller (and linear Kalman filter) on the linear plant
    d' = Phi d + Gamma (u - u_ff), from every basis vector of z = (d, xi, e): column j of M_k."""
    s, plan = plan_of(ref1, ref2, name, kind, integral, measure)
    sm = reference_model(plan.reference, plan.t)
    Phi, Gam = sm.Phi, sm.Gamma
    M = closed_loop_matrices(plan, Phi, Gam)
    nx = M.shape[-1]
    assert nx == 4 + int(integral) + (4 if kind == "lqg" else 0)
    ctl = loop_controller(plan)
    est = _linear_estimator(plan) if kind == "lqg" else None
    j = 4 + int(integral)
    u_ff = feedforward(plan)
    scale = 1e-4  # any size: everything is linear here
    for k in range(0, plan.t.size - 1, 7):
        Z = scale * np.eye(nx)  # runs = columns
        d = Z[:, :4]
        ctl.start(nx)
        if integral:
            ctl.xi = Z[:, 4].copy()
        x = plan.x_ref[k] + d
        if est is not None:
            est.start(nx)
            est.e = Z[:, j:].copy()
            xh = est.update(k, x @ plan.estimator.H.T)
        else:
            xh = x
        u = ctl.command(k, tuple(np.ascontiguousarray(xh[:, i]) for i in range(4)))
        ctl.applied(k, u, np.zeros(nx, bool))
        if est is not None:
            est.predict(k, u)
        new = [d @ Phi[k].T + (u - u_ff[k])[:, None] * Gam[k, :, 0]]
        if integral:
            new.append(np.asarray(ctl.xi)[:, None])
        if est is not None:
            new.append(est.e)
        got = np.column_stack(new).T / scale  # column r = image of basis vector r
        assert_allclose(got, M[k], rtol=1e-10, atol=1e-10 * np.abs(M[k]).max())


# Not backstepping: it holds u_r(t_k), so its noise-free loop from x_r(0) already drifts
# ~0.9 mm off the reference at Ts = 1 ms (O(Ts)) and the linearization along the reference
# is not the one along that run (47 % off at 1 ms, 8 % at 0.2 ms, 4 % at 0.1 ms).
NONLINEAR_CASES = [("sim1", "tvlqr", False, None),
                   ("sim1", "tvlqr", True, None), ("sim1", "lqg", True, "positions"),
                   ("sim2", "tvlqr", False, None)]


@pytest.mark.parametrize("name, kind, integral, measure", NONLINEAR_CASES)
def test_closed_loop_matrices_predict_the_nonlinear_loop(ref1, ref2, name, kind, integral,
                                                         measure):
    """Noise-free nonlinear loop from x_r(0) + 1e-7 m offsets minus the loop from x_r(0): the
    product of closed_loop_matrices applied to the offset, to a few percent."""
    s, plan = plan_of(ref1, ref2, name, kind, integral, measure)
    sm = reference_model(plan.reference, plan.t)
    M = closed_loop_matrices(plan, sm.Phi, sm.Gamma)
    nx = M.shape[-1]
    delta = np.array([[1e-7, -1e-7, 0.0, 0.0], [1e-7, 1e-7, 0.0, 0.0]])
    x0 = np.vstack([plan.x_ref[0], plan.x_ref[0] + delta])
    n = plan.t.size
    p = 4 if plan.estimator is None else plan.estimator.H.shape[0]
    out = simulate_batch(plan, plan.reference.coefficients, x0, np.zeros((3, n, p)))
    assert out["status"] == ["completed"] * 3
    assert not out["saturated"].any()
    diff = out["x"][1:] - out["x"][:1]  # (2, n, 4)
    z = np.zeros((2, nx))
    z[:, :4] = delta
    worst = 0.0
    scale = np.array([1.0, 1.0, 0.1, 0.1])  # m against m/s: 1 mm ~ 10 mm/s
    for k in range(n):
        pred = z[:, :4]
        err = np.max(np.abs(diff[:, k] - pred) * scale) / np.max(np.abs(pred) * scale)
        worst = max(worst, err)
        if k < n - 1:
            z = z @ M[k].T
    assert worst < 0.03
    # the offsets did evolve (not a trivially small check)
    assert np.max(np.abs(diff[:, -1] - delta)) > 1e-8


@pytest.fixture(scope="module")
def full_refs():
    """The scenarios' own 5 s references, planned once each on demand."""
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = prepare_loop(load_scenario(name)).reference
        return cache[name]

    return get


SIM2_MARGINAL = pytest.mark.xfail(strict=True, reason=(
    "tvlqr with the default weights (1 mm, 10 mm/s, u_max) leaves sim2's weakly controllable "
    "gap mode (chi3 = 0) marginal: largest exponent of the linearized sampled loop over the "
    "5 s horizon is +0.45 1/s at every Ts tried (0.2, 1, 10 ms; +0.64 with integral action), "
    "so it is not a sample-time problem, yet simulate sim2 --controller tvlqr ends 7.5 mm off "
    "and its warning says 'use a smaller --sample-time'"))


@pytest.mark.parametrize("name, ts, integral", [
    ("sim1", 1e-3, False), ("sim1", 1e-2, False), ("sim1", 1e-2, True),
    pytest.param("sim2", 1e-3, False, marks=SIM2_MARGINAL),
    pytest.param("sim2", 1e-2, False, marks=SIM2_MARGINAL),
    pytest.param("sim2", 1e-2, True, marks=SIM2_MARGINAL),
])
def test_tvlqr_sampled_loop_is_stable(full_refs, name, ts, integral):
    """Largest Lyapunov exponent < 0 over the scenario's whole 5 s horizon (exact ZOH)."""
    s = load_scenario(name).with_controller(kind="tvlqr", integral=integral)
    plan = prepare_loop(s, sample_time=ts, reference=full_refs(name))
    assert plan.kind == "tvlqr" and plan.t[-1] == pytest.approx(5.0)
    lam = sampled_loop_exponents(plan).exponents
    assert len(lam) == 4 + int(integral)
    assert lam[0] < 0


@pytest.mark.parametrize("name, ts, duration", [("sim1", 1e-3, 1.0), ("sim2", 2e-4, 0.5)])
def test_backstepping_exact_and_frozen_exponents_agree_at_small_ts(name, ts, duration):
    s = load_scenario(name).with_simulation(duration=duration, stats_window=(0.0, duration))
    plan = prepare_loop(s, sample_time=ts)
    exact = sampled_loop_exponents(plan, exact=True).exponents
    frozen = sampled_loop_exponents(plan).exponents  # the backstepping default
    assert_allclose(frozen, sampled_loop_exponents(plan, exact=False).exponents, rtol=0,
                    atol=0)
    assert_allclose(exact, frozen, rtol=0, atol=0.02 + 1e-3 * np.max(np.abs(exact)))


def _windowed_reference(plan, window):
    """Windowed largest exponents with the QR product re-orthonormalised every sample."""
    sm = reference_model(plan.reference, plan.t)
    M = closed_loop_matrices(plan, sm.Phi, sm.Gamma)
    q = np.eye(M.shape[-1])
    logs = []
    for m in M:
        q, r = np.linalg.qr(m @ q)
        logs.append(np.log(np.abs(np.diag(r))))
    logs = np.array(logs)
    w = int(round(window / plan.sample_time))
    starts = np.arange(0, M.shape[0] - w + 1, w)
    return np.array([np.max(logs[s0:s0 + w].sum(axis=0)) / (w * plan.sample_time)
                     for s0 in starts])


@pytest.mark.parametrize("window", [
    0.4,  # 40 samples: a multiple of the 8-sample QR block
    0.5,  # 50 samples: not a multiple of 8 (windows need the growth of every sample)
])
def test_windowed_exponents_count_the_window_samples(full_refs, window):
    plan = prepare_loop(load_scenario("sim1").with_controller(kind="tvlqr"), sample_time=1e-2,
                        reference=full_refs("sim1"))
    got = sampled_loop_exponents(plan, window=window)
    want = _windowed_reference(plan, window)
    assert len(got.largest) == want.size
    assert_allclose(got.largest, want, rtol=1e-6, atol=1e-6)


def test_run_loop_protocol_calls_in_order():
    """The kernel calls command -> applied -> (estimator.predict) once per period, in order."""
    log = []

    class Ctl:
        def start(self, runs):
            log.append(("start", runs))

        def command(self, k, x):
            log.append(("command", k))
            return 0.0

        def applied(self, k, u, saturated):
            log.append(("applied", k))

    c = load_scenario("sim1").coefficients
    t = np.arange(4) * 1e-3
    run_loop(t, ETDStepper(c, 2.5e-4), Ctl(), np.array([[8e-3, -7.5e-3, 0.0, 0.0]]),
             np.zeros((1, 4, 4)), lanes="float")
    assert log == [("start", 1)] + [(n, k) for k in range(3) for n in ("command", "applied")] \
        + [("command", 3)]


def test_sampled_feedforward_is_the_least_squares_held_input(ref1, ref2):
    """tvlqr's held feedforward u_ff,k: the period map of (6) (solve_ivp) from x_r(t_k) with
    u_ff,k held lands on x_r(t_{k+1}) up to a residual orthogonal to W Gamma_k, far closer
    than with u_r(t_k) held; the noise-free loop from x_r(0) then stays on the reference."""
    s, plan = plan_of(ref1, ref2, "sim1", "tvlqr")
    if getattr(plan, "u_ff", None) is None:
        pytest.skip("no sampled feedforward in this version")
    c = s.coefficients
    w = 1.0 / np.array([1e-3, 1e-3, 1e-2, 1e-2])  # the plan's position/velocity scales
    sm = reference_model(plan.reference, plan.t)

    def residual(k, u):
        y = solve_ivp(lambda t, y: dynamics(t, y, u, c), (plan.t[k], plan.t[k + 1]),
                      plan.x_ref[k], method="DOP853", rtol=1e-12, atol=1e-16).y[:, -1]
        return (plan.x_ref[k + 1] - y) * w

    for k in (0, 50, 200, 298):
        r_ff, r_held = residual(k, plan.u_ff[k]), residual(k, plan.u_ref[k])
        g = sm.Gamma[k, :, 0] * w
        assert abs(g @ r_ff) < 1e-6 * np.linalg.norm(g) * np.linalg.norm(r_held)
        assert np.linalg.norm(r_ff) < 1e-2 * np.linalg.norm(r_held)
    assert plan.u_ff[-1] == plan.u_ref[-1]
    n = plan.t.size
    out = simulate_batch(plan, c, plan.x_ref[:1], np.zeros((1, n, 4)))
    assert np.max(np.abs(out["x"][0, :, :2] - plan.x_ref[:, :2])) < 1e-5
