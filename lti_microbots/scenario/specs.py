"""The validated tables of a scenario: reference, controller, simulation, maneuver.

Frozen dataclasses, their defaults and :class:`MissingTable` (a table the
file does not have). A core module: :mod:`lti_microbots.scenario.checks`
builds them from the raw TOML tables and :mod:`lti_microbots.scenario.load`
(the public entry) re-exports every name here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType

import numpy as np

from ..base.errors import InputError

__all__ = [
    "REFERENCE_STARTS",
    "DEFAULT_OPTIMAL_JOIN_TIME",
    "DEFAULT_JOIN_TIME",
    "ReferenceSpec",
    "CONTROLLER_KINDS",
    "DEFAULT_SCALES",
    "DEFAULT_INTEGRAL_TIME",
    "ControllerSpec",
    "SimulationSpec",
    "MissingTable",
    "DEFAULT_MANEUVER_INTERVALS",
    "DEFAULT_MANEUVER_MARGIN",
    "ManeuverSpec",
]


#: Where the reference starts: the scenario's x_r(0); the measured initial state x0 (a coast,
#: then a Lemma 1 join of the gap); or an optimal plan from x0 onto the reference itself.
REFERENCE_STARTS = ("reference", "measured", "optimal")
#: Default time [s] in which a reference planned from the measured state joins f(t).
DEFAULT_JOIN_TIME = 1.0
#: Default join time [s] of ``start = "optimal"`` (sim2's shortest join at |u| <= 0.18 T/m is
#: about 1.4 s: 2 s leaves the plan room below the bound).
DEFAULT_OPTIMAL_JOIN_TIME = 2.0


@dataclass(frozen=True)
class ReferenceSpec:
    """The ``[reference]`` table: the initial reference state of robot 1.

    ``start = "measured"`` plans instead a reference that starts at the
    initial state ``simulation.x0``: it coasts under u = 0 for ``coast_time``
    (None: 10 / min(a_i)), then its gap joins f(t) ``join_time`` later.
    ``start = "optimal"`` solves the minimum-energy plan of (6) from ``x0`` onto
    the reference's own state at ``join_time``
    (:func:`lti_microbots.planning.optimal_join.optimal_join_reference`). Without
    ``start``, the controller kind's default applies (``optimal`` for tvlqr and
    lqg when x0 is off the reference, else ``reference``).

    Attributes
    ----------
    x1 : float
        Initial reference position of robot 1, x_r1(0) [m].
    v1 : float or None
        Initial reference velocity of robot 1, xdot_r1(0) [m/s] (None: not used).
    start : str or None
        ``"reference"`` (plan from ``x1``, ``v1``), ``"measured"`` or ``"optimal"``
        (from ``simulation.x0``); None: the controller kind's default.
    join_time : float or None
        Time [s] at which a measured or optimal start joins (None: the start's
        default, :meth:`join_time_for`).
    coast_time : float or None
        Coasting time [s] of the measured start under u = 0 (None: 10 / min(a_i)).
    """

    x1: float
    v1: float | None = None
    start: str | None = None
    join_time: float | None = None
    coast_time: float | None = None

    def join_time_for(self, start: str) -> float:
        """The join time in force for ``start`` [s]: ``join_time``, else the start's default
        (:data:`DEFAULT_OPTIMAL_JOIN_TIME` for ``"optimal"``, :data:`DEFAULT_JOIN_TIME`)."""
        if self.join_time is not None:
            return self.join_time
        return DEFAULT_OPTIMAL_JOIN_TIME if start == "optimal" else DEFAULT_JOIN_TIME


#: The built-in controller kinds (the paper's backstepping is the default); the registry
#: (:func:`lti_microbots.controllers.registry.kind_names`) holds every registered kind.
CONTROLLER_KINDS = ("backstepping", "tvlqr", "lqg", "adaptive", "nmpc")
#: Default physical scales of the tvlqr/lqg weights: 1 mm, 10 mm/s, and the input
#: scale u_max (0.2 T/m without a limit).
DEFAULT_SCALES = {"position_scale": 1e-3, "velocity_scale": 1e-2, "input_scale": 0.2}
#: The integral state's default scale is position_scale x this time [s].
DEFAULT_INTEGRAL_TIME = 0.1


@dataclass(frozen=True)
class ControllerSpec:
    """The controller: its kind, the backstepping gains, the actuator limit, the LQR weights.

    Attributes
    ----------
    gains : tuple of 4 floats or None
        k_1..k_4 > 0 of Proposition 2 (required by ``backstepping``).
    u_max : float or None
        Actuator limit [T/m] (None: no limit).
    kind : str
        ``"backstepping"`` (default), ``"tvlqr"`` or ``"lqg"``.
    position_scale, velocity_scale, input_scale : float
        Weights of ``tvlqr``/``lqg``: ``Q = diag(1/scale^2)`` on the position
        [m] and velocity [m/s] errors, ``R = 1/input_scale^2`` [T/m] (None:
        ``u_max``, or 0.2 T/m without a limit).
    integral : bool
        Integral action on the mean position error (``tvlqr``/``lqg``).
    integral_scale : float or None
        Scale [m s] of the integral state's weight (None: position_scale x 0.1 s).
    adapt, adapt_spread, adapt_vf_std, adapt_schedule : optional
        ``adaptive``: estimated parameters (names), prior relative std, prior
        std of vf [m/s], first-order gain re-design (docs/adaptive.md).
    options : mapping
        The keys other controller kinds bring (read-only; :meth:`option`).
    """

    gains: tuple[float, ...] | None = None
    u_max: float | None = None
    kind: str = "backstepping"
    position_scale: float = DEFAULT_SCALES["position_scale"]
    velocity_scale: float = DEFAULT_SCALES["velocity_scale"]
    input_scale: float | None = None
    integral: bool = False
    integral_scale: float | None = None
    adapt: tuple | None = None
    adapt_spread: float | None = None
    adapt_vf_std: float | None = None
    adapt_schedule: bool | None = None
    options: Mapping = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))

    def __reduce__(self):  # the read-only options travel as a plain dict
        return (type(self), tuple(dict(self.options) if f.name == "options"
                                  else getattr(self, f.name) for f in fields(self)))

    def option(self, name: str):
        """The value of a key a controller kind brings (its default when absent).

        Parameters
        ----------
        name : str
            The key (:class:`~lti_microbots.controllers.registry.OptionSpec`).

        Returns
        -------
        object
            The value.
        """
        if name in self.options:
            return self.options[name]
        from ..controllers.registry import option_specs

        spec = option_specs().get(name)
        if spec is None:
            raise InputError(f"controller.{name}", "<unknown>", "is not a key of any "
                             "controller kind")
        return spec.default

    @property
    def input_weight_scale(self) -> float:
        """The input scale in use [T/m]."""
        if self.input_scale is not None:
            return self.input_scale
        return self.u_max if self.u_max is not None else DEFAULT_SCALES["input_scale"]

    @property
    def integral_weight_scale(self) -> float | None:
        """The integral state's scale [m s], None without integral action."""
        if not self.integral:
            return None
        if self.integral_scale is not None:
            return self.integral_scale
        return self.position_scale * DEFAULT_INTEGRAL_TIME


@dataclass(frozen=True)
class SimulationSpec:
    """Sampled-data simulation settings (docs/contract.md section 2).

    Attributes
    ----------
    x0 : tuple of 4 floats
        Initial state [p1, p2, v1, v2] [m, m, m/s, m/s].
    duration : float
        Horizon [s].
    sample_time : float
        Controller period Ts [s].
    noise_std : tuple of 4 floats
        Measurement noise std per state [m, m, m/s, m/s].
    seed : int
        Random generator seed.
    stats_window : tuple of 2 floats
        Window of the tracking statistics [s].
    vf : float
        Constant blood velocity [m/s] acting on the true plant, unknown to the
        controller (default 0).
    """

    x0: tuple[float, float, float, float]
    duration: float
    sample_time: float
    noise_std: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    seed: int = 0
    stats_window: tuple[float, float] | None = None
    vf: float = 0.0


class MissingTable:
    """Stands for a table the scenario file does not have (or that does not apply).

    Tables other than ``[design]``/``[normalized]`` and ``name`` are optional at
    load (``params`` needs nothing else); a command that uses one that is
    missing reads an attribute of this object, which raises
    :class:`InputError` naming the table: ``[simulation] = '<missing>': is
    required by this command``.

    Parameters
    ----------
    table : str
        Name of the table (``"simulation"``) or of the two-robot quantity.
    rule : str, optional
        The message; default "is required by this command".
    value : str, optional
        The value shown in the message (default ``"<missing>"``).

    Raises
    ------
    InputError
        On reading any attribute.
    """

    def __init__(self, table: str, rule: str = "is required by this command", value="<missing>"):
        self._table, self._rule, self._value = table, rule, value

    def __getattr__(self, name):
        if name.startswith("__") or name in ("_table", "_rule", "_value"):
            raise AttributeError(name)
        key = f"[{self._table}]" if self._value == "<missing>" else self._table
        raise InputError(key, self._value, self._rule)

    def __repr__(self):
        return f"MissingTable({self._table!r})"

    def __eq__(self, other):  # two scenarios without the same table are equal there
        if not isinstance(other, MissingTable):
            return NotImplemented
        return (self._table, self._rule, self._value) == (other._table, other._rule,
                                                          other._value)

    def __hash__(self):
        return hash((MissingTable, self._table, self._rule, str(self._value)))


#: Default number of piecewise-constant input pieces of a maneuver.
DEFAULT_MANEUVER_INTERVALS = 40
#: Default clearance [m] a planned maneuver keeps above every contact distance.
DEFAULT_MANEUVER_MARGIN = 0.1e-3


@dataclass(frozen=True)
class ManeuverSpec:
    """The ``[maneuver]`` table: change every neighbour gap by ``gap_change`` in ``duration``.

    Attributes
    ----------
    positions : tuple of N floats
        Initial positions p_i(0) [m], p1 > p2 > ... > pN.
    velocities : tuple of N floats
        Initial velocities v_i(0) [m/s] (default 0).
    gap_change : tuple of N-1 floats
        Wanted change [m] of each gap p_i - p_{i+1} at the end (a scalar in
        the file applies to every gap).
    duration : float
        Maneuver time T [s]; at T the gaps are ``gap(0) + gap_change``.
    intervals : int
        Number of equal pieces of the piecewise-constant input u(t).
    margin : float
        Clearance [m] the planned gaps keep above the contact distances.
    settle : bool
        Also require equal velocities at T (the robots move together).
    """

    positions: tuple[float, ...]
    velocities: tuple[float, ...]
    gap_change: tuple[float, ...]
    duration: float
    intervals: int = DEFAULT_MANEUVER_INTERVALS
    margin: float = DEFAULT_MANEUVER_MARGIN
    settle: bool = False

    @property
    def x0(self) -> np.ndarray:
        """Initial state ``[p; v]`` (2N,) [m, m/s]."""
        return np.array(self.positions + self.velocities)
