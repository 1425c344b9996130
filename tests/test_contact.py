"""Batched contact location (model.contact.locate_contacts) against independent routes.

``solve_ivp``'s DOP853 with terminal events (model.held.integrate_held, the
planners' route), a Radau integration at rtol 1e-12, the special cases (already
touching, no contact, a zero contact distance), N = 3 with the second gap
touching, and the batch property: a run's time does not depend on its batch.
"""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.integrate import solve_ivp

from lti_microbots.base.errors import InputError
from lti_microbots.model.contact import locate_contacts
from lti_microbots.model.held import held_rhs, integrate_held, locate_contact, plant_arrays
from lti_microbots.scenario.load import load_scenario


def plant(name):
    c = load_scenario(name).coefficients
    return c, c.contact_distance


def closing_states(rng, contact, R, n=2):
    """States 1.05 to 4 contact distances apart, mostly closing: some touch within 1 ms."""
    gaps = contact * (1.0 + rng.uniform(0.05, 3.0, (R, n - 1)))
    p = np.concatenate([np.zeros((R, 1)), -np.cumsum(gaps, axis=1)], axis=1) + 0.02
    v = rng.uniform(-0.5, 0.5, (R, n))
    v[:, 0] -= rng.uniform(0.0, 0.5, R)
    return np.concatenate([p, v], axis=1)


def scipy_time(params, x, u, t0, h, contact, vf=0.0, w=None):
    run = integrate_held(params, x, [t0, t0 + h], [u], vf=vf, contact=contact,
                         w=None if w is None else np.asarray(w)[None])
    return np.nan if run.contact_time is None else run.contact_time


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_times_match_solve_ivp_dop853_events(name):
    c, cd = plant(name)
    rng = np.random.default_rng(5)
    R, h = 40, 1e-3
    x = closing_states(rng, cd, R)
    u = rng.uniform(-0.2, 0.2, R)
    t0 = rng.uniform(0.0, 3.0, R)
    vf = rng.uniform(-0.01, 0.01, R)
    got = locate_contacts(c, x, u, t0, h, cd, vf)
    want = np.array([scipy_time(c, x[r], u[r], t0[r], h, cd, vf[r]) for r in range(R)])
    touched = ~np.isnan(want)
    assert 5 < touched.sum() < R  # runs that touch and runs that do not
    assert_array_equal(np.isnan(got.time), ~touched)
    assert_allclose(got.time[touched], want[touched], rtol=0, atol=1e-12)
    assert np.all(got.pair[touched] == 0) and np.all(got.pair[~touched] == -1)
    assert np.all((got.time[touched] > t0[touched]) & (got.time[touched] <= t0[touched] + h))


def test_times_match_a_radau_integration():
    c, cd = plant("sim1")
    rng = np.random.default_rng(11)
    x = closing_states(rng, cd, 8)
    got = locate_contacts(c, x, 0.1, 0.5, 2e-3, cd)
    for r in np.flatnonzero(~np.isnan(got.time)):
        f = held_rhs(c, 0.1)

        def gap(t, y):
            return y[0] - y[1] - cd

        gap.terminal = True
        sol = solve_ivp(f, (0.5, 0.502), x[r], method="Radau", rtol=1e-12, atol=1e-16,
                        events=gap)
        assert abs(got.time[r] - sol.t_events[0][0]) < 1e-9


def test_a_runs_time_does_not_depend_on_its_batch():
    c, cd = plant("sim2")
    rng = np.random.default_rng(2)
    R = 30
    a, alpha, E = plant_arrays(c)
    spread = 1.0 + 0.05 * rng.standard_normal((R, 1))
    params = {"a": a * spread, "alpha": alpha * spread, "e_matrix": E * spread[:, :, None]}
    x, u, t0 = closing_states(rng, cd, R), rng.uniform(-0.2, 0.2, R), rng.uniform(0, 1, R)
    whole = locate_contacts(params, x, u, t0, 5e-3, cd)
    assert np.sum(~np.isnan(whole.time)) > 10
    order = rng.permutation(R)
    shuffled = locate_contacts({k: v[order] for k, v in params.items()}, x[order], u[order],
                               t0[order], 5e-3, cd)
    assert_array_equal(shuffled.time, whole.time[order])  # bit for bit
    for r in (0, 7, R - 1):
        one = locate_contacts({k: v[r] for k, v in params.items()}, x[r], u[r], t0[r], 5e-3,
                              cd)
        assert_array_equal(one.time, whole.time[r:r + 1])


def test_already_touching_and_no_contact():
    c, cd = plant("sim1")
    x = np.array([[0.02, 0.02 - cd, 0.0, 0.0],          # touching at the start
                  [0.02, 0.02 - 10 * cd, 0.0, 0.0]])   # far apart, at rest
    got = locate_contacts(c, x, 0.0, 1.25, 1e-3, cd)
    assert got.time[0] == 1.25 and got.pair[0] == 0
    assert np.isnan(got.time[1]) and got.pair[1] == -1
    assert locate_contact(c, x[1], 0.0, 1.25, 1e-3, cd) is None
    assert locate_contact(c, x[0], 0.0, 1.25, 1e-3, cd) == 1.25


def test_zero_contact_distance_stops_where_the_step_size_collapses():
    """With no contact distance the gap closes on a 1/gap^4 singularity; both integrators stop
    when their step size falls below 10 ulp of t, at the collision time."""
    c, cd = plant("sim1")
    x = np.array([0.02, 0.02 - cd, -0.3, 0.0])
    got = locate_contact(c, x, 0.0, 0.0, 1e-2, 0.0)
    want = scipy_time(c, x, 0.0, 0.0, 1e-2, 0.0)
    assert got is not None and 0 < got < 1e-2
    assert abs(got - want) < 1e-9


def test_second_gap_of_three_robots_touches():
    cd = np.array([7e-4, 6e-4])
    params = {"a": [250.0, 180.0, 200.0], "alpha": [150.0, 160.0, 155.0],
              "e_matrix": [[0.0, 3e-8, 0.0], [1.6e-8, 0.0, 2e-8], [0.0, 2.2e-8, 0.0]]}
    x = np.array([0.02, 0.02 - 3 * cd[0], 0.02 - 3 * cd[0] - 1.2 * cd[1],
                  0.0, 0.0, 0.2])
    w = np.array([0.0, 0.5, -0.5])
    got = locate_contacts(params, x, 0.05, 0.0, 2e-3, cd, 0.002, w)
    want = scipy_time(params, x, 0.05, 0.0, 2e-3, cd, 0.002, w)
    assert got.pair[0] == 1
    assert_allclose(got.time[0], want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("key, kw", [("h", {"h": 0.0}), ("x_start", {"x": np.nan}),
                                     ("u", {"u": np.inf})])
def test_bad_input_names_the_key(key, kw):
    c, cd = plant("sim1")
    x = np.array([0.02, 0.018, 0.0, 0.0])
    if "x" in kw:
        x[1] = kw["x"]
    with pytest.raises(InputError, match=key):
        locate_contacts(c, x, kw.get("u", 0.0), 0.0, kw.get("h", 1e-3), cd)
