"""Physical parameters of two magnetic microrobots and the coefficients of (6).

Paper Section II and Table I. Everything is SI inside:

* drag (1): ``a_i = 9 eta / (2 beta_i rho_i r_i^2)`` [1/s];
* magnetic motive force (2): ``alpha_i = tau_i M / rho_i`` [m/s^2 per T/m];
* magnetic moment ``M_i = 4/3 pi tau_i r_i^3 M`` [A m^2], mass
  ``m_i = rho_i 4/3 pi r_i^3`` [kg];
* dipole interaction (4), (6): ``e_i = 3 mu0 M_1 M_2 / (2 pi m_i)`` [m^5/s^2];
* Proposition 1: ``chi1 = alpha2 e1 + alpha1 e2``, ``chi2 = alpha1 alpha2 (a1 - a2)``,
  ``chi3 = alpha1 - alpha2``, ``chi4 = alpha2 a1 - alpha1 a2``.

:class:`Design` holds the physical robots and fluid; :class:`Coefficients`
holds the normalized coefficients ``a, alpha, e`` directly (the
``[normalized]`` table of a scenario) and is what every later stage uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..base.docstrings import Fragments
from ..base.errors import InputError

__all__ = [
    "finite_number",
    "MU0",
    "NDFEB_DENSITY",
    "PAYLOAD_DENSITY",
    "NDFEB_MAGNETIZATION",
    "default_density",
    "Robot",
    "Design",
    "Coefficients",
    "interaction_coefficient",
    "RowDesign",
]

#: Docstring fragment of the closed forms in a gap jet (ltv.controllability,
#: controllers.backstepping_paper).
DOCS = Fragments(gap_jet="""
    coefficients : Coefficients
        Coefficients of (6).
    f_jet : array_like, shape (>=2, N)
        f [m] and f' [m/s] at N times.""")

#: Vacuum permeability [H/m]: CODATA 2022, the value of ``scipy.constants.mu_0`` (scipy >= 1.15)
#: that the committed reports were computed with, written out so that ``params`` does not
#: import scipy (tests/test_cli_imports.py compares it with scipy's).
MU0 = 1.25663706127e-06
#: Density of NdFeB35 [kg/m^3] (Section VI).
NDFEB_DENSITY = 7500.0
#: Density of the non-magnetic payload [kg/m^3] (Section VI).
PAYLOAD_DENSITY = 1500.0
#: Magnetization of NdFeB35 [A/m] (Table I).
NDFEB_MAGNETIZATION = 1.23e6


def default_density(magnetic_ratio: float) -> float:
    """Density [kg/m^3] of a robot made of ``tau`` NdFeB35 and ``1 - tau`` payload.

    Parameters
    ----------
    magnetic_ratio : float
        tau_m,i, the volume share of magnetic material, in (0, 1].

    Returns
    -------
    float
        ``tau * 7500 + (1 - tau) * 1500`` [kg/m^3] (Section VI).

    Examples
    --------
    >>> from lti_microbots.model.parameters import default_density
    >>> default_density(0.5)
    4500.0
    """
    return magnetic_ratio * NDFEB_DENSITY + (1.0 - magnetic_ratio) * PAYLOAD_DENSITY


def finite_number(key: str, value, unit: str = "") -> float:
    """``value`` as a finite float, or :class:`InputError` naming ``key`` (bools refused).

    Parameters
    ----------
    key : str
        Name of the entry, for the message (``"design.radius[0]"``).
    value : object
        The value to check: an int or a float (numpy scalars included).
    unit : str, optional
        Unit printed after the value in the message.

    Returns
    -------
    float
        ``float(value)``.

    Raises
    ------
    InputError
        If ``value`` is not a number (a bool, a string, None) or is not finite.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise InputError(key, value, "must be a number", unit)
    try:
        value = float(value)
    except OverflowError:  # an int beyond the double range
        raise InputError(key, value, "must be finite (too large for a float)", unit) from None
    if not math.isfinite(value):
        raise InputError(key, value, "must be finite", unit)
    return value


def _is_pair(values) -> bool:
    """True for a flat sequence of exactly 2 items (not a string, not ragged)."""
    if isinstance(values, (str, bytes)):
        return False
    try:
        return np.ndim(values) == 1 and len(values) == 2
    except (TypeError, ValueError):  # ragged nesting, objects numpy cannot shape
        return False


def derived_error(exc: InputError) -> InputError:
    """``exc`` about a coefficient derived from a design: key ``derived <key>``, rule + why."""
    return InputError(f"derived {exc.key}", exc.value,
                      f"{exc.rule} (the design values are out of range)")


def _checked_items(key: str, values, rule: str) -> tuple[float, ...]:
    """The items of ``values`` as finite floats, each ``> 0`` (``rule="pos"``) or ``>= 0``
    (``"nonneg"``), else :class:`InputError` naming ``key[i]``."""
    out = []
    for i, v in enumerate(values):
        v = finite_number(f"{key}[{i}]", v)
        if rule == "pos" and not v > 0:
            raise InputError(f"{key}[{i}]", v, "must be > 0")
        if rule == "nonneg" and not v >= 0:
            raise InputError(f"{key}[{i}]", v, "must be >= 0")
        out.append(v)
    return tuple(out)


def _positive(key: str, value: float, unit: str = "") -> float:
    value = finite_number(key, value, unit)
    if not value > 0:
        raise InputError(key, value, "must be > 0", unit)
    return value


@dataclass(frozen=True)
class Robot:
    """One spherical bead-pulled microrobot.

    Parameters
    ----------
    radius : float
        r_i [m], > 0.
    magnetic_ratio : float
        tau_m,i, share of magnetic material, in (0, 1].
    wall_ratio : float
        beta_i, wall-effect ratio of the drag (1), > 0.
    density : float, optional
        rho_i [kg/m^3]; default ``tau*7500 + (1 - tau)*1500`` (NdFeB35 / payload).
    index : int
        Position in the pair (0 or 1), only used in error messages.
    """

    radius: float
    magnetic_ratio: float
    wall_ratio: float
    density: float | None = None
    index: int = field(default=0, compare=False)

    def __post_init__(self):
        i = self.index
        object.__setattr__(self, "radius", _positive(f"radius[{i}]", self.radius, "m"))
        tau = finite_number(f"magnetic_ratio[{i}]", self.magnetic_ratio)
        if not 0.0 < tau <= 1.0:
            raise InputError(f"magnetic_ratio[{i}]", tau, "must be in (0, 1]")
        object.__setattr__(self, "magnetic_ratio", tau)
        object.__setattr__(
            self, "wall_ratio", _positive(f"wall_ratio[{i}]", self.wall_ratio)
        )
        rho = default_density(tau) if self.density is None else self.density
        object.__setattr__(self, "density", _positive(f"density[{i}]", rho, "kg/m^3"))

    @property
    def volume(self) -> float:
        """Volume 4/3 pi r^3 [m^3]."""
        # products, not **: a huge radius overflows to inf instead of raising
        return 4.0 / 3.0 * math.pi * self.radius * self.radius * self.radius

    @property
    def mass(self) -> float:
        """Mass m_i = rho_i 4/3 pi r_i^3 [kg]."""
        return self.density * self.volume

    def magnetic_moment(self, magnetization: float) -> float:
        """Magnetic moment M_i = 4/3 pi tau_i r_i^3 M [A m^2] for magnetization M [A/m]."""
        return self.magnetic_ratio * self.volume * magnetization


@dataclass(frozen=True)
class Coefficients:
    """Normalized coefficients of the nonlinear model (6).

    Parameters
    ----------
    a : tuple of 2 floats
        Drag coefficients a_i [1/s], > 0.
    alpha : tuple of 2 floats
        Magnetic sensitivities alpha_i [m/s^2 per T/m], > 0.
    e : tuple of 2 floats
        Interaction coefficients e_i [m^5/s^2], >= 0.
    contact_distance : float
        Gap p1 - p2 [m] at or below which the robots touch: r1 + r2 for a
        physical design, 0 for a normalized one.
    """

    a: tuple[float, float]
    alpha: tuple[float, float]
    e: tuple[float, float]
    contact_distance: float = 0.0

    def __post_init__(self):
        for name, rule in (("a", "pos"), ("alpha", "pos"), ("e", "nonneg")):
            values = getattr(self, name)
            if not _is_pair(values):
                raise InputError(name, values, "must be a list of 2 numbers")
            object.__setattr__(self, name, _checked_items(name, values, rule))
        d = finite_number("contact_distance", self.contact_distance, "m")
        if d < 0:
            raise InputError("contact_distance", d, "must be >= 0", "m")
        object.__setattr__(self, "contact_distance", d)

    # --- Proposition 1 -------------------------------------------------
    @property
    def chi1(self) -> float:
        """chi1 = alpha2 e1 + alpha1 e2."""
        return self.alpha[1] * self.e[0] + self.alpha[0] * self.e[1]

    @property
    def chi2(self) -> float:
        """chi2 = alpha1 alpha2 (a1 - a2)."""
        return self.alpha[0] * self.alpha[1] * (self.a[0] - self.a[1])

    @property
    def chi3(self) -> float:
        """chi3 = alpha1 - alpha2."""
        return self.alpha[0] - self.alpha[1]

    @property
    def chi4(self) -> float:
        """chi4 = alpha2 a1 - alpha1 a2."""
        return self.alpha[1] * self.a[0] - self.alpha[0] * self.a[1]

    @property
    def chi(self) -> tuple[float, float, float, float]:
        """(chi1, chi2, chi3, chi4)."""
        return (self.chi1, self.chi2, self.chi3, self.chi4)

    @property
    def same_sensitivity(self) -> bool:
        """True when chi3 = 0 to rounding (alpha1 = alpha2): Lemma 1, case 2."""
        return abs(self.chi3) <= 1e-12 * max(abs(self.alpha[0]), abs(self.alpha[1]))

    def constants(self) -> dict[str, float]:
        """Named constants usable in a gap expression (a1 ... chi4)."""
        a1, a2 = self.a
        al1, al2 = self.alpha
        e1, e2 = self.e
        c1, c2, c3, c4 = self.chi
        return {
            "a1": a1, "a2": a2, "alpha1": al1, "alpha2": al2, "e1": e1, "e2": e2,
            "chi1": c1, "chi2": c2, "chi3": c3, "chi4": c4,
        }

    def as_params(self) -> dict[str, float]:
        """python-control ``params`` dict of the plant: a1 a2 alpha1 alpha2 e1 e2."""
        a1, a2 = self.a
        al1, al2 = self.alpha
        e1, e2 = self.e
        return {"a1": a1, "a2": a2, "alpha1": al1, "alpha2": al2, "e1": e1, "e2": e2}

    def replace(self, **changes) -> Coefficients:
        """Copy with some of a, alpha, e, contact_distance changed."""
        data = {"a": self.a, "alpha": self.alpha, "e": self.e,
                "contact_distance": self.contact_distance}
        data.update(changes)
        return Coefficients(**data)


class _RobotsInFluid:
    """What :class:`Design` and :class:`RowDesign` share: ``robots`` in one fluid.

    The subclasses are frozen dataclasses with the fields ``robots`` (tuple of
    :class:`Robot`), ``magnetization`` [A/m] and ``viscosity`` [Pa s].
    """

    def _check_fluid(self):
        """Set ``magnetization`` and ``viscosity`` to their checked floats (both > 0)."""
        object.__setattr__(
            self, "magnetization", _positive("magnetization", self.magnetization, "A/m")
        )
        object.__setattr__(self, "viscosity", _positive("viscosity", self.viscosity, "Pa.s"))

    @property
    def moments(self) -> tuple[float, ...]:
        """Magnetic moments M_i [A m^2], robot 1 first."""
        return tuple(r.magnetic_moment(self.magnetization) for r in self.robots)

    @property
    def masses(self) -> tuple[float, ...]:
        """Masses m_i [kg], robot 1 first."""
        return tuple(r.mass for r in self.robots)

    def _drag_and_magnetic(self):
        """``(r, a, alpha, moments, masses)`` per robot, as arrays (floating-point errors ignored).

        Radii [m], drag ``a_i = 9 eta / (2 beta_i rho_i r_i^2)`` [1/s] (1), magnetic
        ``alpha_i = tau_i M / rho_i`` [m/s^2 per T/m] (2), moments [A m^2], masses [kg].
        """
        rob = self.robots
        with np.errstate(all="ignore"):  # over/underflow -> inf/0/nan, refused by the callers
            r = np.array([x.radius for x in rob])
            tau = np.array([x.magnetic_ratio for x in rob])
            rho = np.array([x.density for x in rob])
            beta = np.array([x.wall_ratio for x in rob])
            moments = np.array(self.moments)
            masses = np.array(self.masses)
            a = 9.0 * self.viscosity / (2.0 * beta * rho * r**2)
            alpha = tau * self.magnetization / rho
        return r, a, alpha, moments, masses


@dataclass(frozen=True)
class Design(_RobotsInFluid):
    """Two physical robots in a fluid (Table I).

    Parameters
    ----------
    robots : tuple of 2 Robot
        Robot 1 (ahead, p1 > p2) and robot 2.
    magnetization : float
        M [A/m] of the magnetic material, > 0.
    viscosity : float
        eta [Pa s] of the blood, > 0.
    """

    robots: tuple[Robot, Robot]
    magnetization: float = NDFEB_MAGNETIZATION
    viscosity: float = 0.0211

    def __post_init__(self):
        if len(self.robots) != 2:
            raise InputError("robots", len(self.robots), "must be exactly 2 robots")
        object.__setattr__(self, "robots", tuple(self.robots))
        self._check_fluid()

    @classmethod
    def from_lists(cls, radius, magnetic_ratio, wall_ratio, density=None,
                   magnetization=NDFEB_MAGNETIZATION, viscosity=0.0211) -> Design:
        """Build from per-robot lists, as in the ``[design]`` table."""
        for key, values in (("radius", radius), ("magnetic_ratio", magnetic_ratio),
                            ("wall_ratio", wall_ratio), ("density", density)):
            if values is None:
                continue
            if not _is_pair(values):
                raise InputError(key, values, "must be a list of 2 numbers")
        dens = density if density is not None else (None, None)
        robots = tuple(
            Robot(radius[i], magnetic_ratio[i], wall_ratio[i], dens[i], index=i)
            for i in range(2)
        )
        return cls(robots, magnetization, viscosity)

    def coefficients(self) -> Coefficients:
        """The coefficients a, alpha, e of (6) derived from the physics (1), (2), (4).

        Raises
        ------
        InputError
            If the design is so extreme that a derived coefficient is not a
            finite positive double (key ``"derived a[0]"`` etc.).
        """
        r, a, alpha, moments, masses = self._drag_and_magnetic()
        with np.errstate(all="ignore"):  # over/underflow -> inf/0/nan, refused below
            e = 3.0 * MU0 * moments[0] * moments[1] / (2.0 * math.pi * masses)
            contact = r[0] + r[1]
        try:
            return Coefficients(tuple(a.tolist()), tuple(alpha.tolist()), tuple(e.tolist()),
                                float(contact))
        except InputError as exc:
            raise derived_error(exc) from None


# ---------------------------------------------------------------------------
# N robots in a row (the N-generic pieces; the two-robot API above is unchanged)


def interaction_coefficient(*, moment_i: float, moment_j: float, mass_i: float) -> float:
    """Dipole coefficient ``e_ij = 3 mu0 M_i M_j / (2 pi m_i)`` [m^5/s^2] of (4), (6).

    The axial force between two coaxial dipoles ``M_i``, ``M_j`` [A m^2] at
    distance ``d`` is ``3 mu0 M_i M_j / (2 pi d^4)`` (attractive); divided by
    the mass ``m_i`` [kg] of robot ``i`` it is the acceleration ``e_ij / d^4``
    of robot ``i``. For two robots ``e_1 = e_12`` and ``e_2 = e_21``.

    Parameters
    ----------
    moment_i : float
        Magnetic moment M_i of robot i [A m^2].
    moment_j : float
        Magnetic moment M_j of robot j [A m^2].
    mass_i : float
        Mass m_i of robot i [kg].

    Returns
    -------
    float
        e_ij [m^5/s^2].
    """
    return 3.0 * MU0 * moment_i * moment_j / (2.0 * math.pi * mass_i)


def _list_of(key: str, values, length: int | None):
    """``values`` as a list (N >= 2 items, or exactly ``length``), else InputError."""
    if isinstance(values, (str, bytes)) or not isinstance(values, (list, tuple, np.ndarray)):
        raise InputError(key, values, "must be a list of numbers")
    values = list(values)
    if length is None and len(values) < 2:
        raise InputError(key, values, f"must have N >= 2 values (one per robot), not {len(values)}")
    if length is not None and len(values) != length:
        raise InputError(key, values, f"must have {length} values (one per robot), "
                                      f"not {len(values)}")
    return values


@dataclass(frozen=True)
class RowDesign(_RobotsInFluid):
    """N >= 2 physical robots in a row on the vessel axis, in one fluid.

    Parameters
    ----------
    robots : tuple of Robot
        Robot 1 (ahead, p1 > p2 > ... > pN) to robot N.
    magnetization : float
        M [A/m] of the magnetic material, > 0.
    viscosity : float
        eta [Pa s] of the fluid, > 0.
    """

    robots: tuple[Robot, ...]
    magnetization: float = NDFEB_MAGNETIZATION
    viscosity: float = 0.0211

    def __post_init__(self):
        robots = tuple(self.robots)
        if len(robots) < 2:
            raise InputError("robots", len(robots), "must be N >= 2 robots")
        object.__setattr__(self, "robots", robots)
        self._check_fluid()

    @classmethod
    def from_lists(cls, radius, magnetic_ratio, wall_ratio, density=None,
                   magnetization=NDFEB_MAGNETIZATION, viscosity=0.0211) -> RowDesign:
        """Build from per-robot lists of one length N >= 2 (the ``[design]`` table)."""
        radius = _list_of("radius", radius, None)
        n = len(radius)
        magnetic_ratio = _list_of("magnetic_ratio", magnetic_ratio, n)
        wall_ratio = _list_of("wall_ratio", wall_ratio, n)
        dens = [None] * n if density is None else _list_of("density", density, n)
        robots = tuple(Robot(radius[i], magnetic_ratio[i], wall_ratio[i], dens[i], index=i)
                       for i in range(n))
        return cls(robots, magnetization, viscosity)

    @property
    def n_robots(self) -> int:
        """Number of robots N."""
        return len(self.robots)

    def pair(self) -> Design:
        """The two-robot :class:`Design` (N = 2 only)."""
        if self.n_robots != 2:
            raise InputError("n_robots", self.n_robots, "must be 2 for a two-robot Design")
        return Design(self.robots, self.magnetization, self.viscosity)

    def coefficient_arrays(self):
        """``(a (N,), alpha (N,), e_matrix (N, N), contact (N-1,))`` of the row's dynamics.

        The formulas are those of :meth:`Design.coefficients`, written in the
        same order (so N = 2 gives the same floats): drag ``a_i`` [1/s] (1),
        magnetic ``alpha_i`` [m/s^2 per T/m] (2), ``e_matrix[i, j] = e_ij``
        (:func:`interaction_coefficient`, zero diagonal) [m^5/s^2] and the
        neighbour contact distances ``r_i + r_{i+1}`` [m].
        """
        r, a, alpha, moments, masses = self._drag_and_magnetic()
        with np.errstate(all="ignore"):
            n = r.size
            e = np.zeros((n, n))
            for i in range(n):
                for j in range(n):
                    if i != j:  # the pair product in index order, as Design.coefficients
                        lo, hi = min(i, j), max(i, j)
                        e[i, j] = 3.0 * MU0 * moments[lo] * moments[hi] / (2.0 * math.pi
                                                                          * masses[i])
            contact = r[:-1] + r[1:]
        return a, alpha, e, contact
