"""Each speed-up of issue 21 against the route it replaced (same numbers).

Where the faster route performs the same floating-point operations in the
same order the comparison is exact (``array_equal``); where it reorders sums
the tolerance is stated with its reason at the assertion.
"""

from __future__ import annotations

from math import comb

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lti_microbots.controllers.backstepping import charpoly_jet
from lti_microbots.numerics import jets
from lti_microbots.planning.trajectory import StackedDenseOutput


def full_leibniz(a, b, op):
    """The Leibniz sum of numerics.jets before issue 21: every term formed."""
    k = min(a.shape[0], b.shape[0]) - 1
    first = op(a[0], b[0])
    out = np.empty((k + 1,) + np.shape(first))
    out[0] = first
    for m in range(1, k + 1):
        acc = op(a[0], b[m])
        for j in range(1, m + 1):
            acc = acc + comb(m, j) * op(a[j], b[m - j])
        out[m] = acc
    return out


def _jet(rng, k, shape, zero_from=None):
    a = rng.standard_normal((k + 1,) + shape) * 10.0 ** rng.integers(-3, 4, size=k + 1).reshape(
        (k + 1,) + (1,) * len(shape))
    if zero_from is not None:
        a[zero_from:] = 0.0  # a polynomial / constant factor: its high derivatives vanish
    return a


@pytest.mark.parametrize("skip_from", [0, 10**9])  # zero terms looked for / never
@pytest.mark.parametrize("zero_a, zero_b", [(None, None), (1, None), (None, 1), (3, 2), (0, 5)])
@pytest.mark.parametrize("k", [0, 1, 4, 7])
def test_leibniz_skipping_zero_terms_is_the_full_sum_bit_for_bit(k, zero_a, zero_b, skip_from,
                                                                  monkeypatch):
    monkeypatch.setattr(jets, "_SKIP_FROM", skip_from)
    rng = np.random.default_rng(100 * k + 7)
    a, b = _jet(rng, k, (9, 4, 4), zero_a), _jet(rng, k, (9, 4, 3), zero_b)
    got, want = jets.matmul(a, b), full_leibniz(a, b, np.matmul)
    # skipping x + 0.0 terms changes at most the sign of an exact zero
    assert np.array_equal(got, want)
    x, y = _jet(rng, k, (9, 4), zero_a), _jet(rng, k, (9, 4), zero_b)
    assert np.array_equal(jets.mul(x, y), full_leibniz(x, y, np.multiply))


def test_leibniz_keeps_zero_times_inf(monkeypatch):
    """A zero derivative times a non-finite one is NaN in the full sum: not skipped."""
    monkeypatch.setattr(jets, "_SKIP_FROM", 0)
    a = np.zeros((3, 2))
    a[0] = 1.0
    b = np.ones((3, 2))
    b[2, 0] = np.inf
    got, want = jets.mul(a, b), full_leibniz(a, b, np.multiply)
    assert np.array_equal(got, want, equal_nan=True)
    assert np.isnan(got[2, 0]) or np.isinf(got[2, 0])


def _charpoly_previous(a_jet):
    """charpoly_jet before issue 21 (A M computed twice per Faddeev-LeVerrier step)."""
    n = a_jet.shape[-1]
    eye = np.eye(n)
    coef = np.zeros(a_jet.shape[:-1])
    m = np.zeros_like(a_jet)
    c_prev = np.zeros(a_jet.shape[:-2])
    c_prev[0] = 1.0
    for k in range(1, n + 1):
        m = full_leibniz(a_jet, m, np.matmul) + c_prev[..., None, None] * eye
        am = full_leibniz(a_jet, m, np.matmul)
        c_k = -np.trace(am, axis1=-2, axis2=-1) / k
        coef[..., n - k] = c_k
        c_prev = c_k
    return coef


def test_charpoly_reusing_a_m_equals_the_previous_route():
    rng = np.random.default_rng(3)
    a = _jet(rng, 6, (11, 4, 4))
    assert np.array_equal(charpoly_jet(a), _charpoly_previous(a))
    # and it is the characteristic polynomial
    p = charpoly_jet(a)[0]
    for i in range(3):
        assert np.allclose(np.poly(a[0, i])[1:][::-1], p[i], rtol=1e-10, atol=1e-9)


def _solution(seed):
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.5, 3.0)
    sol = solve_ivp(lambda t, y: [y[1], -w * w * y[0] - 0.1 * y[1]], (0.0, 4.0),
                    rng.standard_normal(2), method="DOP853", rtol=1e-11, atol=1e-14,
                    dense_output=True)
    return sol


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_stacked_dense_output_is_scipys_bit_for_bit(seed):
    sol = _solution(seed)
    rng = np.random.default_rng(seed)
    # random times, every step boundary (where the segment choice matters) and the ends
    t = np.concatenate([rng.uniform(0.0, 4.0, 500), sol.t, [0.0, 4.0]])
    fast = StackedDenseOutput.of(sol.sol)
    assert isinstance(fast, StackedDenseOutput)
    assert np.array_equal(fast(t), sol.sol(t))
    assert np.array_equal(fast(np.sort(t)), sol.sol(np.sort(t)))
    assert np.array_equal(fast(1.2345), sol.sol(1.2345))


def test_stacked_dense_output_falls_back_for_other_methods():
    sol = solve_ivp(lambda t, y: -y, (0.0, 1.0), [1.0], method="RK45", dense_output=True)
    assert StackedDenseOutput.of(sol.sol) is sol.sol


def _previous_logs(step, block):
    """The QR iteration of sampled_loop_exponents before issue 21 (one block at a time)."""
    dim = step.shape[-1]
    q = np.eye(dim)
    logs = np.zeros((step.shape[0], dim))
    for k0 in range(0, step.shape[0], block):
        m = q
        for k in range(k0, min(k0 + block, step.shape[0])):
            m = step[k] @ m
        q, r = np.linalg.qr(m)
        logs[k0] = np.log(np.abs(np.diag(r)))
    return logs


@pytest.mark.parametrize("kind", ["backstepping", "lqg"])
def test_loop_exponents_equal_the_previous_qr_iteration(short, kind):
    """Blocks of 8 steps multiplied at once (windows: blocks that tile them) against the
    previous route (one sample per QR with a window, blocks of 8 without). The largest
    exponent (what the reports show) to 1e-9 1/s absolute: the products associate
    differently, so the logarithms differ by rounding (measured 1e-10 on sim1 and sim2 at
    0.1 ms); so are the exponents down to -1000 1/s (1e-9 relative). The faster ones to
    1e-4 relative: an 8-step product resolves a direction that decays
    e^((lambda_1 - lambda_i) 8 Ts) faster than the leading one (e^24 for lqg's -3000 1/s
    at 1 ms) only to a few digits, in either route (the previous route's own blocks of 1
    and of 8 differ by 5e-5 there)."""
    from lti_microbots.controllers.schedule import reference_model
    from lti_microbots.engine.loop_stability import (
        closed_loop_matrices,
        sampled_loop_exponents,
    )
    from lti_microbots.engine.simulation import prepare_loop

    s = short.with_controller(kind=kind)
    plan = prepare_loop(s)
    ex = sampled_loop_exponents(plan, window=0.1, exact=True)
    whole = sampled_loop_exponents(plan, exact=True)
    sampled = plan.model if plan.model is not None else reference_model(plan.reference, plan.t)
    phi, gam = sampled.Phi, sampled.Gamma
    step = closed_loop_matrices(plan, phi, gam)
    span = step.shape[0] * plan.sample_time
    old_win = _previous_logs(step, 1)
    old_all = sorted((_previous_logs(step, 8).sum(axis=0) / span).tolist(), reverse=True)
    m = 100  # 0.1 s at 1 ms
    old_largest = [np.max(old_win[k:k + m].sum(axis=0)) / (m * plan.sample_time)
                   for k in range(0, step.shape[0] - m + 1, m)]
    assert abs(whole.exponents[0] - old_all[0]) < 1e-9
    slow = np.array(old_all) > -1000.0
    assert np.allclose(np.array(whole.exponents)[slow], np.array(old_all)[slow], rtol=1e-9)
    assert np.allclose(whole.exponents, old_all, rtol=1e-4)
    assert np.allclose(ex.largest, old_largest, rtol=0, atol=1e-9)
    # windows (blocks of 4) against the whole horizon (blocks of 8): the slow exponents to
    # 1e-9, the fast ones as far as a block resolves them, i.e. within 10 x the previous
    # route's own disagreement between blocks of 1 and of 8 (5e-5 on numpy 2.4, more on 1.26)
    old_one = np.array(sorted((old_win.sum(axis=0) / span).tolist(), reverse=True))
    spread = np.max(np.abs(old_one - np.array(old_all)) / np.abs(np.array(old_all)))
    assert np.allclose(np.array(ex.exponents)[slow], np.array(whole.exponents)[slow],
                       rtol=1e-9)
    assert np.allclose(ex.exponents, whole.exponents, rtol=max(10 * spread, 1e-9), atol=0)


def test_reference_model_is_computed_once_per_reference_and_grid(short):
    from lti_microbots.controllers.schedule import reference_model
    from lti_microbots.engine.simulation import prepare_loop

    ref = prepare_loop(short).reference
    t = np.arange(101) * 1e-3
    a = reference_model(ref, t, accel=True)
    assert reference_model(ref, t.copy(), accel=True) is a
    assert reference_model(ref, t, accel=False) is a  # Gamma_w is always there: one model
    assert a.Gamma_w is not None
    b = reference_model(ref, t[:51])
    assert b.Phi.shape[0] == 50
    with pytest.raises(ValueError, match="read-only"):
        a.Phi[0, 0, 0] = 1.0
    # the same numbers as a fresh discretization of another (equal) reference object
    other = prepare_loop(short).reference
    assert np.array_equal(reference_model(other, t, accel=True).Phi, a.Phi)


def test_gain_table_interpolates_gain_schedule(short):
    """The controller block's table against the exact route at times it was not built on:
    within its own acceptance, 1e-11 of each quantity's largest magnitude."""
    from lti_microbots.controllers.backstepping import GainTable, gain_schedule
    from lti_microbots.engine.simulation import prepare_loop

    ref = prepare_loop(short).reference
    table = GainTable(ref, short.controller.gains)
    assert table.edges[0] == 0.0 and table.edges[-1] == ref.duration
    t = np.concatenate([np.random.default_rng(5).uniform(0.0, ref.duration, 300),
                        table.edges, [ref.duration * 1.5]])  # edges, and outside: exact
    sched = gain_schedule(ref, short.controller.gains, t)
    want = np.column_stack([sched.u_ref, sched.x_ref, sched.K])
    got = np.array([table(v) for v in t])
    scale = np.max(np.abs(want[:-1]), axis=0)
    assert np.all(np.abs(got - want) <= 1e-11 * scale)
    assert np.array_equal(got[-1], want[-1])


def test_ordered_interconnection_equals_python_controls(short):
    """One ordered pass gives the signals of python-control's repeated passes, bit for bit."""
    import control

    from lti_microbots.controllers.backstepping import controller_system, saturation_system
    from lti_microbots.engine.continuous import ordered_interconnect
    from lti_microbots.engine.simulation import closed_loop_system, prepare_loop
    from lti_microbots.model.plant import plant_system

    ref = prepare_loop(short).reference
    fast = closed_loop_system(short, ref)
    blocks = [plant_system(short.coefficients), controller_system(ref, short.controller.gains),
              saturation_system(short.controller.u_max)]
    plain = control.interconnect(blocks, inputs=["vf"],
                                 outputs=["p1", "p2", "v1", "v2", "u", "u_cmd"])
    assert type(plain) is control.InterconnectedSystem and fast.isctime(strict=True)
    rng = np.random.default_rng(8)
    x0 = np.asarray(short.simulation.x0)
    for _ in range(20):
        t, x = rng.uniform(0.0, 0.3), x0 + rng.normal(0.0, 1e-4, 4)
        u = rng.normal(0.0, 1e-3, 1)
        assert np.array_equal(fast._rhs(t, x, u), plain._rhs(t, x, u))
        assert np.array_equal(fast._out(t, x, u), plain._out(t, x, u))
    with pytest.raises(ValueError, match="reorder"):
        ordered_interconnect(blocks[::-1], inputs=["vf"], outputs=["u"])


def test_linearization_a_at_one_time_is_the_jet_route_bit_for_bit(sim_references):
    """A(t) of linearize_reference at a scalar time (ODE right-hand sides) skips the jet's
    bookkeeping: the same operations on the same values as through TimeFunction.__call__."""
    from lti_microbots.ltv.linearization import linearize_reference
    from lti_microbots.model.plant import state_matrix

    for ref in sim_references.values():
        A = linearize_reference(ref)._A_fun
        c = ref.coefficients
        a0 = state_matrix(c, 0.0)
        e = state_matrix(c, 1.0) - a0
        for t in np.random.default_rng(2).uniform(0.0, ref.duration, 400):
            g = 4.0 * np.asarray(ref.gap(np.asarray(t)), float) ** -5.0
            assert np.array_equal(A(t), a0 + g[..., None, None] * e)
        ts = np.linspace(0.0, ref.duration, 7)
        assert np.array_equal(A(ts)[3], A(ts[3:4])[0])
