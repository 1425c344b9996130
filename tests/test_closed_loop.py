"""One closed-loop run as ``simulate`` makes it (studies.closed_loop), and its rendering."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lti_microbots.base.errors import InputError
from lti_microbots.engine.simulation import (
    final_position_error,
    prepare_loop,
    sampled_loop_exponents,
    simulate,
)
from lti_microbots.reports.closed_loop import simulation_notes
from lti_microbots.studies.closed_loop import (
    INFEASIBLE_PREFIXES,
    ClosedLoopRun,
    infeasible_warnings,
    run_closed_loop,
)


@pytest.fixture(scope="module")
def run(short):
    return run_closed_loop(short)


def test_run_is_the_plain_simulation(short, run):
    assert isinstance(run, ClosedLoopRun)
    with pytest.raises(dataclasses.FrozenInstanceError):
        run.converged = True
    plain = simulate(short)  # independent of the command's path
    np.testing.assert_array_equal(run.result.x, plain.x)
    np.testing.assert_array_equal(run.result.u, plain.u)
    assert run.design is None and run.ekf is None and run.plan.kind == "backstepping"


def test_verdicts_follow_their_stated_criteria(short, run):
    lam = sampled_loop_exponents(prepare_loop(short)).exponents[0]
    assert run.exponent == pytest.approx(lam, rel=1e-12)
    assert run.result.extra["sampled_loop_exponent"] == run.exponent
    expected = run.result.completed and final_position_error(run.result) <= 1e-3
    assert run.converged is expected and run.result.extra["converged"] is expected
    assert list(run.warnings) == run.result.extra["warnings"]
    assert run.verdict == run.result.verdict == run.result.summary()["verdict"]
    assert (run.verdict == "converged") is expected
    assert any(w.startswith(f"{run.verdict}: the rule of converged")
               for w in run.warnings) == (not expected)
    assert ("unstable" in (run.warnings[0] if run.warnings else "")) == (lam > 0)


def test_notes_render_the_exponent_and_every_warning(run):
    notes = simulation_notes(run)
    assert notes.startswith("sampled-loop Lyapunov exponent of the loop that ran (backstepping "
                            f"on the full state; linearized along the reference): "
                            f"{run.exponent:.3g} 1/s")
    for w in run.warnings:
        assert f"warning: {w}\n" in notes


def test_ekf_notes_carry_rmse_and_nees(short):
    run = run_closed_loop(short, observer="ekf", measure="positions", measure_std=1e-4)
    assert run.ekf is not None and run.result.extra["observer"] == "ekf"
    notes = simulation_notes(run)
    rmse = run.result.extra["estimation_rmse"]
    assert f"p1 {rmse[0] * 1e3:.4g} mm" in notes
    ex = run.result.extra
    assert f"NEES mean {ex['nees_mean']:.3g}" in notes
    # the NEES gets a verdict against its chi-square bounds
    lo, hi = ex["nees_bounds_95"]
    expected = ("pessimistic" if ex["nees_mean"] < lo else
                "optimistic" if ex["nees_mean"] > hi else "consistent")
    assert ex["nees_verdict"] == expected and f"{hi:.3g}): {expected}" in notes
    # the stability figure is that of the loop that ran: controller + EKF (8 states)
    assert "backstepping + EKF on positions" in run.exponent_of and np.isfinite(run.exponent)
    assert run.exponent != run.full_state_exponent


def test_lqg_refuses_an_ekf(short):
    with pytest.raises(InputError) as info:
        run_closed_loop(short, controller="lqg", observer="ekf")
    assert str(info.value).startswith("observer = 'ekf': the lqg controller has its own filter")


def test_infeasible_warnings_keep_only_the_infeasible_ones():
    ws = ["contact: robots touch at 1 s", "something else", "C2 fails: identical",
          "internal dynamics unstable (chi4/chi3 > 0)", "u_max fine"]
    assert infeasible_warnings(ws) == [ws[0], ws[2], ws[3]]
    assert all(any(w.startswith(p) for p in INFEASIBLE_PREFIXES)
               for w in infeasible_warnings(ws))
