"""Tests of the physical parameters and the coefficients of (6) (paper Section II, Table I).

The expected values are recomputed here by hand, with plain Python floats and the
formulas of the paper written out again, never by calling the library twice.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from lti_microbots.base.errors import InputError
from lti_microbots.model.parameters import (
    NDFEB_DENSITY,
    NDFEB_MAGNETIZATION,
    PAYLOAD_DENSITY,
    Coefficients,
    Design,
    Robot,
    default_density,
)

#: Vacuum permeability, CODATA 2022 [H/m]; CODATA 2018 (1.25663706212e-6) differs by 7e-10.
MU0_HAND = 1.25663706127e-6
RTOL_MU0 = 1e-9  # tolerance of anything that involves mu0

# Table I of the paper, columns "Simulation 1" and "Simulation 2".
TABLE_I = {
    "sim1": {
        "r": (0.360e-3, 0.405e-3),
        "tau": (0.70, 0.97),
        "M": 1.23e6,
        "eta": 0.0211,
        "beta": (0.5034, 0.4529),
        "rho": (5700.0, 7320.0),
    },
    "sim2": {
        "r": (0.200e-3, 0.220e-3),
        "tau": (0.73, 0.73),
        "M": 1.23e6,
        "eta": 0.0211,
        "beta": (0.7252, 0.6942),
        "rho": (5880.0, 5880.0),
    },
}


def hand_calculation(row: dict) -> dict:
    """Eqs. (1), (2), (4), (6) and Proposition 1, one robot at a time, plain floats."""
    r1, r2 = row["r"]
    tau1, tau2 = row["tau"]
    beta1, beta2 = row["beta"]
    rho1, rho2 = row["rho"]
    big_m, eta = row["M"], row["eta"]
    a1 = 9.0 * eta / (2.0 * beta1 * rho1 * r1 * r1)
    a2 = 9.0 * eta / (2.0 * beta2 * rho2 * r2 * r2)
    alpha1 = tau1 * big_m / rho1
    alpha2 = tau2 * big_m / rho2
    moment1 = 4.0 / 3.0 * math.pi * tau1 * r1**3 * big_m
    moment2 = 4.0 / 3.0 * math.pi * tau2 * r2**3 * big_m
    mass1 = rho1 * 4.0 / 3.0 * math.pi * r1**3
    mass2 = rho2 * 4.0 / 3.0 * math.pi * r2**3
    e1 = 3.0 * MU0_HAND * moment1 * moment2 / (2.0 * math.pi * mass1)
    e2 = 3.0 * MU0_HAND * moment1 * moment2 / (2.0 * math.pi * mass2)
    return {
        "a": (a1, a2),
        "alpha": (alpha1, alpha2),
        "moments": (moment1, moment2),
        "masses": (mass1, mass2),
        "e": (e1, e2),
        "chi1": alpha2 * e1 + alpha1 * e2,
        "chi2": alpha1 * alpha2 * (a1 - a2),
        "chi3": alpha1 - alpha2,
        "chi4": alpha2 * a1 - alpha1 * a2,
        "contact": r1 + r2,
    }


def design_of(row: dict, density: bool = True) -> Design:
    return Design.from_lists(
        list(row["r"]),
        list(row["tau"]),
        list(row["beta"]),
        list(row["rho"]) if density else None,
        magnetization=row["M"],
        viscosity=row["eta"],
    )


# ---------------------------------------------------------------------------
# derived coefficients


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_coefficients_match_hand_calculation(name):
    row = TABLE_I[name]
    hand = hand_calculation(row)
    design = design_of(row)
    c = design.coefficients()
    assert_allclose(c.a, hand["a"], rtol=1e-13)
    assert_allclose(c.alpha, hand["alpha"], rtol=1e-13)
    assert_allclose(design.moments, hand["moments"], rtol=1e-13)
    assert_allclose(design.masses, hand["masses"], rtol=1e-13)
    assert_allclose(c.e, hand["e"], rtol=RTOL_MU0)
    assert_allclose(c.chi1, hand["chi1"], rtol=RTOL_MU0)
    assert_allclose(c.chi2, hand["chi2"], rtol=1e-12)
    assert_allclose(c.chi4, hand["chi4"], rtol=1e-12)
    assert_allclose(c.chi, (hand["chi1"], hand["chi2"], hand["chi3"], hand["chi4"]),
                    rtol=RTOL_MU0, atol=1e-12)
    assert_allclose(c.contact_distance, hand["contact"], rtol=1e-15)


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_builtin_scenarios_give_table_i_coefficients(name, sim_coefficients):
    hand = hand_calculation(TABLE_I[name])
    c = sim_coefficients[name]
    assert_allclose(c.a, hand["a"], rtol=1e-13)
    assert_allclose(c.alpha, hand["alpha"], rtol=1e-13)
    assert_allclose(c.e, hand["e"], rtol=RTOL_MU0)


def test_sim1_regression_values():
    """Digits of the hand calculation for simulation 1, frozen (SI)."""
    c = design_of(TABLE_I["sim1"]).coefficients()
    assert_allclose(c.a, [255.33003258156427, 174.6109683761612], rtol=1e-12)
    assert_allclose(c.alpha, [151.05263157894737, 162.99180327868854], rtol=1e-12)
    assert_allclose(c.e, [3.0089160e-08, 1.6455697e-08], rtol=1e-7)
    assert_allclose(c.chi3, 0.7 * 1.23e6 / 5700 - 0.97 * 1.23e6 / 7320, rtol=1e-12)
    assert c.chi3 < 0 and not c.same_sensitivity


def test_sim2_has_same_sensitivity():
    """Table I, simulation 2: tau and rho equal, so alpha1 = alpha2 exactly and chi3 = 0."""
    c = design_of(TABLE_I["sim2"]).coefficients()
    assert c.alpha[0] == c.alpha[1]
    assert c.chi3 == 0.0
    assert c.same_sensitivity
    assert_allclose(c.alpha[0], 0.73 * 1.23e6 / 5880.0, rtol=1e-14)


# docs/contract.md, commented [normalized] example for sim1: (printed value, its last digit).
CONTRACT_SIM1 = [
    ("a", 0, 255.3, 0.1),
    ("a", 1, 174.6, 0.1),
    ("alpha", 1, 163.0, 0.1),
    ("e", 0, 3.01e-8, 0.01e-8),
    ("e", 1, 1.65e-8, 0.01e-8),
]


@pytest.mark.parametrize(("key", "i", "printed", "digit"), CONTRACT_SIM1)
def test_contract_rounded_values(key, i, printed, digit, sim_coefficients):
    value = getattr(sim_coefficients["sim1"], key)[i]
    assert abs(value - printed) <= 0.5 * digit * (1 + 1e-9), (key, i, value, printed)


def test_contract_alpha1_is_truncated_not_rounded(sim_coefficients):
    """alpha1 = 0.7 * 1.23e6 / 5700 = 151.0526...: docs/contract.md prints 151.0 (rounded: 151.1).

    The library is right (the formula is exact arithmetic); the contract's comment
    truncates. Check it within one unit of the printed digit and pin the exact value.
    """
    alpha1 = sim_coefficients["sim1"].alpha[0]
    assert_allclose(alpha1, 861000.0 / 5700.0, rtol=1e-15)
    assert abs(alpha1 - 151.0) <= 0.1
    assert round(alpha1, 1) == 151.1


@pytest.mark.parametrize(("tau", "rho"), [(0.70, 5700.0), (0.97, 7320.0), (0.73, 5880.0)])
def test_default_density_matches_table_i(tau, rho):
    assert_allclose(default_density(tau), rho, rtol=1e-13)
    assert_allclose(tau * 7500.0 + (1.0 - tau) * 1500.0, rho, rtol=1e-13)
    assert NDFEB_DENSITY == 7500.0 and PAYLOAD_DENSITY == 1500.0


@pytest.mark.parametrize("name", ["sim1", "sim2"])
def test_default_density_reproduces_table(name):
    row = TABLE_I[name]
    with_rho = design_of(row, density=True).coefficients()
    without = design_of(row, density=False).coefficients()
    assert_allclose(without.a, with_rho.a, rtol=1e-12)
    assert_allclose(without.alpha, with_rho.alpha, rtol=1e-12)
    assert_allclose(without.e, with_rho.e, rtol=1e-12)
    assert_allclose([r.density for r in design_of(row, False).robots], row["rho"], rtol=1e-13)


def test_robot_properties():
    robot = Robot(0.5e-3, 0.5, 0.6, index=1)
    assert_allclose(robot.density, 0.5 * 7500 + 0.5 * 1500, rtol=1e-15)
    assert_allclose(robot.volume, 4.0 / 3.0 * math.pi * 0.125e-9, rtol=1e-14)
    assert_allclose(robot.mass, 4500.0 * 4.0 / 3.0 * math.pi * 0.125e-9, rtol=1e-14)
    assert_allclose(robot.magnetic_moment(1e6), 0.5 * 4.0 / 3.0 * math.pi * 0.125e-9 * 1e6,
                    rtol=1e-14)
    assert Design((robot, robot)).magnetization == NDFEB_MAGNETIZATION


def test_coefficients_chi_and_params_from_normalized_values():
    c = Coefficients((255.3, 174.6), (151.0, 163.0), (3.01e-8, 1.65e-8))
    assert_allclose(c.chi1, 163.0 * 3.01e-8 + 151.0 * 1.65e-8, rtol=1e-14)
    assert_allclose(c.chi2, 151.0 * 163.0 * (255.3 - 174.6), rtol=1e-12)
    assert c.chi3 == 151.0 - 163.0
    assert_allclose(c.chi4, 163.0 * 255.3 - 151.0 * 174.6, rtol=1e-13)
    assert c.as_params() == {"a1": 255.3, "a2": 174.6, "alpha1": 151.0, "alpha2": 163.0,
                             "e1": 3.01e-8, "e2": 1.65e-8}
    consts = c.constants()
    assert set(consts) == {"a1", "a2", "alpha1", "alpha2", "e1", "e2",
                           "chi1", "chi2", "chi3", "chi4"}
    assert consts["chi3"] == c.chi3
    assert c.contact_distance == 0.0
    d = c.replace(e=(0.0, 0.0))
    assert d.e == (0.0, 0.0) and d.a == c.a and c.e == (3.01e-8, 1.65e-8)


# ---------------------------------------------------------------------------
# invariants of the physics, on random designs

designs = st.builds(
    lambda r1, r2, t1, t2, b1, b2, m, eta: (r1, r2, t1, t2, b1, b2, m, eta),
    st.floats(1e-5, 1e-2), st.floats(1e-5, 1e-2),
    st.floats(0.01, 1.0), st.floats(0.01, 1.0),
    st.floats(0.05, 1.0), st.floats(0.05, 1.0),
    st.floats(1e4, 2e6), st.floats(1e-3, 0.1),
)


@settings(max_examples=60, deadline=None)
@given(designs)
def test_random_designs_obey_the_physics(p):
    r1, r2, t1, t2, b1, b2, big_m, eta = p
    design = Design.from_lists([r1, r2], [t1, t2], [b1, b2], magnetization=big_m,
                               viscosity=eta)
    c = design.coefficients()
    m1, m2 = design.masses
    # Newton's third law: m1 e1 = m2 e2 (the dipole forces are opposite)
    assert_allclose(m1 * c.e[0], m2 * c.e[1], rtol=1e-12)
    # Stokes drag (1): a_i rho_i r_i^2 beta_i = 9 eta / 2, whatever the robot
    for i, rob in enumerate(design.robots):
        assert_allclose(c.a[i] * rob.density * rob.radius**2 * rob.wall_ratio, 4.5 * eta,
                        rtol=1e-12)
    # (2): alpha does not depend on the radius
    scaled = Design.from_lists([2 * r1, 3 * r2], [t1, t2], [b1, b2], magnetization=big_m,
                               viscosity=eta).coefficients()
    assert_allclose(scaled.alpha, c.alpha, rtol=1e-14)
    assert_allclose(scaled.a, (c.a[0] / 4, c.a[1] / 9), rtol=1e-12)
    assert all(v > 0 and math.isfinite(v) for v in (*c.a, *c.alpha, *c.e))


# ---------------------------------------------------------------------------
# immutability


def test_frozen():
    design = design_of(TABLE_I["sim1"])
    c = design.coefficients()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.a = (1.0, 2.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        design.viscosity = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        design.robots[0].radius = 1.0
    assert isinstance(c.a, tuple) and isinstance(design.robots, tuple)


def test_coefficients_normalize_to_float_tuples():
    c = Coefficients(np.array([1, 2]), [np.float32(3.0), 4], (0, 0.0))
    assert c.a == (1.0, 2.0) and type(c.a[0]) is float
    assert c.alpha == (3.0, 4.0) and c.e == (0.0, 0.0)
    assert hash(c) == hash(Coefficients((1.0, 2.0), (3.0, 4.0), (0.0, 0.0)))


# ---------------------------------------------------------------------------
# refused values: key, value and rule in the message

SIM1 = TABLE_I["sim1"]
NAN, INF = float("nan"), float("inf")


def _design(**changes):
    kw = {"radius": [0.360e-3, 0.405e-3], "magnetic_ratio": [0.70, 0.97],
          "wall_ratio": [0.5034, 0.4529], "density": None,
          "magnetization": 1.23e6, "viscosity": 0.0211}
    kw.update(changes)
    return Design.from_lists(**kw)


DESIGN_REFUSALS = [
    ({"radius": [0.36e-3, -0.0004]}, "radius[1] = -0.0004 m: must be > 0"),
    ({"radius": [0.0, 0.4e-3]}, "radius[0] = 0 m: must be > 0"),
    ({"radius": [NAN, 0.4e-3]}, "radius[0] = nan m: must be finite"),
    ({"radius": [0.3e-3, INF]}, "radius[1] = inf m: must be finite"),
    ({"radius": [True, 0.4e-3]}, "radius[0] = True m: must be a number"),
    ({"radius": ["1", 0.4e-3]}, "radius[0] = '1' m: must be a number"),
    ({"radius": [0.3e-3]}, "radius = [0.0003]: must be a list of 2 numbers"),
    ({"radius": [0.3e-3, 0.3e-3, 0.3e-3]}, "radius = [0.0003, 0.0003, 0.0003]: must be a list"),
    ({"radius": 0.3e-3}, "radius = 0.0003: must be a list of 2 numbers"),
    ({"radius": "ab"}, "radius = 'ab': must be a list of 2 numbers"),
    ({"radius": [[1.0], [2.0, 3.0]]}, "radius = [[1.0], [2.0, 3.0]]: must be a list"),
    ({"magnetic_ratio": [0.0, 0.5]}, "magnetic_ratio[0] = 0: must be in (0, 1]"),
    ({"magnetic_ratio": [0.5, 1.0000001]}, "magnetic_ratio[1] = 1: must be in (0, 1]"),
    ({"magnetic_ratio": [-0.2, 0.5]}, "magnetic_ratio[0] = -0.2: must be in (0, 1]"),
    ({"magnetic_ratio": [NAN, 0.5]}, "magnetic_ratio[0] = nan: must be finite"),
    ({"magnetic_ratio": [0.5, False]}, "magnetic_ratio[1] = False: must be a number"),
    ({"wall_ratio": [0.5, 0.0]}, "wall_ratio[1] = 0: must be > 0"),
    ({"wall_ratio": [-0.5, 0.4]}, "wall_ratio[0] = -0.5: must be > 0"),
    ({"wall_ratio": [-INF, 0.4]}, "wall_ratio[0] = -inf: must be finite"),
    ({"density": [5700.0, -1.0]}, "density[1] = -1 kg/m^3: must be > 0"),
    ({"density": [5700.0]}, "density = [5700.0]: must be a list of 2 numbers"),
    ({"viscosity": 0.0}, "viscosity = 0 Pa.s: must be > 0"),
    ({"viscosity": -0.0211}, "viscosity = -0.0211 Pa.s: must be > 0"),
    ({"viscosity": NAN}, "viscosity = nan Pa.s: must be finite"),
    ({"viscosity": True}, "viscosity = True Pa.s: must be a number"),
    ({"magnetization": 0.0}, "magnetization = 0 A/m: must be > 0"),
    ({"magnetization": -1.23e6}, "magnetization = -1.23e+06 A/m: must be > 0"),
    ({"magnetization": INF}, "magnetization = inf A/m: must be finite"),
    ({"magnetization": 10**400}, "magnetization = 1000"),
]


@pytest.mark.parametrize(("changes", "message"), DESIGN_REFUSALS)
def test_design_refusals(changes, message):
    with pytest.raises(InputError) as info:
        _design(**changes)
    assert str(info.value).startswith(message), str(info.value)
    assert isinstance(info.value, ValueError)
    key = next(iter(changes))
    assert info.value.key.startswith(key)


@pytest.mark.parametrize("radius", [[1e200, 1e200], [1e-200, 1e-200], [1e-170, 1e-3]])
def test_extreme_designs_are_refused_cleanly(radius):
    """Over/underflow in (1), (4) gives an InputError, not OverflowError/ZeroDivisionError."""
    design = _design(radius=radius)
    with pytest.raises(InputError, match=r"^derived (a|alpha|e|contact_distance)\["
                                         r"|^derived contact_distance") as info:
        design.coefficients()
    assert "out of range" in str(info.value)


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"a": (0.0, 1.0)}, "a[0] = 0: must be > 0"),
        ({"a": (1.0, -255.3)}, "a[1] = -255.3: must be > 0"),
        ({"alpha": (0.0, 1.0)}, "alpha[0] = 0: must be > 0"),
        ({"alpha": (1.0, NAN)}, "alpha[1] = nan: must be finite"),
        ({"e": (-1e-9, 0.0)}, "e[0] = -1e-09: must be >= 0"),
        ({"e": (0.0, INF)}, "e[1] = inf: must be finite"),
        ({"e": (True, 0.0)}, "e[0] = True: must be a number"),
        ({"a": (1.0, 2.0, 3.0)}, "a = (1.0, 2.0, 3.0): must be a list of 2 numbers"),
        ({"a": 1.0}, "a = 1: must be a list of 2 numbers"),
        ({"a": "12"}, "a = '12': must be a list of 2 numbers"),
        ({"alpha": [[1.0], [2.0, 3.0]]}, "alpha = [[1.0], [2.0, 3.0]]: must be a list"),
        ({"contact_distance": -1e-3}, "contact_distance = -0.001 m: must be >= 0"),
    ],
)
def test_coefficients_refusals(kw, message):
    args = {"a": (255.3, 174.6), "alpha": (151.0, 163.0), "e": (3.01e-8, 1.65e-8)}
    args.update(kw)
    with pytest.raises(InputError) as info:
        Coefficients(**args)
    assert str(info.value).startswith(message), str(info.value)


def test_e_zero_is_allowed():
    c = Coefficients((1.0, 2.0), (3.0, 4.0), (0.0, 0.0))
    assert c.chi1 == 0.0
    assert_allclose(c.chi2, 3.0 * 4.0 * (1.0 - 2.0), rtol=1e-15)


def test_magnetic_ratio_one_is_allowed():
    robot = Robot(1e-4, 1.0, 0.5)
    assert robot.density == NDFEB_DENSITY
