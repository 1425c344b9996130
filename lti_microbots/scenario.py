"""Scenario files (TOML): one two-robot problem end to end.

The format is fixed by ``docs/contract.md`` section 1; see the README for the
full table of keys. A scenario is untrusted input: it is parsed with
:mod:`tomllib`, every value is checked against its rule, and the gap formula
goes through the whitelist parser of :mod:`lti_microbots.expressions`;
nothing in the file is ever evaluated as code.

Two built-in scenarios, ``sim1`` and ``sim2`` (Table I of the paper), ship in
the package; :func:`load_scenario` takes such a name or a path.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import InputError
from .expressions import TimeFunction
from .limits import check_magnitudes
from .parameters import Coefficients, Design, RowDesign, finite_number
from .row import RowCoefficients
from .sensing_table import SensingSpec, sensing_spec

__all__ = [
    "BUILTIN_SCENARIOS",
    "ReferenceSpec",
    "ControllerSpec",
    "SimulationSpec",
    "Scenario",
    "ManeuverSpec",
    "MissingTable",
    "load_scenario",
    "scenario_from_dict",
    "scenario_from_text",
]

BUILTIN_SCENARIOS = ("sim1", "sim2")

_SCHEMA = {
    "": {"name": True, "description": False, "design": False, "normalized": False,
         "gap": False, "reference": False, "controller": False, "simulation": False,
         "truth": False, "maneuver": False, "sensing": False},
    "design": {"radius": True, "magnetic_ratio": True, "magnetization": True,
               "density": False, "wall_ratio": True, "viscosity": True},
    "normalized": {"a": True, "alpha": True, "e": False, "e_matrix": False},
    "truth": {"a": True, "alpha": True, "e": True, "contact_distance": False},
    "gap": {"expr": True},
    "reference": {"x1": True, "v1": False, "start": False, "join_time": False,
                  "coast_time": False},
    "controller": {"gains": False, "u_max": False, "kind": False, "position_scale": False,
                   "velocity_scale": False, "input_scale": False, "integral": False,
                   "integral_scale": False, "adapt": False, "adapt_spread": False,
                   "adapt_vf_std": False, "adapt_schedule": False},
    "simulation": {"x0": True, "duration": True, "sample_time": True, "noise_std": False,
                   "seed": False, "stats_window": False, "vf": False},
    "maneuver": {"positions": True, "velocities": False, "gap_change": True, "duration": True,
                 "intervals": False, "margin": False, "settle": False},
}
#: Tables later stages add to the format; accepted and kept as raw dicts.
_EXTENSION_TABLES = ("observer",)


#: Where the reference starts: the scenario's x_r(0), or the measured initial state x0.
REFERENCE_STARTS = ("reference", "measured")
#: Default time [s] in which a reference planned from the measured state joins f(t).
DEFAULT_JOIN_TIME = 1.0


@dataclass(frozen=True)
class ReferenceSpec:
    """The ``[reference]`` table: the initial reference state of robot 1.

    ``start = "measured"`` plans instead a reference that starts at the
    initial state ``simulation.x0``: it coasts under u = 0 for ``coast_time``
    (None: 10 / min(a_i)), then its gap joins f(t) ``join_time`` later.

    Attributes
    ----------
    x1 : float
        Initial reference position of robot 1, x_r1(0) [m].
    v1 : float or None
        Initial reference velocity of robot 1, xdot_r1(0) [m/s] (None: not used).
    start : str
        ``"reference"`` (plan from ``x1``, ``v1``) or ``"measured"`` (from ``simulation.x0``).
    join_time : float
        Time [s] the measured start's gap takes to join f(t).
    coast_time : float or None
        Coasting time [s] of the measured start under u = 0 (None: 10 / min(a_i)).
    """

    x1: float
    v1: float | None = None
    start: str = "reference"
    join_time: float = DEFAULT_JOIN_TIME
    coast_time: float | None = None


#: Controllers of ``[controller] kind`` (the paper's backstepping is the default).
CONTROLLER_KINDS = ("backstepping", "tvlqr", "lqg", "adaptive")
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


@dataclass(frozen=True)
class Scenario:
    """A validated two-robot (or N-robot row) problem.

    Attributes
    ----------
    name : str
        Scenario name (untrusted text; :func:`lti_microbots.reports.file_stem` makes file names).
    description : str
        Free text.
    coefficients : Coefficients
        The a, alpha, e of (6), derived from ``design`` or given normalized.
    design : Design or None
        The physical robots, when the file has a ``[design]`` table.
    gap : TimeFunction
        Reference gap f(t) = x_r1(t) - x_r2(t) [m], with exact derivatives.
    reference : ReferenceSpec
        The ``[reference]`` table.
    controller : ControllerSpec
        The ``[controller]`` table.
    simulation : SimulationSpec
        The ``[simulation]`` table.
    extensions : dict
        Raw extension tables (e.g. ``observer``), validated by their users.
    source : str
        Built-in name or file path it came from.
    truth : Coefficients or None
        Optional ``[truth]`` table: the coefficients of the TRUE plant when it
        differs from the model the controller is designed on (``coefficients``),
        e.g. a Monte Carlo run replayed from its file. ``simulate`` integrates
        this plant; the reference and gains stay those of ``coefficients``.
    sensing : lti_microbots.sensing_table.SensingSpec or None
        The ``[sensing]`` table (measurement period, delay, noise, artifact).
    row : RowCoefficients or None
        The coefficients of an N-robot row (``[row]`` or a row ``[design]``).
    row_design : RowDesign or None
        The physical robots of a row, when given by design.
    maneuver : ManeuverSpec or None
        The ``[maneuver]`` table of a row (target gaps, horizon).
    """

    name: str
    description: str
    coefficients: Coefficients
    design: Design | None
    gap: TimeFunction
    reference: ReferenceSpec
    controller: ControllerSpec
    simulation: SimulationSpec
    extensions: dict = field(default_factory=dict, compare=False)
    source: str = ""
    truth: Coefficients | None = None
    sensing: SensingSpec | None = None  # the [sensing] table (sensing_table.py)
    row: RowCoefficients | None = None
    row_design: RowDesign | None = None
    maneuver: ManeuverSpec | None = None

    @property
    def n_robots(self) -> int:
        """Number of robots N (2 for the paper's problem)."""
        return 2 if self.row is None else self.row.n_robots

    @property
    def plant_coefficients(self) -> Coefficients:
        """The coefficients of the plant that is simulated (``truth`` if given)."""
        return self.coefficients if self.truth is None else self.truth

    def with_simulation(self, **changes) -> Scenario:
        """Copy with some simulation settings changed (validated and normalized again).

        ``noise_std`` may be a scalar (the same std on all four states).
        """
        sim = _check_simulation(replace(self.simulation, **changes),
                                self.coefficients if self.n_robots == 2 else self.row)
        return _check_limits(replace(self, simulation=sim))

    def with_reference(self, **changes) -> Scenario:
        """Copy with some ``[reference]`` settings changed (``start``, ``join_time``, ...)."""
        ref = replace(self.reference, **changes)
        if ref.start not in REFERENCE_STARTS:
            raise InputError("reference.start", ref.start,
                             f"must be one of {', '.join(REFERENCE_STARTS)}")
        for key in ("join_time", "coast_time"):
            v = getattr(ref, key)
            if v is None:
                continue
            low_ok = v >= 0 if key == "coast_time" else v > 0
            if not (np.isfinite(v) and low_ok):
                rule = "must be >= 0" if key == "coast_time" else "must be > 0"
                raise InputError(f"reference.{key}", v, rule, "s")
        return replace(self, reference=ref)

    def with_controller(self, **changes) -> Scenario:
        """Copy with some controller settings changed (validated and normalized again)."""
        ctl = _check_controller(replace(self.controller, **changes))
        return _check_limits(replace(self, controller=ctl))


# ---------------------------------------------------------------------------
# value checks


#: Units of the [design] keys, for messages re-raised from :mod:`.parameters`.
_DESIGN_UNITS = {"radius": "m", "density": "kg/m^3", "magnetization": "A/m",
                 "viscosity": "Pa.s", "a": "1/s", "alpha": "m/s^2 per T/m", "e": "m^5/s^2",
                 "contact_distance": "m"}


def _number(key, value, unit="") -> float:
    return finite_number(key, value, unit)


def _numbers(key, value, length, unit="") -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)):
        raise InputError(key, value, f"must be a list of {length} numbers", unit)
    if len(value) != length:
        raise InputError(key, list(value), f"must have {length} values, not {len(value)}", unit)
    return tuple(_number(f"{key}[{i}]", v, unit) for i, v in enumerate(value))


def _positive_all(key, values, unit=""):
    for i, v in enumerate(values):
        if not v > 0:
            raise InputError(f"{key}[{i}]", v, "must be > 0", unit)


def _check_keys(data: dict, table: str):
    allowed = _SCHEMA[table]
    prefix = f"{table}." if table else ""
    for key in data:
        if key not in allowed and not (table == "" and key in _EXTENSION_TABLES):
            names = ", ".join(sorted(allowed))
            shown = key if key.isidentifier() else repr(key)  # a key from the file: quote it
            raise InputError(f"{prefix}{shown}", data[key],
                             f"unknown key (allowed in [{table or 'top level'}]: {names})")
    for key, required in allowed.items():
        if required and key not in data:
            where = f"[{table}]" if table else "the top level"
            raise InputError(f"{prefix}{key}", "<missing>", f"is required in {where}")


def _table(data, key) -> dict:
    value = data[key]
    if not isinstance(value, dict):
        raise InputError(key, value, "must be a table")
    _check_keys(value, key)
    return value


def _check_controller(ctl: ControllerSpec) -> ControllerSpec:
    """Validate ``ctl``; return it normalized (tuples of floats)."""
    if not isinstance(ctl.kind, str) or ctl.kind not in CONTROLLER_KINDS:
        raise InputError("controller.kind", ctl.kind,
                         f"must be one of {', '.join(CONTROLLER_KINDS)}")
    gains = None
    if ctl.gains is not None:
        gains = _numbers("controller.gains", ctl.gains, 4)
        _positive_all("controller.gains", gains)
    elif ctl.kind == "backstepping":
        raise InputError("controller.gains", "<missing>",
                         "is required with kind = 'backstepping'")
    u_max = None
    if ctl.u_max is not None:
        u_max = _number("controller.u_max", ctl.u_max, "T/m")
        if not u_max > 0:
            raise InputError("controller.u_max", u_max, "must be > 0", "T/m")
    scales = {}
    for key, unit in (("position_scale", "m"), ("velocity_scale", "m/s"),
                      ("input_scale", "T/m"), ("integral_scale", "m s")):
        v = getattr(ctl, key)
        if v is None:
            scales[key] = None
            continue
        v = _number(f"controller.{key}", v, unit)
        if not v > 0:
            raise InputError(f"controller.{key}", v, "must be > 0 (a weight is 1/scale^2)",
                             unit)
        scales[key] = v
    if not isinstance(ctl.integral, bool):
        raise InputError("controller.integral", ctl.integral, "must be true or false")
    adapt = ctl.adapt
    if adapt is not None:
        from .augmented import check_parameters

        adapt = check_parameters(list(adapt) if isinstance(adapt, (list, tuple)) else adapt)
    extra = {}
    for key, unit, hi in (("adapt_spread", "", 1.0), ("adapt_vf_std", "m/s", None)):
        v = getattr(ctl, key)
        if v is not None:
            v = _number(f"controller.{key}", v, unit)
            if not (v > 0 and (hi is None or v < hi)):
                raise InputError(f"controller.{key}", v,
                                 "must be > 0" + ("" if hi is None else f" and < {hi:g}"), unit)
        extra[key] = v
    if ctl.adapt_schedule is not None and not isinstance(ctl.adapt_schedule, bool):
        raise InputError("controller.adapt_schedule", ctl.adapt_schedule,
                         "must be true or false")
    return ControllerSpec(gains, u_max, ctl.kind, scales["position_scale"],
                          scales["velocity_scale"], scales["input_scale"], ctl.integral,
                          scales["integral_scale"], adapt, extra["adapt_spread"],
                          extra["adapt_vf_std"], ctl.adapt_schedule)


def _check_row_order(key: str, positions, contact) -> None:
    """Robots in order and not touching: ``p_i - p_{i+1} > contact[i]`` for every i."""
    for i in range(len(positions) - 1):
        gap = positions[i] - positions[i + 1]
        if not gap > contact[i]:
            rule = (f"must satisfy p{i + 1} - p{i + 2} > r{i + 1} + r{i + 2} = {contact[i]:.6g} m"
                    if contact[i] > 0 else f"must satisfy p{i + 1} > p{i + 2}")
            raise InputError(key, list(positions),
                             f"{rule} (robots in order p1 > p2 > ... > pN, not overlapping at "
                             f"t = 0; here p{i + 1} - p{i + 2} = {gap:.6g} m)")


def _check_simulation(sim: SimulationSpec, coefficients) -> SimulationSpec:
    """Validate ``sim``; return it normalized (tuples of floats, 2N noise values).

    ``coefficients`` is the two-robot :class:`Coefficients` or, for N > 2, the
    :class:`RowCoefficients`.
    """
    if isinstance(coefficients, RowCoefficients):
        return _check_row_simulation(sim, coefficients)
    x0 = _numbers("simulation.x0", sim.x0, 4)
    gap = x0[0] - x0[1]
    if not gap > coefficients.contact_distance:
        rule = ("must satisfy p1 - p2 > r1 + r2 = "
                f"{coefficients.contact_distance:.6g} m (robot 1 ahead, not touching)"
                if coefficients.contact_distance > 0 else "must satisfy p1 > p2 (robot 1 ahead)")
        raise InputError("simulation.x0", list(x0), rule)
    duration = _number("simulation.duration", sim.duration, "s")
    if not duration > 0:
        raise InputError("simulation.duration", duration, "must be > 0", "s")
    sample_time = _number("simulation.sample_time", sim.sample_time, "s")
    if not sample_time > 0:
        raise InputError("simulation.sample_time", sample_time, "must be > 0", "s")
    if sample_time > duration:
        raise InputError("simulation.sample_time", sample_time,
                         f"must be <= duration = {duration:.6g} s", "s")
    if isinstance(sim.noise_std, (list, tuple)):
        noise = _numbers("simulation.noise_std", sim.noise_std, 4)
    else:
        noise = (_number("simulation.noise_std", sim.noise_std),) * 4
    for i, v in enumerate(noise):
        if not v >= 0:
            key = f"simulation.noise_std[{i}]" if isinstance(sim.noise_std, (list, tuple)) \
                else "simulation.noise_std"
            raise InputError(key, v, "must be >= 0")
    seed = sim.seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError("simulation.seed", seed, "must be an integer >= 0")
    window = sim.stats_window
    if window is not None:
        window = _numbers("simulation.stats_window", window, 2, "s")
        lo, hi = window
        if not 0 <= lo <= hi <= duration:
            raise InputError("simulation.stats_window", list(window),
                             f"must satisfy 0 <= start <= end <= duration = {duration:.6g} s")
    vf = _number("simulation.vf", sim.vf, "m/s")
    return SimulationSpec(x0, duration, sample_time, noise, int(seed), window, vf)


def _check_limits(scenario: Scenario) -> Scenario:
    """The work limits and magnitude rules of :mod:`.limits` (docs/limits.md)."""
    if scenario.n_robots > 2:
        return scenario  # N-robot rows: the maneuver planner bounds its own work

    def present(part):
        return None if isinstance(part, MissingTable) else part

    check_magnitudes({"coefficients": scenario.coefficients,
                      "design": scenario.design is not None, "truth": scenario.truth,
                      "gap": present(scenario.gap), "reference": present(scenario.reference),
                      "controller": present(scenario.controller),
                      "simulation": present(scenario.simulation)})
    return scenario


def _check_row_simulation(sim: SimulationSpec, row: RowCoefficients) -> SimulationSpec:
    """:func:`_check_simulation` for N > 2 robots (x0 and noise_std of 2N values)."""
    n = row.n_states
    x0 = _numbers("simulation.x0", sim.x0, n)
    _check_row_order("simulation.x0", x0[: n // 2], row.contact_distances)
    four = _check_simulation(SimulationSpec(
        (1.0, 0.0, 0.0, 0.0), sim.duration, sim.sample_time,
        sim.noise_std if not isinstance(sim.noise_std, (list, tuple)) else 0.0,
        sim.seed, sim.stats_window, sim.vf), Coefficients((1.0, 1.0), (1.0, 1.0), (0.0, 0.0)))
    if isinstance(sim.noise_std, (list, tuple)):
        noise = _numbers("simulation.noise_std", sim.noise_std, n)
        for i, v in enumerate(noise):
            if not v >= 0:
                raise InputError(f"simulation.noise_std[{i}]", v, "must be >= 0")
    else:
        noise = (four.noise_std[0],) * n
    return replace(four, x0=x0, noise_std=noise)


def _check_maneuver(m: dict, row: RowCoefficients) -> ManeuverSpec:
    """Validate a ``[maneuver]`` table against the row."""
    n = row.n_robots
    pos = _numbers("maneuver.positions", m["positions"], n, "m")
    _check_row_order("maneuver.positions", pos, row.contact_distances)
    vel = _numbers("maneuver.velocities", m["velocities"], n, "m/s") if "velocities" in m \
        else (0.0,) * n
    change = m["gap_change"]
    if isinstance(change, (list, tuple)):
        change = _numbers("maneuver.gap_change", change, n - 1, "m")
    else:
        change = (_number("maneuver.gap_change", change, "m"),) * (n - 1)
    margin = _number("maneuver.margin", m.get("margin", DEFAULT_MANEUVER_MARGIN), "m")
    if not margin >= 0:
        raise InputError("maneuver.margin", margin, "must be >= 0", "m")
    for i, dg in enumerate(change):
        target = pos[i] - pos[i + 1] + dg
        if not target > row.contact_distances[i] + margin:
            raise InputError(f"maneuver.gap_change[{i}]", dg,
                             f"must leave the final gap p{i + 1} - p{i + 2} = {target:.6g} m > "
                             f"contact + margin = {row.contact_distances[i] + margin:.6g} m", "m")
    duration = _number("maneuver.duration", m["duration"], "s")
    if not duration > 0:
        raise InputError("maneuver.duration", duration, "must be > 0", "s")
    intervals = m.get("intervals", DEFAULT_MANEUVER_INTERVALS)
    if isinstance(intervals, bool) or not isinstance(intervals, int) or not 1 <= intervals <= 2000:
        raise InputError("maneuver.intervals", intervals, "must be an integer in [1, 2000]")
    settle = m.get("settle", False)
    if not isinstance(settle, bool):
        raise InputError("maneuver.settle", settle, "must be true or false")
    return ManeuverSpec(pos, vel, change, duration, intervals, margin, settle)


def _two_robots_only(n: int, what: str) -> MissingTable:
    return MissingTable("n_robots", f"{what} exists for two robots only (Lemma 1, Proposition "
                        "1, the backstepping law); an N-robot row has params and the "
                        "[maneuver] of `lti-microbots plan`", value=n)


# ---------------------------------------------------------------------------
# loading


def scenario_from_dict(data: dict, source: str = "<dict>") -> Scenario:
    """Validate a parsed TOML document and build a :class:`Scenario`.

    Parameters
    ----------
    data : dict
        The parsed document (untrusted; never evaluated).
    source : str, optional
        Where it came from, for :attr:`Scenario.source` (default ``"<dict>"``).

    Returns
    -------
    Scenario
        The validated scenario (SI units inside).

    Raises
    ------
    InputError
        On any violated rule; the message names the key, the value and the rule.
    """
    if not isinstance(data, dict):
        raise InputError("scenario", data, "must be a TOML document (a table)")
    _check_keys(data, "")
    name = data["name"]
    if not isinstance(name, str) or not name.strip():
        raise InputError("name", name, "must be a non-empty string")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise InputError("description", description, "must be a string")

    has_design, has_norm = "design" in data, "normalized" in data
    if has_design == has_norm:
        raise InputError("design/normalized", "both" if has_design else "neither",
                         "exactly one of [design] and [normalized] is required")
    design = row_design = None
    if has_design:
        d = _table(data, "design")
        n_rob = _row_length("design.radius", d["radius"])
        radius = _numbers("design.radius", d["radius"], n_rob, "m")
        ratio = _numbers("design.magnetic_ratio", d["magnetic_ratio"], n_rob)
        wall = _numbers("design.wall_ratio", d["wall_ratio"], n_rob)
        density = _numbers("design.density", d["density"], n_rob, "kg/m^3") if "density" in d \
            else None
        magnetization = _number("design.magnetization", d["magnetization"], "A/m")
        viscosity = _number("design.viscosity", d["viscosity"], "Pa.s")
        try:
            if n_rob == 2:  # first: the two-robot messages stay as they were
                design = Design.from_lists(radius, ratio, wall, density, magnetization,
                                           viscosity)
                coefficients = design.coefficients()
            row_design = RowDesign.from_lists(radius, ratio, wall, density, magnetization,
                                              viscosity)
            row = RowCoefficients.from_design(row_design)
        except InputError as exc:
            base = exc.key.removeprefix("derived ").split("[")[0]
            key = exc.key if exc.key.startswith("derived ") else f"design.{exc.key}"
            raise InputError(key, exc.value, exc.rule, _DESIGN_UNITS.get(base, "")) from None
    else:
        nt = _table(data, "normalized")
        n_rob = _row_length("normalized.a", nt["a"])
        a = _numbers("normalized.a", nt["a"], n_rob, "1/s")
        alpha = _numbers("normalized.alpha", nt["alpha"], n_rob, "m/s^2 per T/m")
        if ("e" in nt) == ("e_matrix" in nt):
            raise InputError("normalized.e/e_matrix", "both" if "e" in nt else "neither",
                             "exactly one of e (two robots) and e_matrix (N x N) is required")
        try:
            if "e" in nt:
                if n_rob != 2:
                    raise InputError("normalized.e", nt["e"], f"is for two robots; with N = "
                                     f"{n_rob} robots give e_matrix ({n_rob} x {n_rob})")
                e = _numbers("normalized.e", nt["e"], 2, "m^5/s^2")
                coefficients = Coefficients(a, alpha, e)
                row = RowCoefficients.from_coefficients(coefficients)
            else:
                em = nt["e_matrix"]
                if not isinstance(em, (list, tuple)) or len(em) != n_rob:
                    raise InputError("normalized.e_matrix", em,
                                     f"must be an {n_rob} x {n_rob} matrix (a list of {n_rob} "
                                     "lists)", "m^5/s^2")
                em = tuple(_numbers(f"normalized.e_matrix[{i}]", r, n_rob, "m^5/s^2")
                           for i, r in enumerate(em))
                row = RowCoefficients(a, alpha, em)
                if n_rob == 2:
                    coefficients = row.pair()
        except InputError as exc:
            if exc.key.startswith("normalized."):
                raise
            base = exc.key.split("[")[0]
            raise InputError(f"normalized.{exc.key}", exc.value, exc.rule,
                             _DESIGN_UNITS.get(base, "")) from None
    if n_rob > 2:
        coefficients = _two_robots_only(n_rob, "Coefficients (a1, a2, e1, e2, chi)")
        design = _two_robots_only(n_rob, "the two-robot Design") if has_design else None
        for key in ("gap", "reference", "truth"):
            if key in data:
                raise InputError(key, "<table>", f"applies to two robots only (here N = "
                                 f"{n_rob}); an N-robot row is planned by its [maneuver] table")

    gap = MissingTable("gap")
    if "gap" in data:
        g = _table(data, "gap")
        if not isinstance(g["expr"], str):
            raise InputError("gap.expr", g["expr"], "must be a string formula in t")
        gap = TimeFunction.from_text(g["expr"], coefficients.constants(), key="gap.expr")

    reference = MissingTable("reference")
    if "reference" in data:
        reference = _reference(_table(data, "reference"), coefficients)

    controller = MissingTable("controller")
    if "controller" in data:
        c = _table(data, "controller")
        gains = _numbers("controller.gains", c["gains"], 4) if "gains" in c else None
        u_max = _number("controller.u_max", c["u_max"], "T/m") if "u_max" in c else None
        kind = c.get("kind", "backstepping" if n_rob == 2 else "tvlqr")
        if n_rob > 2 and kind != "tvlqr":
            raise InputError("controller.kind", kind,
                             f"must be 'tvlqr' for N = {n_rob} robots (the others are "
                             "written for two robots)")
        controller = _check_controller(ControllerSpec(
            gains, u_max, kind,
            c.get("position_scale", DEFAULT_SCALES["position_scale"]),
            c.get("velocity_scale", DEFAULT_SCALES["velocity_scale"]), c.get("input_scale"),
            c.get("integral", False), c.get("integral_scale"), c.get("adapt"),
            c.get("adapt_spread"), c.get("adapt_vf_std"), c.get("adapt_schedule")))

    simulation = MissingTable("simulation")
    if "simulation" in data:
        s = _table(data, "simulation")
        simulation = _check_simulation(
            SimulationSpec(s["x0"], s["duration"], s["sample_time"], s.get("noise_std", 0.0),
                           s.get("seed", 0), s.get("stats_window"), s.get("vf", 0.0)),
            coefficients if n_rob == 2 else row,
        )

    maneuver = None
    if "maneuver" in data:
        maneuver = _check_maneuver(_table(data, "maneuver"), row)

    truth = None
    if "truth" in data:
        tr = _table(data, "truth")
        contact = (_number("truth.contact_distance", tr["contact_distance"], "m")
                   if "contact_distance" in tr else coefficients.contact_distance)
        try:
            truth = Coefficients(_numbers("truth.a", tr["a"], 2, "1/s"),
                                 _numbers("truth.alpha", tr["alpha"], 2, "m/s^2 per T/m"),
                                 _numbers("truth.e", tr["e"], 2, "m^5/s^2"), contact)
        except InputError as exc:
            raise InputError(f"truth.{exc.key}", exc.value, exc.rule) from None
        if "simulation" in data and not (simulation.x0[0] - simulation.x0[1]
                                         > truth.contact_distance):
            raise InputError("simulation.x0", list(simulation.x0),
                             f"must satisfy p1 - p2 > truth.contact_distance = "
                             f"{truth.contact_distance:.6g} m")

    sensing = None
    if "sensing" in data:  # measurement period, delay, per-robot noise, artifact (sensing.py)
        if not isinstance(data["sensing"], dict):
            raise InputError("sensing", data["sensing"], "must be a table")
        if "simulation" not in data:
            raise InputError("sensing", "<table>", "needs a [simulation] table (its "
                             "sample_time is the control period)")
        if n_rob > 2:
            raise InputError("sensing", "<table>", f"applies to two robots only (here N = "
                             f"{n_rob})")
        sensing = sensing_spec(data["sensing"], sample_time=simulation.sample_time)
        if sensing.position_std is not None:  # the position noise per robot
            simulation = replace(simulation, noise_std=tuple(sensing.position_std)
                                 + tuple(simulation.noise_std[2:]))

    extensions = {}
    for key in _EXTENSION_TABLES:
        if key in data:
            if not isinstance(data[key], dict):
                raise InputError(key, data[key], "must be a table")
            extensions[key] = dict(data[key])

    return _check_limits(Scenario(name.strip(), description, coefficients, design, gap,
                                  reference, controller, simulation, extensions, source, truth,
                                  sensing=sensing, row=row, row_design=row_design,
                                  maneuver=maneuver))


def _row_length(key: str, value) -> int:
    """N of a per-robot list: >= 2 (InputError otherwise)."""
    if not isinstance(value, (list, tuple)):
        raise InputError(key, value, "must be a list of N >= 2 numbers (one per robot)")
    if len(value) < 2:
        raise InputError(key, list(value), f"must have N >= 2 values (one per robot), not "
                                           f"{len(value)}")
    return len(value)


def _reference(r: dict, coefficients: Coefficients) -> ReferenceSpec:
    """Validate a ``[reference]`` table (two robots)."""
    x1 = _number("reference.x1", r["x1"], "m")
    v1 = _number("reference.v1", r["v1"], "m/s") if "v1" in r else None
    start = r.get("start", "reference")
    if not isinstance(start, str) or start not in REFERENCE_STARTS:
        raise InputError("reference.start", start, f"must be one of {', '.join(REFERENCE_STARTS)}")
    join_time = _number("reference.join_time", r.get("join_time", DEFAULT_JOIN_TIME), "s")
    if not join_time > 0:
        raise InputError("reference.join_time", join_time, "must be > 0", "s")
    coast_time = None
    if "coast_time" in r:
        coast_time = _number("reference.coast_time", r["coast_time"], "s")
        if not coast_time >= 0:
            raise InputError("reference.coast_time", coast_time, "must be >= 0", "s")
    if v1 is None and not coefficients.same_sensitivity and start == "reference":
        raise InputError("reference.v1", "<missing>",
                         "is required when chi3 = alpha1 - alpha2 != 0 "
                         f"(here chi3 = {coefficients.chi3:.6g})")
    return ReferenceSpec(x1, v1, start, join_time, coast_time)


#: Largest scenario file [bytes]; comments count (checked before the file is read).
MAX_SCENARIO_BYTES = 1_000_000
#: Longest ``name`` [characters].
MAX_NAME_LENGTH = 200
#: Longest other string in a scenario (description, gap formula, ...) [characters].
MAX_STRING_LENGTH = 10_000


def _check_string_lengths(value, key: str) -> None:
    """Refuse over-long strings anywhere in parsed TOML (``name`` has its own cap)."""
    if isinstance(value, str):
        cap = MAX_NAME_LENGTH if key == "name" else MAX_STRING_LENGTH
        if len(value) > cap:
            raise InputError(key, value[:40] + "...", f"is {len(value)} characters long: must "
                             f"be at most {cap}")
    elif isinstance(value, dict):
        for k, v in value.items():
            _check_string_lengths(v, f"{key}.{k}" if key else str(k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _check_string_lengths(v, f"{key}[{i}]")


def scenario_from_text(text: str, source: str = "<text>") -> Scenario:
    """Parse TOML text and validate it (see :func:`scenario_from_dict`).

    The text may be at most :data:`MAX_SCENARIO_BYTES` bytes (UTF-8), the name
    :data:`MAX_NAME_LENGTH` characters and every other string
    :data:`MAX_STRING_LENGTH` characters.

    Parameters
    ----------
    text : str
        The TOML text.
    source : str, optional
        Where it came from (default ``"<text>"``).

    Returns
    -------
    Scenario
        The validated scenario.

    Raises
    ------
    InputError
        Too long, not valid TOML, or any rule of :func:`scenario_from_dict`.
    """
    if len(text) > MAX_SCENARIO_BYTES or len(text.encode("utf-8", "surrogatepass")) > \
            MAX_SCENARIO_BYTES:
        raise InputError("scenario", source, f"is larger than the limit of "
                         f"{MAX_SCENARIO_BYTES} bytes (comments count)")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError("scenario", source, f"is not valid TOML ({exc})") from None
    except (ValueError, RecursionError) as exc:  # huge integers, absurd nesting
        raise InputError("scenario", source,
                         f"cannot be read as TOML ({type(exc).__name__}: {exc})") from None
    _check_string_lengths(data, "")
    return scenario_from_dict(data, source)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name (``sim1``, ``sim2``, ...) or a TOML file by path.

    Parameters
    ----------
    name_or_path : str or Path
        A name of :data:`BUILTIN_SCENARIOS` or the path of a ``.toml`` file.

    Returns
    -------
    Scenario
        The validated scenario.

    Raises
    ------
    InputError
        Unknown name, unreadable file, or an invalid scenario.

    Examples
    --------
    >>> from lti_microbots.scenario import load_scenario
    >>> s = load_scenario("sim1")
    >>> s.name, s.simulation.sample_time
    ('sim1', 0.001)
    """
    key = str(name_or_path)
    if key in BUILTIN_SCENARIOS:
        text = resources.files("lti_microbots").joinpath(f"scenarios/{key}.toml").read_text()
        return scenario_from_text(text, key)
    path = Path(key)
    if not path.is_file():
        raise InputError("scenario", key, "must be a built-in name "
                         f"({', '.join(BUILTIN_SCENARIOS)}) or an existing .toml file")
    try:
        size = path.stat().st_size
        if size > MAX_SCENARIO_BYTES:
            raise InputError("scenario", key, f"is {size} bytes: must be at most "
                             f"{MAX_SCENARIO_BYTES} bytes (comments count)")
        with path.open("rb") as fh:  # read at most the cap, even if the file grew
            raw = fh.read(MAX_SCENARIO_BYTES + 1)
        if len(raw) > MAX_SCENARIO_BYTES:
            raise InputError("scenario", key, f"must be at most {MAX_SCENARIO_BYTES} bytes "
                             "(comments count)")
        text = raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError("scenario", key, f"cannot be read ({exc})") from None
    return scenario_from_text(text, key)
