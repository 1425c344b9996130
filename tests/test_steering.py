"""minimum_energy_input is right to its stated tolerance, or refuses (ltv/steering.py).

The miss of every returned input is measured by an independent simulation
(solve_ivp at rtol 1e-13 on x' = A x + B u(t)), on the ill-conditioned families
of issue 20: epsilon-rotations and integrator chains n = 4, 6, 8, with and
without scaling.
"""

import warnings

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lti_microbots import AccuracyWarning
from lti_microbots.ltv.gramians import SingularGramianError
from lti_microbots.ltv.steering import DEFAULT_TOL, minimum_energy_input


def chain(n):
    A = np.diag(np.ones(n - 1), 1)
    B = np.zeros((n, 1))
    B[-1, 0] = 1.0
    return control.ss(A, B, np.eye(n), 0)


def rotation(eps):
    return control.ss(np.array([[0.0, -eps], [eps, 0.0]]), np.array([[1.0], [0.0]]),
                      np.eye(2), 0)


def independent_miss(sys, u, x0, x1, t1=1.0):
    """max_i |x_i(t1) - x1_i| / s_i by our own integration of the returned input."""
    A, B = np.asarray(sys.A), np.asarray(sys.B)
    sol = solve_ivp(lambda t, x: A @ x + B @ u(t), (0.0, t1), x0, method="DOP853",
                    rtol=1e-13, atol=1e-15 * np.max(np.abs(u.state_scale)))
    return float(np.max(np.abs(sol.y[:, -1] - x1) / u.state_scale))


REACHED = [("chain4", chain(4), None), ("chain4 scaled", chain(4), [1.0, 10.0, 100.0, 1e3]),
           ("chain6", chain(6), None), ("rotation 1e-3", rotation(1e-3), None),
           ("rotation 1e-5", rotation(1e-5), None)]


@pytest.mark.parametrize("name, sys, scaling", REACHED, ids=[c[0] for c in REACHED])
def test_returned_inputs_reach_the_target(name, sys, scaling):
    n = sys.nstates
    x0, x1 = np.ones(n), np.zeros(n)
    with warnings.catch_warnings():
        warnings.simplefilter("error", AccuracyWarning)
        u = minimum_energy_input(sys, 0.0, 1.0, x0, x1, scaling=scaling)
    assert u.reached and u.warnings == ()
    miss = independent_miss(sys, u, x0, x1)
    assert miss <= DEFAULT_TOL  # what it claims, measured independently
    assert abs(u.scale_miss - miss) <= 1e-3 * DEFAULT_TOL  # both checks agree
    # the energy is that of the input returned (and the formula's minimum)
    assert u.energy == pytest.approx(u.energy_formula, rel=1e-4)


def test_chain6_is_refined_to_the_tolerance():
    """cond 1.7e10: a plain solve misses by ~1e-5 of the scale; the refinement reaches 1e-6."""
    u = minimum_energy_input(chain(6), 0.0, 1.0, np.ones(6), np.zeros(6))
    assert u.refinements >= 1 and u.reached
    assert independent_miss(chain(6), u, np.ones(6), np.zeros(6)) <= DEFAULT_TOL


@pytest.mark.parametrize("sys", [chain(8), rotation(1e-7)], ids=["chain8", "rotation 1e-7"])
def test_solves_past_double_precision_are_refused_up_front(sys):
    n = sys.nstates
    with pytest.raises(SingularGramianError, match="x eps .* no double-precision solve"):
        minimum_energy_input(sys, 0.0, 1.0, np.ones(n), np.zeros(n))


def test_a_real_miss_with_scaling_is_flagged():
    """The scaled 8-chain: the input that comes back misses, and says so (it was unflagged)."""
    sys, scaling = chain(8), [1e-3, 1e-2, 0.1, 1.0, 10.0, 100.0, 1e3, 1e4]
    x0, x1 = np.ones(8), np.zeros(8)
    with pytest.raises(SingularGramianError, match="does not reach the target"):
        minimum_energy_input(sys, 0.0, 1.0, x0, x1, scaling=scaling)
    with pytest.warns(AccuracyWarning, match="does not reach the target"):
        u = minimum_energy_input(sys, 0.0, 1.0, x0, x1, scaling=scaling, on_miss="warn")
    assert not u.reached
    assert independent_miss(sys, u, x0, x1) > DEFAULT_TOL  # the flag is honest


def test_mixed_units_no_false_alarm():
    """Position [m] and velocity [m/s] of very different sizes: judged per state, in its units."""
    sys = control.ss(np.array([[0.0, 1.0], [0.0, -200.0]]), np.array([[0.0], [150.0]]),
                     np.eye(2), 0)
    x0, x1 = np.array([1e-3, 1e-6]), np.array([0.0, 0.0])
    u = minimum_energy_input(sys, 0.0, 1.0, x0, x1)
    assert u.reached and u.warnings == ()
    np.testing.assert_allclose(u.state_scale, [1e-3, 1e-6], rtol=1e-4)  # each in its unit
    assert independent_miss(sys, u, x0, x1) <= DEFAULT_TOL
