"""One verdict vocabulary (engine.verdicts): the rules, the result property, the warning."""

import math
import warnings

import numpy as np
import pytest

from lti_microbots import ConvergenceWarning, LtiMicrobotsWarning
from lti_microbots.engine.verdicts import (
    CONTACT,
    CONVERGED,
    DIVERGED,
    ESTIMATOR_DIVERGED,
    EXIT_CODES,
    NOT_CONVERGED,
    VERDICTS,
    batch_verdicts,
    exit_code,
    verdict,
)


def test_rules_in_order():
    assert verdict(completed=True, final_error=1e-3) == CONVERGED  # the bound is inclusive
    assert verdict(completed=True, final_error=1.0001e-3) == NOT_CONVERGED
    # diverged: the error grew past 10 x max(initial, 1 mm)
    assert verdict(completed=True, final_error=9.9e-3, initial_error=2e-4) == NOT_CONVERGED
    assert verdict(completed=True, final_error=10.1e-3, initial_error=2e-4) == DIVERGED
    assert verdict(completed=True, final_error=0.03, initial_error=5e-3) == NOT_CONVERGED
    assert verdict(completed=True, final_error=0.051, initial_error=5e-3) == DIVERGED
    assert verdict(completed=True, final_error=math.nan) == DIVERGED
    assert verdict(completed=False, finite=False) == DIVERGED
    assert verdict(completed=False, estimator="diverged", final_error=1e-4) == ESTIMATOR_DIVERGED
    # contact wins over everything
    assert verdict(completed=False, contact=True, estimator="diverged") == CONTACT


def test_exit_codes_and_batch():
    assert [exit_code(v) for v in VERDICTS] == [0, 3, 3, 1, 1]
    assert set(EXIT_CODES) == set(VERDICTS)
    out = batch_verdicts([True, True, False, False], [False, False, True, False],
                         [True, True, True, False], False, [1e-4, 2e-3, 0.0, np.nan], 1e-3)
    assert out.tolist() == [CONVERGED, NOT_CONVERGED, CONTACT, DIVERGED]


@pytest.fixture(scope="module")
def tvlqr_loop():
    """sim1 under tvlqr, planned from x0, 2 s at Ts = 10 ms: (scenario, plan)."""
    from lti_microbots import load_scenario
    from lti_microbots.engine.simulation import prepare_loop

    s = (load_scenario("sim1").with_reference(start="measured").with_controller(kind="tvlqr")
         .with_simulation(duration=2.0, sample_time=0.01, stats_window=(1.0, 2.0)))
    return s, prepare_loop(s)


def test_result_verdict_and_warning(tvlqr_loop):
    """A run that converges says so; one pushed off by blood flow says not converged, warns."""
    from lti_microbots.engine.simulation import simulate

    s, plan = tvlqr_loop
    with warnings.catch_warnings():
        warnings.simplefilter("error", LtiMicrobotsWarning)
        good = simulate(s, plan=plan, noise_std=0.0)
    d = good.summary()
    assert d["verdict"] == good.verdict == CONVERGED and d["converged"] is True
    assert "completed" not in d["message"]
    with pytest.warns(ConvergenceWarning, match="not converged"):
        bad = simulate(s, plan=plan, noise_std=0.0, vf=0.005)
    d = bad.summary()
    assert d["verdict"] == NOT_CONVERGED and d["converged"] is False and d["completed"] is True
    # bias and RMS stand next to std: RMS^2 = bias^2 + std^2, and the bias is the larger part
    bias, std, rms = (np.array(d[k]) for k in ("tracking_bias", "tracking_std", "tracking_rms"))
    np.testing.assert_allclose(rms**2, bias**2 + std**2, rtol=1e-9)
    assert abs(bias[0]) > 3 * std[0]
