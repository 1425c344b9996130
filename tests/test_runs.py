"""engine.runs.simulate_runs (one batch of runs on one plan) against a loop of simulate.

The scalar route performs exactly the operations of single runs, so it is
compared bit for bit. Batches on the vector lanes (a full-state batch large
enough for them, and the filtered lqg loops) are compared at 1e-12 of each
signal's scale: the vector lanes round the ETDRK4 sums in another order than
the float lanes, and the filter's matrix products (R, 4) @ (4, 4) round
differently for R = 1 and R > 1 (BLAS kernels; measured 1e-16 relative); on
the short, converging scenario nothing amplifies those last bits.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lti_microbots.base.errors import InputError
from lti_microbots.engine import runs as runs_module
from lti_microbots.engine.runs import run_key, simulate_runs
from lti_microbots.engine.simulation import prepare_loop, simulate

FIELDS = ("t", "x", "x_ref", "x_meas", "u_cmd", "u", "saturated")


def _same(a, b):
    assert a.completed == b.completed and a.message == b.message
    for f in FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert np.array_equal(a.tracking_std, b.tracking_std)


def _close(a, b):
    assert a.completed == b.completed and a.t.size == b.t.size
    for f in ("x", "x_meas", "u_cmd", "u"):
        want = getattr(b, f)
        assert_allclose(getattr(a, f), want, rtol=0, atol=1e-12 * np.max(np.abs(want)))


def _runs(short):
    xr = np.array(short.simulation.x0)
    return [{}, {"seed": 5}, {"noise_std": 0.0}, {"noise_std": (1e-4, 1e-4, 0.0, 0.0)},
            {"x0": tuple(xr + [1e-4, 0.0, 0.0, 0.0]), "noise_std": 0.0}, {"seed": 5}]


def test_small_full_state_batch_is_the_loop_of_single_runs_bit_for_bit(short):
    plan = prepare_loop(short)
    runs = _runs(short)
    got = simulate_runs(short, plan, runs)
    for r, res in zip(runs, got, strict=True):
        s = short.with_simulation(x0=r["x0"]) if "x0" in r else short
        _same(res, simulate(s, plan=plan, noise_std=r.get("noise_std"), seed=r.get("seed")))
    assert got[1] is got[5]  # the repeated run was simulated once (results are immutable)


def test_default_noise_and_explicit_default_are_one_run(short):
    keys = {run_key(short, {}), run_key(short, {"noise_std": short.simulation.noise_std}),
            run_key(short, {"seed": short.simulation.seed})}
    assert len(keys) == 1


def test_large_full_state_batch_is_one_batch_equal_to_single_runs(short, monkeypatch):
    """Enough runs go to the kernel as one batch (its "auto" path: array lanes or the compiled
    loop), each run equal to its own simulate() to the last bit."""
    monkeypatch.setattr(runs_module, "VECTOR_MIN_RUNS", 4)
    called = []
    real = runs_module.simulate_batch
    monkeypatch.setattr(runs_module, "simulate_batch",
                        lambda *a, **k: called.append(k["engine"]) or real(*a, **k))
    plan = prepare_loop(short)
    runs = _runs(short)
    got = simulate_runs(short, plan, runs)
    assert called == ["auto"]
    for r, res in zip(runs, got, strict=True):
        s = short.with_simulation(x0=r["x0"]) if "x0" in r else short
        _same(res, simulate(s, plan=plan, noise_std=r.get("noise_std"), seed=r.get("seed")))


@pytest.mark.parametrize("measure", ["full", "positions"])
def test_lqg_batch_is_the_loop_of_single_runs(short, measure):
    s = short.with_controller(kind="lqg")
    plan = prepare_loop(s, measure=measure)
    runs = [{}, {"noise_std": 0.0}, {"seed": 11}]
    got = simulate_runs(s, plan, runs)
    for r, res in zip(runs, got, strict=True):
        _close(res, simulate(s, plan=plan, noise_std=r.get("noise_std"), seed=r.get("seed")))


def test_refuses_unknown_keys_and_touching_starts(short):
    plan = prepare_loop(short)
    with pytest.raises(InputError, match="runs"):
        simulate_runs(short, plan, [{"sead": 1}])
    with pytest.raises(InputError):
        simulate_runs(short, plan, [{"x0": (0.0, 0.0, 0.0, 0.0)}])
